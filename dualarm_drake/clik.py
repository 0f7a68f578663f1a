"""Closed-loop inverse kinematics (CLIK) of the cooperative task, (3.20)-(3.28).

The CLIK is a kinematic integrator: it does not move the robot.  Its discrete
state is the desired joint configuration q_d (14); every `period` seconds

  qdot = J# (v_d + K e) + (I - J# J) qdot_0                               (3.20)
  q_d <- q_d + period * qdot

with, all evaluated at q_d (method.md sections 1-3):

  J        task Jacobian [J_a; J_r] (12x14) of (3.17), (3.19)
  e        task error [e_a; e_r] (12) of (3.24), (3.25)
  v_d      desired task twist [v_ad; v_rd] (12) of (3.27), (3.28)
  K        diag(k_abs_position I3, k_abs_orientation I3, k_rel_position I3,
           k_rel_orientation I3); K = 0 is open-loop resolved rate
  J#       damped least-squares inverse J^T (J J^T + lambda^2 I)^-1, with
           lambda^2 = (1 - (sigma_min / sigma_threshold)^2) lambda_max^2 when
           the smallest singular value sigma_min of J is below sigma_threshold,
           0 otherwise (then J# is the Moore-Penrose pseudo-inverse of the
           full-row-rank J)
  qdot_0   null-space velocity: k_null * grad w(q) with the joint-limit
           criterion w(q) = -1/(2n) sum_i ((q_i - qbar_i)/(q_max,i - q_min,i))^2
           (qbar_i the range centres, n = 14), or k_null (q_posture - q), or 0.

Because J# J != I for a redundant J, (3.20) is evaluated as
qdot = qdot_0 + J^T (J J^T + lambda^2 I)^-1 (v_d + K e - J qdot_0): one 12x12
solve, no pseudo-inverse is formed.

The omega_a of (3.28) (the absolute angular velocity needed while qdot is
being computed) is, by `ClikConfig.omega_a`:
  "desired"  (default) omega_ad, the reference's v_ad[3:];
  "previous" (J_a qdot)[3:] of the previous CLIK step, kept in a second
             discrete state group (3, zero before the first step).
With "desired", an absolute orientation error (actual omega_a != omega_ad)
leaks into the relative position error through the term S(omega_a) R_a p_rd^a
of (3.28): de_r,p/dt = -k_rel_position e_r,p + S(omega_a - omega_used) R_a p_rd^a.
"previous" removes most of that coupling (it leaves a one-step lag).

Nothing is clamped: if q_d leaves the joint limits of the control model or a
value becomes non-finite, the update raises RuntimeError naming the joint.

Ports:
  input  "p_ad" (3), "R_ad" (9, row-major), "v_ad" (6), "p_rd_a" (3),
         "R_rd1" (9, row-major), "pdot_rd_a" (3), "omega_rd1" (3)
         the cooperative reference (dualarm_drake.reference_ports.REFERENCE_PORTS)
  output "q_d"        (14) the state q_d
  output "qdot_d"     (14) the qdot of (3.20) at the current q_d and inputs:
                      exactly the one the next update applies
  output "e"          (12) task error [e_a; e_r] at q_d, (3.24)-(3.25)
  output "sigma_min"  (1)  smallest singular value of J at q_d (for logs)
"""

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from dualarm_drake.control_model import ControlModel, DeclareArmKinematicsCache
from dualarm_drake.cooperative import CooperativeState, desired_task_velocity, task_error, task_jacobian
from dualarm_drake.reference_ports import DeclareReferenceInputPorts, EvalReference

NULL_SPACE_OPTIONS = ("joint_limits", "posture", "none")
OMEGA_A_OPTIONS = ("desired", "previous")


@dataclass
class ClikConfig:
    """Parameters of the ClikIntegrator (plain typed fields: yaml_load_typed-able)."""

    period: float = 0.001
    # K = diag of these over the 12 rows [e_a pos, e_a rot, e_r pos, e_r rot]  (3.20)
    k_abs_position: float = 50.0
    k_abs_orientation: float = 50.0
    k_rel_position: float = 50.0
    k_rel_orientation: float = 50.0
    # Damped least squares: lambda^2 = (1 - (sigma_min/sigma_threshold)^2) lambda_max^2 below the threshold.
    sigma_threshold: float = 0.05
    lambda_max: float = 0.1
    # Null-space velocity qdot_0: "joint_limits", "posture" or "none".
    null_space: str = "joint_limits"
    k_null: float = 1.0
    # Posture for null_space == "posture" (14); None = the initial q_d.
    q_posture: Optional[list[float]] = None
    # omega_a of (3.28): "desired" (omega_ad) or "previous" ((J_a qdot)[3:] of the previous step).
    omega_a: str = "desired"

    def validate(self):
        """Raises ValueError naming the offending field; returns self."""

        def number(name, positive=False):
            value = getattr(self, name)
            try:
                x = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"clik.{name} must be a number, got {value!r}") from None
            if not math.isfinite(x):
                raise ValueError(f"clik.{name} must be finite, got {value!r}")
            if positive and not x > 0:
                raise ValueError(f"clik.{name} must be positive, got {value!r}")
            if x < 0:
                raise ValueError(f"clik.{name} must be non-negative, got {value!r}")

        number("period", positive=True)
        for name in ("k_abs_position", "k_abs_orientation", "k_rel_position", "k_rel_orientation"):
            number(name)
        number("sigma_threshold")
        number("lambda_max")
        number("k_null")
        if self.null_space not in NULL_SPACE_OPTIONS:
            raise ValueError(f"clik.null_space must be one of {NULL_SPACE_OPTIONS}, got {self.null_space!r}")
        if self.omega_a not in OMEGA_A_OPTIONS:
            raise ValueError(f"clik.omega_a must be one of {OMEGA_A_OPTIONS}, got {self.omega_a!r}")
        if self.q_posture is not None:
            try:
                q = np.asarray(self.q_posture, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"clik.q_posture must be 14 numbers, got {self.q_posture!r}") from None
            if q.shape != (14,):
                raise ValueError(f"clik.q_posture must have 14 entries, got shape {q.shape}")
            if not np.all(np.isfinite(q)):
                raise ValueError(f"clik.q_posture must be finite, got {self.q_posture!r}")
        return self

    def gains(self) -> np.ndarray:
        """The diagonal of K (12): [k_ap]*3 + [k_ao]*3 + [k_rp]*3 + [k_ro]*3."""
        return np.repeat(
            [self.k_abs_position, self.k_abs_orientation, self.k_rel_position, self.k_rel_orientation], 3
        ).astype(float)


def damping_lambda2(sigma_min: float, sigma_threshold: float, lambda_max: float) -> float:
    """lambda^2 of the damped least-squares inverse: 0 for sigma_min >= sigma_threshold,
    (1 - (sigma_min/sigma_threshold)^2) lambda_max^2 below it (continuous at the threshold)."""
    if sigma_min >= sigma_threshold:
        return 0.0
    r = sigma_min / sigma_threshold
    return (1.0 - r * r) * lambda_max * lambda_max


@dataclass
class ClikStep:
    """Everything one CLIK step computes at (q_d, reference); arrays in world."""

    qdot: np.ndarray  # (14) the qdot of (3.20)
    e: np.ndarray  # (12) task error (3.24)-(3.25)
    v_d: np.ndarray  # (12) desired task twist (3.27)-(3.28)
    qdot_0: np.ndarray  # (14) null-space velocity before projection
    omega_a: np.ndarray  # (3) the omega_a used in (3.28)
    omega_a_next: np.ndarray  # (3) (J_a qdot)[3:], the "previous" omega_a of the next step


@dataclass
class _TaskJacobian:
    J: np.ndarray  # (12x14)
    sigma_min: float
    lambda2: float
    state: CooperativeState


def _joint_label(i: int) -> str:
    arm, joint = divmod(i, 7)
    return f"q_d[{i}] (arm {arm + 1} joint {joint + 1}, iiwa_{arm + 1}::iiwa_joint_{joint + 1})"


class ClikIntegrator(LeafSystem):
    """The CLIK (3.20) as a discrete-time LeafSystem (see the module docstring).

    ClikIntegrator(control_model, config, q_d0): discrete state q_d (14),
    initialised to q_d0 and updated every config.period s by
    q_d <- q_d + period qdot, qdot of (3.20) with e (3.24)-(3.25) and
    v_d (3.27)-(3.28) evaluated at q_d; omega_a of (3.28) is omega_ad
    (config.omega_a == "desired", default) or (J_a qdot)[3:] of the previous
    step ("previous", an extra discrete state of 3, zero initially).

    Ports:
      input  "p_ad" (3), "R_ad" (9), "v_ad" (6), "p_rd_a" (3), "R_rd1" (9),
             "pdot_rd_a" (3), "omega_rd1" (3)   the REFERENCE_PORTS
      output "q_d" (14), "qdot_d" (14), "e" (12), "sigma_min" (1)
    """

    def __init__(self, control_model: ControlModel, config: ClikConfig, q_d0):
        super().__init__()
        self._config = config.validate()
        self._model = control_model
        self._q_lower = np.asarray(control_model.q_lower, dtype=float)
        self._q_upper = np.asarray(control_model.q_upper, dtype=float)
        q_d0 = self._check_q("q_d0", q_d0)
        self._K = config.gains()
        self._dt = float(config.period)
        self._sigma_threshold = float(config.sigma_threshold)
        self._lambda_max = float(config.lambda_max)
        self._k_null = float(config.k_null)
        self._null_space = config.null_space
        self._q_centre = 0.5 * (self._q_lower + self._q_upper)
        # grad w = -(1/n) (q - qbar) / range^2 for w = -1/(2n) sum ((q - qbar)/range)^2
        self._inv_range2_n = 1.0 / (14.0 * (self._q_upper - self._q_lower) ** 2)
        self._q_posture = q_d0.copy() if config.q_posture is None else self._check_q("q_posture", config.q_posture)
        self._use_previous_omega = config.omega_a == "previous"

        self._q_index = self.DeclareDiscreteState(BasicVector(q_d0))
        self._omega_index = self.DeclareDiscreteState(3) if self._use_previous_omega else None
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self._ref_ports = DeclareReferenceInputPorts(self)

        q_ticket = self.discrete_state_ticket(self._q_index)
        self._kin = DeclareArmKinematicsCache(
            self, control_model, self._get_q, [q_ticket], with_dynamics=False
        )
        # J, sigma_min, lambda^2 and the cooperative state depend on q_d only.
        self._task_jacobian = self.DeclareCacheEntry(
            description="task Jacobian",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(None), calc=lambda c, v: v.set_value(self._calc_jacobian(c))
            ),
            prerequisites_of_calc={q_ticket},
        )
        # The step (3.20), computed once per context and shared by "qdot_d", "e" and the update.
        self._step = self.DeclareCacheEntry(
            description="clik step",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(None), calc=lambda c, v: v.set_value(self._calc_step(c))
            ),
            prerequisites_of_calc={self.xd_ticket(), self.all_input_ports_ticket()},
        )
        self.DeclareVectorOutputPort(
            "q_d", 14, lambda c, out: out.SetFromVector(self._get_q(c)), prerequisites_of_calc={q_ticket}
        )
        self.DeclareVectorOutputPort(
            "qdot_d", 14, lambda c, out: out.SetFromVector(self._step.Eval(c).qdot),
            prerequisites_of_calc={self._step.ticket()},
        )
        self.DeclareVectorOutputPort(
            "e", 12, lambda c, out: out.SetFromVector(self._step.Eval(c).e),
            prerequisites_of_calc={self._step.ticket()},
        )
        self.DeclareVectorOutputPort(
            "sigma_min", 1, lambda c, out: out.SetAtIndex(0, self._task_jacobian.Eval(c).sigma_min),
            prerequisites_of_calc={self._task_jacobian.ticket()},
        )

    # ------------------------------------------------------------------
    # public helpers

    @property
    def config(self) -> ClikConfig:
        return self._config

    @property
    def q_posture(self) -> np.ndarray:
        return self._q_posture.copy()

    def get_q_d(self, context) -> np.ndarray:
        return self._get_q(context).copy()

    def set_q_d(self, context, q_d) -> None:
        """Sets the state q_d in this system's context (checked like q_d0)."""
        context.SetDiscreteState(self._q_index, self._check_q("q_d", q_d))

    def EvalStep(self, context) -> ClikStep:
        """The step (3.20) at the context's q_d and reference inputs (cached)."""
        return self._step.Eval(context)

    def EvalTaskJacobian(self, context):
        """(J (12x14), sigma_min, lambda^2) at the context's q_d (cached)."""
        tj = self._task_jacobian.Eval(context)
        return tj.J, tj.sigma_min, tj.lambda2

    # ------------------------------------------------------------------

    def _check_q(self, name, q):
        q = np.array(q, dtype=float)
        if q.shape != (14,):
            raise ValueError(f"{name} must have 14 entries, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"{name} must be finite, got {q}")
        bad = np.flatnonzero((q < self._q_lower) | (q > self._q_upper))
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"{name}[{i}] = {q[i]:.6g} is outside the joint limits "
                f"[{self._q_lower[i]:.6g}, {self._q_upper[i]:.6g}] of {_joint_label(i)}"
            )
        return q

    def _get_q(self, context):
        return context.get_discrete_state(self._q_index).get_value()

    def _check_state(self, q, when):
        if not np.all(np.isfinite(q)):
            i = int(np.flatnonzero(~np.isfinite(q))[0])
            raise RuntimeError(f"CLIK {when}: {_joint_label(i)} is not finite ({q[i]})")
        bad = np.flatnonzero((q < self._q_lower) | (q > self._q_upper))
        if bad.size:
            i = int(bad[0])
            side = "upper" if q[i] > self._q_upper[i] else "lower"
            limit = self._q_upper[i] if side == "upper" else self._q_lower[i]
            raise RuntimeError(
                f"CLIK {when}: {_joint_label(i)} = {q[i]:.6g} left its {side} joint limit {limit:.6g} "
                "(the reference is out of reach or too fast; the CLIK does not clamp)"
            )

    def _calc_jacobian(self, context) -> _TaskJacobian:
        self._check_state(self._get_q(context), "state")
        kin = self._kin.Eval(context)
        J = task_jacobian(kin.J_WG1, kin.J_WG2)  # (3.17), (3.19)
        sigma_min = float(np.linalg.svd(J, compute_uv=False)[-1])
        R1 = kin.X_WG1.rotation().matrix()
        R2 = kin.X_WG2.rotation().matrix()
        state = CooperativeState.from_grasp_poses(kin.X_WG1.translation(), R1, kin.X_WG2.translation(), R2)
        lambda2 = damping_lambda2(sigma_min, self._sigma_threshold, self._lambda_max)
        return _TaskJacobian(J=J, sigma_min=sigma_min, lambda2=lambda2, state=state)

    def _qdot_0(self, q):
        if self._null_space == "joint_limits":
            return self._k_null * (-(q - self._q_centre) * self._inv_range2_n)  # k_null * grad w
        if self._null_space == "posture":
            return self._k_null * (self._q_posture - q)
        return np.zeros(14)

    def _calc_step(self, context) -> ClikStep:
        tj = self._task_jacobian.Eval(context)
        q = self._get_q(context)
        ref = EvalReference(self._ref_ports, context)
        if self._use_previous_omega:
            omega_a = np.array(context.get_discrete_state(self._omega_index).get_value())
        else:
            omega_a = np.array(ref.v_ad[3:])
        e = task_error(tj.state, ref)  # (3.24), (3.25)
        v_d = desired_task_velocity(tj.state, ref, omega_a)  # (3.27), (3.28)
        qdot_0 = self._qdot_0(q)
        J = tj.J
        A = J @ J.T
        if tj.lambda2 > 0.0:
            A[np.diag_indices(12)] += tj.lambda2
        # (3.20): J#(v_d + K e) + (I - J# J) qdot_0 = qdot_0 + J^T A^-1 (v_d + K e - J qdot_0)
        try:
            y = np.linalg.solve(A, v_d + self._K * e - J @ qdot_0)
        except np.linalg.LinAlgError:
            raise RuntimeError(
                f"CLIK: J J^T + lambda^2 I is singular at q_d (sigma_min = {tj.sigma_min:.3g}, "
                f"lambda^2 = {tj.lambda2:.3g}); raise clik.lambda_max / sigma_threshold"
            ) from None
        qdot = qdot_0 + J.T @ y
        if not np.all(np.isfinite(qdot)):
            i = int(np.flatnonzero(~np.isfinite(qdot))[0])
            raise RuntimeError(f"CLIK: qdot of {_joint_label(i)} is not finite (sigma_min = {tj.sigma_min:.3g})")
        omega_a_next = J[3:6] @ qdot  # (J_a qdot)[3:], J_a = rows 0-5 of J
        return ClikStep(qdot=qdot, e=e, v_d=v_d, qdot_0=qdot_0, omega_a=omega_a, omega_a_next=omega_a_next)

    def _update(self, context, discrete_state):
        step = self._step.Eval(context)
        q_next = self._get_q(context) + self._dt * step.qdot  # q_d(t + dt) = q_d(t) + dt qdot
        self._check_state(q_next, f"step at t = {context.get_time():.6g} s")
        discrete_state.get_mutable_vector(self._q_index).SetFromVector(q_next)
        if self._use_previous_omega:
            discrete_state.get_mutable_vector(self._omega_index).SetFromVector(step.omega_a_next)


def AddClikIntegrator(builder, control_model: ControlModel, config: ClikConfig, q_d0, name: str = "clik"):
    """Adds a ClikIntegrator named `name` to `builder` and returns it."""
    clik = builder.AddSystem(ClikIntegrator(control_model, config, q_d0))
    clik.set_name(name)
    return clik
