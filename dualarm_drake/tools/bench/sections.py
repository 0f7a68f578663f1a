"""The sections of BENCHMARKS.md (1. closed loop, 2. CLIK, 3. scaling) from
the raw results; `report` puts the headlines above them."""

from dualarm_drake.tools.bench.clik_peers import DODIFFIK
from dualarm_drake.tools.bench.loops import (
    CHAIN,
    FULL_NO_LOG,
    MERGED,
    MERGED_QUERIES,
    PEER_ROW,
    SHIPPED,
    SKELETON,
    SKELETON_QUERIES,
    SQUEEZE,
)

TRACKING = (  # (metric key, label)
    ("absolute_position_error_max_m", "absolute position error, max, m"),
    ("absolute_orientation_error_max_rad", "absolute orientation error, max, rad"),
    ("relative_position_error_max_m", "relative position error, max, m"),
    ("relative_orientation_error_max_rad", "relative orientation error, max, rad"),
)


def spread(s, digits=2, scale=1.0):
    return f"{s['median'] * scale:.{digits}f} ({s['min'] * scale:.{digits}f} .. {s['max'] * scale:.{digits}f})"


def render_sections(results, targets) -> list:
    return _closed_loop(results, targets) + _logging(results, targets) + _build_up(results) + _clik(results) \
        + _scaling(results)


def _closed_loop(results, targets) -> list:
    cl = results["closed_loop"]
    L = ["## 1. Closed loop vs bare plant and vs the Drake built-ins loop", ""]
    L.append(f"Transport scenario, {cl['duration_s']} s simulated ({cl['ticks']} ticks of 1 ms), logging every "
             f"{cl['log_period_s']} s, replay off; {cl['ratio']['n']} interleaved repetitions of the five runs "
             "below (one each per repetition, alternating order, each a fresh diagram simulated from Initialize), "
             "median (min .. max); every ratio is between runs of the same repetition. Times are CPU time of the "
             "benchmark process (the machine is shared; see `timing`), except run_closed_loop's own.")
    L.append("")
    L.append("| quantity | value |")
    L.append("| --- | ---: |")
    rows = [
        ("closed loop / bare plant", spread(cl["ratio"])),
        ("closed loop / Drake built-ins loop", spread(cl["ratio_peer"])),
        ("closed loop incl. the post-run derivation of its logs / Drake built-ins loop",
         spread(cl["ratio_peer_with_derivation"]) if "ratio_peer_with_derivation" in cl else "n/a"),
        ("Drake built-ins loop / bare plant", spread(cl["peer_to_bare"])),
        ("closed loop without logging / bare plant", spread(cl["no_log_to_bare"])),
        ("logging / closed loop (1 - without / with)", spread(cl["logging_share"])),
        ("logging / (closed loop - bare plant)", spread(cl["logging_share_beyond_plant"])),
        ("force-loop scenario / transport loop", spread(cl["force_to_loop"])),
        ("force-loop scenario / bare plant", spread(cl["force_to_bare"])),
        ("closed loop, s", spread(cl["loop_s"], 3)),
        ("one run_closed_loop: its simulation, wall s", f"{cl['run_closed_loop_wall_s']:.3f}"),
        ("one run_closed_loop incl. logs and metrics, wall s", f"{cl['run_closed_loop_total_s']:.3f}"),
        ("build_closed_loop, wall s", f"{cl['build_s']:.3f}"),
        ("bare plant (gravity torques at q0), s", spread(cl["bare_s"], 3)),
        ("bare plant replaying the loop's torques, s", spread(cl["bare_replay_s"], 3)),
        ("closed loop without logging, s", spread(cl["no_log_s"], 3)),
        ("Drake built-ins loop, s", spread(cl["peer_s"], 3)),
        ("force-loop (squeeze) scenario, s", spread(cl["force_s"], 3)),
        ("real-time factor (simulated / CPU time)", spread(cl["real_time_factor"])),
    ]
    rows += [(f"{name}, us per tick", f"{v:.0f}") for name, v in cl["us_per_tick"].items()]
    L += [f"| {a} | {b} |" for a, b in rows]
    L.append("")
    L.append("The Drake built-ins loop is the peer a Drake user would build "
             "(`dualarm_drake/tools/bench/drake_peer.py`): the same station; the grasp-frame poses X_WG1(t), "
             "X_WG2(t) that realise the same task reference "
             "(the inverse of (3.1)-(3.5)) as Drake PiecewisePose trajectories, output by a PoseTrajectorySource "
             "(its one Python system: Drake has no C++ source of RigidTransform trajectories; like ours, and like the "
             "station's wrist sensor that both loops share, it is a WitnessFreeLeafSystem, so neither side pays "
             "pydrake's per-step witness lookup); one "
             "DifferentialInverseKinematicsIntegrator per arm (a plant of that arm alone; posture q0 under the "
             "CLIK's joint-centering gain; joint position and velocity limits) tracking its grasp frame; a "
             "Multiplexer and a StateInterpolatorWithDiscreteDerivative for [q_d; v_d]; a JointStiffnessController "
             "on the arms-only model (nq = nv = nu = 14) with the scenario's Kp, Kd, whose model carries half the "
             "object welded to each hand (the object weight feed-forward, in C++); the station state logged at "
             "the same log period. Its tracking against the same reference, next to ours (same run):")
    L.append("")
    pt, m = cl["peer_tracking"], cl["metrics"]
    L.append("| tracking (simulated arms vs the task reference) | closed loop | Drake built-ins loop |")
    L.append("| --- | ---: | ---: |")
    for key, label in TRACKING:
        L.append(f"| {label} | {m.get(key, float('nan')):.1e} | {pt[key]:.1e} |")
    L.append(f"| each hand's pose vs its PiecewisePose, max, m / rad | | {pt['hand_position_error_max_m']:.1e} / "
             f"{pt['hand_orientation_error_max_rad']:.1e} |")
    L.append("")
    force = cl["force_to_loop"]["median"]
    L.append(f"Force loop: with F/T feedback every tick (the squeeze scenario's force loop (3.61), run over the same "
             f"horizon), the loop costs {force:.2f} x the transport loop (target <= "
             f"{targets['force-loop scenario / transport loop']:g}): the wrist sensor (GraspWrenchSensor) then runs "
             "every tick instead of at each log sample.")
    L.append("")
    return L


def _logging(results, targets) -> list:
    cl, lg = results["closed_loop"], results.get("logging")
    share = cl["logging_share"]["median"]
    ticks = cl["ticks"]
    in_situ_tick = cl["logging_us_per_tick"]["median"]
    L = ["### Logging", ""]
    if lg and "paired" in lg:
        pr = lg["paired"]
        L.append(f"Logging takes {pr['share']['median']:.0%} of the shipped loop's time (target <= "
                 f"{targets['logging / closed loop']:.0%}; {pr['share']['min']:.0%} .. {pr['share']['max']:.0%} over "
                 f"{pr['rounds']} rounds; {pr['us_per_tick']['median']:.0f} us per 1 ms tick, "
                 f"{pr['share_in_loop']['median']:.0%} of the loop in the loop itself), measured paired "
                 "(`logging_cost.bench_logging_paired`): in each round the loop with its logger and the same loop "
                 "whose logger records one sample at each end (its safety monitor checking as often) advance "
                 f"alternately {pr['chunk_s'] * 1e3:g} ms at a time over the same horizon, so both see the same "
                 "machine, and the derivation of the logged columns after the run is charged to logging.  This is the "
                 "headline: the difference is a few percent of the loop, less than the machine's drift between two "
                 "whole runs.")
    L.append(f"Timed as whole runs one after the other instead (the five runs above, {ticks} ticks, same "
             f"repetitions), logging takes {share:.0%} ({cl['logging_share']['min']:.0%} .. "
             f"{cl['logging_share']['max']:.0%}, the spread being that drift): {in_situ_tick:.0f} us per tick, "
             f"{cl['logging_share_beyond_plant']['median']:.0%} of what the loop costs beyond the bare plant.")
    if "derivation_us_per_tick" in cl:
        L.append(f"The logger records raw signals only (in the loop: {cl['logging_in_loop_us_per_tick']['median']:.0f} "
                 f"us per tick, {cl['logging_share_in_loop']['median']:.0%}); h, h_ext, h_int, V, dissipation, the "
                 "safety monitor's signals and the sigma_min and damped signals are derived from them after the run "
                 "with the systems' own functions "
                 f"(app.derived_logs): {cl['derivation_us_per_sample']:.0f} us per log sample, "
                 f"{cl['derivation_us_per_tick']:.0f} us per tick of the run.")
    if lg:
        per_tick = lg["samples_per_tick"]
        in_situ_sample = in_situ_tick / per_tick if per_tick > 0 else float("nan")
        L.append(f"That is {in_situ_sample:.0f} us per log sample at {lg['log_period_s'] * 1e3:g} ms "
                 f"({per_tick:.1f} samples per tick). Per logged signal, on the shipped loop's diagram paused at "
                 f"t = {lg['paused_at_s']} s, after the next tick's own work (the CLIK's and the controller's "
                 "updates, the actuation): each row is what evaluating that port adds, in the order the "
                 "logger's Multiplexer pulls them (a port sharing a cache with an earlier one is charged only what "
                 f"is left); a hot loop (warm CPU caches). These rows sum to {lg['total_per_sample_us']:.0f} us "
                 f"per sample, {lg['total_per_sample_us'] / in_situ_sample:.0%} of the in-situ figure; the in-situ "
                 "breakdown by system follows the table.")
        L.append("")
        loop_tick = cl["loop_us_per_tick"]
        L.append("| logged signal | us per sample | us per tick | share of the loop |")
        L.append("| --- | ---: | ---: | ---: |")
        for name, s in lg["per_sample_us"].items():
            tick = s["median"] * per_tick
            L.append(f"| {name} | {spread(s, 1)} | {tick:.1f} | {tick / loop_tick:.1%} |")
        total_tick = lg["total_per_tick_us"]
        L.append(f"| all | {lg['total_per_sample_us']:.0f} | {total_tick:.0f} | {total_tick / loop_tick:.1%} |")
        der = lg.get("derivation")
        if der:
            L.append("")
            L.append(f"The derivation after the run, per derived column, on the raw samples of the run up to "
                     f"t = {lg['paused_at_s']} s ({der['samples']} samples):")
            L.append("")
            L.append("| derived column (function) | us per sample | us per tick | share of the loop |")
            L.append("| --- | ---: | ---: | ---: |")
            for name, s in der["per_sample_us"].items():
                tick = s["median"] * per_tick
                L.append(f"| {name} | {spread(s, 1)} | {tick:.1f} | {tick / loop_tick:.1%} |")
        situ = lg.get("in_situ")
        if situ:
            f = situ["samples_per_tick"]
            L.append("")
            L.append("The same evaluations in the running loop, system by system: the loop without logging, with a "
                     "Simulator monitor that after every tick (right after the plant's step, where a log sample "
                     "comes; five times as often as the logger, for five times the signal) evaluates the logged "
                     "ports of the first k systems below, in the Multiplexer's order; each row is that system's "
                     f"increment per evaluation ({situ['duration_s']} s timed after {situ['warmup_s']} s, median "
                     "over interleaved repetitions of the paired differences), and per tick at the log period. "
                     f"All the signals together: {situ['all_signals_per_sample_us']:.0f} us per sample, "
                     f"{situ['all_signals_per_sample_us'] * f:.0f} us per tick, against the logger's "
                     f"{in_situ_tick:.0f} (the monitor's own callback, {situ['monitor_us_per_tick']:.0f} us per tick, "
                     "is subtracted; the logger adds its Multiplexer, its append and its event).")
            L.append("")
            L.append("| system (its logged ports) | in situ, us per sample | us per tick | share of the loop |")
            L.append("| --- | ---: | ---: | ---: |")
            for name, us in situ["per_sample_us"].items():
                ports = ", ".join(situ["groups"].get(name, []))
                L.append(f"| {name} ({ports}) | {us:.0f} | {us * f:.1f} | {us * f / loop_tick:.1%} |")
            us = situ["all_signals_per_sample_us"]
            L.append(f"| all | {us:.0f} | {us * f:.0f} | {us * f / loop_tick:.1%} |")
    L.append("")
    return L


def _build_up(results) -> list:
    cl, bu = results["closed_loop"], results["build_up"]
    rp = bu.get("ratio_to_plant", {})
    python_us = cl["loop_us_per_tick"] - cl["bare_us_per_tick"]
    L = ["### Where the time goes", ""]
    L.append(f"Over the whole run the loop spends {python_us:.0f} us per 1 ms tick beyond the plant's "
             f"{cl['bare_us_per_tick']:.0f} us; in steady state, built up one system at a time in the running loop, "
             "that is " + ", ".join(f"{name.lstrip('+ ')} {inc:.0f} us" for name, inc in bu["increment_us"].items())
             + ".")
    if SKELETON in rp and SKELETON_QUERIES in rp:
        L.append("")
        L.append(f"The floor of this structure: the same loop with the reference, CLIK and controller replaced by "
                 f"Python LeafSystems with the same ports, per-tick events and cache entries that compute nothing "
                 f"(`dualarm_drake/tools/bench/skeleton.py`) runs at {rp[SKELETON]['median']:.2f} x the bare plant, "
                 f"and at {rp[SKELETON_QUERIES]['median']:.2f} x when they also make the Drake queries the real "
                 f"systems make per tick (Jacobians, poses, g, M, C v), against {rp[FULL_NO_LOG]['median']:.2f} x "
                 f"for the real loop without logging and {rp[SHIPPED]['median']:.2f} x with it (same repetitions).")
        if MERGED in rp and MERGED_QUERIES in rp:
            L.append(f"Merging the three into one Python LeafSystem (which the design does not do; the fewest "
                     f"callbacks a Python controller at 1 kHz can have) would leave {rp[MERGED]['median']:.2f} x "
                     f"without work and {rp[MERGED_QUERIES]['median']:.2f} x with the same Drake queries.")
    L.append("")
    L.append(f"Per-tick cost in the running loop, steady state ({bu['duration_s']} s timed after "
             f"{bu.get('warmup_s', 0.0)} s untimed, median of interleaved repetitions). The chain "
             + ", ".join(CHAIN) + " builds the loop up one system at a time (the controller's q_d, qdot_d and the "
             "CLIK's reference from C++ sources): the increment is the in-situ cost of what was added. The "
             "skeleton rows are the floor of the structure; the squeeze and Drake rows are the force-loop scenario "
             "and the Drake built-ins loop. Each ratio is to the bare plant of the same repetition.")
    L.append("")
    L.append("| diagram | us per tick | increment, us per tick | / bare plant |")
    L.append("| --- | ---: | ---: | ---: |")
    for name, v in bu["us_per_tick"].items():
        inc = bu["increment_us"].get(name)
        ratio = rp.get(name)
        label = "Drake built-ins loop" if name == PEER_ROW else ("squeeze scenario (force loop)" if name == SQUEEZE
                                                                   else name)
        inc_text = "" if inc is None else f"{inc:.0f}"
        ratio_text = "" if ratio is None else f"{ratio['median']:.2f}"
        L.append(f"| {label} | {v:.0f} | {inc_text} | {ratio_text} |")
    L.append("")
    iso = results["isolated"]
    L.append(f"Per-call cost of each LeafSystem in isolation (context copied from the loop at t = "
             f"{iso['paused_at_s']} s, invalidated before each call, outside the timed region, inputs fixed: what "
             "the system computes itself, not what it pulls; hot loop). \"tick\" = what each 1 ms step needs of the "
             "system (its outputs that the plant's step pulls, and its update); \"log sample\" = what a log sample "
             f"adds ({iso['log_samples_per_tick']:.1f} per tick).")
    L.append("")
    L.append("| system | tick, us | log sample, us | per tick, us |")
    L.append("| --- | ---: | ---: | ---: |")
    for name, row in iso["systems"].items():
        tick = spread(row["tick_us"], 1) if "tick_us" in row else "-"
        log = spread(row["log_sample_us"], 1) if "log_sample_us" in row else "-"
        L.append(f"| {name} | {tick} | {log} | {row['per_tick_us']:.1f} |")
    L.append("")
    return L


def _clik(results) -> list:
    cp = results["clik"]
    L = ["## 2. CLIK step vs peers", ""]
    L.append(f"The cooperative 12x14 task of the transport scenario at {cp['configurations']} configurations "
             f"(q_d sampled along the run, the reference at the same times), cycled; {cp['calls_per_repeat']} calls "
             f"per repetition, {cp['per_call_us'][next(iter(cp['per_call_us']))]['n']} interleaved repetitions, "
             "median (min .. max).")
    L.append("")
    L.append("| step | us per call | / DoDifferentialInverseKinematics |")
    L.append("| --- | ---: | ---: |")
    ref = cp["per_call_us"][DODIFFIK]["median"]
    for name, s in cp["per_call_us"].items():
        L.append(f"| {name} | {spread(s, 1)} | {s['median'] / ref:.2f} |")
    L.append("")
    L.append(f"- CLIK update / DoDifferentialInverseKinematics: {spread(cp['ratio_dodiffik'])}; CLIK update / floor: "
             f"{spread(cp['ratio_floor'])}.")
    for name, rel in cp["agreement_rel"].items():
        L.append(f"- agreement with our qdot, max |qdot_peer - qdot_ours| / max |qdot_ours|: {name}: {rel:.1e}")
    for name, note in cp["notes"].items():
        L.append(f"- {name}: {note}")
    L.append("- Ours: the update event as the simulator runs it (EvalUniquePeriodicDiscreteUpdate after a change "
             "of q_d): grasp poses, J, the damping decision, e, v_d, qdot_0 and the solve of (3.20); the step: its "
             "qdot_d output alone. The peers are given V = v_d + K e (computed beforehand by the library's "
             "math.cooperative functions; their cost is its own row) and charged for their Jacobians and their "
             "solve. DoDifferentialInverseKinematics: J from the plant (two Jacobians, math.cooperative's "
             "task_jacobian), then its QP with the posture as nominal, the same null-space gain, joint position and "
             "velocity limits. DifferentialInverseKinematicsSystem: the two grasp frames as goals with the hands' "
             "twists [v_1; v_2] = T^-1 [v_a; v_r] (the task is a constant invertible map of them), posture cost "
             "with the same gain; it computes its own Jacobians. The floor: SetPositions, two Jacobians, "
             "task_jacobian, J J^T + lambda^2 I, one numpy solve.")
    L.append("")
    return L


def _scaling(results) -> list:
    L = ["## 3. Scaling", ""]
    h = results["horizon"]
    per_s = list(h["cpu_per_sim_s"].values())
    ratio = max(per_s) / min(per_s)
    n_h = h["cpu_s"][str(h["durations_s"][0])]["n"]
    L.append(f"CPU time against the simulated horizon (transport, median of {n_h}): least-squares fit time = "
             f"{h['fit_slope_s_per_s']:.3f} s per simulated s x T + {h['fit_intercept_s']:.3f} s, largest relative "
             f"residual {h['fit_max_rel_residual']:.1%}; the CPU time per simulated second ranges over a factor "
             f"{ratio:.2f} across horizons"
             + (" (constant within the machine's noise: the cost is linear in the horizon)." if ratio <= 1.25
                else " (not constant: see the table)."))
    L.append("")
    L.append("| horizon, s | CPU time, s | CPU time per simulated s |")
    L.append("| ---: | ---: | ---: |")
    for d in h["durations_s"]:
        L.append(f"| {d:g} | {spread(h['cpu_s'][str(d)], 3)} | {h['cpu_per_sim_s'][str(d)]:.3f} |")
    L.append("")
    L.append("Memory (each run in its own subprocess; RSS before the run includes Python, Drake and the built "
             "diagram; the high-water mark is reset after building, so the peak during the run is the run's own; "
             "'growth' is what the run kept: the logs and the metrics computed from them):")
    L.append("")
    L.append("| horizon, s | log period, s | log samples | RSS before run, MiB | peak RSS during run, MiB | "
             "RSS after run, MiB | growth, MiB | peak RSS while building, MiB | wall, s |")
    L.append("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for row in results["memory"]["runs"]:
        if "error" in row:
            L.append(f"| {row['duration_s']:g} | {row['log_period_s']:g} | failed: {row['error']} | | | | | | |")
            continue
        run_peak = row.get("peak_rss_run_kb")
        L.append(f"| {row['duration_s']:g} | {row['log_period_s']:g} | {row['samples']} | "
                 f"{row['rss_before_run_kb'] / 1024:.1f} | "
                 f"{'n/a' if run_peak is None else f'{run_peak / 1024:.1f}'} | "
                 f"{row['rss_after_run_kb'] / 1024:.1f} | "
                 f"{(row['rss_after_run_kb'] - row['rss_before_run_kb']) / 1024:.1f} | "
                 f"{row.get('peak_rss_build_kb', row['peak_rss_kb']) / 1024:.0f} | {row['wall_s']:.1f} |")
    L.append("")
    ts = results["time_step"]
    L.append(f"Time step (plant, CLIK and controller periods together; transport, {ts['duration_s']} s; one "
             "run_closed_loop each, its own wall time):")
    L.append("")
    L.append("| time step, ms | wall, s | real-time factor | closed-chain gap, m | abs. position error, m | "
             "abs. orientation error, rad | rel. position error, m | internal force, N |")
    L.append("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for row in ts["rows"]:
        if "failure" in row:
            L.append(f"| {row['time_step_s'] * 1e3:g} | failed: {row['failure']} | | | | | | |")
            continue
        L.append(f"| {row['time_step_s'] * 1e3:g} | {row['wall_s']:.2f} | {row['real_time_factor']:.2f} | "
                 f"{row['closed_chain_gap_max_m']:.1e} | {row['absolute_position_error_max_m']:.1e} | "
                 f"{row['absolute_orientation_error_max_rad']:.1e} | {row['relative_position_error_max_m']:.1e} | "
                 f"{row['internal_force_max_N']:.2f} |")
    L.append("")
    return L
