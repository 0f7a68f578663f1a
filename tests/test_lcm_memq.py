"""The controller diagram against Drake's simulated iiwa hardware over LCM (memq://, one process).

Station side, per arm: lcmt_iiwa_command -> IiwaCommandReceiver (torque_only) -> SimIiwaDriver
(torque_only: adds the arm's gravity) -> the plant; the plant's q_i, v_i -> IiwaStatusSender ->
lcmt_iiwa_status, published every control period.  Controller side: lcmt_iiwa_status ->
IiwaStatusReceiver -> the controller diagram's per-arm inputs; its "{arm}.torque_commanded" ->
IiwaCommandSender -> lcmt_iiwa_command, published every control period.  The wrist wrenches go
directly (not over LCM here).  Compared with the direct wiring (diagram.loop.AddDualArmLoop,
exact state, no delay) and with the same hardware wiring through one-period ZeroOrderHolds where
the messages go: the LCM path delays the loop by one period, and differs by that, not by the law.
"""

import numpy as np
import pytest
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm
from pydrake.manipulation import (
    IiwaCommandReceiver,
    IiwaCommandSender,
    IiwaControlMode,
    IiwaStatusReceiver,
    IiwaStatusSender,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import ZeroOrderHold
from sim_iiwa_hardware import add_torque_driver, split_loop

from dualarm_drake.app.scenario import load_scenario
from dualarm_drake.diagram.controller_diagram import (
    POSITION_MEASURED,
    TORQUE_COMMANDED,
    VELOCITY_ESTIMATED,
    WRENCH_MEASURED,
)
from dualarm_drake.diagram.loop import AddDualArmLoop, WaypointSetPoint, initial_task_state
from dualarm_drake.station.station import MakeDualArmStation


def _direct_run(scenario, duration):
    parts = MakeDualArmStation(scenario.station)
    builder = DiagramBuilder()
    AddDualArmLoop(builder, parts, scenario.controller, WaypointSetPoint(scenario.waypoints, initial_task_state(parts)),
                   clik_config=scenario.clik, estimator=False, monitor=False)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(duration)
    return parts.plant.GetPositions(parts.plant.GetMyContextFromRoot(simulator.get_context())).copy(), parts


def _hardware_run(scenario, link: str, duration: float):
    """The scenario's controller diagram and the simulated hardware meeting over memq:// (link "lcm"),
    or wired directly through one-period ZeroOrderHolds where the messages go (link "hold": the status
    holds start at the initial state, the command holds at zero, as the LCM path does)."""
    lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(lcm))
    loop = split_loop(scenario, builder)
    parts, ctrl = loop.parts, loop.ctrl
    period = parts.plant.time_step()
    keep, status_publishers, initial = [], [], []
    for i, arm in enumerate(ctrl.arm_names):
        n = parts.nq_arms[i]
        q_i, v_i = loop.state.get_output_port(i), loop.state.get_output_port(2 + i)
        # The simulated hardware: Drake's driver in torque mode (it adds the arm's gravity).
        driver = add_torque_driver(loop, i, keep)
        builder.Connect(loop.h.get_output_port(i), ctrl.input(arm, WRENCH_MEASURED))
        if link == "hold":
            for measured, port, value in ((q_i, POSITION_MEASURED, parts.q0[parts.arm_slices[i]]),
                                          (v_i, VELOCITY_ESTIMATED, np.zeros(n))):
                hold = builder.AddSystem(ZeroOrderHold(period, n))
                builder.Connect(measured, hold.get_input_port())
                builder.Connect(hold.get_output_port(), ctrl.input(arm, port))
                initial.append((hold, value))
            hold = builder.AddSystem(ZeroOrderHold(period, n))
            builder.Connect(ctrl.output(arm, TORQUE_COMMANDED), hold.get_input_port())
            builder.Connect(hold.get_output_port(), driver.GetInputPort("torque"))
            continue
        command_channel, status_channel = f"IIWA_COMMAND_{arm}", f"IIWA_STATUS_{arm}"  # one channel pair per arm
        # Hardware side: command in, status out (every period).
        command_sub = builder.AddSystem(LcmSubscriberSystem.Make(command_channel, lcmt_iiwa_command, lcm,
                                                                 use_cpp_serializer=True))
        receiver = builder.AddSystem(IiwaCommandReceiver(n, IiwaControlMode.kTorqueOnly))
        builder.Connect(command_sub.get_output_port(), receiver.GetInputPort("lcmt_iiwa_command"))
        builder.Connect(q_i, receiver.GetInputPort("position_measured"))
        builder.Connect(receiver.GetOutputPort("torque"), driver.GetInputPort("torque"))
        status = builder.AddSystem(IiwaStatusSender(n))
        builder.Connect(q_i, status.GetInputPort("position_commanded"))
        builder.Connect(q_i, status.GetInputPort("position_measured"))
        builder.Connect(v_i, status.GetInputPort("velocity_estimated"))
        builder.Connect(receiver.GetOutputPort("torque"), status.GetInputPort("torque_commanded"))
        status_pub = builder.AddSystem(LcmPublisherSystem.Make(status_channel, lcmt_iiwa_status, lcm,
                                                               publish_period=period, use_cpp_serializer=True))
        builder.Connect(status.get_output_port(), status_pub.get_input_port())
        status_publishers.append(status_pub)
        # Controller side: status in, command out (every period).
        status_sub = builder.AddSystem(LcmSubscriberSystem.Make(status_channel, lcmt_iiwa_status, lcm,
                                                                use_cpp_serializer=True))
        status_rx = builder.AddSystem(IiwaStatusReceiver(n))
        builder.Connect(status_sub.get_output_port(), status_rx.get_input_port())
        builder.Connect(status_rx.GetOutputPort("position_measured"), ctrl.input(arm, POSITION_MEASURED))
        builder.Connect(status_rx.GetOutputPort("velocity_estimated"), ctrl.input(arm, VELOCITY_ESTIMATED))
        sender = builder.AddSystem(IiwaCommandSender(n, IiwaControlMode.kTorqueOnly))
        builder.Connect(ctrl.output(arm, TORQUE_COMMANDED), sender.GetInputPort("torque"))
        command_pub = builder.AddSystem(LcmPublisherSystem.Make(command_channel, lcmt_iiwa_command, lcm,
                                                                publish_period=period, use_cpp_serializer=True))
        builder.Connect(sender.get_output_port(), command_pub.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    # A first status from every arm before the controller starts (zeros are not a state): published
    # from the initial state and copied into the subscribers' contexts by Initialize.
    for status_pub in status_publishers:
        status_pub.ForcedPublish(status_pub.GetMyContextFromRoot(root))
    lcm.HandleSubscriptions(0)
    for hold, value in initial:
        hold.GetMyMutableContextFromRoot(root).SetDiscreteState(value)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    return parts.plant.GetPositions(parts.plant.GetMyContextFromRoot(root)).copy(), period, keep


def test_lcm_memq_equals_the_direct_wiring_within_one_period_of_delay():
    """Transport, status and command every control period (1 ms): over 0.3 s the LCM run's joint
    positions stay within 1e-3 rad of the direct run's (measured 2.1e-4 rad, the arms move 2.6e-2 rad);
    over 0.05 s the gap is the one-period delay: the hold wiring is 10x closer to the LCM run than the
    direct one (measured 2.4e-6 vs 4.5e-5 rad)."""
    scenario = load_scenario("transport")
    q_direct, parts = _direct_run(scenario, 0.3)
    q_lcm, period, _ = _hardware_run(scenario, "lcm", 0.3)
    assert period == pytest.approx(1e-3)
    assert np.abs(q_direct - parts.q0).max() > 1e-2
    assert np.abs(q_lcm - q_direct).max() < 1e-3
    q_lcm, _, _ = _hardware_run(scenario, "lcm", 0.05)
    q_hold, _, _ = _hardware_run(scenario, "hold", 0.05)
    q_direct, _ = _direct_run(scenario, 0.05)
    assert np.abs(q_lcm - q_hold).max() < 0.1 * np.abs(q_lcm - q_direct).max()
