"""The controller's damped (J^T)#: on two UR3e arms (square J_i),
next to arm 1's wrist singularity (sin q5 = 0, station/singularities.py), the
filtered law's task torque equals J^T W# W (J^T)#_lambda tau_j computed here with
explicit (J_i J_i^T + lambda_i^2 I)^-1 J_i and the schedule written out below, and
the "damped" / "sigma_min" outputs say which arm is damped.  Far from it the law is
bit for bit the undamped one (lambda_max = 0)."""

import dataclasses

import numpy as np
import pytest
from independent_algebra import grasp_algebra

from dualarm_drake.app.scenario import load_scenario
from dualarm_drake.station.singularities import ur3e_singular_configurations
from dualarm_drake.station.station import MakeDualArmStation, object_estimate_from_station
from dualarm_drake.systems.controller import KinetostaticFilterController

THRESHOLD, LAMBDA_MAX = 0.05, 0.1  # the defaults of ControllerConfig (and of the CLIK)


def schedule(sigma):
    """lambda^2: 0 at and above the threshold, (1 - (sigma/threshold)^2) lambda_max^2 below it."""
    return 0.0 if sigma >= THRESHOLD else (1.0 - (sigma / THRESHOLD) ** 2) * LAMBDA_MAX ** 2


@pytest.fixture(scope="module")
def setup():
    sc = load_scenario("transport_ur3e")
    parts = MakeDualArmStation(sc.station)
    cfg = dataclasses.replace(sc.controller, mode="filtered", null_space_projector="none", force_loop=None,
                              inertia_feedforward=False, filter_damping=False)
    assert cfg.sigma_threshold == THRESHOLD and cfg.lambda_max == LAMBDA_MAX
    return parts, cfg, object_estimate_from_station(parts)


def evaluate(parts, cfg, estimate, q, tau_j):
    """(task torque J^T W# W (J^T)# tau_j, damped, sigma_min) of a fresh controller at q, qdot = 0."""
    ctrl = KinetostaticFilterController(parts.control_model, cfg, estimate, parts.plant.time_step())
    ctx = ctrl.CreateDefaultContext()
    n = q.size
    ctrl.get_state_input_port().FixValue(ctx, np.r_[q, np.zeros(n)])
    ctrl.get_qdot_d_input_port().FixValue(ctx, np.zeros(n))
    ctrl.get_h_input_port().FixValue(ctx, np.zeros(12))
    ctrl.get_q_d_input_port().FixValue(ctx, q)
    tau0 = ctrl.get_tau_commanded_output_port().Eval(ctx).copy()  # g^ + J^T W# g^_o
    ctrl.get_q_d_input_port().FixValue(ctx, q + tau_j / np.asarray(cfg.kp))  # Kp q~ = tau_j
    tau = ctrl.get_tau_commanded_output_port().Eval(ctx).copy()
    return (tau - tau0, tau, ctrl.get_damped_output_port().Eval(ctx).copy(),
            ctrl.get_sigma_min_output_port().Eval(ctx).copy())


def expected_task(parts, estimate, q, tau_j):
    a = grasp_algebra(parts.control_model, q, estimate.p_G1Ocm_G1)
    J, y, sigmas = a["J"], [], []
    for i in (0, 1):
        J_i = J[6 * i:6 * i + 6, 6 * i:6 * i + 6]
        s_i = np.linalg.svd(J_i, compute_uv=False)[-1]
        y.append(np.linalg.solve(J_i @ J_i.T + schedule(s_i) * np.eye(6), J_i @ tau_j[6 * i:6 * i + 6]))
        sigmas.append(s_i)
    undamped = J.T @ a["Wp"] @ a["W"] @ np.linalg.solve(J.T, tau_j)
    return J.T @ a["Wp"] @ a["W"] @ np.concatenate(y), undamped, np.array(sigmas)


TAU_J = np.tile([1.0, 1.0, 1.0, 1.0, 1.0, 0.5], 2)


@pytest.mark.parametrize("q5", [0.0, 0.004, -0.02])
def test_damped_transpose_pinv_near_the_wrist_singularity(setup, q5):
    parts, cfg, est = setup
    q = parts.q0.copy()
    q[:6] = ur3e_singular_configurations(parts.q0[:6])["wrist"]
    q[4] = q5
    task, _, damped, sigma = evaluate(parts, cfg, est, q, TAU_J)
    expected, undamped, sigmas = expected_task(parts, est, q, TAU_J)
    assert sigmas[0] < THRESHOLD <= sigmas[1]
    np.testing.assert_allclose(task, expected, rtol=0, atol=1e-10 * np.abs(expected).max())
    np.testing.assert_array_equal(damped, [1.0, 0.0])
    # sqrt(lambda_min(J_i J_i^T)): absolute rounding about sqrt(eps) sigma_max (0 is ~2e-9 at q5 = 0)
    np.testing.assert_allclose(sigma, sigmas, rtol=1e-8, atol=1e-8)
    # bounded where the undamped J^-T is not (at q5 = 0 it does not exist)
    assert np.linalg.norm(task) < 10.0
    if q5 != 0.0:
        assert np.linalg.norm(undamped) > 2 * np.linalg.norm(task)


def test_far_from_singularities_the_law_is_the_undamped_one(setup):
    parts, cfg, est = setup
    q = parts.q0
    task, tau, damped, sigma = evaluate(parts, cfg, est, q, TAU_J)
    _, tau_undamped, damped0, _ = evaluate(parts, dataclasses.replace(cfg, lambda_max=0.0), est, q, TAU_J)
    expected, undamped, sigmas = expected_task(parts, est, q, TAU_J)
    assert np.all(sigmas > THRESHOLD)
    np.testing.assert_array_equal(tau, tau_undamped)  # bit for bit
    np.testing.assert_array_equal(damped, [0.0, 0.0])
    np.testing.assert_array_equal(damped0, [0.0, 0.0])
    np.testing.assert_allclose(task, undamped, rtol=0, atol=1e-10 * np.abs(undamped).max())
    np.testing.assert_allclose(sigma, sigmas, rtol=1e-8)


def test_pd_mode_damps_nothing_but_reports_sigma_min(setup):
    parts, cfg, est = setup
    q = parts.q0.copy()
    q[:6] = ur3e_singular_configurations(parts.q0[:6])["wrist"]
    _, _, damped, sigma = evaluate(parts, dataclasses.replace(cfg, mode="pd"), est, q, TAU_J)
    np.testing.assert_array_equal(damped, [0.0, 0.0])
    assert sigma[0] < 1e-6 < THRESHOLD < sigma[1]
