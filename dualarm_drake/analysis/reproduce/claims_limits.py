"""What a 6-joint arm adds: its singularities and its torque limits.

Singularities (U1d, U1e): the UR3e's J_WG is square, so on its wrist set
(sin q5 = 0, dualarm_drake.station.singularities) J loses rank.
  U1d  the ClikIntegrator alone, driven through arm 1's wrist singularity: the
       damped least-squares inverse keeps |qdot| <= |v_d + K e| / (2 lambda)
       (the bound of claim 1d) and its "sigma_min" output says it entered the
       damped region (sigma_min < sigma_threshold).
  U1e  the controller's damped (J^T)# at the same configurations: the filtered
       law's task torque J^T W# W (J^T)#_lambda tau_j against the bound of
       docs/method.md section 5 (per arm 1/(2 lambda_i) in the damped region),
       and its "damped" / "sigma_min" outputs against sigma_min(J_i).

Torque limits (U12a-c): the peak commanded torque against UR's effort limits,
for PD (3.38) and the filtered law (3.40), on the shipped transports
(transport_ur3e, transport_mixed: a CLIK-driven loop of the scenario's own
sections, built here with diagram.loop.AddDualArmLoop), and a sideways
set-point step that leaves the limits.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from dualarm_drake.analysis.regulation import RegulationLoop
from dualarm_drake.analysis.reproduce.claims_clik import J_task, clik_config
from dualarm_drake.analysis.reproduce.claims_square import scenario_sections, ur3e
from dualarm_drake.analysis.reproduce.harness import Measurements, Row, state_at
from dualarm_drake.analysis.rest import grasp_algebra
from dualarm_drake.diagram.clik_alone import run_clik
from dualarm_drake.diagram.loop import AddDualArmLoop, WaypointSetPoint
from dualarm_drake.math.cooperative import CooperativeReference, CooperativeState, grasp_poses_from_task
from dualarm_drake.station.closed_chain_ik import solve_grasp_configuration
from dualarm_drake.station.singularities import ur3e_singularity_measures
from dualarm_drake.station.station import MakeDualArmStation, object_estimate_from_station

Z3 = np.zeros(3)
K_CLIK = 50.0
WRIST_SWEEP = 0.4  # rad: arm 1's q5 goes from -WRIST_SWEEP to +WRIST_SWEEP, through the wrist set q5 = 0
STEP_Y = (0.02, 0.05, 0.12)  # m: the sideways set-point steps of U12c (the box's set point moved in y)


# ---------------------------------------------------------------------------
# Singularities


def _smooth(t, T):
    s = np.clip(t / T, 0.0, 1.0)
    return 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5


def wrist_path(q0, n1, T=2.0):
    """q(t): arm 1's q5 from -WRIST_SWEEP to +WRIST_SWEEP (quintic in time over
    T s), q4 and q6 turning by +-0.3 rad with it, arm 2 still."""
    qa, qb = q0.copy(), q0.copy()
    qa[4], qb[4] = -WRIST_SWEEP, WRIST_SWEEP
    qb[3] += 0.3
    qb[5] -= 0.3
    assert n1 == 6
    return lambda t: qa + _smooth(t, T) * (qb - qa)


def _rotation_rate(R_plus, R_minus, h):
    """omega (world) with R(t + h) = Rot(omega 2h) R(t - h)."""
    aa = RotationMatrix(R_plus @ R_minus.T).ToAngleAxis()
    return aa.axis() * aa.angle() / (2 * h)


def wrist_reference(model, path, h=1e-4):
    """The task reference of `path` (poses at q(t)); v_ad by central differences;
    the relative rates zero (the relative pose changes slowly: the CLIK's K e takes it)."""
    context = model.CreateDefaultContext()

    def task_state(q):  # state_at with one context
        model.plant.SetPositions(context, q)
        k = model.calc(context, with_dynamics=False)
        return CooperativeState.from_grasp_poses(k.X_WG1.translation(), k.X_WG1.rotation().matrix(),
                                                 k.X_WG2.translation(), k.X_WG2.rotation().matrix())

    def ref(t):
        s, sp, sm = task_state(path(t)), task_state(path(t + h)), task_state(path(t - h))
        v = np.r_[(sp.p_a - sm.p_a) / (2 * h), _rotation_rate(sp.R_a, sm.R_a, h)]
        return CooperativeReference(p_ad=s.p_a, R_ad=s.R_a, v_ad=v, p_rd_a=s.p_r_a, R_rd1=s.R_r1,
                                    pdot_rd_a=Z3, omega_rd1=Z3)
    return ref


def wrist_clik(m: Measurements) -> dict:
    """The CLIK alone (K = 50, damped) through arm 1's wrist singularity on dual_ur3e (3 s)."""
    def make():
        sm = ur3e(m)
        path = wrist_path(sm.q0, sm.model.nq_arms[0])
        ref = wrist_reference(sm.model, path)
        refs = {}

        def cached_ref(t):
            key = round(t, 9)
            if key not in refs:
                refs[key] = ref(t)
            return refs[key]
        cfg = clik_config(K_CLIK, null_space_criterion="none")
        out = run_clik(sm.model, cfg, path(0.0), cached_ref, 3.0)
        out.update(cfg=cfg, ref=cached_ref, path=path)
        return out
    return m.cached("clik_wrist_ur3e", make)


def claim_U1d(m: Measurements) -> Row:
    sm = ur3e(m)
    out = wrist_clik(m)
    cfg = out["cfg"]
    qdot_norm = np.linalg.norm(out["qdot_d"], axis=1)
    damped = np.flatnonzero(out["sigma_min"] < cfg.sigma_threshold)
    sin_q5 = np.array([ur3e_singularity_measures(q[:6])["wrist"] for q in out["q_d"]])
    worst_ratio, undamped, v_ad = 0.0, 0.0, []  # v_ad: v_d per damped sample
    for n in damped:
        J = J_task(sm.model, out["q_d"][n])
        sigma = np.linalg.svd(J, compute_uv=False)
        lam2 = (1 - (sigma[-1] / cfg.sigma_threshold) ** 2) * cfg.lambda_max ** 2
        ref = out["ref"](out["t"][n])
        R_a = state_at(sm.model, out["q_d"][n]).R_a
        # v_d of (3.27), (3.28): [v_ad; omega_ad x R_a p_rd^a; 0] (the relative rates of the reference are zero)
        v_ad.append(np.r_[ref.v_ad, np.cross(ref.v_ad[3:], R_a @ ref.p_rd_a), Z3])
        x = v_ad[-1] + K_CLIK * out["e"][n]
        worst_ratio = max(worst_ratio, qdot_norm[n] / (np.linalg.norm(x) / (2.0 * np.sqrt(lam2))))
        undamped = max(undamped, float(np.linalg.norm(np.linalg.solve(J, x))))
    entered = len(damped) > 0
    ok = bool(entered and worst_ratio <= 1.0 + 1e-9)
    return Row("U1d", "dual_ur3e: the damped CLIK through a UR3e wrist singularity bounds qdot and says so",
               "(3.20), damped least squares; sin q5 = 0 (station/singularities.py)",
               "|qdot| <= |v_d + K e| / (2 lambda) wherever sigma_min < threshold; the CLIK's sigma_min output "
               "reports the damped region",
               f"damped region: {len(damped)} samples ({out['t'][damped[0]] if entered else float('nan'):.3f}-"
               f"{out['t'][damped[-1]] if entered else float('nan'):.3f} s), sigma_min down to "
               f"{out['sigma_min'].min():.2g}, |sin q5| down to {sin_q5.min():.2g}; max |qdot| / bound = "
               f"{worst_ratio:.3g}; max |qdot| = {qdot_norm.max():.3g} rad/s", "ratio <= 1", ok,
               notes=f"arm 1's q5 swept {-WRIST_SWEEP:g} -> {WRIST_SWEEP:g} rad in 2 s (q4, q6 +-0.3 rad), K = 50; "
                     f"sigma_threshold {cfg.sigma_threshold:g}, lambda_max {cfg.lambda_max:g}; the undamped inverse "
                     f"J^-1 (v_d + K e) at the same samples asks up to {undamped:.3g} rad/s",
               disagreement="the CLIK did not enter the damped region, or qdot left the bound",
               data=dict(worst_ratio=worst_ratio, qdot_max=float(qdot_norm.max()), undamped=undamped,
                         sigma_min=out["sigma_min"], sin_q5=sin_q5, t=out["t"], damped=damped,
                         q_d=out["q_d"], qdot_d=out["qdot_d"], e=out["e"], v_d=np.array(v_ad), k=K_CLIK,
                         threshold=cfg.sigma_threshold,
                         lambda_max=cfg.lambda_max))


def claim_U1e(m: Measurements) -> Row:
    """The controller's damped (J^T)# at the CLIK's configurations of U1d."""
    sm = ur3e(m)
    out = wrist_clik(m)
    loop = m.cached("controller_probe_ur3e", lambda: RegulationLoop(sm.config(mode="filtered"),
                                                                    station_config=sm.station_config))
    threshold, lam_max = loop.config.sigma_threshold, loop.config.lambda_max
    kp = np.asarray(loop.config.kp)
    # tau_j = Kp q~: 1 N m on joints 1-5 and 0.5 N m on joint 6 of each arm (not orthogonal to
    # the wrist's lost direction, which at q5 = 0 mixes joints 4 and 6 only)
    tau_j = np.tile([1.0, 1.0, 1.0, 1.0, 1.0, 0.5], 2)
    ctrl = loop.controller
    ctrl_ctx = ctrl.GetMyContextFromRoot(loop.context)
    rows = []
    for n in range(0, len(out["t"]), 25):
        q = out["q_d"][n]
        loop.set_state(q)
        loop.set_q_d(q + tau_j / kp)
        tau = ctrl.get_tau_commanded_output_port().Eval(ctrl_ctx)
        damped = ctrl.get_damped_output_port().Eval(ctrl_ctx).copy()
        sigma_port = ctrl.get_sigma_min_output_port().Eval(ctrl_ctx).copy()
        loop.set_q_d(q)
        tau0 = ctrl.get_tau_commanded_output_port().Eval(ctrl_ctx)  # g + J^T W# g_o
        A = grasp_algebra(sm.model, q, loop.estimate.p_G1Ocm_G1)
        sv = np.linalg.svd(A.J, compute_uv=False)
        WpW = np.linalg.norm(A.W_pinv @ A.W, 2)
        # The bound of docs/method.md section 5 (U1e), per arm i: lambda_i^2 from the schedule
        # (1 - (sigma_i/threshold)^2) lambda_max^2 below the threshold, and |(J_i^T)#_lambda t_i| <=
        # c_i |t_i| with c_i = max over sigma >= sigma_i of sigma / (sigma^2 + lambda_i^2).
        c, s_arm, lam2 = [], [], []
        for i in (0, 1):
            J_i = A.J[6 * i:6 * i + 6, 6 * i:6 * i + 6]
            s_i = np.linalg.svd(J_i, compute_uv=False)[-1]
            l2 = (1.0 - (s_i / threshold) ** 2) * lam_max ** 2 if s_i < threshold else 0.0
            c.append(1.0 / (2.0 * np.sqrt(l2)) if s_i <= np.sqrt(l2) else s_i / (s_i ** 2 + l2))
            s_arm.append(s_i)
            lam2.append(l2)
        bound = sv[0] * WpW * np.hypot(c[0] * np.linalg.norm(tau_j[:6]), c[1] * np.linalg.norm(tau_j[6:]))
        undamped = float(np.linalg.norm(A.J.T @ A.W_pinv @ A.W @ np.linalg.solve(A.J.T, tau_j)))
        rows.append((out["t"][n], sv[-1], sv[0] * WpW, float(np.linalg.norm(tau - tau0)), q, tau - tau0, bound,
                     undamped, np.array(s_arm), np.array(lam2), damped, sigma_port))
    (t, smin, smax, task, qs, taus, bound, undamped, s_arm, lam2, damped, sigma_port) = (
        np.array(col) for col in zip(*rows))
    k = int(np.argmin(smin))
    within = bool(np.all(task <= bound * (1.0 + 1e-9)))
    flags_agree = bool(np.array_equal(damped > 0.5, s_arm < threshold))
    sigma_agree = bool(np.allclose(sigma_port, s_arm, rtol=1e-6, atol=1e-12))
    entered = bool(np.any(s_arm < threshold))
    ok = within and flags_agree and sigma_agree and entered
    n_damped = int(np.sum(np.any(damped > 0.5, axis=1)))
    return Row("U1e", "dual_ur3e: the controller's damped (J^T)# near the UR3e wrist singularity",
               "(3.40) with (J_i^T)# = (J_i J_i^T + lambda_i^2 I)^-1 J_i (square J_i), lambda_i from the CLIK's "
               "schedule",
               "bounded like the CLIK: |J^T W# W (J^T)#_lambda tau_j| <= sigma_max(J) |W# W| "
               "|(c_1 |tau_j,1|, c_2 |tau_j,2|)|, c_i = 1/(2 lambda_i) where sigma_min(J_i) <= lambda_i "
               f"(docs/method.md section 5; up to {bound.max():.3g} N m here); the \"damped\" output flags "
               "sigma_min(J_i) < sigma_threshold",
               f"|J^T W# W (J^T)#_lambda tau_j| up to {task.max():.3g} N m (max ratio to the bound "
               f"{np.max(task / bound):.3g}; at sigma_min(J) = {smin[k]:.2g}: {task[k]:.3g} N m against "
               f"{bound[k]:.3g}, undamped {undamped[k]:.3g}); damped flagged at {n_damped} of {len(t)} samples, "
               f"{'as' if flags_agree else 'NOT as'} sigma_min(J_i) < {threshold:g} says",
               "<= the bound; flags match", ok,
               notes=f"|tau_j| = {np.linalg.norm(tau_j):.3g} N m (1 N m on joints 1-5, 0.5 on 6); {len(t)} "
                     f"configurations of U1d's CLIK run; controller.sigma_threshold {threshold:g}, lambda_max "
                     f"{lam_max:g}; the undamped J^-T would ask up to {undamped.max():.3g} N m (growing like "
                     "1/sigma_min); above the threshold the law is exactly the undamped one",
               disagreement="the damped task torque left the bound, or the controller's \"damped\" / "
                            "\"sigma_min\" outputs disagree with sigma_min(J_i) computed here",
               data=dict(t=t, sigma_min=smin, sigma_max=smax, task=task, bound=bound, tau_j=tau_j, q=qs,
                         task_torque=taus, p_G1Ocm_G1=np.asarray(loop.estimate.p_G1Ocm_G1), lam=lam_max,
                         threshold=threshold, undamped=undamped, sigma_arm=s_arm, lambda2=lam2, damped=damped,
                         sigma_port=sigma_port))


# ---------------------------------------------------------------------------
# Torque limits


def transport_run(sections: dict, mode: str) -> dict:
    """The scenario's closed loop (reference -> CLIK -> controller -> station) for
    its duration, with `mode`; logs x, tau_commanded, saturated at every step."""
    station = MakeDualArmStation(sections["station"])
    builder = DiagramBuilder()
    cfg = dataclasses.replace(sections["controller"], mode=mode)
    loop = AddDualArmLoop(builder, station, cfg, WaypointSetPoint(sections["waypoints"]), clik_config=sections["clik"],
                          estimator=False, monitor=False)
    sinks = {}
    for name, port in (("x", station.get_state_output_port()),
                       ("tau_commanded", loop.output("controller.tau_commanded")),
                       ("saturated", loop.output("controller.saturated"))):
        sinks[name] = builder.AddSystem(VectorLogSink(port.size(), station.plant.time_step()))
        builder.Connect(port, sinks[name].get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(sections["duration"])
    ctx = simulator.get_context()
    logs = {name: s.FindLog(ctx).data().T.copy() for name, s in sinks.items()}
    logs["parts"] = station
    return logs


def static_share(parts, xs, stride=50) -> np.ndarray:
    """max over the logged q (every `stride`-th) of |g(q) + J^T W# g_o| / limit per
    joint: the torque that holds arms and box still there ((3.32), (3.34))."""
    est = object_estimate_from_station(parts)
    limits = parts.plant.GetEffortUpperLimits()
    g_o = parts.g_o()
    nq = parts.nq
    share = np.zeros(nq)
    for x in xs[::stride]:
        A = grasp_algebra(parts.control_model, x[:nq], est.p_G1Ocm_G1)
        share = np.maximum(share, np.abs(A.g + A.J.T @ A.W_pinv @ g_o) / limits)
    return share


def _transport_row(m, scenario, claim):
    s = scenario_sections(scenario)
    runs = {mode: m.cached(("transport", scenario, mode), lambda mode=mode: transport_run(s, mode))
            for mode in ("pd", "filtered")}
    parts = runs["pd"]["parts"]
    limits = parts.plant.GetEffortUpperLimits()
    predicted = static_share(parts, runs["filtered"]["x"])
    measured = {mode: np.abs(r["tau_commanded"]).max(axis=0) / limits for mode, r in runs.items()}
    sat = {mode: int(np.any(r["saturated"] > 0, axis=1).sum()) for mode, r in runs.items()}
    tol = 0.03
    dev = max(float(np.abs(measured[mode].max() - predicted.max())) for mode in runs)
    ok = bool(dev <= tol and all(v == 0 for v in sat.values()) and max(v.max() for v in measured.values()) < 1)
    j = {mode: int(v.argmax()) + 1 for mode, v in measured.items()}
    scene = s["station"].scene_file.split("/")[-1].removesuffix(".dmd.yaml")
    return Row(claim, f"{scene}: {scenario} stays inside the effort limits, both laws",
               "(3.38), (3.40) against UR's / KUKA's effort limits",
               f"peak share = the static hold's, max |g + J^T W# g_o| / limit along the path = "
               f"{predicted.max():.3f} (joint {int(predicted.argmax()) + 1}); no saturated sample",
               f"peak |tau_commanded| / limit: PD {measured['pd'].max():.3f} (joint {j['pd']}), filtered "
               f"{measured['filtered'].max():.3f} (joint {j['filtered']}); saturated samples PD {sat['pd']}, "
               f"filtered {sat['filtered']}", f"{tol} of a limit", ok,
               notes=f"the scenario's own sections ({s['duration']:g} s, its gains and CLIK); joints numbered "
                     "over q = [q_1; q_2]; the motion is slow, so the commanded torque is the static load",
               disagreement="the peak departs from the static load or a sample saturates",
               data=dict(predicted=predicted, measured=measured, saturated=sat, limits=limits))


def claim_U12a(m: Measurements) -> Row:
    return _transport_row(m, "transport_ur3e", "U12a")


def claim_U12b(m: Measurements) -> Row:
    return _transport_row(m, "transport_mixed", "U12b")


def step_set_point(sm: Measurements, dy: float) -> np.ndarray:
    """The closed chain solved for the box's set point moved dy sideways (world y)."""
    s = state_at(sm.model, sm.q0)
    (p1, R1), (p2, R2) = grasp_poses_from_task(s.p_a + [0.0, dy, 0.0], s.R_a, s.p_r_a, s.R_r1)
    return solve_grasp_configuration(sm.model, RigidTransform(RotationMatrix(R1), p1),
                                     RigidTransform(RotationMatrix(R2), p2), seeds=[sm.q0])


def step_run(m: Measurements, mode: str, dy: float, duration=1.5) -> dict:
    sm = ur3e(m)

    def make():
        q_d = m.cached(("step_q_d", dy), lambda: step_set_point(sm, dy))
        loop = RegulationLoop(sm.config(mode=mode), q_d=q_d, station_config=sm.station_config, log_period=0.001)
        loop.set_state()
        diverged = False
        try:
            loop.advance_to(duration)
        except RuntimeError:
            diverged = True
        logs = loop.logs()
        err = float(np.abs(loop.state()[:loop.nq] - q_d).max()) if not diverged else float("inf")
        return dict(logs=logs, q_d=q_d, err=err, diverged=diverged or err > 0.1, loop=loop)
    return m.cached(("step", mode, dy), make)


def first_tick_torque(sm: Measurements, q_d, mode) -> np.ndarray:
    """The law at q0, qdot = 0 (independent of the controller's code path):
    PD Kp q~ + g + J^T W# g_o; filtered J^T W# (W J^-T Kp q~ + g_o) + g."""
    est = object_estimate_from_station(sm.parts)
    A = grasp_algebra(sm.model, sm.q0, est.p_G1Ocm_G1)
    kp_q = np.asarray(sm.controller.kp) * (q_d - sm.q0)
    g_o = sm.parts.g_o()
    if mode == "pd":
        return kp_q + A.g + A.J.T @ A.W_pinv @ g_o
    return A.g + A.J.T @ A.W_pinv @ (A.W @ np.linalg.solve(A.J.T, kp_q) + g_o)


def claim_U12c(m: Measurements) -> Row:
    sm = ur3e(m)
    limits = sm.parts.plant.GetEffortUpperLimits()
    parts, data, worst = [], {}, 0.0
    for dy in STEP_Y:
        r = {mode: step_run(m, mode, dy) for mode in ("pd", "filtered")}
        q_d = r["pd"]["q_d"]
        for mode in r:
            pred = first_tick_torque(sm, q_d, mode)
            meas = r[mode]["logs"]["tau_commanded"][0]
            worst = max(worst, float(np.abs(meas - pred).max() / np.abs(pred).max()))
        first = {mode: np.abs(first_tick_torque(sm, q_d, mode)) / limits for mode in r}
        peak = {mode: float((np.abs(r[mode]["logs"]["tau_commanded"]) / limits).max()) for mode in r}
        sat = {mode: int(np.any(r[mode]["logs"]["saturated"] > 0, axis=1).sum()) for mode in r}
        ratio = first["filtered"].max() / first["pd"].max()
        parts.append(f"{1e3 * dy:.0f} mm: first tick PD {first['pd'].max():.2f} / filtered "
                     f"{first['filtered'].max():.2f} of a limit (ratio {ratio:.2g}); "
                     f"peak PD {peak['pd']:.2f} / filtered {peak['filtered']:.2f}; saturated samples PD {sat['pd']}, "
                     f"filtered {sat['filtered']}; end max|q - q_d| PD {r['pd']['err']:.2g}, filtered "
                     f"{r['filtered']['err']:.2g} rad" + (" (filtered diverges)" if r["filtered"]["diverged"] else "")
                     + (" (PD diverges)" if r["pd"]["diverged"] else ""))
        data[dy] = dict(first=first, peak=peak, saturated=sat, err={k: v["err"] for k, v in r.items()},
                        diverged={k: v["diverged"] for k, v in r.items()}, q_d=q_d,
                        tau0={k: v["logs"]["tau_commanded"][0] for k, v in r.items()})
    tol = 1e-6
    return Row("U12c", "dual_ur3e: a sideways set-point step leaves the limits: filtered vs PD under clamping",
               "(3.38), (3.40), effort limits (docs/method.md, torque limits)",
               "first tick (q0, qdot = 0): PD Kp q~ + g + J^T W# g_o, filtered J^T W# (W J^-T Kp q~ + g_o) + g",
               "; ".join(parts), f"first tick to {tol:g} relative (worst {worst:.1g})", bool(worst <= tol),
               notes="constant q_d closing the chain with the box's set point moved sideways (y), start at rest at "
                     "q0, 1.5 s; the plant applies the clamped torque; saturated samples: steps with a joint at "
                     "its limit. Unlike the iiwa's 2 cm step (docs/method.md, torque limits: the clamped filtered "
                     "loop does not recover), the UR3e's clamped filtered loop recovers from every step here",
               data=dict(steps=data, worst=worst, limits=limits))


#: The rows of this module, in report order.
LIMIT_CLAIMS = [claim_U1d, claim_U1e, claim_U12a, claim_U12b, claim_U12c]
