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

Cost per tick (the CLIK runs at 1 kHz, see BENCHMARKS.md): everything that
depends on q_d only (grasp poses, J, J J^T, the damping) is one cache entry
with its own plant context per system context, and the step that also needs
the reference is a second one shared by "qdot_d", "e" and the update.  The
smallest singular value is needed only to decide whether lambda = 0: by Weyl's
inequality |sigma_min(J) - sigma_min(J_ref)| <= ||J - J_ref||_F, so after one
SVD at J_ref the test sigma_min(J) >= sigma_threshold holds without another SVD
while sigma_min(J_ref) - ||J - J_ref||_F >= sigma_threshold; the exact value
(output "sigma_min") is computed only when that output is evaluated.
"""

import math
import operator
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from dualarm_drake.control_model import ControlModel
from dualarm_drake.cooperative import _AXIS_EPS, PI_MARGIN, _axis_angle
from dualarm_drake.reference_ports import REFERENCE_PORTS, DeclareReferenceInputPorts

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


@dataclass(slots=True)
class ClikStep:
    """Everything one CLIK step computes at (q_d, reference); arrays in world."""

    qdot: np.ndarray  # (14) the qdot of (3.20)
    e: np.ndarray  # (12) task error (3.24)-(3.25)
    v_d: np.ndarray  # (12) desired task twist (3.27)-(3.28)
    qdot_0: np.ndarray  # (14) null-space velocity before projection
    omega_a: np.ndarray  # (3) the omega_a used in (3.28)
    omega_a_next: np.ndarray  # (3) (J_a qdot)[3:], the "previous" omega_a of the next step


def _task_jacobian_map() -> np.ndarray:
    """M (12x12) with J = M [J_W1; J_W2] for the Drake Jacobians (6x14 each,
    angular rows first, zero in the other arm's columns): J = [J_a; J_r] of
    (3.17), (3.19), linear rows first, J_a = [J_1 J_2]/2, J_r = [-J_1 J_2]."""
    M = np.zeros((12, 12))
    for row, (drake_row, a, b) in enumerate(
        [(r, 0.5, 0.5) for r in (3, 4, 5, 0, 1, 2)] + [(r, -1.0, 1.0) for r in (3, 4, 5, 0, 1, 2)]
    ):
        M[row, drake_row] = a
        M[row, 6 + drake_row] = b
    M.flags.writeable = False
    return M


class _TaskFrame:
    """Per-context scratch of the CLIK: a control-model plant context, and what
    depends on q_d only (world frame).  sigma_ref, J_ref: the last exact SVD."""

    __slots__ = ("plant_context", "J", "A", "p_a", "R_a", "p_r", "R_r1", "R_1", "lambda2", "sigma_min",
                 "J_ref", "sigma_ref")

    def __init__(self, plant_context):
        self.plant_context = plant_context
        self.J = self.A = self.p_a = self.R_a = self.p_r = self.R_r1 = self.R_1 = None
        self.lambda2 = 0.0
        self.sigma_min = None  # exact sigma_min(J) when this q_d needed the SVD, else None
        self.J_ref = None
        self.sigma_ref = 0.0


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
        self._q_lower_list, self._q_upper_list = self._q_lower.tolist(), self._q_upper.tolist()
        q_d0 = self._check_q("q_d0", q_d0)
        self._K = config.gains()
        self._dt = float(config.period)
        self._sigma_threshold = float(config.sigma_threshold)
        self._lambda_max = float(config.lambda_max)
        # lambda = 0 whatever sigma_min is: no SVD is ever needed for the step.
        self._never_damped = self._sigma_threshold <= 0.0 or self._lambda_max == 0.0
        self._k_null = float(config.k_null)
        self._null_space = config.null_space
        self._q_centre = 0.5 * (self._q_lower + self._q_upper)
        # grad w = -(1/n) (q - qbar) / range^2 for w = -1/(2n) sum ((q - qbar)/range)^2
        self._inv_range2_n = 1.0 / (14.0 * (self._q_upper - self._q_lower) ** 2)
        self._q_posture = q_d0.copy() if config.q_posture is None else self._check_q("q_posture", config.q_posture)
        self._use_previous_omega = config.omega_a == "previous"
        # Constant handles for the kinematics of one tick.
        plant = control_model.plant
        self._plant = plant
        self._W = plant.world_frame()
        self._G1, self._G2 = control_model.G1, control_model.G2
        self._p_GoGo = np.zeros(3)
        self._M_task = _task_jacobian_map()

        self._q_index = self.DeclareDiscreteState(BasicVector(q_d0))
        self._omega_index = self.DeclareDiscreteState(3) if self._use_previous_omega else None
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self._ref_ports = DeclareReferenceInputPorts(self)
        self._ref_port_list = tuple(self._ref_ports[name] for name, _ in REFERENCE_PORTS)

        q_ticket = self.discrete_state_ticket(self._q_index)
        # Poses, J, J J^T (+ lambda^2 I) and the cooperative state: they depend on q_d only.
        self._frame = self.DeclareCacheEntry(
            description="task frame at q_d",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_TaskFrame(control_model.CreateDefaultContext())),
                calc=self._calc_frame,
            ),
            prerequisites_of_calc={q_ticket},
        )
        # The exact sigma_min (for the output and EvalTaskJacobian only).
        self._sigma = self.DeclareCacheEntry(
            description="sigma_min at q_d",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(0.0), calc=lambda c, v: v.set_value(self._calc_sigma(c))
            ),
            prerequisites_of_calc={self._frame.ticket()},
        )
        # The step (3.20), computed once per context and shared by "qdot_d", "e" and the update.
        self._step = self.DeclareCacheEntry(
            description="clik step",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(None), calc=lambda c, v: v.set_value(self._calc_step(c))
            ),
            prerequisites_of_calc={self.xd_ticket(), self.all_input_ports_ticket()},
        )
        self.DeclareStateOutputPort("q_d", self._q_index)  # a copy of the state, no Python per evaluation
        self.DeclareVectorOutputPort(
            "qdot_d", 14, lambda c, out: out.SetFromVector(self._step.Eval(c).qdot),
            prerequisites_of_calc={self._step.ticket()},
        )
        self.DeclareVectorOutputPort(
            "e", 12, lambda c, out: out.SetFromVector(self._step.Eval(c).e),
            prerequisites_of_calc={self._step.ticket()},
        )
        self.DeclareVectorOutputPort(
            "sigma_min", 1, lambda c, out: out.SetAtIndex(0, self._sigma.Eval(c)),
            prerequisites_of_calc={self._sigma.ticket()},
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
        frame = self._frame.Eval(context)
        return frame.J, self._sigma.Eval(context), frame.lambda2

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
        # Fast path: within the limits (a NaN compares false, so it fails here too); on floats, ~1 us.
        qs = q.tolist()
        if all(map(operator.le, self._q_lower_list, qs)) and all(map(operator.le, qs, self._q_upper_list)):
            return
        if not np.all(np.isfinite(q)):
            i = int(np.flatnonzero(~np.isfinite(q))[0])
            raise RuntimeError(f"CLIK {when}: {_joint_label(i)} is not finite ({q[i]})")
        bad = np.flatnonzero((q < self._q_lower) | (q > self._q_upper))
        i = int(bad[0])
        side = "upper" if q[i] > self._q_upper[i] else "lower"
        limit = self._q_upper[i] if side == "upper" else self._q_lower[i]
        raise RuntimeError(
            f"CLIK {when}: {_joint_label(i)} = {q[i]:.6g} left its {side} joint limit {limit:.6g} "
            "(the reference is out of reach or too fast; the CLIK does not clamp)"
        )

    def _calc_frame(self, context, value):
        """Grasp poses, J (3.17), (3.19), the cooperative state (3.1)-(3.5) and
        J J^T + lambda^2 I at q_d, in this context's scratch."""
        f = value.get_mutable_value()
        q = self._get_q(context)
        self._check_state(q, "state")
        plant, pc, W = self._plant, f.plant_context, self._W
        plant.SetPositions(pc, q)
        kV = JacobianWrtVariable.kV
        J = self._M_task @ np.concatenate((
            plant.CalcJacobianSpatialVelocity(pc, kV, self._G1, self._p_GoGo, W, W),
            plant.CalcJacobianSpatialVelocity(pc, kV, self._G2, self._p_GoGo, W, W),
        ))
        X_WG1 = self._G1.CalcPoseInWorld(pc).GetAsMatrix34()
        X_WG2 = self._G2.CalcPoseInWorld(pc).GetAsMatrix34()
        R_W1 = X_WG1[:, :3]
        R_r1 = R_W1.T @ X_WG2[:, :3]  # (3.4)
        R_a = R_W1 @ _half_rotation(R_r1)  # (3.2)
        (a0, a1, a2), (b0, b1, b2) = X_WG1[:, 3].tolist(), X_WG2[:, 3].tolist()
        f.p_a = (0.5 * (a0 + b0), 0.5 * (a1 + b1), 0.5 * (a2 + b2))  # (3.1)
        f.p_r = (b0 - a0, b1 - a1, b2 - a2)  # (3.3)
        # Row-major 9-lists, for the step's arithmetic on floats.
        f.R_a, f.R_r1, f.R_1 = R_a.ravel().tolist(), R_r1.ravel().tolist(), R_W1.ravel().tolist()
        f.J = J
        A = J @ J.T
        f.sigma_min = None
        f.lambda2 = 0.0
        if not self._never_damped:
            undamped = False
            if f.J_ref is not None:
                d = J - f.J_ref
                undamped = f.sigma_ref - math.sqrt(np.vdot(d, d)) >= self._sigma_threshold  # Weyl
            if not undamped:
                sigma_min = float(np.linalg.svd(J, compute_uv=False)[-1])
                f.J_ref, f.sigma_ref, f.sigma_min = J, sigma_min, sigma_min
                f.lambda2 = damping_lambda2(sigma_min, self._sigma_threshold, self._lambda_max)
                if f.lambda2 > 0.0:
                    A[np.diag_indices(12)] += f.lambda2
        f.A = A

    def _calc_sigma(self, context) -> float:
        f = self._frame.Eval(context)
        if f.sigma_min is not None:
            return f.sigma_min
        return float(np.linalg.svd(f.J, compute_uv=False)[-1])

    def _qdot_0(self, q):
        if self._null_space == "joint_limits":
            return self._k_null * (-(q - self._q_centre) * self._inv_range2_n)  # k_null * grad w
        if self._null_space == "posture":
            return self._k_null * (self._q_posture - q)
        return np.zeros(14)

    def _calc_step(self, context) -> ClikStep:
        f = self._frame.Eval(context)
        q = self._get_q(context)
        p_ad, R_ad, v_ad, p_rd_a, R_rd1, pdot_rd_a, omega_rd1 = (
            port.Eval(context).tolist() for port in self._ref_port_list
        )
        if self._use_previous_omega:
            omega_a = context.get_discrete_state(self._omega_index).get_value().tolist()
        else:
            omega_a = v_ad[3:]
        R_a, R_1 = f.R_a, f.R_1
        # [e; v_d; omega_a] on floats (3-vectors: numpy's per-call cost would dominate).
        # e = [p_ad - p_a; e_O(R_ad, R_a); R_a p_rd^a - p_r; R_1 e_O(R_rd^1, R_r^1)]   (3.24), (3.25)
        # v_d = [v_ad; R_a pdot_rd^a + S(omega_a) R_a p_rd^a; R_1 omega_rd^1]         (3.27), (3.28)
        Rp = _mv(R_a, p_rd_a)
        w0, w1, w2 = omega_a
        x0, x1, x2 = _mv(R_a, pdot_rd_a)
        ev = np.array([
            p_ad[0] - f.p_a[0], p_ad[1] - f.p_a[1], p_ad[2] - f.p_a[2],
            *_orientation_error_9(R_ad, R_a),
            Rp[0] - f.p_r[0], Rp[1] - f.p_r[1], Rp[2] - f.p_r[2],
            *_mv(R_1, _orientation_error_9(R_rd1, f.R_r1)),
            *v_ad,
            x0 + (w1 * Rp[2] - w2 * Rp[1]), x1 + (w2 * Rp[0] - w0 * Rp[2]), x2 + (w0 * Rp[1] - w1 * Rp[0]),
            *_mv(R_1, omega_rd1),
            w0, w1, w2,
        ])
        e, v_d = ev[:12], ev[12:24]
        J = f.J
        # (3.20): J#(v_d + K e) + (I - J# J) qdot_0 = qdot_0 + J^T A^-1 (v_d + K e - J qdot_0),
        # A = J J^T + lambda^2 I: one 12x12 solve, no pseudo-inverse.
        rhs = v_d + self._K * e
        qdot_0 = self._qdot_0(q)
        if self._null_space != "none":
            rhs -= J @ qdot_0
        y = _solve(f.A, rhs)
        if not math.isfinite(y.sum()):  # a finite sum has no NaN or inf term
            raise RuntimeError(
                f"CLIK: J J^T + lambda^2 I is singular at q_d (sigma_min = {self._sigma.Eval(context):.3g}, "
                f"lambda^2 = {f.lambda2:.3g}); raise clik.lambda_max / sigma_threshold"
            )
        qdot = J.T @ y
        qdot += qdot_0
        if not math.isfinite(qdot.sum()):
            bad = np.flatnonzero(~np.isfinite(qdot))
            if bad.size:
                raise RuntimeError(
                    f"CLIK: qdot of {_joint_label(int(bad[0]))} is not finite "
                    f"(sigma_min = {self._sigma.Eval(context):.3g})"
                )
        omega_a_next = J[3:6] @ qdot  # (J_a qdot)[3:], J_a = rows 0-5 of J
        return ClikStep(qdot=qdot, e=e, v_d=v_d, qdot_0=qdot_0, omega_a=ev[24:], omega_a_next=omega_a_next)

    def _update(self, context, discrete_state):
        step = self._step.Eval(context)
        q_next = self._get_q(context) + self._dt * step.qdot  # q_d(t + dt) = q_d(t) + dt qdot
        self._check_state(q_next, f"step at t = {context.get_time():.6g} s")
        discrete_state.get_mutable_vector(self._q_index).SetFromVector(q_next)
        if self._use_previous_omega:
            discrete_state.get_mutable_vector(self._omega_index).SetFromVector(step.omega_a_next)


def _half_rotation(R_r1) -> np.ndarray:
    """Rot(k, theta/2) for R_r1 = Rot(k, theta), theta in [0, pi)  (3.2): the
    formula of `cooperative.absolute_pose` on Python floats (a few us instead
    of ~10 us of small numpy calls).  Raises ValueError within PI_MARGIN of pi."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R_r1.tolist()
    v0, v1, v2 = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)  # sin(theta) k
    s = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    theta = math.atan2(s, 0.5 * (r00 + r11 + r22 - 1.0))
    if theta > math.pi - PI_MARGIN:
        _axis_angle(R_r1, "R_W1^T R_W2", PI_MARGIN)  # raises the ValueError of (3.2)
    if s > _AXIS_EPS:
        k0, k1, k2 = v0 / s, v1 / s, v2 / s
    else:
        k0, k1, k2 = 1.0, 0.0, 0.0  # theta ~ 0: any axis
    sn, cs = math.sin(0.5 * theta), 1.0 - math.cos(0.5 * theta)
    # I + sin K + (1 - cos) K^2 with K = S(k)
    return np.array([
        [1.0 - cs * (k1 * k1 + k2 * k2), -sn * k2 + cs * k0 * k1, sn * k1 + cs * k0 * k2],
        [sn * k2 + cs * k0 * k1, 1.0 - cs * (k0 * k0 + k2 * k2), -sn * k0 + cs * k1 * k2],
        [-sn * k1 + cs * k0 * k2, sn * k0 + cs * k1 * k2, 1.0 - cs * (k0 * k0 + k1 * k1)],
    ])


def _mv(R, x):
    """R x for a row-major 9-sequence R and a 3-sequence x (floats)."""
    x0, x1, x2 = x
    return (R[0] * x0 + R[1] * x1 + R[2] * x2, R[3] * x0 + R[4] * x1 + R[5] * x2,
            R[6] * x0 + R[7] * x1 + R[8] * x2)


def _orientation_error_9(R_d, R):
    """e_O(R_d, R) = vee(M - M^T) / 2, M = R_d R^T  (3.24), on row-major 9-sequences
    (the formula of `cooperative.orientation_error`)."""
    M21 = R_d[6] * R[3] + R_d[7] * R[4] + R_d[8] * R[5]
    M12 = R_d[3] * R[6] + R_d[4] * R[7] + R_d[5] * R[8]
    M02 = R_d[0] * R[6] + R_d[1] * R[7] + R_d[2] * R[8]
    M20 = R_d[6] * R[0] + R_d[7] * R[1] + R_d[8] * R[2]
    M10 = R_d[3] * R[0] + R_d[4] * R[1] + R_d[5] * R[2]
    M01 = R_d[0] * R[3] + R_d[1] * R[4] + R_d[2] * R[5]
    return 0.5 * (M21 - M12), 0.5 * (M02 - M20), 0.5 * (M10 - M01)


def _solve(A, b):
    """x = A^-1 b for one 12x12 system; a singular A gives a non-finite x,
    which the caller checks and reports."""
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return np.full(b.shape, np.nan)


def AddClikIntegrator(builder, control_model: ControlModel, config: ClikConfig, q_d0, name: str = "clik"):
    """Adds a ClikIntegrator named `name` to `builder` and returns it."""
    clik = builder.AddSystem(ClikIntegrator(control_model, config, q_d0))
    clik.set_name(name)
    return clik
