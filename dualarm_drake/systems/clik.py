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
  input  "reference" (36) the cooperative reference p_ad (3), R_ad (9,
         row-major), v_ad (6), p_rd_a (3), R_rd1 (9, row-major), pdot_rd_a (3),
         omega_rd1 (3), stacked (dualarm_drake.systems.reference_ports.REFERENCE_SLICES)
  output "q_d"        (14) the state q_d
  output "qdot_d"     (14) the qdot of (3.20) at the current q_d and inputs:
                      exactly the one the next update applies
  output "e"          (12) task error [e_a; e_r] at q_d, (3.24)-(3.25)
  output "sigma_min"  (1)  smallest singular value of J at q_d (for logs)

Cost per tick (the CLIK runs at 1 kHz, see BENCHMARKS.md): the whole tick
(grasp poses, J, J J^T, the damping, the step and q_next) is one cache entry,
with its own plant context per system context, shared by "qdot_d", "e",
"sigma_min" and the update; its arithmetic is compiled
(`dualarm_drake.kernels`: clik_frame_tick, clik_step_tick, with the 12x12
solve by Cholesky factorisation).  The
smallest singular value is needed only to decide whether lambda = 0: by Weyl's
inequality |sigma_min(J) - sigma_min(J_ref)| <= ||J - J_ref||_F, so after one
SVD at J_ref the test sigma_min(J) >= sigma_threshold holds without another SVD
while sigma_min(J_ref) - ||J - J_ref||_F >= sigma_threshold; the exact value
(output "sigma_min") is computed only when that output is evaluated.
"""

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from dualarm_drake import kernels
from dualarm_drake.math.cooperative import PI_MARGIN, _axis_angle
from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.systems.reference_ports import REFERENCE_PORT, REFERENCE_SIZE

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
    # The criterion of the null-space velocity qdot_0 of (3.20): "joint_limits", "posture" or "none".
    null_space_criterion: str = "joint_limits"
    k_null: float = 1.0
    # Posture for null_space_criterion == "posture" (14); None = the initial q_d.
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
        if self.null_space_criterion not in NULL_SPACE_OPTIONS:
            raise ValueError(f"clik.null_space_criterion must be one of {NULL_SPACE_OPTIONS}, got {self.null_space_criterion!r}")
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


class ClikStep:
    """Everything one CLIK step computes at (q_d, reference); arrays in world
    (read-only views of the kernel's output vector, kernels.STEP_SLICES).

      qdot (14)         the qdot of (3.20)
      e (12)            task error (3.24)-(3.25)
      v_d (12)          desired task twist (3.27)-(3.28)
      qdot_0 (14)       null-space velocity before projection
      omega_a (3)       the omega_a used in (3.28)
      omega_a_next (3)  (J_a qdot)[3:], the "previous" omega_a of the next step
    """

    __slots__ = ("qdot", "e", "v_d", "qdot_0", "omega_a", "omega_a_next")

    def __init__(self, x):
        x = x[:kernels.STEP_SIZE].copy()
        x.flags.writeable = False
        for name, sl in kernels.STEP_SLICES.items():
            setattr(self, name, x[sl])


class _ClikScratch:
    """Per-context scratch of the CLIK (the value of its "clik tick" cache
    entry): a control-model plant context and the arrays the tick kernels
    write (kernels.clik_frame_tick, clik_step_tick).  J_ref and
    scalars[S_SIGMA_REF] are the last exact SVD (kept across ticks for the
    Weyl test)."""

    __slots__ = ("plant_context", "J", "A", "J_ref", "frame", "out", "scalars", "status")

    def __init__(self, plant_context):
        self.plant_context = plant_context
        self.J = np.zeros((12, 14))
        self.A = np.zeros((12, 12))
        self.J_ref = np.zeros((12, 14))
        self.frame = np.zeros(kernels.FRAME_SIZE)
        self.out = np.zeros(kernels.STEP_SIZE + 14)  # the step, then q_next
        self.scalars = np.zeros(kernels.CLIK_SCALARS_SIZE)
        self.status = kernels.OK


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
      input  "reference" (36)  the stacked cooperative reference
                               (reference_ports.REFERENCE_SLICES)
      output "q_d" (14), "qdot_d" (14), "e" (12), "sigma_min" (1)
    """

    def __init__(self, control_model: ControlModel, config: ClikConfig, q_d0):
        super().__init__()
        self._config = config.validate()
        self._model = control_model
        self._q_lower = np.asarray(control_model.q_lower, dtype=float)
        self._q_upper = np.asarray(control_model.q_upper, dtype=float)
        q_d0 = self._check_q("q_d0", q_d0)
        self._dt = float(config.period)
        q_centre = 0.5 * (self._q_lower + self._q_upper)
        # grad w = -(1/n) (q - qbar) / range^2 for w = -1/(2n) sum ((q - qbar)/range)^2
        inv_range2_n = 1.0 / (14.0 * (self._q_upper - self._q_lower) ** 2)
        self._q_posture = q_d0.copy() if config.q_posture is None else self._check_q("q_posture", config.q_posture)
        self._use_previous_omega = config.omega_a == "previous"
        self._params = kernels.clik_parameters(
            config.gains(), q_centre, inv_range2_n, self._q_posture, self._q_lower, self._q_upper, self._dt,
            float(config.k_null), config.null_space_criterion, float(config.sigma_threshold), float(config.lambda_max),
            self._use_previous_omega,
        )
        # Constant handles for the kinematics of one tick.
        plant = control_model.plant
        self._plant = plant
        self._W = plant.world_frame()
        self._G1, self._G2 = control_model.G1, control_model.G2
        self._p_GoGo = np.zeros(3)
        self._no_omega = np.zeros(3)

        self._q_index = self.DeclareDiscreteState(BasicVector(q_d0))
        self._omega_index = self.DeclareDiscreteState(3) if self._use_previous_omega else None
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self._reference = self.DeclareVectorInputPort(REFERENCE_PORT, REFERENCE_SIZE)

        # The whole tick at (q_d, reference): poses, J, the damping, the step (3.20)
        # and q_next, computed once per context and shared by the outputs and the update.
        self._tick = self.DeclareCacheEntry(
            description="clik tick",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_ClikScratch(control_model.CreateDefaultContext())),
                calc=self._calc_tick,
            ),
            prerequisites_of_calc={self.xd_ticket(), self.all_input_ports_ticket()},
        )
        self.DeclareStateOutputPort("q_d", self._q_index)  # a copy of the state, no Python per evaluation
        qdot, e = kernels.STEP_SLICES["qdot"], kernels.STEP_SLICES["e"]
        self.DeclareVectorOutputPort(
            "qdot_d", 14, lambda c, out: out.SetFromVector(self._eval_tick(c).out[qdot]),
            prerequisites_of_calc={self._tick.ticket()},
        )
        self.DeclareVectorOutputPort(
            "e", 12, lambda c, out: out.SetFromVector(self._eval_tick(c).out[e]),
            prerequisites_of_calc={self._tick.ticket()},
        )
        self.DeclareVectorOutputPort(
            "sigma_min", 1, lambda c, out: out.SetAtIndex(0, self._calc_sigma(c)),
            prerequisites_of_calc={self._tick.ticket()},
        )

    # ------------------------------------------------------------------
    # public helpers

    # Port accessors (Drake's style), so wiring code names no port by string or index.
    def get_reference_input_port(self):
        return self.GetInputPort("reference")

    def get_q_d_output_port(self):
        return self.GetOutputPort("q_d")

    def get_qdot_d_output_port(self):
        return self.GetOutputPort("qdot_d")

    def get_e_output_port(self):
        return self.GetOutputPort("e")

    def get_sigma_min_output_port(self):
        return self.GetOutputPort("sigma_min")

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
        """The step (3.20) at the context's q_d and reference input (a copy of the cached one)."""
        return ClikStep(self._eval_tick(context).out)

    def EvalTaskJacobian(self, context):
        """(J (12x14), sigma_min, lambda^2) at the context's q_d (the reference input must be connected)."""
        scratch = self._eval_tick(context)
        return scratch.J.copy(), self._calc_sigma(context), float(scratch.scalars[kernels.S_LAMBDA2])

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

    def _limit_error(self, q, i, when):
        if not math.isfinite(q[i]):
            return RuntimeError(f"CLIK {when}: {_joint_label(i)} is not finite ({q[i]})")
        side = "upper" if q[i] > self._q_upper[i] else "lower"
        limit = self._q_upper[i] if side == "upper" else self._q_lower[i]
        return RuntimeError(
            f"CLIK {when}: {_joint_label(i)} = {q[i]:.6g} left its {side} joint limit {limit:.6g} "
            "(the reference is out of reach or too fast; the CLIK does not clamp)"
        )

    def _calc_tick(self, context, value):
        """The tick at (q_d, reference) in this context's scratch: grasp poses,
        J (3.17), (3.19), the cooperative state (3.1)-(3.5), the damping, the
        step (3.20) and q_next.  Errors that concern the current q_d raise here;
        those of the step are raised when the step is used (`_eval_tick`)."""
        k = value.get_mutable_value()
        q = self._get_q(context)
        plant, pc, W, P, S = self._plant, k.plant_context, self._W, self._params, k.scalars
        bad = kernels.first_outside(q, P)
        if bad >= 0:
            raise self._limit_error(q, bad, "state")
        plant.SetPositions(pc, q)
        kV = JacobianWrtVariable.kV
        status = kernels.clik_frame_tick(
            plant.CalcJacobianSpatialVelocity(pc, kV, self._G1, self._p_GoGo, W, W),
            plant.CalcJacobianSpatialVelocity(pc, kV, self._G2, self._p_GoGo, W, W),
            self._G1.CalcPoseInWorld(pc).GetAsMatrix34(), self._G2.CalcPoseInWorld(pc).GetAsMatrix34(),
            P, S, k.J, k.A, k.J_ref, k.frame,
        )
        if status == kernels.HALF_TURN:
            _axis_angle(k.frame[kernels.FRAME_SLICES["R_r1"]].reshape(3, 3), "R_W1^T R_W2", PI_MARGIN)  # raises (3.2)
        if status == kernels.NEED_SIGMA:  # the damping needs the exact sigma_min (rarely: see the module docstring)
            kernels.clik_set_sigma(float(np.linalg.svd(k.J, compute_uv=False)[-1]), P, S, k.J, k.J_ref)
        omega_prev = context.get_discrete_state(self._omega_index).get_value() if self._use_previous_omega \
            else self._no_omega
        k.status = kernels.clik_step_tick(k.J, k.A, k.frame, self._reference.Eval(context), omega_prev, q, P, S, k.out)

    def _eval_tick(self, context, for_update=False):
        """The tick scratch; raises if its step failed (non-finite or singular);
        for the update, also if q_next leaves the joint limits."""
        k = self._tick.Eval(context)
        status = k.status
        if status == kernels.OK or (status == kernels.NEXT_OUT_OF_LIMITS and not for_update):
            return k
        if status == kernels.NEXT_OUT_OF_LIMITS:
            when = f"step at t = {context.get_time():.6g} s"
            raise self._limit_error(k.out[kernels.STEP_SIZE:], int(k.scalars[kernels.S_BAD_INDEX]), when)
        sigma, lambda2 = self._calc_sigma(context, check=False), k.scalars[kernels.S_LAMBDA2]
        if status == kernels.NOT_POSITIVE_DEFINITE:
            raise RuntimeError(
                f"CLIK: J J^T + lambda^2 I is singular at q_d (sigma_min = {sigma:.3g}, "
                f"lambda^2 = {lambda2:.3g}); raise clik.lambda_max / sigma_threshold"
            )
        qdot = k.out[kernels.STEP_SLICES["qdot"]]
        bad = np.flatnonzero(~np.isfinite(qdot))
        raise RuntimeError(
            f"CLIK: qdot of {_joint_label(int(bad[0]))} is not finite "
            f"(sigma_min = {sigma:.3g}; is the reference finite?)"
        )

    def _calc_sigma(self, context, check=True) -> float:
        """The exact sigma_min(J) at q_d: the tick's, if it made an SVD, else one SVD."""
        k = self._eval_tick(context) if check else self._tick.Eval(context)
        sigma = k.scalars[kernels.S_SIGMA_MIN]
        if math.isnan(sigma):
            return float(np.linalg.svd(k.J, compute_uv=False)[-1])
        return float(sigma)

    def _update(self, context, discrete_state):
        k = self._eval_tick(context, for_update=True)
        discrete_state.get_mutable_vector(self._q_index).SetFromVector(k.out[kernels.STEP_SIZE:])
        if self._use_previous_omega:
            discrete_state.get_mutable_vector(self._omega_index).SetFromVector(
                k.out[kernels.STEP_SLICES["omega_a_next"]]
            )


def AddClikIntegrator(builder, control_model: ControlModel, config: ClikConfig, q_d0, name: str = "clik"):
    """Adds a ClikIntegrator named `name` to `builder` and returns it."""
    clik = builder.AddSystem(ClikIntegrator(control_model, config, q_d0))
    clik.set_name(name)
    return clik
