"""The closed loop against its baselines and peers (section 1 of BENCHMARKS.md).

- `bench_closed_loop`: the shipped transport loop (`build_closed_loop`'s
  diagram, logging at the scenario's period) against, in the same
  interleaved repetitions, the bare plant, the same loop without logging (its
  safety monitor checking as often as the shipped one's), the Drake built-ins
  loop (`drake_peer`) and the force-loop (squeeze) scenario over the same
  horizon, each simulated from Initialize and timed the same way (CPU time,
  `timing.time_diagram`); the logging share counts the post-run derivation of
  the logged columns (`collect_logs` on the same run) with the logger.  The headline ratios come from here;
  one `run_closed_loop` afterwards gives the metrics and its own timings.
- `bench_build_up`: the per-tick cost of the loop built up one system at a
  time, in the running simulation, and of the skeletons of `skeleton`.
- `bench_systems_isolated`: each LeafSystem's work on a context copied from
  the running loop (hot loop, inputs fixed).
"""

import gc

import numpy as np

from dualarm_drake.tools.bench.logging_cost import no_logging_scenario
from dualarm_drake.tools.bench.timing import (
    CLOCK,
    build_bare_plant,
    load_bench_scenario,
    per_call_us,
    summary,
    time_closed_loop,
    time_diagram,
    transport_scenario,
)

# Rows of bench_closed_loop, one run of each per repetition.
BARE = "bare plant"
LOOP = "closed loop"
NO_LOG = "closed loop without logging"
PEER = "Drake built-ins loop"
FORCE = "force-loop scenario"
DERIVE = "derivation of the logged columns after the run"

# Rows of bench_build_up.
PLANT = "plant"
SKELETON = "skeleton (same ports and events, no work)"
SKELETON_QUERIES = "skeleton + the Drake queries"
MERGED = "merged skeleton (one system for all three, no work)"
MERGED_QUERIES = "merged skeleton + the Drake queries"
CONTROLLER = "+ controller"
CLIK = "+ clik"
FULL_NO_LOG = "+ reference (full loop, no logging)"
SHIPPED = "+ logging (shipped loop)"
SQUEEZE = "squeeze scenario (force loop: the wrist sensor every tick)"
PEER_ROW = "Drake built-ins loop (DifferentialInverseKinematicsIntegrator x 2 + JointStiffnessController)"
CHAIN = (PLANT, CONTROLLER, CLIK, FULL_NO_LOG, SHIPPED)

BUILD_UP_WARMUP = 0.25  # s simulated before the timed part of each build-up run


def force_loop_scenario(duration):
    """The squeeze scenario (the force loop (3.61): the wrist sensor every tick) over `duration`."""
    return load_bench_scenario("squeeze", duration)


def time_peer(scenario, keep=None):
    """(CPU time of simulating the Drake built-ins loop over the scenario's
    duration, the built DrakePeerLoop, the simulator)."""
    from dualarm_drake.tools.bench.drake_peer import build_drake_peer_loop

    peer = build_drake_peer_loop(scenario)
    simulators = []
    cpu = time_diagram(peer.diagram, scenario.duration, prepare=peer.set_initial_state, keep=simulators)
    return cpu, peer, simulators[0]


def bench_closed_loop(duration, repeats, progress) -> dict:
    """The transport loop against the bare plant, itself without logging, the
    Drake built-ins loop and the force-loop scenario: one run of each per
    repetition, in alternating order, over the same horizon."""
    from dualarm_drake.app.simulation import build_closed_loop, collect_logs
    from dualarm_drake.tools.bench.drake_peer import peer_tracking

    scenario = transport_scenario(duration)
    T = scenario.duration
    no_log = no_logging_scenario(scenario)  # one sample at each end, the same safety-monitor checks
    squeeze = force_loop_scenario(T)
    times = {name: [] for name in (BARE, LOOP, NO_LOG, PEER, FORCE)}
    derivation = []  # CPU s of collect_logs after each LOOP run: the derived columns (app.derived_logs)
    samples = 0
    peer_run = None
    for r in range(repeats):
        for which in (list(times) if r % 2 == 0 else list(reversed(times))):
            if which == BARE:
                times[BARE].append(time_diagram(build_bare_plant(scenario), T))
            elif which == LOOP:
                loop, kept = build_closed_loop(scenario), []
                times[LOOP].append(time_diagram(loop.diagram, T, keep=kept))
                t0 = CLOCK()  # the logs as the run makes them: raw samples copied, the columns derived
                samples = len(collect_logs(loop, kept[0].get_context())["t"])
                derivation.append(CLOCK() - t0)
            elif which == NO_LOG:
                times[NO_LOG].append(time_diagram(build_closed_loop(no_log).diagram, T))
            elif which == FORCE:
                times[FORCE].append(time_diagram(build_closed_loop(squeeze).diagram, T))
            else:
                cpu, peer, simulator = time_peer(scenario)
                times[PEER].append(cpu)
                peer_run = (peer, simulator)
            gc.collect()  # outside the timed parts
        w = {name: v[-1] for name, v in times.items()}
        progress(f"  closed loop {w[LOOP]:.3f} s, bare plant {w[BARE]:.3f} s, no logging {w[NO_LOG]:.3f} s, "
                 f"Drake built-ins {w[PEER]:.3f} s, force loop {w[FORCE]:.3f} s: loop / bare "
                 f"{w[LOOP] / w[BARE]:.2f}, loop / Drake {w[LOOP] / w[PEER]:.2f}")
    # The shipped run as `dualarm simulate` makes it: its metrics, and its own (wall) timings.
    run_wall, run_total, build, result = time_closed_loop(scenario)
    # The same plant replaying the loop's own torques: is the plant dearer when it moves?
    replay = [time_diagram(build_bare_plant(scenario, (result.logs["t"], result.logs["tau"])), T)
              for _ in range(max(1, repeats // 2))]
    ticks = round(T / scenario.station.plant_config.time_step)

    reps = [dict(zip(times, row)) for row in zip(*times.values())]  # one {row: time} per repetition
    for w, d in zip(reps, derivation):
        w[DERIVE] = d

    def per_rep(f):
        return summary([f(w) for w in reps])

    return {
        "duration_s": T,
        "ticks": ticks,
        "log_period_s": scenario.log_period,
        "ratio": per_rep(lambda w: w[LOOP] / w[BARE]),
        "ratio_peer": per_rep(lambda w: w[LOOP] / w[PEER]),
        # The same with the post-run derivation of the shipped run's logs charged to it (the peer logs
        # the state alone and derives nothing).
        "ratio_peer_with_derivation": per_rep(lambda w: (w[LOOP] + w[DERIVE]) / w[PEER]),
        "peer_to_bare": per_rep(lambda w: w[PEER] / w[BARE]),
        "no_log_to_bare": per_rep(lambda w: w[NO_LOG] / w[BARE]),
        # Logging's cost: the loop with its logger plus the post-run derivation of the same run's
        # logs, against the loop without logger.
        "logging_share": per_rep(lambda w: (w[LOOP] + w[DERIVE] - w[NO_LOG]) / (w[LOOP] + w[DERIVE])),
        "logging_share_in_loop": per_rep(lambda w: (w[LOOP] - w[NO_LOG]) / w[LOOP]),
        "logging_share_beyond_plant": per_rep(
            lambda w: (w[LOOP] + w[DERIVE] - w[NO_LOG]) / (w[LOOP] + w[DERIVE] - w[BARE])),
        "logging_us_per_tick": per_rep(lambda w: 1e6 * (w[LOOP] + w[DERIVE] - w[NO_LOG]) / ticks),
        "logging_in_loop_us_per_tick": per_rep(lambda w: 1e6 * (w[LOOP] - w[NO_LOG]) / ticks),
        "derivation_s": summary(derivation),
        "derivation_us_per_tick": 1e6 * float(np.median(derivation)) / ticks,
        "derivation_us_per_sample": 1e6 * float(np.median(derivation)) / max(samples, 1),
        "log_samples": samples,
        "no_log_check_period_s": no_log.monitors.check_period,
        "force_to_loop": per_rep(lambda w: w[FORCE] / w[LOOP]),
        "force_to_bare": per_rep(lambda w: w[FORCE] / w[BARE]),
        "loop_s": summary(times[LOOP]),
        "run_closed_loop_wall_s": run_wall,
        "run_closed_loop_total_s": run_total,
        "build_s": build,
        "bare_s": summary(times[BARE]),
        "no_log_s": summary(times[NO_LOG]),
        "peer_s": summary(times[PEER]),
        "force_s": summary(times[FORCE]),
        "bare_replay_s": summary(replay),
        "real_time_factor": summary([T / w for w in times[LOOP]]),
        "us_per_tick": {name: 1e6 * float(np.median(v)) / ticks for name, v in times.items()},
        "loop_us_per_tick": 1e6 * float(np.median(times[LOOP])) / ticks,
        "bare_us_per_tick": 1e6 * float(np.median(times[BARE])) / ticks,
        "metrics": {k: v for k, v in result.metrics.items() if isinstance(v, (int, float))},
        "peer_tracking": peer_tracking(peer_run[0], peer_run[1].get_context()),
    }


def _reference_value(reference):
    """The stacked reference a TaskSpaceReference outputs at t = 0."""
    return np.array(reference.get_reference_output_port().Eval(reference.CreateDefaultContext()), copy=True)


def build_partial_loop(scenario, stage):
    """The closed loop built up to `stage` through the one wiring
    (`AddDualArmLoop`, no estimator, monitor or loggers): "controller" (q_d = q0,
    qdot_d = 0 from C++ sources), "clik" (+ ClikIntegrator, the reference held
    at the initial task state by a C++ source)."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from dualarm_drake.diagram.loop import AddDualArmLoop, JointSetPoint, ReferenceSetPoint, initial_task_state
    from dualarm_drake.station.station import MakeDualArmStation
    from dualarm_drake.systems.reference import TaskSpaceReference

    station = MakeDualArmStation(scenario.station)
    builder = DiagramBuilder()
    if stage == "controller":
        AddDualArmLoop(builder, station, scenario.controller, JointSetPoint(station.q0), estimator=False, monitor=False)
    elif stage == "clik":
        held = _reference_value(TaskSpaceReference(initial_task_state(station), []))
        source = builder.AddSystem(ConstantVectorSource(held))
        AddDualArmLoop(builder, station, scenario.controller, ReferenceSetPoint(source.get_output_port()),
                       clik_config=scenario.clik, estimator=False, monitor=False)
    else:
        raise ValueError(f"stage must be 'controller' or 'clik', got {stage!r}")
    return builder.Build()


def bench_build_up(duration, repeats, progress) -> dict:
    """Per-tick CPU time of the loop built up one system at a time, in the
    running simulation (so each increment is that system's in-situ cost), of
    the Python-LeafSystem skeletons of `skeleton` (the floor of this
    structure) and of the Drake built-ins loop; every row's ratio to the bare
    plant of the same repetition.  Steady state: `duration` s timed after
    BUILD_UP_WARMUP s untimed."""
    from dualarm_drake.app.simulation import build_closed_loop
    from dualarm_drake.tools.bench.drake_peer import build_drake_peer_loop
    from dualarm_drake.tools.bench.skeleton import build_merged_skeleton_loop, build_skeleton_loop

    total = BUILD_UP_WARMUP + duration
    scenario = transport_scenario(total)
    no_logging = no_logging_scenario(scenario)
    squeeze = force_loop_scenario(total)

    def peer():
        loop = build_drake_peer_loop(scenario)
        return loop.diagram, loop.set_initial_state

    stages = {  # name: () -> (diagram, prepare)
        PLANT: lambda: (build_bare_plant(scenario), None),
        SKELETON: lambda: (build_skeleton_loop(scenario, queries=False), None),
        SKELETON_QUERIES: lambda: (build_skeleton_loop(scenario, queries=True), None),
        MERGED: lambda: (build_merged_skeleton_loop(scenario, queries=False), None),
        MERGED_QUERIES: lambda: (build_merged_skeleton_loop(scenario, queries=True), None),
        CONTROLLER: lambda: (build_partial_loop(scenario, "controller"), None),
        CLIK: lambda: (build_partial_loop(scenario, "clik"), None),
        FULL_NO_LOG: lambda: (build_closed_loop(no_logging).diagram, None),
        SHIPPED: lambda: (build_closed_loop(scenario).diagram, None),
        SQUEEZE: lambda: (build_closed_loop(squeeze).diagram, None),
        PEER_ROW: peer,
    }
    ticks = round(duration / scenario.station.plant_config.time_step)
    times = {name: [] for name in stages}
    for r in range(repeats):
        for name in (list(stages) if r % 2 == 0 else list(reversed(stages))):
            diagram, prepare = stages[name]()
            times[name].append(time_diagram(diagram, duration, warmup=BUILD_UP_WARMUP, prepare=prepare))
            gc.collect()  # the previous diagram's memory, outside the timed part
    per_tick = {name: 1e6 * float(np.median(w)) / ticks for name, w in times.items()}
    ratios = {name: summary([a / b for a, b in zip(w, times[PLANT])]) for name, w in times.items()}
    increments = {CHAIN[i]: per_tick[CHAIN[i]] - per_tick[CHAIN[i - 1]] for i in range(1, len(CHAIN))}
    progress("  " + ", ".join(f"{n.split(' (')[0]} {per_tick[n]:.0f} us ({ratios[n]['median']:.2f})" for n in stages))
    return {"duration_s": duration, "warmup_s": BUILD_UP_WARMUP, "us_per_tick": per_tick, "increment_us": increments,
            "ratio_to_plant": ratios,
            "spread_us_per_tick": {n: [1e6 * min(w) / ticks, 1e6 * max(w) / ticks] for n, w in times.items()}}


def bench_systems_isolated(pause_at, n, repeats, progress) -> dict:
    """Per-call cost of each LeafSystem's work, on a context copied from the
    running loop at t = pause_at and invalidated before every call (hot loop,
    inputs fixed: what the system computes itself, not what it pulls).
    "tick": what the 1 kHz step needs of it; "log": what a log sample adds."""
    from pydrake.systems.analysis import Simulator

    from dualarm_drake.app.simulation import build_closed_loop

    scenario = transport_scenario(max(pause_at, 0.01))
    loop = build_closed_loop(scenario, analysis_systems=True)  # the estimator and the monitor in it too
    simulator = Simulator(loop.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(pause_at)
    root = simulator.get_context()
    systems = dict(loop.systems)
    systems["grasp_wrench_sensor"] = loop.systems["station"].GetSubsystemByName("grasp_wrench_sensor")

    def outputs(*accessors):
        return lambda s, c: [getattr(s, f"get_{name}_output_port")().Eval(c) for name in accessors]

    def outputs_and_update(*accessors):
        out = outputs(*accessors)
        return lambda s, c: (out(s, c), s.EvalUniquePeriodicDiscreteUpdate(c))

    work = {
        # system: (tick work, log-sample work)
        "reference": (outputs("reference"), None),
        "clik": (outputs_and_update("qdot_d", "q_d"), outputs("e")),  # (sigma_min: derived after the run)
        "controller": (outputs("actuation"), outputs("tau_commanded")),  # (its history: a C++ hold)
        "estimator": (None, outputs("h_ext", "h_int")),
        "lyapunov": (None, outputs("V", "dissipation")),
        "grasp_wrench_sensor": (None, outputs("h")),
    }
    ratio = scenario.station.plant_config.time_step / scenario.log_period  # log samples per tick
    results = {}
    for name, (tick, log) in work.items():
        row = _time_system(systems[name], systems[name].GetMyContextFromRoot(root), tick, log, n, repeats)
        row["per_tick_us"] = (row["tick_us"]["median"] if "tick_us" in row else 0.0) + ratio * (
            row["log_sample_us"]["median"] if "log_sample_us" in row else 0.0)
        results[name] = row
    progress("  " + ", ".join(f"{k} {v['per_tick_us']:.0f} us" for k, v in results.items()))
    return {"paused_at_s": pause_at, "log_samples_per_tick": ratio, "systems": results}


def _time_system(system, source, tick, log, n, repeats) -> dict:
    """Times tick(system, context) and log(system, context) on a copy of
    `source` (the system's context in the running loop), invalidated before
    each call by re-setting its state and re-fixing its inputs."""
    context = system.CreateDefaultContext()
    context.SetTimeStateAndParametersFrom(source)
    system.FixInputPortsFrom(system, source, context)
    clone = context.Clone()
    fixed = [(system.get_input_port(i), system.get_input_port(i).Eval(clone))
             for i in range(system.num_input_ports())]

    def invalidate():
        context.SetTimeStateAndParametersFrom(clone)
        for port, value in fixed:
            port.FixValue(context, value)

    row = {}
    if tick is not None:
        row["tick_us"] = summary(per_call_us(lambda: tick(system, context), n, repeats, invalidate))
    if log is not None:
        # a log sample comes after the tick's work in the same context (shared caches)
        setup = invalidate if tick is None else (lambda: (invalidate(), tick(system, context)))
        row["log_sample_us"] = summary(per_call_us(lambda: log(system, context), n, repeats, setup))
    return row

