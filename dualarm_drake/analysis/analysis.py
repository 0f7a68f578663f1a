"""Lyapunov tooling for the joint controllers, usable on any scenario
(method.md sections 5 and 6).

What it evaluates, on logs or at a state of the real station (discrete SAP
plant, wrist wrench sensor):

* V of (3.44) and V_o of (3.56) along a log, and the power balance
  dV/dt = -qdot^T Kd qdot of (3.48) (`lyapunov_series`, which reuses
  `dualarm_drake.systems.lyapunov`);
* the rest-state conditions (3.39), (3.43), (3.53), (3.59), (3.63) at a state
  (`rest_conditions`): the measured side (W (J^T)# Kp q~, N Kp q~, h_int = V# h,
  h_ext = W h) against the side the chapter predicts for the controller's
  settings (mode, null-space projector, gravity estimates, force loop);
* the linearisation of the closed loop about a rest state and its Lyapunov
  certificate (`linearize_step_map`, `lyapunov_certificate`).

Linearisation.  Drake's `Linearize` needs every LeafSystem of the loop to
support AutoDiffXd and the plant built with use_sampled_output_ports=False; the
station's wrist wrench sensor and the controller are double-only, and with
non-sampled ports the force loop would be an algebraic loop (the reaction
forces depend on the actuation).  So the loop is linearised as what it is, a
discrete-time system with period T (the plant's time step): the Jacobian of its
one-step map y[k+1] = F(y[k]) by central finite differences, each evaluation a
Drake Simulator advanced by one period from a perturbed copy of the rest
context.  y collects all the state that carries over a step:

  "plant"       x = [q; v] (28), the plant's discrete state;
  "controller"  the controller's discrete state (the force loop's h_f (6), its
                integral z (6) when K_I > 0, the feed-forward's previous qdot_d
                (14)); the force loop's "primed" flag (constant 1 after the first
                tick) and z with K_I = 0 (it feeds nothing back) are left out;
  "measurement" h (12), the wrist reading the controller will see: with sampled
                output ports it is part of the plant's (abstract) state, the
                sample taken during the previous step.  It is perturbed through
                an offset added between the station's "h" and the controller.

The same one-step map, eigenvalue for eigenvalue, is what the Simulator runs;
`pydrake.math.RealDiscreteLyapunovEquation` then certifies local asymptotic
stability when the spectral radius is below 1 (P = P^T > 0 with
A^T P A - P + Q = 0, Q > 0).

`RegulationLoop` is the diagram of the chapter's stability results: station +
KinetostaticFilterController + constant q_d (qdot_d = 0), optionally a
constant wrench on the object, with loggers.  A scenario's CLIK does not read
the plant's state, so the scenario's closed loop is block-triangular: its
plant/controller block is this loop with q_d frozen at the CLIK's last value,
and the CLIK block (eigenvalues 1 - k T along the task, the null-space
criterion's along the self-motions) does not change its eigenvalues.
`analyze_scenario` / `analyze_main` use that.
"""

import copy
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RealDiscreteLyapunovEquation
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, VectorLogSink

from dualarm_drake.math.grasp import grasp_matrix, grasp_matrix_pinv, internal_force_basis, internal_force_basis_dual
from dualarm_drake.station.station import (
    MakeDualArmStation,
    ObjectEstimate,
    StationConfig,
    object_estimate_from_station,
)
from dualarm_drake.systems.controller import ControllerConfig, KinetostaticFilterController
from dualarm_drake.systems.lyapunov import PowerBalance, lyapunov_from_log, power_balance

# ---------------------------------------------------------------------------
# Grasp algebra at a configuration


@dataclass
class GraspAlgebra:
    """Every matrix of method.md sections 4-5 at one configuration q.

    J = blockdiag(J_WG1, J_WG2) (12x14), M, g of the arms (control model, no
    object), the grasp matrices about the (estimated) centre of mass p_o, the
    Euclidean and dynamically consistent (J^T)# and their projectors
    N = I - J^T (J^T)#, and Z, an orthonormal basis of null(J) (14x2, the
    self-motions that move neither grasp frame)."""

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
        return np.eye(14) - self.J.T @ self.JtT_E

    @property
    def N_M(self) -> np.ndarray:
        return np.eye(14) - self.J.T @ self.JtT_M

    def JtT(self, config: ControllerConfig) -> np.ndarray:
        """The (J^T)# the controller uses: dynamically consistent for the
        filtered law with null_space_projector "dynamic", Euclidean otherwise."""
        return self.JtT_M if _uses_dynamic(config) else self.JtT_E

    def N(self, config: ControllerConfig) -> np.ndarray:
        return np.eye(14) - self.J.T @ self.JtT(config)

    def h_int(self, h) -> np.ndarray:
        """h_int = V# h (3.60)."""
        return self.V_dual @ np.asarray(h, dtype=float)

    def h_ext(self, h) -> np.ndarray:
        """h_ext = W h (3.31), about p_o."""
        return self.W @ np.asarray(h, dtype=float)


def _uses_dynamic(config: ControllerConfig) -> bool:
    return config.mode == "filtered" and config.null_space_projector == "dynamic"


def grasp_algebra(control_model, q, p_G1Ocm_G1) -> GraspAlgebra:
    """GraspAlgebra at q (14); p_o = p_1 + R_1 p_G1Ocm_G1 as the controller estimates it."""
    q = np.asarray(q, dtype=float)
    if q.shape != (14,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q must be 14 finite joint angles, got shape {q.shape}")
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
    """The rest-state conditions of method.md section 5 at the state x = [q; v]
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
    config = copy.deepcopy(config).validate()
    x = np.asarray(x, dtype=float)
    if x.shape != (28,):
        raise ValueError(f"x must be the 28 plant states [q; v], got shape {x.shape}")
    h = np.asarray(h, dtype=float)
    if h.shape != (12,):
        raise ValueError(f"h must be the 12 measured hand wrenches, got shape {h.shape}")
    q_d = np.asarray(q_d, dtype=float)
    if q_d.shape != (14,):
        raise ValueError(f"q_d must have 14 entries, got shape {q_d.shape}")
    q, v = x[:14], x[14:]
    A = grasp_algebra(control_model, q, object_estimate.p_G1Ocm_G1)
    JtT, N = A.JtT(config), A.N(config)
    kp_q = np.asarray(config.kp) * (q_d - q)
    g_vec = np.asarray(control_model.plant.gravity_field().gravity_vector(), dtype=float)
    g_o = np.r_[-object_mass * g_vec, np.zeros(3)]  # (3.30): up for a resting object
    if p_Wo_true is not None:
        g_o[3:] = np.cross(np.asarray(p_Wo_true, dtype=float) - A.p_Wo, g_o[:3])
    g_o_hat = np.r_[-config.object_mass_factor * object_estimate.mass * g_vec, np.zeros(3)]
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
    h_int_d = np.asarray(config.h_int_d, dtype=float)
    if config.force_loop:
        eq_h = "(3.63)"
        predicted = h_int_d.copy() if config.integral_gain > 0 else h_int_d + b / (1.0 + config.k_f)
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


# ---------------------------------------------------------------------------
# V and V_o along a log


@dataclass
class LyapunovSeries:
    t: np.ndarray
    V: np.ndarray  # (3.44)
    dissipation: np.ndarray  # qdot^T Kd qdot
    V_o: np.ndarray  # (3.56)
    balance_V: PowerBalance  # dV/dt against -qdot^T Kd qdot (3.48)
    balance_V_o: PowerBalance


def lyapunov_series(station_plant, config: ControllerConfig, object_estimate: ObjectEstimate, t, x, q_d
                    ) -> LyapunovSeries:
    """V (3.44), V_o (3.56) and their power balances (3.48) along a log
    (t (N,), x (N, 28), q_d (14,) or (N, 14)), through
    `dualarm_drake.systems.lyapunov.lyapunov_from_log` and `power_balance`."""
    log = lyapunov_from_log(station_plant, config.kp, config.kd, x, q_d, object_estimate,
                            config.object_mass_factor, config.arm_gravity_factor)
    t = np.asarray(t, dtype=float)
    return LyapunovSeries(t, log.V, log.dissipation, log.V_o, power_balance(t, log.V, log.dissipation),
                          power_balance(t, log.V_o, log.dissipation))


# ---------------------------------------------------------------------------
# The regulation loop: station + controller + constant set point


class RegulationLoop:
    """Station + KinetostaticFilterController + constant q_d (qdot_d = 0) in a
    Simulator, the setting of the chapter's equilibrium and stability results.

    The controller's "h" is the station's "h" plus a constant offset (zero in a
    run; the linearisation perturbs the wrist reading through it).  A constant
    wrench can be applied to the object (`apply_object_wrench`).  Logged at
    `log_period` (default: every step): t, x (28), h (12), tau_commanded (14),
    saturated (14).  config.period is set to the station's time step.
    """

    def __init__(self, config: ControllerConfig, q_d=None, station_config: StationConfig | None = None,
                 object_estimate: ObjectEstimate | None = None, log_period: float | None = None):
        self.parts = MakeDualArmStation(station_config or StationConfig())
        self.time_step = self.parts.config.time_step
        self.config = dataclasses.replace(copy.deepcopy(config), period=self.time_step).validate()
        self.estimate = object_estimate or object_estimate_from_station(self.parts)
        self.q_d0 = self.parts.q0.copy() if q_d is None else _vec14("q_d", q_d)
        builder = DiagramBuilder()
        self.station = builder.AddSystem(self.parts.diagram)
        self.controller = builder.AddSystem(
            KinetostaticFilterController(self.parts.control_model, self.config, self.estimate))
        self.controller.set_name("controller")
        self.q_d_source = builder.AddSystem(ConstantVectorSource(self.q_d0))
        self.q_d_source.set_name("q_d")
        qdot_d = builder.AddSystem(ConstantVectorSource(np.zeros(14)))
        qdot_d.set_name("qdot_d")
        self.h_offset = builder.AddSystem(ConstantVectorSource(np.zeros(12)))
        self.h_offset.set_name("h_offset")
        adder = builder.AddSystem(Adder(2, 12))
        adder.set_name("h_reading")
        builder.Connect(self.station.GetOutputPort("state"), self.controller.GetInputPort("state"))
        builder.Connect(self.station.GetOutputPort("h"), adder.get_input_port(0))
        builder.Connect(self.h_offset.get_output_port(), adder.get_input_port(1))
        builder.Connect(adder.get_output_port(), self.controller.GetInputPort("h"))
        builder.Connect(self.q_d_source.get_output_port(), self.controller.GetInputPort("q_d"))
        builder.Connect(qdot_d.get_output_port(), self.controller.GetInputPort("qdot_d"))
        builder.Connect(self.controller.GetOutputPort("actuation"), self.station.GetInputPort("actuation"))
        self.log_period = self.time_step if log_period is None else float(log_period)
        self._sinks = {}
        for name, port in (("x", self.station.GetOutputPort("state")), ("h", self.station.GetOutputPort("h")),
                           ("tau_commanded", self.controller.GetOutputPort("tau_commanded")),
                           ("saturated", self.controller.GetOutputPort("saturated"))):
            sink = builder.AddSystem(VectorLogSink(port.size(), self.log_period))
            sink.set_name(f"log_{name}")
            builder.Connect(port, sink.get_input_port())
            self._sinks[name] = sink
        self.diagram = builder.Build()
        self.diagram.set_name("regulation_loop")
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.plant = self.parts.plant
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        self.wall_time = 0.0

    # -- setup ------------------------------------------------------------
    def set_state(self, q=None, v=None):
        """Sets the plant's state (default q0, v = 0); call before the first advance."""
        self.plant.SetPositions(self.plant_context, self.parts.q0 if q is None else _vec14("q", q))
        self.plant.SetVelocities(self.plant_context, np.zeros(14) if v is None else _vec14("v", v))

    def set_q_d(self, q_d):
        """Changes the constant set point (from the current time on)."""
        ctx = self.q_d_source.GetMyMutableContextFromRoot(self.context)
        self.q_d_source.get_mutable_source_value(ctx).SetFromVector(_vec14("q_d", q_d))

    @property
    def q_d(self) -> np.ndarray:
        ctx = self.q_d_source.GetMyContextFromRoot(self.context)
        return self.q_d_source.get_source_value(ctx).CopyToVector()

    def apply_object_wrench(self, w_ext):
        """A constant wrench w_ext = [f; mu] (world) on the object, at its centre of mass."""
        w_ext = np.asarray(w_ext, dtype=float)
        if w_ext.shape != (6,) or not np.all(np.isfinite(w_ext)):
            raise ValueError(f"w_ext must be 6 finite numbers [f; mu], got {w_ext}")
        force = ExternallyAppliedSpatialForce()
        force.body_index = self.parts.object_body.index()
        force.p_BoBq_B = np.asarray(self.parts.config.object.p_OoOcm_O, dtype=float)
        force.F_Bq_W = SpatialForce(tau=w_ext[3:], f=w_ext[:3])
        self.plant.get_applied_spatial_force_input_port().FixValue(
            self.plant_context, AbstractValue.Make([force]))

    # -- running ----------------------------------------------------------
    def advance_to(self, t):
        start = time.perf_counter()
        self.simulator.AdvanceTo(t)
        self.wall_time += time.perf_counter() - start
        x = self.plant.GetPositionsAndVelocities(self.plant_context)
        if not np.all(np.isfinite(x)):
            raise RuntimeError(f"regulation loop diverged before t = {self.context.get_time():.4f} s")

    def logs(self) -> dict:
        """The logs so far (t, x, h, tau_commanded, saturated; measured_from: the
        first time h is a measurement, one step in: sampled ports read zero before)."""
        out = {}
        for name, sink in self._sinks.items():
            log = sink.FindLog(self.context)
            out["t"] = log.sample_times().copy()
            out[name] = log.data().T.copy()
        out["measured_from"] = self.time_step
        return out

    def state(self) -> np.ndarray:
        return self.plant.GetPositionsAndVelocities(self.plant_context).copy()

    def measured_h(self) -> np.ndarray:
        """The station's current "h" (the sample of the last step)."""
        return self.station.GetOutputPort("h").Eval(self.station.GetMyContextFromRoot(self.context)).copy()

    def rest_conditions(self, w_ext=None) -> RestReport:
        """`rest_conditions` at the current state and wrist reading."""
        return rest_conditions(self.parts.control_model, self.config, self.estimate, self.state(),
                               self.measured_h(), self.q_d, self.parts.config.object.mass, w_ext)

    def lyapunov(self, logs=None) -> LyapunovSeries:
        """V, V_o and the power balances along the logs (q_d as it is now)."""
        logs = logs or self.logs()
        return lyapunov_series(self.plant, self.config, self.estimate, logs["t"], logs["x"], self.q_d)

    def h_int_log(self, logs=None, every=1) -> tuple:
        """(t, h_int) of the measured samples, h_int = V# h at each logged q."""
        logs = logs or self.logs()
        keep = np.flatnonzero(logs["t"] >= logs["measured_from"] - 1e-12)[::every]
        model = self.parts.control_model
        context = model.CreateDefaultContext()
        out = np.empty((len(keep), 6))
        for i, k in enumerate(keep):
            model.plant.SetPositions(context, logs["x"][k, :14])
            kin = model.calc(context, with_dynamics=False)
            p1, p2 = kin.X_WG1.translation(), kin.X_WG2.translation()
            out[i] = internal_force_basis_dual(p1, p2, p1) @ logs["h"][k]  # V# does not depend on p_o
        return logs["t"][keep], out

    # -- linearisation ----------------------------------------------------
    def linearize(self, **kwargs) -> "Linearization":
        """`linearize_step_map` about the current state."""
        return linearize_step_map(self, **kwargs)


def _vec14(name, value):
    a = np.asarray(value, dtype=float)
    if a.shape != (14,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 14 finite numbers, got shape {a.shape}")
    return a.copy()


# ---------------------------------------------------------------------------
# Finite-difference linearisation of the one-step map


@dataclass
class Linearization:
    """y[k+1] - y* = A (y[k] - y*) about the state y* (see the module docstring)."""

    A: np.ndarray
    y0: np.ndarray
    blocks: list  # (name, slice)
    eigenvalues: np.ndarray  # sorted by decreasing modulus
    spectral_radius: float
    fixed_point_residual: float  # max |F(y*) - y*| over the plant block (0 at an exact rest state)
    step_check: float  # max |F(y*) - the loop's own Simulator advanced one period from y*|
    steps_per_evaluation: float  # from A: dq+/dv = T dv+/dv for one step of the plant (q+ = q + T v+)
    fd_consistency: float | None  # max |A(eps) - A(10 eps)| / max |A|
    method: str = "central finite differences of the one-step map (Simulator advanced one period)"
    wall_time: float = 0.0

    def block(self, name) -> slice:
        for n, s in self.blocks:
            if n == name:
                return s
        raise KeyError(f"no block '{name}' in {[n for n, _ in self.blocks]}")

    def eigenvalues_near(self, z, count) -> np.ndarray:
        ev = self.eigenvalues
        return ev[np.argsort(np.abs(ev - z))[:count]]

    def count_near(self, z, tol) -> int:
        return int(np.count_nonzero(np.abs(self.eigenvalues - z) < tol))


_EPS = {"q": 1e-6, "v": 1e-5, "h_f": 1e-3, "z": 1e-5, "qdot_prev": 1e-5, "measurement": 1e-3}


class _StepMap:
    """y -> F(y): one period of the loop's Simulator from a perturbed copy of a context."""

    def __init__(self, loop: RegulationLoop):
        self.loop = loop
        ctrl = loop.controller
        self.saved = loop.context.Clone()
        self.t0 = self.saved.get_time()
        dt = loop.time_step
        if abs(self.t0 / dt - round(self.t0 / dt)) > 1e-6:
            raise ValueError(f"linearize: the loop's time {self.t0} is not on its step grid ({dt} s)")
        self.simulator = Simulator(loop.diagram)
        self.context = self.simulator.get_mutable_context()
        cfg = loop.config
        # Controller discrete state groups: which entries carry over (see the module docstring).
        self.ctrl_groups = []  # (group index, entry indices, eps, name)
        sub = ctrl.GetMyContextFromRoot(self.saved)
        for i in range(sub.num_discrete_state_groups()):
            size = sub.get_discrete_state(i).size()
            if size == 13:  # the force loop: [h_f (6); z (6); primed]
                self.ctrl_groups.append((i, np.arange(6), _EPS["h_f"], "h_f"))
                if cfg.integral_gain > 0:
                    self.ctrl_groups.append((i, np.arange(6, 12), _EPS["z"], "z"))
            elif size == 15:  # inertia feed-forward: [qdot_d prev (14); valid]
                self.ctrl_groups.append((i, np.arange(14), _EPS["qdot_prev"], "qdot_prev"))
            else:
                raise ValueError(f"linearize: unknown controller state group {i} of size {size}")
        blocks, eps, n = [], [], 0
        for name, size, e in (("plant", 28, np.r_[np.full(14, _EPS["q"]), np.full(14, _EPS["v"])]),):
            blocks.append((name, slice(n, n + size)))
            eps.append(e)
            n += size
        for _, idx, e, name in self.ctrl_groups:
            blocks.append((f"controller:{name}", slice(n, n + len(idx))))
            eps.append(np.full(len(idx), e))
            n += len(idx)
        blocks.append(("measurement", slice(n, n + 12)))
        eps.append(np.full(12, _EPS["measurement"]))
        n += 12
        self.blocks, self.eps, self.n = blocks, np.concatenate(eps), n
        self.y0 = self.read(self.saved)

    def read(self, context) -> np.ndarray:
        loop = self.loop
        y = [loop.plant.GetPositionsAndVelocities(loop.plant.GetMyContextFromRoot(context))]
        sub = loop.controller.GetMyContextFromRoot(context)
        for i, idx, _, _ in self.ctrl_groups:
            y.append(sub.get_discrete_state(i).get_value()[idx])
        y.append(loop.station.GetOutputPort("h").Eval(loop.station.GetMyContextFromRoot(context)))
        return np.concatenate(y)

    def __call__(self, y) -> np.ndarray:
        loop, ctx = self.loop, self.context
        ctx.SetTimeStateAndParametersFrom(self.saved)
        loop.plant.SetPositionsAndVelocities(loop.plant.GetMyMutableContextFromRoot(ctx), y[:28])
        sub = loop.controller.GetMyMutableContextFromRoot(ctx)
        k = 28
        for i, idx, _, _ in self.ctrl_groups:
            value = sub.get_discrete_state(i).get_value().copy()
            value[idx] = y[k:k + len(idx)]
            sub.SetDiscreteState(i, value)
            k += len(idx)
        offset_ctx = loop.h_offset.GetMyMutableContextFromRoot(ctx)
        loop.h_offset.get_mutable_source_value(offset_ctx).SetFromVector(y[k:k + 12] - self.y0[k:k + 12])
        self.simulator.Initialize()
        self.simulator.AdvanceTo(self.t0 + loop.time_step)
        loop.h_offset.get_mutable_source_value(offset_ctx).SetFromVector(np.zeros(12))
        return self.read(ctx)

    def jacobian(self, eps) -> np.ndarray:
        A = np.empty((self.n, self.n))
        for i in range(self.n):
            d = np.zeros(self.n)
            d[i] = eps[i]
            A[:, i] = (self(self.y0 + d) - self(self.y0 - d)) / (2.0 * eps[i])
        return A


def linearize_step_map(loop: RegulationLoop, check_consistency: bool = False, eps_scale: float = 1.0
                       ) -> Linearization:
    """Linearises the loop's one-step map about its current context (which
    should be a rest state on the step grid).  All the state that carries over a
    step is included (module docstring); with `check_consistency` the Jacobian
    is recomputed with 10x the perturbations and their relative difference
    reported (the step map is smooth where it is small)."""
    start = time.perf_counter()
    F = _StepMap(loop)
    f0 = F(F.y0)
    # The same step, taken by the loop's own simulator from a copy: F is exactly one Simulator step.
    reference = Simulator(loop.diagram, F.saved.Clone())
    reference.AdvanceTo(F.t0 + loop.time_step)
    step_check = float(np.abs(F.read(reference.get_context()) - f0).max())
    eps = F.eps * eps_scale
    A = F.jacobian(eps)
    consistency = None
    if check_consistency:
        A10 = F.jacobian(10.0 * eps)
        consistency = float(np.abs(A - A10).max() / np.abs(A).max())
    ev = np.linalg.eigvals(A)
    ev = ev[np.argsort(-np.abs(ev))]
    dq_dv, dv_dv = A[:14, 14:28], A[14:28, 14:28]
    steps = float(np.sum(dq_dv * dv_dv) / (loop.time_step * np.sum(dv_dv * dv_dv)))
    return Linearization(
        A=A, y0=F.y0, blocks=F.blocks, eigenvalues=ev, spectral_radius=float(np.abs(ev).max()),
        fixed_point_residual=float(np.abs(f0[:28] - F.y0[:28]).max()), step_check=step_check,
        steps_per_evaluation=steps, fd_consistency=consistency, wall_time=time.perf_counter() - start,
    )


# ---------------------------------------------------------------------------
# Lyapunov certificate


@dataclass
class LyapunovCertificate:
    """P = P^T > 0 with A^T P A - P + Q = 0 (RealDiscreteLyapunovEquation),
    solved in balanced coordinates y = D y~ (see `lyapunov_certificate`)."""

    certified: bool
    spectral_radius: float
    P: np.ndarray | None  # in the original coordinates: V(y) = y^T P y
    P_min_eig: float  # of P~ (balanced coordinates)
    P_max_eig: float
    residual: float  # max |A~^T P~ A~ - P~ + I| (balanced coordinates)
    reason: str
    D: np.ndarray | None = None  # the diagonal balancing scales


def balance(A, iterations: int = 200) -> np.ndarray:
    """Diagonal scales d (powers of 2) such that D^-1 A D, D = diag(d), has
    comparable row and column norms (Osborne's balancing).  The loop's state
    mixes radians, rad/s and newtons, and the stiff weld constraint makes some
    entries of A 1e8 times others; balancing keeps the Lyapunov solve accurate."""
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    d = np.ones(n)
    off = ~np.eye(n, dtype=bool)
    for _ in range(iterations):
        B = np.abs(A * d[None, :] / d[:, None]) * off
        c, r = B.sum(axis=0), B.sum(axis=1)
        ok = (c > 0) & (r > 0)
        f = np.ones(n)
        f[ok] = 2.0 ** np.round(0.5 * np.log2(r[ok] / c[ok]))
        if np.all(f == 1.0):
            break
        d *= f
    return d


def lyapunov_certificate(A, balanced: bool = True) -> LyapunovCertificate:
    """Certifies local asymptotic stability of y[k+1] = A y[k]: spectral radius
    < 1 and a positive definite solution of the discrete Lyapunov equation.

    The equation is solved for A~ = D^-1 A D (D from `balance`, identity if not
    `balanced`) with Q~ = I; then P = D^-1 P~ D^-1 solves A^T P A - P + D^-2 = 0,
    so P > 0 (iff P~ > 0) certifies the original system (Q = D^-2 > 0).  Where A
    has eigenvalues on the unit circle no certificate exists; the reason says so."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be square, got shape {A.shape}")
    n = A.shape[0]
    rho = float(np.abs(np.linalg.eigvals(A)).max())
    if rho >= 1.0 - 1e-9:
        return LyapunovCertificate(False, rho, None, float("nan"), float("nan"), float("nan"),
                                   f"spectral radius {rho:.9f} >= 1: no quadratic Lyapunov function exists")
    d = balance(A) if balanced else np.ones(n)
    A_b = A * d[None, :] / d[:, None]
    try:
        P_b = RealDiscreteLyapunovEquation(np.asfortranarray(A_b), np.asfortranarray(np.eye(n)))
    except RuntimeError as e:
        return LyapunovCertificate(False, rho, None, float("nan"), float("nan"), float("nan"), str(e), d)
    P_b = 0.5 * (P_b + P_b.T)
    eig = np.linalg.eigvalsh(P_b)
    residual = float(np.abs(A_b.T @ P_b @ A_b - P_b + np.eye(n)).max())
    ok = bool(eig[0] > 0 and residual < 1e-8 * max(1.0, eig[-1]))
    reason = ("spectral radius < 1 and P > 0" if ok else
              f"P min eigenvalue {eig[0]:.3g}, equation residual {residual:.3g}")
    P = P_b / d[:, None] / d[None, :]
    return LyapunovCertificate(ok, rho, P, float(eig[0]), float(eig[-1]), residual, reason, d)


# ---------------------------------------------------------------------------
# A scenario


@dataclass
class ScenarioAnalysis:
    name: str
    metrics: dict
    hold_from: float  # start of the segment where the reference holds still (s)
    lyapunov: LyapunovSeries  # on the hold segment
    supply_max: float  # max |qdot^T Kd qdot_d + q~^T Kp qdot_d| on the hold segment (0 for a constant q_d)
    balance_with_supply: float  # max |dV/dt + qdot^T Kd qdot - supply| on the hold segment (W)
    saturated_in_hold: int
    rest: RestReport  # at the end of the regulation loop's settle
    linearization: Linearization
    certificate: LyapunovCertificate
    unit_circle_eigenvalues: int
    files: list = field(default_factory=list)

    def table(self) -> str:
        bV, bVo = self.lyapunov.balance_V, self.lyapunov.balance_V_o
        lin, cert = self.linearization, self.certificate
        rows = [
            ("V (3.44) at hold start / end [J]", f"{self.lyapunov.V[0]:.5g} / {self.lyapunov.V[-1]:.5g}"),
            ("V max increase (relative to its drop)", f"{bV.max_increase_relative:.3g}"),
            ("V_o (3.56) max increase (relative)", f"{bVo.max_increase_relative:.3g}"),
            ("power balance max |dV/dt + qdot^T Kd qdot| [W]",
             f"{np.abs(bV.residual).max():.3g} (max qdot^T Kd qdot {self.lyapunov.dissipation.max():.3g} W)"),
            ("power balance with V_o [W]", f"{np.abs(bVo.residual).max():.3g}"),
            ("energy supply of a moving q_d on the hold [W]", f"{self.supply_max:.3g}"),
            ("power balance with that supply [W]", f"{self.balance_with_supply:.3g}"),
            ("saturated samples on the hold", f"{self.saturated_in_hold}"),
            ("rest: max |qdot| [rad/s]", f"{self.rest.speed:.3g}"),
        ]
        for c in self.rest.conditions:
            rows.append((f"rest {c.equation} {c.name}: max |measured - predicted|", f"{c.max_abs:.3g}"))
        rows += [
            ("linearisation", f"{lin.A.shape[0]} states, {lin.method}"),
            ("spectral radius", f"{lin.spectral_radius:.8f}"),
            ("eigenvalues within 1e-6 of 1", f"{self.unit_circle_eigenvalues}"),
            ("Lyapunov certificate (RealDiscreteLyapunovEquation)",
             f"{'yes' if cert.certified else 'no'}: {cert.reason}"),
        ]
        width = max(len(r[0]) for r in rows)
        return "\n".join(f"  {k:{width}s}  {v}" for k, v in rows)

    def to_json(self) -> dict:
        return {
            "scenario": self.name,
            "hold_from_s": self.hold_from,
            "V_hold_start": float(self.lyapunov.V[0]), "V_final": float(self.lyapunov.V[-1]),
            "V_max_increase_relative": self.lyapunov.balance_V.max_increase_relative,
            "V_o_max_increase_relative": self.lyapunov.balance_V_o.max_increase_relative,
            "power_balance_max_residual_W_V": float(np.abs(self.lyapunov.balance_V.residual).max()),
            "power_balance_max_residual_W_V_o": float(np.abs(self.lyapunov.balance_V_o.residual).max()),
            "dissipation_max_W": float(self.lyapunov.dissipation.max()),
            "supply_max_W": self.supply_max,
            "power_balance_with_supply_W": self.balance_with_supply,
            "saturated_in_hold": self.saturated_in_hold,
            "rest_speed": self.rest.speed,
            "rest_conditions": {f"{c.equation} {c.name}": {"measured": c.measured.tolist(),
                                                           "predicted": c.predicted.tolist(),
                                                           "max_abs_residual": c.max_abs}
                                for c in self.rest.conditions},
            "linearization_method": self.linearization.method,
            "states": int(self.linearization.A.shape[0]),
            "spectral_radius": self.linearization.spectral_radius,
            "eigenvalues_at_1": self.unit_circle_eigenvalues,
            "certified": self.certificate.certified,
            "certificate": self.certificate.reason,
            "P_min_eig": self.certificate.P_min_eig,
        }


def analyze_scenario(scenario, out_dir=None, settle: float = 1.0, progress: bool = False) -> ScenarioAnalysis:
    """Runs the scenario's closed loop and applies the tooling:

    * V, V_o and their power balance on the segment where the reference holds
      still (after its last waypoint; the whole run if it has none);
    * the regulation loop (station + controller, q_d frozen at the CLIK's last
      value) started from the run's final state and settled for `settle` s:
      the rest conditions there, the linearisation and the certificate."""
    from dualarm_drake.app.simulation import SimulationFailed, build_closed_loop, run_closed_loop

    scenario = copy.deepcopy(scenario)
    scenario.replay = False
    loop = build_closed_loop(scenario)
    try:
        result = run_closed_loop(loop, progress=progress)
    except SimulationFailed as e:
        raise RuntimeError(f"scenario '{scenario.name}': {e}") from None
    logs = result.logs
    t = logs["t"]
    hold_from = float(loop.systems["reference"].end_time())
    hold = t >= min(hold_from, t[-1] - 10 * scenario.log_period)
    station = loop.station
    est = object_estimate_from_station(station)
    cfg = dataclasses.replace(scenario.controller, period=station.config.time_step)
    series = lyapunov_series(station.plant, cfg, est, t[hold], logs["x"][hold], logs["q_d"][hold])
    q, v = logs["x"][hold, :14], logs["x"][hold, 14:]
    q_tilde = logs["q_d"][hold] - q
    qdot_d = logs["qdot_d"][hold]
    supply = np.einsum("ij,ij->i", v * np.asarray(cfg.kd), qdot_d) + np.einsum(
        "ij,ij->i", q_tilde * np.asarray(cfg.kp), qdot_d)
    # A moving q_d (the CLIK's null-space motion, say) feeds energy in:
    # dV/dt = -qdot^T Kd qdot + qdot^T Kd qdot_d + q~^T Kp qdot_d (filtered or PD law, closed-chain motion).
    with_supply = series.balance_V.residual - 0.5 * (supply[1:] + supply[:-1])
    saturated = int(np.count_nonzero(np.any(np.abs(logs["tau_commanded"][hold] - logs["tau"][hold]) > 1e-9, axis=1)))

    reg = RegulationLoop(cfg, q_d=logs["q_d"][-1], station_config=scenario.station, object_estimate=est,
                         log_period=scenario.log_period)
    reg.set_state(logs["x"][-1, :14], logs["x"][-1, 14:])
    n_settle = max(1, int(round(settle / reg.time_step)))
    reg.advance_to(n_settle * reg.time_step)
    rest = reg.rest_conditions()
    lin = reg.linearize()
    cert = lyapunov_certificate(lin.A)
    analysis = ScenarioAnalysis(
        name=scenario.name, metrics=result.metrics, hold_from=hold_from, lyapunov=series,
        supply_max=float(np.abs(supply).max()), balance_with_supply=float(np.abs(with_supply).max()),
        saturated_in_hold=saturated, rest=rest, linearization=lin,
        certificate=cert, unit_circle_eigenvalues=lin.count_near(1.0, 1e-6),
    )
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "analysis.json").write_text(json.dumps(analysis.to_json(), indent=2))
        analysis.files.append(out_dir / "analysis.json")
        analysis.files.append(_plot_analysis(analysis, out_dir / "analysis.png"))
    return analysis


def _plot_analysis(analysis: ScenarioAnalysis, path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = analysis.lyapunov
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    axes[0].plot(s.t, s.V, label="V (3.44)")
    axes[0].plot(s.t, s.V_o - (s.V_o[0] - s.V[0]), "--", label="V_o (3.56), shifted")
    axes[0].set_xlabel("t [s]")
    axes[0].set_ylabel("[J]")
    axes[0].legend(fontsize=7)
    axes[0].set_title("hold segment", fontsize=9)
    ev = analysis.linearization.eigenvalues
    th = np.linspace(0, 2 * np.pi, 200)
    axes[1].plot(np.cos(th), np.sin(th), "k-", lw=0.5)
    axes[1].plot(ev.real, ev.imag, "x", ms=4)
    axes[1].set_aspect("equal")
    axes[1].set_title(f"eigenvalues of the step map (rho = {analysis.linearization.spectral_radius:.5f})",
                      fontsize=9)
    fig.suptitle(f"{analysis.name}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return Path(path)


def analyze_main(scenario_path_or_name, out_dir=None) -> int:
    """`dualarm analyze SCENARIO`: runs the analysis, prints its table, and
    (with out_dir) writes analysis.json and analysis.png.  Returns the exit
    code (0; 1 if the scenario's run failed)."""
    from dualarm_drake.app.scenario import load_scenario

    scenario = load_scenario(scenario_path_or_name)
    print(f"analyze '{scenario.name}': {scenario.description}".rstrip(": "), flush=True)
    try:
        analysis = analyze_scenario(scenario, out_dir=out_dir, progress=True)
    except RuntimeError as e:
        print(f"dualarm: error: {e}")
        return 1
    print(analysis.table())
    if analysis.files:
        print("wrote " + ", ".join(str(f) for f in analysis.files))
    return 0
