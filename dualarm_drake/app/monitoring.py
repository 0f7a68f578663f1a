"""The run's safety monitor, where it runs and what it reports (issue 11; the
scenario's `monitors:` section).

The SafetyMonitor (systems/safety_monitor.py) is in the diagram only when it can
do more than the logs (`runtime_checks`): with monitors.stop_on_violation (it
ends the run at the first violation) or an explicit monitors.check_period (0:
every plant step; a period).  By default its checks would fall on the log
samples, whose signals the run's derivation gives exactly (its `signals_at`, the
same function on the same state): the verdict then comes from the logs alone
(analysis.monitors), and the loop pays nothing for it.
"""

import math

from dualarm_drake.analysis.monitors import evaluate_monitors
from dualarm_drake.systems.safety_monitor import RUNTIME_SIGNALS, SafetyMonitor


def runtime_checks(config) -> bool:
    """Whether the SafetyMonitor must run in the diagram (module docstring): to stop
    the run at a violation, or to check at a period of its own."""
    return config.enabled and (config.stop_on_violation or config.check_period is not None)


def make_safety_monitor(scenario, loop):
    """The scenario's SafetyMonitor (not yet in a diagram), or None when
    scenario.monitors.enabled is false."""
    if not scenario.monitors.enabled:
        return None
    station = loop.station
    # None: one check per log sample; 0: every plant step (MonitorConfig.check_period).
    check_period = scenario.monitors.check_period
    period = scenario.log_period if check_period is None else check_period or station.plant.time_step()
    monitor = SafetyMonitor(station.control_model, station.X_OT1.inverse() @ station.X_OT2, scenario.monitors, period)
    monitor.set_name("safety_monitor")
    return monitor


def connect_safety_monitor(builder, monitor, loop):
    """Adds `monitor` to the diagram on the station's state and wrist reading and
    the reference; returns it."""
    station = loop.station
    builder.AddSystem(monitor)
    builder.Connect(station.get_state_output_port(), monitor.get_state_input_port())
    builder.Connect(station.get_h_output_port(), monitor.get_h_input_port())
    builder.Connect(loop.output("reference.reference"), monitor.get_reference_input_port())
    return monitor


def monitor_metrics(loop, context, logs: dict, stopped: str | None = None) -> dict:
    """metrics.json's `violations` (analysis.monitors.evaluate_monitors with the run-time
    record), and `stopped_on_violation` (the monitor's message) when the run was ended by one."""
    record = loop.safety_monitor.record(context) if loop.safety_monitor is not None else None
    if record is None and "monitor_signals" not in logs:
        return {"violations": []}
    out = {"violations": evaluate_monitors(loop.scenario.monitors, logs, record)}
    if record is not None:  # the worst value of each run-time signal over the checks (check_period)
        out["monitor_worst"] = {name: r["worst"] for name, r in record.items()}
    else:  # over the logged samples
        signals = logs["monitor_signals"]
        out["monitor_worst"] = {
            name: float(signals[:, i].min() if sense == "min" else signals[:, i].max()) if len(signals) else math.nan
            for i, (name, _, _, sense) in enumerate(RUNTIME_SIGNALS)}
    if stopped:
        out["stopped_on_violation"] = stopped
    return out
