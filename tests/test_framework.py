"""WitnessFreeLeafSystem (framework/leaf_system.py): the Simulator's per-step
witness query reaches no Python lookup, and a subclass can still declare
witness functions."""

import pytest
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem, PublishEvent, WitnessFunctionDirection

from dualarm_drake.framework.leaf_system import WitnessFreeLeafSystem


def _counting(base):
    """A subclass of `base` with one output port that counts the lookups of DoGetWitnessFunctions on it."""

    class Counting(base):
        lookups = 0

        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort("y", 1, lambda context, out: out.SetAtIndex(0, 1.0))

        def __getattribute__(self, name):
            if name == "DoGetWitnessFunctions":
                type(self).lookups += 1
            return super().__getattribute__(name)

    return Counting


def _simulate(system, steps):
    """`system` beside a discrete plant (its step is an unrestricted update: the Simulator asks every
    system for its witness functions again after each one), `steps` steps of 1 ms."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.001)
    plant.AddRigidBody("ball", SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    plant.Finalize()
    builder.AddSystem(system)
    simulator = Simulator(builder.Build())
    simulator.get_mutable_context().SetAccuracy(1e-6)  # witness isolation needs one
    simulator.Initialize()
    simulator.AdvanceTo(steps * 0.001)
    return simulator


@pytest.mark.parametrize("base, per_step", [(LeafSystem, True), (WitnessFreeLeafSystem, False)])
def test_witness_lookup_per_step_only_for_a_plain_leaf_system(base, per_step):
    cls = _counting(base)
    _simulate(cls(), 200)
    if per_step:
        # pydrake's trampoline looks the name up at every step (the cost WitnessFreeLeafSystem removes)
        assert cls.lookups >= 200
    else:
        assert cls.lookups <= 1  # resolved once to a C++ function, then cached by pybind11


class _Timer(WitnessFreeLeafSystem):
    """Declares one witness function, t - 0.05, whose crossing publishes."""

    def __init__(self):
        super().__init__()
        self.fired_at = []
        self._witness = self.MakeWitnessFunction(
            "t crosses 0.05", WitnessFunctionDirection.kNegativeThenNonNegative,
            lambda context: context.get_time() - 0.05, PublishEvent(self._fire))

    def DoGetWitnessFunctions(self, context):
        return [self._witness]

    def _fire(self, context, event):
        self.fired_at.append(context.get_time())


def test_a_subclass_can_still_declare_witness_functions():
    timer = _Timer()
    _simulate(timer, 100)
    assert len(timer.fired_at) == 1
    assert timer.fired_at[0] == pytest.approx(0.05, abs=1e-3)
