"""The controller as its own Diagram, with per-arm neutral ports.

`MakeDualArmController` builds the set point (a reference feeding the CLIK, or
a constant / external q_d), the KinetostaticFilterController (3.40) (its force
loop (3.61) when the config asks) and, with `measurement_offset`, a constant
offset on the wrist reading, into one Diagram that knows nothing of what is on
the other side: the in-process station (diagram.loop.AddDualArmLoop wires it to
the plant) or the arms' drivers over LCM.

Exported ports, per arm `{arm}` (the scene's arm names, e.g. iiwa_1), in the
style of Drake's stations (manipulation/station, examples/hardware_sim):

  input  "{arm}.position_measured"    q_i (n_i), rad
  input  "{arm}.velocity_estimated"   v_i (n_i), rad/s
  input  "{arm}.wrench_measured"      h_i = [f_i; mu_i] (6), the wrench hand i exerts on the
                                      object at its grasp point G_i, world, N and N m (station "h")
  output "{arm}.position_commanded"   q_d,i (n_i): the CLIK's (or the constant) set point
  output "{arm}.actuation"            tau_i (n_i): the law's whole joint torque, gravity included,
                                      what an ideal actuator (the in-process plant) applies
  output "{arm}.torque_commanded"     tau_i - g^_i(q_i) (n_i): the torque for a driver that adds
                                      the arm's own gravity compensation (with torque_command)

and stacked, for logging and analysis:

  output "q_d", "qdot_d"              the set point the law reads (n1 + n2 each)
  output "actuation"                  [tau_1; tau_2] (n1 + n2)
  output "controller.{port}"          tau_commanded, saturated, sigma_min, damped
  output "clik.{port}"                e, sigma_min, qdot_d_previous (with a CLIK)
  output "reference.{port}"           the reference's ports (with a reference system inside)
  input  "reference"                  the stacked reference (36), when it comes from outside
  input  "q_d", "qdot_d"              an external set point (no CLIK)
  input  "object_estimate"            the ObjectIdentifier's estimate (43), with
                                      controller.object_model "identified"

With `stacked_ports` the per-arm ports are left out and the stacked inputs
"state" [q1; q2; v1; v2] and "h" [h1; h2] go straight to the law: the
in-process loop wires the station's stacked ports to them, so no split/stack
system lies on its path (the loop is not slower than before the split).

The torque command.  Drake's simulated iiwa driver in torque mode and the real
iiwa under FRI's torque overlay both apply  tau_sent + g(q), the arm's own
gravity compensation from a model of the arm alone, not of the held object:
"{arm}.torque_commanded" is the law's torque minus the controller model's
gravity compensation, computed by Drake's InverseDynamics (gravity mode) on the
control model at the measured q ("arm_gravity"), so the arm receives the law's
torque and keeps J^T W# g^_o, the object's share (docs/method.md, the torque at
the driver boundary).  It is evaluated only where a caller asks for it (`torque_command`; the
in-process loop applies "{arm}.actuation" and leaves it out).

The systems inside keep their names (reference, clik, controller, q_d, qdot_d,
h_offset, h_reading, the per-arm adapters state_mux, h_mux, actuation_demux,
q_d_demux), so a caller reaches their contexts from the root context.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Adder,
    ConstantVectorSource,
    Demultiplexer,
    Gain,
    Multiplexer,
    PassThrough,
    ZeroOrderHold,
)

from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.station import ObjectEstimate
from dualarm_drake.systems.clik import ClikConfig, ClikIntegrator
from dualarm_drake.systems.controller import AddQdotDHistory, ControllerConfig, KinetostaticFilterController

#: Per-arm port names (module docstring).
POSITION_MEASURED, VELOCITY_ESTIMATED, WRENCH_MEASURED = "position_measured", "velocity_estimated", "wrench_measured"
POSITION_COMMANDED, ACTUATION, TORQUE_COMMANDED = "position_commanded", "actuation", "torque_commanded"
WRENCH_SIZE = 6

_CONTROLLER_OUTPUTS = ("tau_commanded", "saturated", "sigma_min", "damped")
_CLIK_OUTPUTS = ("e", "sigma_min", "qdot_d_previous")


def arm_port(arm: str, port: str) -> str:
    """The exported name of an arm's port: "{arm}.{port}"."""
    return f"{arm}.{port}"


@dataclass(kw_only=True)
class DualArmController:
    """The controller diagram and the systems in it (None where it has none)."""

    diagram: Diagram
    model: ControlModel  # kept here: Drake's InverseDynamics ("arm_gravity") does not keep its plant alive
    arm_names: tuple
    nq_arms: tuple
    controller: KinetostaticFilterController
    reference: object = None
    clik: ClikIntegrator | None = None
    q_d_source: ConstantVectorSource | None = None
    qdot_d_source: ConstantVectorSource | None = None
    h_offset: ConstantVectorSource | None = None
    h_reading: Adder | None = None
    qdot_d_history: ZeroOrderHold | None = None
    qdot_d_mux: Multiplexer | None = None
    qdot_d_valid: ConstantVectorSource | None = None

    def input(self, arm: str, port: str):
        return self.diagram.GetInputPort(arm_port(arm, port))

    def output(self, arm: str, port: str):
        return self.diagram.GetOutputPort(arm_port(arm, port))

    def systems(self) -> dict:
        """name -> system of the controller's systems that are present (the diagram's leaves of the law)."""
        names = ("reference", "clik", "q_d_source", "qdot_d_source", "controller", "qdot_d_mux", "qdot_d_valid",
                 "qdot_d_history", "h_offset", "h_reading")
        return {name: getattr(self, name) for name in names if getattr(self, name) is not None}


def _add(builder, name, system):
    builder.AddSystem(system)
    system.set_name(name)
    return system


def MakeDualArmController(
    model: ControlModel,
    controller_config: ControllerConfig,
    object_estimate: ObjectEstimate,
    *,
    clik_config: ClikConfig | None = None,
    reference=None,
    reference_input: bool = False,
    q_d0=None,
    q_d=None,
    qdot_d=None,
    q_d_input: bool = False,
    measurement_offset: bool = False,
    torque_command: bool = True,
    stacked_ports: bool = False,
    time_step: float,
    name: str = "dualarm_controller",
) -> DualArmController:
    """The controller diagram (module docstring).  The set point is one of
      reference: a reference system (not yet in any builder) feeding the CLIK;
      reference_input: the CLIK reads the exported input "reference" (36);
      q_d (qdot_d, default zeros): constant arrays (n1 + n2), no CLIK;
      q_d_input: the exported inputs "q_d", "qdot_d", no CLIK.
    clik_config / q_d0: the CLIK's config and initial q_d (with a reference).
    measurement_offset: the law reads the wrist wrenches + a constant offset (zero at first).
    torque_command: add "{arm}.torque_commanded" (the arm gravity's InverseDynamics with it); the
      in-process loop, which applies "{arm}.actuation", leaves it out.
    time_step: the CLIK's and the law's period: the simulated (or real) plant's step.
    stacked_ports: instead of the per-arm ports, the stacked inputs "state" [q1; q2; v1; v2] and
      "h" [h1; h2] and the stacked outputs only (the in-process loop: no split/stack systems).
    The caller checks the arguments' consistency (diagram.loop.AddDualArmLoop does)."""
    n1, n2 = model.nq_arms
    n = n1 + n2
    arms = model.arm_names
    with_clik = reference is not None or reference_input
    clik = ClikIntegrator(model, clik_config, q_d0, time_step) if with_clik else None
    controller = KinetostaticFilterController(model, controller_config, object_estimate, time_step)
    builder = DiagramBuilder()
    record = {}
    exported = {}  # exported output name -> OutputPort inside

    if with_clik:
        _add(builder, "clik", clik)
        if reference_input:
            builder.ExportInput(clik.get_reference_input_port(), "reference")
        else:
            record["reference"] = _add(builder, "reference", reference)
            builder.Connect(reference.get_reference_output_port(), clik.get_reference_input_port())
            for i in range(reference.num_output_ports()):
                port = reference.get_output_port(i)
                exported[f"reference.{port.get_name()}"] = port
        q_d_port, qdot_d_port = clik.get_q_d_output_port(), clik.get_qdot_d_output_port()
        exported.update({f"clik.{p}": clik.GetOutputPort(p) for p in _CLIK_OUTPUTS})
    elif q_d_input:
        q_d_pass = _add(builder, "q_d", PassThrough(n))
        qdot_d_pass = _add(builder, "qdot_d", PassThrough(n))
        builder.ExportInput(q_d_pass.get_input_port(), "q_d")
        builder.ExportInput(qdot_d_pass.get_input_port(), "qdot_d")
        q_d_port, qdot_d_port = q_d_pass.get_output_port(), qdot_d_pass.get_output_port()
    else:
        record["q_d_source"] = _add(builder, "q_d", ConstantVectorSource(np.asarray(q_d, dtype=float)))
        record["qdot_d_source"] = _add(builder, "qdot_d", ConstantVectorSource(
            np.zeros(n) if qdot_d is None else np.asarray(qdot_d, dtype=float)))
        q_d_port, qdot_d_port = record["q_d_source"].get_output_port(), record["qdot_d_source"].get_output_port()

    _add(builder, "controller", controller)
    if controller_config.object_model == "identified":
        builder.ExportInput(controller.get_object_estimate_input_port(), "object_estimate")
    builder.Connect(q_d_port, controller.get_q_d_input_port())
    builder.Connect(qdot_d_port, controller.get_qdot_d_input_port())
    if controller.config.inertia_feedforward:
        if with_clik:  # the CLIK's own state: no event of its own
            builder.Connect(clik.get_qdot_d_previous_output_port(), controller.get_qdot_d_previous_input_port())
        else:
            history = AddQdotDHistory(builder, controller, qdot_d_port)
            record.update(qdot_d_mux=history.mux, qdot_d_valid=history.valid, qdot_d_history=history.hold)

    # The law's stacked state [q1; q2; v1; v2] and wrist reading [h1; h2]: from the per-arm inputs, or
    # exported as they are (stacked_ports: the in-process loop, no split/stack systems on its path).
    state_sinks = [controller.get_state_input_port()]
    if stacked_ports:
        h_mux = None
    else:
        state_mux = _add(builder, "state_mux", Multiplexer([n1, n2, n1, n2]))
        h_mux = _add(builder, "h_mux", Multiplexer([WRENCH_SIZE, WRENCH_SIZE]))
        for i, arm in enumerate(arms):
            builder.ExportInput(state_mux.get_input_port(i), arm_port(arm, POSITION_MEASURED))
            builder.ExportInput(state_mux.get_input_port(2 + i), arm_port(arm, VELOCITY_ESTIMATED))
            builder.ExportInput(h_mux.get_input_port(i), arm_port(arm, WRENCH_MEASURED))
    h_sink = controller.get_h_input_port()
    h_port = None if h_mux is None else h_mux.get_output_port(0)
    if measurement_offset:
        offset = _add(builder, "h_offset", ConstantVectorSource(np.zeros(2 * WRENCH_SIZE)))
        adder = _add(builder, "h_reading", Adder(2, 2 * WRENCH_SIZE))
        builder.Connect(offset.get_output_port(), adder.get_input_port(1))
        builder.Connect(adder.get_output_port(), h_sink)
        record.update(h_offset=offset, h_reading=adder)
        h_sink = adder.get_input_port(0)
    if h_port is None:
        builder.ExportInput(h_sink, "h")
    else:
        builder.Connect(h_port, h_sink)

    commands = [(controller.get_actuation_output_port(), ACTUATION, "actuation_demux"),
                (q_d_port, POSITION_COMMANDED, "q_d_demux")]
    if torque_command:  # the command to a driver that adds the arm's gravity: tau - g^(q) (module docstring)
        gravity = _add(builder, "arm_gravity", InverseDynamics(
            model.plant, InverseDynamics.InverseDynamicsMode.kGravityCompensation))
        state_sinks.append(gravity.get_input_port_estimated_state())
        minus_gravity = _add(builder, "minus_arm_gravity", Gain(-1.0, n))
        builder.Connect(gravity.get_output_port_generalized_force(), minus_gravity.get_input_port())
        torque_sent = _add(builder, "torque_sent", Adder(2, n))
        builder.Connect(controller.get_actuation_output_port(), torque_sent.get_input_port(0))
        builder.Connect(minus_gravity.get_output_port(), torque_sent.get_input_port(1))
        commands.append((torque_sent.get_output_port(), TORQUE_COMMANDED, "torque_demux"))
        exported["torque_commanded"] = torque_sent.get_output_port()

    if stacked_ports:
        builder.ExportInput(state_sinks[0], "state")
        for sink in state_sinks[1:]:
            builder.ConnectInput("state", sink)
    else:
        for sink in state_sinks:
            builder.Connect(state_mux.get_output_port(0), sink)

    # The stacked outputs -> per-arm commands (not with stacked_ports).
    for stacked, per_arm, demux_name in [] if stacked_ports else commands:
        demux = _add(builder, demux_name, Demultiplexer([n1, n2]))
        builder.Connect(stacked, demux.get_input_port(0))
        for i, arm in enumerate(arms):
            builder.ExportOutput(demux.get_output_port(i), arm_port(arm, per_arm))
    exported.update({"q_d": q_d_port, "qdot_d": qdot_d_port, "actuation": controller.get_actuation_output_port()})
    exported.update({f"controller.{p}": controller.GetOutputPort(p) for p in _CONTROLLER_OUTPUTS})
    for exported_name, port in exported.items():
        builder.ExportOutput(port, exported_name)

    diagram = builder.Build()
    diagram.set_name(name)
    return DualArmController(diagram=diagram, model=model, arm_names=arms, nq_arms=(n1, n2), controller=controller,
                             clik=clik, **record)

