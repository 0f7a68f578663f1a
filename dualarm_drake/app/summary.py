"""The summary `dualarm simulate` prints: final and peak values with units
that fit their size, the chapter's prediction of the steady internal force
where the scenario has one, and one verdict per thing judged.

The prediction is the rest-state condition on h_int = V# h of
`analysis.rest.rest_conditions`, evaluated at the run's final state:

  PD law at an inconsistent set point:   h_int,ss = V# (J^T)# Kp q~_ss         (3.39)
  filtered law, exact gravity:           h_int,ss = 0                          (3.43)
  object-mass error (filtered):          h_int,ss = 0                          (3.53)
  arm-gravity error:                     h_int,ss = -V# (J^T)# (g - g^)        (3.59)
  force loop:                            h_int,ss = h_int,d + b / (1 + K_F)    (3.63)

It holds at rest, so it is stated only when the reference holds still at the
end and the arms have stopped (max |qdot| below REST_SPEED).  The verdicts:

  internal force   the final measured h_int against that prediction: force within
                   1e-3 of the larger of |predicted| and the object's weight (moment
                   likewise, with the weight times 0.1 m)
  tracking         the final absolute and relative pose errors against the scenario's
                   `tracking` tolerance (TrackingTolerance), when it states one
  safety monitors  the monitors' violations (analysis.monitors)
"""

import math
from dataclasses import dataclass

import numpy as np

REST_SPEED = 1e-3  # rad/s: the arms count as at rest below this joint speed
REL_TOL = 1e-3


@dataclass
class TrackingTolerance:
    """The scenario's `tracking:` section: how far the final absolute and relative
    poses may be from the reference (3.1)-(3.5) for the summary to judge the
    tracking good.  Without it the tracking is reported, not judged."""

    position: float = 0.001  # m, |p_ad - p_a| and |p_rd^a - p_r^a| at the end
    orientation: float = 0.01  # rad, the absolute and relative orientation errors at the end

    def validate(self, prefix: str = "tracking") -> None:
        for name in ("position", "orientation"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value > 0):
                raise ValueError(f"{prefix}.{name} must be a positive, finite number, got {value!r}")


#: Units a value is printed in with an SI prefix, and those given in a prefixed unit: (base unit, factor).
_SI_UNITS = ("m", "N", "N m", "J", "W", "s")
_SCALED = {"mm": ("m", 1e-3)}
_PREFIXES = ((1e3, "k"), (1.0, ""), (1e-3, "m"), (1e-6, "\u00b5"), (1e-9, "n"), (1e-12, "p"))


def format_quantity(value, unit: str, digits: int = 4) -> str:
    """`value` in `unit` with the SI prefix that fits its size: 5.273e-06 mm is "5.273 nm"."""
    if value is None:
        return ""
    value = float(value)
    base, factor = _SCALED.get(unit, (unit, 1.0))
    if base not in _SI_UNITS or value == 0.0 or not math.isfinite(value):
        return f"{value:.{digits}g} {unit}".rstrip()
    value *= factor
    scale, prefix = next(((f, p) for f, p in _PREFIXES if abs(value) >= f * (1 - 0.5 * 10.0 ** -digits)),
                         _PREFIXES[-1])
    return f"{value / scale:.{digits}g} {prefix}{base}"


def _row(name, unit, final, peak, scale=1.0, note=""):
    return {"name": name, "unit": unit, "final": None if final is None else float(final) * scale,
            "peak": None if peak is None else float(peak) * scale, "note": note}


def _norms(a):
    return np.linalg.norm(a, axis=1)


def summary_rows(logs: dict, metrics: dict, effort_limits, velocity_limits, joint_names=None,
                 velocity_names=None) -> list[dict]:
    """Final and peak values of a run's logs (units in each row; final None where only the peak is kept);
    effort_limits and velocity_limits: the arms' (N m, rad/s, one per joint); joint_names and
    velocity_names name the torques' and the velocities' joints."""
    measured = logs["t"] >= logs["measured_from"][0]
    f_int, mu_int = _norms(logs["h_int"][measured, :3]), _norms(logs["h_int"][measured, 3:])
    effort = np.asarray(effort_limits, dtype=float)
    percent = 100.0 * np.abs(logs["tau"]) / effort
    n = len(velocity_limits)
    speed = 100.0 * np.abs(logs["x"][:, n:2 * n]) / np.asarray(velocity_limits, dtype=float)
    V = logs["V"][:, 0]
    rows = [
        _row("absolute position error |p_ad - p_a|", "mm", logs["absolute_position_error"][-1],
             logs["absolute_position_error"].max(), 1e3),
        _row("absolute orientation error", "deg", logs["absolute_orientation_error"][-1],
             logs["absolute_orientation_error"].max(), 180 / np.pi),
        _row("relative position error |p_rd^a - p_r^a|", "mm", logs["relative_position_error"][-1],
             logs["relative_position_error"].max(), 1e3),
        _row("relative orientation error", "deg", logs["relative_orientation_error"][-1],
             logs["relative_orientation_error"].max(), 180 / np.pi),
        _row("internal force |f_int|", "N", f_int[-1] if len(f_int) else None, f_int.max() if len(f_int) else None),
        _row("internal moment |mu_int|", "N m", mu_int[-1] if len(mu_int) else None,
             mu_int.max() if len(mu_int) else None),
        _row("closed-chain gap", "mm", None, metrics["closed_chain_gap_max_m"], 1e3, note="peak only"),
        _row("joint torque, largest share of its effort limit", "%", percent[-1].max(), percent.max(),
             note=f"{_joint(joint_names, int(np.argmax(percent.max(axis=0))))} at the peak"),
        _row("joint speed, largest share of its velocity limit", "%", speed[-1].max(), speed.max(),
             note=f"{_joint(velocity_names, int(np.argmax(speed.max(axis=0))))} at the peak"),
        _row("Lyapunov function V (3.44)", "J", V[-1], V.max()),
    ]
    return rows


def _joint(names, j):
    return names[j] if names is not None and j < len(names) else f"joint {j}"


def steady_state_prediction(loop, logs: dict) -> dict | None:
    """The predicted steady internal force at the run's final state (module
    docstring), or None when the reference still moves at the end."""
    from dualarm_drake.analysis.rest import rest_conditions
    from dualarm_drake.station.station import object_estimate_from_station

    station, config = loop.station, loop.scenario.controller
    t = logs["t"]
    if len(t) < 2 or loop.dual_arm_loop.reference.end_time() >= t[-1]:
        return None
    report = rest_conditions(station.control_model, config, object_estimate_from_station(station), logs["x"][-1],
                             logs["h"][-1], logs["q_d"][-1], station.object_body.default_mass())
    c = report.get("h_int = V# h")
    equation = c.equation
    if equation == "(3.43)" and config.object_mass_factor != 1.0:
        equation = "(3.53)"  # an object-mass error: the equilibrium moves, the internal force stays zero
    law = {"(3.39)": "PD law (3.38) at its set point, h_int = V# (J^T)# Kp q~",
           "(3.43)": "filtered law with exact gravity, h_int = 0",
           "(3.53)": "object-mass error under the filtered law, h_int = 0",
           "(3.59)": "arm-gravity error, h_int = -V# (J^T)# (g - g^)",
           "(3.63)": "force loop, h_int = h_int,d + b / (1 + K_F)"}
    weight = station.object_body.default_mass() * np.linalg.norm(station.plant.gravity_field().gravity_vector())
    return {
        "equation": equation,
        "law": law.get(equation, ""),
        "predicted": c.predicted.tolist(),
        "final": logs["h_int"][-1].tolist(),
        "speed_rad_s": float(report.speed),
        "at_rest": bool(report.speed < REST_SPEED),
        "tolerance_N": REL_TOL * max(float(np.linalg.norm(c.predicted[:3])), weight),
        "tolerance_N_m": REL_TOL * max(float(np.linalg.norm(c.predicted[3:])), 0.1 * weight),
    }


def saturation(logs: dict) -> dict:
    """How many logged samples have a joint at its effort limit, of how many, and whether the last has."""
    from dualarm_drake.analysis.monitors import saturated_samples

    sat = saturated_samples(logs)
    return {"samples": int(sat.sum()), "of": int(len(sat)), "last": bool(sat[-1]) if len(sat) else False}


def force_verdict(prediction: dict | None) -> dict:
    """The final internal wrench against the chapter's rest-state prediction (module docstring)."""
    judges = "internal force against its rest-state prediction"
    if prediction is None:
        return {"judges": judges, "ok": None, "text": "not judged: the reference moves until the end"}
    p, f = np.asarray(prediction["predicted"]), np.asarray(prediction["final"])
    df, dm = np.linalg.norm(f[:3] - p[:3]), np.linalg.norm(f[3:] - p[3:])
    eq = prediction["equation"]
    judges = f"internal force against its rest-state prediction {eq}"
    what = (f"final |f_int| {format_quantity(np.linalg.norm(f[:3]), 'N')}, |mu_int| "
            f"{format_quantity(np.linalg.norm(f[3:]), 'N m')} against {format_quantity(np.linalg.norm(p[:3]), 'N')}, "
            f"{format_quantity(np.linalg.norm(p[3:]), 'N m')} predicted")
    if not prediction["at_rest"]:
        return {"judges": judges, "ok": False,
                "text": f"NOT AT REST at the end (max |qdot| {prediction['speed_rad_s']:.2g} rad/s): {what}; "
                        "the prediction holds at rest"}
    ok = bool(df <= prediction["tolerance_N"] and dm <= prediction["tolerance_N_m"])
    return {"judges": judges, "ok": ok,
            "text": f"{'AGREES' if ok else 'DIFFERS'}: {what} (off by {format_quantity(df, 'N')}, "
                    f"{format_quantity(dm, 'N m')}; tolerance {format_quantity(prediction['tolerance_N'], 'N')}, "
                    f"{format_quantity(prediction['tolerance_N_m'], 'N m')})"}


def tracking_verdict(logs: dict, tolerance: TrackingTolerance | None) -> dict:
    """The final pose errors against the scenario's `tracking` tolerance; reported, not judged, without one."""
    position = max(float(logs[k][-1]) for k in ("absolute_position_error", "relative_position_error"))
    orientation = max(float(logs[k][-1]) for k in ("absolute_orientation_error", "relative_orientation_error"))
    what = (f"final position error {format_quantity(position, 'm')}, orientation error "
            f"{np.degrees(orientation):.3g} deg (the larger of absolute and relative)")
    if tolerance is None:
        return {"judges": "tracking", "ok": None,
                "text": f"not judged (the scenario states no `tracking` tolerance): {what}"}
    ok = bool(position <= tolerance.position and orientation <= tolerance.orientation)
    return {"judges": "tracking against the scenario's tolerance", "ok": ok,
            "text": f"{'WITHIN' if ok else 'OUTSIDE'}: {what}; tolerance {format_quantity(tolerance.position, 'm')}, "
                    f"{np.degrees(tolerance.orientation):.3g} deg"}


def monitor_verdict(metrics: dict) -> dict:
    """The safety monitors' violations (analysis.monitors), each on its own line."""
    from dualarm_drake.analysis.monitors import format_violation

    violations = metrics.get("violations") or []
    lines = [format_violation(v) for v in violations]
    if metrics.get("stopped_on_violation"):
        lines.insert(0, f"stopped on violation: {metrics['stopped_on_violation']}")
    text = f"{len(violations)} violation(s)" if violations else "no violation"
    return {"judges": "safety monitors", "ok": not violations, "text": text, "details": lines}


def verdicts(logs: dict, metrics: dict, prediction: dict | None, tolerance: TrackingTolerance | None) -> list[dict]:
    """One verdict per thing judged: {judges, ok (None: not judged), text}."""
    if metrics.get("failure"):
        return [{"judges": "the run", "ok": False, "text": f"FAILED: {metrics['failure']}"}]
    out = [force_verdict(prediction)]
    if len(logs["t"]):
        out.append(tracking_verdict(logs, tolerance))
    return out + [monitor_verdict(metrics)]


def energy_channels(loop, logs: dict) -> dict:
    """V_o (3.56) along the run (analysis.energy.lyapunov_from_log, its own
    route) and the supply of a moving set point,
    qdot^T Kd qdot_d + q~^T Kp qdot_d (+ qdot^T tau_ff with the inertia
    feed-forward), so that dV/dt = -qdot^T Kd qdot + supply can be drawn
    (app.analyze states the same balance)."""
    from dualarm_drake.analysis.energy import lyapunov_from_log
    from dualarm_drake.station.station import object_estimate_from_station

    station, cfg = loop.station, loop.scenario.controller
    if len(logs["t"]) < 2:
        return {}
    log = lyapunov_from_log(station.plant, cfg.kp, cfg.kd, logs["x"], logs["q_d"],
                            object_estimate_from_station(station), cfg.object_mass_factor, cfg.arm_gravity_factor)
    n = logs["q_d"].shape[1]
    v = logs["x"][:, station.plant.num_positions():][:, :n]
    q_tilde = logs["q_d"] - logs["x"][:, :n]
    kp, kd = np.asarray(cfg.kp, dtype=float), np.asarray(cfg.kd, dtype=float)
    supply = np.einsum("ij,j,ij->i", v, kd, logs["qdot_d"]) + np.einsum("ij,j,ij->i", q_tilde, kp, logs["qdot_d"])
    if cfg.inertia_feedforward:
        supply += feedforward_power(station.control_model, logs["x"][:, :n], v, logs["qdot_d"], logs["t"])
    return {"V_o": log.V_o[:, None], "supply": supply[:, None]}


def feedforward_power(model, q, v, qdot_d, t) -> np.ndarray:
    """qdot^T tau_ff at each log sample: the power that the [extension] inertia
    feed-forward M(q) qddot_d + C(q, qdot_d) qdot_d feeds into V (3.44), from the
    controller's own law (controller_law.inertia_feedforward) on the control
    model.  qddot_d is the backward difference over the log period, where the
    controller differences over its own period: the balance closes to that
    difference (the plot's residual)."""
    from dualarm_drake.systems.controller_law import inertia_feedforward

    plant = model.plant
    context = plant.CreateDefaultContext()
    power = np.zeros(len(t))
    for k in range(len(t)):
        plant.SetPositions(context, q[k])
        plant.SetVelocities(context, qdot_d[k])
        M = plant.CalcMassMatrix(context)
        C_qdot_d = plant.CalcBiasTerm(context)  # C(q, qdot_d) qdot_d
        previous, dt = (qdot_d[k - 1], t[k] - t[k - 1]) if k > 0 else (qdot_d[k], 1.0)
        tau_ff = inertia_feedforward.py_func(M, C_qdot_d, qdot_d[k], previous, k > 0, dt)
        power[k] = v[k] @ tau_ff
    return power


def summarize(loop, logs: dict, metrics: dict, joint_names=None) -> dict:
    """The summary of a run of `loop` (app.simulation.ClosedLoop): rows, saturation, prediction and verdicts;
    `joint_names` name the torque columns."""
    prediction = None if metrics.get("failure") else steady_state_prediction(loop, logs)
    model = loop.station.control_model
    rows = (summary_rows(logs, metrics, model.effort_limits, model.v_upper, joint_names, model.joint_names)
            if len(logs["t"]) else [])
    judged = verdicts(logs, metrics, prediction, getattr(loop.scenario, "tracking", None))
    ok = all(v["ok"] is not False for v in judged)
    return {
        "scenario": loop.scenario.name,
        "description": loop.scenario.description,
        "rows": rows,
        "saturated": saturation(logs) if len(logs["t"]) else None,
        "prediction": prediction,
        "verdicts": judged,
        "verdict": {"ok": ok, "text": "; ".join(f"{v['judges']}: {v['text']}" for v in judged)},
        "real_time_factor": metrics.get("real_time_factor"),
        "simulation_wall_time_s": metrics.get("simulation_wall_time_s"),
    }


def format_summary(summary: dict) -> str:
    """The printed table: one line per row (units that fit each value), the prediction, the verdicts."""
    rows = summary["rows"]
    width = max([len(r["name"]) for r in rows] + [10])
    lines = [f"  {'':{width}s}  {'final':>11s}  {'peak':>11s}"]
    for r in rows:
        note = f"  ({r['note']})" if r["note"] else ""
        lines.append(f"  {r['name']:{width}s}  {format_quantity(r['final'], r['unit']):>11s}  "
                     f"{format_quantity(r['peak'], r['unit']):>11s}{note}")
    sat = summary.get("saturated")
    if sat is not None:
        lines.append(f"  {'saturated samples (a joint at its effort limit)':{width}s}  {sat['samples']} of "
                     f"{sat['of']} logged{', the last among them' if sat['last'] else ''}")
    p = summary["prediction"]
    if p is not None:
        pr, fi = np.asarray(p["predicted"]), np.asarray(p["final"])
        lines.append(f"  steady state predicted by {p['equation']} ({p['law']}):")
        lines.append(f"    f_int  predicted [{', '.join(f'{v:.4g}' for v in pr[:3])}] N"
                     f"   final [{', '.join(f'{v:.4g}' for v in fi[:3])}] N")
        lines.append(f"    mu_int predicted [{', '.join(f'{v:.4g}' for v in pr[3:])}] N m"
                     f" final [{', '.join(f'{v:.4g}' for v in fi[3:])}] N m")
    if summary.get("real_time_factor") is not None:
        wall = summary.get("simulation_wall_time_s")
        lines.append(f"  real-time factor {summary['real_time_factor']:.3g}"
                     + (f" (the simulation took {wall:.3g} s of wall time)" if wall is not None else ""))
    judged = summary.get("verdicts")
    if judged is None:  # a summary.json written before the verdicts were split
        return "\n".join(lines + [f"verdict: {summary['verdict']['text']}"])
    lines.append("verdicts:")
    for v in judged:
        lines.append(f"  {v['judges']}: {v['text']}")
        lines += [f"    {d}" for d in v.get("details", [])]
    return "\n".join(lines)
