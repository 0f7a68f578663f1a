"""The closed loop of the chapter, as one Drake diagram built from a scenario.

  TaskSpaceReference --(p_ad, R_ad, v_ad, p_rd_a, R_rd1, pdot_rd_a, omega_rd1)--> ClikIntegrator
  ClikIntegrator --(q_d, qdot_d)--> KinetostaticFilterController --(actuation)--> station
  station --(state, h)--> controller, InternalForceEstimator (h_ext, h_int), LyapunovMonitor (V, dissipation)

The loop is `dualarm_drake.diagram.loop.AddDualArmLoop` from the scenario's
waypoints; this module adds the logging and the run.  The station is one
sub-diagram (plant + scene graph + wrist wrench sensor), so the exported block
diagram stays legible.  Every signal worth a plot is in the logs at the
scenario's log period.

The run logs raw signals only, the ones that are cheap to read (`logged_ports`:
the station state, the plant's sampled accelerations and net actuation, the
CLIK's and the controller's tick values, the reference, the faulted readings),
and derives the other columns after the run (per flushed chunk, and for the
rest at the end) with the systems' own functions (`LogDerivation`): h by the
GraspWrenchSensor's `sensed_wrenches`, h_ext and h_int by the
InternalForceEstimator's `split_at`, V and the dissipation by the
LyapunovMonitor's `values_at`, the safety monitor's signals by its
`signals_at`, the CLIK's sigma_min by its `sigma_min_at`, the controller's
sigma_min and damped by `controller_law.arm_signals`.  The derived columns
equal those systems' output ports at every sample (`build_closed_loop(...,
analysis_systems=True)` wires the estimator and the Lyapunov monitor into the
diagram, which the tests use to check it).
The safety monitor runs in the diagram only when it can do more than the logs
(app.monitoring); by default its verdict comes from the derived signals.
"""

import signal
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorStatus
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Multiplexer, VectorLogSink

from dualarm_drake.app.derived_logs import CHANNEL_ORDER, RAW_ONLY, LogDerivation, first_step_reading
from dualarm_drake.app.monitoring import monitor_metrics, runtime_checks
from dualarm_drake.app.progress import RunProgress  # noqa: F401 (part of this module's API)
from dualarm_drake.app.scenario import Scenario, ScenarioError, check_run_limits
from dualarm_drake.diagram.faults import AddDualArmLoopWithFaults, Faults
from dualarm_drake.diagram.loop import (
    ConnectSafetyMonitor,
    DualArmLoop,
    JointSetPoint,
    UnreachableWaypoint,
    WaypointSetPoint,
    check_waypoints_reachable,
    initial_task_state,
)
from dualarm_drake.math.cooperative import CooperativeState, rotation_angle
from dualarm_drake.station.station import MakeDualArmStation, closed_chain_gap
from dualarm_drake.systems.estimator import InternalForceEstimator
from dualarm_drake.systems.lyapunov import LyapunovMonitor
from dualarm_drake.systems.reference import TaskSpaceReference
from dualarm_drake.systems.reference_ports import REFERENCE_SLICES
from dualarm_drake.systems.safety_monitor import SafetyMonitor


def logged_ports(loop: DualArmLoop) -> list:
    """(log name, output port) of every signal the logger records during the run:
    raw signals, cheap to read (the plant's ports, the CLIK's and the
    controller's tick values, the reference).  The columns that would cost a
    system's work per sample (h, h_ext, h_int, V, dissipation, the safety
    monitor's signals, the CLIK's and the controller's sigma_min and damped) are
    derived from these after the run (`LogDerivation`).  A loop without a CLIK
    (a constant q_d) logs no "e"; its reference is the task pose of q_d (`build_closed_loop`)."""
    station, out = loop.station, loop.output  # the controller diagram's exported ports
    ports = [
        ("x", station.get_state_output_port()),
        # The wrist sensor's inputs beside x (sampled by the plant): h follows from them.
        ("generalized_acceleration", station.get_generalized_acceleration_output_port()),
        ("net_actuation", station.get_net_actuation_output_port()),
        ("q_d", out("q_d")),
        ("qdot_d", out("qdot_d")),
    ]
    if loop.clik is not None:
        ports.append(("e", out("clik.e")))
    return ports + [
        ("tau", out("actuation")),
        ("tau_commanded", out("controller.tau_commanded")),
        # The stacked reference (one callback per sample, not seven); `build_closed_loop`
        # gives each of its REFERENCE_SLICES its own log name.
        # (a constant q_d's held reference is the run's own, outside the controller diagram)
        ("reference", out("reference.reference") if loop.clik is not None
         else loop.reference.get_reference_output_port()),
    ]


@dataclass
class ClosedLoop:
    scenario: Scenario
    diagram: object
    station: object  # StationParts
    systems: dict
    loggers: dict
    initial_state: CooperativeState
    meshcat: object = None
    visualizer: object = None
    log_slices: dict = None  # raw log name -> rows of loggers["all"]'s samples
    dual_arm_loop: DualArmLoop = None  # the systems of the loop (diagram.loop.AddDualArmLoop)
    faults: Faults = None  # the fault systems (diagram.faults), none for a fault-free scenario
    safety_monitor: SafetyMonitor = None  # the run-time monitor in the diagram (`monitoring.runtime_checks`), else None
    derivation: LogDerivation = None  # the derived columns of the logs (from the raw samples)


def build_closed_loop(scenario: Scenario, meshcat=None, analysis_systems: bool = False) -> ClosedLoop:
    """The closed loop of a scenario that its caller has validated (`validate_scenario`,
    once): `AddDualArmLoop` from its waypoints, one logger for every signal of
    `logged_ports`, and a Meshcat visualiser if `meshcat` is given.  What only the
    station can tell is checked here (ScenarioError): the size of q_d and that
    every waypoint is reachable.

    analysis_systems: also wire the InternalForceEstimator and the
    LyapunovMonitor into the diagram (their ports then read the running loop:
    the block diagrams, a caller that evaluates them mid-run).  By default the
    run leaves them out, since nothing reads them during a run: their
    columns of the logs come from the same systems' functions after the run
    (`ClosedLoop.derivation`, which holds them either way).  (An idle Python
    system still costs the Simulator's per-step queries: about 1 us a tick
    each since framework.leaf_system.WitnessFreeLeafSystem; before it, the
    two together were 2-2.7 % of the transport loop's time.)"""
    runtime_monitor = runtime_checks(scenario.monitors)  # the safety monitor in the diagram, not only in the logs
    station = MakeDualArmStation(scenario.station)
    builder = DiagramBuilder()
    x0 = initial_task_state(station)
    set_point, clik, held = WaypointSetPoint(scenario.waypoints, x0), scenario.clik, None
    if scenario.q_d is not None:  # a constant set point, no CLIK; the logs' reference: the task pose of q_d, held
        try:
            set_point, clik = JointSetPoint(station.control_model.check_vector("q_d", scenario.q_d)), None
        except ValueError as e:
            raise ScenarioError(str(e)) from None
        held = builder.AddSystem(TaskSpaceReference(initial_task_state(station, set_point.q_d), []))
    loop, faults = AddDualArmLoopWithFaults(builder, station, scenario.controller, set_point, scenario.faults,
                                            clik_config=clik, estimator=analysis_systems, monitor=analysis_systems)
    systems = {**loop.systems(), **faults.systems()}
    # The monitors and the estimator whose functions derive the logs: the loop's, or the same ones unwired.
    monitor = (SafetyMonitor.ForStation(station, scenario.monitors, scenario.log_period)
               if scenario.monitors.enabled else None)
    lyapunov = loop.lyapunov or LyapunovMonitor.ForController(station.plant, scenario.controller)
    estimator = loop.estimator or InternalForceEstimator(station.control_model, loop.object_estimate)
    if runtime_monitor:
        runtime_monitor = ConnectSafetyMonitor(builder, monitor, loop)
        systems["safety_monitor"] = monitor
    else:
        runtime_monitor = None
    if held is None:
        try:
            check_waypoints_reachable(station, loop.reference, scenario.waypoints)
        except UnreachableWaypoint as e:
            raise ScenarioError(str(e)) from None
    else:  # what the logs, the monitor and the summary compare the run with
        held.set_name("reference")
        loop.reference = held

    # One logger for all the logged signals, through a Multiplexer: one publish
    # event per log sample instead of one per signal (the signals evaluated are
    # the same); `log_slices` says where each signal sits in the stacked sample.
    logged = logged_ports(loop) + fault_ports(loop, faults)
    mux = builder.AddSystem(Multiplexer([port.size() for _, port in logged]))
    mux.set_name("log_signals")
    log_slices, start = {}, 0
    for i, (log_name, port) in enumerate(logged):
        builder.Connect(port, mux.get_input_port(i))
        log_slices[log_name] = slice(start, start + port.size())
        start += port.size()
    reference = log_slices["reference"]  # stacked, for the safety monitor's derived signals
    for name, rows in REFERENCE_SLICES.items():
        log_slices[name] = slice(reference.start + rows.start, reference.start + rows.stop)
    logger = builder.AddSystem(VectorLogSink(start, scenario.log_period))
    logger.set_name("log")
    builder.Connect(mux.get_output_port(0), logger.get_input_port())
    loggers = {"all": logger}

    visualizer = None
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, station.get_query_object_output_port(), meshcat, MeshcatVisualizerParams(publish_period=1 / 30)
        )
    diagram = builder.Build()
    diagram.set_name(f"dualarm_{scenario.name}")
    return ClosedLoop(scenario, diagram, station, systems, loggers, x0, meshcat, visualizer, log_slices, loop, faults,
                      runtime_monitor, LogDerivation(loop, estimator, lyapunov, monitor))


def fault_ports(loop: DualArmLoop, faults: Faults) -> list:
    """(log name, port) of the faulted readings the controller sees (the monitor's
    signals are derived after the run: `LogDerivation`)."""
    ports = []
    if faults.joints is not None:  # the controller's arm signals are derived at the q it reads
        ports.append(("x_reading", faults.joints.get_y_output_port()))
    if faults.wrist is not None:
        ports.append(("h_reading", faults.wrist.get_y_output_port()))
    if faults.torque_limit is not None:  # what the actuators are sent and what they deliver
        delayed = faults.actuation_delay
        ports.append(("tau_sent", delayed.get_y_output_port() if delayed is not None
                      else loop.output("actuation")))
        ports.append(("tau_applied", faults.torque_limit.get_output_port()))
    return ports


@dataclass
class RunResult:
    logs: dict
    metrics: dict
    failure: str | None = None
    wall_time: float = 0.0


class SimulationFailed(RuntimeError):
    def __init__(self, message, result):
        super().__init__(message)
        self.result = result


class SimulationInterrupted(SimulationFailed):
    """The run was stopped by a signal (SIGINT, SIGTERM); `result` holds the
    logs and metrics up to then, `signal` the signal's number."""

    def __init__(self, message, result, signum):
        super().__init__(message, result)
        self.signal = signum


#: Simulated time (s) of one Simulator.AdvanceTo: the run checks for a signal,
#: a diverged state and a due flush between two chunks.
CHUNK = 0.05


class _StopSignals:
    """While active (main thread only), SIGINT and SIGTERM only set `signum`,
    so the run stops between two chunks with its logs intact; a second signal
    of the same kind gets the previous handler (Ctrl-C twice aborts)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signum = None
        self._previous = {}

    def _handle(self, signum, frame):
        self.signum = signum
        signal.signal(signum, self._previous.get(signum, signal.SIG_DFL))

    def __enter__(self):
        if self.enabled:
            for s in (signal.SIGINT, signal.SIGTERM):
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        return False


def new_log_samples(loop: ClosedLoop, context, start: int, first=None) -> dict:
    """The logged samples from index `start` on, by log name (as `collect_logs`
    names them), the derived columns (`LogDerivation`, with the sensor's first
    reading `first`) included: the chunk a periodic flush writes."""
    log = loop.loggers["all"].FindLog(context)
    data = log.data()  # a view on the logger's buffer, not a copy
    raw = {name: np.ascontiguousarray(data[rows, start:].T) for name, rows in loop.log_slices.items()}
    derived = loop.derivation(raw, first if start == 0 else None)
    chunk = {"t": log.sample_times()[start:].copy()}
    for name in (*CHANNEL_ORDER, *REFERENCE_SLICES, *raw):
        if name in chunk or name == "reference" or name in RAW_ONLY:
            continue
        if name in derived:
            chunk[name] = derived[name]
        elif name in raw:
            chunk[name] = raw[name]
    return chunk


def run_closed_loop(loop: ClosedLoop, progress: bool = False, stream=None, target_realtime_rate: float | None = None,
                    flush=None, flush_period: float | None = None, handle_signals: bool = False) -> RunResult:
    """Simulates the scenario, in chunks of CHUNK simulated seconds.

    target_realtime_rate: slow the run down to this multiple of real time
        (Simulator.set_target_realtime_rate), e.g. 1.0 to watch it live.
    flush: called as flush(chunk, status) every `flush_period` simulated
        seconds (default scenario.flush_period) and once at the end, with the
        log samples since the previous call (`new_log_samples`) and a dict of
        what is known so far (simulated time, closed-chain gap): a writer that
        keeps the logs on disk while the run goes on.
    handle_signals: SIGINT and SIGTERM stop the run between two chunks instead
        of killing it (see `_StopSignals`).

    On failure (an exception in the simulation, a diverged state) the logs up
    to the failure are kept and SimulationFailed (carrying them) says why; on
    a signal (handle_signals) SimulationInterrupted does.  Without
    handle_signals, Ctrl-C raises KeyboardInterrupt as usual."""
    stream = stream or sys.stderr
    scenario = loop.scenario
    check_run_limits(scenario)
    flush_period = scenario.flush_period if flush_period is None else flush_period
    if not (np.isfinite(flush_period) and flush_period > 0):
        raise ValueError(f"flush_period must be a positive number of seconds, got {flush_period}")
    chunks = max(1, int(np.ceil(scenario.duration / CHUNK)))
    gap = 0.0
    failure = stopped = None
    interrupted = None  # the signal's number
    flushed, next_flush = 0, flush_period
    first = None  # the wrist sensor's inputs after the plant's first step (`first_step_reading`)
    start = time.perf_counter()
    bar, taken = None, []  # taken: the flushed chunks (derived once: collect_logs joins them)

    def do_flush():
        nonlocal flushed
        chunk = new_log_samples(loop, context, flushed, first)
        flushed += len(chunk["t"])
        taken.append(chunk)
        flush(chunk, {"simulated_time_s": float(context.get_time()), "closed_chain_gap_max_m": float(gap),
                      "simulation_wall_time_s": time.perf_counter() - start})

    # A signal from here on (the Simulator's set-up included) stops the run with what it has.
    with _StopSignals(handle_signals) as signals:
        simulator = Simulator(loop.diagram)
        ApplySimulatorConfig(scenario.simulator_config, simulator)
        if target_realtime_rate is not None:
            if not (np.isfinite(target_realtime_rate) and target_realtime_rate > 0):
                raise ValueError(f"target_realtime_rate must be a positive number, got {target_realtime_rate}")
            simulator.set_target_realtime_rate(target_realtime_rate)
        context = simulator.get_mutable_context()
        plant = loop.station.plant
        plant_context = plant.GetMyContextFromRoot(context)
        if loop.visualizer is not None:
            loop.visualizer.StartRecording(False)
        simulator.Initialize()
        simulator.ResetStatistics()  # the real-time rate of the run, not of its initialization (numba's compile)
        start = time.perf_counter()
        bar = RunProgress(stream, scenario.duration) if progress else None
        # The chunks' ends; the first one after the plant's first step, whose sensor reading is h at t = 0.
        ends = [min(scenario.duration, k * scenario.duration / chunks) for k in range(1, chunks + 1)]
        step = loop.station.plant.time_step()
        if signals.signum is None and 0 < step < ends[0]:
            ends.insert(0, step)
        for k, t in enumerate(ends):
            if signals.signum is not None:
                interrupted = signals.signum
                break
            try:
                status = simulator.AdvanceTo(t)
            except Exception as e:  # the cause is reported, with the logs so far
                failure = f"simulation failed at t = {context.get_time():.4f} s: {type(e).__name__}: {e}"
                break
            if k == 0 and t == step:
                first = first_step_reading(loop, context)
            if status.reason() == SimulatorStatus.ReturnReason.kReachedTerminationCondition:
                stopped = status.message()  # monitors.stop_on_violation
                break
            gap = max(gap, closed_chain_gap(loop.station, plant_context))
            if not np.all(np.isfinite(plant.GetPositionsAndVelocities(plant_context))):
                failure = f"simulation diverged at t = {context.get_time():.4f} s: the plant state is not finite"
                break
            if progress:
                bar.update(t / scenario.duration, t)
            if flush is not None and t >= next_flush - 1e-12 and k < len(ends) - 1:
                do_flush()
                while next_flush <= t + 1e-12:  # a flush_period shorter than a chunk flushes once a chunk
                    next_flush += flush_period
        if interrupted is None and signals.signum is not None:
            interrupted = signals.signum
        if bar is not None:
            bar.close()
        wall = time.perf_counter() - start
        rate = float(simulator.get_actual_realtime_rate())
        if loop.visualizer is not None:
            loop.visualizer.StopRecording()
            loop.visualizer.PublishRecording()
        if flush is not None:
            do_flush()
        logs = collect_logs(loop, context, taken, first)
        metrics, traces = compute_metrics(loop, logs, gap)
        logs.update(traces)
        metrics.update(monitor_metrics(loop, context, logs, stopped))
        if interrupted is None and signals.signum is not None:  # during the logs' derivation: still a stop
            interrupted = signals.signum
    result = RunResult(logs, metrics, failure, wall)
    metrics["simulation_wall_time_s"] = wall
    metrics["real_time_factor"] = rate  # the Simulator's own: simulated time / wall time since Initialize
    if interrupted is not None:
        name = signal.Signals(interrupted).name
        cause = f"interrupted by {name} at t = {context.get_time():.4f} s of {scenario.duration:g} s"
        metrics["status"], metrics["cause"] = "interrupted", cause
        raise SimulationInterrupted(cause, result, int(interrupted))
    if failure:
        metrics["failure"] = failure
        metrics["status"], metrics["cause"] = "failed", failure
        raise SimulationFailed(failure, result)
    if stopped:
        metrics["status"], metrics["cause"] = "stopped", f"stopped by the safety monitor: {stopped}"
    else:
        metrics["status"], metrics["cause"] = "complete", None
    return result


def collect_logs(loop: ClosedLoop, context, chunks=(), first=None) -> dict:
    """The logs of the run in `context`: one array per channel (rows = samples),
    the derived columns included, and "measured_from": the first time at which
    the measured wrenches are measurements.  `chunks`: the `new_log_samples`
    already taken (the first samples, in order), joined here with the rest
    rather than derived again.  `first`: the sensor's inputs after the plant's
    first step (`first_step_reading`), whose reading is h at t = 0; without it
    the wrenches at t = 0 are not measured (NaN) and measured_from is one step."""
    chunks = list(chunks)
    taken = sum(len(c["t"]) for c in chunks)
    rest = new_log_samples(loop, context, taken, first)
    if chunks:
        logs = {name: np.concatenate([c[name] for c in chunks] + [rest[name]]) for name in rest}
    else:
        logs = rest
    logs["measured_from"] = np.array([0.0 if first is not None else loop.station.plant.time_step()])
    return logs


def compute_metrics(loop: ClosedLoop, logs: dict, gap: float):
    """Task-space tracking of the actual (simulated) arms against the reference:
    (summary metrics, per-sample traces).  The traces are the errors and the
    actual cooperative variables p_a, R_a (row-major), p_r^a, R_r^1 of the
    plant's grasp frames (3.1)-(3.6)."""
    model = loop.station.control_model
    context = model.CreateDefaultContext()
    t = logs["t"]
    n = len(t)
    pos_err, rot_err, rel_pos_err, rel_rot_err = (np.zeros(n) for _ in range(4))
    p_a, p_r_a, R_a, R_r1 = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 9)), np.zeros((n, 9))
    for k in range(n):
        model.plant.SetPositions(context, logs["x"][k, :model.nq])
        kin = model.calc(context, with_dynamics=False)
        s = CooperativeState.from_grasp_poses(
            kin.X_WG1.translation(), kin.X_WG1.rotation().matrix(),
            kin.X_WG2.translation(), kin.X_WG2.rotation().matrix(),
        )
        p_a[k], p_r_a[k], R_a[k], R_r1[k] = s.p_a, s.p_r_a, s.R_a.reshape(9), s.R_r1.reshape(9)
        pos_err[k] = np.linalg.norm(logs["p_ad"][k] - s.p_a)
        rot_err[k] = rotation_angle(logs["R_ad"][k].reshape(3, 3).T @ s.R_a)
        rel_pos_err[k] = np.linalg.norm(logs["p_rd_a"][k] - s.p_r_a)
        rel_rot_err[k] = rotation_angle(logs["R_rd1"][k].reshape(3, 3).T @ s.R_r1)
    measured = t >= logs["measured_from"][0]
    h_int = logs["h_int"][measured]
    tau, tau_c = logs["tau"], logs["tau_commanded"]
    V = logs["V"][:, 0]
    return {
        "duration_s": float(t[-1]) if n else 0.0,
        "absolute_position_error_max_m": float(pos_err.max()) if n else 0.0,
        "absolute_orientation_error_max_rad": float(rot_err.max()) if n else 0.0,
        "relative_position_error_max_m": float(rel_pos_err.max()) if n else 0.0,
        "relative_orientation_error_max_rad": float(rel_rot_err.max()) if n else 0.0,
        **({"clik_error_max": float(np.abs(logs["e"]).max()) if n else 0.0} if "e" in logs else {}),
        "closed_chain_gap_max_m": float(gap),
        "internal_force_max_N": float(np.linalg.norm(h_int[:, :3], axis=1).max()) if len(h_int) else 0.0,
        "internal_moment_max_Nm": float(np.linalg.norm(h_int[:, 3:], axis=1).max()) if len(h_int) else 0.0,
        "internal_force_final": h_int[-1].tolist() if len(h_int) else [],
        "saturated_samples": int(np.count_nonzero(np.any(np.abs(tau_c - tau) > 1e-9, axis=1))),
        "V_initial": float(V[0]) if n else 0.0,
        "V_final": float(V[-1]) if n else 0.0,
    }, {
        "absolute_position_error": pos_err,
        "absolute_orientation_error": rot_err,
        "relative_position_error": rel_pos_err,
        "relative_orientation_error": rel_rot_err,
        "p_a": p_a, "R_a": R_a, "p_r_a": p_r_a, "R_r1": R_r1,
    }

