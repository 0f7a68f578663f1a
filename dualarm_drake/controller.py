"""Joint-space control of the closed chain: PD (3.38), kinetostatic filtering
(3.40) with the redundant-arm null-space term, and the internal-force loop (3.61).

J below is blockdiag(J_WG1, J_WG2) (12x14, method.md section 4), q~ = q_d - q.

  pd:        tau = Kp q~ - Kd qdot + g^(q) + J^T W# g^_o                      (3.38)
  filtered:  tau = J^T W# W (J^T)# Kp q~ + N Kp q~ - Kd qdot + g^ + J^T W# g^_o (3.40)+ext
  force loop (optional, either mode):
             tau += J^T V (h_int,d + K_F (h_int,d - V_dual h))                  (3.61)

(J^T)# is the Euclidean (J J^T)^-1 J or the dynamically consistent
(J M^-1 J^T)^-1 J M^-1, and N = I - J^T (J^T)# (method.md section 5).  g^ and
g^_o are the controller's estimates: the arms' gravity scaled by
`arm_gravity_factor` and the object's weight m^ g at the estimated centre of
mass, so that (3.52) and (3.59) can be reproduced.

The commanded torque is limited to the actuators' effort limits; the limited
torque is the "actuation" output and the unlimited one "tau_commanded", so
saturation is visible (the energy argument of (3.48) holds only without it).

Ports:
  input  "state"          [q; v] (28) of the plant
  input  "q_d", "qdot_d"  desired joint positions / velocities (14 each)
  input  "h"              measured hand wrenches (12); used by the force loop
  output "actuation"      tau applied (14), within the effort limits
  output "tau_commanded"  tau before limiting (14)
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from dualarm_drake.control_model import ControlModel, DeclareArmKinematicsCache
from dualarm_drake.grasp import grasp_matrix, grasp_matrix_pinv, internal_force_basis, internal_force_basis_dual_closed_form

GRAVITY = 9.81

MODES = ("pd", "filtered")
NULL_SPACE = ("dynamic", "euclidean", "none")


@dataclass
class ControllerConfig:
    mode: str = "filtered"
    kp: list[float] = field(default_factory=lambda: [800.0, 800.0, 600.0, 600.0, 300.0, 200.0, 100.0] * 2)
    kd: list[float] = field(default_factory=lambda: [100.0, 100.0, 60.0, 60.0, 30.0, 20.0, 10.0] * 2)
    # Which (J^T)# and null-space projector the filtered law uses.
    null_space: str = "dynamic"
    # Estimates: g^_o = object_mass_factor * m g;  g^ = arm_gravity_factor * g.
    object_mass_factor: float = 1.0
    arm_gravity_factor: float = 1.0
    # Internal-force loop (3.61): enabled when force_loop is true.
    force_loop: bool = False
    k_f: float = 0.0
    h_int_d: list[float] = field(default_factory=lambda: [0.0] * 6)

    def validate(self):
        if self.mode not in MODES:
            raise ValueError(f"controller.mode must be one of {MODES}, got '{self.mode}'")
        if self.null_space not in NULL_SPACE:
            raise ValueError(f"controller.null_space must be one of {NULL_SPACE}, got '{self.null_space}'")
        for name in ("kp", "kd"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (14,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"controller.{name} must be 14 non-negative numbers, got {getattr(self, name)}")
        for name in ("object_mass_factor", "arm_gravity_factor", "k_f"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise ValueError(f"controller.{name} must be finite, got {v}")
        h = np.asarray(self.h_int_d, dtype=float)
        if h.shape != (6,) or not np.all(np.isfinite(h)):
            raise ValueError(f"controller.h_int_d must be 6 finite numbers, got {self.h_int_d}")
        return self


@dataclass
class ObjectEstimate:
    """What the controller knows of the object: its mass and where its centre
    of mass is in grasp frame 1 (p_G1Ocm_G1)."""

    mass: float
    p_G1Ocm_G1: np.ndarray


def transpose_pinv(J, M=None):
    """(J^T)#: (J J^T)^-1 J, or (J M^-1 J^T)^-1 J M^-1 when M is given."""
    if M is None:
        return np.linalg.solve(J @ J.T, J)
    Minv_Jt = np.linalg.solve(M, J.T)
    return np.linalg.solve(J @ Minv_Jt, Minv_Jt.T)


class KinetostaticFilterController(LeafSystem):
    def __init__(self, control_model: ControlModel, config: ControllerConfig, object_estimate: ObjectEstimate):
        super().__init__()
        self._model = control_model
        self._config = config.validate()
        self._kp = np.asarray(config.kp, dtype=float)
        self._kd = np.asarray(config.kd, dtype=float)
        self._m_hat = config.object_mass_factor * object_estimate.mass
        self._p_G1Ocm = np.asarray(object_estimate.p_G1Ocm_G1, dtype=float)
        self._h_int_d = np.asarray(config.h_int_d, dtype=float)
        self._limits = control_model.effort_limits
        self._state = self.DeclareVectorInputPort("state", 28)
        self._q_d = self.DeclareVectorInputPort("q_d", 14)
        self._qdot_d = self.DeclareVectorInputPort("qdot_d", 14)
        self._h = self.DeclareVectorInputPort("h", 12)
        self._kin = DeclareArmKinematicsCache(
            self, control_model, lambda c: self._state.Eval(c)[:14], [self._state.ticket()]
        )
        # tau is computed once per context change and shared by both outputs.
        self._tau = self.DeclareCacheEntry(
            description="tau_commanded",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros(14)),
                calc=lambda c, value: value.set_value(self._calc_tau(c)),
            ),
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )
        self.DeclareVectorOutputPort(
            "actuation", 14, lambda c, out: out.SetFromVector(np.clip(self._tau.Eval(c), -self._limits, self._limits))
        )
        self.DeclareVectorOutputPort("tau_commanded", 14, lambda c, out: out.SetFromVector(self._tau.Eval(c)))

    def _calc_tau(self, context):
        x = self._state.Eval(context)
        q, v = x[:14], x[14:]
        q_tilde = self._q_d.Eval(context) - q
        kin = self._kin.Eval(context)
        J = kin.J
        p1, p2 = kin.X_WG1.translation(), kin.X_WG2.translation()
        p_o = p1 + kin.X_WG1.rotation().matrix() @ self._p_G1Ocm
        W_pinv = grasp_matrix_pinv(p1, p2, p_o)
        g_o_hat = np.array([0.0, 0.0, self._m_hat * GRAVITY, 0.0, 0.0, 0.0])
        g_hat = self._config.arm_gravity_factor * kin.g
        kp_q = self._kp * q_tilde
        cfg = self._config
        if cfg.mode == "pd":
            tau = kp_q  # (3.38)
        else:
            W = grasp_matrix(p1, p2, p_o)
            M = kin.M if cfg.null_space == "dynamic" else None
            JtT = transpose_pinv(J, M)
            tau = J.T @ (W_pinv @ (W @ (JtT @ kp_q)))  # (3.40) kinetostatic filtering
            if cfg.null_space != "none":
                tau += kp_q - J.T @ (JtT @ kp_q)  # N Kp q~: the redundant-arm extension
        tau = tau - self._kd * v + g_hat + J.T @ (W_pinv @ g_o_hat)
        if cfg.force_loop:
            V = internal_force_basis(p1, p2)
            h_int = internal_force_basis_dual_closed_form(p1, p2) @ self._h.Eval(context)
            tau += J.T @ (V @ (self._h_int_d + cfg.k_f * (self._h_int_d - h_int)))  # (3.61)
        return tau
