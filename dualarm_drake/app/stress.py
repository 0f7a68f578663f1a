"""`dualarm stress`: every fault of diagram/faults.py at two or three strengths,
measured against what theory predicts (analysis/fault_response.py;
docs/method.md, what the force loop predicts), written to ROBUSTNESS.md.

Two base runs, both a hold of the default box (no motion), so that what a
fault does is not mixed with tracking:

  squeeze  the shipped squeeze scenario: filtered law, force loop K_F = 0.5
           (a = 0), h_int,d = [20 N, 0, 0, 0.5 N m, 0, 0];
  hold     filtered law without the force loop (h_int,d = 0): the estimate
           errors and the external wrench, where (3.53) predicts h_int = 0.

Per run: the peak and final |f_int| (N), the largest closed-chain gap (m,
the monitor's tick-exact worst), the largest absolute position error (m), the
saturated fraction of samples, the monitors' verdict, and one compared
quantity with its measured and predicted value.
"""

import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import dualarm_drake
from dualarm_drake.analysis.fault_response import bias_offset, force_loop_bound, grasp_V_dual, noise_sigmas
from dualarm_drake.analysis.monitors import saturated_samples
from dualarm_drake.app.scenario import load_scenario, validate_scenario
from dualarm_drake.app.simulation import SimulationFailed, build_closed_loop, run_closed_loop

DURATION = 1.5  # s of each run
SETTLE = 0.3  # s: statistics of the noise runs start here
STABLE_DEVIATION = 1.0  # N: a run whose final |f_int - f_int,d| is below this is "stable"


@dataclass
class Case:
    fault: str
    strength: str
    base: str  # "squeeze" or "hold"
    faults: dict  # FaultConfig fields
    controller: dict = dataclasses.field(default_factory=dict)  # ControllerConfig fields
    compared: str = ""  # the quantity compared with a prediction: "offset", "sigma", "stable", "zero", ""
    log_period: float | None = None


def _wrist(i, value):
    v = [0.0] * 12
    v[i] = value
    return v


def cases(quick: bool = False) -> list:
    """The fault table (module docstring); quick: one strength each."""
    noise = [2.0] * 3 + [0.2] * 3 + [2.0] * 3 + [0.2] * 3
    out = [
        *[Case("wrist noise", f"sigma_f = {s:g} N, sigma_mu = {s / 10:g} N m", "squeeze",
               {"wrist_noise_sigma": [s / 2 * x for x in noise]}, compared="sigma", log_period=0.001)
          for s in (0.5, 2.0, 5.0)],
        Case("wrist noise + filter", "sigma_f = 2 N, a = 0.5, K_F = 1", "squeeze",
             {"wrist_noise_sigma": noise}, {"force_loop.filter_a": 0.5, "force_loop.k_f": 1.0}, compared="sigma",
             log_period=0.001),
        *[Case("wrist bias", f"f1_x + {b:g} N", "squeeze", {"wrist_bias": _wrist(0, b)}, compared="offset")
          for b in (2.0, 5.0, 10.0)],
        Case("wrist bias + integral", "f1_x + 5 N, K_I = 20/s", "squeeze", {"wrist_bias": _wrist(0, 5.0)},
             {"force_loop.integral_gain": 20.0}, compared="offset"),
        *[Case("wrist drift", f"f1_x + {r:g} N/s", "squeeze", {"wrist_drift": _wrist(0, r)}, compared="offset")
          for r in (1.0, 5.0)],
        *[Case("wrist delay", f"{d} step(s), a = 0.8, K_F = 4", "squeeze", {"wrist_delay_steps": d},
               {"force_loop.filter_a": 0.8, "force_loop.k_f": 4.0}, compared="stable") for d in (1, 2, 3)],
        *[Case("wrist dropout", f"p = {p:g}", "squeeze", {"wrist_dropout_probability": p, "seed": 1})
          for p in (0.1, 0.5)],
        *[Case("joint noise", f"sigma_q = {s:g} rad, sigma_v = {10 * s:g} rad/s", "squeeze",
               {"joint_position_noise_sigma": s, "joint_velocity_noise_sigma": 10 * s}) for s in (1e-4, 1e-3)],
        *[Case("actuation delay", f"{d} step(s), a = 0.8, K_F = 4", "squeeze", {"actuation_delay_steps": d},
               {"force_loop.filter_a": 0.8, "force_loop.k_f": 4.0}, compared="stable") for d in (1, 2)],
        *[Case("torque limit", f"x {s:g}", "squeeze", {"torque_limit_scale": s}) for s in (0.2, 0.1)],
        *[Case("object mass estimate", f"m^ = {f:g} m", "hold", {}, {"object_mass_factor": f}, compared="zero")
          for f in (0.5, 1.5)],
        *[Case("object COM estimate", f"{c * 100:g} cm off in y and z", "hold", {"object_com_error": [0.0, c, c]},
               compared="zero") for c in (0.01, 0.03)],
        Case("object inertia estimate", "x 2", "hold", {"object_inertia_factor": 2.0}, compared="zero"),
        *[Case("external wrench", f"f_z = -{f:g} N, mu_y = {f / 10:g} N m over [0.2, 1.5) s", "hold",
               {"external_wrench": [0.0, 0.0, -f, 0.0, f / 10, 0.0], "external_wrench_start": 0.2,
                "external_wrench_end": 1.5}, compared="zero") for f in (20.0, 80.0)],
    ]
    if quick:
        seen, short = set(), []
        for c in out:
            if c.fault not in seen:
                seen.add(c.fault)
                short.append(c)
        return short
    return out


def scenario_for(case: Case, duration: float = DURATION):
    sc = load_scenario("squeeze")
    sc.name = f"stress_{case.fault.replace(' ', '_')}"
    sc.replay = False
    sc.duration = duration
    if case.base == "hold":
        sc.controller.force_loop = None
    for path, v in case.controller.items():  # a field of the controller, or of its force loop
        holder, *names = [sc.controller] + path.split(".")
        for name in names[:-1]:
            holder = getattr(holder, name)
        setattr(holder, names[-1], v)
    for k, v in case.faults.items():
        setattr(sc.faults, k, v)
    if case.log_period:
        sc.log_period = case.log_period
    validate_scenario(sc)
    return sc


def _prediction(case, sc, loop, logs):
    """(measured, predicted) strings for the case's compared quantity."""
    ctrl = sc.controller
    force_loop = ctrl.force_loop
    on = force_loop is not None
    k_f, a = (force_loop.k_f, force_loop.filter_a) if on else (0.0, 0.0)
    t, h = logs["t"], logs["h_int"]
    h_d = np.asarray(force_loop.h_int_d) if on else np.zeros(6)
    x = logs["x"][0, :14]
    model = loop.station.control_model
    c = model.CreateDefaultContext()
    model.plant.SetPositions(c, x)
    kin = model.calc(c, with_dynamics=False)
    V_dual = grasp_V_dual(kin.X_WG1.translation(), kin.X_WG2.translation())
    if case.compared == "sigma":
        late = t > SETTLE
        s_meas = h[late, 0].std()
        _, _, s_pred = noise_sigmas(V_dual, sc.faults.wrist_noise_sigma, k_f, a, on)
        return f"sigma f_int,x {s_meas:.4g} N", f"{s_pred[0]:.4g} N"
    if case.compared == "offset":
        bias = np.asarray(sc.faults.wrist_bias) + np.asarray(sc.faults.wrist_drift) * t[-1]
        pred = bias_offset(V_dual, bias, k_f, on, on and force_loop.integral_gain > 0)
        return f"f_int,x - f_d,x at the end: {h[-1, 0] - h_d[0]:.4g} N", f"{pred[0]:.4g} N"
    if case.compared == "stable":
        d = sc.faults.wrist_delay_steps or sc.faults.actuation_delay_steps
        bound = force_loop_bound(a, d)
        dev = float(np.linalg.norm(h[-1, :3] - h_d[:3]))
        measured = "stable" if dev < STABLE_DEVIATION else "unstable"
        predicted = "stable" if k_f < bound else "unstable"
        return f"{measured} (final deviation {dev:.3g} N)", f"{predicted} (K_F < {bound:.4g})"
    if case.compared == "zero":
        return f"final |f_int| {np.linalg.norm(h[-1, :3]):.3g} N, |mu_int| {np.linalg.norm(h[-1, 3:]):.3g} N m", \
            "0 ((3.53))"
    return "", "--"


def run_case(case: Case, duration: float = DURATION) -> dict:
    sc = scenario_for(case, duration)
    loop = build_closed_loop(sc)
    try:
        result = run_closed_loop(loop)
    except SimulationFailed as e:
        result = e.result
    logs, metrics = result.logs, result.metrics
    measured = logs["t"] >= logs["measured_from"][0]
    f = np.linalg.norm(logs["h_int"][measured][:, :3], axis=1)
    worst = metrics.get("monitor_worst", {})
    meas, pred = _prediction(case, sc, loop, logs)
    return dict(
        fault=case.fault, strength=case.strength, base=case.base, peak_f=float(f.max()), final_f=float(f[-1]),
        gap=float(worst.get("closed_chain_gap", metrics["closed_chain_gap_max_m"])),
        tracking=float(metrics["absolute_position_error_max_m"]),
        saturated=float(np.mean(saturated_samples(logs))),
        verdict=sorted({v["monitor"] for v in metrics["violations"]}) or ["ok"],
        measured=meas, predicted=pred, wall=result.wall_time, failure=metrics.get("failure"),
        t=logs["t"], f_int_x=logs["h_int"][:, 0],
    )


def write_report(rows, out_dir: Path, wall: float, cpu: float = float("nan")) -> list:
    out_dir.mkdir(parents=True, exist_ok=True)
    plot = out_dir / "robustness" / "internal_force.png"
    plot.parent.mkdir(exist_ok=True)
    _plot(rows, plot)
    lines = [
        "# Robustness: faults against their predictions",
        "",
        f"Equations (3.x) are those of {dualarm_drake.CHAPTER}, as docs/method.md states them.",
        "",
        "Written by `dualarm stress` (dualarm_drake/app/stress.py); the faults are the systems of",
        "`dualarm_drake/diagram/faults.py`, the verdicts those of the safety monitors (default limits,",
        "`dualarm_drake/systems/safety_monitor.py`), the predictions those of docs/method.md,",
        "\"Faults: what the force loop predicts\" (`dualarm_drake/analysis/fault_response.py`).",
        "",
        f"Each run holds the default 4 kg box for {DURATION} s. Base `squeeze`: filtered law with the force loop",
        "K_F = 0.5, a = 0, h_int,d = [20 N, 0, 0, 0.5 N m, 0, 0] (unless the row sets K_F, a); base `hold`:",
        "filtered law without the force loop (h_int,d = 0). Peak/final: |f_int| over the measured samples;",
        "gap: the monitor's tick-exact worst; tracking: the largest |p_a - p_ad|; saturated: the fraction of",
        "samples with a joint limited. Noise statistics start at t = 0.3 s (1 ms log period).",
        "",
        "| fault | strength | base | peak f_int (N) | final f_int (N) | gap (m) | tracking (m) | saturated | "
        "monitors | measured | predicted |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        verdict = ", ".join(r["verdict"]) + (f" (failed: {r['failure']})" if r["failure"] else "")
        lines.append(f"| {r['fault']} | {r['strength']} | {r['base']} | {r['peak_f']:.4g} | {r['final_f']:.4g} | "
                     f"{r['gap']:.2g} | {r['tracking']:.2g} | {100 * r['saturated']:.1f} % | {verdict} | "
                     f"{r['measured'] or '--'} | {r['predicted']} |")
    lines += [
        "",
        "Notes.",
        "",
        "- Wrist faults act on the controller's reading only; f_int above is the true internal force (the",
        "  estimator on the station's own reading). Without the force loop the reading is not used at all.",
        "- A delay of d steps (wrist or actuation) enters the force channel alike: characteristic polynomial",
        "  z^(d+1) - a z^d + (1 - a) K_F; the bound is computed from its roots. With a = 0 the bound stays 1 for",
        "  every d (all roots have modulus K_F^(1/(d+1))); the filter's bound shrinks: a = 0.8 gives 9, 5, 3.385,",
        "  2.647 for d = 0..3.",
        "- The controller's object model has no inertia (ObjectEstimate: mass and centre of mass), so the",
        "  inertia factor changes nothing: that row equals the fault-free hold.",
        "- Dropout, joint noise and torque limits have no closed-form prediction here; the monitors judge them.",
        "",
        f"Wall time of the {len(rows)} runs: {wall:.0f} s ({cpu:.0f} s of CPU).",
        "",
        "![internal force](robustness/internal_force.png)",
        "",
    ]
    md = out_dir / "ROBUSTNESS.md"
    md.write_text("\n".join(lines))
    return [md, plot]


def _plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    faults = list(dict.fromkeys(r["fault"] for r in rows))
    n = len(faults)
    cols = 4
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(14, 2.6 * ((n + cols - 1) // cols)),
                             squeeze=False)
    for ax, fault in zip(axes.ravel(), faults):
        for r in rows:
            if r["fault"] == fault:
                ax.plot(r["t"], r["f_int_x"], linewidth=0.8, label=r["strength"][:28])
        ax.set_title(fault, fontsize=9)
        ax.set_ylim(-60, 100)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.supxlabel("t (s)")
    fig.supylabel("f_int,x (N)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def stress_main(out=".", quick: bool = False, stream=None) -> int:
    stream = stream or sys.stdout
    start, cpu = time.perf_counter(), time.process_time()
    rows = []
    duration = 0.4 if quick else DURATION
    for case in cases(quick):
        row = run_case(case, duration)
        rows.append(row)
        stream.write(f"  {case.fault:24s} {case.strength:40s} peak {row['peak_f']:8.3g} N  "
                     f"{', '.join(row['verdict']):30s} {row['measured']} | predicted {row['predicted']}\n")
        stream.flush()
    files = write_report(rows, Path(out), time.perf_counter() - start, time.process_time() - cpu)
    stream.write("wrote " + ", ".join(str(f) for f in files) + "\n")
    return 0
