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
from pydrake.systems.framework import LeafSystem

from dualarm_drake.control_model import ControlModel, DeclareArmKinematicsCache


def _cross(a, b):
    """a x b for 3-vectors (np.cross costs ~40 us per call; this ~2 us)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _W_times(p1, p2, p_o, h):
    """W h (3.31), r_i = p_i - p_o."""
    f1, mu1, f2, mu2 = h[0:3], h[3:6], h[6:9], h[9:12]
    return np.concatenate([f1 + f2, mu1 + mu2 + _cross(p1 - p_o, f1) + _cross(p2 - p_o, f2)])


def _V_dual_times(p1, p2, h):
    """V# h (3.60) = [ (f1 - f2)/2; (mu1 + S(p1 - p2) f2 - mu2)/2 ] (closed form of method.md section 4)."""
    f1, mu1, f2, mu2 = h[0:3], h[3:6], h[6:9], h[9:12]
    return 0.5 * np.concatenate([f1 - f2, mu1 + _cross(p1 - p2, f2) - mu2])


class InternalForceEstimator(LeafSystem):
    """h_ext = W h and h_int = V# h from the measured wrenches (see the module docstring)."""

    def __init__(self, control_model: ControlModel, object_estimate):
        super().__init__()
        p = np.asarray(object_estimate.p_G1Ocm_G1, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"object_estimate.p_G1Ocm_G1 must be 3 finite numbers, got {object_estimate.p_G1Ocm_G1}")
        self._p_G1Ocm_G1 = p
        self._h = self.DeclareVectorInputPort("h", 12)
        self._state = self.DeclareVectorInputPort("state", 28)
        self._kin = DeclareArmKinematicsCache(
            self, control_model, lambda c: self._state.Eval(c)[:14], [self._state.ticket()], with_dynamics=False
        )
        self.DeclareVectorOutputPort(
            "h_ext", 6, self._calc_h_ext, prerequisites_of_calc={self._h.ticket(), self._state.ticket()}
        )
        self.DeclareVectorOutputPort(
            "h_int", 6, self._calc_h_int, prerequisites_of_calc={self._h.ticket(), self._state.ticket()}
        )

    def _calc_h_ext(self, context, output):
        kin = self._kin.Eval(context)
        p1, p2 = kin.X_WG1.translation(), kin.X_WG2.translation()
        p_o = p1 + kin.X_WG1.rotation().matrix() @ self._p_G1Ocm_G1
        output.SetFromVector(_W_times(p1, p2, p_o, self._h.Eval(context)))  # (3.31)

    def _calc_h_int(self, context, output):
        kin = self._kin.Eval(context)
        output.SetFromVector(_V_dual_times(kin.X_WG1.translation(), kin.X_WG2.translation(), self._h.Eval(context)))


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
