"""The joint torque of the controller, once (docs/method.md section 5).

J = blockdiag(J_WG1, J_WG2) (12 x n, n = n1 + n2 joints of the two arms,
linear rows first), q~ = q_d - q, and W#,
W, V, V# the grasp maps of dualarm_drake.math.grasp at the grasp points p_1,
p_2 and the estimated centre of mass p_o = p_1 + R_1 p_G1Ocm_G1:

  pd:        tau = Kp q~ + Kd (qdot_d - qdot) + g^ + J^T W# g^_o                     (3.38)
  filtered:  tau = J^T W# W y + N tau_j + Kd (qdot_d - qdot) + g^ + J^T W# g^_o,     (3.40)
             y = (J^T)# tau_j, tau_j = Kp q~, N tau_j = tau_j - J^T y
             [extension: the null-space term N tau_j, only for an arm with more
              than 6 joints (for a 6-joint arm J_i is square and N_i = 0, the
              chapter's (3.40)); projector "none" drops it]
             [extension filter_damping: tau_j = Kp q~ + Kd (qdot_d - qdot), the
              damping then not added again]
  then       tau += J^T V x,  x = h_int,d + K_F (h_int,d - h_f) + K_I z             (3.61)
             tau += M(q) qddot_d + C(q, qdot_d) qdot_d     [extension: feed-forward]

(J^T)# is taken per arm: the Euclidean (J_i J_i^T + lambda_i^2 I)^-1 J_i, or the
dynamically consistent (J_i M_i^-1 J_i^T + lambda_i^2 I)^-1 J_i M_i^-1 (projector
"dynamic"; M block-diagonal over the arms, which the controller checks), damped
like the CLIK's J# (systems/clik_law.py, the same `damping_lambda2`):

  lambda_i^2 = 0                                          sigma_min(J_i) >= sigma_threshold
             = (1 - (sigma_min(J_i)/sigma_threshold)^2) lambda_max^2   below it

so at every posture with sigma_min(J_i) above the threshold (J_i J_i^T -
sigma_threshold^2 I positive definite: one 6x6 Cholesky, `arm_damping_lambda2`)
the law is exactly the undamped one; only below it is sigma_min(J_i) computed
(sqrt of lambda_min(J_i J_i^T)).  The Euclidean damped inverse keeps
|(J_i^T)# t| <= |t| / (2 lambda_i) (docs/method.md section 5, U1e).  qddot_d is the
backward difference (qdot_d - qdot_d[k-1]) / period of the desired velocity
against its value at the previous tick (zero at the first tick); both
feed-forward terms vanish for a constant set point (qdot_d = 0 at consecutive
ticks), as (3.48) needs.  The torque is then limited to the effort limits.

`ControllerLaw` holds the constants of one controller (gains, estimates,
limits, switches); its `torque` evaluates the law at one tick from the control
model's quantities.  The arithmetic is compiled (dualarm_drake.math.compiled):
`joint_torque` and the force-loop helpers.  A singular J_i J_i^T (or J_i M_i^-1
J_i^T) raises numpy.linalg.LinAlgError only without damping (lambda_max = 0).

Per-tick cost.  `joint_torque` takes the law's constants as one read-only
record (`ControllerLaw.record`, `controller_law_dtype`), not as fifteen
arguments: numba's dispatcher types and unboxes every argument of every call
(about 0.08 us an array, 0.05 us a bool), and one record costs about 0.3 us
against 1.1 us for the fifteen.  It writes [tau_commanded; actuation] into a
caller's array (`out`), so the controller's tick allocates nothing for it.
The feed-forward comes in as ff_bias and the history [qdot_d[k-1]; valid]
(the controller's input, passed as it is: no slicing nor a second compiled
call in Python); qddot_d is always `desired_acceleration` (the one backward
difference).  joint_torque adds M qddot_d + ff_bias (`feedforward_torque`,
ff_bias = C(q, qdot_d) qdot_d) when the caller has M (the dynamic projector
needs it anyway), or ff_bias alone, history None, when the caller's one
inverse dynamics at vdot = qddot_d already gave M qddot_d + C qdot_d: the controller then makes no CalcMassMatrix for
the feed-forward alone (a few us a tick, without the dynamic projector).  `inertia_feedforward` keeps
the whole term from M for the code that has M (app.summary's power balance).
"""

import functools
from dataclasses import dataclass

import numpy as np

from dualarm_drake.math.compiled import compiled
from dualarm_drake.math.grasp import (
    V_dual_times,
    V_times,
    W_pinv_times,
    W_times,
    centre_of_mass_in_world,
    cholesky_factor_shifted,
    dynamically_consistent_transpose_pinv_times,
    matvec,
    transpose_pinv_times,
)
from dualarm_drake.math.spatial import LINEAR_FIRST_ROWS
from dualarm_drake.systems.clik_law import damping_lambda2, sigma_min_of_gram

PROJECTORS = ("dynamic", "euclidean", "none")


@compiled
def arm_jacobian(Jd_WGi, arm, n1):
    """J_WGi (6 x n_i, linear rows first): arm `arm`'s (0 or 1) columns of the grasp
    frame's Jacobian as Drake returns it (6 x n, rows [w; v]); arm 1 has the first n1."""
    if arm == 0:
        return Jd_WGi[LINEAR_FIRST_ROWS, :n1]
    return Jd_WGi[LINEAR_FIRST_ROWS, n1:]


@compiled
def blockdiag_transpose_times(J_WG1, J_WG2, w):
    """J^T w (n1 + n2) for J = blockdiag(J_WG1, J_WG2) and w = [w_1; w_2] (12)."""
    return np.concatenate((matvec(J_WG1.T, w[0:6]), matvec(J_WG2.T, w[6:12])))


@compiled
def gram(J):
    """J J^T (m x m, symmetric), without a BLAS call."""
    m, n = J.shape
    G = np.empty((m, m))
    for i in range(m):
        for j in range(i + 1):
            s = 0.0
            for k in range(n):
                s += J[i, k] * J[j, k]
            G[i, j] = G[j, i] = s
    return G


@compiled
def arm_sigma_min(J):
    """sigma_min(J) = sqrt(lambda_min(J J^T)) (systems.clik_law.sigma_min_of_gram)."""
    return sigma_min_of_gram(gram(J))[0]


@compiled
def arm_sigma_mins(Jd_WG1, Jd_WG2, n1):
    """[sigma_min(J_WG1), sigma_min(J_WG2)] (`arm_sigma_min` of each `arm_jacobian`) from the
    grasp frames' Jacobians as Drake returns them; arm 1 has the first n1 joints."""
    out = np.empty(2)
    out[0] = arm_sigma_min(arm_jacobian(Jd_WG1, 0, n1))
    out[1] = arm_sigma_min(arm_jacobian(Jd_WG2, 1, n1))
    return out


@compiled
def exceeds_on_diagonal_shift(G, s2):
    """G - s2 I is positive definite (G symmetric, lower triangle read): grasp's
    Cholesky of the shifted matrix runs to the end.  For G = J J^T this says
    lambda_min(G) = sigma_min(J)^2 > s2 without an eigenvalue solve."""
    return cholesky_factor_shifted(G, s2, np.zeros(G.shape))


@compiled
def arm_damping_lambda2(J, sigma_threshold, lambda_max):
    """lambda^2 of one arm's damped (J_i^T)# (module docstring): 0 when sigma_min(J_i) >
    sigma_threshold (J_i J_i^T - sigma_threshold^2 I positive definite, one 6x6
    Cholesky), else systems.clik_law.damping_lambda2 at sigma_min(J_i) = sqrt of
    lambda_min(J_i J_i^T) (the CLIK's schedule, continuous at the threshold)."""
    G = gram(J)
    if exceeds_on_diagonal_shift(G, sigma_threshold * sigma_threshold):
        return 0.0
    return damping_lambda2(sigma_min_of_gram(G)[0], sigma_threshold, lambda_max)


@compiled
def arm_lambda2s(J_WG1, J_WG2, filtered, sigma_threshold, lambda_max, lambda2):
    """Each arm's lambda_i^2 of (J_i^T)# into lambda2 (2): `arm_damping_lambda2` in the
    filtered law with damping (lambda_max > 0: damped least squares below
    sigma_threshold, as the CLIK's J#), else 0."""
    lambda2[0] = lambda2[1] = 0.0
    if filtered and lambda_max > 0.0:
        lambda2[0] = arm_damping_lambda2(J_WG1, sigma_threshold, lambda_max)
        lambda2[1] = arm_damping_lambda2(J_WG2, sigma_threshold, lambda_max)


@compiled
def arm_signals(Jd_WG1, Jd_WG2, n1, filtered, sigma_threshold, lambda_max, out):
    """The controller's logged arm signals at q into out (2 x 2): [sigma_min(J_WG1),
    sigma_min(J_WG2)] (`arm_sigma_mins`) and [lambda_1^2 > 0, lambda_2^2 > 0] as 1.0 / 0.0
    (`arm_lambda2s`: the law damps that arm's (J_i^T)#), from the Drake Jacobians."""
    out[0, :] = arm_sigma_mins(Jd_WG1, Jd_WG2, n1)
    lambda2 = np.zeros(2)
    arm_lambda2s(arm_jacobian(Jd_WG1, 0, n1), arm_jacobian(Jd_WG2, 1, n1), filtered, sigma_threshold, lambda_max,
                 lambda2)
    out[1, 0] = 1.0 if lambda2[0] > 0.0 else 0.0
    out[1, 1] = 1.0 if lambda2[1] > 0.0 else 0.0


@compiled
def transpose_pinv_per_arm(J_WG1, J_WG2, M, tau, dynamically_consistent, lambda2):
    """y = (J^T)# tau (12), arm by arm: Euclidean (J_i J_i^T + lambda_i^2 I)^-1 J_i, or
    dynamically consistent (J_i M_i^-1 J_i^T + lambda_i^2 I)^-1 J_i M_i^-1 with the arms'
    diagonal blocks of M (docs/method.md section 5); lambda2 = (lambda_1^2, lambda_2^2)."""
    n1 = J_WG1.shape[1]
    if dynamically_consistent:
        return np.concatenate((
            dynamically_consistent_transpose_pinv_times(J_WG1, M[:n1, :n1], tau[:n1], lambda2[0]),
            dynamically_consistent_transpose_pinv_times(J_WG2, M[n1:, n1:], tau[n1:], lambda2[1])))
    return np.concatenate((transpose_pinv_times(J_WG1, tau[:n1], lambda2[0]),
                           transpose_pinv_times(J_WG2, tau[n1:], lambda2[1])))


@compiled
def desired_acceleration(qdot_d, qdot_d_previous, has_previous, period):
    """qddot_d = (qdot_d - qdot_d_previous) / period, the backward difference of the
    desired velocity over one tick, and 0 when there is no previous tick
    (has_previous false): the one definition of the feed-forward's qddot_d (the
    controller's two paths and `inertia_feedforward` use it)."""
    if not has_previous:
        return np.zeros(qdot_d.shape[0])
    return (qdot_d - qdot_d_previous) / period


@compiled
def feedforward_torque(M, C_qdot_d, qddot_d):
    """M(q) qddot_d + C(q, qdot_d) qdot_d from M, C_qdot_d = C(q, qdot_d) qdot_d and qddot_d."""
    return matvec(M, qddot_d) + C_qdot_d


@compiled
def inertia_feedforward(M, C_qdot_d, qdot_d, qdot_d_previous, has_previous, period):
    """[extension] M(q) qddot_d + C(q, qdot_d) qdot_d with qddot_d the backward
    difference (qdot_d - qdot_d_previous) / period of the desired velocity
    (`desired_acceleration`: 0 when there is no previous tick, has_previous
    false).  C_qdot_d is C(q, qdot_d) qdot_d (the plant's bias term at the
    velocities qdot_d)."""
    return feedforward_torque(M, C_qdot_d, desired_acceleration(qdot_d, qdot_d_previous, has_previous, period))


@compiled
def filtered_internal_force(h_f_previous, h, X_WG1, X_WG2, a):
    """h_f = a h_f[k-1] + (1 - a) V# h: the measured internal force (3.60) through a
    first-order low-pass (a = 0: h_f = V# h); X_WGi the grasp poses (3x4)."""
    return a * h_f_previous + (1.0 - a) * V_dual_times(X_WG1[:, 3], X_WG2[:, 3], h)


@compiled
def internal_force_command(h_int_d, h_f, z, k_f, k_i):
    """x = h_int,d + K_F (h_int,d - h_f) + K_I z, the internal wrench the force loop
    asks for (3.61), z the integral of h_int,d - h_f [extension K_I]."""
    return h_int_d + k_f * (h_int_d - h_f) + k_i * z


_F = np.float64


@functools.cache
def controller_law_dtype(n: int) -> np.dtype:
    """The record of one controller's constants (`ControllerLaw.record`, read by
    `joint_torque`) for n = n1 + n2 joints; the fields are `ControllerLaw`'s."""
    return np.dtype([
        ("kp", _F, (n,)),
        ("kd", _F, (n,)),
        ("p_G1Ocm_G1", _F, (3,)),
        ("g_o_hat", _F, (6,)),
        ("arm_gravity_factor", _F),
        ("effort_limits", _F, (n,)),
        ("filtered", np.bool_),
        ("dynamically_consistent", np.bool_),
        ("null_space_term", np.bool_),
        ("filter_damping", np.bool_),
        ("feedforward", np.bool_),
        ("period", _F),
        ("n1", np.int64),
        ("sigma_threshold", _F),
        ("lambda_max", _F),
    ], align=True)


@compiled
def joint_torque(state, q_d, qdot_d, Jd_WG1, Jd_WG2, X_WG1, X_WG2, tau_g, M, h_int_command, ff_bias,
                 qdot_d_history, law, lambda2, out):
    """[tau_commanded; tau limited to +-effort_limits] (2 x n) of the module
    docstring, written into `out` (2 x n) and returned.  The arguments before
    `ff_bias` are those of `ControllerLaw.torque`; with law.feedforward the
    feed-forward added is M qddot_d + ff_bias (ff_bias = C(q, qdot_d) qdot_d,
    `feedforward_torque`; qddot_d the `desired_acceleration` of qdot_d against
    qdot_d_history = [qdot_d[k-1] (n); valid], the controller's input as it
    is), or ff_bias alone when qdot_d_history is None (ff_bias is then the whole
    M qddot_d + C qdot_d, e.g. from one inverse dynamics).  `law` is the
    constants' record (`ControllerLaw.record`); arm 1 has the first law.n1
    joints.  lambda2 (2) receives each arm's lambda_i^2 of (J^T)# (0 in pd mode)."""
    law = law[()]
    n, n1 = q_d.shape[0], law.n1
    q, v = state[:n], state[n:]
    stiffness = law.kp * (q_d - q)  # Kp q~
    damping = law.kd * (qdot_d - v)  # Kd (qdot_d - qdot)
    J_WG1, J_WG2 = arm_jacobian(Jd_WG1, 0, n1), arm_jacobian(Jd_WG2, 1, n1)
    p_W1, p_W2 = X_WG1[:, 3], X_WG2[:, 3]
    p_Wo = centre_of_mass_in_world(X_WG1, law.p_G1Ocm_G1)
    # tau = tau_joint + J^T w: the joint-space terms, and the hand wrenches w (12) that act through J^T.
    arm_lambda2s(J_WG1, J_WG2, law.filtered, law.sigma_threshold, law.lambda_max, lambda2)
    if law.filtered:
        tau_j = stiffness + damping if law.filter_damping else stiffness
        y = transpose_pinv_per_arm(J_WG1, J_WG2, M, tau_j, law.dynamically_consistent, lambda2)  # (J^T)# tau_j
        # (3.40) kinetostatic filtering J^T W# W y, with the object weight J^T W# g^_o.
        w = W_pinv_times(p_W1, p_W2, p_Wo, W_times(p_W1, p_W2, p_Wo, y) + law.g_o_hat)
        tau_joint = np.zeros(n)
        if law.null_space_term:  # + N tau_j = tau_j - J^T (J^T)# tau_j, per arm with more than 6 joints
            if n1 > 6:
                tau_joint[:n1] = tau_j[:n1]
                w[:6] -= y[:6]
            if n - n1 > 6:
                tau_joint[n1:] = tau_j[n1:]
                w[6:] -= y[6:]
        if not law.filter_damping:
            tau_joint += damping
    else:
        w = W_pinv_times(p_W1, p_W2, p_Wo, law.g_o_hat)  # J^T W# g^_o
        tau_joint = stiffness + damping  # (3.38)
    if h_int_command is not None:
        w += V_times(p_W1, p_W2, h_int_command)  # (3.61) J^T V x
    tau = out[0]
    tau[:] = tau_joint + blockdiag_transpose_times(J_WG1, J_WG2, w) - law.arm_gravity_factor * tau_g  # g^ = -f tau_g
    if law.feedforward:  # M(q) qddot_d + C(q, qdot_d) qdot_d
        if qdot_d_history is None:
            tau += ff_bias
        else:
            tau += feedforward_torque(M, ff_bias, desired_acceleration(qdot_d, qdot_d_history[:n],
                                                                       qdot_d_history[n] != 0.0, law.period))
    limits = law.effort_limits
    out[1] = np.minimum(np.maximum(tau, -limits), limits)  # effort limits
    return out


@dataclass(frozen=True, eq=False)
class ControllerLaw:
    """The constants of one controller's law (module docstring); `torque` evaluates it.

    kp, kd: joint gains (n = n1 + n2); p_G1Ocm_G1: the estimated centre of mass in grasp
    frame 1 (3, m); g_o_hat: the object weight estimate [-m^ g_vec; 0] (6, N, in
    W); arm_gravity_factor: g^ = factor g; effort_limits (n, N m); filtered:
    (3.40), else (3.38); projector: "dynamic", "euclidean" or "none" (which
    (J^T)# and whether N tau_j is added); filter_damping; feedforward: add the
    inertia feed-forward; period: the tick (s) of qddot_d's backward difference.
    Derived: dynamically_consistent (the filtered law with projector "dynamic")
    and null_space_term (projector other than "none"; it acts on an arm only
    if that arm has more than 6 joints).  nq_arms = (n1, n2): the joints of each
    arm (default (7, 7), two iiwa arms).  sigma_threshold, lambda_max: the damping of
    (J^T)# (module docstring; lambda_max = 0: undamped).  record: all of these as
    one read-only `controller_law_dtype(n1 + n2)` record, what `joint_torque` reads.
    """

    kp: np.ndarray
    kd: np.ndarray
    p_G1Ocm_G1: np.ndarray
    g_o_hat: np.ndarray
    arm_gravity_factor: float
    effort_limits: np.ndarray
    filtered: bool
    projector: str
    filter_damping: bool
    feedforward: bool
    period: float
    nq_arms: tuple = (7, 7)
    sigma_threshold: float = 0.05
    lambda_max: float = 0.1

    def __post_init__(self):
        if self.projector not in PROJECTORS:
            raise ValueError(f"projector must be one of {PROJECTORS}, got '{self.projector}'")
        n1, n2 = (int(k) for k in self.nq_arms)
        if n1 < 6 or n2 < 6:
            raise ValueError(f"nq_arms must be two joint counts of at least 6, got {self.nq_arms}")
        object.__setattr__(self, "nq_arms", (n1, n2))
        n = n1 + n2
        # The values are the configs' (ControllerConfig.validate, ObjectEstimate.checked); here their sizes.
        for name, size in (("kp", n), ("kd", n), ("p_G1Ocm_G1", 3), ("g_o_hat", 6), ("effort_limits", n)):
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != (size,):
                raise ValueError(f"{name} must be {size} numbers, got {getattr(self, name)}")
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        for name, kind in (("arm_gravity_factor", float), ("filtered", bool), ("filter_damping", bool),
                           ("feedforward", bool), ("period", float)):
            object.__setattr__(self, name, kind(getattr(self, name)))
        for name in ("sigma_threshold", "lambda_max"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "dynamically_consistent", self.filtered and self.projector == "dynamic")
        object.__setattr__(self, "null_space_term", self.projector != "none")
        # Writable like the controller's own bias: numba compiles one law per array flag (never written).
        object.__setattr__(self, "_zero", np.zeros(n))
        record = np.zeros((), dtype=controller_law_dtype(n))
        for name in record.dtype.names:
            record[name] = n1 if name == "n1" else getattr(self, name)
        record.flags.writeable = False
        object.__setattr__(self, "record", record)

    def torque(self, *, state, q_d, qdot_d, Jd_WG1, Jd_WG2, X_WG1, X_WG2, tau_g, M, h_int_command=None,
               C_qdot_d=None, qdot_d_previous=None, has_previous=False, tau_ff=None, lambda2_out=None, out=None):
        """[tau_commanded; tau limited] (2 x n, N m) at one tick.

        state = [q; v] (2n, rad, rad/s); q_d, qdot_d: desired (n each); Jd_WG1,
        Jd_WG2: the grasp frames' Jacobians as Drake returns them (6 x n, rows
        [w; v], in W); X_WG1, X_WG2: the grasp poses (3x4 [R | p], W); tau_g:
        Drake's gravity generalized force (g = -tau_g, docs/method.md section 7); M:
        the mass matrix (n x n; read only with the dynamic projector or the
        feed-forward from C_qdot_d).  h_int_command: x of (3.61) (6,
        `internal_force_command`), None without the force loop.  The
        feed-forward needs either C_qdot_d = C(q, qdot_d) qdot_d, qdot_d_previous
        (n) and has_previous (a previous tick exists), or tau_ff: the whole M(q)
        qddot_d + C(q, qdot_d) qdot_d, computed by the caller (the controller's
        one inverse dynamics; M is then not read for it).  lambda2_out: an
        optional array (2) that receives each arm's lambda_i^2 of (J^T)# (0 above
        sigma_threshold and in pd mode); out: an optional array (2 x n) that
        receives the result (a new one by default)."""
        if lambda2_out is None:
            lambda2_out = np.empty(2)
        if out is None:
            out = np.empty((2, self.kp.size))
        history = None  # [qdot_d_previous; valid]
        if tau_ff is not None:
            ff_bias = tau_ff
        elif C_qdot_d is not None:
            ff_bias = C_qdot_d
            history = np.r_[self._zero if qdot_d_previous is None else qdot_d_previous, float(bool(has_previous))]
        elif self.feedforward:
            raise ValueError("ControllerLaw.torque: the feed-forward needs tau_ff, or C_qdot_d, qdot_d_previous "
                             "and has_previous")
        else:
            ff_bias = self._zero
        # The layouts the controller system passes (Drake's Jacobians in F order, a C mass matrix): numba
        # compiles the law once per argument layout, so every caller passing these shares one law.
        Jd_WG1, Jd_WG2, M = np.asfortranarray(Jd_WG1), np.asfortranarray(Jd_WG2), np.ascontiguousarray(M)
        # Positional: through numba's dispatcher keyword arguments cost about a microsecond per call.
        return joint_torque(state, q_d, qdot_d, Jd_WG1, Jd_WG2, X_WG1, X_WG2, tau_g, M, h_int_command, ff_bias,
                            history, self.record, lambda2_out, out)
