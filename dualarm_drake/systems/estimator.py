"""Splitting the measured hand wrenches into the external and internal parts.

  h_ext = W h      (3.31): the resultant wrench on the object about its
                   (estimated) centre of mass p_o = p_1 + R_1 p_G1Ocm_G1
  h_int = V# h     (3.60): the internal (squeeze) wrench

with W, V# of docs/method.md section 4 at the grasp points p_1, p_2 that the
control model computes from the measured joint positions (so h = W# h_ext +
V h_int (3.32) recovers h).  V# does not depend on p_o; h_ext does, through
the moment arms r_i = p_i - p_o.

Both outputs come from one compiled evaluation (`split_measured_wrench`) of
the grasp maps of math/grasp.py, cached per context.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import ValueProducer

from dualarm_drake.framework.leaf_system import WitnessFreeLeafSystem
from dualarm_drake.math.compiled import compiled
from dualarm_drake.math.grasp import V_dual_times, W_times, centre_of_mass_in_world
from dualarm_drake.station.control_model import ControlModel


@compiled
def split_measured_wrench(X_WG1, X_WG2, p_G1Ocm_G1, h):
    """[h_ext; h_int] = [W h; V# h] (12) at the grasp poses X_WG1, X_WG2 (3x4),
    h_ext about p_o = p_1 + R_1 p_G1Ocm_G1 (3.31), h_int by (3.60)."""
    p_W1, p_W2 = X_WG1[:, 3].copy(), X_WG2[:, 3].copy()
    p_Wo = centre_of_mass_in_world(X_WG1, p_G1Ocm_G1)
    return np.concatenate((W_times(p_W1, p_W2, p_Wo, h), V_dual_times(p_W1, p_W2, h)))


class _Scratch:
    """Per-context scratch: a control-model plant context and [h_ext; h_int] (12)."""

    __slots__ = ("plant_context", "values")

    def __init__(self, plant_context):
        self.plant_context = plant_context
        self.values = np.zeros(12)


class InternalForceEstimator(WitnessFreeLeafSystem):
    """h_ext = W h and h_int = V# h from the measured wrenches (see the module docstring).

    .. pydrake_system::

        name: InternalForceEstimator
        input_ports:
        - h
        - state
        output_ports:
        - h_ext
        - h_int

    Ports (W = world frame):

    ============ ==== ===================================================== ===== ===========
    name         size meaning                                               frame units
    ============ ==== ===================================================== ===== ===========
    h (in)       12   measured hand wrenches [f1; mu1; f2; mu2] the hands   W     N, N m
                      exert on the object, at the grasp points
    state (in)   2n   plant state [q; v]; only q is used                    --    rad, rad/s
    h_ext (out)  6    W h = [f; mu], the resultant on the object about its  W     N, N m
                      estimated centre of mass p_o (3.31)
    h_int (out)  6    V# h = [f_int; mu_int], the internal (squeeze)        W     N, N m
                      wrench (3.60)
    ============ ==== ===================================================== ===== ===========
    """

    def __init__(self, control_model: ControlModel, object_estimate):
        super().__init__()
        p = np.asarray(object_estimate.p_G1Ocm_G1, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"object_estimate.p_G1Ocm_G1 must be 3 finite numbers, got {object_estimate.p_G1Ocm_G1}")
        self._p_G1Ocm_G1 = p
        self._plant = control_model.plant
        self._G1, self._G2 = control_model.G1, control_model.G2
        self._h = self.DeclareVectorInputPort("h", 12)
        self._n = control_model.nq  # n1 + n2
        self._state = self.DeclareVectorInputPort("state", 2 * self._n)
        # Both outputs from one evaluation: the grasp poses at q and split_measured_wrench.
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

    def new_plant_context(self):
        """A context of the control model's plant, for `split_at`."""
        return self._plant.CreateDefaultContext()

    def split_at(self, plant_context, q, h) -> np.ndarray:
        """[h_ext; h_int] (12) at joint positions q (n) and hand wrenches h (12):
        this system's outputs at those inputs, in `plant_context` (a context of
        the control model's plant, `new_plant_context`, set here).  The system
        and app.derived_logs' derivation of the logs both call it."""
        self._plant.SetPositions(plant_context, q)
        return split_measured_wrench(  # (3.31), (3.60)
            self._G1.CalcPoseInWorld(plant_context).GetAsMatrix34(),
            self._G2.CalcPoseInWorld(plant_context).GetAsMatrix34(), self._p_G1Ocm_G1, h,
        )

    def _calc(self, context, value):
        k = value.get_mutable_value()
        k.values = self.split_at(k.plant_context, self._state.Eval(context)[:self._n], self._h.Eval(context))


def AddInternalForceEstimator(
    builder, control_model: ControlModel, object_estimate, station=None, name: str = "internal_force_estimator"
) -> InternalForceEstimator:
    """Adds an InternalForceEstimator to `builder`; if `station` (a system in
    `builder` with outputs "h" and "state") is given, connects them."""
    estimator = builder.AddSystem(InternalForceEstimator(control_model, object_estimate))
    estimator.set_name(name)
    if station is not None:
        builder.Connect(station.GetOutputPort("h"), estimator.get_h_input_port())
        builder.Connect(station.GetOutputPort("state"), estimator.get_state_input_port())
    return estimator
