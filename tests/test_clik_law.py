"""Tests of dualarm_drake.systems.clik_law: the compiled CLIK step (3.20).

Every expected value is computed here, independently of the package: the task
Jacobian from Drake's Jacobians with the row permutation and the blocks of
(3.17), (3.19) written out; the task pose with Drake's AngleAxis (quaternion
based) for the half rotation of (3.2); e_O by the column cross products of
(3.24); (3.20) by np.linalg.solve and np.linalg.pinv; singular values by
np.linalg.svd; the joint-limit criterion's gradient by finite differences; and
statements of the damping rule (its value at 0, continuity at the threshold).
"""

import math

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable

from dualarm_drake.math.cooperative import PI_MARGIN, CooperativeReference, CooperativeState
from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.station import MakeDualArmStation, StationConfig
from dualarm_drake.systems.clik_law import (
    CLIK_LAW,
    CLIK_TICK,
    NULL_SPACE_CRITERIA,
    SIGMA_RTOL,
    ClikStatus,
    absolute_angular_velocity,
    clik_joint_velocity,
    clik_law,
    clik_tick,
    damping_lambda2,
    first_outside,
    new_tick,
    null_space_attractor,
    sigma_min_of_gram,
    spd_solve,
    weyl_certifies,
)
from dualarm_drake.systems.reference_ports import stack_reference

SEED = 20250612
LIN_FIRST = [3, 4, 5, 0, 1, 2]  # Drake [w; v] rows -> [v; w]

# ----------------------------------------------------------------------------
# independent helpers


def rot(k, angle):
    """Rot(k, angle) by Drake's AngleAxis."""
    k = np.asarray(k, dtype=float)
    return RotationMatrix(AngleAxis(angle, k / np.linalg.norm(k))).matrix()


def random_unit(rng):
    u = rng.standard_normal(3)
    return u / np.linalg.norm(u)


def random_rotation(rng):
    return rot(random_unit(rng), rng.uniform(0.2, 3.0))


def pose34(R, p):
    """[R | p] laid out like RigidTransform.GetAsMatrix34() (column-major)."""
    return np.asfortranarray(np.column_stack([R, p]))


def e_O(R_d, R):
    """(3.24) literally: 1/2 sum_i R[:, i] x R_d[:, i]."""
    return 0.5 * sum(np.cross(R[:, i], R_d[:, i]) for i in range(3))


def task_J(Jd1, Jd2):
    """[J_a; J_r] of (3.17), (3.19) from the 6x7 arm blocks of Drake's Jacobians."""
    J1, J2 = Jd1[LIN_FIRST][:, :7], Jd2[LIN_FIRST][:, 7:]
    return np.block([[0.5 * J1, 0.5 * J2], [-J1, J2]])


def task_state(X1, X2):
    """(p_a, R_a, p_r, R_r1, R_1, theta) of (3.1)-(3.5); the half rotation by Drake's AngleAxis."""
    R1, p1, R2, p2 = X1[:, :3], X1[:, 3], X2[:, :3], X2[:, 3]
    R_r1 = R1.T @ R2
    aa = RotationMatrix(R_r1).ToAngleAxis()
    R_a = R1 @ RotationMatrix(AngleAxis(0.5 * aa.angle(), aa.axis())).matrix()
    return 0.5 * (p1 + p2), R_a, p2 - p1, R_r1, R1, aa.angle()


def task_error(state, ref):
    p_a, R_a, p_r, R_r1, R_1, _ = state
    return np.r_[ref.p_ad - p_a, e_O(ref.R_ad, R_a), R_a @ ref.p_rd_a - p_r, R_1 @ e_O(ref.R_rd1, R_r1)]


def desired_velocity(state, ref, omega_a):
    _, R_a, _, _, R_1, _ = state
    return np.r_[ref.v_ad, R_a @ ref.pdot_rd_a + np.cross(omega_a, R_a @ ref.p_rd_a), R_1 @ ref.omega_rd1]


def dls_step(J, x, lambda2, qdot_0):
    """(3.20) with J# = J^T (J J^T + lambda^2 I)^-1, by np.linalg.solve."""
    return qdot_0 + J.T @ np.linalg.solve(J @ J.T + lambda2 * np.eye(12), x - J @ qdot_0)


def w_joint_limits(q, lo, hi):
    return -np.sum(((q - 0.5 * (lo + hi)) / (hi - lo)) ** 2) / (2 * q.size)


def matrix_with_singular_values(rng, s, shape=(12, 14)):
    U, _ = np.linalg.qr(rng.standard_normal((shape[0], shape[0])))
    V, _ = np.linalg.qr(rng.standard_normal((shape[1], shape[1])))
    return U @ np.diag(s) @ V[:, : shape[0]].T


def random_spd(rng, n, cond):
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A = Q @ np.diag(np.logspace(0.0, math.log10(cond), n)) @ Q.T
    return 0.5 * (A + A.T)


# ----------------------------------------------------------------------------
# fixtures: the control model at configurations near the station's q0


@pytest.fixture(scope="module")
def model():
    return ControlModel()


@pytest.fixture(scope="module")
def q0():
    return MakeDualArmStation(StationConfig()).q0


class Kin:
    """What the tick takes from Drake at q: Jacobians (6x14, [w; v]) and 3x4 poses."""

    def __init__(self, model, q):
        plant, W = model.plant, model.plant.world_frame()
        c = model.CreateDefaultContext()
        plant.SetPositions(c, q)
        kV = JacobianWrtVariable.kV
        self.q = np.asarray(q, dtype=float)
        self.Jd1 = plant.CalcJacobianSpatialVelocity(c, kV, model.G1, np.zeros(3), W, W)
        self.Jd2 = plant.CalcJacobianSpatialVelocity(c, kV, model.G2, np.zeros(3), W, W)
        self.X1 = model.G1.CalcPoseInWorld(c).GetAsMatrix34()
        self.X2 = model.G2.CalcPoseInWorld(c).GetAsMatrix34()
        self.J = task_J(self.Jd1, self.Jd2)
        self.state = task_state(self.X1, self.X2)

    def tick(self, reference, law, tick, omega_previous=None):
        omega_previous = np.zeros(3) if omega_previous is None else omega_previous
        return clik_tick(self.Jd1, self.Jd2, self.X1, self.X2, reference, omega_previous, self.q, law, tick)


def perturbed(model, q, rng, scale):
    q = q + scale * rng.standard_normal(14)
    assert np.all((q > model.q_lower) & (q < model.q_upper))
    return q


class Case:
    """A configuration near q0 and a moving reference from a perturbed state."""

    def __init__(self, model, q0, seed):
        rng = np.random.default_rng(seed)
        self.kin = Kin(model, perturbed(model, q0, rng, 0.05))
        p_a, R_a, p_r, R_r1, _, _ = Kin(model, perturbed(model, self.kin.q, rng, 0.05)).state
        self.ref = CooperativeReference(
            p_ad=p_a + 0.01 * rng.standard_normal(3), R_ad=R_a, v_ad=rng.standard_normal(6),
            p_rd_a=R_a.T @ p_r, R_rd1=R_r1, pdot_rd_a=rng.standard_normal(3), omega_rd1=rng.standard_normal(3),
        )
        self.reference = stack_reference(self.ref)
        self.K = rng.uniform(5.0, 60.0, 12)
        self.q_lower = np.asarray(model.q_lower, dtype=float)
        self.q_upper = np.asarray(model.q_upper, dtype=float)
        self.q_posture = q0.copy()
        self.k_null = 2.5

    def qdot_0(self, criterion):
        q, lo, hi = self.kin.q, self.q_lower, self.q_upper
        if criterion == "joint_limits":  # k_null grad w, central differences
            return self.k_null * np.array(
                [(w_joint_limits(q + 1e-6 * e, lo, hi) - w_joint_limits(q - 1e-6 * e, lo, hi)) / 2e-6
                 for e in np.eye(14)])
        if criterion == "posture":
            return self.k_null * (self.q_posture - q)
        return np.zeros(14)

    def law(self, criterion="joint_limits", sigma_threshold=0.05, lambda_max=0.1, previous=False, dt=0.001,
            q_lower=None, q_upper=None):
        lo = self.q_lower if q_lower is None else q_lower
        hi = self.q_upper if q_upper is None else q_upper
        null_space = null_space_attractor(criterion, self.k_null, self.q_lower, self.q_upper, self.q_posture)
        return clik_law(self.K, null_space, lo, hi, dt, sigma_threshold, lambda_max, previous)


@pytest.fixture(scope="module")
def case(model, q0):
    return Case(model, q0, SEED)


# ----------------------------------------------------------------------------
# construction: null-space attractor, records


@pytest.mark.parametrize("criterion", NULL_SPACE_CRITERIA)
def test_null_space_attractor(case, criterion):
    """gain * (target - q) is k_null grad w (finite differences), k_null (q_posture - q), 0."""
    ns = null_space_attractor(criterion, case.k_null, case.q_lower, case.q_upper, case.q_posture)
    expected = case.qdot_0(criterion)
    np.testing.assert_allclose(ns.gain * (ns.target - case.kin.q), expected, rtol=1e-7, atol=1e-12)
    if criterion != "none":
        assert np.abs(expected).max() > 1e-4


def test_null_space_attractor_rejects_unknown_criterion(case):
    with pytest.raises(ValueError, match="criterion"):
        null_space_attractor("dynamic", 1.0, case.q_lower, case.q_upper, case.q_posture)


def test_records(case):
    law = case.law(sigma_threshold=0.07, lambda_max=0.2, previous=True, dt=0.002)
    assert law.dtype == CLIK_LAW and law.shape == () and not law.flags.writeable
    np.testing.assert_array_equal(law["K"], case.K)
    assert (float(law["dt"]), float(law["sigma_threshold"]), float(law["lambda_max"])) == (0.002, 0.07, 0.2)
    assert bool(law["omega_a_previous"])
    tick = new_tick()
    assert tick.dtype == CLIK_TICK and tick.shape == ()
    assert np.isnan(tick["sigma_min"]) and tick["sigma_ref"] == -np.inf and tick["bad_joint"] == -1


# ----------------------------------------------------------------------------
# damping, Weyl certificate, sigma_min from J J^T


@pytest.mark.parametrize("sigma_threshold, lambda_max", [(0.05, 0.1), (0.2, 0.03), (1.0, 1.0)])
def test_damping_rule(sigma_threshold, lambda_max):
    """lambda = lambda_max at sigma 0, 0 at and above the threshold, continuous
    there (the limit from below is 0), decreasing in between."""
    assert damping_lambda2(0.0, sigma_threshold, lambda_max) == pytest.approx(lambda_max**2, rel=1e-15)
    assert damping_lambda2(sigma_threshold, sigma_threshold, lambda_max) == 0.0
    assert damping_lambda2(3.0 * sigma_threshold, sigma_threshold, lambda_max) == 0.0
    for h in (1e-4, 1e-8, 1e-12):
        assert damping_lambda2(sigma_threshold * (1 - h), sigma_threshold, lambda_max) <= 2.1 * h * lambda_max**2
    s = np.linspace(0.0, sigma_threshold, 50)
    values = [damping_lambda2(x, sigma_threshold, lambda_max) for x in s]
    assert np.all(np.diff(values) < 0)


@pytest.mark.parametrize("sigma", [0.0, 0.01, 0.05, 0.2])
def test_damping_rule_degenerate_settings(sigma):
    """lambda_max = 0 never damps; sigma_threshold = 0 never damps."""
    assert damping_lambda2(sigma, 0.05, 0.0) == 0.0
    assert damping_lambda2(sigma, 0.0, 0.1) == 0.0


@pytest.mark.parametrize("sigma_min", [0.5, 0.05, 3e-3, 1e-4, 1e-7, 0.0])
def test_sigma_min_of_gram_against_svd(sigma_min):
    """sqrt(lambda_min(J J^T)) against np.linalg.svd of a J built with known singular values:
    accurate to SIGMA_RTOL (with a factor for the constant of the eigensolver) when it says so,
    and it says so exactly where eps (sigma_max/sigma_min)^2 is small."""
    rng = np.random.default_rng(SEED + int(1e6 * sigma_min))
    s = np.r_[np.linspace(2.7, 0.6, 11), sigma_min]
    J = matrix_with_singular_values(rng, s)
    svd = np.linalg.svd(J, compute_uv=False)[-1]
    sigma, exact = sigma_min_of_gram(J @ J.T)
    kappa2_eps = np.inf if sigma_min == 0.0 else np.finfo(float).eps * (2.7 / sigma_min) ** 2
    assert exact == (kappa2_eps <= 0.5 * SIGMA_RTOL) or 0.5 * SIGMA_RTOL < kappa2_eps < 2 * SIGMA_RTOL
    if exact:
        assert abs(sigma - svd) <= 20 * SIGMA_RTOL * svd
    else:
        assert abs(sigma - svd) <= math.sqrt(100 * np.finfo(float).eps) * 2.7  # absolute: ~sqrt(n eps) sigma_max


def test_sigma_min_of_gram_on_the_arms(model, q0):
    k = Kin(model, q0)
    sigma, exact = sigma_min_of_gram(k.J @ k.J.T)
    assert exact
    np.testing.assert_allclose(sigma, np.linalg.svd(k.J, compute_uv=False)[-1], rtol=1e-11)


def test_weyl_certificate(model, case):
    """sigma_ref - ||J_b - J_a||_F >= threshold certifies sigma_min(J_b) >= threshold."""
    rng = np.random.default_rng(SEED + 1)
    J_a = case.kin.J
    sigma_a = np.linalg.svd(J_a, compute_uv=False)[-1]
    J_b = Kin(model, case.kin.q + 1e-3 * rng.standard_normal(14)).J
    d = np.linalg.norm(J_b - J_a)
    assert 0.0 < 2.0 * d < sigma_a
    assert weyl_certifies(J_b, J_a, sigma_a, sigma_a - 1.5 * d)
    assert not weyl_certifies(J_b, J_a, sigma_a, sigma_a - 0.5 * d)
    assert not weyl_certifies(J_a, J_a, -np.inf, 0.0)  # no reference yet
    assert np.linalg.svd(J_b, compute_uv=False)[-1] >= sigma_a - 1.5 * d  # the certificate is true


@pytest.mark.parametrize(
    "change, expected",
    [({}, -1), ({5: "above"}, 5), ({0: "below"}, 0), ({3: np.nan, 9: "above"}, 3), ({13: "below"}, 13),
     ({7: "at_upper", 8: "at_lower"}, -1), ({11: np.inf}, 11)],
)
def test_first_outside(case, change, expected):
    q, lo, hi = case.kin.q.copy(), case.q_lower, case.q_upper
    for i, what in change.items():
        named = {"above": hi[i] + 1e-9, "below": lo[i] - 1e-9, "at_upper": hi[i], "at_lower": lo[i]}
        q[i] = named[what] if isinstance(what, str) else what
    assert first_outside(q, lo, hi) == expected


# ----------------------------------------------------------------------------
# the 12x12 solve and (3.20)


@pytest.mark.parametrize("n", [1, 2, 6, 12, 14])
def test_spd_solve_matches_numpy(n):
    rng = np.random.default_rng(SEED + n)
    cond = 1.0 if n == 1 else 1e4
    A, b = random_spd(rng, n, cond), rng.standard_normal(n)
    A_copy, b_copy = A.copy(), b.copy()
    x_ref = np.linalg.solve(A, b)
    np.testing.assert_allclose(spd_solve(A, b), x_ref, rtol=0, atol=1e-13 * cond * np.abs(x_ref).max())
    np.testing.assert_array_equal(A, A_copy)  # inputs left alone
    np.testing.assert_array_equal(b, b_copy)


@pytest.mark.parametrize("n", [2, 7, 12])
def test_spd_solve_rejects_indefinite(n):
    rng = np.random.default_rng(SEED + 200 + n)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    eig = np.linspace(1.0, 2.0, n)
    eig[n // 2] = -0.1
    with pytest.raises(np.linalg.LinAlgError):
        spd_solve(Q @ np.diag(eig) @ Q.T, np.ones(n))
    with pytest.raises(np.linalg.LinAlgError):
        spd_solve(np.zeros((n, n)), np.ones(n))


@pytest.mark.parametrize("where", [(0, 0), (5, 5), (3, 1), (6, 0)])
def test_spd_solve_nan_is_not_finite(where):
    """A NaN in A gives a NaN solution or LinAlgError, never a finite answer."""
    A = random_spd(np.random.default_rng(SEED + 300), 7, 10.0)
    i, j = where
    A[i, j] = A[j, i] = np.nan
    try:
        x = spd_solve(A, np.ones(7))
    except np.linalg.LinAlgError:
        return
    assert not np.all(np.isfinite(x))


@pytest.mark.parametrize("lambda2", [0.0, 1e-3, 0.5])
def test_clik_joint_velocity(case, lambda2):
    """(3.20) against np.linalg.solve; undamped, also J qdot = x and the pseudo-inverse form."""
    rng = np.random.default_rng(SEED + 2)
    J, x, qdot_0 = case.kin.J, rng.standard_normal(12), rng.standard_normal(14)
    qdot, status = clik_joint_velocity(J, J @ J.T, lambda2, x, qdot_0)
    assert status == ClikStatus.OK
    expected = dls_step(J, x, lambda2, qdot_0)
    np.testing.assert_allclose(qdot, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    if lambda2 == 0.0:
        np.testing.assert_allclose(J @ qdot, x, rtol=0, atol=1e-10 * np.abs(x).max())
        J_pinv = np.linalg.pinv(J)
        alt = J_pinv @ x + (np.eye(14) - J_pinv @ J) @ qdot_0
        np.testing.assert_allclose(qdot, alt, rtol=0, atol=1e-9 * np.abs(alt).max())


def test_clik_joint_velocity_failures(case):
    J, A = case.kin.J, case.kin.J @ case.kin.J.T
    x, z = np.ones(12), np.zeros(14)
    # A = 0 with lambda^2 > 0 is still positive definite: qdot = J^T x / lambda^2
    qdot, status = clik_joint_velocity(J, np.zeros((12, 12)), 0.5, x, z)
    assert status == ClikStatus.OK
    np.testing.assert_allclose(qdot, J.T @ x / 0.5, rtol=1e-13)
    qdot, status = clik_joint_velocity(J, np.zeros((12, 12)), 0.0, x, z)
    assert status == ClikStatus.SINGULAR and np.all(np.isnan(qdot))
    x_nan = x.copy()
    x_nan[4] = np.nan
    qdot, status = clik_joint_velocity(J, A, 0.0, x_nan, z)
    assert status == ClikStatus.NOT_FINITE and not np.all(np.isfinite(qdot))


def test_absolute_angular_velocity(case):
    rng = np.random.default_rng(SEED + 3)
    qdot = rng.standard_normal(14)
    k = case.kin
    v1, v2 = k.Jd1 @ qdot, k.Jd2 @ qdot  # Drake [w; v] of each grasp frame
    np.testing.assert_allclose(absolute_angular_velocity(k.J, qdot), 0.5 * (v1[:3] + v2[:3]), rtol=1e-13)


# ----------------------------------------------------------------------------
# the tick


@pytest.mark.parametrize("previous", [False, True])
@pytest.mark.parametrize("criterion", NULL_SPACE_CRITERIA)
def test_tick_matches_numpy(case, criterion, previous):
    """J, J J^T, e, v_d, qdot_0, qdot, omega_a(_next) and q_next of one tick at a configuration
    with a moving, offset reference, against numpy; undamped (sigma_min >= threshold here)."""
    k, ref, dt = case.kin, case.ref, 0.002
    law, tick = case.law(criterion, previous=previous, dt=dt), new_tick()
    omega_previous = np.array([0.3, -0.2, 0.1])
    assert k.tick(case.reference, law, tick, omega_previous) == ClikStatus.OK
    omega_a = omega_previous if previous else ref.v_ad[3:]
    e = task_error(k.state, ref)
    v_d = desired_velocity(k.state, ref, omega_a)
    qdot_0 = case.qdot_0(criterion)
    sigma = np.linalg.svd(k.J, compute_uv=False)[-1]
    assert sigma > 0.05
    qdot = dls_step(k.J, v_d + case.K * e, 0.0, qdot_0)
    np.testing.assert_allclose(tick["J"], k.J, rtol=1e-15, atol=0)
    np.testing.assert_allclose(tick["A"], k.J @ k.J.T, rtol=0, atol=1e-14 * np.abs(tick["A"]).max())
    assert tick["theta"] == pytest.approx(k.state[5], abs=1e-12)
    for name, x in (("e", e), ("v_d", v_d), ("qdot_0", qdot_0), ("qdot", qdot), ("omega_a", omega_a)):
        np.testing.assert_allclose(tick[name], x, rtol=0, atol=1e-7 * max(1.0, np.abs(x).max()) if name == "qdot_0"
                                   else 1e-11 * max(1.0, np.abs(x).max()), err_msg=name)
    if previous:
        np.testing.assert_allclose(tick["omega_a_next"], (k.J @ qdot)[3:6], rtol=0, atol=1e-11)
    np.testing.assert_allclose(tick["q_next"], k.q + dt * qdot, rtol=0, atol=1e-13)
    assert tick["lambda2"] == 0.0 and tick["bad_joint"] == -1
    np.testing.assert_allclose(tick["sigma_min"], sigma, rtol=1e-11)  # the first tick evaluates it
    assert tick["sigma_min_exact"]


@pytest.mark.parametrize("previous", [False, True])
@pytest.mark.parametrize("criterion", NULL_SPACE_CRITERIA)
def test_tick_damped(case, criterion, previous):
    """A threshold above sigma_min(J): lambda^2 of the damping rule at the SVD's sigma_min,
    and qdot the damped least-squares step (3.20) with qdot_0."""
    k = case.kin
    sigma = np.linalg.svd(k.J, compute_uv=False)[-1]
    law, tick = case.law(criterion, sigma_threshold=2.0 * sigma, lambda_max=0.3, previous=previous), new_tick()
    omega_previous = np.array([-0.1, 0.4, 0.2])
    assert k.tick(case.reference, law, tick, omega_previous) == ClikStatus.OK
    lambda2 = (1.0 - 0.25) * 0.09
    assert tick["lambda2"] == pytest.approx(lambda2, rel=1e-10)
    omega_a = omega_previous if previous else case.ref.v_ad[3:]
    x = desired_velocity(k.state, case.ref, omega_a) + case.K * task_error(k.state, case.ref)
    expected = dls_step(k.J, x, lambda2, case.qdot_0(criterion))
    np.testing.assert_allclose(tick["qdot"], expected, rtol=0, atol=1e-11 * np.abs(expected).max())
    assert np.linalg.norm(k.J @ tick["qdot"] - x) > 1e-3 * np.linalg.norm(x)  # damping leaves a residual


@pytest.mark.parametrize("sigma_threshold, lambda_max", [(0.0, 0.1), (0.05, 0.0)])
def test_tick_never_damped_evaluates_no_sigma(case, sigma_threshold, lambda_max):
    tick = new_tick()
    assert case.kin.tick(case.reference, case.law(sigma_threshold=sigma_threshold, lambda_max=lambda_max),
                         tick) == ClikStatus.OK
    assert tick["lambda2"] == 0.0 and np.isnan(tick["sigma_min"]) and not tick["sigma_min_exact"]


def test_tick_keeps_the_weyl_reference(model, case):
    """Tick at q_a evaluates sigma_min and keeps (J_a, sigma_a); at a nearby q_b it is certified
    (no sigma_min, J_ref kept), at a far q_c (or with a higher threshold) evaluated again."""
    rng = np.random.default_rng(SEED + 4)
    k_a = case.kin
    sigma_a = np.linalg.svd(k_a.J, compute_uv=False)[-1]
    k_b = Kin(model, k_a.q + 1e-3 * rng.standard_normal(14))
    d = np.linalg.norm(k_b.J - k_a.J)
    for threshold, certified in ((sigma_a - 1.5 * d, True), (sigma_a - 0.5 * d, False)):
        law, tick = case.law("none", sigma_threshold=threshold), new_tick()
        assert k_a.tick(case.reference, law, tick) == ClikStatus.OK
        np.testing.assert_allclose(tick["sigma_ref"], sigma_a, rtol=1e-11)
        np.testing.assert_array_equal(tick["J_ref"], tick["J"])
        J_ref = tick["J_ref"].copy()
        assert k_b.tick(case.reference, law, tick) == ClikStatus.OK
        assert tick["lambda2"] == 0.0
        if certified:
            assert np.isnan(tick["sigma_min"])
            np.testing.assert_array_equal(tick["J_ref"], J_ref)
        else:
            np.testing.assert_allclose(tick["sigma_min"], np.linalg.svd(k_b.J, compute_uv=False)[-1], rtol=1e-11)
            np.testing.assert_array_equal(tick["J_ref"], tick["J"])


def test_tick_leaves_limits(case):
    """q + dt qdot outside a tiny limit box around q for joints 9.. : NEXT_OUT_OF_LIMITS, joint 9."""
    law, tick = case.law(), new_tick()
    assert case.kin.tick(case.reference, law, tick) == ClikStatus.OK
    step = 0.001 * tick["qdot"]
    tiny = 1e-3 * np.abs(step).min()
    assert tiny > 0
    lo, hi = case.q_lower.copy(), case.q_upper.copy()
    lo[9:], hi[9:] = case.kin.q[9:] - tiny, case.kin.q[9:] + tiny
    law = case.law(q_lower=lo, q_upper=hi)
    assert first_outside(case.kin.q, lo, hi) == -1
    assert case.kin.tick(case.reference, law, tick) == ClikStatus.NEXT_OUT_OF_LIMITS
    assert tick["bad_joint"] == 9
    np.testing.assert_allclose(tick["q_next"], case.kin.q + step, rtol=0, atol=1e-15)


@pytest.mark.parametrize("index", [0, 4, 13, 20, 35])
def test_tick_non_finite_reference(case, index):
    reference = case.reference.copy()
    reference[index] = np.nan
    tick = new_tick()
    assert case.kin.tick(reference, case.law(), tick) == ClikStatus.NOT_FINITE
    assert not np.all(np.isfinite(tick["qdot"]))


@pytest.mark.parametrize("theta", [0.0, 1e-9, 1e-4, 0.5, 2.0, 3.1, math.pi - 1e-4])
def test_tick_task_pose_synthetic_relative_angles(case, theta):
    """Random grasp poses with R_r^1 = Rot(k, theta): theta, R_a halfway (R_1^T R_a = R_a^T R_2),
    and e of a reference equal to the independent task pose is zero."""
    rng = np.random.default_rng(SEED + 5)
    R1 = random_rotation(rng)
    R2 = R1 @ rot(random_unit(rng), theta)
    X1, X2 = pose34(R1, rng.standard_normal(3)), pose34(R2, rng.standard_normal(3))
    p_a, R_a, p_r, R_r1, _, angle = task_state(X1, X2)
    ref = stack_reference(CooperativeReference(p_ad=p_a, R_ad=R_a, v_ad=np.zeros(6), p_rd_a=R_a.T @ p_r,
                                               R_rd1=R_r1, pdot_rd_a=np.zeros(3), omega_rd1=np.zeros(3)))
    tick = new_tick()
    status = clik_tick(case.kin.Jd1, case.kin.Jd2, X1, X2, ref, np.zeros(3), case.kin.q, case.law(), tick)
    assert status == ClikStatus.OK
    assert tick["theta"] == pytest.approx(theta, abs=1e-12)
    np.testing.assert_allclose(tick["e"], np.zeros(12), rtol=0, atol=1e-11)


@pytest.mark.parametrize("gap, half_turn", [(0.5 * PI_MARGIN, True), (2.0 * PI_MARGIN, False)])
def test_tick_half_turn(case, gap, half_turn):
    rng = np.random.default_rng(SEED + 6)
    R1 = random_rotation(rng)
    R2 = R1 @ rot(random_unit(rng), math.pi - gap)
    tick = new_tick()
    status = clik_tick(case.kin.Jd1, case.kin.Jd2, pose34(R1, np.zeros(3)), pose34(R2, np.ones(3)), case.reference,
                       np.zeros(3), case.kin.q, case.law(), tick)
    assert (status == ClikStatus.HALF_TURN) == half_turn
    assert tick["theta"] == pytest.approx(math.pi - gap, abs=1e-10)


def test_tick_agrees_with_the_public_cooperative_functions(case):
    """The tick's e (3.24)-(3.25) equals cooperative.task_error on CooperativeState built by the
    validating public path from the same poses (same laws, two entry points)."""
    from dualarm_drake.math.cooperative import task_error as public_task_error

    X1, X2 = case.kin.X1, case.kin.X2
    state = CooperativeState.from_grasp_poses(X1[:, 3], X1[:, :3], X2[:, 3], X2[:, :3])
    tick = new_tick()
    assert case.kin.tick(case.reference, case.law(), tick) == ClikStatus.OK
    np.testing.assert_allclose(tick["e"], public_task_error(state, case.ref), rtol=0, atol=1e-15)
