"""The run's safety monitor: where it runs and what it reports (the scenario's
`monitors:` section).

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
from dualarm_drake.systems.safety_monitor import RUNTIME_SIGNALS


def runtime_checks(config) -> bool:
    """Whether the SafetyMonitor must run in the diagram (module docstring): to stop
    the run at a violation, or to check at a period of its own."""
    return config.enabled and (config.stop_on_violation or config.check_period is not None)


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
