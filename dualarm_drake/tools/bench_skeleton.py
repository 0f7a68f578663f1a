"""The floor of a closed loop made of Python LeafSystems (for `dualarm bench`).

The closed loop's reference, CLIK and controller are Python LeafSystems that
run every 1 ms tick.  What does that structure cost before any of their
work?  `build_skeleton_loop` builds the transport station with three
stand-ins that have the same ports, the same per-tick events and the same
cache entries as TaskSpaceReference, ClikIntegrator and
KinetostaticFilterController (with inertia_feedforward, as in the transport
scenario), but whose callbacks compute nothing: the "controller" applies the
gravity torques at q0 (so the plant rests, like the bare-plant baseline),
the "CLIK" holds q_d.  With `queries=True` the callbacks also make the Drake
queries the real systems make per tick (CLIK: SetPositions, two Jacobians, two
grasp poses at q_d; controller: the same at q plus SetVelocities, C(q, v) v,
g(q), M(q)), and discard the results.

skeleton / bare plant is then the framework's share of the closed loop's
ratio (pybind11 callbacks, port and cache evaluation, event dispatch), and
skeleton with queries / bare plant adds the Drake queries: what remains of
the real loop's cost is the systems' own arithmetic.

`build_merged_skeleton_loop` is the same with ONE stand-in for all three
(one cache entry, one output, one update per tick: the fewest Python
callbacks a 1 kHz Python controller can have), to show what merging the
systems, which the design does not do, could at most save.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem, ValueProducer

from dualarm_drake.systems.reference_ports import REFERENCE_PORT, REFERENCE_SIZE

_ORIGIN = np.zeros(3)


class _Scratch:
    def __init__(self, plant_context, size):
        self.plant_context = plant_context
        self.out = np.zeros(size)


class SkeletonReference(LeafSystem):
    """Output "reference" (36): a constant, computed by a Python callback (as TaskSpaceReference's)."""

    def __init__(self, value):
        super().__init__()
        self._value = np.asarray(value, dtype=float)
        self.DeclareVectorOutputPort(REFERENCE_PORT, REFERENCE_SIZE, lambda c, out: out.SetFromVector(self._value),
                                     prerequisites_of_calc={self.time_ticket()})


def _clik_queries(model, pc, q):
    plant, W, kV = model.plant, model.plant.world_frame(), JacobianWrtVariable.kV
    plant.SetPositions(pc, q)
    plant.CalcJacobianSpatialVelocity(pc, kV, model.G1, _ORIGIN, W, W)
    plant.CalcJacobianSpatialVelocity(pc, kV, model.G2, _ORIGIN, W, W)
    model.G1.CalcPoseInWorld(pc).GetAsMatrix34()
    model.G2.CalcPoseInWorld(pc).GetAsMatrix34()


class SkeletonClik(LeafSystem):
    """ClikIntegrator's structure: state q_d, a periodic update, input
    "reference", one cache entry, outputs "q_d" (state port) and "qdot_d" (zero)."""

    def __init__(self, model, q_d0, period, queries):
        super().__init__()
        self._model, self._queries = model, queries
        self._q = self.DeclareDiscreteState(BasicVector(np.asarray(q_d0, dtype=float)))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self._reference = self.DeclareVectorInputPort(REFERENCE_PORT, REFERENCE_SIZE)
        self._tick = self.DeclareCacheEntry(
            description="clik tick",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_Scratch(model.CreateDefaultContext(), 14)), calc=self._calc
            ),
            prerequisites_of_calc={self.xd_ticket(), self.all_input_ports_ticket()},
        )
        self.DeclareStateOutputPort("q_d", self._q)
        self.DeclareVectorOutputPort("qdot_d", 14, lambda c, out: out.SetFromVector(self._tick.Eval(c).out),
                                     prerequisites_of_calc={self._tick.ticket()})

    def _calc(self, context, value):
        k = value.get_mutable_value()
        q = context.get_discrete_state(self._q).get_value()
        self._reference.Eval(context)
        if self._queries:
            _clik_queries(self._model, k.plant_context, q)

    def _update(self, context, discrete_state):
        self._tick.Eval(context)
        discrete_state.get_mutable_vector(self._q).SetFromVector(context.get_discrete_state(self._q).get_value())


class SkeletonController(LeafSystem):
    """KinetostaticFilterController's structure (with the feed-forward's
    per-tick update): inputs "state", "q_d", "qdot_d", "h"; one cache entry;
    output "actuation" = the constant `tau`."""

    def __init__(self, model, tau, period, queries):
        super().__init__()
        self._model, self._queries, self._tau = model, queries, np.asarray(tau, dtype=float)
        self._state = self.DeclareVectorInputPort("state", 28)
        self._q_d = self.DeclareVectorInputPort("q_d", 14)
        self._qdot_d = self.DeclareVectorInputPort("qdot_d", 14)
        self.DeclareVectorInputPort("h", 12)
        self._prev = self.DeclareDiscreteState(15)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self._tick = self.DeclareCacheEntry(
            description="controller tick",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_Scratch(model.CreateDefaultContext(), 14)), calc=self._calc
            ),
            prerequisites_of_calc={self.xd_ticket(), self.all_input_ports_ticket()},
        )
        self.DeclareVectorOutputPort("actuation", 14, lambda c, out: out.SetFromVector(self._tick.Eval(c).out))

    def _calc(self, context, value):
        k = value.get_mutable_value()
        x = self._state.Eval(context)
        qdot_d = self._qdot_d.Eval(context)
        self._q_d.Eval(context)
        context.get_discrete_state(self._prev).get_value()
        if self._queries:
            plant, pc = self._model.plant, k.plant_context
            _clik_queries(self._model, pc, x[:14])
            plant.SetVelocities(pc, qdot_d)
            plant.CalcBiasTerm(pc)
            plant.CalcGravityGeneralizedForces(pc)
            plant.CalcMassMatrix(pc)
        k.out[:] = self._tau

    def _update(self, context, discrete_state):
        x = np.empty(15)
        x[:14] = self._qdot_d.Eval(context)
        x[14] = 1.0
        discrete_state.get_mutable_vector(self._prev).SetFromVector(x)


def build_skeleton_loop(scenario, queries: bool):
    """The transport station closed by the three stand-ins (see the module docstring)."""
    from dualarm_drake.app.simulation import initial_task_state
    from dualarm_drake.math.cooperative import CooperativeReference
    from dualarm_drake.station.station import MakeDualArmStation
    from dualarm_drake.systems.reference_ports import stack_reference

    station = MakeDualArmStation(scenario.station)
    context = station.plant.CreateDefaultContext()
    station.plant.SetPositions(context, station.q0)
    tau_gravity = -station.plant.CalcGravityGeneralizedForces(context)
    period = scenario.station.time_step
    builder = DiagramBuilder()
    st = builder.AddSystem(station.diagram)
    ref = builder.AddSystem(SkeletonReference(stack_reference(CooperativeReference.from_state(
        initial_task_state(station)))))
    clik = builder.AddSystem(SkeletonClik(station.control_model, station.q0, period, queries))
    ctrl = builder.AddSystem(SkeletonController(station.control_model, tau_gravity, period, queries))
    builder.Connect(ref.get_output_port(0), clik.GetInputPort(REFERENCE_PORT))
    builder.Connect(clik.GetOutputPort("q_d"), ctrl.GetInputPort("q_d"))
    builder.Connect(clik.GetOutputPort("qdot_d"), ctrl.GetInputPort("qdot_d"))
    builder.Connect(st.GetOutputPort("state"), ctrl.GetInputPort("state"))
    builder.Connect(st.GetOutputPort("h"), ctrl.GetInputPort("h"))
    builder.Connect(ctrl.GetOutputPort("actuation"), st.GetInputPort("actuation"))
    return builder.Build()


class MergedSkeleton(LeafSystem):
    """The three stand-ins in one system: inputs "state", "h"; state [q_d; qdot_d history] (29);
    one cache entry, one periodic update; output "actuation" = the constant `tau`."""

    def __init__(self, model, q_d0, tau, period, queries):
        super().__init__()
        self._model, self._queries, self._tau = model, queries, np.asarray(tau, dtype=float)
        self._state = self.DeclareVectorInputPort("state", 28)
        self.DeclareVectorInputPort("h", 12)
        self._x = self.DeclareDiscreteState(BasicVector(np.r_[np.asarray(q_d0, dtype=float), np.zeros(15)]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self._tick = self.DeclareCacheEntry(
            description="tick",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(
                    (_Scratch(model.CreateDefaultContext(), 14), _Scratch(model.CreateDefaultContext(), 14))),
                calc=self._calc,
            ),
            prerequisites_of_calc={self.xd_ticket(), self.all_input_ports_ticket()},
        )
        self.DeclareVectorOutputPort("actuation", 14, lambda c, out: out.SetFromVector(self._tick.Eval(c)[0].out))

    def _calc(self, context, value):
        control, clik = value.get_mutable_value()
        xd = context.get_discrete_state(self._x).get_value()
        x = self._state.Eval(context)
        if self._queries:
            _clik_queries(self._model, clik.plant_context, xd[:14])
            plant, pc = self._model.plant, control.plant_context
            _clik_queries(self._model, pc, x[:14])
            plant.SetVelocities(pc, xd[14:28])
            plant.CalcBiasTerm(pc)
            plant.CalcGravityGeneralizedForces(pc)
            plant.CalcMassMatrix(pc)
        control.out[:] = self._tau

    def _update(self, context, discrete_state):
        self._tick.Eval(context)
        discrete_state.get_mutable_vector(self._x).SetFromVector(context.get_discrete_state(self._x).get_value())


def build_merged_skeleton_loop(scenario, queries: bool):
    """The transport station closed by one MergedSkeleton (see the module docstring)."""
    from dualarm_drake.station.station import MakeDualArmStation

    station = MakeDualArmStation(scenario.station)
    context = station.plant.CreateDefaultContext()
    station.plant.SetPositions(context, station.q0)
    tau_gravity = -station.plant.CalcGravityGeneralizedForces(context)
    builder = DiagramBuilder()
    st = builder.AddSystem(station.diagram)
    merged = builder.AddSystem(MergedSkeleton(station.control_model, station.q0, tau_gravity,
                                              scenario.station.time_step, queries))
    builder.Connect(st.GetOutputPort("state"), merged.GetInputPort("state"))
    builder.Connect(st.GetOutputPort("h"), merged.GetInputPort("h"))
    builder.Connect(merged.GetOutputPort("actuation"), st.GetInputPort("actuation"))
    return builder.Build()
