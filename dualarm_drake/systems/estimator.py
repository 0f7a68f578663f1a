"""Splitting the measured hand wrenches into the external and internal parts.

  h_ext = W h      (3.31): the resultant wrench on the object about its
                   (estimated) centre of mass p_o = p_1 + R_1 p_G1Ocm_G1
  h_int = V# h     (3.60): the internal (squeeze) wrench

with W, V# of method.md section 4 at the grasp points p_1, p_2 that the
control model computes from the measured joint positions (so h = W# h_ext +
V h_int (3.32) recovers h).  V# does not depend on p_o; h_ext does, through
the moment arms r_i = p_i - p_o.

InternalForceEstimator ports:
  input  "h"      measured hand wrenches [f1; mu1; f2; mu2] (12), world, at the grasp points
  input  "state"  plant state [q; v] (28); only q is used
  output "h_ext"  W h (6) = [f; mu] about p_o, world
  output "h_int"  V# h (6) = [f_int; mu_int], world
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from dualarm_drake import kernels
from dualarm_drake.station.control_model import ControlModel


class _Scratch:
    """Per-context scratch: a control-model plant context and [h_ext; h_int] (12)."""

    __slots__ = ("plant_context", "values")

    def __init__(self, plant_context):
        self.plant_context = plant_context
        self.values = np.zeros(12)


class InternalForceEstimator(LeafSystem):
    """h_ext = W h and h_int = V# h from the measured wrenches (see the module docstring)."""

    def __init__(self, control_model: ControlModel, object_estimate):
        super().__init__()
        p = np.asarray(object_estimate.p_G1Ocm_G1, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"object_estimate.p_G1Ocm_G1 must be 3 finite numbers, got {object_estimate.p_G1Ocm_G1}")
        self._p_G1Ocm_G1 = p
        self._plant = control_model.plant
        self._G1, self._G2 = control_model.G1, control_model.G2
        self._h = self.DeclareVectorInputPort("h", 12)
        self._state = self.DeclareVectorInputPort("state", 28)
        # Both outputs from one evaluation: the grasp poses at q and kernels.split_wrench.
        self._values = self.DeclareCacheEntry(
            description="h_ext and h_int",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_Scratch(control_model.CreateDefaultContext())),
                calc=self._calc,
            ),
            prerequisites_of_calc={self._h.ticket(), self._state.ticket()},
        )
        self.DeclareVectorOutputPort(
            "h_ext", 6, lambda c, out: out.SetFromVector(self._values.Eval(c).values[:6]),
            prerequisites_of_calc={self._values.ticket()},
        )
        self.DeclareVectorOutputPort(
            "h_int", 6, lambda c, out: out.SetFromVector(self._values.Eval(c).values[6:]),
            prerequisites_of_calc={self._values.ticket()},
        )

    # Port accessors (Drake's style), so wiring code names no port by string or index.
    def get_h_input_port(self):
        return self.GetInputPort("h")

    def get_state_input_port(self):
        return self.GetInputPort("state")

    def get_h_ext_output_port(self):
        return self.GetOutputPort("h_ext")

    def get_h_int_output_port(self):
        return self.GetOutputPort("h_int")

    def _calc(self, context, value):
        k = value.get_mutable_value()
        pc = k.plant_context
        self._plant.SetPositions(pc, self._state.Eval(context)[:14])
        kernels.split_wrench(  # (3.31), (3.60)
            self._G1.CalcPoseInWorld(pc).GetAsMatrix34(), self._G2.CalcPoseInWorld(pc).GetAsMatrix34(),
            self._p_G1Ocm_G1, self._h.Eval(context), k.values,
        )


def AddInternalForceEstimator(
    builder, control_model: ControlModel, object_estimate, station=None, name: str = "internal_force_estimator"
) -> InternalForceEstimator:
    """Adds an InternalForceEstimator to `builder`; if `station` (a system in
    `builder` with outputs "h" and "state") is given, connects them."""
    estimator = builder.AddSystem(InternalForceEstimator(control_model, object_estimate))
    estimator.set_name(name)
    if station is not None:
        builder.Connect(station.GetOutputPort("h"), estimator.GetInputPort("h"))
        builder.Connect(station.GetOutputPort("state"), estimator.GetInputPort("state"))
    return estimator
