"""What logging costs, signal by signal (section 1 of BENCHMARKS.md).

The in-situ share of logging (the shipped loop with and without its logger,
interleaved) is measured by `loops.bench_closed_loop`.  Here the per-sample
cost is broken down per logged signal, on the shipped loop's own diagram
paused in a running simulation:

- the logged signals are found from the diagram itself: every VectorLogSink,
  and through a Multiplexer feeding one, every port it pulls, in the order
  the Multiplexer pulls them;
- before each sample the whole diagram context is reset to the paused one
  (every cache invalid, as after a plant step), then the next tick's own work
  is done untimed (the CLIK's and the controller's discrete updates and the
  actuation the plant's step pulls), so each signal is charged only what the
  tick does not compute anyway;
- then each signal's port is evaluated and timed in the Multiplexer's order
  (a signal sharing a cache with an earlier one is charged only what is left),
  then the Multiplexer's copy and the VectorLogSink's publish (its append).

The logger records raw signals only; the columns h, h_ext, h_int, V,
dissipation, the safety monitor's signals and the CLIK's and the controller's
sigma_min and damped are derived after the run
(app.derived_logs).  `bench_derivation` times that derivation per column, on
the raw samples of a run of the shipped loop, with the systems' own functions.

A hot loop: Drake's caches are invalid but the CPU's are warm, so the sum is
under the in-situ figure.  `bench_logging_in_situ` measures the same
evaluations in the running loop, system by system: the loop without logging,
and a Simulator monitor that after every tick (where a log sample comes, right
after the plant's step) evaluates the logged ports of the first k systems (in
the Multiplexer's order); each system's increment is its in-situ cost per
sample, and all of them together against a monitor that evaluates nothing is
what the signals cost in situ (the logger adds its Multiplexer, its append and
its event on top).
"""

import gc

import numpy as np

from dualarm_drake.tools.bench.timing import CLOCK, summary, transport_scenario


def no_logging_scenario(shipped):
    """The shipped scenario without logging (one sample at each end) with the same
    run-time safety monitor as the shipped one's (app.monitoring.runtime_checks):
    none by default (the verdict then comes from the logs, whose derivation is
    charged to logging); with stop_on_violation and no check_period, checks at
    the shipped log period.  The loop against which logging is measured."""
    import copy

    from dualarm_drake.app.monitoring import runtime_checks

    scenario = copy.deepcopy(shipped)
    if runtime_checks(shipped.monitors) and shipped.monitors.check_period is None:
        scenario.monitors.check_period = shipped.log_period
    scenario.log_period = shipped.duration
    return scenario


MUX_ROW = "Multiplexer (copies the signals into one vector)"
SINK_ROW = "VectorLogSink (publish event: appends the sample)"


def logged_signals(diagram):
    """[(name, system, output port)] of every signal a VectorLogSink of
    `diagram` records (through a Multiplexer when one feeds it), in pull
    order, and [(sink, multiplexer or None)]."""
    from pydrake.systems.primitives import Multiplexer, VectorLogSink

    source = {(system, int(i)): (src, int(j)) for (system, i), (src, j) in diagram.connection_map().items()}
    signals, sinks = [], []
    for sink in diagram.GetSystems():
        if not isinstance(sink, VectorLogSink) or (sink, 0) not in source:
            continue
        system, j = source[(sink, 0)]
        if isinstance(system, Multiplexer):
            sinks.append((sink, system))
            inputs = [source[(system, i)] for i in range(system.num_input_ports())]
        else:
            sinks.append((sink, None))
            inputs = [(system, j)]
        for s, k in inputs:
            port = s.get_output_port(k)
            signals.append((f"{s.get_name()}.{port.get_name()}", s, port))
    return signals, sinks


def bench_logging(pause_at, n, repeats, progress) -> dict:
    """Per-sample cost (us) of each logged signal of the shipped transport loop
    (see the module docstring), and per tick at the scenario's log period."""
    from pydrake.systems.analysis import Simulator

    from dualarm_drake.app.simulation import build_closed_loop

    scenario = transport_scenario(max(2 * pause_at, 0.02))
    loop = build_closed_loop(scenario)
    diagram = loop.diagram
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(pause_at)
    root = simulator.get_mutable_context()
    derivation = bench_derivation(loop, root, repeats, progress)  # on the samples up to pause_at
    paused = root.Clone()
    signals, sinks = logged_signals(diagram)
    contexts = [system.GetMyContextFromRoot(root) for _, system, _ in signals]
    station = loop.station
    station_context = station.diagram.GetMyContextFromRoot(root)
    actuation = station.get_actuation_input_port()

    def next_tick():
        diagram.EvalUniquePeriodicDiscreteUpdate(root)  # the CLIK's and the feed-forward hold's updates
        actuation.Eval(station_context)  # what the plant's step pulls

    clock = CLOCK
    names = [name for name, _, _ in signals] + [MUX_ROW, SINK_ROW]
    samples = {name: [] for name in names}
    sink_contexts = [(sink, sink.GetMyContextFromRoot(root), mux,
                      None if mux is None else mux.GetMyContextFromRoot(root)) for sink, mux in sinks]
    for _ in range(repeats):
        totals = np.zeros(len(names))
        for _ in range(n):
            root.SetTimeStateAndParametersFrom(paused)
            next_tick()
            for i, ((_, _, port), context) in enumerate(zip(signals, contexts)):
                t0 = clock()
                port.Eval(context)
                totals[i] += clock() - t0
            for sink, sink_context, mux, mux_context in sink_contexts:
                if mux is not None:
                    t0 = clock()
                    mux.get_output_port(0).Eval(mux_context)
                    totals[-2] += clock() - t0
                t0 = clock()
                sink.ForcedPublish(sink_context)
                totals[-1] += clock() - t0
        for name, total in zip(names, totals):
            samples[name].append(1e6 * total / n)
    per_sample = {name: summary(v) for name, v in samples.items()}
    per_tick_factor = scenario.station.plant_config.time_step / scenario.log_period
    total = float(sum(s["median"] for s in per_sample.values()))
    top = sorted(per_sample.items(), key=lambda kv: -kv[1]["median"])[:4]
    progress(f"  {total:.0f} us per log sample ({total * per_tick_factor:.0f} us per tick at "
             f"{scenario.log_period * 1e3:g} ms): " + ", ".join(f"{k} {v['median']:.0f}" for k, v in top))
    return {
        "paused_at_s": pause_at,
        "log_period_s": scenario.log_period,
        "signal_sizes": {name: port.size() for name, _, port in signals},
        "logged_size": sum(sink.get_input_port().size() for sink, _ in sinks),
        "samples_per_tick": per_tick_factor,
        "per_sample_us": per_sample,
        "total_per_sample_us": total,
        "total_per_tick_us": total * per_tick_factor,
        "derivation": derivation,
    }


def bench_derivation(loop, root, repeats, progress) -> dict:
    """Per-sample cost (us) of deriving the logs' columns after the run
    (app.derived_logs.LogDerivation), from the raw samples of the run of `loop`
    in `root` (its context): each column by its system's own function, and
    collect_logs whole (raw copies, derivation, joins), over `repeats`
    repetitions."""
    from dualarm_drake.app.simulation import collect_logs
    from dualarm_drake.station.wrench_sensor import sensed_wrenches

    log = loop.loggers["all"].FindLog(root)
    data = log.data()
    raw = {name: np.ascontiguousarray(data[rows].T) for name, rows in loop.log_slices.items()}
    m = len(log.sample_times())
    x, q_d, ref = raw["x"], raw["q_d"], raw["reference"]
    lp, monitor = loop.dual_arm_loop, loop.derivation.monitor
    sensor = loop.station.diagram.GetSubsystemByName("grasp_wrench_sensor").new_model()
    n = loop.station.control_model.nq
    h = np.array([sensed_wrenches(sensor, x[k], raw["generalized_acceleration"][k], raw["net_actuation"][k])
                  for k in range(m)])
    est, lyap = loop.derivation.estimator, loop.derivation.lyapunov
    c_est, c_lyap = est.new_plant_context(), lyap.new_plant_context()
    out = np.zeros(6)
    columns = {
        "h (GraspWrenchSensor: sensed_wrenches)": lambda k: sensed_wrenches(
            sensor, x[k], raw["generalized_acceleration"][k], raw["net_actuation"][k]),
        "h_ext, h_int (InternalForceEstimator.split_at)": lambda k: est.split_at(c_est, x[k, :n], h[k]),
        "V, dissipation (LyapunovMonitor.values_at)": lambda k: lyap.values_at(c_lyap, x[k], q_d[k]),
    }
    c_clik = lp.clik.new_plant_context()
    columns["sigma_min (ClikIntegrator.sigma_min_at)"] = lambda k: lp.clik.sigma_min_at(c_clik, q_d[k])
    columns["arm_sigma_min, damped (controller_law.arm_signals)"] = lambda k: loop.derivation.arm_signals_at(
        x[k:k + 1])
    if monitor is not None:
        c_mon = monitor.new_plant_context()
        columns["monitor_signals (SafetyMonitor.signals_at)"] = lambda k: monitor.signals_at(
            c_mon, x[k], h[k], ref[k], out)
    times = {name: [] for name in (*columns, "collect_logs (all of it)")}
    for _ in range(repeats):
        for name, f in columns.items():
            t0 = CLOCK()
            for k in range(m):
                f(k)
            times[name].append(1e6 * (CLOCK() - t0) / m)
        t0 = CLOCK()
        collect_logs(loop, root)
        times["collect_logs (all of it)"].append(1e6 * (CLOCK() - t0) / m)
    per_sample = {name: summary(v) for name, v in times.items()}
    whole = per_sample["collect_logs (all of it)"]["median"]
    progress(f"  derivation after the run: {whole:.0f} us per log sample ({m} samples): "
             + ", ".join(f"{k.split(' (')[0]} {v['median']:.0f}" for k, v in per_sample.items()))
    return {"samples": m, "per_sample_us": per_sample, "total_per_sample_us": whole}


def _signal_groups(names):
    """[(system name, [port names])] in the order of the signals."""
    groups = {}
    for name in names:
        system, port = name.split(".", 1)
        groups.setdefault(system, []).append(port)
    return list(groups.items())


def _time_with_monitor(scenario, groups, every, warmup, duration):
    """CPU time of `duration` s of the loop (after `warmup` s) with a monitor
    that evaluates the ports of `groups` every `every` steps (None: no monitor)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import EventStatus

    from dualarm_drake.app.simulation import build_closed_loop

    diagram = build_closed_loop(scenario).diagram
    simulator = Simulator(diagram)
    root = simulator.get_context()
    evals = []
    for system_name, ports in groups or []:
        system = diagram.GetSubsystemByName(system_name)
        context = system.GetMyContextFromRoot(root)
        evals += [(system.GetOutputPort(port), context) for port in ports]
    steps = [0]

    def monitor(_):
        steps[0] += 1
        if steps[0] % every == 0:
            for port, context in evals:
                port.Eval(context)
        return EventStatus.Succeeded()

    if groups is not None:
        simulator.set_monitor(monitor)
    simulator.Initialize()
    simulator.AdvanceTo(warmup)
    t0 = CLOCK()
    simulator.AdvanceTo(warmup + duration)
    return CLOCK() - t0


def bench_logging_in_situ(duration, repeats, progress, warmup=0.25) -> dict:
    """In-situ cost of the logged signals, system by system (see the module
    docstring): interleaved repetitions of the loop without logging, with a
    monitor evaluating nothing, and with it evaluating the signals of the
    first k systems, k = 1 .. all, at every tick (five times as often as the
    logger, for five times the signal over the machine's noise: each tick's
    evaluation is what a log sample's is, right after a plant step).  Per log
    sample: the per-tick increment; per tick at the log period: times
    time_step / log_period."""
    import gc

    from dualarm_drake.app.simulation import build_closed_loop

    shipped = transport_scenario(warmup + duration)
    signals, _ = logged_signals(build_closed_loop(shipped).diagram)
    groups = _signal_groups([name for name, _, _ in signals])
    no_log = no_logging_scenario(shipped)
    variants = {"no monitor": None, "monitor, no signals": []}
    for k, (system_name, _) in enumerate(groups):
        variants["+ " + system_name] = groups[: k + 1]
    times = {name: [] for name in variants}
    for r in range(repeats):
        for name in (list(variants) if r % 2 == 0 else list(reversed(variants))):
            times[name].append(_time_with_monitor(no_log, variants[name], 1, warmup, duration))
            gc.collect()
    ticks = round(duration / shipped.station.plant_config.time_step)
    names = list(variants)

    def increments(i, j):  # median over repetitions of the paired difference, us per evaluation
        return float(np.median([1e6 * (a - b) / ticks for a, b in zip(times[names[i]], times[names[j]])]))

    per_sample = {names[i][2:]: increments(i, i - 1) for i in range(2, len(names))}
    all_signals = increments(len(names) - 1, 1)
    factor = shipped.station.plant_config.time_step / shipped.log_period
    progress(f"  in situ: the logged signals {all_signals:.0f} us per sample ({all_signals * factor:.0f} us per tick): "
             + ", ".join(f"{k} {v:.0f}" for k, v in per_sample.items()))
    return {
        "duration_s": duration,
        "warmup_s": warmup,
        "samples_per_tick": factor,
        "groups": {name: ports for name, ports in groups},
        "us_per_tick": {name: 1e6 * float(np.median(v)) / ticks for name, v in times.items()},
        "per_sample_us": per_sample,
        "all_signals_per_sample_us": all_signals,
        "monitor_us_per_tick": increments(1, 0),
    }


def bench_logging_paired(duration, rounds, progress, chunk=0.05) -> dict:
    """Logging's share of the shipped loop, paired finely: per round, the loop
    with its logger and the same loop without (`no_logging_scenario`) are
    built, then advanced alternately `chunk` s at a time over the same
    horizon (the order swapped every chunk), each chunk's CPU time charged to
    its loop, and the logs of the logged run collected after it (the
    derivation charged to logging).  Whole runs timed one after the other
    (`loops.bench_closed_loop`) differ by the machine's drift between them;
    here both loops see the same drift, chunk by chunk."""
    from pydrake.systems.analysis import Simulator

    from dualarm_drake.app.simulation import build_closed_loop, collect_logs

    scenario = transport_scenario(duration)
    T = scenario.duration
    no_log = no_logging_scenario(scenario)
    shares, in_loop, per_tick = [], [], []
    ticks = round(T / scenario.station.plant_config.time_step)
    warm = build_closed_loop(scenario)  # first calls (compiled functions loaded) outside the timed part
    warm_simulator = Simulator(warm.diagram)
    warm_simulator.AdvanceTo(min(0.05, T))
    collect_logs(warm, warm_simulator.get_context())
    del warm, warm_simulator
    for r in range(rounds):
        logged = build_closed_loop(scenario)
        simulators = [Simulator(logged.diagram), Simulator(build_closed_loop(no_log).diagram)]
        for s in simulators:
            s.Initialize()
        cpu, t, k = [0.0, 0.0], 0.0, 0
        while t < T - 1e-12:
            t = min(t + chunk, T)
            for i in ((0, 1) if (k + r) % 2 == 0 else (1, 0)):
                t0 = CLOCK()
                simulators[i].AdvanceTo(t)
                cpu[i] += CLOCK() - t0
            k += 1
        t0 = CLOCK()
        collect_logs(logged, simulators[0].get_context())
        derivation = CLOCK() - t0
        with_logging = cpu[0] + derivation
        shares.append((with_logging - cpu[1]) / with_logging)
        in_loop.append((cpu[0] - cpu[1]) / cpu[0])
        per_tick.append(1e6 * (with_logging - cpu[1]) / ticks)
        del simulators, logged
        gc.collect()
    result = {"rounds": rounds, "chunk_s": chunk, "duration_s": T, "share": summary(shares),
              "share_in_loop": summary(in_loop), "us_per_tick": summary(per_tick)}
    progress(f"  paired (chunks of {chunk * 1e3:g} ms): logging {result['share']['median']:.3f} of the loop "
             f"({result['us_per_tick']['median']:.0f} us per tick), in the loop alone "
             f"{result['share_in_loop']['median']:.3f}")
    return result
