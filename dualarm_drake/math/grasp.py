"""Grasp algebra of two arms holding one rigid object (method.md section 4).

Frames and conventions
----------------------
* Every vector is expressed in the base (world) frame W; the ``p_W*`` argument
  names follow Drake's monogram style: ``p_W1`` is the position of grasp point 1
  (origin of end-effector 1's grasp frame) measured from the world origin,
  ``p_Wo`` that of the object's centre of mass ``p_o``.
* Wrenches are stacked linear part first, ``h_i = [f_i; mu_i]`` (6): the wrench
  that end effector i exerts on the object, applied at grasp point p_i.
  ``h = [h1; h2]`` (12).
* ``h_ext = W h`` (6) is the resultant wrench on the object about its centre of
  mass p_o (3.31), with ``r_i = p_i - p_o``.  At rest ``h_ext = g_o``, which
  points up (method.md: g_o = [-m_o g_vec; 0]).
* ``h = W_pinv h_ext + V h_int`` (3.32) splits h into the part that moves the
  object and the internal (squeeze) part; ``h_int = V_dual h`` (3.60).

``W_pinv`` is the non-squeezing right inverse (3.34), not the Moore-Penrose
inverse; ``V_dual`` is the dual of the basis ``[W_pinv V]``, i.e. the last six
rows of ``inv([W_pinv V])``.  Pure numpy.
"""

from dataclasses import dataclass

import numpy as np

from dualarm_drake.math.spatial import skew

_I3 = np.eye(3)
_O3 = np.zeros((3, 3))

# Grasp points closer than this are treated as coincident.
DEGENERATE_GRASP_TOL = 1e-9


def _point(x, name):
    """Returns x as a finite float array of shape (3,), or raises ValueError naming it."""
    a = np.asarray(x, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a}")
    return a


def _grasp_points(p_W1, p_W2):
    p1 = _point(p_W1, "p_W1")
    p2 = _point(p_W2, "p_W2")
    if np.linalg.norm(p2 - p1) <= DEGENERATE_GRASP_TOL:
        # Note: [W_pinv V] itself stays invertible here (its determinant is 1
        # for every geometry); the grasp is rejected because two hands at one
        # point define no squeeze direction and are not a physical grasp.
        raise ValueError(
            f"degenerate grasp: p_W1 and p_W2 coincide (|p_W2 - p_W1| <= "
            f"{DEGENERATE_GRASP_TOL}); no squeeze direction is defined")
    return p1, p2


def _array(x, shape, name):
    a = np.asarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def grasp_matrix(p_W1, p_W2, p_Wo):
    """W (6x12) of (3.31): h_ext = W h, with r_i = p_i - p_o.

    W = [ I      O  I      O ]
        [ S(r1)  I  S(r2)  I ]
    """
    p1, p2 = _grasp_points(p_W1, p_W2)
    po = _point(p_Wo, "p_Wo")
    r1, r2 = p1 - po, p2 - po
    return np.block([[_I3, _O3, _I3, _O3],
                     [skew(r1), _I3, skew(r2), _I3]])


def grasp_matrix_pinv(p_W1, p_W2, p_Wo):
    """W_pinv (12x6) of (3.34): the non-squeezing right inverse of W.

    W_pinv = [ I/2 O; -S(r1)/2 I/2; I/2 O; -S(r2)/2 I/2 ] (not Moore-Penrose);
    each hand carries half of h_ext referred to p_o, so V_dual W_pinv = O.
    """
    p1, p2 = _grasp_points(p_W1, p_W2)
    po = _point(p_Wo, "p_Wo")
    r1, r2 = p1 - po, p2 - po
    return np.block([[0.5 * _I3, _O3],
                     [-0.5 * skew(r1), 0.5 * _I3],
                     [0.5 * _I3, _O3],
                     [-0.5 * skew(r2), 0.5 * _I3]])


def internal_force_basis(p_W1, p_W2):
    """V (12x6): the basis of the null space of W chosen in method.md section 4.

    V = [ I O; O I; -I O; S(p2 - p1) -I ], so W V = O (3.32).
    """
    p1, p2 = _grasp_points(p_W1, p_W2)
    return np.block([[_I3, _O3],
                     [_O3, _I3],
                     [-_I3, _O3],
                     [skew(p2 - p1), -_I3]])


def internal_force_basis_dual(p_W1, p_W2, p_Wo):
    """V_dual (6x12) of (3.60): the last six rows of inv([W_pinv V]).

    Being the dual of the basis [W_pinv V], it satisfies V_dual V = I and
    V_dual W_pinv = O.  (It does not depend on p_Wo; the argument is needed
    to build W_pinv.)
    """
    basis = np.hstack([grasp_matrix_pinv(p_W1, p_W2, p_Wo),
                       internal_force_basis(p_W1, p_W2)])
    return np.linalg.inv(basis)[6:, :]


def internal_force_basis_dual_closed_form(p_W1, p_W2):
    """V_dual (6x12) in the closed form of method.md section 4 (3.60).

    V_dual = [ I/2 O -I/2 O; O I/2 S(p1 - p2)/2 -I/2 ], so f_int = (f1 - f2)/2.
    """
    p1, p2 = _grasp_points(p_W1, p_W2)
    return np.block([[0.5 * _I3, _O3, -0.5 * _I3, _O3],
                     [_O3, 0.5 * _I3, 0.5 * skew(p1 - p2), -0.5 * _I3]])


def external_wrench(h, W):
    """h_ext = W h (3.31): the resultant wrench [f; mu] on the object about p_o."""
    return _array(W, (6, 12), "W") @ _array(h, (12,), "h")


def internal_wrench(h, V_dual):
    """h_int = V_dual h (3.60): the internal (squeeze) wrench in h."""
    return _array(V_dual, (6, 12), "V_dual") @ _array(h, (12,), "h")


def _frozen(a):
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class GraspGeometry:
    """W, W_pinv, V, V_dual of one grasp geometry, computed once (read-only)."""

    W: np.ndarray
    W_pinv: np.ndarray
    V: np.ndarray
    V_dual: np.ndarray

    @classmethod
    def from_points(cls, p_W1, p_W2, p_Wo):
        """Builds the four matrices of section 4 from the grasp points and p_o."""
        return cls(W=_frozen(grasp_matrix(p_W1, p_W2, p_Wo)),
                   W_pinv=_frozen(grasp_matrix_pinv(p_W1, p_W2, p_Wo)),
                   V=_frozen(internal_force_basis(p_W1, p_W2)),
                   V_dual=_frozen(internal_force_basis_dual(p_W1, p_W2, p_Wo)))

    def h_ext(self, h):
        """h_ext = W h (3.31)."""
        return external_wrench(h, self.W)

    def h_int(self, h):
        """h_int = V_dual h (3.60)."""
        return internal_wrench(h, self.V_dual)

    def compose(self, h_ext, h_int):
        """h = W_pinv h_ext + V h_int (3.32)."""
        return (self.W_pinv @ _array(h_ext, (6,), "h_ext")
                + self.V @ _array(h_int, (6,), "h_int"))
