"""Grasp algebra of two arms holding one rigid object (docs/method.md sections 4-5).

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
  points up (docs/method.md: g_o = [-m_o g_vec; 0]).
* ``h = W_pinv h_ext + V h_int`` (3.32) splits h into the part that moves the
  object and the internal (squeeze) part; ``h_int = V_dual h`` (3.60).

``W_pinv`` is the non-squeezing right inverse (3.34), not the Moore-Penrose
inverse; ``V_dual`` is the dual of the basis ``[W_pinv V]``, i.e. the last six
rows of ``inv([W_pinv V])``.

One source
----------
Each of W, W_pinv, V, V_dual is written once, as the compiled product of the
matrix with a vector (`W_times`, `W_pinv_times`, `V_times`, `V_dual_times`:
the 1 kHz controller and the estimator call these).  The matrices of the
validating public functions (`grasp_matrix`, ...) are those same maps applied
to the unit vectors, so a matrix and its product cannot disagree.
`internal_force_basis_dual` derives V_dual from ``inv([W_pinv V])``; the closed
form `V_dual_times` is tested against it.

The transpose pseudo-inverses of section 5, (J^T)# = (J J^T)^-1 J and the
dynamically consistent (J M^-1 J^T)^-1 J M^-1, are here too
(`transpose_pinv_times`, `dynamically_consistent_transpose_pinv_times`), with
the few small linear-algebra primitives they and the controller need
(`matvec`, `cholesky_factor`, `cholesky_solve_in_place`; why these are loops:
see their section).
"""

from dataclasses import dataclass

import numpy as np

from dualarm_drake.math.compiled import compiled

# Grasp points closer than this are treated as coincident.
DEGENERATE_GRASP_TOL = 1e-9


# ---------------------------------------------------------------------------
# Small dense linear algebra without BLAS/LAPACK.  The controller solves 6x6 and
# 7x7 symmetric positive-definite systems and multiplies 6x7 and 14x14 matrices
# by vectors every 1 ms tick.  Through numba, each np.linalg.solve or `@` call
# there costs about a microsecond (the libraries' per-call overhead, with the
# caches cold after the plant's queries), many times its arithmetic.  Measured
# on the controller tick (filtered, dynamic projector, feed-forward), against
# the hand-unrolled kernels this replaces: +13 us with np.linalg.solve and `@`,
# +4 to +5 us with these loops.  So these few primitives are written as loops,
# once; the maps below and the law in systems/controller_law.py are array
# expressions over them.


@compiled
def matvec(A, x):
    """A x for a small matrix A (m x n) and vector x (n), without a BLAS call."""
    m, n = A.shape
    y = np.empty(m)
    for i in range(m):
        s = 0.0
        for k in range(n):
            s += A[i, k] * x[k]
        y[i] = s
    return y


@compiled
def cholesky_factor_shifted(A, shift, L):
    """L <- the lower-triangular factor of A - shift I = L L^T (A symmetric, n x n,
    only its lower triangle read); returns False as soon as A - shift I is found
    not (numerically) positive definite (a NaN too), True when it is."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j] - shift
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:  # also NaN
            return False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    return True


@compiled
def cholesky_factor(A):
    """L, lower triangular, with A = L L^T (A symmetric positive definite, n x n;
    only its lower triangle is read).  Raises numpy.linalg.LinAlgError if A is
    not (numerically) positive definite."""
    L = np.zeros(A.shape)
    if not cholesky_factor_shifted(A, 0.0, L):
        raise np.linalg.LinAlgError("matrix is not positive definite")
    return L


@compiled
def cholesky_solve_in_place(L, b):
    """b <- A^-1 b for A = L L^T (`cholesky_factor`), b a vector: L z = b, then L^T x = z."""
    n = b.shape[0]
    for i in range(n):  # forward substitution
        s = b[i]
        for j in range(i):
            s -= L[i, j] * b[j]
        b[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):  # back substitution
        s = b[i]
        for j in range(i + 1, n):
            s -= L[j, i] * b[j]
        b[i] = s / L[i, i]


@compiled
def _solve_normal_equations(J, X, lambda2):
    """y = (G + lambda2 I)^-1 b for [G | b] = J X^T with X = [A J^T | A t]^T (m + 1 rows):
    the normal equations (J A J^T + lambda2 I) y = J A t of (J^T)# t with the weight A
    (I or M^-1), damped by lambda2 >= 0 (lambda2 = 0: G itself, untouched)."""
    m, n = J.shape
    G_b = np.empty((m, m + 1))
    for i in range(m):
        for j in range(m + 1):
            s = 0.0
            for k in range(n):
                s += J[i, k] * X[j, k]
            G_b[i, j] = s
    if lambda2 != 0.0:
        for i in range(m):
            G_b[i, i] += lambda2
    y = G_b[:, m].copy()
    cholesky_solve_in_place(cholesky_factor(G_b), y)  # G = G_b[:, :m]: only its lower triangle is read
    return y


@compiled
def _rows_and(J, t):
    """[J; t^T] ((m + 1) x n): the rows of J, then t."""
    X = np.empty((J.shape[0] + 1, J.shape[1]))
    X[:-1] = J
    X[-1] = t
    return X


# ---------------------------------------------------------------------------
# The maps, once (compiled; `.py_func` is the plain numpy source).


@compiled
def W_times(p_W1, p_W2, p_Wo, h):
    """h_ext = W h (3.31): the resultant [f; mu] about p_o of h = [f1; mu1; f2; mu2],

      W = [ I      O  I      O ]      W h = [ f1 + f2                         ]
          [ S(r1)  I  S(r2)  I ],           [ mu1 + mu2 + r1 x f1 + r2 x f2 ],  r_i = p_i - p_o.
    """
    f1, mu1, f2, mu2 = h[0:3], h[3:6], h[6:9], h[9:12]
    return np.concatenate((f1 + f2, mu1 + mu2 + np.cross(p_W1 - p_Wo, f1) + np.cross(p_W2 - p_Wo, f2)))


@compiled
def W_pinv_times(p_W1, p_W2, p_Wo, h_ext):
    """W_pinv h_ext (3.34): each hand takes half of h_ext = [f; mu], referred to p_o,

      W_pinv = [ I/2 O; -S(r1)/2 I/2; I/2 O; -S(r2)/2 I/2 ],
      W_pinv h_ext = [ f/2; (mu - r1 x f)/2; f/2; (mu - r2 x f)/2 ]    (no internal part).
    """
    f, mu = 0.5 * h_ext[0:3], 0.5 * h_ext[3:6]
    return np.concatenate((f, mu - np.cross(p_W1 - p_Wo, f), f, mu - np.cross(p_W2 - p_Wo, f)))


@compiled
def V_times(p_W1, p_W2, h_int):
    """V h_int: the hand wrenches of the internal wrench h_int = [f; mu] (3.32), (3.61),

      V = [ I O; O I; -I O; S(p2 - p1) -I ],   V h_int = [ f; mu; -f; (p2 - p1) x f - mu ]   (W V = O).
    """
    f, mu = h_int[0:3], h_int[3:6]
    return np.concatenate((f, mu, -f, np.cross(p_W2 - p_W1, f) - mu))


@compiled
def V_dual_times(p_W1, p_W2, h):
    """h_int = V_dual h (3.60), the closed form of the last six rows of inv([W_pinv V]),

      V_dual = [ I/2 O -I/2 O; O I/2 S(p1 - p2)/2 -I/2 ],
      V_dual h = [ (f1 - f2)/2; (mu1 + (p1 - p2) x f2 - mu2)/2 ]    (independent of p_o).
    """
    f1, mu1, f2, mu2 = h[0:3], h[3:6], h[6:9], h[9:12]
    return 0.5 * np.concatenate((f1 - f2, mu1 + np.cross(p_W1 - p_W2, f2) - mu2))


@compiled
def centre_of_mass_in_world(X_WG1, p_G1Ocm_G1):
    """p_Wo = p_W1 + R_WG1 p_G1Ocm_G1: the (estimated) centre of mass fixed in grasp
    frame 1, from the pose X_WG1 = [R_WG1 | p_W1] (3x4, RigidTransform.GetAsMatrix34())."""
    return X_WG1[:, 3] + matvec(X_WG1[:, :3], p_G1Ocm_G1)


@compiled
def transpose_pinv_times(J, t, lambda2=0.0):
    """(J^T)# t = (J J^T + lambda2 I)^-1 J t (docs/method.md section 5): for lambda2 = 0
    (the default) the pseudo-inverse of a full-row-rank J (one arm's J_i, 6x7), for
    lambda2 > 0 the damped one.  Raises numpy.linalg.LinAlgError if J J^T + lambda2 I
    is not positive definite."""
    return _solve_normal_equations(J, _rows_and(J, t), lambda2)


@compiled
def dynamically_consistent_transpose_pinv_times(J, M, t, lambda2=0.0):
    """(J^T)#_M t = (J M^-1 J^T + lambda2 I)^-1 J M^-1 t (docs/method.md section 5), M
    symmetric positive definite (one arm's M_i, 7x7), lambda2 >= 0 the damping (default
    0: undamped).  Raises numpy.linalg.LinAlgError if M or J M^-1 J^T + lambda2 I is not
    positive definite."""
    X = _rows_and(J, t)
    L = cholesky_factor(M)
    for r in range(X.shape[0]):
        cholesky_solve_in_place(L, X[r])  # X = [M^-1 J^T | M^-1 t]^T
    return _solve_normal_equations(J, X, lambda2)


# ---------------------------------------------------------------------------
# Validating public functions (not hot).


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


def _matrix(linear_map, n):
    """The matrix of `linear_map` on R^n: its columns are the images of the unit vectors."""
    return np.column_stack([linear_map(e) for e in np.eye(n)])


def object_gravity_wrench(mass, g_vec):
    """g_o = [-m g_vec; 0] (3.30): the wrench the hands apply to hold an object of `mass` still
    against gravity `g_vec` (up for a resting object), moment about its centre of mass."""
    return np.r_[-mass * np.asarray(g_vec, dtype=float), np.zeros(3)]


def grasp_matrix(p_W1, p_W2, p_Wo):
    """W (6x12) of (3.31): h_ext = W h, with r_i = p_i - p_o (see `W_times`)."""
    p1, p2 = _grasp_points(p_W1, p_W2)
    po = _point(p_Wo, "p_Wo")
    return _matrix(lambda h: W_times(p1, p2, po, h), 12)


def grasp_matrix_pinv(p_W1, p_W2, p_Wo):
    """W_pinv (12x6) of (3.34): the non-squeezing right inverse of W (see
    `W_pinv_times`; not Moore-Penrose): V_dual W_pinv = O."""
    p1, p2 = _grasp_points(p_W1, p_W2)
    po = _point(p_Wo, "p_Wo")
    return _matrix(lambda h_ext: W_pinv_times(p1, p2, po, h_ext), 6)


def internal_force_basis(p_W1, p_W2):
    """V (12x6): the basis of the null space of W chosen in docs/method.md section 4
    (see `V_times`), so W V = O (3.32)."""
    p1, p2 = _grasp_points(p_W1, p_W2)
    return _matrix(lambda h_int: V_times(p1, p2, h_int), 6)


def internal_force_basis_dual(p_W1, p_W2, p_Wo):
    """V_dual (6x12) of (3.60), derived: the last six rows of inv([W_pinv V]).

    Being the dual of the basis [W_pinv V], it satisfies V_dual V = I and
    V_dual W_pinv = O.  (It does not depend on p_Wo; the argument is needed
    to build W_pinv.)
    """
    basis = np.hstack([grasp_matrix_pinv(p_W1, p_W2, p_Wo),
                       internal_force_basis(p_W1, p_W2)])
    return np.linalg.inv(basis)[6:, :]


def internal_force_basis_dual_closed_form(p_W1, p_W2):
    """V_dual (6x12) in the closed form of docs/method.md section 4 (3.60) (see
    `V_dual_times`): f_int = (f1 - f2)/2."""
    p1, p2 = _grasp_points(p_W1, p_W2)
    return _matrix(lambda h: V_dual_times(p1, p2, h), 12)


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
