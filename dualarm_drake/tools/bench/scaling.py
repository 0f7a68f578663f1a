"""Scaling of the closed loop (section 3 of BENCHMARKS.md): CPU time against
the simulated horizon, peak RSS of long runs (each in a subprocess) and the
time step (1, 2, 5 ms) with the accuracy each gives."""

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from dualarm_drake.tools.bench.timing import summary, time_closed_loop, time_diagram, transport_scenario


def bench_horizon(durations, repeats, progress) -> dict:
    """CPU time of the shipped transport loop against the simulated horizon."""
    from dualarm_drake.app.simulation import build_closed_loop

    walls = {d: [] for d in durations}
    for r in range(repeats):
        for d in (durations if r % 2 == 0 else list(reversed(durations))):
            walls[d].append(time_diagram(build_closed_loop(transport_scenario(d)).diagram, d))
    T = np.array(durations, dtype=float)
    w = np.array([np.median(walls[d]) for d in durations])
    slope, intercept = np.polyfit(T, w, 1)
    fit = slope * T + intercept
    progress("  " + ", ".join(f"{d} s: {np.median(walls[d]):.2f} s" for d in durations))
    return {
        "durations_s": list(map(float, durations)),
        "cpu_s": {str(d): summary(walls[d]) for d in durations},
        "cpu_per_sim_s": {str(d): float(np.median(walls[d]) / d) for d in durations},
        "fit_slope_s_per_s": float(slope),
        "fit_intercept_s": float(intercept),
        "fit_max_rel_residual": float(np.max(np.abs(fit - w) / w)),
    }


def rss_child(duration, log_period) -> dict:
    """Runs the transport scenario for `duration` and reports memory (in this
    process: call it in a subprocess for a clean figure)."""
    from dualarm_drake.app.simulation import build_closed_loop, run_closed_loop

    def rss_now_kb():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)

    def peak_rss_kb():
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    scenario = transport_scenario(duration, log_period=log_period)
    loop = build_closed_loop(scenario)
    before_peak = peak_rss_kb()  # building the diagram peaks well above what it keeps
    try:  # reset the high-water mark, so that the peak below is the run's own
        Path("/proc/self/clear_refs").write_text("5")
        reset = True
    except OSError:
        reset = False
    before_now = rss_now_kb()
    t0 = time.perf_counter()
    result = run_closed_loop(loop)
    wall = time.perf_counter() - t0
    return {
        "duration_s": duration,
        "log_period_s": log_period,
        "samples": int(len(result.logs["t"])),
        "rss_before_run_kb": before_now,
        "peak_rss_build_kb": before_peak,
        "peak_rss_run_kb": peak_rss_kb() if reset else None,
        "peak_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
        "rss_after_run_kb": rss_now_kb(),
        "wall_s": wall,
    }


def bench_memory(runs, progress) -> dict:
    out = []
    for duration, log_period in runs:
        cmd = [sys.executable, "-m", "dualarm_drake.tools.bench", "--rss-child", str(duration), str(log_period)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
        if proc.returncode != 0:
            out.append({"duration_s": duration, "log_period_s": log_period,
                        "error": proc.stderr.strip().splitlines()[-1:] or ["failed"]})
            continue
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        out.append(row)
        peak = row.get("peak_rss_run_kb") or row["peak_rss_kb"]
        progress(f"  {duration} s, log every {log_period} s: peak RSS during the run {peak / 1024:.0f} MiB "
                 f"(before the run {row['rss_before_run_kb'] / 1024:.0f} MiB)")
    return {"runs": out}


def bench_time_step(steps, duration, progress) -> dict:
    rows = []
    for dt in steps:
        scenario = transport_scenario(duration, time_step=dt)
        row = {"time_step_s": dt}
        try:
            wall, _, _, result = time_closed_loop(scenario)
            m = result.metrics
            row.update(wall_s=wall, real_time_factor=duration / wall, **{k: m[k] for k in (
                "closed_chain_gap_max_m", "absolute_position_error_max_m", "absolute_orientation_error_max_rad",
                "relative_position_error_max_m", "relative_orientation_error_max_rad", "internal_force_max_N")})
        except Exception as e:  # a step too coarse for the gains: say so
            row["failure"] = f"{type(e).__name__}: {str(e).splitlines()[0]}"
        rows.append(row)
        summary_text = row.get("failure") or f"{row['wall_s']:.2f} s wall, gap {row['closed_chain_gap_max_m']:.1e} m"
        progress(f"  dt = {dt * 1e3:g} ms: {summary_text}")
    return {"duration_s": duration, "rows": rows}


