"""A constant joint-space set point q_d in a scenario (no waypoints, no CLIK):
the shipped set_point_pd in the Simulator against the chapter's closed-form
rest (3.39), computed here with tests/independent_algebra.py, and the
scenario's errors."""

import numpy as np
import pytest
from independent_algebra import grasp_algebra

from dualarm_drake.app.scenario import ScenarioError, load_scenario, validate_scenario
from dualarm_drake.app.simulation import build_closed_loop, run_closed_loop
from dualarm_drake.station.station import object_estimate_from_station
from dualarm_drake.systems.waypoints import Waypoint


@pytest.fixture(scope="module")
def set_point():
    scenario = load_scenario("set_point_pd")
    scenario.replay = False
    loop = build_closed_loop(scenario)
    return loop, run_closed_loop(loop)


@pytest.mark.slow
def test_inconsistent_set_point_under_pd_gives_the_internal_force_of_3_39(set_point):
    loop, result = set_point
    logs = result.logs
    assert result.failure is None and loop.dual_arm_loop.clik is None and "e" not in logs
    q_d = np.asarray(loop.scenario.q_d)
    np.testing.assert_array_equal(logs["q_d"], np.tile(q_d, (len(logs["t"]), 1)))
    np.testing.assert_array_equal(logs["qdot_d"], 0.0)
    n = loop.station.nq
    x = logs["x"][-1]
    assert np.abs(x[n:]).max() < 1e-4  # at rest
    q = x[:n]
    # (3.38) at rest: Kp q~ = J^T (h - W# g_o), so h_int = V# h = V# (J^T)# Kp q~ (3.39).
    A = grasp_algebra(loop.station.control_model, q, object_estimate_from_station(loop.station).p_G1Ocm_G1)
    kp = np.asarray(loop.scenario.controller.kp, dtype=float)
    predicted = A["Vd"] @ A["JtT_E"] @ (kp * (q_d - q))
    h_int = logs["h_int"][-1]
    print(f"set_point_pd: h_int {h_int.round(5)}, predicted (3.39) {predicted.round(5)}")
    assert np.linalg.norm(predicted) > 1.0  # the set point is inconsistent: a real internal wrench
    np.testing.assert_allclose(h_int, predicted, atol=1e-3)
    # The task pose the logs compare with is the (held) pose of q_d: the run's relative error is the
    # inconsistency, about 4 mm of stretch that the closed chain cannot follow.
    assert 1e-3 < result.metrics["relative_position_error_max_m"] < 1e-2
    assert "clik_error_max" not in result.metrics


def test_set_point_errors_name_the_field():
    scenario = load_scenario("set_point_pd")
    scenario.waypoints = [Waypoint(name="lift", duration=0.5, p_Wa=[0.0, 0.0, 0.9])]
    with pytest.raises(ScenarioError, match=r"q_d and waypoints both set .* give one of the two"):
        validate_scenario(scenario)
    scenario = load_scenario("set_point_pd")
    scenario.q_d = scenario.q_d[:13]
    with pytest.raises(ScenarioError, match=r"q_d must have 14 entries"):
        build_closed_loop(scenario)
