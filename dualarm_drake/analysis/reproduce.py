"""Reproduction of the chapter's claims as measured rows (issue 4).

Every claim of method.md sections 3, 5 and 6 becomes one or more `Row`s: the
prediction (a formula of method.md evaluated at the measured state, or a
number it states), the value measured in a Drake Simulator run of the real
station (MakeDualArmStation: discrete SAP plant, 1 ms, wrist wrench sensor),
the tolerance and the verdict.  A row whose measurement disagrees with the
chapter (or with method.md) says so and gives the reason found; nothing is
tuned to make it agree.

The CLIK claims (1, 2) drive the ClikIntegrator alone: it is a kinematic
integrator and does not see the plant.  The joint-space claims (3-11) run
`dualarm_drake.analysis.analysis.RegulationLoop`: station + KinetostaticFilterController
+ constant q_d (qdot_d = 0).  Runs are shared between claims through
`Measurements` (a cache); `run_all(out_dir)` writes REPRODUCTION.md and the
plots, `reproduce_main(out_dir)` is `dualarm reproduce --out DIR`.

Claim functions: each `claim_<n><letter>(m: Measurements) -> Row`; `CLAIMS`
lists them in report order.
"""

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from dualarm_drake.analysis.analysis import RegulationLoop, grasp_algebra, lyapunov_certificate
from dualarm_drake.math.cooperative import CooperativeReference, CooperativeState, grasp_poses_from_task, task_jacobian
from dualarm_drake.math.spatial import skew
from dualarm_drake.station.closed_chain_ik import solve_grasp_configuration
from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.station import MakeDualArmStation, StationConfig, object_spatial_inertia
from dualarm_drake.systems.clik import AddClikIntegrator, ClikConfig
from dualarm_drake.systems.controller import ControllerConfig
from dualarm_drake.systems.lyapunov import power_balance
from dualarm_drake.systems.reference_ports import ConnectReference, FunctionReferenceSource

DT = 0.001
Z3 = np.zeros(3)
SHORTEN = 0.004  # m: the inconsistent set point's relative position is this much shorter than the box
W_EXT = np.array([5.0, -8.0, 10.0, 0.5, 0.0, -0.5])  # claim 9: constant wrench on the object [N; N m]
NULL_TORQUE = 10.0  # N m: claim 11's null-space torque step


# ---------------------------------------------------------------------------
# Rows


@dataclass
class Row:
    """One measured claim.  `passed`: |measured - predicted| within the
    tolerance; `verdict` says it in words (with the reason for a disagreement).
    `data` keeps the raw measurements (for the tests' independent checks)."""

    claim: str
    title: str
    equation: str
    predicted: str
    measured: str
    tolerance: str
    passed: bool
    notes: str = ""
    disagreement: str = ""  # reason, when the row disagrees with the chapter / method.md
    data: dict = field(default_factory=dict)
    wall_time: float = 0.0

    @property
    def verdict(self) -> str:
        if self.passed:
            return "agrees"
        return "DISAGREES" + (f" ({self.disagreement})" if self.disagreement else "")


def _fmt(x, digits=4) -> str:
    x = np.asarray(x, dtype=float)
    if x.ndim == 0:
        return f"{float(x):.{digits}g}"
    return "[" + ", ".join(f"{v:.{digits}g}" for v in x) + "]"


def _rel(x) -> float:
    return float(np.abs(np.asarray(x, dtype=float)).max())


# ---------------------------------------------------------------------------
# Helpers of the CLIK claims (the integrator alone)


def rot(u, angle):
    """Rot(u, angle) (Rodrigues)."""
    u = np.asarray(u, float) / np.linalg.norm(u)
    K = skew(u)
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def run_clik(model, cfg: ClikConfig, q_init, ref_of_t, T) -> dict:
    """Simulates the ClikIntegrator alone for T s; logs every step (sample n:
    q_d[n] and the outputs at t_n, before the update at t_n)."""
    builder = DiagramBuilder()
    clik = AddClikIntegrator(builder, model, cfg, q_init)
    source = builder.AddSystem(FunctionReferenceSource(ref_of_t))
    ConnectReference(builder, source, clik)
    loggers = {name: LogVectorOutput(clik.GetOutputPort(name), builder, publish_period=cfg.period)
               for name in ("q_d", "qdot_d", "e", "sigma_min")}
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(T)
    context = simulator.get_context()
    out = {name: log.FindLog(context).data().T for name, log in loggers.items()}
    out["t"] = loggers["e"].FindLog(context).sample_times()
    out["sigma_min"] = out["sigma_min"][:, 0]
    return out


def _kin(model, q):
    context = model.CreateDefaultContext()
    model.plant.SetPositions(context, q)
    return model.calc(context, with_dynamics=False)


def state_at(model, q) -> CooperativeState:
    k = _kin(model, q)
    return CooperativeState.from_grasp_poses(k.X_WG1.translation(), k.X_WG1.rotation().matrix(),
                                             k.X_WG2.translation(), k.X_WG2.rotation().matrix())


def J_task(model, q):
    k = _kin(model, q)
    return task_jacobian(k.J_WG1, k.J_WG2)


def Jdot_qdot(model, q, qdot, eps=1e-6):
    """d/ds [J(q + s qdot)] qdot at s = 0 (central differences)."""
    return (J_task(model, q + eps * qdot) - J_task(model, q - eps * qdot)) @ qdot / (2 * eps)


def clik_config(k, **kwargs) -> ClikConfig:
    ks = np.broadcast_to(np.asarray(k, float), (4,))
    return ClikConfig(k_abs_position=ks[0], k_abs_orientation=ks[1], k_rel_position=ks[2],
                      k_rel_orientation=ks[3], **kwargs)


def discrete_rate(k, dt=DT):
    """Continuous-time rate of the sequence (1 - k dt)^n: -ln(1 - k dt)/dt (= k (1 + k dt/2 + ...))."""
    return -np.log(1.0 - np.asarray(k, float) * dt) / dt


def _fitted_rate(t, x):
    return float(-np.polyfit(t, np.log(x), 1)[0])


def _block_norms(e):
    return np.stack([np.linalg.norm(e[:, 3 * b:3 * b + 3], axis=1) for b in range(4)], axis=1)


def _curved_reference(s, w=0.8, radius=0.08, wz=0.5):
    def ref(t):
        p = s.p_a + radius * np.array([np.cos(w * t) - 1, np.sin(w * t), 0.5 * np.sin(w * t)])
        pdot = radius * w * np.array([-np.sin(w * t), np.cos(w * t), 0.5 * np.cos(w * t)])
        return CooperativeReference(p_ad=p, R_ad=rot([0, 0, 1], wz * t) @ s.R_a, v_ad=np.r_[pdot, 0, 0, wz],
                                    p_rd_a=s.p_r_a, R_rd1=s.R_r1, pdot_rd_a=Z3, omega_rd1=Z3)
    return ref


def _rising_reference(s, vz=0.15, T1=2.5):
    def ref(t):
        return CooperativeReference(p_ad=s.p_a + [0, 0, vz * min(t, T1)], R_ad=s.R_a,
                                    v_ad=np.r_[0, 0, vz if t < T1 else 0.0, Z3], p_rd_a=s.p_r_a, R_rd1=s.R_r1,
                                    pdot_rd_a=Z3, omega_rd1=Z3)
    return ref


# ---------------------------------------------------------------------------
# Shared measurements


@dataclass
class Run:
    """A finished regulation run: the loop (its context is at the end), logs, rest report."""

    loop: RegulationLoop
    logs: dict
    rest: object
    wall_time: float
    w_ext: np.ndarray | None = None


class Measurements:
    """Runs shared between claims, computed on first use and kept.

    bisection_iterations: of the K_F stability search (claim 8)."""

    def __init__(self, bisection_iterations: int = 7, verbose: bool = False):
        self.bisection_iterations = bisection_iterations
        self.verbose = verbose
        self._cache = {}
        self.parts = MakeDualArmStation()
        self.model = ControlModel()
        self.q0 = self.parts.q0.copy()

    def _log(self, msg):
        if self.verbose:
            print(f"    {msg}", flush=True)

    def cached(self, key, make):
        if key not in self._cache:
            start = time.perf_counter()
            self._cache[key] = make()
            self._log(f"{key}: {time.perf_counter() - start:.1f} s")
        return self._cache[key]

    # -- set points -------------------------------------------------------
    @property
    def q_d_short(self) -> np.ndarray:
        """The inconsistent set point: the closed chain solved for a relative
        position SHORTEN shorter than the box (same absolute pose, same relative
        orientation), held while the plant holds the real box."""
        def make():
            s = state_at(self.model, self.q0)
            u = s.p_r_a / np.linalg.norm(s.p_r_a)
            (p1, R1), (p2, R2) = grasp_poses_from_task(s.p_a, s.R_a, s.p_r_a - SHORTEN * u, s.R_r1)
            return solve_grasp_configuration(self.model, RigidTransform(RotationMatrix(R1), p1),
                                             RigidTransform(RotationMatrix(R2), p2), seeds=[self.q0])
        return self.cached("q_d_short", make)

    @property
    def grasp_axis(self) -> np.ndarray:
        A = grasp_algebra(self.model, self.q0, np.zeros(3))
        return (A.p_W2 - A.p_W1) / np.linalg.norm(A.p_W2 - A.p_W1)

    # -- regulation runs --------------------------------------------------
    def regulation(self, key, config: ControllerConfig, q_d=None, duration=2.0, log_period=0.01,
                   station_config=None, w_ext=None) -> Run:
        def make():
            start = time.perf_counter()
            loop = RegulationLoop(config, q_d=q_d, station_config=station_config, log_period=log_period)
            loop.set_state()
            if w_ext is not None:
                loop.apply_object_wrench(w_ext)
            n = int(round(duration / loop.time_step))
            loop.advance_to(n * loop.time_step)
            return Run(loop, loop.logs(), loop.rest_conditions(w_ext), time.perf_counter() - start,
                       None if w_ext is None else np.asarray(w_ext, float))
        return self.cached(key, make)

    def pd_short(self) -> Run:
        return self.regulation("pd_short", ControllerConfig(mode="pd"), self.q_d_short, 2.0, 0.005)

    def filtered_short(self) -> Run:
        return self.regulation("filtered_short", ControllerConfig(mode="filtered"), self.q_d_short, 2.0, 0.001)

    def filtered_short_half_step(self) -> Run:
        return self.regulation("filtered_short_0.5ms", ControllerConfig(mode="filtered"), self.q_d_short, 0.5,
                               0.0005, station_config=StationConfig(time_step=0.0005))

    def none_short(self) -> Run:
        return self.regulation("none_short", ControllerConfig(mode="filtered", null_space_projector="none"),
                               self.q_d_short, 2.0, 0.01)

    def mass_error(self) -> Run:
        return self.regulation("mass_error", ControllerConfig(object_mass_factor=0.5), None, 2.0, 0.001)

    def arm_error(self, null_space="dynamic") -> Run:
        return self.regulation(f"arm_error_{null_space}", ControllerConfig(arm_gravity_factor=0.95,
                                                                         null_space_projector=null_space), None, 3.0, 0.01)

    def disturbance(self, mode) -> Run:
        return self.regulation(f"disturbance_{mode}", ControllerConfig(mode=mode), None, 2.0, 0.01, w_ext=W_EXT)

    def filtered_short_linearization(self):
        return self.cached("lin_filtered_short", lambda: self.filtered_short().loop.linearize())

    def none_short_linearization(self):
        return self.cached("lin_none_short", lambda: self.none_short().loop.linearize())

    # -- force loop -------------------------------------------------------
    def force_set_points(self) -> list:
        u = self.grasp_axis
        ez, ey = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
        return [("squeeze 20 N", np.r_[20.0 * u, Z3]), ("twist 1 N m", np.r_[Z3, 1.0 * u]),
                ("squeeze 10 N + shear 5 N + twist 0.5 N m + bend 0.3 N m",
                 np.r_[10.0 * u + 5.0 * ez, 0.5 * u + 0.3 * ey])]

    def force_loop(self, h_int_d, k_f=0.5, a=0.0, duration=0.5, kick=None, integral_gain=0.0,
                   arm_gravity_factor=1.0, log_period=0.001) -> Run:
        key = ("force", tuple(np.round(h_int_d, 9)), k_f, a, duration, None if kick is None else tuple(kick),
               integral_gain, arm_gravity_factor)

        def make():
            start = time.perf_counter()
            init = None if kick is None else list(np.asarray(h_int_d) + np.asarray(kick))
            cfg = ControllerConfig(force_loop=True, k_f=k_f, force_filter_a=a, h_int_d=list(h_int_d),
                                   initial_h_int=init, integral_gain=integral_gain,
                                   arm_gravity_factor=arm_gravity_factor)
            loop = RegulationLoop(cfg, log_period=log_period)
            loop.set_state()
            diverged = False
            try:
                loop.advance_to(int(round(duration / loop.time_step)) * loop.time_step)
            except RuntimeError:
                diverged = True
            run = Run(loop, loop.logs(), None if diverged else loop.rest_conditions(), time.perf_counter() - start)
            run.diverged = diverged
            return run
        return self.cached(key, make)

    def force_error_decay(self, k_f, a, horizon=0.25) -> dict:
        """A kicked force loop (h_f starts 1 N / 0.1 N m off h_int,d in every
        channel): per-step error |V# h - h_int,d| and whether it decays."""
        u = self.grasp_axis
        hd = np.r_[10.0 * u, 0.5 * u]
        kick = np.r_[1.0, 1.0, 1.0, 0.1, 0.1, 0.1]
        run = self.force_loop(hd, k_f=k_f, a=a, duration=horizon, kick=kick)
        t, h_int = run.loop.h_int_log(run.logs)
        e = np.linalg.norm(h_int - hd, axis=1) if len(h_int) else np.array([np.inf])
        saturated = bool(run.logs["saturated"].max() > 0)
        late, early = e[-20:].max(), e[5:25].max()
        stable = bool(np.all(np.isfinite(e)) and not saturated and not run.diverged and late < early)
        return dict(t=t, e=e, stable=stable, saturated=saturated, ratio=float(late / early), k_f=k_f, a=a)

    def largest_stable_gain(self, a, lo, hi) -> dict:
        """Bisection on K_F between a stable lo and an unstable hi (short kicked runs)."""
        def make():
            history = []
            low, high = lo, hi
            for k in (low, high):
                history.append(self.force_error_decay(k, a))
            if not history[0]["stable"] or history[1]["stable"]:
                raise RuntimeError(f"K_F bisection (a = {a}): [{lo}, {hi}] does not bracket the bound")
            for _ in range(self.bisection_iterations):
                mid = 0.5 * (low + high)
                r = self.force_error_decay(mid, a)
                history.append(r)
                if r["stable"]:
                    low = mid
                else:
                    high = mid
            return dict(low=low, high=high, estimate=0.5 * (low + high), history=history)
        return self.cached(("bisection", a, lo, hi), make)

    def force_linearization(self, k_f, a):
        def make():
            u = self.grasp_axis
            run = self.force_loop(np.r_[10.0 * u, 0.5 * u], k_f=k_f, a=a, duration=0.3, log_period=0.01)
            return run.loop.linearize()
        return self.cached(("force_lin", k_f, a), make)

    # -- null-space torque step -------------------------------------------
    def null_space_step(self, null_space) -> dict:
        """Settle at q0, then step q_d by Kp^-1 tau_n with tau_n a 10 N m pure
        null-space torque of the controller's projector (J tau_n = 0 for the
        Euclidean N, J M^-1 tau_n = 0 for the dynamically consistent one), arm 1's
        self-motion.  The step's own effect after one period is the difference
        from the same step without the change (superposition)."""
        def make():
            cfg = ControllerConfig(null_space_projector=null_space)
            loop = RegulationLoop(cfg, log_period=0.001)
            loop.set_state()
            loop.advance_to(1.0)
            kp = np.asarray(loop.config.kp)
            A = grasp_algebra(loop.parts.control_model, loop.state()[:14], loop.estimate.p_G1Ocm_G1)
            z = np.zeros(14)
            z[:7] = np.linalg.svd(A.J[:6, :7])[2][6]  # arm 1's self-motion
            tau_n = z if null_space == "euclidean" else A.M @ z
            tau_n = NULL_TORQUE * tau_n / np.linalg.norm(tau_n)
            K = _rigid_internal_force_map(loop, A)
            dh_int_rigid = K @ tau_n
            # the largest |f_int| any such torque of this size can create at once (Euclidean null space = span Z)
            bound = NULL_TORQUE * float(np.linalg.svd(K[:3] @ A.Z, compute_uv=False)[0])
            saved = loop.context.Clone()
            t_step = loop.context.get_time()
            loop.advance_to(t_step + loop.time_step)  # reference: no step
            h_ref = loop.measured_h()
            loop.context.SetTimeStateAndParametersFrom(saved)
            loop.simulator.Initialize()
            loop.set_q_d(loop.q_d + tau_n / kp)
            loop.advance_to(t_step + loop.time_step)
            x1, h1 = loop.state(), loop.measured_h()
            A1 = grasp_algebra(loop.parts.control_model, x1[:14], loop.estimate.p_G1Ocm_G1)
            dh_int = A1.V_dual @ h1 - A1.V_dual @ h_ref
            # the transient over 200 ms, and the rigid-body decomposition of it at 50 ms
            before = A.V_dual @ h_ref
            loop.advance_to(t_step + 0.05)
            decomposition = _rigid_internal_force_parts(loop)
            h_int_50 = grasp_algebra(loop.parts.control_model, loop.state()[:14],
                                     loop.estimate.p_G1Ocm_G1).V_dual @ loop.measured_h() - before
            loop.advance_to(t_step + 0.2)
            logs = loop.logs()
            t, h_int = loop.h_int_log(logs)
            keep = t > t_step + 0.5 * loop.time_step
            # logs hold the discarded reference step too: keep the last sample of each time
            t_k, h_k = t[keep], h_int[keep]
            _, last = np.unique(t_k[::-1], return_index=True)
            idx = len(t_k) - 1 - last
            transient = h_k[idx] - before
            return dict(tau_n=tau_n, q=A.q, dh_int=dh_int, transient=transient,
                        t=t_k[idx] - t_step, h_int_50=h_int_50, decomposition=decomposition,
                        saturated=bool(logs["saturated"].max() > 0), algebra=A,
                        dh_int_rigid=dh_int_rigid, force_bound=bound)
        return self.cached(("null_step", null_space), make)

    def summary(self) -> str:
        return ", ".join(str(k) for k in self._cache)


def object_mass_matrix(parts, R_WO) -> np.ndarray:
    """M_o (6x6, linear first) of the box about its centre of mass, in world."""
    obj = parts.config.object
    M_BBo = object_spatial_inertia(obj)
    I_cm = M_BBo.Shift(M_BBo.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
    M_o = np.zeros((6, 6))
    M_o[:3, :3] = obj.mass * np.eye(3)
    M_o[3:, 3:] = R_WO @ I_cm @ R_WO.T
    return M_o


def _rigid_internal_force_map(loop, A):
    """K (6x14): the internal force V# h that a joint torque creates at once on
    a rigid grasp at rest, h = (J M^-1 J^T + W^T M_o^-1 W)^-1 J M^-1 tau (the arms
    M q'' = tau - J^T h, the box M_o v_o' = W h, J q'' = W^T v_o')."""
    R_WO = loop.plant.EvalBodyPoseInWorld(loop.plant_context, loop.parts.object_body).rotation().matrix()
    M_o = object_mass_matrix(loop.parts, R_WO)
    Minv = np.linalg.inv(A.M)
    H = A.J @ Minv @ A.J.T + A.W.T @ np.linalg.solve(M_o, A.W)
    return A.V_dual @ np.linalg.solve(H, A.J @ Minv)


def _rigid_internal_force_parts(loop) -> dict:
    """The rigid-body internal force of each torque term of the filtered law at
    the loop's current state (velocity-product terms left out)."""
    cfg = loop.config
    x = loop.state()
    q, v = x[:14], x[14:]
    A = grasp_algebra(loop.parts.control_model, q, loop.estimate.p_G1Ocm_G1)
    K = _rigid_internal_force_map(loop, A)
    kp_q = np.asarray(cfg.kp) * (loop.q_d - q)
    return {
        "task term J^T W# W (J^T)# Kp q~": K @ (A.J.T @ A.W_pinv @ A.W @ A.JtT(cfg) @ kp_q),
        "null-space term N Kp q~": K @ (A.N(cfg) @ kp_q),
        "damping -Kd qdot": K @ (-np.asarray(cfg.kd) * v),
        "qdot": v,
    }


# ---------------------------------------------------------------------------
# Claim 1: CLIK


def claim_1a(m: Measurements) -> Row:
    """The task error of each block decays like exp(-k t) (discretely (1 - k T)^n)."""
    k = np.array([20.0, 30.0, 40.0, 50.0])
    s = state_at(m.model, m.q0)
    ref = CooperativeReference(p_ad=s.p_a + [0.003, -0.002, 0.004], R_ad=rot([1, 2, 3], np.deg2rad(3)) @ s.R_a,
                               v_ad=np.zeros(6), p_rd_a=s.p_r_a + [0.004, 0.002, -0.003],
                               R_rd1=rot([-1, 1, 2], np.deg2rad(2)) @ s.R_r1, pdot_rd_a=Z3, omega_rd1=Z3)
    out = m.cached("clik_decay", lambda: run_clik(m.model, clik_config(k, null_space_criterion="none", omega_a="previous"),
                                                   m.q0, lambda t: ref, 0.2))
    norms = _block_norms(out["e"])
    rates = np.array([_fitted_rate(out["t"], norms[:, b]) for b in range(4)])
    predicted = discrete_rate(k)
    rel = np.abs(rates / predicted - 1.0)
    return Row("1a", "CLIK error decays like exp(-K t) per block", "(3.20), (3.24)-(3.25)",
               f"rates -ln(1 - k T)/T = {_fmt(predicted)} 1/s (k = {_fmt(k)})", f"fitted rates {_fmt(rates)} 1/s",
               "1 % of each rate", bool(rel.max() <= 0.01),
               notes=f"v_d = 0, an offset in every block (omega_a = previous); worst relative deviation "
                     f"{rel.max():.2g}",
               data=dict(k=k, rates=rates, t=out["t"], norms=norms))


def claim_1b(m: Measurements) -> Row:
    """Open-loop resolved rate (K = 0) drifts, first order in the step."""
    s = state_at(m.model, m.q0)
    ref = _curved_reference(s)
    open_1 = m.cached("clik_open_1ms", lambda: run_clik(m.model, clik_config(0.0, null_space_criterion="none"), m.q0, ref, 1.0))
    open_2 = m.cached("clik_open_2ms", lambda: run_clik(m.model, clik_config(0.0, null_space_criterion="none", period=2 * DT),
                                                        m.q0, ref, 1.0))
    closed = m.cached("clik_closed", lambda: run_clik(m.model, clik_config(50.0, null_space_criterion="none"), m.q0, ref, 1.0))
    drift_1 = float(np.linalg.norm(open_1["e"][-1]))
    drift_2 = float(np.linalg.norm(open_2["e"][-1]))
    ratio = drift_2 / drift_1
    closed_max = float(np.linalg.norm(closed["e"], axis=1).max())
    return Row("1b", "open-loop resolved rate (K = 0) drifts, first order in T", "(3.20) with K = 0",
               "drift(T = 2 ms) / drift(T = 1 ms) = 2 (Euler defects accumulate)",
               f"{ratio:.4f} (drift after 1 s: {drift_1:.3g} at 1 ms, {drift_2:.3g} at 2 ms)", "5 %",
               bool(abs(ratio - 2.0) <= 0.1),
               notes=f"same trajectory (arc + 0.5 rad/s turn); K = 50 keeps max |e| = {closed_max:.3g}, "
                     f"{drift_1 / closed_max:.0f}x below the open-loop drift",
               data=dict(drift_1=drift_1, drift_2=drift_2, closed_max=closed_max,
                         t=open_1["t"], e_open=np.linalg.norm(open_1["e"], axis=1),
                         e_closed=np.linalg.norm(closed["e"], axis=1)))


def _reference_acceleration(ref, t, R_a, h=1e-4):
    """xddot_d (12) of the reference in the task coordinates of (3.24)-(3.25):
    [pddot_ad; 0; omega_ad x (omega_ad x R_a p_rd^a); 0] (constant-rate rotations,
    a relative position fixed in the absolute frame)."""
    p = lambda s: ref(s).p_ad  # noqa: E731
    w = ref(t).v_ad[3:]
    return np.r_[(p(t + h) - 2 * p(t) + p(t - h)) / h ** 2, Z3, np.cross(w, np.cross(w, R_a @ ref(t).p_rd_a)), Z3]


def claim_1c(m: Measurements) -> Row:
    """With K > 0 the tracking error is the quasi-steady Euler defect:
    e[n+1] = (I - K T) e[n] + (T^2/2) (xddot_d - Jdot qdot), so
    e_ss = (T/2) K^-1 (xddot_d - Jdot qdot)."""
    s = state_at(m.model, m.q0)
    ref = _curved_reference(s)
    closed = m.cached("clik_closed", lambda: run_clik(m.model, clik_config(50.0, null_space_criterion="none"), m.q0, ref, 1.0))
    worst, samples = 0.0, []
    for n in (200, 400, 600, 800, 999):
        q, qdot = closed["q_d"][n], closed["qdot_d"][n]
        xdd = _reference_acceleration(ref, closed["t"][n], state_at(m.model, q).R_a)
        e_ss = 0.5 * DT * (xdd - Jdot_qdot(m.model, q, qdot)) / 50.0
        dev = _rel(closed["e"][n] - e_ss) / _rel(e_ss)
        worst = max(worst, dev)
        samples.append((n, closed["e"][n], e_ss, xdd))
    return Row("1c", "closed-loop CLIK error = quasi-steady Euler defect", "(3.20)",
               "e = (T/2) K^-1 (xddot_d - Jdot qdot) (Jdot qdot by finite differences)",
               f"worst max|e - e_ss| / max|e_ss| = {worst:.3g} (max |e| = {np.abs(closed['e']).max():.3g})",
               "6 % of max|e_ss|", bool(worst <= 0.06),
               notes="K = 50 on the trajectory of 1b; the rest of the deviation is the lag of e behind a "
                     "slowly varying e_ss",
               data=dict(samples=samples, q_d=closed["q_d"], qdot_d=closed["qdot_d"], e=closed["e"], t=closed["t"]))


def claim_1d(m: Measurements) -> Row:
    """The damped least-squares inverse bounds qdot near a singular configuration."""
    s = state_at(m.model, m.q0)
    ref = _rising_reference(s)
    cfg = clik_config(50.0, null_space_criterion="none")
    out = m.cached("clik_singular", lambda: run_clik(m.model, cfg, m.q0, ref, 3.0))
    qdot_norm = np.linalg.norm(out["qdot_d"], axis=1)
    damped = np.flatnonzero(out["sigma_min"] < cfg.sigma_threshold)
    worst_ratio, undamped = 0.0, 0.0
    for n in damped[::10]:
        J = J_task(m.model, out["q_d"][n])
        sigma = np.linalg.svd(J, compute_uv=False)
        lam2 = (1 - (sigma[-1] / cfg.sigma_threshold) ** 2) * cfg.lambda_max ** 2
        x = np.r_[ref(out["t"][n]).v_ad, np.zeros(6)] + 50.0 * out["e"][n]
        worst_ratio = max(worst_ratio, qdot_norm[n] / (np.linalg.norm(x) / (2.0 * np.sqrt(lam2))))
        if sigma[-1] > 1e-3:
            undamped = max(undamped, float(np.linalg.norm(np.linalg.pinv(J, rcond=1e-15) @ x)))
    undamped_run = "completed"
    try:
        run_clik(m.model, clik_config(50.0, null_space_criterion="none", lambda_max=0.0), m.q0, ref, 3.0)
    except RuntimeError as e:
        undamped_run = "left the joint limits (" + str(e).split(":")[0] + ")"
    return Row("1d", "damped inverse bounds qdot near a singularity", "(3.20), damped least squares",
               "|qdot| <= |v_d + K e| / (2 lambda) wherever sigma_min < threshold",
               f"max |qdot| / bound = {worst_ratio:.3g}; max |qdot| = {qdot_norm.max():.3g} rad/s "
               f"(sigma_min down to {out['sigma_min'].min():.2g})", "ratio <= 1", bool(worst_ratio <= 1.0 + 1e-9),
               notes=f"target rises 0.375 m out of reach; the undamped pseudo-inverse on the same J asks up to "
                     f"{undamped:.3g} rad/s (sigma_min > 1e-3); the undamped CLIK {undamped_run}",
               data=dict(worst_ratio=worst_ratio, qdot_max=float(qdot_norm.max()), undamped=undamped,
                         sigma_min=out["sigma_min"], t=out["t"], qdot_norm=qdot_norm))


# ---------------------------------------------------------------------------
# Claim 2: redundancy


def _posture_run(m):
    k_null = 5.0
    Nb = np.linalg.svd(J_task(m.model, m.q0))[2][12:].T
    rng = np.random.default_rng(7)
    q_posture = m.q0 + Nb @ [0.3, -0.2] + 0.02 * rng.standard_normal(14)
    cfg = clik_config(50.0, null_space_criterion="posture", k_null=k_null, q_posture=list(q_posture))
    s = state_at(m.model, m.q0)
    ref = CooperativeReference.from_state(s)
    out = run_clik(m.model, cfg, m.q0, lambda t: ref, 1.0)
    out["q_posture"], out["k_null"] = q_posture, k_null
    return out


def claim_2a(m: Measurements) -> Row:
    """A null-space velocity changes the posture without changing the task."""
    out = m.cached("clik_posture", lambda: _posture_run(m))
    k_null = out["k_null"]
    worst, samples = 0.0, []
    for n in (100, 200, 400, 800):
        e_pred = -0.5 * DT * Jdot_qdot(m.model, out["q_d"][n], out["qdot_d"][n]) / (50.0 - 2 * k_null)
        worst = max(worst, _rel(out["e"][n] - e_pred) / _rel(e_pred))
        samples.append((n, out["e"][n], e_pred))
    moved = float(np.linalg.norm(out["q_d"][-1] - out["q_d"][0]))
    return Row("2a", "null-space velocity moves the posture, not the task", "(3.20): (I - J# J) qdot_0",
               "task error only the Euler defect: e = -(T/2) Jdot qdot / (k - 2 k_null)",
               f"max |e| = {np.abs(out['e']).max():.3g} while q_d moved {moved:.3f} rad; worst deviation from "
               f"the prediction {worst:.3g}", "6 % of max|e_pred|", bool(worst <= 0.06),
               notes="posture criterion k_null = 5 toward a posture 0.36 rad away along the self-motions",
               data=dict(samples=samples, moved=moved, q_d=out["q_d"], qdot_d=out["qdot_d"], e=out["e"]))


def claim_2b(m: Measurements) -> Row:
    """The null-space part of the posture error decays at k_null."""
    out = m.cached("clik_posture", lambda: _posture_run(m))
    t = out["t"]
    null_part = np.array([np.linalg.norm(np.linalg.svd(J_task(m.model, q))[2][12:] @ (out["q_posture"] - q))
                          for q in out["q_d"][:600]])
    rate = _fitted_rate(t[:600], null_part)
    predicted = float(discrete_rate(out["k_null"]))
    return Row("2b", "posture converges in the null space at k_null", "(3.20), qdot_0 = k_null (q_posture - q)",
               f"rate -ln(1 - k_null T)/T = {predicted:.4f} 1/s", f"fitted {rate:.4f} 1/s", "3 %",
               bool(abs(rate / predicted - 1) <= 0.03), data=dict(rate=rate, k_null=out["k_null"]))


# ---------------------------------------------------------------------------
# Claims 3, 4: inconsistent set point


def claim_3(m: Measurements) -> Row:
    run = m.pd_short()
    c = run.rest.get("h_int = V# h")
    tol = 1e-3 * _rel(c.predicted)
    return Row("3", "PD: an inconsistent set point builds the predicted internal force", "(3.38), (3.39)",
               f"h_int,ss = V# (J^T)# Kp q~_ss = {_fmt(c.predicted)}", f"V# h = {_fmt(c.measured)}",
               f"1e-3 of max|h_int| ({tol:.2g})", bool(c.max_abs <= tol),
               notes=f"set point {1e3 * SHORTEN:.0f} mm shorter than the box; at rest (max |qdot| "
                     f"{run.rest.speed:.1g}); deviation {c.max_abs:.2g}",
               data=dict(x=run.loop.state(), h=run.loop.measured_h(), q_d=run.loop.q_d, kp=run.loop.config.kp))


def claim_4a(m: Measurements) -> Row:
    pd, f = m.pd_short(), m.filtered_short()
    h_pd = pd.rest.get("h_int = V# h").measured
    h_f = f.rest.get("h_int = V# h").measured
    tol = 1e-3 * _rel(h_pd)
    ratio = np.linalg.norm(h_f[:3]) / np.linalg.norm(h_pd[:3])
    ratio_mu = np.linalg.norm(h_f[3:]) / np.linalg.norm(h_pd[3:])
    return Row("4a", "filtering: the same set point builds no internal force", "(3.40) + extension, (3.43)",
               "h_int,ss = 0", f"V# h = {_fmt(h_f, 3)}; filtered/PD: force {ratio:.2g}, moment {ratio_mu:.2g}",
               f"1e-3 of the PD law's max|h_int| ({tol:.2g})", bool(_rel(h_f) <= tol),
               notes="dynamically consistent null-space term (default); same station, same set point as 3",
               data=dict(h_int_pd=h_pd, h_int_filtered=h_f, x=f.loop.state(), h=f.loop.measured_h(),
                         q_d=f.loop.q_d, kp=f.loop.config.kp, ratio=ratio))


def claim_4b(m: Measurements) -> Row:
    f = m.filtered_short()
    cw, cn = f.rest.get("W (J^T)# Kp q~"), f.rest.get("N Kp q~")
    kp_q = _rel(f.rest.kp_q_tilde)
    tol = 1e-3 * kp_q
    return Row("4b", "filtering: the rest state satisfies (3.43) though Kp q~ does not vanish", "(3.43)",
               "W (J^T)#_M Kp q~_ss = 0 and N_M Kp q~_ss = 0",
               f"max|W (J^T)# Kp q~| = {cw.max_abs:.2g} N / N m, max|N Kp q~| = {cn.max_abs:.2g} N m "
               f"(max|Kp q~| = {kp_q:.3g} N m)", f"1e-3 of max|Kp q~| ({tol:.2g})",
               bool(cw.max_abs <= tol and cn.max_abs <= tol),
               data=dict(x=f.loop.state(), q_d=f.loop.q_d, kp=f.loop.config.kp))


# ---------------------------------------------------------------------------
# Claim 5: V and the power balance


def claim_5a(m: Measurements) -> Row:
    f1, f2 = m.filtered_short(), m.filtered_short_half_step()
    s1, s2 = f1.loop.lyapunov(f1.logs), f2.loop.lyapunov(f2.logs)
    inc = max(s1.balance_V.max_increase_relative, s2.balance_V.max_increase_relative)
    sat = max(f1.logs["saturated"].max(), f2.logs["saturated"].max())
    return Row("5a", "V(t) is non-increasing", "(3.44), (3.48)",
               "V[k+1] <= V[k] (constant q_d, no saturation)",
               f"max increase / total drop = {inc:.2g} (T = 1 ms over 2 s, 0.5 ms over 0.5 s); V {s1.V[0]:.4g} -> "
               f"{s1.V[-1]:.4g} J", "1e-9 of the drop", bool(inc <= 1e-9 and sat == 0),
               notes=f"filtered law, inconsistent set point of 3/4; saturated samples: {int(sat)}",
               data=dict(t=s1.t, V=s1.V, D=s1.dissipation, t2=s2.t, V2=s2.V, D2=s2.dissipation))


def claim_5b(m: Measurements) -> Row:
    f1, f2 = m.filtered_short(), m.filtered_short_half_step()
    s1, s2 = f1.loop.lyapunov(f1.logs), f2.loop.lyapunov(f2.logs)
    horizon = s2.t[-1]
    keep = s1.t <= horizon + 1e-12
    r1 = power_balance(s1.t[keep], s1.V[keep], s1.dissipation[keep]).worst_relative
    r2 = s2.balance_V.worst_relative
    ratio = r2 / r1
    return Row("5b", "dV/dt = -qdot^T Kd qdot, residual first order in T", "(3.48)",
               "worst |dV/dt + qdot^T Kd qdot| / max(qdot^T Kd qdot) halves with T (ratio 0.5)",
               f"{r1:.3g} at 1 ms, {r2:.3g} at 0.5 ms: ratio {ratio:.3f}", "ratio 0.5 +- 0.1",
               bool(abs(ratio - 0.5) <= 0.1),
               notes=f"first {horizon:.1f} s of both runs (the transient); dV/dt by finite differences of V",
               data=dict(r1=r1, r2=r2))


# ---------------------------------------------------------------------------
# Claims 6, 7: gravity estimates


def claim_6a(m: Measurements) -> Row:
    run = m.mass_error()
    c = run.rest.get("W (J^T)# Kp q~")
    tol = 1e-3 * _rel(c.predicted)
    dz = run.loop.plant.EvalBodyPoseInWorld(run.loop.plant_context, run.loop.parts.object_body).translation()[2] \
        - run.loop.parts.config.object.X_WO.GetDeterministicValue().translation()[2]
    return Row("6a", "object-mass error moves the equilibrium", "(3.52), (3.53)",
               f"W (J^T)# Kp q~_ss = g_o - g^_o = {_fmt(c.predicted)}", f"{_fmt(c.measured)}",
               f"1e-3 of max|g_o - g^_o| ({tol:.2g})", bool(c.max_abs <= tol),
               notes=f"m^ = 0.5 m; the box sits {1e3 * -dz:.2f} mm lower",
               data=dict(x=run.loop.state(), q_d=run.loop.q_d, kp=run.loop.config.kp, factor=0.5,
                         mass=run.loop.parts.config.object.mass))


def claim_6b(m: Measurements) -> Row:
    run = m.mass_error()
    c = run.rest.get("h_int = V# h")
    tol = 1e-3 * 0.5 * run.loop.parts.g_o()[2]
    return Row("6b", "object-mass error: still no internal force", "(3.53)", "h_int,ss = 0",
               f"V# h = {_fmt(c.measured, 3)}", f"1e-3 of max|g_o - g^_o| ({tol:.2g})", bool(c.max_abs <= tol),
               data=dict(x=run.loop.state(), h=run.loop.measured_h()))


def claim_6c(m: Measurements) -> Row:
    run = m.mass_error()
    s = run.loop.lyapunov(run.logs)
    return Row("6c", "with g^_o, V_o is the Lyapunov function", "(3.56), (3.57)",
               "V_o non-increasing; dV_o/dt = -qdot^T Kd qdot",
               f"V_o max increase / drop = {s.balance_V_o.max_increase_relative:.2g}; power-balance residual "
               f"{s.balance_V_o.worst_relative:.3g} with V_o, {s.balance_V.worst_relative:.3g} with V",
               "1e-9 of the drop", bool(s.balance_V_o.max_increase_relative <= 1e-9),
               notes="V alone misses the balance by the work of the unmodelled weight; V_o closes it to the "
                     "integrator's first-order residual",
               data=dict(inc=s.balance_V_o.max_increase_relative, res_Vo=s.balance_V_o.worst_relative,
                         res_V=s.balance_V.worst_relative))


def claim_7(m: Measurements) -> Row:
    run = m.arm_error("dynamic")
    c = run.rest.get("h_int = V# h")
    tol = 1e-3 * _rel(c.predicted)
    return Row("7", "arm-gravity error builds the predicted internal force", "(3.59)",
               f"h_int,ss = -V# (J^T)#_M (g - g^) = {_fmt(c.predicted)}", f"V# h = {_fmt(c.measured)}",
               f"1e-3 of max|h_int| ({tol:.2g})", bool(c.max_abs <= tol),
               notes="g^ = 0.95 g (arms). Sign per method.md: the scanned chapter line's opposite sign "
                     f"(+V# (J^T)# (g - g^) = {_fmt(-c.predicted, 3)}) is contradicted by the measurement",
               data=dict(x=run.loop.state(), h=run.loop.measured_h(), factor=0.95))


# ---------------------------------------------------------------------------
# Claim 8: the internal-force loop


def claim_8a(m: Measurements) -> Row:
    worst, parts, data = 0.0, [], []
    for name, hd in m.force_set_points():
        run = m.force_loop(hd, k_f=0.5, a=0.0, duration=0.5, log_period=0.01)
        c = run.rest.get("h_int = V# h")
        err = float(np.abs(c.measured - hd).max()) / np.linalg.norm(hd)
        worst = max(worst, err)
        parts.append(f"{name}: {_fmt(c.measured, 4)}")
        data.append((hd, run.loop.state(), run.loop.measured_h(), bool(run.logs["saturated"].max() > 0)))
    return Row("8a", "force loop regulates the internal force", "(3.61), (3.63)",
               "h_int,ss = h_int,d for every set point", "; ".join(parts),
               "1 % of |h_int,d|", bool(worst <= 0.01),
               notes=f"K_F = 0.5, no filter, 0.5 s each; worst max|h_int - h_int,d| / |h_int,d| = {worst:.2g}",
               data=dict(cases=data))


def _bound_row(m, a, lo, hi, claim):
    b = m.largest_stable_gain(a, lo, hi)
    predicted = (1 + a) / (1 - a)
    est = b["estimate"]
    tol = 0.03 * predicted
    label = "K_F < 1" if a == 0 else f"K_F < (1 + a)/(1 - a) = {predicted:g} (a = {a})"
    return Row(claim, f"force-loop stability bound {'without' if a == 0 else 'with'} the low-pass",
               "(3.61) with a one-sample-old reading (method.md section 5)",
               label, f"largest stable K_F in [{b['low']:.4g}, {b['high']:.4g}] (bisection, "
                      f"{len(b['history'])} kicked {int(round(1000 * 0.25))} ms runs)",
               f"3 % ({tol:.2g})", bool(abs(est - predicted) <= tol),
               notes="stable: the force error's late peak below its early peak, no saturation; "
                     "the chapter states no bound",
               data=dict(low=b["low"], high=b["high"], a=a,
                         history=[(r["k_f"], r["ratio"], r["stable"]) for r in b["history"]]))


def claim_8b(m: Measurements) -> Row:
    return _bound_row(m, 0.0, 0.5, 1.5, "8b")


def claim_8c(m: Measurements) -> Row:
    return _bound_row(m, 0.8, 6.0, 12.0, "8c")


def _eigen_row(m, k_f, a, claim):
    lin = m.force_linearization(k_f, a)
    predicted = a - (1 - a) * k_f
    near = lin.eigenvalues_near(predicted, 6)
    dev = float(np.abs(near - predicted).max())
    tol = 0.05 * (1 - a) * k_f
    others = lin.eigenvalues[np.argsort(np.abs(lin.eigenvalues - predicted))[6:]]
    return Row(claim, f"force channel eigenvalue (K_F = {k_f:g}, a = {a:g})",
               "(3.61), linearised with the sensor" + (" and filter" if a else "") + " state",
               f"6 eigenvalues at a - (1 - a) K_F = {predicted:.4g}",
               f"{_fmt(np.sort(near.real), 4)} (max |imag| {np.abs(near.imag).max():.1g})",
               f"5 % of (1 - a) K_F ({tol:.2g})", bool(dev <= tol),
               notes=f"{lin.A.shape[0]} states (plant 28, controller h_f 6, wrist reading 12); next nearest "
                     f"eigenvalue {others[0]:.3g}; spectral radius {lin.spectral_radius:.5f}; the spread is the "
                     "SAP weld's compliance (the force reaches its rigid value over ~2 steps)",
               data=dict(eigenvalues=lin.eigenvalues, predicted=predicted, k_f=k_f, a=a))


def claim_8d(m: Measurements) -> Row:
    return _eigen_row(m, 0.5, 0.0, "8d")


def claim_8e(m: Measurements) -> Row:
    return _eigen_row(m, 3.0, 0.8, "8e")


def claim_8f(m: Measurements) -> Row:
    """The chapter's (3.63) as it states it: h_int -> h_int,d for any K_F."""
    u = m.grasp_axis
    hd = np.r_[10.0 * u, 0.5 * u]
    run = m.force_loop(hd, k_f=1.5, a=0.0, duration=0.2)
    t, h_int = run.loop.h_int_log(run.logs)
    err = float(np.linalg.norm(h_int[-1] - hd)) if len(h_int) else float("inf")
    sat = bool(run.logs["saturated"].max() > 0)
    return Row("8f", "the chapter's force loop for any gain (K_F = 1.5)", "(3.63) as stated in the chapter",
               "h_int -> h_int,d (no bound on K_F)",
               f"|h_int - h_int,d| = {err:.3g} N after 0.2 s, torques saturated: {sat}",
               "1 % of |h_int,d|", bool(err <= 0.01 * np.linalg.norm(hd)),
               disagreement="the chapter omits the bound: with the one-sample-old wrist reading the force "
                            "channel is h_int[k+1] = const - K_F h_int[k], unstable for K_F >= 1 (8b, 8d)",
               data=dict(err=err, saturated=sat, hd=hd))


# ---------------------------------------------------------------------------
# Claim 9: external disturbance


def _object_displacement(run):
    loop = run.loop
    X = loop.plant.EvalBodyPoseInWorld(loop.plant_context, loop.parts.object_body)
    X0 = loop.parts.config.object.X_WO.GetDeterministicValue()
    aa = (X.rotation() @ X0.rotation().inverse()).ToAngleAxis()
    return np.r_[X.translation() - X0.translation(), aa.axis() * aa.angle()]


def claim_9a(m: Measurements) -> Row:
    f = m.disturbance("filtered")
    c = f.rest.get("W (J^T)# Kp q~")
    tol = 1e-3 * _rel(W_EXT)
    return Row("9a", "filtering keeps the full reaction to an external wrench", "(3.40), (3.43) with w_ext",
               f"W (J^T)# Kp q~_ss = -w_ext = {_fmt(-W_EXT)}", f"{_fmt(c.measured)}",
               f"1e-3 of max|w_ext| ({tol:.2g})", bool(c.max_abs <= tol),
               notes="w_ext applied to the box at its centre of mass; the filter removes only the internal part",
               data=dict(x=f.loop.state(), q_d=f.loop.q_d, kp=f.loop.config.kp, w_ext=W_EXT))


def claim_9b(m: Measurements) -> Row:
    pd, f = m.disturbance("pd"), m.disturbance("filtered")
    d_pd, d_f = _object_displacement(pd), _object_displacement(f)
    rel = float(np.linalg.norm(d_f - d_pd) / np.linalg.norm(d_pd))
    h_pd = pd.rest.get("h_int = V# h").measured
    return Row("9b", "steady error under the wrench: filtered = PD", "(3.38) vs (3.40) at rest",
               "same rest configuration (both: Kp q~ in range(J^T), W (J^T)# Kp q~ = -w_ext)",
               f"box displacement PD {_fmt(1e3 * d_pd[:3], 4)} mm / {_fmt(1e3 * d_pd[3:], 3)} mrad, filtered "
               f"{_fmt(1e3 * d_f[:3], 4)} mm / {_fmt(1e3 * d_f[3:], 3)} mrad", "1 % relative",
               bool(rel <= 0.01),
               notes=f"relative difference {rel:.2g}; the PD law's rest state also squeezes: h_int = {_fmt(h_pd, 3)}",
               data=dict(d_pd=d_pd, d_f=d_f, rel=rel))


# ---------------------------------------------------------------------------
# Claim 10: local asymptotic stability


def claim_10(m: Measurements) -> Row:
    lin = m.filtered_short_linearization()
    cert = lyapunov_certificate(lin.A)
    return Row("10", "local asymptotic stability at the rest state of 4", "(3.44)-(3.48), LaSalle",
               "spectral radius < 1; P = P^T > 0 solves A^T P A - P + Q = 0",
               f"spectral radius {lin.spectral_radius:.6f}; P~ eigenvalues in [{cert.P_min_eig:.3g}, "
               f"{cert.P_max_eig:.3g}], residual {cert.residual:.1g}", "certified", cert.certified,
               notes=f"{lin.A.shape[0]} states (plant 28, wrist reading 12), {lin.method}; one plant step per "
                     f"evaluation ({lin.steps_per_evaluation:.6f}); RealDiscreteLyapunovEquation in balanced "
                     "coordinates",
               data=dict(eigenvalues=lin.eigenvalues, A=lin.A, rho=lin.spectral_radius, P_min=cert.P_min_eig,
                         certified=cert.certified))


# ---------------------------------------------------------------------------
# Claim 11: beyond the chapter


def claim_11a(m: Measurements) -> Row:
    lin = m.none_short_linearization()
    n1 = lin.count_near(1.0, 1e-6)
    cert = lyapunov_certificate(lin.A)
    return Row("11a", "pure (3.40) on the 14-joint arms: no isolated rest state", "(3.40), method.md section 5",
               "chapter: asymptotically stable (square J)", f"{n1} eigenvalues within 1e-6 of 1 "
               f"({_fmt(lin.eigenvalues[:n1].real, 12)}); certificate: {'yes' if cert.certified else 'no'}",
               "no eigenvalue within 1e-6 of 1", n1 == 0,
               disagreement="the chapter's J is square; with 7-joint arms the pure law has no stiffness along the "
                            "two self-motions, so its rest set is a 2-dimensional continuum (method.md predicts "
                            "these two eigenvalues at 1); with the null-space term (10) they move inside the circle",
               data=dict(eigenvalues=lin.eigenvalues, count=n1))


def _equilibrium_family_tangent(m, run):
    """T (14x2): tangent of the 2-dimensional family of task equilibria of the
    pure law at the run's state: closed chain C(q) qdot = 0 and
    d/dt [W (J^T)#_E (Kp q~ - (g - g^))] = 0 (finite differences)."""
    loop = run.loop
    cfg, est, model = loop.config, loop.estimate, loop.parts.control_model
    kp = np.asarray(cfg.kp)
    f = 1.0 - cfg.arm_gravity_factor

    def F(q):
        A = grasp_algebra(model, q, est.p_G1Ocm_G1)
        return A.W @ A.JtT_E @ (kp * (loop.q_d - q) - f * A.g)

    q = loop.state()[:14]
    A = grasp_algebra(model, q, est.p_G1Ocm_G1)
    J1, J2 = A.J[:6, :7], A.J[6:, 7:]
    C = np.zeros((6, 14))  # hand 2's pose relative to hand 1 held: v2 - v1 - w1 x (p2 - p1) = 0, w2 - w1 = 0
    C[:3, :7] = -J1[:3] + skew(A.p_W2 - A.p_W1) @ J1[3:]
    C[:3, 7:] = J2[:3]
    C[3:, :7] = -J1[3:]
    C[3:, 7:] = J2[3:]
    dF = np.column_stack([(F(q + 1e-6 * e) - F(q - 1e-6 * e)) / 2e-6 for e in np.eye(14)])
    return np.linalg.svd(np.vstack([C, dF]))[2][12:].T, A


def claim_11b(m: Measurements) -> Row:
    run = m.arm_error("none")
    loop = run.loop
    T, A = _equilibrium_family_tangent(m, run)
    kd = np.asarray(loop.config.kd)
    dg_hat = (loop.config.arm_gravity_factor - 1.0) * A.g  # g^ - g
    Z = A.Z
    sdot = np.linalg.solve(Z.T @ (kd[:, None] * T), Z.T @ dg_hat)
    qdot_pred = T @ sdot
    qdot = loop.state()[14:]
    rel = float(np.linalg.norm(qdot - qdot_pred) / np.linalg.norm(qdot_pred))
    s = (run.logs["x"][:, :14] - m.q0) @ grasp_algebra(m.model, m.q0, loop.estimate.p_G1Ocm_G1).Z
    return Row("11b", "pure (3.40) with an arm-gravity error: the elbows keep sliding", "method.md section 5",
               "no rest state: quasi-static sliding qdot = T (Z^T Kd T)^-1 Z^T (g^ - g) "
               f"(|qdot| = {np.linalg.norm(qdot_pred):.3g} rad/s)",
               f"|qdot| = {np.linalg.norm(qdot):.3g} rad/s after 3 s (self-motion coordinates "
               f"{_fmt(s[-1], 3)} rad, still moving)", "1 % relative", bool(rel <= 0.01),
               notes=f"g^ = 0.95 g; deviation {rel:.2g}. Z: null(J); T: tangent of the task-equilibrium family. "
                     "With the null-space term the same error leaves a rest state (11c)",
               data=dict(qdot=qdot, qdot_pred=qdot_pred, t=run.logs["t"], s=s))


def claim_11c(m: Measurements) -> Row:
    run = m.arm_error("dynamic")
    c = run.rest.get("N Kp q~")
    tol = 1e-3 * _rel(c.predicted)
    s = (run.logs["x"][:, :14] - m.q0) @ grasp_algebra(m.model, m.q0, run.loop.estimate.p_G1Ocm_G1).Z
    return Row("11c", "null-space term: the elbows sag and stop", "method.md section 5, (3.59)",
               f"rest with N_M Kp q~_ss = N_M (g - g^) (max {_rel(c.predicted):.3g} N m)",
               f"max |qdot| = {run.rest.speed:.2g} rad/s; max|N Kp q~ - N (g - g^)| = {c.max_abs:.2g} N m",
               f"1e-3 of max|N (g - g^)| ({tol:.2g})", bool(c.max_abs <= tol and run.rest.speed < 1e-5),
               notes=f"self-motion coordinates settle at {_fmt(s[-1], 3)} rad",
               data=dict(x=run.loop.state(), q_d=run.loop.q_d, t=run.logs["t"], s=s))


def claim_11d(m: Measurements) -> Row:
    r = m.null_space_step("euclidean")
    pred = r["dh_int_rigid"]
    dev = float(np.abs(r["dh_int"] - pred).max())
    tol = 0.02 * _rel(pred)
    return Row("11d", "Euclidean N: a null-space torque step builds internal force at once",
               "method.md section 5 (extension)",
               f"rigid grasp: V# (J M^-1 J^T + W^T M_o^-1 W)^-1 J M^-1 tau_n = {_fmt(pred, 3)} "
               f"(|f| = {np.linalg.norm(pred[:3]):.3g} N)",
               f"after one step {_fmt(r['dh_int'], 3)} (|f| = {np.linalg.norm(r['dh_int'][:3]):.3g} N)",
               f"2 % of max ({tol:.2g})", bool(dev <= tol),
               notes=f"tau_n: {NULL_TORQUE:g} N m along arm 1's self-motion (J tau_n = 0). method.md's figure "
                     f"(~20 N after one step for a 10 N m null-space torque) is not reproduced: on this station no "
                     f"{NULL_TORQUE:g} N m Euclidean null-space torque can build more than {r['force_bound']:.2f} N "
                     "at once (rigid-body bound)",
               data=dict(dh_int=r["dh_int"], tau_n=r["tau_n"], q=r["q"], force_bound=r["force_bound"]))


def claim_11e(m: Measurements) -> Row:
    r, e = m.null_space_step("dynamic"), m.null_space_step("euclidean")
    tol = 1e-4 * _rel(e["dh_int"])
    return Row("11e", "dynamically consistent N: no internal force from the step", "method.md section 5 (extension)",
               "J M^-1 tau_n = 0: internal force 0 after one step",
               f"{_fmt(r['dh_int'], 2)} (Euclidean: max {_rel(e['dh_int']):.3g})",
               f"1e-4 of the Euclidean value ({tol:.2g})", bool(_rel(r["dh_int"]) <= tol),
               notes="tau_n = M z / |M z| * 10 N m, z arm 1's self-motion; measured against the same step "
                     "without the torque",
               data=dict(dh_int=r["dh_int"], tau_n=r["tau_n"], q=r["q"]))


def claim_11f(m: Measurements) -> Row:
    r, e = m.null_space_step("dynamic"), m.null_space_step("euclidean")
    peak_d = float(np.linalg.norm(r["transient"][:, :3], axis=1).max())
    peak_e = float(np.linalg.norm(e["transient"][:, :3], axis=1).max())
    dec = r["decomposition"]
    rigid = dec["task term J^T W# W (J^T)# Kp q~"] + dec["null-space term N Kp q~"] + dec["damping -Kd qdot"]
    explained = float(np.linalg.norm(rigid - r["h_int_50"]) / np.linalg.norm(r["h_int_50"]))
    return Row("11f", "dynamically consistent N: transient internal force during the motion",
               "method.md section 5 (extension)",
               "method.md: the dynamically consistent pair removes the transient coupling",
               f"peak |f_int| over 200 ms: {peak_d:.3g} N (dynamic) vs {peak_e:.3g} N (Euclidean)",
               "10 % of the Euclidean peak", bool(peak_d <= 0.1 * peak_e),
               disagreement="it removes the null-space term's own coupling (rigid-body decomposition at 50 ms: "
                            f"N term {_fmt(dec['null-space term N Kp q~'], 1)}), but once the self-motion has "
                            "speed the unfiltered damping -Kd qdot "
                            f"({np.linalg.norm(dec['damping -Kd qdot'][:3]):.2g} N) and the task term "
                            f"({np.linalg.norm(dec['task term J^T W# W (J^T)# Kp q~'][:3]):.2g} N; the "
                            "kinetostatic filter is a static result) accelerate the hands in ways the rigid box "
                            f"does not follow; the decomposition explains the measurement to {explained:.1%}",
               data=dict(peak_d=peak_d, peak_e=peak_e, explained=explained, t=r["t"],
                         transient_d=r["transient"], transient_e=e["transient"]))


def claim_11g(m: Measurements) -> Row:
    u = m.grasp_axis
    hd = np.r_[10.0 * u, 0.5 * u]
    k_f, factor = 0.5, 0.95
    p = m.force_loop(hd, k_f=k_f, duration=0.6, arm_gravity_factor=factor, log_period=0.01)
    i = m.force_loop(hd, k_f=k_f, duration=0.6, arm_gravity_factor=factor, integral_gain=50.0, log_period=0.01)
    cp = p.rest.get("h_int = V# h")  # predicted h_int,d + b / (1 + K_F)
    bias_pred = cp.predicted - hd
    bias_p = cp.measured - hd
    bias_i = i.rest.get("h_int = V# h").measured - hd
    tol_p = 0.02
    tol_i = 0.01 * np.linalg.norm(hd)
    ok = bool(np.abs(bias_p - bias_pred).max() <= tol_p and np.abs(bias_i).max() <= tol_i)
    return Row("11g", "integral action removes the (3.59) bias of the proportional loop",
               "(3.59), (3.61) + integral [extension]",
               f"K_F = 0.5: bias (1 + K_F)^-1 V# (J^T)#_M (g^ - g) = {_fmt(bias_pred, 3)}; K_I = 50/s: 0",
               f"bias {_fmt(bias_p, 3)}; with K_I: {_fmt(bias_i, 2)}",
               f"{tol_p} N / N m; with K_I 1 % of |h_int,d| ({tol_i:.2g})", ok,
               notes="g^ = 0.95 g, h_int,d = 10 N squeeze + 0.5 N m twist, 0.6 s",
               data=dict(bias_p=bias_p, bias_i=bias_i, x=p.loop.state(), hd=hd, k_f=k_f, factor=factor))


CLAIMS = [
    claim_1a, claim_1b, claim_1c, claim_1d, claim_2a, claim_2b, claim_3, claim_4a, claim_4b, claim_5a, claim_5b,
    claim_6a, claim_6b, claim_6c, claim_7, claim_8a, claim_8b, claim_8c, claim_8d, claim_8e, claim_8f,
    claim_9a, claim_9b, claim_10, claim_11a, claim_11b, claim_11c, claim_11d, claim_11e, claim_11f, claim_11g,
]


# ---------------------------------------------------------------------------
# Report


def _md(text) -> str:
    return str(text).replace("|", "\\|")


def format_table(rows) -> str:
    """A plain-text table (claim, predicted, measured, verdict)."""
    lines = []
    for r in rows:
        lines.append(f"{r.claim:4s} {r.verdict[:9]:9s} {r.title}")
        lines.append(f"       predicted: {r.predicted}")
        lines.append(f"       measured:  {r.measured}   (tolerance {r.tolerance})")
    return "\n".join(lines)


def write_report(rows, out_dir, plots=(), total_time=None, header_notes=(), report_path=None) -> Path:
    """Writes the report to report_path (default out_dir/REPRODUCTION.md), the
    plots referenced relative to it."""
    import os
    from importlib.metadata import PackageNotFoundError, version

    try:
        drake_version = version("drake")
    except PackageNotFoundError:
        drake_version = "?"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = Path(report_path) if report_path is not None else out_dir / "REPRODUCTION.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    agree = sum(r.passed for r in rows)
    lines = [
        "# Reproduction of the chapter's claims",
        "",
        "Generated by `dualarm_drake.analysis.reproduce.run_all` (`dualarm reproduce --out DIR`). Every row is measured in a",
        "Drake Simulator run of the station (`MakeDualArmStation`: discrete SAP plant, 1 ms, wrist wrench sensor)",
        "with the KinetostaticFilterController and a constant set point, or (claims 1-2) of the ClikIntegrator",
        "alone; the prediction is the formula of method.md evaluated at the measured state. Rows that disagree",
        "with the chapter (or with method.md) say why; nothing is tuned to agree.",
        "",
        f"drake {drake_version}; {agree} of {len(rows)} rows agree"
        + (f"; run time {total_time:.0f} s." if total_time is not None else "."),
        "",
        "Verdict: *agrees* when |measured - predicted| is within the stated tolerance; *DISAGREES* otherwise,",
        "with the reason found (see \"Rows that disagree\"). Where the chapter and method.md differ, the",
        "prediction is method.md's and the row says what the chapter's statement would give; rows 8f and 11a",
        "test the chapter's statement itself. Regenerate this file with",
        "`python -c \"from dualarm_drake.analysis.reproduce import run_all; run_all('reproduction', "
        "report_path='REPRODUCTION.md')\"` from the repository root.",
        "",
    ]
    lines += list(header_notes)
    lines += ["", "| claim | equation | predicted | measured | tolerance | verdict |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.claim} {_md(r.title)} | {_md(r.equation)} | {_md(r.predicted)} | {_md(r.measured)} | "
                     f"{_md(r.tolerance)} | {_md('agrees' if r.passed else 'DISAGREES')} |")
    lines += ["", "## Notes per row", ""]
    for r in rows:
        text = r.notes
        if r.disagreement and not r.passed:
            text = (text + " " if text else "") + f"**Disagreement:** {r.disagreement}."
        if text:
            lines.append(f"- **{r.claim}** {text}")
    disagreements = [r for r in rows if not r.passed]
    lines += ["", "## Rows that disagree", ""]
    if disagreements:
        for r in disagreements:
            lines.append(f"- **{r.claim} {r.title}**: predicted {r.predicted}; measured {r.measured}. "
                         f"{r.disagreement}.")
    else:
        lines.append("None.")
    lines += [
        "",
        "## How the loop is linearised",
        "",
        "Drake's `Linearize` needs AutoDiffXd in every LeafSystem and a plant with `use_sampled_output_ports=False`;",
        "the station's wrist wrench sensor and the controller are double-only, and with unsampled ports the force",
        "loop is an algebraic loop. So the closed loop is linearised as the discrete-time system it is: central",
        "finite differences of its one-step map, each evaluation a Drake Simulator advanced by one period (1 ms) from",
        "a perturbed copy of the rest context (`dualarm_drake.analysis.analysis.linearize_step_map`). The state includes the",
        "plant's [q; v] (28), the controller's discrete state (the force loop's filter h_f) and the wrist reading",
        "h (12, the plant's sampled output, perturbed through an offset before the controller). The Lyapunov",
        "certificate is `pydrake.math.RealDiscreteLyapunovEquation` in balanced coordinates.",
    ]
    if plots:
        lines += ["", "## Plots", ""]
        for title, p in plots:
            rel = Path(os.path.relpath(Path(p).resolve(), path.parent.resolve())).as_posix()
            lines += [f"### {title}", "", f"![{title}]({rel})", ""]
    lines += ["", "## Run time per row", "", "(a run shared between rows counts toward the first row that uses it)", ""]
    lines += [f"- {r.claim}: {r.wall_time:.1f} s" for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def make_plots(m: Measurements, rows, out_dir) -> list:
    """The report's figures (PNG, dpi 80); returns (title, path) pairs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    by = {r.claim: r for r in rows}
    plots = []

    def save(fig, name, title):
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=80)
        plt.close(fig)
        plots.append((title, path))

    if "1a" in by and "1b" in by:
        fig, ax = plt.subplots(1, 2, figsize=(8, 3))
        d = by["1a"].data
        for b, name in enumerate(("e_a pos", "e_a rot", "e_r pos", "e_r rot")):
            ax[0].semilogy(d["t"], d["norms"][:, b], label=f"{name} (k = {d['k'][b]:g})")
        ax[0].set_xlabel("t [s]")
        ax[0].set_ylabel("|e| block")
        ax[0].legend(fontsize=7)
        ax[0].set_title("1a: CLIK error decay", fontsize=9)
        d = by["1b"].data
        ax[1].semilogy(d["t"], d["e_open"] + 1e-16, label="K = 0 (open loop)")
        ax[1].semilogy(d["t"], d["e_closed"] + 1e-16, label="K = 50")
        ax[1].set_ylim(1e-7, None)
        ax[1].set_xlabel("t [s]")
        ax[1].set_ylabel("|e|")
        ax[1].legend(fontsize=7)
        ax[1].set_title("1b-1c: drift vs closed loop", fontsize=9)
        save(fig, "clik.png", "Claims 1a-1c: CLIK errors")

    pd, f = m.pd_short(), m.filtered_short()
    fig, ax = plt.subplots(1, 2, figsize=(8, 3), sharex=True)
    for run, style, name in ((pd, "-", "PD (3.38)"), (f, "--", "filtered (3.40)")):
        t, h = run.loop.h_int_log(run.logs, every=5 if run is f else 1)
        ax[0].plot(t, np.linalg.norm(h[:, :3], axis=1), style, label=name)
        ax[1].plot(t, np.linalg.norm(h[:, 3:], axis=1), style, label=name)
    ax[0].set_ylabel("|f_int| [N]")
    ax[1].set_ylabel("|mu_int| [N m]")
    for a in ax:
        a.set_xlabel("t [s]")
        a.legend(fontsize=7)
    fig.suptitle(f"3-4: set point {1e3 * SHORTEN:.0f} mm shorter than the box", fontsize=9)
    save(fig, "internal_force.png", "Claims 3-4: internal force, PD vs filtered")

    if "5a" in by:
        d = by["5a"].data
        fig, ax = plt.subplots(1, 2, figsize=(8, 3))
        ax[0].plot(d["t"], d["V"], label="T = 1 ms")
        ax[0].plot(d["t2"], d["V2"], "--", label="T = 0.5 ms")
        ax[0].set_xlabel("t [s]")
        ax[0].set_ylabel("V [J]")
        ax[0].legend(fontsize=7)
        ax[0].set_title("5a: V (3.44)", fontsize=9)
        keep = d["t"] <= 0.5
        ax[1].plot(d["t"][keep][1:], np.diff(d["V"][keep]) / np.diff(d["t"][keep]), label="dV/dt")
        ax[1].plot(d["t"][keep], -d["D"][keep], "--", label="-qdot^T Kd qdot")
        ax[1].set_xlabel("t [s]")
        ax[1].set_ylabel("[W]")
        ax[1].legend(fontsize=7)
        ax[1].set_title("5b: power balance (3.48)", fontsize=9)
        save(fig, "lyapunov.png", "Claim 5: Lyapunov function and power balance")

    fig, ax = plt.subplots(1, 2, figsize=(8, 3))
    for name, hd in m.force_set_points():
        run = m.force_loop(hd, k_f=0.5, a=0.0, duration=0.5, log_period=0.01)
        t, h = run.loop.h_int_log(run.logs)
        ax[0].plot(t, np.linalg.norm(h - hd, axis=1) / np.linalg.norm(hd) + 1e-12, label=name[:22])
    ax[0].set_yscale("log")
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel("|h_int - h_int,d| / |h_int,d|")
    ax[0].legend(fontsize=6)
    ax[0].set_title("8a: force loop, K_F = 0.5", fontsize=9)
    for a, style in ((0.0, "o"), (0.8, "s")):
        key = ("bisection", a, 0.5 if a == 0 else 6.0, 1.5 if a == 0 else 12.0)
        if key in m._cache:
            hist = m._cache[key]["history"]
            k = np.array([h["k_f"] for h in hist])
            ratio = np.array([h["ratio"] for h in hist])
            ax[1].semilogy(k / ((1 + a) / (1 - a)), ratio, style, label=f"a = {a:g}")
    ax[1].axvline(1.0, color="k", lw=0.5)
    ax[1].axhline(1.0, color="k", lw=0.5)
    ax[1].set_xlabel("K_F / predicted bound")
    ax[1].set_ylabel("late / early error peak")
    ax[1].legend(fontsize=7)
    ax[1].set_title("8b-8c: bisection runs", fontsize=9)
    save(fig, "force_loop.png", "Claim 8: internal-force loop")

    if "10" in by and "11a" in by:
        fig, ax = plt.subplots(1, 2, figsize=(8, 3.3))
        th = np.linspace(0, 2 * np.pi, 400)
        for a in ax:
            a.plot(np.cos(th), np.sin(th), "k-", lw=0.5)
        for r, style, name in ((by["10"], "x", "with null-space term (10)"), (by["11a"], "+", "pure (3.40) (11a)")):
            ev = r.data["eigenvalues"]
            ax[0].plot(ev.real, ev.imag, style, label=name)
            ax[1].plot(ev.real, ev.imag, style, label=name)
        ax[0].set_aspect("equal")
        ax[0].legend(fontsize=6)
        ax[1].set_xlim(0.98, 1.002)
        ax[1].set_ylim(-0.012, 0.012)
        ax[1].set_title("near 1", fontsize=9)
        fig.suptitle("10, 11a: eigenvalues of the one-step map at the rest state of 4", fontsize=9)
        save(fig, "eigenvalues.png", "Claims 10-11a: eigenvalues of the linearised loop")

    if "11b" in by and "11c" in by:
        fig, ax = plt.subplots(figsize=(5, 3))
        for r, style, name in ((by["11b"], "-", "pure (3.40)"), (by["11c"], "--", "null-space term")):
            ax.plot(r.data["t"], 1e3 * r.data["s"][:, 0], style, label=f"{name}, s1")
            ax.plot(r.data["t"], 1e3 * r.data["s"][:, 1], style, label=f"{name}, s2")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("self-motion coordinate [mrad]")
        ax.legend(fontsize=7)
        ax.set_title("11b-c: g^ = 0.95 g", fontsize=9)
        save(fig, "elbow_drift.png", "Claims 11b-c: elbows under an arm-gravity error")

    if "11f" in by:
        d = by["11f"].data
        fig, ax = plt.subplots(figsize=(5, 3))
        e = m.null_space_step("euclidean")
        ax.plot(1e3 * e["t"], np.linalg.norm(d["transient_e"][:, :3], axis=1), label="Euclidean N")
        ax.plot(1e3 * d["t"], np.linalg.norm(d["transient_d"][:, :3], axis=1), "--", label="dynamically consistent")
        ax.set_xlabel("t after the step [ms]")
        ax.set_ylabel("|f_int| change [N]")
        ax.legend(fontsize=7)
        ax.set_title(f"11d-f: {NULL_TORQUE:g} N m null-space torque step", fontsize=9)
        save(fig, "null_space_step.png", "Claims 11d-f: null-space torque step")
    return plots


def run_all(out_dir, verbose: bool = True, bisection_iterations: int = 10, report_path=None,
            measurements: Measurements | None = None) -> list:
    """Runs every claim, prints the table, writes the plots to out_dir and the
    report to report_path (default out_dir/REPRODUCTION.md; the repository's
    copy is run_all("reproduction", report_path="REPRODUCTION.md")); returns
    the rows.  `measurements` reuses the runs of an existing Measurements."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    m = measurements or Measurements(bisection_iterations=bisection_iterations, verbose=False)
    rows = []
    for claim in CLAIMS:
        t0 = time.perf_counter()
        row = claim(m)
        row.wall_time = time.perf_counter() - t0
        rows.append(row)
        if verbose:
            print(f"  [{row.claim:>3s}] {row.verdict[:9]:9s} {row.title}  ({row.wall_time:.1f} s)", flush=True)
    plots = make_plots(m, rows, out_dir)
    total = time.perf_counter() - start
    path = write_report(rows, out_dir, plots, total_time=total, report_path=report_path)
    if verbose:
        print(format_table(rows))
        print(f"{sum(r.passed for r in rows)} of {len(rows)} rows agree; {total:.0f} s; wrote {path} and "
              f"{len(plots)} plots in {out_dir}", flush=True)
    return rows


def reproduce_main(out_dir) -> int:
    """`dualarm reproduce --out DIR`: prints per-claim progress and the table,
    writes DIR/REPRODUCTION.md and its plots.  Returns 0 (the rows that
    disagree are findings, reported in the file, not failures)."""
    print(f"reproducing the chapter's claims into {out_dir} ...", flush=True)
    run_all(out_dir, verbose=True)
    return 0


__all__ = ["Row", "Measurements", "CLAIMS", "run_all", "reproduce_main", "write_report", "format_table"]

