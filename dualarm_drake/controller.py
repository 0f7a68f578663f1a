"""Joint-space control of the closed chain: PD (3.38), kinetostatic filtering
(3.40) with the redundant-arm null-space term, and the internal-force loop (3.61).

J below is blockdiag(J_WG1, J_WG2) (12x14, method.md section 4), q~ = q_d - q.

  pd:        tau = Kp q~ + Kd (qdot_d - qdot) + g^(q) + J^T W# g^_o           (3.38)
  filtered:  tau = J^T W# W (J^T)# Kp q~ + N Kp q~ + Kd (qdot_d - qdot)
                   + g^ + J^T W# g^_o                                 (3.40) + extension
             with filter_damping, the damping Kd (qdot_d - qdot) passes through
             the same filter J^T W# W (J^T)# + N                        [extension]
  force loop (optional, either mode):
             tau += J^T V (h_int,d + K_F (h_int,d - h_f) + K_I z)              (3.61)

The damping acts on the velocity error qdot_d - qdot; for a constant set point
(qdot_d = 0, the case of the stability results (3.48)) it is the chapter's
-Kd qdot.

(J^T)# is the Euclidean (J J^T)^-1 J ("euclidean", and "none" which drops the
null-space term) or the dynamically consistent (J M^-1 J^T)^-1 J M^-1
("dynamic"), and N = I - J^T (J^T)# (method.md section 5).  g^ and g^_o are
the controller's estimates: the arms' gravity scaled by `arm_gravity_factor`
and the object's weight -m^ g_vec (m^ = object_mass_factor * mass) at the
estimated centre of mass p_o = p_1 + R_1 p_G1Ocm_G1, so that (3.52) and (3.59)
can be reproduced.

Force measurement.  h_f is the internal force the loop uses:

  h_f = a h_f[k-1] + (1 - a) V# h     (first-order low-pass, a = force_filter_a;
                                      a = 0: h_f = V# h, no filter)

held as discrete state and advanced by a periodic *unrestricted* update at
`period` (the plant's time step), so that it samples the wrist reading at the
same instant as the plant's own (unrestricted) step does; the output uses the
updated value, which makes the force channel's eigenvalue a - (1 - a) K_F on a
rigid grasp: stable for 0 <= K_F < (1 + a)/(1 - a) (method.md sections 5, 7).
z integrates the force error, z[k+1] = z[k] + period (h_int,d - h_f[k])
(integral_gain K_I, **[extension]**: removes the bias that an arm-gravity error
leaves under the proportional loop).

First sample.  The station's wrist reading is no measurement before the
plant's first step (sampled output ports read zero, and the sensor's load
compensation leaves only link 7's weight).  The controller therefore ignores
the reading until its first update has run: at that first tick h_f =
`initial_h_int` (default h_int,d), so the loop starts from the feed-forward
J^T V h_int,d alone instead of a (1 + K_F) h_int,d kick.

Effort limits.  The commanded torque is limited to the actuators' effort
limits; the limited torque is "actuation", the unlimited one "tau_commanded",
and "saturated" flags the limited joints (the energy argument of (3.48) holds
only without saturation).

Ports:
  input  "state"          [q; v] (28) of the plant
  input  "q_d", "qdot_d"  desired joint positions / velocities (14 each)
  input  "h"              measured hand wrenches (12, world, at the grasp
                          points); used only by the force loop
  output "actuation"      tau applied (14), within the effort limits
  output "tau_commanded"  tau before limiting (14)
  output "saturated"      14 flags: 1.0 where |tau_commanded| > effort limit

Discrete state (only with force_loop = True): one group of 13 numbers
  [h_f (6); z (6); primed (1)]   (primed = 0 until the first update);
see `SetForceLoopState`.
"""

import copy
import typing
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from dualarm_drake.control_model import ControlModel, DeclareArmKinematicsCache

MODES = ("pd", "filtered")
NULL_SPACE = ("dynamic", "euclidean", "none")

# Layout of the force-loop discrete state.
_HF = slice(0, 6)
_Z = slice(6, 12)
_PRIMED = 12
FORCE_LOOP_STATE_SIZE = 13


@dataclass
class ControllerConfig:
    mode: str = "filtered"
    kp: list[float] = field(default_factory=lambda: [800.0, 800.0, 600.0, 600.0, 300.0, 200.0, 100.0] * 2)
    kd: list[float] = field(default_factory=lambda: [100.0, 100.0, 60.0, 60.0, 30.0, 20.0, 10.0] * 2)
    # Which (J^T)# and null-space projector the filtered law uses.
    null_space: str = "dynamic"
    # [extension] Filter the damping torque Kd (qdot_d - qdot) like Kp q~ (filtered mode).
    # Along closed-chain motions qdot^T P = qdot^T for the filter P, so the
    # dissipation qdot^T Kd qdot of (3.48) is unchanged; the damping then builds
    # no internal force during motion.  False is the chapter's (3.40).
    filter_damping: bool = False
    # [extension] Feed forward the arms' own dynamics along the desired motion,
    # M(q) qddot_d + C(q, qdot_d) qdot_d (control model, qddot_d the backward
    # difference of qdot_d over `period`).  It vanishes for a constant set point,
    # so the equilibria and (3.48) are unchanged; during motion it keeps the arms'
    # inertia from being carried through the object (which the kinetostatic
    # filter, a static result, does not prevent).
    inertia_feedforward: bool = False
    # Estimates: g^_o = object_mass_factor * m g;  g^ = arm_gravity_factor * g.
    object_mass_factor: float = 1.0
    arm_gravity_factor: float = 1.0
    # Internal-force loop (3.61): enabled when force_loop is true.
    force_loop: bool = False
    k_f: float = 0.0
    h_int_d: list[float] = field(default_factory=lambda: [0.0] * 6)
    # Low-pass on the measured internal force, h_f <- a h_f + (1 - a) V# h (0 <= a < 1; 0 = none).
    force_filter_a: float = 0.0
    # Integral gain K_I (1/s) on the force error h_int,d - h_f [extension].
    integral_gain: float = 0.0
    # Period (s) of the force loop's state update: the plant's time step.
    period: float = 0.001
    # h_f at the first tick (the wrist reading is no measurement then); None: h_int_d.
    initial_h_int: typing.Optional[list[float]] = None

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
        a = self.force_filter_a
        if not (np.isfinite(a) and 0.0 <= a < 1.0):
            raise ValueError(f"controller.force_filter_a must lie in [0, 1), got {a}")
        if not (np.isfinite(self.integral_gain) and self.integral_gain >= 0.0):
            raise ValueError(f"controller.integral_gain must be a non-negative number, got {self.integral_gain}")
        if not (np.isfinite(self.period) and self.period > 0.0):
            raise ValueError(f"controller.period must be a positive number of seconds, got {self.period}")
        if self.initial_h_int is not None:
            h0 = np.asarray(self.initial_h_int, dtype=float)
            if h0.shape != (6,) or not np.all(np.isfinite(h0)):
                raise ValueError(f"controller.initial_h_int must be 6 finite numbers or None, got {self.initial_h_int}")
        return self


@dataclass
class ObjectEstimate:
    """What the controller knows of the object: its mass and where its centre
    of mass is in grasp frame 1 (p_G1Ocm_G1)."""

    mass: float
    p_G1Ocm_G1: np.ndarray


def _cross(a, b):
    """a x b for 3-vectors (np.cross costs ~40 us per call; this ~2 us)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _cross_l(a, b):
    """a x b for 3-sequences of floats, as a list."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


# Closed forms of the grasp matrices of method.md section 4 applied to vectors
# (no 12x12 inverse, no matrix built per tick), on Python floats (a tick's
# handful of 3-vectors costs less so than as numpy arrays).  r_i = p_i - p_o.

def _task_wrench(r1, r2, g_o, y=None):
    """W# (W y + g_o) (3.34), (3.31) as a 12-list; W# g_o when y is None.
    r1, r2, g_o (6) and y (12) are lists of floats."""
    a0, a1, a2 = r1
    b0, b1, b2 = r2
    f0, f1, f2, m0, m1, m2 = g_o
    if y is not None:
        # + W y (3.31): the resultant wrench about p_o.
        u0, u1, u2, n0, n1, n2, v0, v1, v2, o0, o1, o2 = y
        f0, f1, f2 = u0 + v0 + f0, u1 + v1 + f1, u2 + v2 + f2
        m0 = n0 + o0 + (a1 * u2 - a2 * u1) + (b1 * v2 - b2 * v1) + m0
        m1 = n1 + o1 + (a2 * u0 - a0 * u2) + (b2 * v0 - b0 * v2) + m1
        m2 = n2 + o2 + (a0 * u1 - a1 * u0) + (b0 * v1 - b1 * v0) + m2
    # W# h_ext (3.34): each hand takes half of h_ext, referred to p_o.
    f0, f1, f2, m0, m1, m2 = 0.5 * f0, 0.5 * f1, 0.5 * f2, 0.5 * m0, 0.5 * m1, 0.5 * m2
    return [f0, f1, f2,
            m0 - (a1 * f2 - a2 * f1), m1 - (a2 * f0 - a0 * f2), m2 - (a0 * f1 - a1 * f0),
            f0, f1, f2,
            m0 - (b1 * f2 - b2 * f1), m1 - (b2 * f0 - b0 * f2), m2 - (b0 * f1 - b1 * f0)]


def _V_times(p21, x):
    """V x with V = [I O; O I; -I O; S(p2 - p1) -I] as a 12-list (p21 = p2 - p1, x: 6 floats)."""
    f, mu = x[:3], x[3:]
    c = _cross_l(p21, f)
    return f + mu + [-fk for fk in f] + [c[k] - mu[k] for k in range(3)]


def _V_dual_times(p1, p2, h):
    """V# h (3.60) = [ (f1 - f2)/2; (mu1 + S(p1 - p2) f2 - mu2)/2 ]."""
    f1, mu1, f2, mu2 = h[0:3], h[3:6], h[6:9], h[9:12]
    return 0.5 * np.concatenate([f1 - f2, mu1 + _cross(p1 - p2, f2) - mu2])


class KinetostaticFilterController(LeafSystem):
    """PD / kinetostatic-filtering joint controller with an optional
    internal-force loop (see the module docstring for the laws and ports)."""

    def __init__(self, control_model: ControlModel, config: ControllerConfig, object_estimate: ObjectEstimate):
        super().__init__()
        self._model = control_model
        config = copy.deepcopy(config).validate()  # later edits of the caller's config do not leak in
        self._config = config
        p_G1Ocm = np.asarray(object_estimate.p_G1Ocm_G1, dtype=float)
        if p_G1Ocm.shape != (3,) or not np.all(np.isfinite(p_G1Ocm)):
            raise ValueError(f"object_estimate.p_G1Ocm_G1 must be 3 finite numbers, got {object_estimate.p_G1Ocm_G1}")
        if not np.isfinite(object_estimate.mass):
            raise ValueError(f"object_estimate.mass must be finite, got {object_estimate.mass}")
        self._kp = np.asarray(config.kp, dtype=float)
        self._kd = np.asarray(config.kd, dtype=float)
        self._p_G1Ocm = p_G1Ocm
        # g^_o = [-m^ g_vec; 0] (3.30), (3.52): up for a resting object.
        g_vec = np.asarray(control_model.plant.gravity_field().gravity_vector(), dtype=float)
        self._g_o_hat = np.r_[-config.object_mass_factor * object_estimate.mass * g_vec, np.zeros(3)]
        self._h_int_d = np.asarray(config.h_int_d, dtype=float)
        self._limits = np.asarray(control_model.effort_limits, dtype=float)
        self._neg_limits = -self._limits
        self._g_o_hat_list = self._g_o_hat.tolist()
        self._dynamic = config.mode == "filtered" and config.null_space == "dynamic"
        if self._dynamic:
            # The per-arm solves (see _transpose_pinv_times) need M block-diagonal:
            # the arms share no body (structural, so one configuration tells).
            M = control_model.plant.CalcMassMatrix(control_model.CreateDefaultContext())
            if np.any(M[:7, 7:]) or np.any(M[7:, :7]):
                raise ValueError("control_model: the arms' mass matrix is not block-diagonal (the arms share a body)")
        self._state = self.DeclareVectorInputPort("state", 28)
        self._q_d = self.DeclareVectorInputPort("q_d", 14)
        self._qdot_d = self.DeclareVectorInputPort("qdot_d", 14)
        self._h = self.DeclareVectorInputPort("h", 12)
        if config.inertia_feedforward:
            self._kin = DeclareArmKinematicsCache(
                self, control_model, lambda c: self._state.Eval(c)[:14], [self._state.ticket(), self._qdot_d.ticket()],
                get_v=self._qdot_d.Eval,
            )
        else:
            self._kin = DeclareArmKinematicsCache(
                self, control_model, lambda c: self._state.Eval(c)[:14], [self._state.ticket()]
            )
        prerequisites = {self.all_input_ports_ticket()}
        self._qdot_prev = None
        if config.inertia_feedforward:
            # [qdot_d at the previous tick (14); valid (1)]
            self._qdot_prev = self.DeclareDiscreteState(15)
            self.DeclarePeriodicDiscreteUpdateEvent(config.period, 0.0, self._update_qdot_prev)
            prerequisites.add(self.xd_ticket())
        self._force_state = None
        if config.force_loop:
            h0 = self._h_int_d if config.initial_h_int is None else np.asarray(config.initial_h_int, dtype=float)
            x0 = np.zeros(FORCE_LOOP_STATE_SIZE)
            x0[_HF] = h0
            self._force_state = self.DeclareDiscreteState(BasicVector(x0))
            # Unrestricted, like the plant's own step with sampled output ports (method.md section 7).
            self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._update_force_state)
            prerequisites.add(self.xd_ticket())
        # h_f and tau are computed once per context change and shared by the outputs and the update.
        self._h_f = self.DeclareCacheEntry(
            description="h_f (force-loop measurement)",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros(6)),
                calc=lambda c, value: value.set_value(self._calc_h_f(c)),
            ),
            prerequisites_of_calc=prerequisites,
        )
        # [tau_commanded; actuation] (2x14): the limited torque is kept with the unlimited one.
        self._tau = self.DeclareCacheEntry(
            description="tau_commanded and actuation",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros((2, 14))),
                calc=lambda c, value: value.set_value(self._calc_tau_and_actuation(c)),
            ),
            prerequisites_of_calc=prerequisites,
        )
        self.DeclareVectorOutputPort("actuation", 14, lambda c, out: out.SetFromVector(self._tau.Eval(c)[1]))
        self.DeclareVectorOutputPort("tau_commanded", 14, lambda c, out: out.SetFromVector(self._tau.Eval(c)[0]))
        self.DeclareVectorOutputPort(
            "saturated", 14,
            lambda c, out: out.SetFromVector((np.abs(self._tau.Eval(c)[0]) > self._limits).astype(float)),
        )

    @property
    def config(self) -> ControllerConfig:
        return self._config

    def SetForceLoopState(self, context, h_f, z=None, primed=True):
        """Sets the force-loop state in `context`: the filter value h_f (6), the
        integral z (6, default 0) and whether the first update has run."""
        if self._force_state is None:
            raise ValueError("SetForceLoopState: the controller has no force loop (config.force_loop is false)")
        x = np.zeros(FORCE_LOOP_STATE_SIZE)
        x[_HF] = np.asarray(h_f, dtype=float)
        x[_Z] = np.zeros(6) if z is None else np.asarray(z, dtype=float)
        x[_PRIMED] = 1.0 if primed else 0.0
        context.SetDiscreteState(self._force_state, x)

    def _calc_h_f(self, context):
        """h_f: a h_f[k-1] + (1 - a) V# h once primed, else the stored initial value."""
        if self._force_state is None:
            return np.zeros(6)
        xd = context.get_discrete_state(self._force_state).get_value()
        if xd[_PRIMED] == 0.0:
            return xd[_HF].copy()
        kin = self._kin.Eval(context)
        h_int = _V_dual_times(kin.X_WG1.translation(), kin.X_WG2.translation(), self._h.Eval(context))  # (3.60)
        a = self._config.force_filter_a
        return a * xd[_HF] + (1.0 - a) * h_int

    def _update_force_state(self, context, state):
        xd = context.get_discrete_state(self._force_state).get_value()
        h_f = self._h_f.Eval(context)
        x = np.empty(FORCE_LOOP_STATE_SIZE)
        x[_HF] = h_f
        x[_Z] = xd[_Z] + self._config.period * (self._h_int_d - h_f)
        x[_PRIMED] = 1.0
        state.get_mutable_discrete_state(self._force_state).SetFromVector(x)

    def _update_qdot_prev(self, context, discrete_state):
        x = np.empty(15)
        x[:14] = self._qdot_d.Eval(context)
        x[14] = 1.0
        discrete_state.get_mutable_vector(self._qdot_prev).SetFromVector(x)

    def _feedforward(self, context, kin, qdot_d):
        """M(q) qddot_d + C(q, qdot_d) qdot_d, qddot_d by backward difference."""
        prev = context.get_discrete_state(self._qdot_prev).get_value()
        if not prev[14]:
            return kin.bias  # M 0 + C(q, qdot_d) qdot_d
        return kin.M @ ((qdot_d - prev[:14]) / self._config.period) + kin.bias

    def _transpose_pinv_times(self, kin, Jb, Jb_T, tau_joint):
        """y = (J^T)# tau_joint, Euclidean or dynamically consistent (method.md
        section 5), per arm: J = blockdiag(J_WG1, J_WG2) and the arms-only M are
        block-diagonal (the arms share no body), so J J^T, M and J M^-1 J^T are
        too and the solves split into a batch of two (Jb: 2x6x7, Jb_T: 2x7x6).
        Euclidean: y_i = (J_i J_i^T)^-1 J_i tau_i.  Dynamic: y_i = (J_i M_i^-1
        J_i^T)^-1 J_i M_i^-1 tau_i, as the multiplier of the saddle-point system
        [M_i J_i^T; J_i 0] [a_i; y_i] = [tau_i; 0] (eliminating a_i = M_i^-1
        (tau_i - J_i^T y_i) gives it), one 13x13 solve per arm."""
        t = tau_joint.reshape(2, 7, 1)
        if self._dynamic:
            M = kin.M
            K = np.zeros((2, 13, 13))
            K[0, :7, :7] = M[:7, :7]
            K[1, :7, :7] = M[7:, 7:]
            K[:, :7, 7:] = Jb_T
            K[:, 7:, :7] = Jb
            rhs = np.zeros((2, 13, 1))
            rhs[:, :7] = t
            y = np.linalg.solve(K, rhs)[:, 7:]
        else:
            y = np.linalg.solve(Jb @ Jb_T, Jb @ t)
        return y.reshape(12)

    def _calc_tau_and_actuation(self, context):
        """[tau_commanded; actuation]: tau and tau limited to the effort limits."""
        out = np.empty((2, 14))
        tau = out[0]
        tau[:] = self._calc_tau(context)
        np.minimum(np.maximum(tau, self._neg_limits, out=out[1]), self._limits, out=out[1])  # = np.clip
        return out

    def _calc_tau(self, context):
        cfg = self._config
        x = self._state.Eval(context)
        qdot_d = self._qdot_d.Eval(context)
        kin = self._kin.Eval(context)
        kp_q = self._kp * (self._q_d.Eval(context) - x[:14])
        kd_v = self._kd * (qdot_d - x[14:])
        X_WG1 = kin.X_WG1
        p1 = X_WG1.translation()
        p2 = kin.X_WG2.translation()
        p_o = p1 + X_WG1.rotation().matrix() @ self._p_G1Ocm
        r1, r2 = (p1 - p_o).tolist(), (p2 - p_o).tolist()
        Jb = np.empty((2, 6, 7))
        Jb[0] = kin.J_WG1
        Jb[1] = kin.J_WG2
        Jb_T = Jb.transpose(0, 2, 1)
        # tau = tau_j + J^T w, w summing every task-space term (J^T distributes over them).
        if cfg.mode == "pd":
            tau = kp_q + kd_v  # (3.38)
            w = _task_wrench(r1, r2, self._g_o_hat_list)  # J^T W# g^_o
        else:
            # (3.40) kinetostatic filtering: J^T W# W (J^T)# tau_joint (+ N tau_joint,
            # N tau_joint = tau_joint - J^T y, the redundant-arm extension), plus J^T W# g^_o.
            tau_joint = kp_q + kd_v if cfg.filter_damping else kp_q  # damping filtered too [extension]
            y = self._transpose_pinv_times(kin, Jb, Jb_T, tau_joint)
            w = np.array(_task_wrench(r1, r2, self._g_o_hat_list, y.tolist()))
            if cfg.null_space != "none":
                w -= y
                tau = tau_joint if cfg.filter_damping else tau_joint + kd_v
            else:
                tau = np.zeros(14) if cfg.filter_damping else kd_v
        if self._force_state is not None:
            h_f = self._h_f.Eval(context)
            z = context.get_discrete_state(self._force_state).get_value()[_Z]
            x_int = self._h_int_d + cfg.k_f * (self._h_int_d - h_f) + cfg.integral_gain * z
            w = w + np.array(_V_times((p2 - p1).tolist(), x_int.tolist()))  # (3.61)
        g_hat = kin.g if cfg.arm_gravity_factor == 1.0 else cfg.arm_gravity_factor * kin.g  # g^
        tau = tau + g_hat + (Jb_T @ np.reshape(w, (2, 6, 1))).reshape(14)  # + J^T w
        if self._qdot_prev is not None:
            tau = tau + self._feedforward(context, kin, qdot_d)
        return tau


def AddKinetostaticFilterController(
    builder, control_model: ControlModel, config: ControllerConfig, object_estimate: ObjectEstimate,
    station=None, name: str = "controller",
) -> KinetostaticFilterController:
    """Adds a KinetostaticFilterController to `builder`.  If `station` (a system
    already in `builder` with the station's ports "state", "h", "actuation") is
    given, connects station "state" and "h" to the controller and the
    controller's "actuation" to the station.  "q_d" and "qdot_d" are left to
    the caller.  config.period should equal the station's time step."""
    controller = builder.AddSystem(KinetostaticFilterController(control_model, config, object_estimate))
    controller.set_name(name)
    if station is not None:
        builder.Connect(station.GetOutputPort("state"), controller.GetInputPort("state"))
        builder.Connect(station.GetOutputPort("h"), controller.GetInputPort("h"))
        builder.Connect(controller.GetOutputPort("actuation"), station.GetInputPort("actuation"))
    return controller
