"""Cooperative task variables, Jacobians and CLIK errors of a dual-arm system.

Implements docs/method.md sections 1-3 (chapter equations (3.1)-(3.28)).

Conventions (docs/method.md):
  * every vector is expressed in the world/base frame W unless its name says
    otherwise (``p_r_a``: absolute frame a, ``R_r1``/``omega_rd1``: frame 1);
  * twists are stacked linear part first, v = [pdot; omega];
  * ``J_WG1``, ``J_WG2`` are the 6 x n_i (6x7 for the iiwa) geometric Jacobians (linear rows first) of
    the grasp-frame origins p_W1, p_W2, whose rotations are R_W1, R_W2;
    ``Jq_WG1``, ``Jq_WG2`` the same wrt all of q = [q_1; q_2] (6 x (n1 + n2), zero in
    the other arm's columns) and ``Jd_WG1``, ``Jd_WG2`` these as Drake returns
    them (angular rows first).

Two layers:
  * the laws, each written once as array expressions over named float arrays
    (rotations 3x3, poses as R and p) and `compiled` (math/compiled.py), so the
    CLIK (systems/clik_law.py) calls them at 1 kHz: `axis_angle`,
    `rotation_about`, `relative_orientation_of`, `absolute_pose_of`,
    `relative_position_of`, `task_pose`, `orientation_error_of`,
    `absolute_jacobian_of`, `relative_jacobian_of`, `task_jacobian_of`,
    `task_jacobian_from_drake`, `task_error_of`, `desired_task_velocity_of`.
    They do not validate (a compiled function cannot format an error); 3x3
    products use spatial.rotate/compose (numba's `@` calls BLAS: 4x dearer);
  * the public functions and records below them, which validate their inputs
    (``ValueError`` naming the offending argument), reject the half turn of
    (3.2) (`check_half_turn`) and call the laws.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix

from dualarm_drake.math.compiled import compiled
from dualarm_drake.math.spatial import compose, drake_to_linear_first, rotate, skew, vee

#: Relative rotations closer than this (rad) to pi are rejected: the half
#: rotation Rot(k, theta/2) of (3.2) jumps there (k and -k both fit).
PI_MARGIN = 1e-6

#: Below this sin(theta), the relative rotation is the identity and its axis is
#: arbitrary ([1, 0, 0] is returned).
AXIS_EPS = 1e-15

# Inputs claimed to be rotations must satisfy |R^T R - I|_max below this.
_ORTHONORMAL_TOL = 1e-6


# --------------------------------------------------------------------------
# the laws (compiled)


@compiled
def rotation_about(k, angle):
    """Rodrigues: Rot(k, angle) = I + sin(angle) S(k) + (1 - cos(angle)) S(k)^2, |k| = 1."""
    K = skew(k)
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * compose(K, K)


@compiled
def axis_angle(R_12):
    """(k, theta) with R_12 = Rot(k, theta), |k| = 1, theta in [0, pi] (no check near pi).

    sin(theta) k = vee(R_12) and cos(theta) = (trace R_12 - 1)/2; atan2 of the
    two is accurate over the whole range (arccos is not near 0 or pi).  For
    sin(theta) <= AXIS_EPS the axis is arbitrary: [1, 0, 0].
    """
    sin_k = vee(R_12)
    s = np.sqrt(np.sum(sin_k * sin_k))
    theta = np.arctan2(s, 0.5 * (np.trace(R_12) - 1.0))
    if s > AXIS_EPS:
        return sin_k / s, theta
    return np.array([1.0, 0.0, 0.0]), theta


@compiled
def relative_orientation_of(R_W1, R_W2):
    """R_r^1 = R_1^T R_2  (3.4)."""
    return compose(R_W1.T, R_W2)


@compiled
def absolute_pose_of(p_W1, R_W1, p_W2, R_r1):
    """(p_Wa, R_Wa, theta) of (3.1), (3.2) given R_r1 = R_1^T R_2 = Rot(k, theta):

    p_a = (p_1 + p_2)/2,  R_a = R_1 Rot(k, theta/2).
    The caller rejects theta near pi (`check_half_turn`)."""
    k, theta = axis_angle(R_r1)
    return 0.5 * (p_W1 + p_W2), compose(R_W1, rotation_about(k, 0.5 * theta)), theta


@compiled
def relative_position_of(p_W1, p_W2, R_Wa):
    """(p_r, p_r_a): p_r = p_2 - p_1 (3.3) and p_r^a = R_a^T p_r (3.5)."""
    p_r = p_W2 - p_W1
    return p_r, rotate(R_Wa.T, p_r)


@compiled
def task_pose(p_W1, R_W1, p_W2, R_W2):
    """The cooperative task pose (3.1)-(3.5) of two grasp poses:
    (p_a, R_a, p_r, p_r_a, R_r1, theta), theta the angle of R_r1."""
    R_r1 = relative_orientation_of(R_W1, R_W2)
    p_a, R_a, theta = absolute_pose_of(p_W1, R_W1, p_W2, R_r1)
    p_r, p_r_a = relative_position_of(p_W1, p_W2, R_a)
    return p_a, R_a, p_r, p_r_a, R_r1, theta


@compiled
def orientation_error_of(R_d, R):
    """e_O(R_d, R) = vee(R_d R^T) = 1/2 (n x n_d + s x s_d + a x a_d)  (3.24)."""
    return vee(compose(R_d, R.T))


@compiled
def absolute_jacobian_of(Jq_WG1, Jq_WG2):
    """J_a = [J_1/2  J_2/2] = (J_1q + J_2q)/2 (6 x n)  (3.17), where J_iq (6 x n, n = n1 + n2) is
    arm i's grasp-frame Jacobian wrt all of q = [q_1; q_2] (zero in the other arm's columns)."""
    return 0.5 * (Jq_WG1 + Jq_WG2)


@compiled
def relative_jacobian_of(Jq_WG1, Jq_WG2):
    """J_r = [-J_1  J_2] = J_2q - J_1q (6 x n)  (3.19), J_iq as in `absolute_jacobian_of`."""
    return Jq_WG2 - Jq_WG1


@compiled
def task_jacobian_of(Jq_WG1, Jq_WG2):
    """J = [J_a; J_r] (12 x n) of the CLIK (3.20), J_iq as in `absolute_jacobian_of`."""
    J = np.empty((12, Jq_WG1.shape[1]))
    J[:6] = absolute_jacobian_of(Jq_WG1, Jq_WG2)
    J[6:] = relative_jacobian_of(Jq_WG1, Jq_WG2)
    return J


@compiled
def task_jacobian_from_drake(Jd_WG1, Jd_WG2):
    """J = [J_a; J_r] (12 x n) from the grasp frames' Drake Jacobians (6 x n, [w; v],
    wrt v = qdot): the same J_iq with rows linear first."""
    return task_jacobian_of(drake_to_linear_first(Jd_WG1), drake_to_linear_first(Jd_WG2))


@compiled
def task_error_of(p_a, R_a, p_r, R_r1, R_1, p_ad, R_ad, p_rd_a, R_rd1):
    """e = [e_a; e_r] (12, world):

    e_a = [p_ad - p_a;  e_O(R_ad, R_a)]                          (3.24)
    e_r = [R_a p_rd^a - p_r;  R_1 e_O(R_rd^1, R_r^1)]            (3.25)
    """
    e = np.empty(12)
    e[0:3] = p_ad - p_a
    e[3:6] = orientation_error_of(R_ad, R_a)
    e[6:9] = rotate(R_a, p_rd_a) - p_r
    e[9:12] = rotate(R_1, orientation_error_of(R_rd1, R_r1))
    return e


@compiled
def desired_task_velocity_of(R_a, R_1, v_ad, p_rd_a, pdot_rd_a, omega_rd1, omega_a):
    """v_d = [v_ad; v_rd] (12, world):

    v_ad = [pdot_ad; omega_ad]                                        (3.27)
    v_rd = [R_a pdot_rd^a + omega_a x (R_a p_rd^a);  R_1 omega_rd^1]    (3.28)
    """
    v_d = np.empty(12)
    v_d[0:6] = v_ad
    v_d[6:9] = rotate(R_a, pdot_rd_a) + np.cross(omega_a, rotate(R_a, p_rd_a))
    v_d[9:12] = rotate(R_1, omega_rd1)
    return v_d


# --------------------------------------------------------------------------
# input validation


def _vector(name, x, n):
    """Returns x as a contiguous float array of shape (n,), or raises ValueError naming it."""
    a = np.ascontiguousarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite, got {a}")
    return a


def _matrix(name, x, shape):
    """Returns x as a contiguous float array of the given shape, or raises ValueError naming it."""
    a = np.ascontiguousarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must contain only finite values")
    return a


def _rotation(name, R):
    """Returns R as a 3x3 float array after checking it is a rotation matrix."""
    a = _matrix(name, R, (3, 3))
    err = np.abs(a.T @ a - np.eye(3)).max()
    if err > _ORTHONORMAL_TOL:
        raise ValueError(f"{name} is not orthonormal (max |R^T R - I| = {err:.3g})")
    if np.linalg.det(a) <= 0.0:
        raise ValueError(f"{name} is a reflection (det < 0), not a rotation")
    return a


def check_half_turn(theta, name, pi_margin=PI_MARGIN):
    """Raises ValueError if the relative rotation angle theta (of `name`) is
    within pi_margin of pi, where (3.2) is undefined; returns theta otherwise."""
    theta = float(theta)
    if theta > math.pi - pi_margin:
        raise ValueError(
            f"{name}: relative rotation angle {theta:.9f} rad is within {pi_margin:g} of pi; "
            "the axis-angle pair (k, theta) with theta in [0, pi) and hence the half "
            "rotation Rot(k, theta/2) of the absolute orientation (3.2) are ill-defined "
            "there (k and -k give two different 'halfway' frames)"
        )
    return theta


# --------------------------------------------------------------------------
# rotations


def rotation_angle(R) -> float:
    """The rotation angle theta in [0, pi] (rad) of a rotation matrix R = Rot(k, theta).

    atan2(|vee(R)|, (trace R - 1)/2) of the axis-angle sine and cosine (`axis_angle`):
    accurate over the whole range, where arccos of the trace loses half the digits near
    0 and pi.  Raises ValueError if R is not a rotation matrix."""
    return float(axis_angle(_rotation("R", R))[1])


def relative_rotation_axis_angle(R_12, pi_margin=PI_MARGIN):
    """Axis-angle (k, theta) of a relative rotation, R_12 = Rot(k, theta)  (3.2).

    ``R_12`` is normally R_1^T R_2 = R_r^1 (3.4), so k is expressed in frame 1.
    Returns a unit 3-vector k and theta in [0, pi).  For theta ~ 0 the axis is
    arbitrary and [1, 0, 0] is returned (theta is then ~0, so Rot(k, theta)
    is still R_12).  Raises ValueError if theta > pi - pi_margin: docs/method.md
    restricts theta to [0, pi), because at pi the half angle used by (3.2) is
    ill-defined (both k and -k represent R_12).
    """
    k, theta = axis_angle(_rotation("R_12", R_12))
    return k, check_half_turn(theta, "R_12", pi_margin)


# --------------------------------------------------------------------------
# task variables (3.1)-(3.5)


def _grasp_poses(p_W1, R_W1, p_W2, R_W2):
    return _vector("p_W1", p_W1, 3), _rotation("R_W1", R_W1), _vector("p_W2", p_W2, 3), _rotation("R_W2", R_W2)


def absolute_pose(p_W1, R_W1, p_W2, R_W2, pi_margin=PI_MARGIN):
    """Absolute (object) frame of the two grasp frames, (3.1) and (3.2).

    p_a = (p_1 + p_2) / 2                                       (3.1)
    R_a = R_1 Rot(k, theta/2),  R_1^T R_2 = Rot(k, theta)       (3.2)

    k is expressed in frame 1 and theta in [0, pi); R_a is the rotation
    "halfway" between R_1 and R_2 (R_1^T R_a = R_a^T R_2 = Rot(k, theta/2)),
    symmetric in the two arms.  Raises ValueError if the grasp frames are
    (within ``pi_margin``) half a turn apart.  Returns (p_Wa, R_Wa).
    """
    p_W1, R_W1, p_W2, R_W2 = _grasp_poses(p_W1, R_W1, p_W2, R_W2)
    p_Wa, R_Wa, theta = absolute_pose_of(p_W1, R_W1, p_W2, relative_orientation_of(R_W1, R_W2))
    check_half_turn(theta, "R_W1^T R_W2", pi_margin)
    return p_Wa, R_Wa


def grasp_poses_from_task(p_Wa, R_Wa, p_r_a, R_r1, pi_margin=PI_MARGIN):
    """The grasp poses that realise a task pose: the inverse of (3.1)-(3.5).

    p_r = R_a p_r^a, p_1 = p_a - p_r / 2, p_2 = p_a + p_r / 2;
    R_r^1 = Rot(k, theta), R_1 = R_a Rot(k, theta/2)^T, R_2 = R_1 R_r^1
    (Rot(k, theta/2) by Drake's AngleAxis).  Returns ((p_W1, R_W1), (p_W2, R_W2)).
    """
    p_Wa = _vector("p_Wa", p_Wa, 3)
    R_Wa = _rotation("R_Wa", R_Wa)
    p_r_a = _vector("p_r_a", p_r_a, 3)
    R_r1 = _rotation("R_r1", R_r1)
    k, theta = axis_angle(R_r1)
    check_half_turn(theta, "R_r1", pi_margin)
    half = RotationMatrix(AngleAxis(0.5 * theta, k)).matrix()
    p_r = R_Wa @ p_r_a
    R_W1 = R_Wa @ half.T
    return (p_Wa - 0.5 * p_r, R_W1), (p_Wa + 0.5 * p_r, R_W1 @ R_r1)


def relative_pose(p_W1, R_W1, p_W2, R_W2, R_Wa):
    """Relative position and orientation of grasp frame 2 w.r.t. 1, (3.3)-(3.5).

    p_r   = p_2 - p_1            (world)                        (3.3)
    p_r^a = R_a^T p_r            (absolute frame)               (3.5)
    R_r^1 = R_1^T R_2            (frame 1)                      (3.4)

    ``R_Wa`` is the absolute orientation of (3.2) (see `absolute_pose`).
    Returns (p_r, p_r_a, R_r1).
    """
    p_W1, R_W1, p_W2, R_W2 = _grasp_poses(p_W1, R_W1, p_W2, R_W2)
    p_r, p_r_a = relative_position_of(p_W1, p_W2, _rotation("R_Wa", R_Wa))
    return p_r, p_r_a, relative_orientation_of(R_W1, R_W2)


def orientation_error(R_d, R):
    """Orientation error e_O(R_d, R) = 1/2 (n x n_d + s x s_d + a x a_d)   (3.24)

    n, s, a are the columns of R and n_d, s_d, a_d those of R_d.  If
    R_d R^T = Rot(u, phi) (u in the frame both are expressed in), then
    e_O = sin(phi) u: it points along the rotation that takes R to R_d and
    equals the rotation vector phi u to first order.  Computed as
    e_O = vee(M - M^T) / 2 with M = R_d R^T, which is the same sum
    (S(x X y) = y x^T - x y^T).
    """
    return orientation_error_of(_rotation("R_d", R_d), _rotation("R", R))


# --------------------------------------------------------------------------
# Jacobians (3.17), (3.19), (3.20)


def _arm_jacobians(J_WG1, J_WG2):
    """The 6 x n1 and 6 x n2 blocks J_WG1, J_WG2 (checked) as 6 x (n1 + n2) Jacobians wrt all of q."""
    J1, J2 = _matrix("J_WG1", J_WG1, (6, *np.shape(J_WG1)[-1:])), _matrix("J_WG2", J_WG2, (6, *np.shape(J_WG2)[-1:]))
    return np.hstack((J1, np.zeros_like(J2))), np.hstack((np.zeros_like(J1), J2))


def absolute_jacobian(J_WG1, J_WG2):
    """Absolute Jacobian J_a = [J_1/2  J_2/2] (6 x (n1 + n2)): v_a = J_a qdot = (v_1 + v_2)/2   (3.17)."""
    return absolute_jacobian_of(*_arm_jacobians(J_WG1, J_WG2))


def relative_jacobian(J_WG1, J_WG2):
    """Relative Jacobian J_r = [-J_1  J_2] (6 x (n1 + n2)): v_r = J_r qdot = v_2 - v_1   (3.19)."""
    return relative_jacobian_of(*_arm_jacobians(J_WG1, J_WG2))


def task_jacobian(J_WG1, J_WG2):
    """Cooperative task Jacobian J = [J_a; J_r] (12 x (n1 + n2)) used by the CLIK (3.20).

    Rows 0-5: absolute twist [pdot_a; omega_a]; rows 6-11: relative twist
    [pdot_r; omega_r], all in the world frame; q = [q_1; q_2].
    """
    return task_jacobian_of(*_arm_jacobians(J_WG1, J_WG2))


# --------------------------------------------------------------------------
# state, reference, CLIK error (3.24), (3.25) and desired velocity (3.27), (3.28)


def _freeze(obj, name, value, shape):
    # Copy (never alias the caller's array) and make read-only, so that the
    # frozen dataclass is immutable in depth.
    if len(shape) == 1:
        a = _vector(name, value, shape[0]).copy()
    else:
        a = _matrix(name, value, shape).copy()
    a.flags.writeable = False
    object.__setattr__(obj, name, a)


@dataclass(frozen=True, eq=False)
class CooperativeState:
    """Actual cooperative task variables (3.1)-(3.5), all in the world frame unless named.

    p_a, R_a: absolute pose (3.1), (3.2); p_r: relative position (3.3);
    p_r_a = R_a^T p_r (3.5); R_r1 = R_1^T R_2 (3.4); R_1: grasp frame 1
    orientation, needed to rotate the frame-1 quantities of (3.25), (3.28)
    into the world.  Arrays are stored as read-only copies.
    """

    p_a: np.ndarray
    R_a: np.ndarray
    p_r: np.ndarray
    p_r_a: np.ndarray
    R_r1: np.ndarray
    R_1: np.ndarray

    def __post_init__(self):
        for name, shape in _STATE_FIELDS:
            _freeze(self, name, getattr(self, name), shape)

    @classmethod
    def from_grasp_poses(cls, p_W1, R_W1, p_W2, R_W2, pi_margin=PI_MARGIN):
        """Builds the state from the two grasp poses via (3.1)-(3.5)."""
        p_W1, R_W1, p_W2, R_W2 = _grasp_poses(p_W1, R_W1, p_W2, R_W2)
        p_a, R_a, p_r, p_r_a, R_r1, theta = task_pose(p_W1, R_W1, p_W2, R_W2)
        check_half_turn(theta, "R_W1^T R_W2", pi_margin)
        return cls(p_a=p_a, R_a=R_a, p_r=p_r, p_r_a=p_r_a, R_r1=R_r1, R_1=R_W1)


_STATE_FIELDS = (("p_a", (3,)), ("R_a", (3, 3)), ("p_r", (3,)), ("p_r_a", (3,)), ("R_r1", (3, 3)), ("R_1", (3, 3)))


@dataclass(frozen=True, eq=False)
class CooperativeReference:
    """Desired cooperative trajectory sample used by (3.24), (3.25), (3.27), (3.28).

    p_ad, R_ad: desired absolute pose (world).
    v_ad: desired absolute twist [pdot_ad; omega_ad] (6, world)          (3.27)
    p_rd_a: desired relative position in the absolute frame, p_rd^a.
    R_rd1: desired relative orientation in frame 1, R_rd^1.
    pdot_rd_a: time derivative of p_rd_a (components in the absolute frame).
    omega_rd1: angular velocity of R_rd1 in frame 1, defined by
        dR_rd1/dt = S(omega_rd1) R_rd1 (i.e. R_1 omega_rd1 is the desired
        omega_2 - omega_1 in the world).
    Arrays are stored as read-only copies.
    """

    p_ad: np.ndarray
    R_ad: np.ndarray
    v_ad: np.ndarray
    p_rd_a: np.ndarray
    R_rd1: np.ndarray
    pdot_rd_a: np.ndarray
    omega_rd1: np.ndarray

    def __post_init__(self):
        for name, shape in _REFERENCE_FIELDS:
            _freeze(self, name, getattr(self, name), shape)
        for name in ("R_ad", "R_rd1"):
            _rotation(name, getattr(self, name))

    @classmethod
    def from_state(cls, state):
        """A reference holding ``state`` still (zero desired velocities)."""
        z = np.zeros(3)
        return cls(
            p_ad=state.p_a,
            R_ad=state.R_a,
            v_ad=np.zeros(6),
            p_rd_a=state.p_r_a,
            R_rd1=state.R_r1,
            pdot_rd_a=z,
            omega_rd1=z,
        )


_REFERENCE_FIELDS = (("p_ad", (3,)), ("R_ad", (3, 3)), ("v_ad", (6,)), ("p_rd_a", (3,)), ("R_rd1", (3, 3)),
                     ("pdot_rd_a", (3,)), ("omega_rd1", (3,)))


def _check_state_ref(state, ref):
    if not isinstance(state, CooperativeState):
        raise ValueError(f"state must be a CooperativeState, got {type(state).__name__}")
    if not isinstance(ref, CooperativeReference):
        raise ValueError(f"ref must be a CooperativeReference, got {type(ref).__name__}")


def task_error(state, ref):
    """CLIK task error e = [e_a; e_r] (12, world frame), (3.24) and (3.25).

    e_a = [p_ad - p_a;  e_O(R_ad, R_a)]                          (3.24)
    e_r = [R_a p_rd^a - p_r;  R_1 e_O(R_rd^1, R_r^1)]            (3.25)

    p_rd^a is rotated into the world by the *actual* R_a, so a relative
    (grasp) specification does not depend on the absolute orientation; the
    relative orientation error is computed in frame 1, then rotated into the
    world by R_1.  Each block points from actual to desired (position: the
    displacement; orientation: sin(phi) u, see `orientation_error`).
    """
    _check_state_ref(state, ref)
    return task_error_of(state.p_a, state.R_a, state.p_r, state.R_r1, state.R_1,
                         ref.p_ad, ref.R_ad, ref.p_rd_a, ref.R_rd1)


def desired_task_velocity(state, ref, omega_a):
    """Desired task twist v_d = [v_ad; v_rd] (12, world frame), (3.27) and (3.28).

    v_ad = [pdot_ad; omega_ad]                                   (3.27)
    v_rd = [R_a pdot_rd^a + S(omega_a) R_a p_rd^a;  R_1 omega_rd^1]   (3.28)

    v_rd[:3] is d/dt (R_a p_rd^a), the rate of the desired relative position
    of (3.25) as seen with the actual absolute frame, if ``omega_a`` is the
    angular velocity of R_a; v_rd[3:] is the desired omega_2 - omega_1.

    ``omega_a`` (3, world) must be supplied by the caller, because (3.28)
    needs the absolute angular velocity while the joint velocity that
    produces it is still being computed.  docs/method.md allows either the
    desired omega_ad (``ref.v_ad[3:]``) or the previous CLIK step's
    omega_a = (omega_1 + omega_2)/2 = (J_a qdot)[3:]; the caller should state
    which one it uses.
    """
    _check_state_ref(state, ref)
    omega_a = _vector("omega_a", omega_a, 3)
    return desired_task_velocity_of(state.R_a, state.R_1, ref.v_ad, ref.p_rd_a, ref.pdot_rd_a,
                                    ref.omega_rd1, omega_a)
