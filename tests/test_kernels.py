"""Tests of dualarm_drake.kernels: every public kernel against an independent computation.

The references are numpy written here (Cholesky/solve by np.linalg, (3.20) by
np.linalg.solve and np.linalg.pinv, the controller laws of controller.py by
explicit matrices, the quintic reference by a closed form with Drake's
AngleAxis, the wrist wrench by Newton-Euler) or the project's numpy modules
that do not use kernels.py (cooperative.py, grasp.py, clik.damping_lambda2),
plus physical identities (a link at rest or in free fall exerts no wrench,
finite differences of the reference).
"""

import math

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable

from dualarm_drake import kernels
from dualarm_drake.math import grasp
from dualarm_drake.math.cooperative import (
    CooperativeReference,
    CooperativeState,
    desired_task_velocity,
    task_error,
    task_jacobian,
)
from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.station import MakeDualArmStation, StationConfig
from dualarm_drake.systems.clik import damping_lambda2
from dualarm_drake.systems.reference_ports import stack_reference, unstack_reference

SEED = 20250611
LIN_FIRST = np.r_[3:6, 0:3]  # Drake [w; v] rows -> [v; w]
GRAVITY_W = np.array([0.0, 0.0, -9.81])

# ----------------------------------------------------------------------------
# independent helpers


def skew(x):
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


def rot(k, angle):
    """Rot(k, angle) by Drake's AngleAxis (not the kernels' Rodrigues)."""
    k = np.asarray(k, dtype=float)
    return RotationMatrix(AngleAxis(angle, k / np.linalg.norm(k))).matrix()


def random_unit(rng):
    u = rng.standard_normal(3)
    return u / np.linalg.norm(u)


def random_rotation(rng):
    return rot(random_unit(rng), rng.uniform(0.2, 3.0))


def pose34(R, p):
    """A 3x4 [R | p] laid out like RigidTransform.GetAsMatrix34() (column-major)."""
    return np.asfortranarray(np.column_stack([R, p]))


def random_spd(rng, n, cond):
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A = Q @ np.diag(np.logspace(0.0, math.log10(cond), n)) @ Q.T
    return 0.5 * (A + A.T)


@pytest.fixture(scope="module")
def model():
    return ControlModel()


@pytest.fixture(scope="module")
def q0():
    return MakeDualArmStation(StationConfig()).q0


class Kin:
    """The control model at q, straight from Drake: Jacobians as Drake returns them
    (6x14, angular rows first), 3x4 grasp poses, M, g, and the linear-first blocks."""

    def __init__(self, model, q, qdot=None):
        plant, W = model.plant, model.plant.world_frame()
        c = model.CreateDefaultContext()
        plant.SetPositions(c, q)
        kV = JacobianWrtVariable.kV
        self.Jd1 = plant.CalcJacobianSpatialVelocity(c, kV, model.G1, np.zeros(3), W, W)
        self.Jd2 = plant.CalcJacobianSpatialVelocity(c, kV, model.G2, np.zeros(3), W, W)
        self.X_WG1 = model.G1.CalcPoseInWorld(c).GetAsMatrix34()
        self.X_WG2 = model.G2.CalcPoseInWorld(c).GetAsMatrix34()
        self.M = plant.CalcMassMatrix(c)
        self.tau_g = plant.CalcGravityGeneralizedForces(c)
        self.J_WG1 = self.Jd1[LIN_FIRST, :7]
        self.J_WG2 = self.Jd2[LIN_FIRST, 7:]
        self.bias = None
        if qdot is not None:
            plant.SetVelocities(c, qdot)
            self.bias = plant.CalcBiasTerm(c)
        self.kin = model.calc(c)  # ControlModel's own path (CalcRelativeTransform, LINEAR_FIRST_ROWS)

    def state(self):
        X1, X2 = self.X_WG1, self.X_WG2
        return CooperativeState.from_grasp_poses(X1[:, 3], X1[:, :3], X2[:, 3], X2[:, :3])


def frame_of(state):
    """The CLIK frame vector (kernels.FRAME_SLICES) assembled from a CooperativeState."""
    frame = np.empty(kernels.FRAME_SIZE)
    for name, sl in kernels.FRAME_SLICES.items():
        frame[sl] = np.ravel(getattr(state, name))
    return frame


def perturbed_q(model, q0, rng, scale):
    q = q0 + scale * rng.standard_normal(14)
    assert np.all((q > model.q_lower) & (q < model.q_upper))
    return q


# ----------------------------------------------------------------------------
# 1. Cholesky / SPD solve


@pytest.mark.parametrize("n", range(1, 15))
def test_spd_solve_matches_numpy(n):
    rng = np.random.default_rng(SEED + n)
    cond = 1.0 if n == 1 else 1e4
    A = random_spd(rng, n, cond)
    b = rng.standard_normal(n)
    A_copy, b_copy = A.copy(), b.copy()
    x, ok = kernels.spd_solve(A, b)
    assert ok
    x_ref = np.linalg.solve(A, b)
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-14 * cond * np.abs(x_ref).max())
    np.testing.assert_array_equal(A, A_copy)  # spd_solve leaves A and b alone
    np.testing.assert_array_equal(b, b_copy)


@pytest.mark.parametrize("n", range(1, 15))
def test_cholesky_in_place_leading_block(n):
    """Factor of the leading n x n block of a 14x14 array, in place: the lower
    triangle is np.linalg.cholesky's, everything else is left as it was."""
    rng = np.random.default_rng(SEED + 100 + n)
    cond = 1.0 if n == 1 else 1e4
    A_n = random_spd(rng, n, cond)
    big = rng.standard_normal((14, 14))
    big[:n, :n] = A_n
    before = big.copy()
    assert kernels.cholesky_in_place(big, n)
    L_ref = np.linalg.cholesky(A_n)
    lower = np.tril_indices(n)
    np.testing.assert_allclose(big[:n, :n][lower], L_ref[lower], rtol=0, atol=1e-12 * math.sqrt(cond))
    L = np.tril(big[:n, :n])
    np.testing.assert_allclose(L @ L.T, A_n, rtol=0, atol=1e-14 * cond)  # backward stable
    untouched = np.ones((14, 14), dtype=bool)
    untouched[:n, :n][lower] = False
    np.testing.assert_array_equal(big[untouched], before[untouched])
    # b <- A^-1 b with the factor inside the 14x14 array
    b = rng.standard_normal(n)
    x = b.copy()
    kernels.cholesky_solve_in_place(big, n, x)
    x_ref = np.linalg.solve(A_n, b)
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-13 * cond * np.abs(x_ref).max())


@pytest.mark.parametrize("n", [2, 3, 7, 12, 14])
def test_spd_solve_rejects_indefinite(n):
    rng = np.random.default_rng(SEED + 200 + n)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    eig = np.linspace(1.0, 2.0, n)
    eig[n // 2] = -0.1  # one negative eigenvalue: symmetric but indefinite
    A = Q @ np.diag(eig) @ Q.T
    A = 0.5 * (A + A.T)
    A_copy = A.copy()
    x, ok = kernels.spd_solve(A, np.ones(n))
    assert not ok
    assert np.all(np.isnan(x))
    np.testing.assert_array_equal(A, A_copy)
    assert not kernels.cholesky_in_place(A.copy(), n)


@pytest.mark.parametrize("where", [(0, 0), (5, 5), (3, 1), (6, 0), (6, 5)])
def test_spd_solve_rejects_nan(where):
    rng = np.random.default_rng(SEED + 300)
    A = random_spd(rng, 7, 10.0)
    i, j = where
    A[i, j] = A[j, i] = np.nan
    x, ok = kernels.spd_solve(A, np.ones(7))
    assert not ok
    assert np.all(np.isnan(x))


def test_spd_solve_rejects_singular():
    A = np.zeros((4, 4))
    x, ok = kernels.spd_solve(A, np.ones(4))
    assert not ok and np.all(np.isnan(x))


# ----------------------------------------------------------------------------
# 2. task Jacobian and CLIK frame on the real control model


@pytest.fixture(scope="module")
def configurations(model, q0):
    rng = np.random.default_rng(SEED + 400)
    return [q0] + [perturbed_q(model, q0, rng, 0.15) for _ in range(3)]


@pytest.mark.parametrize("index", range(4))
def test_clik_frame_on_control_model(model, configurations, index):
    q = configurations[index]
    k = Kin(model, q)
    J = np.full((12, 14), np.nan)
    A = np.full((12, 12), np.nan)
    frame = np.full(kernels.FRAME_SIZE, np.nan)
    theta = kernels.clik_frame(k.Jd1, k.Jd2, k.X_WG1, k.X_WG2, J, A, frame)

    # (3.17), (3.19): J = [J_a; J_r], against cooperative.py on ControlModel.calc's Jacobians
    J_ref = task_jacobian(k.kin.J_WG1, k.kin.J_WG2)
    np.testing.assert_allclose(J, J_ref, rtol=1e-15, atol=0)
    np.testing.assert_allclose(A, J_ref @ J_ref.T, rtol=0, atol=1e-14 * np.abs(A).max())
    np.testing.assert_array_equal(A, A.T)

    # (3.1)-(3.4) against CooperativeState on ControlModel.calc's poses
    X1, X2 = k.kin.X_WG1, k.kin.X_WG2
    state = CooperativeState.from_grasp_poses(
        X1.translation(), X1.rotation().matrix(), X2.translation(), X2.rotation().matrix()
    )
    np.testing.assert_allclose(frame[kernels.FRAME_SLICES["p_a"]], state.p_a, rtol=0, atol=1e-15)
    np.testing.assert_allclose(frame[kernels.FRAME_SLICES["p_r"]], state.p_r, rtol=0, atol=1e-15)  # p_2 - p_1
    for name in ("R_a", "R_r1", "R_1"):
        np.testing.assert_allclose(frame[kernels.FRAME_SLICES[name]].reshape(3, 3), getattr(state, name),
                                   rtol=0, atol=1e-14, err_msg=name)
    # theta = angle of R_r^1 (Drake's AngleAxis, quaternion based)
    angle = RotationMatrix(state.R_r1).ToAngleAxis().angle()
    assert abs(theta - angle) < 1e-12
    if index > 0:
        assert theta > 1e-3  # the perturbations do turn the hands relative to each other


def test_task_jacobian_from_drake(model, configurations):
    k = Kin(model, configurations[1])
    J = np.empty((12, 14))
    kernels.task_jacobian_from_drake(k.Jd1, k.Jd2, J)
    J1, J2 = k.Jd1[LIN_FIRST], k.Jd2[LIN_FIRST]  # 6x14, each zero in the other arm's columns
    np.testing.assert_allclose(J, np.vstack([0.5 * (J1 + J2), J2 - J1]), rtol=1e-15, atol=0)
    np.testing.assert_allclose(J, task_jacobian(k.J_WG1, k.J_WG2), rtol=1e-15, atol=0)


@pytest.mark.parametrize("theta", [0.0, 1e-9, 1e-4, 0.5, 2.0, 3.1, math.pi - 1e-4])
def test_clik_frame_synthetic_relative_angles(theta):
    """Random grasp poses with R_r^1 = Rot(k, theta): the frame against
    CooperativeState, theta exactly, and R_a halfway: R_1^T R_a = R_a^T R_2."""
    rng = np.random.default_rng(SEED + 500)
    R1 = random_rotation(rng)
    R2 = R1 @ rot(random_unit(rng), theta)
    p1, p2 = rng.standard_normal(3), rng.standard_normal(3)
    Jd1, Jd2 = rng.standard_normal((6, 14)), rng.standard_normal((6, 14))
    J, A, frame = np.empty((12, 14)), np.empty((12, 12)), np.empty(kernels.FRAME_SIZE)
    th = kernels.clik_frame(Jd1, Jd2, pose34(R1, p1), pose34(R2, p2), J, A, frame)
    assert abs(th - theta) < 1e-12
    state = CooperativeState.from_grasp_poses(p1, R1, p2, R2)
    np.testing.assert_allclose(frame, frame_of(state), rtol=0, atol=1e-12)
    R_a = frame[kernels.FRAME_SLICES["R_a"]].reshape(3, 3)
    np.testing.assert_allclose(R1.T @ R_a, R_a.T @ R2, rtol=0, atol=1e-10)  # (3.2), halfway
    np.testing.assert_allclose(R_a.T @ R_a, np.eye(3), rtol=0, atol=1e-14)


# ----------------------------------------------------------------------------
# 3. CLIK step (3.20), (3.24)-(3.28)


def null_space_velocity(code, q, k_null, q_lower, q_upper, q_posture):
    """qdot_0: k_null grad w, w = -1/(2n) sum ((q - qbar)/range)^2; k_null (q_posture - q); 0."""
    if code == 0:
        return -k_null * (q - 0.5 * (q_lower + q_upper)) / (14.0 * (q_upper - q_lower) ** 2)
    if code == 1:
        return k_null * (q_posture - q)
    return np.zeros(14)


def clik_expected(J, state, ref, omega_a, lambda2, K, qdot_0):
    """(3.20) in the damped least-squares form, e and v_d from cooperative.py."""
    e = task_error(state, ref)  # (3.24), (3.25)
    v_d = desired_task_velocity(state, ref, omega_a)  # (3.27), (3.28)
    y = np.linalg.solve(J @ J.T + lambda2 * np.eye(12), v_d + K * e - J @ qdot_0)
    qdot = qdot_0 + J.T @ y
    return {"qdot": qdot, "e": e, "v_d": v_d, "qdot_0": qdot_0, "omega_a": omega_a,
            "omega_a_next": (J @ qdot)[3:6]}


class ClikCase:
    """A configuration q near q0, its cooperative state, and a reference from a perturbed state
    with nonzero velocities."""

    def __init__(self, model, q0, seed):
        rng = np.random.default_rng(seed)
        self.q = perturbed_q(model, q0, rng, 0.05)
        k = Kin(model, self.q)
        self.state = k.state()
        self.J = task_jacobian(k.J_WG1, k.J_WG2)
        self.A = self.J @ self.J.T
        self.frame = frame_of(self.state)
        s = Kin(model, perturbed_q(model, self.q, rng, 0.05)).state()
        self.ref = CooperativeReference(
            p_ad=s.p_a + 0.01 * rng.standard_normal(3), R_ad=s.R_a, v_ad=rng.standard_normal(6),
            p_rd_a=s.p_r_a, R_rd1=s.R_r1, pdot_rd_a=rng.standard_normal(3), omega_rd1=rng.standard_normal(3),
        )
        self.ref_vec = stack_reference(self.ref)
        self.omega_a = rng.standard_normal(3)
        self.K = rng.uniform(5.0, 60.0, 12)
        self.k_null = 2.5
        self.q_lower = np.asarray(model.q_lower, dtype=float)
        self.q_upper = np.asarray(model.q_upper, dtype=float)
        self.q_centre = 0.5 * (self.q_lower + self.q_upper)
        self.inv_range2_n = 1.0 / (14.0 * (self.q_upper - self.q_lower) ** 2)
        self.q_posture = q0.copy()

    def qdot_0(self, code):
        return null_space_velocity(code, self.q, self.k_null, self.q_lower, self.q_upper, self.q_posture)

    def run(self, lambda2, code, ref_vec=None, A=None, omega_a=None):
        out = np.full(kernels.STEP_SIZE + 14, -7.0)
        status = kernels.clik_step(
            self.J, self.A if A is None else A, lambda2, self.frame, self.ref_vec if ref_vec is None else ref_vec,
            self.omega_a if omega_a is None else omega_a, self.q, self.K, code, self.k_null, self.q_centre,
            self.inv_range2_n, self.q_posture, out,
        )
        return status, out


@pytest.fixture(scope="module")
def clik_case(model, q0):
    return ClikCase(model, q0, SEED + 600)


@pytest.mark.parametrize("lambda2", [0.0, 1e-3])
@pytest.mark.parametrize("null_space", ["joint_limits", "posture", "none"])
def test_clik_step_matches_numpy(clik_case, null_space, lambda2):
    c = clik_case
    code = kernels.NULL_SPACE_CODES[null_space]
    status, out = c.run(lambda2, code)
    assert status == kernels.OK
    expected = clik_expected(c.J, c.state, c.ref, c.omega_a, lambda2, c.K, c.qdot_0(code))
    for name, sl in kernels.STEP_SLICES.items():
        x = expected[name]
        np.testing.assert_allclose(out[sl], x, rtol=0, atol=1e-12 * max(1.0, np.abs(x).max()), err_msg=name)
    np.testing.assert_array_equal(out[kernels.STEP_SIZE:], -7.0)  # clik_step writes out[:STEP_SIZE] only
    if code != 2:
        assert np.abs(out[kernels.STEP_SLICES["qdot_0"]]).max() > 1e-4
    if lambda2 == 0.0:
        # undamped: J qdot = v_d + K e, and (3.20) in its pseudo-inverse form
        qdot = out[kernels.STEP_SLICES["qdot"]]
        rhs = expected["v_d"] + c.K * expected["e"]
        np.testing.assert_allclose(c.J @ qdot, rhs, rtol=0, atol=1e-10 * np.abs(rhs).max())
        J_pinv = np.linalg.pinv(c.J)
        alt = J_pinv @ rhs + (np.eye(14) - J_pinv @ c.J) @ expected["qdot_0"]
        np.testing.assert_allclose(qdot, alt, rtol=0, atol=1e-9 * np.abs(alt).max())


def test_clik_step_damped_with_zero_A(clik_case):
    """A = 0 with lambda^2 > 0 is still positive definite: qdot = qdot_0 + J^T y / lambda^2."""
    c = clik_case
    status, out = c.run(0.5, 2, A=np.zeros((12, 12)))
    assert status == kernels.OK
    e = task_error(c.state, c.ref)
    v_d = desired_task_velocity(c.state, c.ref, c.omega_a)
    np.testing.assert_allclose(out[:14], c.J.T @ (v_d + c.K * e) / 0.5, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("index", [0, 4, 13, 20, 35])
def test_clik_step_nan_reference_is_not_finite(clik_case, index):
    ref = clik_case.ref_vec.copy()
    ref[index] = np.nan
    status, out = clik_case.run(0.0, 0, ref_vec=ref)
    assert status == kernels.NOT_FINITE
    assert not np.all(np.isfinite(out[:14]))


def test_clik_step_singular_A(clik_case):
    status, out = clik_case.run(0.0, 0, A=np.zeros((12, 12)))
    assert status == kernels.NOT_POSITIVE_DEFINITE
    assert np.all(np.isnan(out[:14]))


# ----------------------------------------------------------------------------
# 4. CLIK tick: parameters, joint limits, Weyl certificate, q_next


def clik_params(c, sigma_threshold=0.05, lambda_max=0.1, null_space="joint_limits", previous_omega=False,
                dt=0.001, q_lower=None, q_upper=None):
    return kernels.clik_parameters(
        c.K, c.q_centre, c.inv_range2_n, c.q_posture, c.q_lower if q_lower is None else q_lower,
        c.q_upper if q_upper is None else q_upper, dt, c.k_null, null_space, sigma_threshold, lambda_max,
        previous_omega,
    )


def test_clik_parameters_read_only(clik_case):
    P = clik_params(clik_case)
    assert P.shape == (kernels.CLIK_PARAMETERS_SIZE,) and not P.flags.writeable


@pytest.mark.parametrize(
    "change, expected",
    [({}, -1), ({5: "above"}, 5), ({0: "below"}, 0), ({3: np.nan, 9: "above"}, 3), ({13: "below"}, 13),
     ({7: "at_upper", 8: "at_lower"}, -1), ({11: np.inf}, 11)],
)
def test_first_outside(clik_case, change, expected):
    c = clik_case
    P = clik_params(c)
    q = c.q.copy()
    for i, what in change.items():
        named = {"above": c.q_upper[i] + 1e-9, "below": c.q_lower[i] - 1e-9, "at_upper": c.q_upper[i],
                 "at_lower": c.q_lower[i]}
        q[i] = named[what] if isinstance(what, str) else what
    assert kernels.first_outside(q, P) == expected


@pytest.mark.parametrize("sigma", [0.0, 0.01, 0.049999, 0.05, 0.2])
@pytest.mark.parametrize("sigma_threshold, lambda_max", [(0.05, 0.1), (0.05, 0.0), (0.0, 0.1)])
def test_damping_lambda2_of(sigma, sigma_threshold, lambda_max):
    expected = damping_lambda2(sigma, sigma_threshold, lambda_max)
    assert kernels.damping_lambda2_of(sigma, sigma_threshold, lambda_max) == pytest.approx(expected, rel=1e-15)


class Tick:
    """Arrays of one CLIK tick."""

    def __init__(self):
        self.S = np.zeros(kernels.CLIK_SCALARS_SIZE)
        self.J = np.zeros((12, 14))
        self.A = np.zeros((12, 12))
        self.J_ref = np.zeros((12, 14))
        self.frame = np.zeros(kernels.FRAME_SIZE)
        self.out = np.zeros(kernels.STEP_SIZE + 14)

    def frame_tick(self, k, P):
        return kernels.clik_frame_tick(k.Jd1, k.Jd2, k.X_WG1, k.X_WG2, P, self.S, self.J, self.A, self.J_ref,
                                       self.frame)


def test_clik_frame_tick_needs_sigma_without_reference(model, clik_case):
    c = clik_case
    k = Kin(model, c.q)
    t = Tick()
    assert t.frame_tick(k, clik_params(c)) == kernels.NEED_SIGMA
    np.testing.assert_allclose(t.J, c.J, rtol=1e-15, atol=0)
    np.testing.assert_allclose(t.A, c.A, rtol=0, atol=1e-14 * np.abs(c.A).max())
    np.testing.assert_allclose(t.frame, c.frame, rtol=0, atol=1e-14)
    assert t.S[kernels.S_LAMBDA2] == 0.0 and np.isnan(t.S[kernels.S_SIGMA_MIN])
    assert t.S[kernels.S_THETA] == pytest.approx(RotationMatrix(c.state.R_r1).ToAngleAxis().angle(), abs=1e-12)


@pytest.mark.parametrize("sigma_threshold, lambda_max", [(0.0, 0.1), (0.05, 0.0)])
def test_clik_frame_tick_never_damped(model, clik_case, sigma_threshold, lambda_max):
    t = Tick()
    t.S[kernels.S_LAMBDA2] = 99.0
    P = clik_params(clik_case, sigma_threshold=sigma_threshold, lambda_max=lambda_max)
    assert t.frame_tick(Kin(model, clik_case.q), P) == kernels.OK
    assert t.S[kernels.S_LAMBDA2] == 0.0


def test_clik_weyl_certificate(model, clik_case):
    """After one exact SVD at q_a, a nearby q_b is certified (lambda^2 = 0, no SVD) while
    sigma_ref - ||J_b - J_a||_F >= sigma_threshold, and needs a new sigma otherwise."""
    c = clik_case
    rng = np.random.default_rng(SEED + 700)
    k_a = Kin(model, c.q)
    sigma_a = np.linalg.svd(c.J, compute_uv=False)[-1]
    q_b = c.q + 1e-3 * rng.standard_normal(14)
    k_b = Kin(model, q_b)
    J_b = task_jacobian(k_b.J_WG1, k_b.J_WG2)
    d = np.linalg.norm(J_b - c.J)  # Frobenius
    assert 0.0 < 2.0 * d < sigma_a

    for threshold, expected in ((sigma_a - 1.5 * d, kernels.OK), (sigma_a - 0.5 * d, kernels.NEED_SIGMA)):
        P = clik_params(c, sigma_threshold=threshold, lambda_max=0.1)
        t = Tick()
        assert t.frame_tick(k_a, P) == kernels.NEED_SIGMA
        kernels.clik_set_sigma(sigma_a, P, t.S, t.J, t.J_ref)
        np.testing.assert_array_equal(t.J_ref, t.J)
        assert t.S[kernels.S_SIGMA_REF] == sigma_a and t.S[kernels.S_HAS_REF] == 1.0
        assert t.S[kernels.S_SIGMA_MIN] == sigma_a
        assert t.S[kernels.S_LAMBDA2] == damping_lambda2(sigma_a, threshold, 0.1) == 0.0
        J_ref = t.J_ref.copy()
        assert t.frame_tick(k_b, P) == expected
        np.testing.assert_array_equal(t.J_ref, J_ref)  # the reference of the test is kept
        np.testing.assert_allclose(t.J, J_b, rtol=1e-15, atol=0)
        assert t.S[kernels.S_LAMBDA2] == 0.0 and np.isnan(t.S[kernels.S_SIGMA_MIN])
        if expected == kernels.OK:
            assert np.linalg.svd(J_b, compute_uv=False)[-1] >= threshold  # the certificate is true


def test_clik_set_sigma_below_threshold(clik_case):
    c = clik_case
    P = clik_params(c, sigma_threshold=0.5, lambda_max=0.2)
    t = Tick()
    t.J[:] = c.J
    kernels.clik_set_sigma(0.1, P, t.S, t.J, t.J_ref)
    assert t.S[kernels.S_LAMBDA2] == pytest.approx(damping_lambda2(0.1, 0.5, 0.2), rel=1e-15)
    assert t.S[kernels.S_LAMBDA2] == pytest.approx((1 - 0.04) * 0.04, rel=1e-15)
    np.testing.assert_array_equal(t.J_ref, c.J)


@pytest.mark.parametrize("gap, half_turn", [(1e-7, True), (2e-6, False)])
def test_clik_frame_tick_half_turn(clik_case, gap, half_turn):
    rng = np.random.default_rng(SEED + 800)
    R1 = random_rotation(rng)
    R2 = R1 @ rot(random_unit(rng), math.pi - gap)
    t = Tick()
    status = kernels.clik_frame_tick(np.ones((6, 14)), np.ones((6, 14)), pose34(R1, np.zeros(3)),
                                     pose34(R2, np.ones(3)), clik_params(clik_case, sigma_threshold=0.0), t.S, t.J,
                                     t.A, t.J_ref, t.frame)
    assert (status == kernels.HALF_TURN) == half_turn
    assert t.S[kernels.S_THETA] == pytest.approx(math.pi - gap, abs=1e-12)


@pytest.mark.parametrize("previous_omega", [False, True])
@pytest.mark.parametrize("null_space", ["joint_limits", "posture", "none"])
def test_clik_step_tick(model, clik_case, null_space, previous_omega):
    c = clik_case
    dt = 0.002
    P = clik_params(c, null_space=null_space, previous_omega=previous_omega, dt=dt, sigma_threshold=0.0)
    t = Tick()
    assert t.frame_tick(Kin(model, c.q), P) == kernels.OK
    t.S[kernels.S_LAMBDA2] = 2e-3  # as if clik_set_sigma had damped
    omega_prev = np.array([0.3, -0.2, 0.1])
    status = kernels.clik_step_tick(t.J, t.A, t.frame, c.ref_vec, omega_prev, c.q, P, t.S, t.out)
    assert status == kernels.OK
    omega_a = omega_prev if previous_omega else c.ref.v_ad[3:]
    expected = clik_expected(c.J, c.state, c.ref, omega_a, 2e-3, c.K, c.qdot_0(kernels.NULL_SPACE_CODES[null_space]))
    for name, sl in kernels.STEP_SLICES.items():
        x = expected[name]
        np.testing.assert_allclose(t.out[sl], x, rtol=0, atol=1e-12 * max(1.0, np.abs(x).max()), err_msg=name)
    q_next = c.q + dt * expected["qdot"]
    np.testing.assert_allclose(t.out[kernels.STEP_SIZE:], q_next, rtol=0, atol=1e-14)


def test_clik_step_tick_leaves_limits(model, clik_case):
    c = clik_case
    t = Tick()
    P0 = clik_params(c, sigma_threshold=0.0)
    assert t.frame_tick(Kin(model, c.q), P0) == kernels.OK
    status = kernels.clik_step_tick(t.J, t.A, t.frame, c.ref_vec, np.zeros(3), c.q, P0, t.S, t.out)
    assert status == kernels.OK
    step = 0.001 * t.out[:14]
    # a tiny limit box around q for joints 9.. (joints 0..8 keep their wide limits)
    tiny = 1e-3 * np.abs(step).min()
    assert tiny > 0
    lo, hi = c.q_lower.copy(), c.q_upper.copy()
    lo[9:], hi[9:] = c.q[9:] - tiny, c.q[9:] + tiny
    P = clik_params(c, sigma_threshold=0.0, q_lower=lo, q_upper=hi)
    assert kernels.first_outside(c.q, P) == -1
    t.S[kernels.S_BAD_INDEX] = -1.0
    status = kernels.clik_step_tick(t.J, t.A, t.frame, c.ref_vec, np.zeros(3), c.q, P, t.S, t.out)
    assert status == kernels.NEXT_OUT_OF_LIMITS
    assert t.S[kernels.S_BAD_INDEX] == 9.0
    np.testing.assert_allclose(t.out[kernels.STEP_SIZE:], c.q + step, rtol=0, atol=1e-15)


def test_clik_step_tick_propagates_step_status(model, clik_case):
    c = clik_case
    t = Tick()
    P = clik_params(c, sigma_threshold=0.0)
    assert t.frame_tick(Kin(model, c.q), P) == kernels.OK
    ref = c.ref_vec.copy()
    ref[1] = np.nan
    assert kernels.clik_step_tick(t.J, t.A, t.frame, ref, np.zeros(3), c.q, P, t.S, t.out) == kernels.NOT_FINITE
    A0 = np.zeros((12, 12))
    status = kernels.clik_step_tick(t.J, A0, t.frame, c.ref_vec, np.zeros(3), c.q, P, t.S, t.out)
    assert status == kernels.NOT_POSITIVE_DEFINITE


# ----------------------------------------------------------------------------
# 5. controller torque (3.38), (3.40), section 5


class ControllerCase:
    def __init__(self, model, q0, seed):
        rng = np.random.default_rng(seed)
        self.q = perturbed_q(model, q0, rng, 0.05)
        self.q_d = perturbed_q(model, self.q, rng, 0.05)
        self.qdot = 0.3 * rng.standard_normal(14)
        self.qdot_d = 0.3 * rng.standard_normal(14)
        self.x = np.concatenate([self.q, self.qdot])
        self.k = Kin(model, self.q, qdot=self.qdot_d)  # bias = C(q, qdot_d) qdot_d
        self.kp = rng.uniform(100.0, 800.0, 14)
        self.kd = rng.uniform(10.0, 100.0, 14)
        self.p_G1Ocm = np.array([0.13, 0.02, -0.03])  # off-centre, in G1
        self.g_o_hat = np.array([0.4, -0.3, 43.0, 0.2, -0.1, 0.05])
        self.g_hat = -0.9 * self.k.tau_g
        self.w_extra = rng.standard_normal(12) * np.repeat([5.0, 0.5, 5.0, 0.5], 3)
        self.period = 0.001
        self.qdot_prev_valid = np.concatenate([self.qdot_d - self.period * rng.standard_normal(14), [1.0]])
        self.qdot_prev_invalid = np.concatenate([self.qdot_prev_valid[:14], [0.0]])
        M = self.k.M
        assert not np.any(M[:7, 7:]) and not np.any(M[7:, :7])  # arms-only model: block-diagonal


def controller_expected(c, mode, null_space, filter_damping, feedforward, qdot_prev):
    """The laws of controller.py with explicit matrices (linear rows first)."""
    k = c.k
    J = np.zeros((12, 14))
    J[:6, :7], J[6:, 7:] = k.J_WG1, k.J_WG2  # blockdiag(J_WG1, J_WG2)
    p1, R1, p2 = k.X_WG1[:, 3], k.X_WG1[:, :3], k.X_WG2[:, 3]
    p_o = p1 + R1 @ c.p_G1Ocm
    W = grasp.grasp_matrix(p1, p2, p_o)  # (3.31)
    W_pinv = grasp.grasp_matrix_pinv(p1, p2, p_o)  # (3.34)
    kp_q = c.kp * (c.q_d - c.q)
    damping = c.kd * (c.qdot_d - c.qdot)
    gravity = c.g_hat + J.T @ W_pinv @ c.g_o_hat
    if mode == "pd":
        tau = kp_q + damping + gravity  # (3.38)
    else:
        tau_j = kp_q + damping if filter_damping else kp_q
        if null_space == "dynamic":
            M = np.zeros((14, 14))
            M[:7, :7], M[7:, 7:] = k.M[:7, :7], k.M[7:, 7:]
            M_inv = np.linalg.inv(M)
            JT_pinv = np.linalg.solve(J @ M_inv @ J.T, J @ M_inv)  # (J M^-1 J^T)^-1 J M^-1
        else:
            JT_pinv = np.linalg.solve(J @ J.T, J)  # (J J^T)^-1 J
        N = np.eye(14) - J.T @ JT_pinv
        tau = J.T @ W_pinv @ W @ JT_pinv @ tau_j + gravity  # (3.40)
        if null_space != "none":
            tau += N @ tau_j
        if not filter_damping:
            tau += damping
    tau += J.T @ c.w_extra
    if feedforward:
        tau += k.bias
        if qdot_prev[14] != 0.0:
            tau += k.M @ (c.qdot_d - qdot_prev[:14]) / c.period
    return tau


@pytest.fixture(scope="module")
def controller_case(model, q0):
    return ControllerCase(model, q0, SEED + 900)


@pytest.mark.parametrize("prev_valid", [False, True])
@pytest.mark.parametrize("feedforward", [False, True])
@pytest.mark.parametrize("filter_damping", [False, True])
@pytest.mark.parametrize("null_space", ["dynamic", "euclidean", "none"])
@pytest.mark.parametrize("mode", ["pd", "filtered"])
def test_controller_torque(controller_case, mode, null_space, filter_damping, feedforward, prev_valid):
    c = controller_case
    qdot_prev = c.qdot_prev_valid if prev_valid else c.qdot_prev_invalid
    tau = controller_expected(c, mode, null_space, filter_damping, feedforward, qdot_prev)
    limits = np.abs(tau) * np.where(np.arange(14) % 3 == 0, 0.5, 2.0)  # joints 0, 3, 6, ... saturate
    P = kernels.controller_parameters(c.kp, c.kd, c.p_G1Ocm, c.g_o_hat, limits, c.period, mode == "filtered",
                                      filter_damping, null_space, feedforward)
    out = np.zeros((2, 14))
    k = c.k
    ok = kernels.controller_torque(c.x, c.q_d, c.qdot_d, k.Jd1, k.Jd2, k.X_WG1, k.X_WG2, k.M, c.g_hat, qdot_prev,
                                   k.bias, c.w_extra, P, out)
    assert ok
    np.testing.assert_allclose(out[0], tau, rtol=0, atol=1e-12 * np.abs(tau).max())
    np.testing.assert_allclose(out[1], np.clip(tau, -limits, limits), rtol=0, atol=1e-12 * np.abs(tau).max())
    saturated = np.abs(out[0]) > limits
    assert saturated.any() and not saturated.all()


@pytest.mark.parametrize("null_space", ["dynamic", "euclidean", "none"])
def test_controller_torque_rank_deficient(controller_case, null_space):
    c = controller_case
    k = c.k
    out = np.zeros((2, 14))
    for mode, expected in (("filtered", False), ("pd", True)):
        P = kernels.controller_parameters(c.kp, c.kd, c.p_G1Ocm, c.g_o_hat, np.full(14, 1e3), c.period,
                                          mode == "filtered", False, null_space, False)
        Jd2 = np.zeros_like(k.Jd2)  # arm 2's Jacobian lost all rank
        ok = kernels.controller_torque(c.x, c.q_d, c.qdot_d, k.Jd1, Jd2, k.X_WG1, k.X_WG2, k.M, c.g_hat,
                                       c.qdot_prev_invalid, k.bias, c.w_extra, P, out)
        assert ok == expected, mode


def test_controller_torque_dynamic_needs_positive_definite_M(controller_case):
    c = controller_case
    k = c.k
    P = kernels.controller_parameters(c.kp, c.kd, c.p_G1Ocm, c.g_o_hat, np.full(14, 1e3), c.period, True, False,
                                      "dynamic", False)
    ok = kernels.controller_torque(c.x, c.q_d, c.qdot_d, k.Jd1, k.Jd2, k.X_WG1, k.X_WG2, np.zeros((14, 14)),
                                   c.g_hat, c.qdot_prev_invalid, k.bias, c.w_extra, P, np.zeros((2, 14)))
    assert not ok


# ----------------------------------------------------------------------------
# 6. task-space reference sampler


def quintic(tau, T):
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5, (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T


class TwoSegments:
    """A hand-made two-segment table (continuous at the break) and its closed form."""

    def __init__(self, seed):
        rng = np.random.default_rng(seed)
        self.breaks = np.array([0.5, 1.3, 2.6])
        self.segments = []
        p_a, p_r = rng.standard_normal(3), rng.standard_normal(3)
        R_a, R_r = random_rotation(rng), random_rotation(rng)
        for T in np.diff(self.breaks):
            dp_a, dp_r = rng.standard_normal(3), rng.standard_normal(3)
            k_a, k_r = random_unit(rng), random_unit(rng)
            phi_a, phi_r = rng.uniform(0.2, 2.5), rng.uniform(0.2, 2.5)
            self.segments.append((T, p_a, dp_a, p_r, dp_r, (R_a, k_a, phi_a), (R_r, k_r, phi_r)))
            p_a, p_r = p_a + dp_a, p_r + dp_r
            R_a, R_r = R_a @ rot(k_a, phi_a), R_r @ rot(k_r, phi_r)
        rows = []
        for T, p_a0, dp_a, p_r0, dp_r, *rots in self.segments:
            packed = []
            for R_0, k, phi in rots:
                K = skew(k)
                packed.append((R_0, R_0 @ K, R_0 @ K @ K, phi, phi * R_0 @ k))
            rows.append(kernels.reference_table_row(T, p_a0, dp_a, p_r0, dp_r, *packed))
        self.table = np.array(rows)
        self.hold_initial = rng.standard_normal(36)
        self.hold_final = rng.standard_normal(36)

    def expected(self, t):
        if t < self.breaks[0]:
            return self.hold_initial
        if t >= self.breaks[-1]:
            return self.hold_final
        i = max(j for j in range(len(self.segments)) if self.breaks[j] <= t)
        T, p_a0, dp_a, p_r0, dp_r, (R_a0, k_a, phi_a), (R_r0, k_r, phi_r) = self.segments[i]
        s, sdot = quintic((t - self.breaks[i]) / T, T)
        return stack_reference({
            "p_ad": p_a0 + s * dp_a, "R_ad": R_a0 @ rot(k_a, s * phi_a),
            "v_ad": np.concatenate([sdot * dp_a, sdot * phi_a * R_a0 @ k_a]),
            "p_rd_a": p_r0 + s * dp_r, "R_rd1": R_r0 @ rot(k_r, s * phi_r),
            "pdot_rd_a": sdot * dp_r, "omega_rd1": sdot * phi_r * R_r0 @ k_r,
        })

    def sample(self, t):
        out = np.full(36, np.nan)
        kernels.reference_sample(t, self.breaks, self.table, self.hold_initial, self.hold_final, out)
        return out


@pytest.fixture(scope="module")
def two_segments():
    return TwoSegments(SEED + 1000)


def test_reference_table_row_width(two_segments):
    assert two_segments.table.shape == (2, kernels.REFERENCE_TABLE_WIDTH)


@pytest.mark.parametrize("t", [-1.0, 0.4999, 0.5, 0.7, 1.2999, 1.3, 1.9, 2.6 - 1e-9, 2.6, 7.0])
def test_reference_sample_closed_form(two_segments, t):
    np.testing.assert_allclose(two_segments.sample(t), two_segments.expected(t), rtol=0, atol=1e-13)


@pytest.mark.parametrize("t", [0.73, 1.31, 2.2])
def test_reference_sample_rates_are_derivatives(two_segments, t):
    """pdot and omega (dR/dt = S(omega) R) by central differences of the sampled poses."""
    h = 1e-6
    x, xp, xm = two_segments.sample(t), two_segments.sample(t + h), two_segments.sample(t - h)
    x_, xp_, xm_ = (unstack_reference(v) for v in (x, xp, xm))
    for p, R, pdot, omega in (("p_ad", "R_ad", x_["v_ad"][:3], x_["v_ad"][3:]),
                              ("p_rd_a", "R_rd1", x_["pdot_rd_a"], x_["omega_rd1"])):
        np.testing.assert_allclose(pdot, (xp_[p] - xm_[p]) / (2 * h), rtol=0, atol=1e-6)
        S = ((xp_[R] - xm_[R]) / (2 * h)).reshape(3, 3) @ x_[R].reshape(3, 3).T
        np.testing.assert_allclose(np.array([S[2, 1], S[0, 2], S[1, 0]]), omega, rtol=0, atol=1e-6)


@pytest.mark.parametrize("t", [-1.0, 0.5, 3.0])
def test_reference_sample_empty_table(t):
    hold_initial = np.arange(36.0)
    out = np.full(36, np.nan)
    kernels.reference_sample(t, np.array([0.5]), np.zeros((0, kernels.REFERENCE_TABLE_WIDTH)), hold_initial,
                             -hold_initial, out)
    np.testing.assert_array_equal(out, hold_initial)


@pytest.mark.parametrize("t", [np.nan, np.inf, -np.inf])
def test_reference_sample_non_finite_time_is_nan(two_segments, t):
    """No time, no reference: never a hold (and no table row past the end is read)."""
    out = np.zeros(36)
    kernels.reference_sample(t, two_segments.breaks, two_segments.table, two_segments.hold_initial,
                             two_segments.hold_final, out)
    assert np.all(np.isnan(out))


# ----------------------------------------------------------------------------
# 7. wrist wrench of one hand (grasp_wrench_sensor.py)


class Hand:
    def __init__(self, seed):
        rng = np.random.default_rng(seed)
        self.R_WB = np.asfortranarray(random_rotation(rng))
        self.R_BJc = random_rotation(rng)
        self.offsets_B = 0.1 * rng.standard_normal((3, 3))  # columns p_GJc, p_GBcm, p_BoBcm in B
        self.mass = 1.7
        self.f_g = self.mass * GRAVITY_W
        self.I_B = random_spd(rng, 3, 4.0) * 0.01
        self.P = kernels.hand_parameters(self.R_BJc, self.offsets_B, self.mass, self.f_g, self.I_B)
        self.rng = rng

    def expected(self, f_Jc, mu_Jc, w, alpha, a_Bo):
        """Newton-Euler of link 7 about the grasp point G, all in world."""
        R_WJc = self.R_WB @ self.R_BJc
        p_GJc, r, r_cm = (self.R_WB @ self.offsets_B).T
        I_W = self.R_WB @ self.I_B @ self.R_WB.T
        f_J, mu_J = R_WJc @ f_Jc, R_WJc @ mu_Jc
        a_cm = a_Bo + np.cross(alpha, r_cm) + np.cross(w, np.cross(w, r_cm))
        f = f_J + self.f_g - self.mass * a_cm
        mu = (mu_J + np.cross(p_GJc, f_J) + np.cross(r, self.f_g)
              - (I_W @ alpha + np.cross(w, I_W @ w) + np.cross(r, self.mass * a_cm)))
        return np.concatenate([f, mu])

    def run(self, f_Jc, mu_Jc, w, alpha, a_Bo, o):
        h = np.full(12, -3.0)
        kernels.hand_wrench(self.R_WB, f_Jc, mu_Jc, w, alpha, a_Bo, self.P, h, o)
        return h


@pytest.mark.parametrize("o", [0, 6])
@pytest.mark.parametrize("seed", range(3))
def test_hand_wrench_matches_newton_euler(seed, o):
    hand = Hand(SEED + 1100 + seed)
    rng = hand.rng
    args = [10 * rng.standard_normal(3), rng.standard_normal(3), rng.standard_normal(3), 3 * rng.standard_normal(3),
            3 * rng.standard_normal(3)]
    h = hand.run(*args, o)
    np.testing.assert_allclose(h[o:o + 6], hand.expected(*args), rtol=0, atol=1e-12)
    rest = np.ones(12, dtype=bool)
    rest[o:o + 6] = False
    np.testing.assert_array_equal(h[rest], -3.0)


def test_hand_wrench_link_at_rest_carried_by_its_joint():
    """At rest, a joint reaction that balances the link's weight (force -m g at Jc,
    moment -p_JcBcm x m g about Jc) leaves nothing for the object: h = 0."""
    hand = Hand(SEED + 1200)
    R_WJc = hand.R_WB @ hand.R_BJc
    p_GJc, p_GBcm, _ = (hand.R_WB @ hand.offsets_B).T
    f_J = -hand.f_g
    mu_J = -np.cross(p_GBcm - p_GJc, hand.f_g)
    z = np.zeros(3)
    h = hand.run(R_WJc.T @ f_J, R_WJc.T @ mu_J, z, z, z, 0)
    np.testing.assert_allclose(h[:6], 0.0, rtol=0, atol=1e-13)
    # and without the joint holding it, the object carries the weight: f = m g at the grasp
    h = hand.run(z, z, z, z, z, 0)
    np.testing.assert_allclose(h[:3], hand.f_g, rtol=0, atol=1e-13)


def test_hand_wrench_free_tumbling_link():
    """A link in free fall, tumbling torque-free (I alpha + w x I w = 0, a_cm = g),
    with no joint reaction exerts no wrench on the object."""
    hand = Hand(SEED + 1300)
    _, _, r_cm = (hand.R_WB @ hand.offsets_B).T
    I_W = hand.R_WB @ hand.I_B @ hand.R_WB.T
    w = np.array([2.0, -1.0, 3.0])
    alpha = -np.linalg.solve(I_W, np.cross(w, I_W @ w))  # Euler's equations, torque-free
    a_Bo = GRAVITY_W - np.cross(alpha, r_cm) - np.cross(w, np.cross(w, r_cm))
    z = np.zeros(3)
    h = hand.run(z, z, w, alpha, a_Bo, 6)
    np.testing.assert_allclose(h[6:], 0.0, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------
# 8. split of the measured wrenches (estimator.py)


@pytest.mark.parametrize("seed", range(4))
def test_split_wrench(seed):
    rng = np.random.default_rng(SEED + 1400 + seed)
    R1, R2 = random_rotation(rng), random_rotation(rng)
    p1, p2 = rng.standard_normal(3), rng.standard_normal(3)
    p_G1Ocm_G1 = np.array([0.12, -0.04, 0.07])
    h = 10 * rng.standard_normal(12)
    out = np.full(12, np.nan)
    kernels.split_wrench(pose34(R1, p1), pose34(R2, p2), p_G1Ocm_G1, h, out)
    p_o = p1 + R1 @ p_G1Ocm_G1
    np.testing.assert_allclose(out[:6], grasp.grasp_matrix(p1, p2, p_o) @ h, rtol=0, atol=1e-12)  # (3.31)
    np.testing.assert_allclose(out[6:], grasp.internal_force_basis_dual(p1, p2, p_o) @ h, rtol=0, atol=1e-12)
    # and they recompose h (3.32)
    g = grasp.GraspGeometry.from_points(p1, p2, p_o)
    np.testing.assert_allclose(g.compose(out[:6], out[6:]), h, rtol=0, atol=1e-12)
