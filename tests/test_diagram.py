"""dualarm_drake.diagram.loop.AddDualArmLoop: the one wiring of the closed loop.

Its loops are compared with loops wired by hand here (station +
KinetostaticFilterController + sources), step for step; its checks of the
periods and of the set-point arguments are exercised one by one."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dualarm_drake.diagram.loop import (
    AddDualArmLoop,
    JointSetPoint,
    ReferenceSetPoint,
    WaypointSetPoint,
    initial_task_state,
)
from dualarm_drake.math.cooperative import CooperativeReference
from dualarm_drake.station.station import MakeDualArmStation, StationConfig, object_estimate_from_station
from dualarm_drake.systems.clik import ClikConfig
from dualarm_drake.systems.controller import ControllerConfig, ForceLoopConfig, KinetostaticFilterController
from dualarm_drake.systems.reference_ports import stack_reference

FORCE_LOOP = ControllerConfig(force_loop=ForceLoopConfig(k_f=0.5, h_int_d=[5.0, 0.0, 0.0, 0.0, 0.0, 0.0]))


def q_d_off(parts):
    return parts.q0 + 0.01 * np.random.default_rng(1).choice([-1.0, 1.0], size=14)


def run(builder, parts, t):
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(t)
    return parts.plant.GetPositionsAndVelocities(parts.plant.GetMyContextFromRoot(simulator.get_context()))


def test_constant_set_point_loop_equals_a_loop_wired_by_hand():
    """q_d constant, qdot_d = 0: the same trajectory, bit for bit, as the station
    and controller connected here (the force loop on, so the wrist reading is
    in the loop)."""
    parts = MakeDualArmStation()
    q_d = q_d_off(parts)
    builder = DiagramBuilder()
    loop = AddDualArmLoop(builder, parts, FORCE_LOOP, JointSetPoint(q_d))
    assert set(loop.systems()) == {"station", "q_d_source", "qdot_d_source", "controller", "estimator", "lyapunov",
                                 "controller_diagram"}
    x_loop = run(builder, parts, 0.05)

    hand = MakeDualArmStation()
    builder = DiagramBuilder()
    builder.AddSystem(hand.diagram)
    ctrl = builder.AddSystem(KinetostaticFilterController(hand.control_model, FORCE_LOOP,
                                                          object_estimate_from_station(hand), hand.plant.time_step()))
    builder.Connect(builder.AddSystem(ConstantVectorSource(q_d)).get_output_port(), ctrl.get_q_d_input_port())
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(14))).get_output_port(),
                    ctrl.get_qdot_d_input_port())
    builder.Connect(hand.get_state_output_port(), ctrl.get_state_input_port())
    builder.Connect(hand.get_h_output_port(), ctrl.get_h_input_port())
    builder.Connect(ctrl.get_actuation_output_port(), hand.get_actuation_input_port())
    x_hand = run(builder, hand, 0.05)
    assert np.abs(x_hand[14:]).max() > 1e-3  # the arms move toward q_d
    np.testing.assert_array_equal(x_loop, x_hand)


def test_ports_feed_what_the_loop_says():
    """The monitor reads the loop's q_d, the estimator the station's h; with
    measurement_offset the controller reads station h + offset."""
    parts = MakeDualArmStation()
    q_d = q_d_off(parts)
    builder = DiagramBuilder()
    loop = AddDualArmLoop(builder, parts, ControllerConfig(), JointSetPoint(q_d), measurement_offset=True)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    offset = np.arange(12.0)
    loop.h_offset.get_mutable_source_value(loop.h_offset.GetMyMutableContextFromRoot(context)).SetFromVector(offset)
    h = parts.get_h_output_port().Eval(parts.diagram.GetMyContextFromRoot(context))
    ctrl_context = loop.controller.GetMyContextFromRoot(context)
    np.testing.assert_array_equal(loop.controller.get_h_input_port().Eval(ctrl_context), h + offset)
    np.testing.assert_array_equal(loop.controller.get_q_d_input_port().Eval(ctrl_context), q_d)
    np.testing.assert_array_equal(loop.controller.get_qdot_d_input_port().Eval(ctrl_context), np.zeros(14))
    est_context = loop.estimator.GetMyContextFromRoot(context)
    np.testing.assert_array_equal(loop.estimator.get_h_input_port().Eval(est_context), h)
    mon_context = loop.lyapunov.GetMyContextFromRoot(context)
    np.testing.assert_array_equal(loop.lyapunov.get_q_d_input_port().Eval(mon_context), q_d)
    e = q_d - parts.q0  # at rest at q0: V = 1/2 q~^T Kp q~ (3.44)
    assert loop.lyapunov.get_V_output_port().Eval(mon_context)[0] == pytest.approx(
        0.5 * e @ (np.asarray(ControllerConfig().kp) * e), rel=1e-12)


def test_reference_from_waypoints_or_a_port_drives_the_clik_alike():
    """No waypoints (the initial task state held) and a constant stacked
    reference of that state: the same CLIK and plant trajectory."""
    states = []
    for mode in ("waypoints", "port"):
        parts = MakeDualArmStation()
        builder = DiagramBuilder()
        if mode == "waypoints":
            loop = AddDualArmLoop(builder, parts, ControllerConfig(), WaypointSetPoint([]), clik_config=ClikConfig(),
                                  estimator=False, monitor=False)
            assert loop.reference is not None
        else:
            stacked = stack_reference(CooperativeReference.from_state(initial_task_state(parts)))
            port = builder.AddSystem(ConstantVectorSource(stacked)).get_output_port()
            loop = AddDualArmLoop(builder, parts, ControllerConfig(), ReferenceSetPoint(port), clik_config=ClikConfig(),
                                  estimator=False, monitor=False)
            assert loop.reference is None
        assert set(loop.systems()) >= {"station", "clik", "controller"}
        states.append(run(builder, parts, 0.02))
    np.testing.assert_allclose(states[0], states[1], rtol=0, atol=1e-12)


def test_the_clik_and_the_controller_step_at_the_plant_time_step():
    """No config holds a period: the loop gives the CLIK and the controller the plant's time step,
    which the CLIK's periodic update then uses (read back from Drake's own event attribute)."""
    parts = MakeDualArmStation(StationConfig().with_time_step(0.002))
    assert parts.plant.time_step() == 0.002
    builder = DiagramBuilder()
    loop = AddDualArmLoop(builder, parts, FORCE_LOOP, WaypointSetPoint([]), clik_config=ClikConfig())
    clik, controller = loop.clik, loop.controller  # inside the controller diagram
    assert controller.time_step == 0.002 and loop is not None
    assert clik.GetUniquePeriodicDiscreteUpdateAttribute().period_sec() == 0.002
    # (the controller's force-loop update at its time_step: test_controller.test_force_state_update)


def test_set_point_arguments_are_checked():
    parts = MakeDualArmStation()
    cfg = ControllerConfig()
    for set_point in (None, parts.q0, [], {"q_d": parts.q0}):
        with pytest.raises(TypeError, match="set_point must be a WaypointSetPoint, ReferenceSetPoint or "
                                            f"JointSetPoint, got {type(set_point).__name__}"):
            AddDualArmLoop(DiagramBuilder(), parts, cfg, set_point, clik_config=ClikConfig())
    with pytest.raises(TypeError, match="ReferenceSetPoint.reference must be a reference system .* got ndarray"):
        AddDualArmLoop(DiagramBuilder(), parts, cfg, ReferenceSetPoint(np.zeros(36)), clik_config=ClikConfig())
    cases = [
        (WaypointSetPoint([]), dict(), "a WaypointSetPoint feeds a CLIK, so clik_config is needed"),
        (ReferenceSetPoint(None), dict(), "a ReferenceSetPoint feeds a CLIK, so clik_config is needed"),
        (JointSetPoint(parts.q0), dict(clik_config=ClikConfig()), "clik_config is given but the set point is a "
                                                                   "JointSetPoint"),
        (JointSetPoint(parts.q0), dict(q_d0=parts.q0), "q_d0 is given but the set point is a JointSetPoint"),
        (JointSetPoint(np.zeros(13)), dict(), "q_d must be 14 finite numbers"),
        (JointSetPoint(parts.q0, np.full(14, np.nan)), dict(), "qdot_d must be 14 finite numbers"),
    ]
    for set_point, kwargs, message in cases:
        with pytest.raises(ValueError, match=message):
            AddDualArmLoop(DiagramBuilder(), parts, cfg, set_point, **kwargs)
    builder = DiagramBuilder()
    short = builder.AddSystem(ConstantVectorSource(np.zeros(12))).get_output_port()
    with pytest.raises(ValueError, match="reference: the output port .* has size 12, expected 36"):
        AddDualArmLoop(builder, parts, cfg, ReferenceSetPoint(short), clik_config=ClikConfig())
    with pytest.raises(ValueError, match="q_d: the output port .* has size 12, expected 14"):
        AddDualArmLoop(DiagramBuilder(), parts, cfg, JointSetPoint(short))
    # None of the rejected calls added the station anywhere: it still builds into a loop.
    builder = DiagramBuilder()
    AddDualArmLoop(builder, parts, cfg, JointSetPoint(parts.q0))
    builder.Build()


def test_set_points_are_frozen():
    """A set point, once made, says one mode: its fields cannot be rebound."""
    for set_point, field in ((WaypointSetPoint([]), "waypoints"), (ReferenceSetPoint(None), "reference"),
                             (JointSetPoint(np.zeros(14)), "q_d")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(set_point, field, None)


def test_monitor_V_o_uses_the_gravity_estimates():
    """monitor_V_o adds the output V_o of (3.56) with the controller's
    estimates: exact ones give V_o = V, m^ = m / 2 gives V_o - V = U_o / 2 =
    m g z_cm / 2 (the unmodelled half weight's potential)."""
    for factor in (1.0, 0.5):
        parts = MakeDualArmStation()
        m = parts.config.object.mass
        builder = DiagramBuilder()
        cfg = dataclasses.replace(ControllerConfig(), object_mass_factor=factor)
        loop = AddDualArmLoop(builder, parts, cfg, JointSetPoint(parts.q0), monitor_V_o=True, estimator=False)
        assert loop.estimator is None
        context = builder.Build().CreateDefaultContext()
        mon = loop.lyapunov
        plant_context = parts.plant.GetMyMutableContextFromRoot(context)
        for dz in (0.0, 0.02):
            q = parts.q0.copy()
            q[1] += dz
            parts.plant.SetPositions(plant_context, q)
            c = mon.GetMyContextFromRoot(context)
            z_cm = parts.plant.EvalBodyPoseInWorld(plant_context, parts.object_body).translation()[2]
            diff = mon.get_V_o_output_port().Eval(c)[0] - mon.get_V_output_port().Eval(c)[0]
            assert diff == pytest.approx((1.0 - factor) * m * 9.81 * z_cm, rel=1e-9, abs=1e-9)


def test_the_clik_hands_the_controller_its_previous_qdot_d():
    """With a CLIK and the inertia feed-forward (the transport scenario) the controller's
    "qdot_d_previous" is the CLIK's state output, no ZeroOrderHold is added, and at tick k of
    the running closed loop the controller reads [the qdot_d it read at tick k-1; 1]."""
    from dualarm_drake.app.scenario import load_scenario
    from dualarm_drake.app.simulation import build_closed_loop

    sc = load_scenario("transport")
    sc.replay, sc.duration = False, 0.05
    closed = build_closed_loop(sc)
    loop = closed.dual_arm_loop
    assert loop.controller.config.inertia_feedforward and loop.qdot_d_history is None
    assert not [s for s in closed.diagram.GetSystems() if "ZeroOrderHold" in type(s).__name__]
    simulator = Simulator(closed.diagram)
    simulator.Initialize()
    ctrl, dt = loop.controller, sc.station.plant_config.time_step
    seen = []
    for k in range(6):
        if k > 0:  # (AdvanceTo(0) would take the updates at t = 0)
            simulator.AdvanceTo(k * dt)  # tick k, before its updates
        context = ctrl.GetMyContextFromRoot(simulator.get_context())
        seen.append((ctrl.get_qdot_d_input_port().Eval(context).copy(),
                     ctrl.get_qdot_d_previous_input_port().Eval(context).copy()))
    np.testing.assert_array_equal(seen[0][1], np.zeros(15))
    for k in range(1, 6):
        np.testing.assert_array_equal(seen[k][1], np.r_[seen[k - 1][0], 1.0])
    assert np.abs(seen[5][0]).max() > 0.0 and np.abs(seen[5][0] - seen[4][0]).max() > 0.0  # qdot_d moves
