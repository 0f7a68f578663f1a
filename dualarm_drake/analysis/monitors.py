"""The monitors' verdict on a run: the list of violations, from the run-time
record of systems/safety_monitor.py (per check: every log sample by default,
every tick with monitors.check_period 0) and from the logs; app.plotting.plot_monitors draws them.

  monitor                 limit (MonitorConfig)        from
  internal_force          max_internal_force           run-time record (|f_int| of V# h, every check)
  internal_moment         max_internal_moment          run-time record
  closed_chain_gap        max_closed_chain_gap         run-time record
  task_position_error     max_task_position_error      run-time record (|p_a - p_ad|)
  relative_position_error max_task_position_error      run-time record (|p_r^a - p_rd^a|)
  joint_limit_margin      min_joint_limit_margin       run-time record
  joint_velocity_share    max_joint_velocity_share     run-time record (max |qdot_i| / qdot_max,i)
  task_orientation_error  max_task_orientation_error   logs: absolute and relative orientation errors
  saturated_fraction      max_saturated_fraction       logs: samples with tau_commanded != actuation
  force_loop_instability  instability_*                logs: persistent envelope of the change of f_int

Without a record (a monitor-less diagram, or logs alone) the run-time signals
come from the logged "monitor_signals" (at the log period, so a short peak can
be missed).  Each violation is a dict: monitor, time_s (first violation),
value (then), limit, worst, worst_time_s, unit, source ("tick" or "log").
"""

import math

import numpy as np

from dualarm_drake.systems.safety_monitor import RUNTIME_SIGNALS, MonitorConfig, runtime_limits, violated

SATURATION_TOLERANCE = 1e-9  # N m: |tau_commanded - actuation| above this is a limited joint


def _violation(monitor, t, value, limit, worst, worst_t, unit, source):
    return dict(monitor=monitor, time_s=float(t), value=float(value), limit=float(limit), worst=float(worst),
                worst_time_s=float(worst_t), unit=unit, source=source)


def _runtime_from_record(config, record):
    out = []
    for name, field, unit, _ in RUNTIME_SIGNALS:
        r = record[name]
        if not math.isnan(r["first_time"]):
            out.append(_violation(name, r["first_time"], r["first_value"], getattr(config, field), r["worst"],
                                  r["worst_time"], unit, "tick"))
    return out


#: The run-time signals computed from the wrist reading, which is no measurement
#: before the plant's first step (logs["measured_from"]); the others are of the state.
WRENCH_SIGNALS = ("internal_force", "internal_moment")


def _runtime_from_logs(config, t, signals, measured):
    out = []
    limits = runtime_limits(config)
    bad = np.array([violated(row, limits) for row in signals]) if len(signals) else np.zeros((0, len(limits)), bool)
    for i, (name, field, unit, sense) in enumerate(RUNTIME_SIGNALS):
        rows = measured if name in WRENCH_SIGNALS else np.ones(len(t), bool)
        ti, si = t[rows], signals[rows, i]
        hits = np.flatnonzero(bad[rows, i])
        if len(hits):
            k = hits[0]
            w = int(np.argmin(si) if sense == "min" else np.argmax(si))
            out.append(_violation(name, ti[k], si[k], getattr(config, field), si[w], ti[w], unit, "log"))
    return out


def saturated_samples(logs) -> np.ndarray:
    """Which logged samples have at least one joint limited: the controller's actuation
    != its tau_commanded, or (with a torque-limit fault, logged "tau_sent" and
    "tau_applied") the delivered torque != the one sent."""
    sat = np.any(np.abs(logs["tau_commanded"] - logs["tau"]) > SATURATION_TOLERANCE, axis=1)
    if "tau_applied" in logs:
        sat |= np.any(np.abs(logs["tau_applied"] - logs["tau_sent"]) > SATURATION_TOLERANCE, axis=1)
    return sat


def instability_envelope(t, h_int, window: float):
    """(window end times, envelope): the max over each window of |f_int[k] - f_int[k-1]|,
    the sample-to-sample change of the internal force.  A force-loop oscillation
    (eigenvalues of modulus near or above 1, docs/method.md section 5) keeps it large;
    a settled or a merely pushed loop lets it decay."""
    if len(t) < 3:
        return np.zeros(0), np.zeros(0)
    d = np.linalg.norm(np.diff(h_int[:, :3], axis=0), axis=1)
    period = float(np.median(np.diff(t)))
    n = max(1, int(round(window / period)))
    m = len(d) // n
    env = d[:m * n].reshape(m, n).max(axis=1)
    ends = t[1:][n - 1:m * n:n]
    return ends, env


def detect_instability(config: MonitorConfig, t, h_int):
    """(time, envelope) at the end of the first run of instability_windows consecutive
    windows whose envelope exceeds instability_floor and does not decay (the last at least
    instability_ratio times the first); None when there is none."""
    ends, env = instability_envelope(t, h_int, config.instability_window)
    m, run = config.instability_windows, 0
    for w in range(len(env)):
        run = run + 1 if env[w] > config.instability_floor else 0
        if run >= m and env[w] >= config.instability_ratio * env[w - m + 1]:
            return float(ends[w]), float(env[w])
    return None


def evaluate_monitors(config: MonitorConfig, logs: dict, record: dict | None = None) -> list:
    """The violations of a run (module docstring), ordered by time."""
    if not config.enabled:
        return []
    t = logs["t"]
    measured = t >= logs["measured_from"][0] if "measured_from" in logs else np.ones(len(t), bool)
    if record is not None:
        out = _runtime_from_record(config, record)
    elif "monitor_signals" in logs:
        out = _runtime_from_logs(config, t, logs["monitor_signals"], measured)
    else:
        raise ValueError("evaluate_monitors: give the safety monitor's record or logs with 'monitor_signals'")
    # Orientation errors (compute_metrics' traces).
    traces = [logs[k] for k in ("absolute_orientation_error", "relative_orientation_error") if k in logs]
    if traces:
        err = np.max(np.vstack(traces), axis=0)
        hits = np.flatnonzero(err > config.max_task_orientation_error)
        if len(hits):
            w = int(np.argmax(err))
            out.append(_violation("task_orientation_error", t[hits[0]], err[hits[0]], config.max_task_orientation_error,
                                  err[w], t[w], "rad", "log"))
    # Saturated fraction over the whole run.
    if "tau" in logs and len(t):
        sat = saturated_samples(logs)
        fraction = float(np.count_nonzero(sat)) / len(t)
        if fraction > config.max_saturated_fraction:
            running = np.cumsum(sat) / len(t)
            k = int(np.argmax(running > config.max_saturated_fraction))
            out.append(_violation("saturated_fraction", t[k], running[k], config.max_saturated_fraction, fraction,
                                  t[-1], "1", "log"))
    # Force-loop instability.
    if "h_int" in logs:
        hit = detect_instability(config, t[measured], logs["h_int"][measured])
        if hit is not None:
            time, env = hit
            out.append(_violation("force_loop_instability", time, env, config.instability_floor, env, time, "N",
                                  "log"))
    return sorted(out, key=lambda v: v["time_s"])


def format_violation(v: dict) -> str:
    sense = "<" if v["monitor"] == "joint_limit_margin" else ">"
    return (f"{v['monitor']}: {v['value']:.4g} {v['unit']} at t = {v['time_s']:.3f} s ({sense} limit {v['limit']:.4g}; "
            f"worst {v['worst']:.4g} at t = {v['worst_time_s']:.3f} s)")


def draw_violation_markers(axes, violations, color="red") -> None:
    """Marks each violation on every matplotlib axes in `axes`: a dashed vertical
    line at its first time, labelled with the monitor's name above the first axes
    (outside the data)."""
    axes = list(np.atleast_1d(axes).ravel())
    for v in violations:
        for i, ax in enumerate(axes):
            ax.axvline(v["time_s"], color=color, linestyle="--", linewidth=0.8, alpha=0.8)
            if i == 0:
                ax.annotate(v["monitor"], xy=(v["time_s"], 1.0), xycoords=("data", "axes fraction"), rotation=90,
                            va="bottom", ha="center", fontsize=7, color=color, annotation_clip=False)
