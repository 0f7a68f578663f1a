"""Adaptation in the loop: `controller.object_model: identified` on the shipped object_mass_error
scenario (the controller's object mass half the true one).  Without adaptation the rest state
satisfies (3.53), W (J^T)# Kp q~_ss = g_o - g^_o (analysis.rest.rest_conditions, the true mass
against the controller's); with the identifier's estimate fed to g^_o that set-point error falls to
at most 5 % of its value, in two Simulator runs of the same scenario.  And the field's bad input."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from dualarm_drake.analysis.rest import rest_conditions
from dualarm_drake.app.scenario import ScenarioError, load_scenario, validate_scenario
from dualarm_drake.diagram.loop import AddDualArmLoop, WaypointSetPoint, initial_task_state
from dualarm_drake.math.inertial import N_PARAMETERS
from dualarm_drake.station.station import MakeDualArmStation, object_estimate_from_station
from dualarm_drake.systems.controller import ControllerConfig, KinetostaticFilterController


def _run(object_model):
    """(rest report at the end, |p_a - p_ad| at the end (m), estimate log (t, samples x 43) or None,
    the plant's object mass)."""
    scenario = load_scenario("object_mass_error")
    config = dataclasses.replace(scenario.controller, object_model=object_model)
    station = MakeDualArmStation(scenario.station)
    builder = DiagramBuilder()
    x0 = initial_task_state(station)
    loop = AddDualArmLoop(builder, station, config, WaypointSetPoint(scenario.waypoints, x0),
                          clik_config=scenario.clik, estimator=False, monitor=False)
    logger = None
    if loop.identifier is not None:
        logger = builder.AddSystem(VectorLogSink(loop.identifier.get_estimate_output_port().size(), 0.005))
        builder.Connect(loop.identifier.get_estimate_output_port(), logger.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(scenario.duration)
    root = simulator.get_context()
    station_context = station.diagram.GetMyContextFromRoot(root)
    x = station.get_state_output_port().Eval(station_context)
    h = station.get_h_output_port().Eval(station_context)
    q_d = loop.q_d.Eval(loop.controller_diagram.diagram.GetMyContextFromRoot(root))
    # (3.53) with the true mass: the scenario's controller (given values, m^ = factor m) states the prediction
    report = rest_conditions(station.control_model, scenario.controller, object_estimate_from_station(station), x, h,
                             q_d, station.object_body.default_mass())
    error = np.linalg.norm(initial_task_state(station, x[:station.control_model.nq]).p_a - x0.p_a)
    estimates = None
    if logger is not None:
        log = logger.FindLog(root)
        estimates = (log.sample_times(), log.data().T)
    return report, error, estimates, station.object_body.default_mass()


@pytest.fixture(scope="module")
def runs():
    return {model: _run(model) for model in ("given", "identified")}


def test_identified_object_removes_the_set_point_error_of_353(runs):
    given, error_given, _, _ = runs["given"]
    adapted, error_adapted, (t, estimates), m_true = runs["identified"]
    assert given.speed < 1e-3 and adapted.speed < 1e-3  # both at rest at the end
    # Without adaptation: the rest state is (3.53)'s, W (J^T)# Kp q~ = g_o - g^_o (here 0.5 m g up).
    c = given.get("W (J^T)# Kp q~")
    assert np.linalg.norm(c.predicted) > 1.0
    assert c.max_abs <= 1e-3 * np.abs(c.predicted).max(), (c.measured, c.predicted)
    # With it: the same quantity at most 5 % of that, and the object's position error too.
    measured_adapted = adapted.get("W (J^T)# Kp q~").measured
    ratio = np.linalg.norm(measured_adapted) / np.linalg.norm(c.measured)
    assert ratio <= 0.05, (ratio, measured_adapted, c.measured)
    assert error_given > 1e-4 and error_adapted <= 0.05 * error_given, (error_given, error_adapted)
    # The internal force stays what (3.53) says in both: zero.
    for report in (given, adapted):
        h_int = report.get("h_int = V# h").measured
        assert np.linalg.norm(h_int[:3]) <= 1e-3 * np.linalg.norm(c.predicted)
    # Adaptation switched on once the mass and two COM components were known, and not at the start.
    known = estimates[:, 3 * N_PARAMETERS:4 * N_PARAMETERS] != 0
    on = known[:, 0] & (known[:, 1:4].sum(axis=1) >= 2)
    assert on[-1] and not on[0]
    t_on = t[np.argmax(on)]
    assert 0.0 < t_on < 1.0
    assert estimates[-1, 0] == pytest.approx(m_true, rel=0.01)  # the plant's mass, not the given half
    print(f"\n(3.53) |W (J^T)# Kp q~|: given {np.linalg.norm(c.measured):.4g} N (predicted "
          f"{np.linalg.norm(c.predicted):.4g} N), identified {np.linalg.norm(measured_adapted):.4g} N "
          f"(ratio {ratio:.3g}); |p_a - p_ad|: given {1e3 * error_given:.4g} mm, identified "
          f"{1e3 * error_adapted:.4g} mm; adaptation on at t = {t_on:.3f} s; m^ = {estimates[-1, 0]:.5g} kg")


def test_object_model_names_the_field():
    scenario = load_scenario("object_mass_error", validate=False)
    scenario.controller.object_model = "learned"
    with pytest.raises(ScenarioError, match="controller.object_model"):
        validate_scenario(scenario)
    with pytest.raises(ValueError, match="controller.object_model"):
        ControllerConfig(object_model="adaptive").validate()
    with pytest.raises(ValueError, match="controller.object_model.*object_mass_factor"):
        ControllerConfig(object_model="identified", object_mass_factor=0.0).validate()


def test_identified_controller_without_an_identifier_says_so():
    scenario = load_scenario("object_mass_error")
    station = MakeDualArmStation(scenario.station)
    config = dataclasses.replace(scenario.controller, object_model="identified")
    controller = KinetostaticFilterController(station.control_model, config, object_estimate_from_station(station),
                                              station.plant.time_step())
    context = controller.CreateDefaultContext()
    n = station.control_model.nq
    controller.get_state_input_port().FixValue(context, np.r_[station.q0, np.zeros(n)])
    controller.get_q_d_input_port().FixValue(context, station.q0)
    controller.get_qdot_d_input_port().FixValue(context, np.zeros(n))
    controller.get_h_input_port().FixValue(context, np.zeros(12))
    with pytest.raises(RuntimeError, match="controller.object_model"):
        controller.get_actuation_output_port().Eval(context)
    # a given model has no such input
    with pytest.raises(ValueError, match="controller.object_model"):
        KinetostaticFilterController(station.control_model, scenario.controller,
                                     object_estimate_from_station(station),
                                     station.plant.time_step()).get_object_estimate_input_port()
