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

A hot loop: the caches are invalid but the CPU's are warm, so the sum is a
little under the in-situ figure.
"""

import numpy as np

from dualarm_drake.tools.bench.timing import CLOCK, summary, transport_scenario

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
    paused = root.Clone()
    signals, sinks = logged_signals(diagram)
    contexts = [system.GetMyContextFromRoot(root) for _, system, _ in signals]
    station = loop.station
    station_context = station.diagram.GetMyContextFromRoot(root)
    actuation = station.get_actuation_input_port()

    def next_tick():
        diagram.EvalUniquePeriodicDiscreteUpdate(root)  # the CLIK's and the controller's updates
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
    per_tick_factor = scenario.station.time_step / scenario.log_period
    total = float(sum(s["median"] for s in per_sample.values()))
    top = sorted(per_sample.items(), key=lambda kv: -kv[1]["median"])[:4]
    progress(f"  {total:.0f} us per log sample ({total * per_tick_factor:.0f} us per tick at "
             f"{scenario.log_period * 1e3:g} ms): " + ", ".join(f"{k} {v['median']:.0f}" for k, v in top))
    return {
        "paused_at_s": pause_at,
        "log_period_s": scenario.log_period,
        "samples_per_tick": per_tick_factor,
        "per_sample_us": per_sample,
        "total_per_sample_us": total,
        "total_per_tick_us": total * per_tick_factor,
    }
