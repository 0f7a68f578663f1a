"""Tests of dualarm_drake.math.cooperative (docs/method.md sections 1-3, eqs (3.1)-(3.28)).

Every expected value is computed independently of the module: rotations are
built from quaternions or an exponential map written here, the "halfway"
rotation is checked against a quaternion midpoint and an eigen-decomposition
square root, and velocities against central finite differences.  Both layers
are tested: the validating public functions and the compiled laws they call
(which the CLIK calls directly), and the compiled helpers of math/spatial.py.
"""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RotationMatrix

from dualarm_drake.math import spatial
from dualarm_drake.math.cooperative import (
    PI_MARGIN,
    CooperativeReference,
    CooperativeState,
    absolute_jacobian,
    absolute_pose,
    axis_angle,
    check_half_turn,
    desired_task_velocity,
    desired_task_velocity_of,
    orientation_error,
    relative_jacobian,
    relative_pose,
    relative_rotation_axis_angle,
    rotation_angle,
    task_error,
    task_error_of,
    task_jacobian,
    task_jacobian_from_drake,
    task_pose,
)

# ----------------------------------------------------------------------------
# independent helpers (no use of the module under test)


def quat_to_rot(q):
    """Rotation of the unit quaternion q = [w, x, y, z] (Hamilton convention)."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def axis_angle_quat(u, phi):
    u = np.asarray(u, float) / np.linalg.norm(u)
    return np.r_[np.cos(phi / 2), np.sin(phi / 2) * u]


def rot(u, phi):
    """Rot(u, phi) via quaternions (independent of the module's Rodrigues)."""
    return quat_to_rot(axis_angle_quat(u, phi))


def expm_so3(w, t=1.0):
    """exp(S(w) t) by a truncated Taylor series with scaling and squaring."""
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]], float) * t
    n = max(0, int(np.ceil(np.log2(max(np.abs(W).max(), 1e-300) / 0.1))) + 1)
    A = W / 2.0**n
    E, term = np.eye(3), np.eye(3)
    for i in range(1, 20):
        term = term @ A / i
        E = E + term
    for _ in range(n):
        E = E @ E
    return E


def vee(M):
    return np.array([M[2, 1], M[0, 2], M[1, 0]])


def angular_velocity(R_of_t, t, h=1e-5):
    """omega with dR/dt = S(omega) R, by a central difference."""
    Rdot = (R_of_t(t + h) - R_of_t(t - h)) / (2 * h)
    W = Rdot @ R_of_t(t).T
    return vee(0.5 * (W - W.T))


def derivative(f, t, h=1e-5):
    return (f(t + h) - f(t - h)) / (2 * h)


def is_rotation(R, tol=1e-12):
    return np.allclose(R.T @ R, np.eye(3), atol=tol) and np.linalg.det(R) > 0


def principal_sqrt(R):
    """Principal square root of a rotation by eigen-decomposition."""
    lam, V = np.linalg.eig(R)
    S = V @ np.diag(np.sqrt(lam.astype(complex))) @ np.linalg.inv(V)
    assert np.abs(S.imag).max() < 1e-9
    return S.real


# ----------------------------------------------------------------------------
# hypothesis strategies

unit_floats = st.floats(-1.0, 1.0, allow_nan=False)
quats = st.tuples(unit_floats, unit_floats, unit_floats, unit_floats).filter(
    lambda q: np.linalg.norm(q) > 0.2
)
rotations = quats.map(quat_to_rot)
units = st.tuples(unit_floats, unit_floats, unit_floats).filter(
    lambda u: np.linalg.norm(u) > 0.2
).map(lambda u: np.asarray(u) / np.linalg.norm(u))
vec3 = st.tuples(*[st.floats(-2.0, 2.0, allow_nan=False)] * 3).map(np.array)
angles_below_pi = st.floats(0.0, np.pi - 0.05)
seeds = st.integers(0, 2**32 - 1)

SETTINGS = settings(max_examples=60, deadline=None)


# ----------------------------------------------------------------------------
# relative_rotation_axis_angle


@SETTINGS
@given(units, angles_below_pi)
def test_axis_angle_recovers_axis_and_angle(u, theta):
    k, th = relative_rotation_axis_angle(rot(u, theta))
    assert th == pytest.approx(theta, abs=1e-9)
    assert np.linalg.norm(k) == pytest.approx(1.0)
    if theta > 1e-6:
        np.testing.assert_allclose(k, u, atol=1e-8)
    np.testing.assert_allclose(rot(k, th), rot(u, theta), atol=1e-12)


@pytest.mark.parametrize("theta", [0.0, 1e-17, 1e-12, 1e-8])
def test_axis_angle_near_identity(theta):
    R = rot([0.3, -0.2, 0.9], theta)
    k, th = relative_rotation_axis_angle(R)
    assert np.all(np.isfinite(k)) and np.linalg.norm(k) == pytest.approx(1.0)
    assert 0.0 <= th < 1e-7
    np.testing.assert_allclose(rot(k, th), R, atol=1e-15)


def test_axis_angle_identity_gives_arbitrary_unit_axis():
    k, th = relative_rotation_axis_angle(np.eye(3))
    assert th == 0.0
    np.testing.assert_array_equal(k, [1.0, 0.0, 0.0])


@pytest.mark.parametrize("theta", [np.pi, np.pi - 1e-9])
def test_axis_angle_near_pi_raises(theta):
    with pytest.raises(ValueError, match="pi"):
        relative_rotation_axis_angle(rot([0, 1, 1], theta))


def test_axis_angle_just_below_pi_is_accurate():
    u = np.array([0.0, 1.0, 1.0]) / np.sqrt(2)
    k, th = relative_rotation_axis_angle(rot(u, np.pi - 1e-3))
    assert th == pytest.approx(np.pi - 1e-3, abs=1e-10)
    np.testing.assert_allclose(k, u, atol=1e-10)


# ----------------------------------------------------------------------------
# absolute_pose / relative_pose (3.1)-(3.5)


@SETTINGS
@given(quats, units, angles_below_pi, vec3, vec3)
def test_absolute_pose_is_halfway_rotation(q1, u, theta, p1, p2):
    R1 = quat_to_rot(q1)
    R2 = R1 @ rot(u, theta)  # R1^T R2 = Rot(u, theta), u in frame 1
    p_a, R_a = absolute_pose(p1, R1, p2, R2)

    np.testing.assert_allclose(p_a, (p1 + p2) / 2, atol=1e-15)
    assert is_rotation(R_a)
    # halfway: R1^T R_a = R_a^T R2 = Rot(u, theta/2), whose square is R1^T R2
    H1 = R1.T @ R_a
    H2 = R_a.T @ R2
    np.testing.assert_allclose(H1, H2, atol=1e-12)
    np.testing.assert_allclose(H1, rot(u, theta / 2), atol=1e-12)
    np.testing.assert_allclose(H1 @ H1, R1.T @ R2, atol=1e-12)

    # independent check 1: quaternion midpoint = slerp at 1/2 (q1.q2 >= 0)
    qa = np.asarray(q1) / np.linalg.norm(q1)
    qb = quat_mul(qa, axis_angle_quat(u, theta))
    if qa @ qb < 0:
        qb = -qb
    np.testing.assert_allclose(R_a, quat_to_rot(qa + qb), atol=1e-12)

    # independent check 2: principal matrix square root (eigen-decomposition),
    # well conditioned only away from theta = 0 (repeated eigenvalue 1)
    if theta > 0.05:
        np.testing.assert_allclose(R_a, R1 @ principal_sqrt(R1.T @ R2), atol=1e-9)


@SETTINGS
@given(rotations, units, angles_below_pi, vec3, vec3)
def test_absolute_pose_symmetric_in_the_arms(R1, u, theta, p1, p2):
    R2 = R1 @ rot(u, theta)
    pa12, Ra12 = absolute_pose(p1, R1, p2, R2)
    pa21, Ra21 = absolute_pose(p2, R2, p1, R1)
    np.testing.assert_allclose(pa12, pa21, atol=1e-15)
    np.testing.assert_allclose(Ra12, Ra21, atol=1e-12)


@SETTINGS
@given(rotations, units, angles_below_pi, vec3, vec3, rotations, vec3)
def test_absolute_and_relative_pose_are_equivariant(R1, u, theta, p1, p2, Q, c):
    """Moving the pair rigidly by (Q, c) moves the absolute frame the same way
    and leaves the relative variables expressed in frames a and 1 unchanged."""
    R2 = R1 @ rot(u, theta)
    p_a, R_a = absolute_pose(p1, R1, p2, R2)
    p_r, p_r_a, R_r1 = relative_pose(p1, R1, p2, R2, R_a)
    qp1, qR1, qp2, qR2 = Q @ p1 + c, Q @ R1, Q @ p2 + c, Q @ R2
    qp_a, qR_a = absolute_pose(qp1, qR1, qp2, qR2)
    np.testing.assert_allclose(qp_a, Q @ p_a + c, atol=1e-12)
    np.testing.assert_allclose(qR_a, Q @ R_a, atol=1e-12)
    qp_r, qp_r_a, qR_r1 = relative_pose(qp1, qR1, qp2, qR2, qR_a)
    np.testing.assert_allclose(qp_r, Q @ p_r, atol=1e-12)
    np.testing.assert_allclose(qp_r_a, p_r_a, atol=1e-12)
    np.testing.assert_allclose(qR_r1, R_r1, atol=1e-12)


def test_relative_pose_values():
    R1 = rot([1, 2, 3], 0.7)
    R2 = rot([-1, 0, 2], 1.1)
    p1, p2 = np.array([0.1, 0.2, 0.3]), np.array([0.5, -0.4, 0.9])
    R_a = rot([0, 0, 1], 0.5)  # any rotation is accepted for R_Wa
    p_r, p_r_a, R_r1 = relative_pose(p1, R1, p2, R2, R_a)
    np.testing.assert_allclose(p_r, [0.4, -0.6, 0.6], atol=1e-15)
    np.testing.assert_allclose(R_a @ p_r_a, p_r, atol=1e-15)
    np.testing.assert_allclose(R1 @ R_r1, R2, atol=1e-15)


def test_state_from_grasp_poses_matches_functions():
    R1, R2 = rot([1, 2, 3], 0.7), rot([-1, 0, 2], 1.1)
    p1, p2 = np.array([0.1, 0.2, 0.3]), np.array([0.5, -0.4, 0.9])
    s = CooperativeState.from_grasp_poses(p1, R1, p2, R2)
    p_a, R_a = absolute_pose(p1, R1, p2, R2)
    p_r, p_r_a, R_r1 = relative_pose(p1, R1, p2, R2, R_a)
    for got, want in [(s.p_a, p_a), (s.R_a, R_a), (s.p_r, p_r), (s.p_r_a, p_r_a),
                      (s.R_r1, R_r1), (s.R_1, R1)]:
        np.testing.assert_allclose(got, want, atol=1e-15)
    # immutable and not aliasing the caller's arrays
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.p_a = p1
    with pytest.raises(ValueError):
        s.R_1[0, 0] = 5.0
    R1[0, 0] = 5.0
    assert s.R_1[0, 0] != 5.0


# ----------------------------------------------------------------------------
# orientation_error (3.24)


def e_O_by_columns(R_d, R):
    """The chapter's definition, literally: 1/2 sum_i R[:, i] x R_d[:, i]."""
    return 0.5 * sum(np.cross(R[:, i], R_d[:, i]) for i in range(3))


@SETTINGS
@given(rotations)
def test_orientation_error_zero_at_target(R):
    np.testing.assert_allclose(orientation_error(R, R), np.zeros(3), atol=1e-15)


@SETTINGS
@given(rotations, rotations)
def test_orientation_error_matches_column_definition(R_d, R):
    np.testing.assert_allclose(orientation_error(R_d, R), e_O_by_columns(R_d, R), atol=1e-14)


@SETTINGS
@given(rotations, units, st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3))
def test_orientation_error_closed_form(R, u, phi):
    """R_d = Rot(u, phi) R (u in world)  =>  e_O = sin(phi) u.

    Derivation: n_d = Q n etc. with Q = cos I + sin S(u) + (1 - cos) u u^T;
    sum_i r_i x (Q r_i): the cos term gives 0, the sin term
    sin sum_i (u |r_i|^2 - r_i (r_i.u)) = 2 sin u, the last
    (1 - cos) (sum_i (u.r_i) r_i) x u = (1 - cos) u x u = 0.
    Equivalently R_d = R Rot(u_1, phi) gives sin(phi) R u_1.
    """
    R_d = rot(u, phi) @ R
    np.testing.assert_allclose(orientation_error(R_d, R), np.sin(phi) * u, atol=1e-12)
    u_1 = R.T @ u  # same rotation written as a body-frame axis
    np.testing.assert_allclose(
        orientation_error(R @ rot(u_1, phi), R), np.sin(phi) * u, atol=1e-12
    )


@SETTINGS
@given(rotations, units, st.floats(-1e-2, 1e-2))
def test_orientation_error_is_small_angle_rotation_vector(R, u, phi):
    e = orientation_error(rot(u, phi) @ R, R)
    # |sin(phi) - phi| <= |phi|^3 / 6
    assert np.linalg.norm(e - phi * u) <= abs(phi) ** 3 / 6 + 1e-15


def test_orientation_error_points_towards_desired():
    """A small step along e_O reduces the error (the CLIK sign convention)."""
    R = rot([0.2, 0.5, -1.0], 0.8)
    R_d = rot([1.0, -1.0, 0.3], 0.6) @ R
    e = orientation_error(R_d, R)
    R_step = expm_so3(e, 1e-2) @ R
    assert np.linalg.norm(orientation_error(R_d, R_step)) < np.linalg.norm(e)


# ----------------------------------------------------------------------------
# differential kinematics (3.7)-(3.19) against finite differences


def rigid_like_motion(R1_0, w1, k, theta0, p1_0, v1, a1, p2_0, v2, a2, theta_rate=0.0):
    """Grasp-frame trajectories with a relative axis k fixed in frame 1:
    R1(t) = exp(S(w1) t) R1_0, R2(t) = R1(t) Rot(k, theta0 + theta_rate t),
    p_i(t) quadratic.  Returns (pose(t), omega1, omega2(t), pdot1(t), pdot2(t))."""

    def R1(t):
        return expm_so3(w1, t) @ R1_0

    def R2(t):
        return R1(t) @ rot(k, theta0 + theta_rate * t)

    def p1(t):
        return p1_0 + v1 * t + a1 * t * t

    def p2(t):
        return p2_0 + v2 * t + a2 * t * t

    def pose(t):
        return p1(t), R1(t), p2(t), R2(t)

    def omega2(t):
        return w1 + theta_rate * (R1(t) @ k)

    return pose, w1, omega2, (lambda t: v1 + 2 * a1 * t), (lambda t: v2 + 2 * a2 * t)


motion_args = st.tuples(
    rotations, vec3, units, st.floats(0.0, np.pi - 0.3), vec3, vec3, vec3, vec3, vec3, vec3,
    st.floats(-1.0, 1.0), st.floats(0.0, 0.2),
)


@SETTINGS
@given(motion_args)
def test_absolute_velocity_matches_finite_differences(args):
    """With k fixed in frame 1, v_a = (v1 + v2)/2 (3.7), (3.10) exactly."""
    *margs, theta_rate, t = args
    pose, w1, omega2, pd1, pd2 = rigid_like_motion(*margs, theta_rate=theta_rate)

    def p_a(s):
        return absolute_pose(*pose(s))[0]

    def R_a(s):
        return absolute_pose(*pose(s))[1]

    np.testing.assert_allclose(derivative(p_a, t), (pd1(t) + pd2(t)) / 2, atol=1e-7)
    np.testing.assert_allclose(angular_velocity(R_a, t), (w1 + omega2(t)) / 2, atol=1e-6)


@SETTINGS
@given(motion_args)
def test_relative_position_rate_identity_3_12(args):
    """pdot_r = R_a pdot_r^a + S(omega_a) R_a p_r^a with omega_a = (omega1 + omega2)/2."""
    *margs, theta_rate, t = args
    pose, w1, omega2, pd1, pd2 = rigid_like_motion(*margs, theta_rate=theta_rate)

    def rel(s):
        p1, R1, p2, R2 = pose(s)
        return relative_pose(p1, R1, p2, R2, absolute_pose(p1, R1, p2, R2)[1])

    _, R_a = absolute_pose(*pose(t))
    p_r, p_r_a, _ = rel(t)
    pdot_r = derivative(lambda s: rel(s)[0], t)
    pdot_r_a = derivative(lambda s: rel(s)[1], t)
    omega_a = (w1 + omega2(t)) / 2
    np.testing.assert_allclose(pdot_r, pd2(t) - pd1(t), atol=1e-7)
    np.testing.assert_allclose(
        pdot_r, R_a @ pdot_r_a + np.cross(omega_a, R_a @ p_r_a), atol=1e-6
    )
    # relative angular velocity: dR_r1/dt = S(R1^T (omega2 - omega1)) R_r1
    R1 = pose(t)[1]
    np.testing.assert_allclose(
        angular_velocity(lambda s: rel(s)[2], t), R1.T @ (omega2(t) - w1), atol=1e-6
    )


def test_omega_a_is_not_the_rate_of_R_a_when_the_relative_axis_moves():
    """docs/method.md section 2 caveat: with a relative axis k varying in frame 1,
    (omega1 + omega2)/2 is the chapter's definition, not the angular velocity
    of R_a in (3.2).  Documents the size of the discrepancy."""
    R1_0, R2_0 = rot([1, 0, 0], 0.3), rot([0, 1, 0], 1.2)
    w1, w2 = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.5, 0.0])

    def R_a(t):
        return absolute_pose(np.zeros(3), expm_so3(w1, t) @ R1_0,
                             np.zeros(3), expm_so3(w2, t) @ R2_0)[1]

    true_omega = angular_velocity(R_a, 0.0)
    chapter_omega = (w1 + w2) / 2
    gap = np.linalg.norm(true_omega - chapter_omega)
    print(f"\n|omega(R_a) - (w1+w2)/2| = {gap:.4f} rad/s "
          f"(|w2 - w1| = {np.linalg.norm(w2 - w1):.4f})")
    assert gap > 1e-2
    # and the finite difference itself is accurate enough to trust the gap
    assert np.linalg.norm(angular_velocity(R_a, 0.0, h=1e-4) - true_omega) < 1e-6


# ----------------------------------------------------------------------------
# Jacobians (3.17), (3.19)


@SETTINGS
@given(seeds)
def test_jacobians_map_joint_rates_to_absolute_and_relative_twists(seed):
    rng = np.random.default_rng(seed)
    J1, J2 = rng.standard_normal((6, 7)), rng.standard_normal((6, 7))
    qd = rng.standard_normal(14)
    v1, v2 = J1 @ qd[:7], J2 @ qd[7:]
    J_a, J_r, J = absolute_jacobian(J1, J2), relative_jacobian(J1, J2), task_jacobian(J1, J2)
    assert J_a.shape == J_r.shape == (6, 14) and J.shape == (12, 14)
    np.testing.assert_allclose(J_a @ qd, (v1 + v2) / 2, atol=1e-12)
    np.testing.assert_allclose(J_r @ qd, v2 - v1, atol=1e-12)
    np.testing.assert_array_equal(J, np.vstack([J_a, J_r]))


# ----------------------------------------------------------------------------
# task_error (3.24), (3.25)


def some_state(Q=None, c=None):
    Q = np.eye(3) if Q is None else Q
    c = np.zeros(3) if c is None else c
    R1 = Q @ rot([0.3, 1.0, -0.4], 0.9)
    R2 = Q @ rot([-1.0, 0.2, 0.5], 2.0)
    p1 = Q @ np.array([0.4, -0.3, 0.8]) + c
    p2 = Q @ np.array([0.5, 0.35, 0.7]) + c
    return CooperativeState.from_grasp_poses(p1, R1, p2, R2), (p1, R1, p2, R2)


def ref_like(state, **changes):
    fields = dict(p_ad=state.p_a, R_ad=state.R_a, v_ad=np.zeros(6), p_rd_a=state.p_r_a,
                  R_rd1=state.R_r1, pdot_rd_a=np.zeros(3), omega_rd1=np.zeros(3))
    fields.update(changes)
    return CooperativeReference(**fields)


def test_task_error_zero_at_reference():
    s, _ = some_state()
    np.testing.assert_allclose(task_error(s, ref_like(s)), np.zeros(12), atol=1e-15)
    np.testing.assert_allclose(task_error(s, CooperativeReference.from_state(s)),
                               np.zeros(12), atol=1e-15)


def test_task_error_signs():
    s, (p1, R1, p2, R2) = some_state()
    d = np.array([0.01, -0.02, 0.03])
    u = np.array([1.0, 2.0, -2.0]) / 3.0
    phi = 0.4

    e = task_error(s, ref_like(s, p_ad=s.p_a + d))
    np.testing.assert_allclose(e, np.r_[d, np.zeros(9)], atol=1e-15)

    e = task_error(s, ref_like(s, R_ad=rot(u, phi) @ s.R_a))
    np.testing.assert_allclose(e, np.r_[0, 0, 0, np.sin(phi) * u, np.zeros(6)], atol=1e-12)

    # desired relative position displaced by d (world) => e_r[:3] = d
    e = task_error(s, ref_like(s, p_rd_a=s.p_r_a + s.R_a.T @ d))
    np.testing.assert_allclose(e, np.r_[np.zeros(6), d, np.zeros(3)], atol=1e-15)

    # desired: arm 2 rotated by phi about world u => e_r[3:] = sin(phi) u
    R_rd1 = R1.T @ rot(u, phi) @ R2
    e = task_error(s, ref_like(s, R_rd1=R_rd1))
    np.testing.assert_allclose(e, np.r_[np.zeros(9), np.sin(phi) * u], atol=1e-12)


@SETTINGS
@given(rotations, vec3)
def test_relative_error_independent_of_absolute_orientation(Q, c):
    """The grasp specification (p_rd^a, R_rd^1) taken from one configuration
    gives e_r = 0 after the pair is moved rigidly anywhere."""
    s0, _ = some_state()
    s, _ = some_state(Q, c)
    ref = CooperativeReference(p_ad=np.zeros(3), R_ad=np.eye(3), v_ad=np.zeros(6),
                               p_rd_a=s0.p_r_a, R_rd1=s0.R_r1,
                               pdot_rd_a=np.zeros(3), omega_rd1=np.zeros(3))
    e = task_error(s, ref)
    np.testing.assert_allclose(e[6:], np.zeros(6), atol=1e-12)
    np.testing.assert_allclose(e[:3], -s.p_a, atol=1e-15)


# ----------------------------------------------------------------------------
# desired_task_velocity (3.27), (3.28)


@SETTINGS
@given(motion_args, vec3, vec3, vec3, rotations, vec3, st.floats(0.0, 0.2))
def test_desired_relative_velocity_is_rate_of_desired_relative_pose(
    args, b0, b1, b2, Rrd_0, w_rd, t
):
    """(3.28) is what makes the position part of e_r of (3.25) satisfy
    de/dt = v_rd - pdot_r: v_rd[:3] = d/dt (R_a(t) p_rd^a(t)) with R_a the
    actual absolute orientation and omega_a its angular velocity (here exact,
    because the relative axis is fixed in frame 1); v_rd[3:] = R1 omega_rd^1 is
    the world angular velocity of R1(t) R_rd^1(t) minus omega_1."""
    *margs, theta_rate, _ = args
    pose, w1, omega2, _, _ = rigid_like_motion(*margs, theta_rate=theta_rate)

    def p_rd_a(s):
        return b0 + b1 * s + b2 * s * s

    def R_rd1(s):
        return expm_so3(w_rd, s) @ Rrd_0  # dR/dt = S(w_rd) R: omega_rd1 = w_rd

    def state(s):
        return CooperativeState.from_grasp_poses(*pose(s))

    st_t = state(t)
    ref = CooperativeReference(
        p_ad=np.zeros(3), R_ad=np.eye(3), v_ad=np.arange(6.0),
        p_rd_a=p_rd_a(t), R_rd1=R_rd1(t), pdot_rd_a=b1 + 2 * b2 * t, omega_rd1=w_rd,
    )
    omega_a = (w1 + omega2(t)) / 2
    v_d = desired_task_velocity(st_t, ref, omega_a)
    np.testing.assert_array_equal(v_d[:6], np.arange(6.0))
    np.testing.assert_allclose(
        v_d[6:9], derivative(lambda s: state(s).R_a @ p_rd_a(s), t), atol=1e-6
    )
    R2d = lambda s: state(s).R_1 @ R_rd1(s)  # noqa: E731
    np.testing.assert_allclose(v_d[9:], angular_velocity(R2d, t) - w1, atol=1e-6)

    # closing the loop: with the reference tracked exactly at t (p_r = R_a p_rd^a),
    # e_r[:3] stays zero to first order iff pdot_r = v_rd[:3]
    e_pos = lambda s: task_error(state(s), CooperativeReference(  # noqa: E731
        p_ad=np.zeros(3), R_ad=np.eye(3), v_ad=np.zeros(6), p_rd_a=p_rd_a(s),
        R_rd1=R_rd1(s), pdot_rd_a=np.zeros(3), omega_rd1=np.zeros(3)))[6:9]
    pdot_r = derivative(lambda s: state(s).p_r, t)
    np.testing.assert_allclose(derivative(e_pos, t), v_d[6:9] - pdot_r, atol=1e-6)


def test_desired_velocity_uses_the_given_omega_a():
    s, _ = some_state()
    ref = ref_like(s, p_rd_a=np.array([0.2, 0.0, 0.0]))
    w = np.array([0.0, 0.0, 1.0])
    v0 = desired_task_velocity(s, ref, np.zeros(3))
    v1 = desired_task_velocity(s, ref, w)
    np.testing.assert_allclose(v0, np.zeros(12), atol=1e-15)
    np.testing.assert_allclose(v1[6:9], np.cross(w, s.R_a @ ref.p_rd_a), atol=1e-15)
    np.testing.assert_allclose(np.r_[v1[:6], v1[9:]], np.zeros(9), atol=1e-15)


# ----------------------------------------------------------------------------
# input validation


# ----------------------------------------------------------------------------
# rotation_angle


def drake_angle(R):
    """The angle of R by Drake's RotationMatrix -> AngleAxis (through its quaternion)."""
    return RotationMatrix(R).ToAngleAxis().angle()


@pytest.mark.parametrize("theta", [0.0, 1e-15, 1e-9, 1e-5, 0.3, 1.0, 2.5, np.pi - 1e-4, np.pi - 1e-8,
                                   np.pi - 1e-12, np.pi])
def test_rotation_angle_matches_drake_near_0_and_pi(theta):
    rng = np.random.default_rng(7)
    for _ in range(20):
        R = rot(rng.normal(size=3), theta)
        assert rotation_angle(R) == pytest.approx(drake_angle(R), rel=1e-12, abs=1e-15)
        assert rotation_angle(R) == pytest.approx(theta, rel=1e-12, abs=1e-15)


@SETTINGS
@given(rotations)
def test_rotation_angle_matches_drake_on_random_rotations(R):
    assert rotation_angle(R) == pytest.approx(drake_angle(R), rel=1e-12, abs=1e-14)


def test_rotation_angle_small_angles_keep_their_digits():
    # arccos((trace R - 1)/2) returns 0 for theta = 1e-9 (1 - theta^2/2 rounds to 1)
    R = rot([0.3, -0.5, 0.8], 1e-9)
    assert np.arccos(0.5 * (np.trace(R) - 1.0)) == 0.0
    assert rotation_angle(R) == pytest.approx(1e-9, rel=1e-9)


@pytest.mark.parametrize("R, match", [(np.eye(3)[:2], "R must have shape"), (2 * np.eye(3), "R is not orthonormal"),
                                      (-np.eye(3), "R is a reflection")])
def test_rotation_angle_rejects_what_is_no_rotation(R, match):
    with pytest.raises(ValueError, match=match):
        rotation_angle(R)

R_GOOD = rot([1, 1, 0], 0.3)
P_GOOD = np.array([0.1, 0.2, 0.3])


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: absolute_pose(np.zeros(2), R_GOOD, P_GOOD, R_GOOD), "p_W1"),
        (lambda: absolute_pose(P_GOOD, R_GOOD, [0, np.nan, 0], R_GOOD), "p_W2"),
        (lambda: absolute_pose(P_GOOD, np.ones((3, 3)), P_GOOD, R_GOOD), "R_W1"),
        (lambda: absolute_pose(P_GOOD, R_GOOD, P_GOOD, -R_GOOD), "R_W2"),
        (lambda: absolute_pose(P_GOOD, R_GOOD, P_GOOD, R_GOOD @ rot([0, 0, 1], np.pi)),
         "R_W1\\^T R_W2"),
        (lambda: relative_pose(P_GOOD, R_GOOD, P_GOOD, R_GOOD, np.eye(4)), "R_Wa"),
        (lambda: relative_rotation_axis_angle(np.eye(3)[:2]), "R_12"),
        (lambda: orientation_error(np.full((3, 3), np.inf), R_GOOD), "R_d"),
        (lambda: orientation_error(R_GOOD, 2 * R_GOOD), "R is"),
        (lambda: absolute_jacobian(np.zeros((7, 6)), np.zeros((6, 7))), "J_WG1"),
        (lambda: relative_jacobian(np.zeros((6, 7)), np.zeros((5, 7))), "J_WG2"),  # (6 x 8 is an 8-joint arm's)
        (lambda: task_jacobian(np.zeros((6, 7)), np.full((6, 7), np.nan)), "J_WG2"),
        (lambda: CooperativeState.from_grasp_poses(P_GOOD, R_GOOD, P_GOOD[:2], R_GOOD), "p_W2"),
        (lambda: CooperativeState(P_GOOD, R_GOOD, P_GOOD, P_GOOD, R_GOOD, np.eye(2)), "R_1"),
        (lambda: ref_like(some_state()[0], v_ad=np.zeros(3)), "v_ad"),
        (lambda: ref_like(some_state()[0], R_rd1=2 * np.eye(3)), "R_rd1"),
        (lambda: ref_like(some_state()[0], omega_rd1=[0, 0, np.inf]), "omega_rd1"),
        (lambda: task_error(some_state()[0], "ref"), "ref"),
        (lambda: task_error(None, ref_like(some_state()[0])), "state"),
        (lambda: desired_task_velocity(some_state()[0], ref_like(some_state()[0]), [0, 0]),
         "omega_a"),
    ],
)
def test_bad_inputs_raise_value_error_naming_the_argument(call, name):
    with pytest.raises(ValueError, match=f"^{name}"):
        call()


def test_grasp_poses_from_task_inverts_the_task_variables():
    """From random grasp poses to task variables (3.1)-(3.5) and back."""
    from dualarm_drake.math.cooperative import grasp_poses_from_task

    rng = np.random.default_rng(3)
    for _ in range(50):
        p1, p2 = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        R1 = _random_rotation_for_inverse(rng)
        R2 = _random_rotation_for_inverse(rng, near=R1)
        s = CooperativeState.from_grasp_poses(p1, R1, p2, R2)
        (q1, S1), (q2, S2) = grasp_poses_from_task(s.p_a, s.R_a, s.p_r_a, s.R_r1)
        np.testing.assert_allclose(q1, p1, atol=1e-12)
        np.testing.assert_allclose(q2, p2, atol=1e-12)
        np.testing.assert_allclose(S1, R1, atol=1e-12)
        np.testing.assert_allclose(S2, R2, atol=1e-12)


def _random_rotation_for_inverse(rng, near=None):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    if near is None:
        return R
    # A relative rotation of less than ~2.5 rad keeps theta away from pi.
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0, 2.5)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return near @ (np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K)


# ----------------------------------------------------------------------------
# the compiled laws and spatial helpers (the layer the CLIK calls)



@SETTINGS
@given(vec3, vec3, rotations, rotations)
def test_spatial_helpers_match_numpy(x, y, R, Q):
    np.testing.assert_allclose(spatial.skew(x) @ y, np.cross(x, y), atol=1e-14)
    np.testing.assert_allclose(spatial.skew(x), -spatial.skew(x).T, atol=0)
    np.testing.assert_allclose(spatial.vee(spatial.skew(x)), x, atol=0)
    M = R + 0.3 * np.outer(x, y)  # vee takes the skew part (M - M^T)/2
    np.testing.assert_allclose(spatial.skew(spatial.vee(M)), 0.5 * (M - M.T), atol=1e-15)
    np.testing.assert_allclose(spatial.rotate(R, x), R @ x, atol=1e-15)
    np.testing.assert_allclose(spatial.rotate(R.T, x), R.T @ x, atol=1e-15)
    np.testing.assert_allclose(spatial.compose(R, Q), R @ Q, atol=1e-15)
    np.testing.assert_allclose(spatial.compose(R.T, Q), R.T @ Q, atol=1e-15)


def test_drake_to_linear_first():
    J = np.asfortranarray(np.arange(6 * 14, dtype=float).reshape(6, 14))  # Drake returns column-major
    np.testing.assert_array_equal(spatial.drake_to_linear_first(J), np.vstack([J[3:6], J[0:3]]))
    V = np.arange(6.0)
    np.testing.assert_array_equal(spatial.drake_to_linear_first(V), [3, 4, 5, 0, 1, 2])


def test_task_jacobian_from_drake():
    """From Drake's layout (6x14, [w; v], each arm zero in the other's columns) to (3.17), (3.19)."""
    rng = np.random.default_rng(11)
    Jd1, Jd2 = np.zeros((6, 14)), np.zeros((6, 14))
    Jd1[:, :7], Jd2[:, 7:] = rng.standard_normal((6, 7)), rng.standard_normal((6, 7))
    J1, J2 = np.r_[Jd1[3:6, :7], Jd1[0:3, :7]], np.r_[Jd2[3:6, 7:], Jd2[0:3, 7:]]
    expected = np.block([[0.5 * J1, 0.5 * J2], [-J1, J2]])
    np.testing.assert_array_equal(task_jacobian_from_drake(np.asfortranarray(Jd1), np.asfortranarray(Jd2)), expected)
    np.testing.assert_array_equal(task_jacobian(J1, J2), expected)


@pytest.mark.parametrize("theta", [0.0, 1e-12, 1e-9, 1e-4, 0.5, 2.0, 3.1, np.pi - 1e-4])
def test_task_pose_synthetic_relative_angles(theta):
    """task_pose (3.1)-(3.5) with R_r^1 = Rot(u, theta): theta exactly, R_a halfway against the
    quaternion midpoint, p_a, p_r, p_r^a, R_r^1."""
    rng = np.random.default_rng(12)
    qa = rng.standard_normal(4)
    qa /= np.linalg.norm(qa)
    u = rng.standard_normal(3)
    R1 = quat_to_rot(qa)
    R2 = R1 @ rot(u, theta)
    p1, p2 = rng.standard_normal(3), rng.standard_normal(3)
    p_a, R_a, p_r, p_r_a, R_r1, th = task_pose(p1, R1, p2, R2)
    assert abs(th - theta) < 1e-12
    qb = quat_mul(qa, axis_angle_quat(u, theta))
    if qa @ qb < 0:
        qb = -qb
    np.testing.assert_allclose(R_a, quat_to_rot(qa + qb), atol=1e-12)
    np.testing.assert_allclose(R1.T @ R_a, R_a.T @ R2, atol=1e-12)
    np.testing.assert_allclose(p_a, 0.5 * (p1 + p2), atol=1e-15)
    np.testing.assert_allclose(p_r, p2 - p1, atol=1e-15)
    np.testing.assert_allclose(R_a @ p_r_a, p2 - p1, atol=1e-14)
    np.testing.assert_allclose(R_r1, R1.T @ R2, atol=1e-15)


@pytest.mark.parametrize("gap, raises", [(0.5 * PI_MARGIN, True), (2.0 * PI_MARGIN, False)])
def test_half_turn_check(gap, raises):
    """axis_angle returns the angle up to pi; check_half_turn rejects it within PI_MARGIN of pi."""
    R = rot([0.3, -1.0, 0.2], np.pi - gap)
    _, theta = axis_angle(R)
    assert theta == pytest.approx(np.pi - gap, abs=1e-10)
    if raises:
        with pytest.raises(ValueError, match="^R_W1\\^T R_W2: relative rotation angle"):
            check_half_turn(theta, "R_W1^T R_W2")
    else:
        assert check_half_turn(theta, "R_W1^T R_W2") == theta


def test_laws_against_the_chapter_formulas():
    """task_error_of, desired_task_velocity_of on arbitrary arrays (not from a state):
    (3.24), (3.25), (3.27), (3.28) with e_O by columns and the cross product."""
    rng = np.random.default_rng(13)
    R_a, R_r1, R_1, R_ad, R_rd1 = (quat_to_rot(rng.standard_normal(4)) for _ in range(5))
    p_a, p_r, p_ad, p_rd_a, pdot, w_rd, w_a = (rng.standard_normal(3) for _ in range(7))
    v_ad = rng.standard_normal(6)
    e = task_error_of(p_a, R_a, p_r, R_r1, R_1, p_ad, R_ad, p_rd_a, R_rd1)
    np.testing.assert_allclose(e, np.r_[p_ad - p_a, e_O_by_columns(R_ad, R_a), R_a @ p_rd_a - p_r,
                                        R_1 @ e_O_by_columns(R_rd1, R_r1)], atol=1e-14)
    v = desired_task_velocity_of(R_a, R_1, v_ad, p_rd_a, pdot, w_rd, w_a)
    np.testing.assert_allclose(v, np.r_[v_ad, R_a @ pdot + np.cross(w_a, R_a @ p_rd_a), R_1 @ w_rd], atol=1e-14)


def test_laws_run_as_plain_numpy():
    """Each compiled law's source is plain numpy: its .py_func gives the compiled result."""
    rng = np.random.default_rng(14)
    R1, R2 = quat_to_rot(rng.standard_normal(4)), quat_to_rot(rng.standard_normal(4))
    p1, p2 = rng.standard_normal(3), rng.standard_normal(3)
    for a, b in zip(task_pose(p1, R1, p2, R2), task_pose.py_func(p1, R1, p2, R2)):
        np.testing.assert_allclose(a, b, atol=1e-15)
    Jd1, Jd2 = rng.standard_normal((6, 14)), rng.standard_normal((6, 14))
    np.testing.assert_allclose(task_jacobian_from_drake(Jd1, Jd2), task_jacobian_from_drake.py_func(Jd1, Jd2))
