"""Grasp algebra at a configuration and the rest-state conditions of the
joint controllers (docs/method.md sections 4-5).

`grasp_algebra(control_model, q, p_G1Ocm_G1)` gives every matrix of the
sections at one q (J, M, g, W, W#, V, V#, both (J^T)#, the projectors, a basis
of null(J)); `rest_conditions` evaluates the conditions (3.39), (3.43), (3.53),
(3.59), (3.63), (3.30) at a state: the measured side (W (J^T)# Kp q~, N Kp q~,
h_int = V# h, h_ext = W h) against the side the chapter predicts for the
controller's settings (mode, null-space projector, gravity estimates, force
loop).
"""

import copy
from dataclasses import dataclass, field

import numpy as np

from dualarm_drake.math.grasp import (
    grasp_matrix,
    grasp_matrix_pinv,
    internal_force_basis,
    internal_force_basis_dual,
    object_gravity_wrench,
)
from dualarm_drake.station.station import ObjectEstimate
from dualarm_drake.systems.controller import ControllerConfig

# ---------------------------------------------------------------------------
# Grasp algebra at a configuration


@dataclass
class GraspAlgebra:
    """Every matrix of docs/method.md sections 4-5 at one configuration q.

    J = blockdiag(J_WG1, J_WG2) (12 x n, n = n1 + n2), M, g of the arms (control
    model, no object), the grasp matrices about the (estimated) centre of mass
    p_o, the Euclidean and dynamically consistent (J^T)# and their projectors
    N = I - J^T (J^T)#, and Z, an orthonormal basis of null(J) (n x (n - 12):
    14x2 for two iiwa arms, 13x1 for a 7- and a 6-joint arm, none for two
    6-joint arms; the self-motions that move neither grasp frame)."""

    q: np.ndarray
    J: np.ndarray
    M: np.ndarray
    g: np.ndarray
    p_W1: np.ndarray
    p_W2: np.ndarray
    p_Wo: np.ndarray
    W: np.ndarray
    W_pinv: np.ndarray
    V: np.ndarray
    V_dual: np.ndarray
    JtT_E: np.ndarray  # (J J^T)^-1 J
    JtT_M: np.ndarray  # (J M^-1 J^T)^-1 J M^-1
    Z: np.ndarray

    @property
    def N_E(self) -> np.ndarray:
        return np.eye(self.q.size) - self.J.T @ self.JtT_E

    @property
    def N_M(self) -> np.ndarray:
        return np.eye(self.q.size) - self.J.T @ self.JtT_M

    def JtT(self, config: ControllerConfig) -> np.ndarray:
        """The (J^T)# the controller uses: dynamically consistent for the
        filtered law with null_space_projector "dynamic", Euclidean otherwise."""
        return self.JtT_M if _uses_dynamic(config) else self.JtT_E

    def N(self, config: ControllerConfig) -> np.ndarray:
        return np.eye(self.q.size) - self.J.T @ self.JtT(config)

    def h_int(self, h) -> np.ndarray:
        """h_int = V# h (3.60)."""
        return self.V_dual @ np.asarray(h, dtype=float)

    def h_ext(self, h) -> np.ndarray:
        """h_ext = W h (3.31), about p_o."""
        return self.W @ np.asarray(h, dtype=float)


def _uses_dynamic(config: ControllerConfig) -> bool:
    return config.mode == "filtered" and config.null_space_projector == "dynamic"


def grasp_algebra(control_model, q, p_G1Ocm_G1) -> GraspAlgebra:
    """GraspAlgebra at q (n1 + n2); p_o = p_1 + R_1 p_G1Ocm_G1 as the controller estimates it."""
    q = control_model.check_vector("q", q)
    p_G1Ocm_G1 = np.asarray(p_G1Ocm_G1, dtype=float)
    if p_G1Ocm_G1.shape != (3,):
        raise ValueError(f"p_G1Ocm_G1 must be 3 numbers, got shape {p_G1Ocm_G1.shape}")
    context = control_model.CreateDefaultContext()
    control_model.plant.SetPositions(context, q)
    kin = control_model.calc(context, with_dynamics=True)
    J, M = kin.J, kin.M
    p1, p2 = kin.X_WG1.translation(), kin.X_WG2.translation()
    p_o = p1 + kin.X_WG1.rotation().matrix() @ p_G1Ocm_G1
    JtT_E = np.linalg.solve(J @ J.T, J)
    Minv_Jt = np.linalg.solve(M, J.T)
    JtT_M = np.linalg.solve(J @ Minv_Jt, Minv_Jt.T)
    Z = np.linalg.svd(J)[2][12:].T
    return GraspAlgebra(
        q=q.copy(), J=J, M=M, g=kin.g, p_W1=p1, p_W2=p2, p_Wo=p_o,
        W=grasp_matrix(p1, p2, p_o), W_pinv=grasp_matrix_pinv(p1, p2, p_o),
        V=internal_force_basis(p1, p2), V_dual=internal_force_basis_dual(p1, p2, p_o),
        JtT_E=JtT_E, JtT_M=JtT_M, Z=Z,
    )


# ---------------------------------------------------------------------------
# Rest-state conditions


@dataclass
class Condition:
    """One rest-state condition: the measured side against the predicted side."""

    equation: str
    name: str
    measured: np.ndarray
    predicted: np.ndarray
    scale: float  # a magnitude the residual is small against (for the relative figure)

    @property
    def residual(self) -> np.ndarray:
        return self.measured - self.predicted

    @property
    def max_abs(self) -> float:
        return float(np.abs(self.residual).max())

    @property
    def relative(self) -> float:
        return self.max_abs / self.scale if self.scale > 0 else float("inf")


@dataclass
class RestReport:
    """The rest-state conditions at one state (see `rest_conditions`)."""

    speed: float  # max |qdot| (rad/s): the state is a rest state when this is ~0
    kp_q_tilde: np.ndarray
    algebra: GraspAlgebra
    conditions: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def get(self, name) -> Condition:
        for c in self.conditions:
            if c.name == name:
                return c
        raise KeyError(f"no rest condition named '{name}'; have {[c.name for c in self.conditions]}")

    def table(self) -> str:
        lines = [f"  max |qdot| = {self.speed:.3g} rad/s;  max |Kp q~| = {np.abs(self.kp_q_tilde).max():.4g} N m"]
        for c in self.conditions:
            lines.append(f"  {c.equation:8s} {c.name:28s} max|measured - predicted| = {c.max_abs:.3g}"
                         f"  (relative to {c.scale:.3g}: {c.relative:.2g})")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def rest_conditions(control_model, config: ControllerConfig, object_estimate: ObjectEstimate, x, h, q_d,
                    object_mass, w_ext=None, p_Wo_true=None) -> RestReport:
    """The rest-state conditions of docs/method.md section 5 at the state x = [q; v]
    with the measured hand wrenches h (12) and the constant set point q_d.

    object_mass: the true mass (the station's), for g_o; w_ext: a constant
    external wrench [f; mu] on the object about its centre of mass (world),
    if any; p_Wo_true: the true centre of mass if it differs from the
    estimate (g_o is then moved to the estimated p_o).

    At rest (qdot = 0, qddot = 0) the arms satisfy tau - g = J^T h and the
    object W h = g_o - w_ext.  With the controller's (J^T)# (and N = I - J^T (J^T)#):

      filtered:  W (J^T)# Kp q~ = g_o - g^_o + W (J^T)# (g - g^) - w_ext     (3.43), (3.53), (3.59)
                 N Kp q~        = N (g - g^)             (null-space term; none for null_space_projector "none")
                 b              = V# (J^T)# (g^ - g)                          (3.43): 0, (3.59)
      pd:        the same two with (J^T)# Euclidean, and
                 b              = V# (J^T)# (Kp q~ + g^ - g)                 (3.39)
      h_int = V# h = b without the force loop; with it (3.61)-(3.63)
                 h_int = h_int,d + b / (1 + K_F)  (K_I = 0),   h_int = h_int,d  (K_I > 0)
      h_ext = W h = g_o - w_ext                                              (3.30)
    """
    n = control_model.nq
    config = copy.deepcopy(config).validate(n)
    x = np.asarray(x, dtype=float)
    if x.shape != (2 * n,):
        raise ValueError(f"x must be the {2 * n} plant states [q; v], got shape {x.shape}")
    h = np.asarray(h, dtype=float)
    if h.shape != (12,):
        raise ValueError(f"h must be the 12 measured hand wrenches, got shape {h.shape}")
    q_d = np.asarray(q_d, dtype=float)
    if q_d.shape != (n,):
        raise ValueError(f"q_d must have {n} entries, got shape {q_d.shape}")
    q, v = x[:n], x[n:]
    A = grasp_algebra(control_model, q, object_estimate.p_G1Ocm_G1)
    JtT, N = A.JtT(config), A.N(config)
    kp_q = np.asarray(config.kp) * (q_d - q)
    g_vec = np.asarray(control_model.plant.gravity_field().gravity_vector(), dtype=float)
    g_o = object_gravity_wrench(object_mass, g_vec)  # (3.30)
    if p_Wo_true is not None:
        g_o[3:] = np.cross(np.asarray(p_Wo_true, dtype=float) - A.p_Wo, g_o[:3])
    g_o_hat = object_gravity_wrench(config.object_mass_factor * object_estimate.mass, g_vec)
    w = np.zeros(6) if w_ext is None else np.asarray(w_ext, dtype=float)
    dg = (1.0 - config.arm_gravity_factor) * A.g  # g - g^
    exact = config.object_mass_factor * object_estimate.mass == object_mass and config.arm_gravity_factor == 1.0
    report = RestReport(speed=float(np.abs(v).max()), kp_q_tilde=kp_q, algebra=A)
    scale_kp = float(np.abs(kp_q).max()) or 1.0

    if config.arm_gravity_factor != 1.0:
        eq_w = "(3.59)"
    elif config.object_mass_factor * object_estimate.mass != object_mass:
        eq_w = "(3.53)"
    else:
        eq_w = "(3.43)" if config.mode == "filtered" else "(3.39)"
    report.conditions.append(Condition(
        eq_w, "W (J^T)# Kp q~", A.W @ JtT @ kp_q, g_o - g_o_hat + A.W @ JtT @ dg - w,
        max(scale_kp, float(np.abs(g_o).max()))))
    if config.mode == "pd" or config.null_space_projector != "none":
        report.conditions.append(Condition(
            "(3.59)" if config.arm_gravity_factor != 1.0 else "(3.43)", "N Kp q~", N @ kp_q, N @ dg, scale_kp))
    else:
        report.notes.append("null_space_projector 'none': no condition on N Kp q~ (the rest set is a continuum)")
    if config.mode == "pd":
        b = A.V_dual @ JtT @ (kp_q - dg)  # (3.39)
        eq_h = "(3.39)"
    else:
        b = -A.V_dual @ JtT @ dg  # (3.59); 0 with exact gravity (3.43)
        eq_h = "(3.59)" if config.arm_gravity_factor != 1.0 else "(3.43)"
    loop = config.force_loop
    if loop is not None:
        eq_h = "(3.63)"
        h_int_d = np.asarray(loop.h_int_d, dtype=float)
        predicted = h_int_d.copy() if loop.integral_gain > 0 else h_int_d + b / (1.0 + loop.k_f)
    else:
        predicted = b
    h_int = A.V_dual @ h
    report.conditions.append(Condition(eq_h, "h_int = V# h", h_int, predicted,
                                       max(float(np.abs(predicted).max()), float(np.abs(h).max()))))
    report.conditions.append(Condition("(3.30)", "h_ext = W h", A.W @ h, g_o - w, float(np.abs(g_o).max())))
    if not exact:
        report.notes.append(f"estimates: object_mass_factor {config.object_mass_factor}, "
                            f"arm_gravity_factor {config.arm_gravity_factor}")
    return report
