"""One wiring of the chapter's closed loop (docs/method.md sections 3, 5, 6).

  controller diagram (diagram.controller_diagram.MakeDualArmController):
    reference --(reference 36)--> ClikIntegrator --(q_d, qdot_d)--> KinetostaticFilterController
  controller diagram "actuation" --> station "actuation"
  station "state", "h" --> controller diagram "state", "h"   (its stacked ports: no split/stack systems)
  ClikIntegrator --(qdot_d_previous)--> controller   (inertia_feedforward; without a CLIK:
                                                       [qdot_d; 1] --ZeroOrderHold--> controller)
  station --(state, h)--> InternalForceEstimator (h_ext, h_int)
  station state, q_d --> LyapunovMonitor (V, dissipation[, V_o])
  "h", "state" read by the controller --> ObjectIdentifier --(estimate)--> controller diagram
                                          "object_estimate"   (controller.object_model "identified")

`AddDualArmLoop` adds the station and the controller diagram (the same one a
process facing real drivers runs) to a DiagramBuilder, connects its stacked
ports (`ConnectControllerToStation`) and the estimator and monitor through the
port accessors, and returns the systems in a `DualArmLoop`; the controller
diagram's outputs are reached by name (`DualArmLoop.output`), its systems'
contexts from the root context.  Every user of
the loop builds it here and adds only what it needs on top (loggers, a
visualiser, disturbances):

* the scenario's run: the reference from waypoints, the CLIK, the controller,
  the estimator and the monitor (app.simulation adds the loggers);
* a constant set point (the static hold, the regulation loop of the stability
  results): `JointSetPoint(q_d)` of an array (qdot_d = 0), no CLIK;
* the caller's own sources: `ReferenceSetPoint` of a reference system or of a
  stacked reference port (36) feeding the CLIK, or `JointSetPoint` of output ports;
* the measurement path: `measurement_offset=True` puts a constant offset
  (zero at first) between the station's "h" and the controller's, through
  which a linearisation perturbs the wrist reading.

The plant, the CLIK and the controller run at one time step: the CLIK and the
controller are given the plant's (`station.plant.time_step()`).

With the inertia feed-forward the controller reads qdot_d[k-1] from its input
"qdot_d_previous": with a CLIK, the CLIK's state output of the same name (the
qdot of its previous step, written by the update it runs anyway); without
one, Drake C++ systems hold it (systems.controller.AddQdotDHistory: a
Multiplexer of qdot_d and a constant 1, a ZeroOrderHold at the time step),
recorded as `DualArmLoop.qdot_d_history` (the hold), `qdot_d_mux` and
`qdot_d_valid`.  Both give the values the controller's former Python update
event stored; every periodic event costs the 1 kHz loop about 2 % of its time
(the hold's C++ event about what the Python one did), hence the CLIK's.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import OutputPort
from pydrake.systems.primitives import Adder, ConstantVectorSource, Multiplexer, ZeroOrderHold

from dualarm_drake.diagram.controller_diagram import DualArmController, MakeDualArmController
from dualarm_drake.math.cooperative import CooperativeState, grasp_poses_from_task
from dualarm_drake.station.closed_chain_ik import UnreachableError, solve_grasp_configuration
from dualarm_drake.station.station import ObjectEstimate, StationParts, object_estimate_from_station
from dualarm_drake.systems.clik import ClikConfig, ClikIntegrator
from dualarm_drake.systems.controller import ControllerConfig, KinetostaticFilterController
from dualarm_drake.systems.estimator import InternalForceEstimator
from dualarm_drake.systems.lyapunov import LyapunovMonitor
from dualarm_drake.systems.object_identification import IdentificationConfig, ObjectIdentifier, controller_prior
from dualarm_drake.systems.reference import TaskSpaceReference
from dualarm_drake.systems.reference_ports import REFERENCE_SIZE
from dualarm_drake.systems.safety_monitor import SafetyMonitor


@dataclass(frozen=True)
class WaypointSetPoint:
    """The set point of a task through waypoints (a list of Waypoint): a
    TaskSpaceReference from `initial_state` (default: the task state at
    station.q0) through them feeds the CLIK."""

    waypoints: list
    initial_state: CooperativeState | None = None


@dataclass(frozen=True)
class ReferenceSetPoint:
    """The caller's reference feeding the CLIK: a reference system not yet in the
    builder (added by AddDualArmLoop, with a get_reference_output_port()) or a
    stacked reference output port (36) already in it."""

    reference: object


@dataclass(frozen=True)
class JointSetPoint:
    """The controller's q_d and qdot_d straight, without a CLIK: each n1 + n2
    numbers (a ConstantVectorSource is added) or an output port of that size;
    qdot_d defaults to zeros."""

    q_d: object
    qdot_d: object = None


#: What AddDualArmLoop's `set_point` may be.
SetPoint = WaypointSetPoint | ReferenceSetPoint | JointSetPoint


@dataclass(kw_only=True)
class DualArmLoop:
    """The systems AddDualArmLoop added (None where the loop has none) and the
    ports the controller reads its set point and its wrist reading from."""

    station: StationParts  # its diagram is in the builder; its ports: the StationParts accessors
    controller_diagram: DualArmController  # the controller as its own diagram (diagram.controller_diagram)
    controller: KinetostaticFilterController  # in controller_diagram, as the set point's systems below
    q_d: OutputPort  # the controller diagram's "q_d": what its law (and the monitor) reads
    qdot_d: OutputPort  # the controller diagram's "qdot_d"
    h: OutputPort  # what the controller diagram's wrist inputs read: the station's "h" or a fault's
    object_estimate: ObjectEstimate
    reference: object = None  # the reference system, when the loop added one
    clik: ClikIntegrator | None = None
    q_d_source: ConstantVectorSource | None = None  # a constant set point's sources
    qdot_d_source: ConstantVectorSource | None = None
    estimator: InternalForceEstimator | None = None
    lyapunov: LyapunovMonitor | None = None
    identifier: ObjectIdentifier | None = None  # reads what the controller reads ("h", "state")
    h_offset: ConstantVectorSource | None = None  # measurement_offset: the offset (12) ...
    h_reading: Adder | None = None  # ... and the wrist reading + offset (in controller_diagram)
    # inertia_feedforward: the controller's "qdot_d_previous" = the hold of [qdot_d; 1] (AddQdotDHistory)
    qdot_d_history: ZeroOrderHold | None = None
    qdot_d_mux: Multiplexer | None = None
    qdot_d_valid: ConstantVectorSource | None = None

    def output(self, name: str) -> OutputPort:
        """The controller diagram's exported output `name` (diagram.controller_diagram), e.g.
        "controller.tau_commanded", "clik.e", "reference.reference", "actuation"."""
        return self.controller_diagram.diagram.GetOutputPort(name)

    def systems(self) -> dict:
        """name -> system, for the systems of the loop that are present (the controller
        diagram's leaves by their own names, the diagram as "controller_diagram")."""
        names = ("reference", "clik", "q_d_source", "qdot_d_source", "controller", "qdot_d_mux",
                 "qdot_d_valid", "qdot_d_history", "estimator", "lyapunov", "identifier", "h_offset", "h_reading")
        found = {name: getattr(self, name) for name in names if getattr(self, name) is not None}
        return {"station": self.station.diagram, **found, "controller_diagram": self.controller_diagram.diagram}


def initial_task_state(station: StationParts, q=None) -> CooperativeState:
    """The cooperative task state (3.2)-(3.5) at q (n1 + n2; default the station's initial configuration q0)."""
    model = station.control_model
    context = model.CreateDefaultContext()
    model.plant.SetPositions(context, station.q0 if q is None else q)
    kin = model.calc(context, with_dynamics=False)
    return CooperativeState.from_grasp_poses(
        kin.X_WG1.translation(), kin.X_WG1.rotation().matrix(), kin.X_WG2.translation(), kin.X_WG2.rotation().matrix()
    )


class UnreachableWaypoint(ValueError):
    """A waypoint whose task pose the closed chain cannot reach (`check_waypoints_reachable`)."""


def check_waypoints_reachable(station: StationParts, reference: TaskSpaceReference, waypoints) -> None:
    """Solves the closed chain at the pose of `reference` (made from `waypoints`) at the end of every
    waypoint, each from the previous solution, so that an unreachable waypoint is reported before a
    run, by index and name (UnreachableWaypoint)."""
    q_seed = station.q0
    for i, (wp, t) in enumerate(zip(waypoints, reference.waypoint_times()[1:])):
        ref = reference.reference_at(t)
        (p1, R1), (p2, R2) = grasp_poses_from_task(ref.p_ad, ref.R_ad, ref.p_rd_a, ref.R_rd1)
        X1 = RigidTransform(RotationMatrix(R1), p1)
        X2 = RigidTransform(RotationMatrix(R2), p2)
        try:
            q_seed = solve_grasp_configuration(station.control_model, X1, X2, seeds=[q_seed, station.q0])
        except UnreachableError as e:
            label = f"waypoints[{i}]" + (f" '{wp.name}'" if wp.name else "")
            raise UnreachableWaypoint(f"{label} is unreachable: {e}") from None


def ConnectSafetyMonitor(builder, monitor: SafetyMonitor, loop: DualArmLoop) -> SafetyMonitor:
    """Adds `monitor` to `builder` on the station's state and wrist reading and the loop's
    reference (the controller diagram's "reference.reference"); returns it."""
    builder.AddSystem(monitor)
    builder.Connect(loop.station.get_state_output_port(), monitor.get_state_input_port())
    builder.Connect(loop.station.get_h_output_port(), monitor.get_h_input_port())
    builder.Connect(loop.output("reference.reference"), monitor.get_reference_input_port())
    return monitor


def _check_vector_or_port(name, value, size):
    """`value` as an OutputPort of `size` or as `size` finite floats; ValueError naming `name` otherwise."""
    if isinstance(value, OutputPort):
        if value.size() != size:
            raise ValueError(f"{name}: the output port '{value.get_name()}' has size {value.size()}, expected {size}")
        return value
    a = np.asarray(value, dtype=float)
    if a.shape != (size,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {size} finite numbers or an output port, got shape {a.shape}")
    return a


def ConnectControllerToStation(builder, controller: DualArmController, station: StationParts, *,
                               state_source: OutputPort | None = None, h_source: OutputPort | None = None,
                               actuation_sink=None) -> OutputPort:
    """The in-process wiring of a controller diagram with stacked ports (both already in
    `builder`): the station's "state" [q1; q2; v1; v2] and "h" [h1; h2] into its "state" and
    "h", its "actuation" into the station's (or the given source / sink instead,
    diagram.faults).  Returns the h port read."""
    diagram = controller.diagram
    builder.Connect(station.get_state_output_port() if state_source is None else state_source,
                    diagram.GetInputPort("state"))
    h_port = station.get_h_output_port() if h_source is None else h_source
    builder.Connect(h_port, diagram.GetInputPort("h"))
    builder.Connect(diagram.GetOutputPort("actuation"),
                    station.get_actuation_input_port() if actuation_sink is None else actuation_sink)
    return h_port


def _port_or_source(builder, name, value):
    """(port, source): an OutputPort as given, or the port of a ConstantVectorSource of `value` added here."""
    if isinstance(value, OutputPort):
        return value, None
    source = builder.AddSystem(ConstantVectorSource(value))
    source.set_name(name)
    return source.get_output_port(), source


def AddDualArmLoop(
    builder,
    station: StationParts,
    controller_config: ControllerConfig,
    set_point: SetPoint,
    *,
    clik_config: ClikConfig | None = None,
    object_estimate: ObjectEstimate | None = None,
    q_d0=None,
    estimator: bool = True,
    monitor: bool = True,
    monitor_V_o: bool = False,
    measurement_offset: bool = False,
    state_source: OutputPort | None = None,
    h_source: OutputPort | None = None,
    actuation_sink=None,
    identifier: ObjectIdentifier | None = None,
) -> DualArmLoop:
    """Adds the station and its closed loop to `builder` (module docstring).

    set_point: its type says where the controller's set point comes from:
      WaypointSetPoint / ReferenceSetPoint: a reference through the CLIK;
      JointSetPoint: q_d and qdot_d straight to the controller, no CLIK.
    clik_config: the CLIK's (needed with a reference, refused without);
      q_d0 its initial q_d (default station.q0).
    object_estimate: the controller's (and the estimator's, the monitor's) model
      of the object; default: the station's exact one.
    estimator / monitor: add the InternalForceEstimator (fed by the station's
      "h" and "state") / the LyapunovMonitor (station "state", the loop's q_d);
      monitor_V_o: the monitor with the controller's gravity estimates and the
      object estimate, for its output "V_o" (3.56).
    measurement_offset: the controller reads station "h" + a constant offset
      (DualArmLoop.h_offset, zero; the estimator still reads the station's).
    state_source / h_source / actuation_sink: what the controller reads its
      "state" and "h" from and where its "actuation" goes, instead of the
      station's ports (diagram.faults puts its fault systems there; the
      caller connects the station to them; the estimator and the monitor
      still read the station's).
    identifier: an ObjectIdentifier (systems.object_identification) not yet in
      the builder, added here and fed what the controller reads ("h", "state").
      With controller_config.object_model "identified" its estimate feeds the
      controller's g^_o; without one given, one is made (IdentificationConfig's
      defaults, the controller's object estimate as its prior: `controller_prior`).

    Raises TypeError for a set_point of another type, ValueError when clik_config
    or q_d0 does not fit it or its values are malformed."""
    time_step = station.plant.time_step()
    if not isinstance(set_point, (WaypointSetPoint, ReferenceSetPoint, JointSetPoint)):
        raise TypeError("AddDualArmLoop: set_point must be a WaypointSetPoint, ReferenceSetPoint or JointSetPoint, "
                        f"got {type(set_point).__name__}")
    with_clik = not isinstance(set_point, JointSetPoint)
    reference = q_d = qdot_d = None
    if with_clik:
        if clik_config is None:
            raise ValueError(f"AddDualArmLoop: a {type(set_point).__name__} feeds a CLIK, so clik_config is needed")
        if isinstance(set_point, ReferenceSetPoint):
            reference = set_point.reference
            if isinstance(reference, OutputPort):
                _check_vector_or_port("reference", reference, REFERENCE_SIZE)
            elif not hasattr(reference, "get_reference_output_port"):
                raise TypeError("AddDualArmLoop: ReferenceSetPoint.reference must be a reference system (with a "
                                f"get_reference_output_port()) or an output port, got {type(reference).__name__}")
    else:
        for name, value in (("clik_config", clik_config), ("q_d0", q_d0)):
            if value is not None:
                raise ValueError(f"AddDualArmLoop: {name} is given but the set point is a JointSetPoint: "
                                 "the loop has no CLIK")
        n = station.control_model.nq
        q_d = _check_vector_or_port("q_d", set_point.q_d, n)
        qdot_d = _check_vector_or_port("qdot_d", np.zeros(n) if set_point.qdot_d is None else set_point.qdot_d, n)
    # The LeafSystems first (their constructors check their own arguments), so a
    # rejected call leaves the builder and the station untouched.
    estimate = object_estimate if object_estimate is not None else object_estimate_from_station(station)
    model = station.control_model
    if isinstance(set_point, WaypointSetPoint):
        initial = set_point.initial_state
        reference = TaskSpaceReference(initial if initial is not None else initial_task_state(station),
                                       set_point.waypoints)
    external_q_d = not with_clik and (isinstance(q_d, OutputPort) or isinstance(qdot_d, OutputPort))
    ctrl = MakeDualArmController(
        model, controller_config, estimate, clik_config=clik_config,
        reference=reference if with_clik and not isinstance(reference, OutputPort) else None,
        reference_input=isinstance(reference, OutputPort), q_d0=station.q0 if q_d0 is None else q_d0,
        q_d=None if with_clik or external_q_d else q_d, qdot_d=None if with_clik or external_q_d else qdot_d,
        q_d_input=external_q_d, measurement_offset=measurement_offset,
        torque_command=False, stacked_ports=True, time_step=time_step)
    if identifier is None and controller_config.object_model == "identified":
        theta_0, sigma_0 = controller_prior(station, estimate, controller_config.object_mass_factor)
        identifier = ObjectIdentifier(model, IdentificationConfig(), time_step, theta_0, sigma_0)
    est = InternalForceEstimator(model, estimate) if estimator else None
    lyapunov = (LyapunovMonitor.ForController(station.plant, controller_config, estimate if monitor_V_o else None)
                if monitor else None)

    # Then the diagram: station, controller diagram (its set point inside, or fed here), estimator, monitor.
    builder.AddSystem(station.diagram)
    record = dict(station=station, object_estimate=estimate, controller_diagram=ctrl, **ctrl.systems())
    diagram = builder.AddSystem(ctrl.diagram)
    if isinstance(reference, OutputPort):
        builder.Connect(reference, diagram.GetInputPort("reference"))
    if external_q_d:
        q_d_port, record["q_d_source"] = _port_or_source(builder, "q_d_source", q_d)
        qdot_d_port, record["qdot_d_source"] = _port_or_source(builder, "qdot_d_source", qdot_d)
        builder.Connect(q_d_port, diagram.GetInputPort("q_d"))
        builder.Connect(qdot_d_port, diagram.GetInputPort("qdot_d"))
    q_d_port, qdot_d_port = diagram.GetOutputPort("q_d"), diagram.GetOutputPort("qdot_d")
    h_port = ConnectControllerToStation(builder, ctrl, station, state_source=state_source, h_source=h_source,
                                        actuation_sink=actuation_sink)

    if est is not None:
        record["estimator"] = builder.AddSystem(est)
        est.set_name("estimator")
        builder.Connect(station.get_h_output_port(), est.get_h_input_port())
        builder.Connect(station.get_state_output_port(), est.get_state_input_port())
    if lyapunov is not None:
        record["lyapunov"] = builder.AddSystem(lyapunov)
        lyapunov.set_name("lyapunov")
        builder.Connect(station.get_state_output_port(), lyapunov.get_state_input_port())
        builder.Connect(q_d_port, lyapunov.get_q_d_input_port())
    if identifier is not None:
        record["identifier"] = builder.AddSystem(identifier)
        identifier.set_name("identifier")
        builder.Connect(h_port, identifier.get_h_input_port())
        builder.Connect(station.get_state_output_port() if state_source is None else state_source,
                        identifier.get_state_input_port())
        if controller_config.object_model == "identified":
            builder.Connect(identifier.get_estimate_output_port(), diagram.GetInputPort("object_estimate"))
    return DualArmLoop(q_d=q_d_port, qdot_d=qdot_d_port, h=h_port, **record)
