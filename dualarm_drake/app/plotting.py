"""Plots of runs (matplotlib): print resolution (DPI), PNG, SVG or PDF.

`plot_run(results, out_dir)` draws a saved run (app.results.Results), so
`dualarm show DIR` replots exactly what `simulate` drew:

  task_errors      desired against actual absolute and relative position, the
                   object's path seen from above with the waypoints, the
                   position and orientation errors and the CLIK error
  joint_torques    each joint's applied torque as a share of its effort limit
                   (the limit is the +-100 % band), saturated samples marked
  joints           q and qdot of every joint as a share of its limits
  wrenches         hand forces and moments, internal force and moment with the
                   predicted steady state (app.summary); when the internal wrench
                   settles in the first few percent of the run, a row more: its
                   distance from the steady state on a log axis over the first
                   TRANSIENT_SAMPLES log periods (or three settling times), each
                   log sample marked, saying so when it settles within one period
  lyapunov         V (3.44) and V_o (3.56), and the power balance
                   dV/dt = -qdot^T Kd qdot + supply (3.48) with its residual
  monitors         each safety monitor's signal against its limit, violations marked

Legends and notes sit outside the axes, never on the data.  Joint j has the
colour C_j of matplotlib's tab10 in every plot, arm 1 solid and arm 2 dashed;
hand 1 is blue and hand 2 orange.  Errors on a log axis are drawn down to a
floor (values below it are numerical noise); a panel whose values are all
below it says so in the panel instead of drawing noise.  A run whose action is
over in the first few percent of its time (every logged signal settled) gets a
symlog time axis: linear up to the settling time, logarithmic after it (a signal
whose whole range is numerical noise, NOISE, counts as settled).
"""

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import LogLocator  # noqa: E402

from dualarm_drake.app import figures  # noqa: E402
from dualarm_drake.app.figures import figure, legend, linear_floor, log_floor, note, save  # noqa: E402

HAND_COLOURS = (("#08306b", "#6baed6"), ("#a63603", "#fdae6b"))  # (dark, light) per hand
ARM_STYLES = ("-", "--")
STYLES = ("-", "--", ":")
XYZ = "xyz"
#: A run whose signals settle before this share of its duration gets a symlog time axis.
FAST_SHARE = 0.05
SETTLED = 0.02  # a signal has settled once it stays within this share of its range of its final value
#: Ranges of numerical noise, which the settling rule ignores: joints (rad, rad/s), positions (m), h_int (N, N m).
NOISE = {"x": 1e-6, "position": 1e-6, "h_int": 1e-4}
#: The transient panels of a fast internal wrench span at least this many log periods.
TRANSIENT_SAMPLES = 10


def joint_colours(n):
    """One tab10 colour per joint (joint j: C_j)."""
    cmap = plt.get_cmap("tab10")
    return [cmap(j % 10) for j in range(n)]


def settling_time(t, *signals, floor: float = 0.0) -> float:
    """The last time any column of `signals` is farther than SETTLED x its range from its final value;
    a column whose range is at most `floor` (numerical noise, in the signal's unit) counts as settled."""
    last = 0.0
    for y in signals:
        y = np.asarray(y, dtype=float).reshape(len(t), -1)
        span = np.ptp(y, axis=0)
        far = np.abs(y - y[-1]) > SETTLED * np.where(span > floor, span, np.inf)
        hits = np.flatnonzero(far.any(axis=1))
        if len(hits):
            last = max(last, float(t[hits[-1]]))
    return last


def _time_scale(r):
    """The symlog threshold (s) of a run that settles early (module docstring), else None."""
    logs, t = r.logs, r.logs["t"]
    m = t >= logs["measured_from"][0]
    settle = max(settling_time(t, logs["x"], floor=NOISE["x"]),
                 settling_time(t, logs["p_a"], logs["p_r_a"], floor=NOISE["position"]),
                 settling_time(t[m], logs["h_int"][m], floor=NOISE["h_int"]))
    if settle >= FAST_SHARE * t[-1]:
        return None
    return max(settle, 2 * float(np.median(np.diff(t))))


def _time_axis(ax, linthresh):
    """`t [s]` below `ax`; symlog (linear below `linthresh`) for a run that settles early."""
    ax.xaxis.set_tick_params(labelbottom=True)  # every panel readable on its own, shared axes too
    if linthresh is None:
        ax.set_xlabel("t [s]")
        return
    ax.set_xscale("symlog", linthresh=linthresh, linscale=0.5)
    ax.set_xlabel(f"t [s] (linear up to {linthresh * 1e3:.3g} ms, where the action is; log after)")


def waypoint_times(scenario) -> np.ndarray:
    """[0, t_1, ..., t_N]: when the reference reaches each waypoint."""
    return np.cumsum([0.0] + [float(w.duration) for w in scenario.waypoints])


def _sample(t, values, at):
    return np.array([[np.interp(a, t, values[:, i]) for i in range(values.shape[1])] for a in at])


def _coincident(points, distance):
    """Indices of `points` in groups, each of the points within `distance` of its group's first one."""
    groups, left = [], list(range(len(points)))
    while left:
        near = [i for i in left if np.linalg.norm(points[i] - points[left[0]]) < distance]
        groups.append(near)
        left = [i for i in left if i not in near]
    return groups


def _top_view(ax, r):
    """The path of the absolute frame (the object's) from above, the waypoints numbered."""
    logs, t = r.logs, r.logs["t"]
    ax.plot(logs["p_ad"][:, 0], logs["p_ad"][:, 1], "k:", lw=1.2, label=r"desired $p_{ad}$")
    ax.plot(logs["p_a"][:, 0], logs["p_a"][:, 1], color="C2", lw=2, alpha=0.7, label=r"actual $p_a$")
    wp = _sample(t, logs["p_ad"], waypoint_times(r.scenario))[:, :2]
    names = ["start"] + [w.name or f"waypoint {i + 1}" for i, w in enumerate(r.scenario.waypoints)]
    span = np.ptp(np.r_[logs["p_ad"][:, :2], logs["p_a"][:, :2]], axis=0).max()
    for group in _coincident(wp, 0.02 * max(span, 0.1)):  # one marker for waypoints seen as one point
        numbers = ",".join(str(i) for i in group)
        ax.plot(*wp[group[0]], marker=f"${numbers}$", ms=9 * max(1, 0.6 * len(numbers)), color="C3", ls="none",
                label=f"{numbers.replace(',', ', ')}: {', '.join(names[i] for i in group)}")
    ax.margins(0.08)  # the numbered markers at the path's ends inside the axes
    ax.set_aspect("equal", adjustable="datalim" if span >= 1e-3 else "box")
    if span < 1e-3:  # a hold: a path of noise
        cx, cy = logs["p_ad"][0, :2]
        ax.set_xlim(cx - 0.05, cx + 0.05)
        ax.set_ylim(cy - 0.05, cy + 0.05)
        note(ax, "the object holds still")
    ax.set_xlabel("x [m] (world)")
    ax.set_ylabel("y [m]")
    ax.set_title("object path from above", fontsize=8)
    legend(ax)


def plot_tracking(r, path, fmt="png"):
    logs, t = r.logs, r.logs["t"]
    lin = _time_scale(r)
    fig, axes = figure(3, 2, (13, 9.5))
    for row, (des, act, sym) in enumerate((("p_ad", "p_a", r"p_a"), ("p_rd_a", "p_r_a", r"p_r^a"))):
        ax = axes[row, 0]
        for i, c in enumerate(XYZ):
            ax.plot(t, logs[act][:, i], color=f"C{i}", label=f"${sym}$ {c}")
        for i in range(3):
            ax.plot(t, logs[des][:, i], color="k", ls=":", lw=1.0, label="desired" if i == 0 else None)
        ax.set_ylabel(("absolute" if row == 0 else "relative") + " position [m]")
        legend(ax)
    axes[0, 0].set_title("absolute position $p_a$ against $p_{ad}$ (dotted)", fontsize=8)
    axes[1, 0].set_title("relative position $p_r^a$ (frame a) against $p_{rd}^a$ (dotted)", fontsize=8)
    _top_view(axes[0, 1], r)
    log_floor(axes[1, 1], t, [(r"absolute $\|p_{ad} - p_a\|$", 1e3 * logs["absolute_position_error"], {}),
                               (r"relative $\|p_{rd}^a - p_r^a\|$", 1e3 * logs["relative_position_error"], {})],
               1e-6, "mm")
    axes[1, 1].set_ylabel("position error [mm]")
    log_floor(axes[2, 1], t, [(r"absolute $\angle(R_{ad}^T R_a)$", np.degrees(logs["absolute_orientation_error"]),
                                {}),
                               (r"relative $\angle(R_{rd}^{1T} R_r^1)$",
                                np.degrees(logs["relative_orientation_error"]), {})], 1e-6, "deg")
    axes[2, 1].set_ylabel("orientation error [deg]")
    if "e" in logs:
        e = logs["e"]
        log_floor(axes[2, 0], t, [(name, np.linalg.norm(e[:, rows], axis=1), {}) for name, rows in (
            (r"$e_{a}$ position", slice(0, 3)), (r"$e_{a}$ orientation", slice(3, 6)),
            (r"$e_{r}$ position", slice(6, 9)), (r"$e_{r}$ orientation", slice(9, 12)))], 1e-12, "m, rad")
        axes[2, 0].set_ylabel(r"CLIK error $\|e\|$ (3.24)-(3.25) [m, rad]")
        clik_axes = (axes[2, 0],)
    else:  # a constant set point q_d: the controller has no CLIK
        axes[2, 0].text(0.5, 0.5, "nothing to show: no CLIK (constant set point q_d)", transform=axes[2, 0].transAxes,
                        ha="center", va="center", fontsize=8)
        axes[2, 0].set_axis_off()
        clik_axes = ()
    for ax in (axes[0, 0], axes[1, 0], axes[1, 1], *clik_axes, axes[2, 1]):
        _time_axis(ax, lin)
        legend(ax)
    return save(fig, f"{r.scenario.name}: desired against actual pose", path, fmt)


def _percent_panel(ax, t, values, limits, names, k, what):
    """Each joint's share of its limit (joint j in C_j, the arm's line style), the +-100 % band."""
    for j, (name, colour) in enumerate(zip(names, joint_colours(len(names)))):
        ax.plot(t, 100 * values[:, j], color=colour, ls=ARM_STYLES[k % 2], lw=1.2,
                label=f"{name} (peak {100 * np.abs(values[:, j]).max():.0f} %, limit {limits[j]:.3g})")
    top = max(110.0, 100 * float(np.abs(values).max()) * 1.1)
    ax.axhspan(100, top, color="0.5", alpha=0.15, lw=0)
    ax.axhspan(-top, -100, color="0.5", alpha=0.15, lw=0)
    ax.axhline(100, color="k", lw=0.9, label=f"\u00b1100 %: the {what}")
    ax.axhline(-100, color="k", lw=0.9)
    ax.set_ylim(-top, top)


def plot_torques(r, path, fmt="png"):
    logs, t, layout = r.logs, r.logs["t"], r.layout
    lin = _time_scale(r)
    limits = np.asarray(layout["limits"]["effort_N_m"])
    arms = layout["arms"]
    fig, axes = figure(len(arms), 1, (11, 3.6 * len(arms)), sharex=True, squeeze=False)
    for k, arm in enumerate(arms):
        cols = arm["tau"]
        ax = axes[k, 0]
        _percent_panel(ax, t, logs["tau"][:, cols] / limits[cols], limits[cols], arm["joints"], k,
                       "effort limit (N m in each label)")
        sat = np.any(np.abs(logs["tau_commanded"][:, cols] - logs["tau"][:, cols]) > 1e-9, axis=1)
        if sat.any():
            ax.plot(t[sat], np.full(sat.sum(), 100.0), "rx", ms=4, label=f"saturated ({sat.sum()} samples)")
        ax.set_ylabel(rf"{arm['name']}: $\tau$ [% of limit]")
        legend(ax)
        _time_axis(ax, lin)
    return save(fig, f"{r.scenario.name}: applied joint torques against the effort limits", path, fmt)


def plot_joints(r, path, fmt="png"):
    logs, t, layout = r.logs, r.logs["t"], r.layout
    lin = _time_scale(r)
    lo, hi = (np.asarray(layout["limits"][k]) for k in ("q_lower_rad", "q_upper_rad"))
    v_hi = np.asarray(layout["limits"]["v_upper_rad_s"])
    arms = layout["arms"]
    fig, axes = figure(len(arms), 2, (15, 3.6 * len(arms)), sharex=True, squeeze=False)
    for k, arm in enumerate(arms):
        qc, vc, mc = arm["x_q"], arm["x_v"], arm["q_d"]
        mid, half = (hi[mc] + lo[mc]) / 2, (hi[mc] - lo[mc]) / 2
        _percent_panel(axes[k, 0], t, (logs["x"][:, qc] - mid) / half, np.degrees(hi[mc]), arm["joints"], k,
                       "position limit (\u00b1 deg in each label)")
        axes[k, 0].set_ylabel(f"{arm['name']}: $q$ [% of range]")
        _percent_panel(axes[k, 1], t, logs["x"][:, vc] / v_hi[mc], np.degrees(v_hi[mc]), arm["joints"], k,
                       "velocity limit (deg/s in each label)")
        axes[k, 1].set_ylabel(rf"{arm['name']}: $\dot q$ [% of limit]")
    for ax in axes.flat:
        legend(ax)
        _time_axis(ax, lin)
    return save(fig, f"{r.scenario.name}: joint positions and velocities against their limits "
                      "(0 % = middle of the range)", path, fmt)


def _transient_window(r):
    """(t_end, settle) of a run whose internal wrench settles in the first few percent of the run
    (module docstring): the first max(TRANSIENT_SAMPLES log periods, 3 x settle) seconds; else None."""
    logs, t = r.logs, r.logs["t"]
    m = t >= logs["measured_from"][0]
    h = logs["h_int"][m]
    if m.sum() < 2 or np.ptp(h, axis=0).max() <= NOISE["h_int"]:
        return None
    settle = settling_time(t[m], h, floor=NOISE["h_int"])
    if settle >= FAST_SHARE * t[-1]:
        return None
    return min(float(t[-1]), max(TRANSIENT_SAMPLES * float(np.median(np.diff(t))), 3 * settle)), settle


def _transient_panel(ax, r, rows, sym, unit, floor, window):
    """|h_int - h_int,ss| per axis over the first `window` = (t_end, settle) seconds on a log axis,
    each log sample marked; h_int,ss is the predicted steady state, else the final sample."""
    logs, t = r.logs, r.logs["t"]
    t_end, settle = window
    m = (t >= logs["measured_from"][0]) & (t <= t_end + 1e-12)
    p = (r.summary or {}).get("prediction")
    ref, by = (np.asarray(p["predicted"])[rows], p["equation"]) if p is not None else (logs["h_int"][-1, rows], None)
    dev = logs["h_int"][m, rows] - ref
    log_floor(ax, t[m], [(f"$|{sym} - {sym}^{{ss}}|$ {c}", dev[:, i], {"color": f"C{i}", "marker": "o", "ms": 3})
                          for i, c in enumerate(XYZ)], floor, unit)
    ax.set_xlim(0.0, t_end)
    period = float(np.median(np.diff(t)))
    ax.set_xlabel(f"t [s] (the first {t_end * 1e3:.3g} ms; markers: the log samples, every {period * 1e3:.3g} ms)")
    ax.set_ylabel(f"$|{sym} - {sym}^{{ss}}|$ [{unit}]")
    ax.set_title(f"the transient: ${sym}$'s distance from its steady state "
                 + (f"predicted by {by}" if by else "(its final sample)"), fontsize=8)
    if settle <= period:
        note(ax, f"it settles within one log period ({period * 1e3:.3g} ms):\n"
                  "the fast part of the decay lies between two samples")


def plot_wrenches(r, path, fmt="png"):
    from dualarm_drake.app.summary import format_quantity

    logs, t = r.logs, r.logs["t"]
    lin = _time_scale(r)
    m = t >= logs["measured_from"][0]
    tm = t[m]
    window = _transient_window(r)
    fig, axes = figure(3 if window else 2, 2, (14, 11 if window else 7.5))
    run_axes = axes[:2].ravel()
    for ax in run_axes[1:]:
        ax.sharex(run_axes[0])
    for k in range(len(r.layout["grasp_frames"])):
        dark, light = HAND_COLOURS[k % 2]
        for i, c in enumerate(XYZ):
            axes[0, 0].plot(tm, logs["h"][m, 6 * k + i], color=dark, ls=STYLES[i], label=f"$f_{{{k + 1}}}$ {c}")
            axes[0, 1].plot(tm, logs["h"][m, 6 * k + 3 + i], color=light, ls=STYLES[i],
                            label=rf"$\mu_{{{k + 1}}}$ {c}")
    axes[0, 0].set_ylabel("hand force on the object [N]")
    axes[0, 1].set_ylabel("hand moment on the object [N m]")
    p = (r.summary or {}).get("prediction")
    hold_from = waypoint_times(r.scenario)[-1]
    for col, (rows, sym, unit, floor) in enumerate(((slice(0, 3), r"f_{\mathrm{int}}", "N", 1e-3),
                                                   (slice(3, 6), r"\mu_{\mathrm{int}}", "N m", 1e-4))):
        ax = axes[1, col]
        for i, c in enumerate(XYZ):
            ax.plot(tm, logs["h_int"][m, rows][:, i], color=f"C{i}", label=f"${sym}$ {c}")
        if p is not None:
            for i in range(3):
                ax.hlines(p["predicted"][rows][i], hold_from, t[-1], colors="k", linestyles=(0, (1, 2)),
                          lw=1.6, zorder=5, label=f"predicted {p['equation']}" if i == 0 else None)
            pred, final = np.linalg.norm(p["predicted"][rows]), np.linalg.norm(p["final"][rows])
            ax.set_title(f"$|{sym}|$: predicted {format_quantity(pred, unit)} by {p['equation']}, "
                         f"final {format_quantity(final, unit)}", fontsize=8)
        ax.set_ylabel(f"internal {'force' if col == 0 else 'moment'} ${sym}$ [{unit}]")
        scaled = figures.scale_past_first_sample(ax, tm, logs["h_int"][m, rows], [f"${sym}$ {c}" for c in XYZ], unit)
        linear_floor(ax, scaled, floor, unit)
        if window:
            _transient_panel(axes[2, col], r, rows, sym, unit, floor * 1e-3, window)
    for ax in run_axes:
        legend(ax, ncol=2 if ax in axes[0] else 1)
        _time_axis(ax, lin)
    if window:
        for ax in axes[2]:
            legend(ax)
    title = f"{r.scenario.name}: measured hand wrenches $h$ and internal wrench $h_{{int}} = V^\\# h$ (3.60)"
    if p is not None:
        title += f"\n(black dotted: the steady state predicted by {p['equation']}, from the last waypoint on)"
    return save(fig, title, path, fmt)


#: Energies and powers below these are numerical noise (a still hold): J, W.
LYAPUNOV_NOISE = {"J": 1e-9, "W": 1e-9}


def plot_lyapunov(r, path, fmt="png"):
    from dualarm_drake.analysis.energy import power_balance

    logs, t = r.logs, r.logs["t"]
    lin = _time_scale(r)
    V, D = logs["V"][:, 0], logs["dissipation"][:, 0]
    has_o = "V_o" in logs
    supply = logs["supply"][:, 0] if "supply" in logs else np.zeros_like(V)
    fig, axes = figure(3, 1, (11, 9), sharex=True)
    axes[0].plot(t, V, color="C0", label=r"$V$ (3.44)")
    if has_o:
        V_o = logs["V_o"][:, 0]
        axes[0].plot(t, V_o - (V_o[0] - V[0]), color="C1", ls="--", label=r"$V_o$ (3.56), shifted to $V(0)$")
    axes[0].set_ylabel("Lyapunov function [J]")
    linear_floor(axes[0], np.c_[V, V_o - V_o[0]] if has_o else V, LYAPUNOV_NOISE["J"], "J")
    tm = 0.5 * (t[1:] + t[:-1])
    s_mid = 0.5 * (supply[1:] + supply[:-1])
    b = power_balance(t, V, D)
    axes[1].plot(tm, b.dVdt, color="C0", label=r"$dV/dt$ (finite difference)")
    if has_o:
        axes[1].plot(tm, np.diff(V_o) / np.diff(t), color="C1", ls="--", lw=1.2, label=r"$dV_o/dt$")
    axes[1].plot(tm, -b.dissipation_mid, color="C2", ls="--", label=r"$-\dot q^T K_d \dot q$")
    supply_label = r"supply $\dot q^T K_d \dot q_d + \tilde q^T K_p \dot q_d$" + (
        r" $+ \dot q^T \tau_{ff}$" if r.scenario.controller.inertia_feedforward else "")
    axes[1].plot(tm, s_mid, color="C4", ls=":", label=supply_label)
    axes[1].plot(tm, s_mid - b.dissipation_mid, color="k", lw=0.8, ls="-.", label="dissipation + supply")
    axes[1].set_ylabel("power [W]")
    linear_floor(axes[1], np.c_[b.dVdt, -b.dissipation_mid, s_mid], LYAPUNOV_NOISE["W"], "W")
    series = [(r"$V$: $dV/dt + \dot q^T K_d \dot q$ - supply", b.residual - s_mid, {"color": "C0"})]
    if has_o:
        bo = power_balance(t, V_o, D)
        series.append((r"$V_o$: the same", bo.residual - s_mid, {"color": "C1", "ls": "--"}))
    log_floor(axes[2], tm, series, 1e-9, "W")
    if r.scenario.controller.inertia_feedforward:
        note(axes[2], "inertia_feedforward: the supply holds $\\dot q^T \\tau_{ff}$, with $\\ddot q_d$\n"
                       "differenced over the log period (the controller differences\n"
                       "over its own: the residual while the reference moves)")
    axes[2].set_ylabel("balance residual [W]")
    for ax in axes:
        legend(ax)
        _time_axis(ax, lin)
    title = (f"{r.scenario.name}: Lyapunov functions and the power balance (3.48)\n"
             r"$dV/dt = -\dot q^T K_d \dot q$ + supply of a moving $q_d$; with a gravity estimate error "
             r"$V_o$ (3.56) is the function that balances")
    return save(fig, title, path, fmt)


#: The safety monitors' run-time signals as plotted: (label, unit shown, scale from SI).
MONITOR_LABELS = {
    "internal_force": (r"internal force $|f_{\mathrm{int}}|$", "N", 1.0),
    "internal_moment": (r"internal moment $|\mu_{\mathrm{int}}|$", "N m", 1.0),
    "closed_chain_gap": ("closed-chain gap", "mm", 1e3),
    "task_position_error": (r"absolute position error $|p_a - p_{ad}|$", "mm", 1e3),
    "relative_position_error": (r"relative position error $|p_r^a - p_{rd}^a|$", "mm", 1e3),
    "joint_limit_margin": ("smallest joint-limit margin", "deg", 180 / np.pi),
    "joint_velocity_share": (r"largest joint speed $|\dot q_i|$, share of its velocity limit", "%", 100.0),
}


MONITOR_RANGE = 1e-6  # the monitors' log axes reach down to this share of each limit


def plot_monitors(logs: dict, violations: list, config, path, name: str = "", fmt: str = "png", linthresh=None):
    """monitors: each run-time signal of the safety monitor (systems/safety_monitor.py) in its
    unit against its absolute limit (`config`, a MonitorConfig) on a log axis, the violations marked."""
    from dualarm_drake.analysis.monitors import draw_violation_markers
    from dualarm_drake.systems.safety_monitor import RUNTIME_SIGNALS, runtime_limits

    t, s = logs["t"], logs["monitor_signals"]
    limits = runtime_limits(config)
    rows = (len(RUNTIME_SIGNALS) + 1) // 2
    fig, axes = figure(rows, 2, (13, 2.7 * rows), sharex=True)
    for ax in axes.flat[len(RUNTIME_SIGNALS):]:
        ax.remove()  # an odd number of signals
    for ax, (i, (signal, _, _, sense)) in zip(axes.flat, enumerate(RUNTIME_SIGNALS)):
        label, unit, scale = MONITOR_LABELS[signal]
        value, limit = scale * s[:, i], scale * limits[i]  # a margin past its limit is negative
        floor = MONITOR_RANGE * limit  # a log axis: the signal and its limit both readable
        ax.semilogy(t, np.maximum(value, floor), color="C0", lw=1.2, label=label)
        ax.axhline(limit, color="red", lw=0.9,
                   label=f"limit: {'at least' if sense == 'min' else 'at most'} {limit:.4g} {unit}")
        # Up to the decade above both, a labelled tick at every decade: the signal's size readable.
        low = max(floor, min(limit, float(value.min())))  # no empty decades below the data and the limit
        ax.set_ylim(low / 2, 10 ** np.ceil(np.log10(1.5 * max(limit, float(value.max())))))
        ax.yaxis.set_major_locator(LogLocator(base=10, numticks=30))
        ax.tick_params(axis="y", labelsize=8)
        if np.any(value < floor):
            note(ax, f"values below {floor:.1e} {unit} drawn at it")
        ax.set_ylabel(f"[{unit}]")
        ax.set_title(label, fontsize=8)
        draw_violation_markers(ax, [v for v in violations if v["monitor"] == signal])
        legend(ax)
        _time_axis(ax, linthresh)
    others = [v["monitor"] for v in violations if v["monitor"] not in MONITOR_LABELS]
    verdict = f"{len(violations)} violation(s)" if violations else "no violation"
    title = f"{name}: safety monitors against their limits, {verdict}"
    if others:
        title += f"\n(from the logs: {', '.join(sorted(set(others)))})"
    return save(fig, title, path, fmt)


def plot_run(results, out_dir, fmt: str = "png") -> list:
    """Every plot of a saved run (app.results.Results); returns the written paths."""
    if fmt not in ("png", "svg", "pdf"):
        raise ValueError(f"fmt must be png, svg or pdf, got {fmt!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if len(results.logs["t"]) < 2:
        return []
    files = [
        plot_tracking(results, out_dir / "task_errors", fmt),
        plot_torques(results, out_dir / "joint_torques", fmt),
        plot_joints(results, out_dir / "joints", fmt),
        plot_wrenches(results, out_dir / "wrenches", fmt),
        plot_lyapunov(results, out_dir / "lyapunov", fmt),
    ]
    from dualarm_drake.systems.safety_monitor import RUNTIME_SIGNALS

    monitor_columns = results.logs["monitor_signals"].shape[1] if "monitor_signals" in results.logs else None
    if monitor_columns is not None and monitor_columns != len(RUNTIME_SIGNALS):
        warnings.warn(f"monitors.png not drawn: the logs' monitor_signals has {monitor_columns} columns, this "
                      f"version's monitors {len(RUNTIME_SIGNALS)} (a folder of an older dualarm_drake; rerun it)",
                      stacklevel=2)
    elif monitor_columns is not None:
        files.append(plot_monitors(results.logs, results.metrics.get("violations", []), results.scenario.monitors,
                                   out_dir / "monitors", results.scenario.name, fmt, _time_scale(results)))
    return files


def plot_hold(result, path):
    """hold.png of `dualarm hold`: the hands' forces, h_int and the joints' drift."""
    fig, axes = figure(3, 1, (10, 8), sharex=True)
    t = result.t
    for k in range(2):
        dark, _ = HAND_COLOURS[k]
        for i, name in enumerate(XYZ):
            axes[0].plot(t, result.h[:, 6 * k + i], color=dark, ls=STYLES[i], label=f"$f_{k + 1}$ {name}")
    axes[0].axhline(result.g_o[2] / 2, color="k", lw=0.5, label="half the object's weight")
    axes[0].set_ylabel("hand force on object [N]")
    for i, name in enumerate(XYZ):
        axes[1].plot(t, result.h_int[:, i], color=f"C{i}", label=rf"$f_{{\mathrm{{int}}}}$ {name}")
        axes[1].plot(t, result.h_int[:, 3 + i], color=f"C{i}", ls="--", label=rf"$\mu_{{\mathrm{{int}}}}$ {name}")
    axes[1].set_ylabel(r"$h_{\mathrm{int}}$ [N, N m]")
    linear_floor(axes[1], result.h_int, 1e-3, "N, N m")
    n = len(result.q0)
    for j, colour in enumerate(joint_colours(n // 2)):
        for k in range(2):
            axes[2].plot(t, result.x[:, k * n // 2 + j] - result.q0[k * n // 2 + j], color=colour,
                         ls=ARM_STYLES[k], label=f"arm {k + 1} joint {j + 1}")
    axes[2].set_ylabel(r"$q - q_0$ [rad]")
    linear_floor(axes[2], result.x[:, :n] - result.q0, 1e-6, "rad")
    for ax in axes:
        legend(ax, ncol=2)
        ax.set_xlabel("t [s]")
    save(fig, "static hold: measured grasp wrenches", Path(path).with_suffix(""), "png")
