"""Running a scenario and writing its artefacts: logs (npz), metrics (json),
plots (png), the block diagram (dot, svg) and a Meshcat replay (html).

Nothing is written before the scenario has been validated and its loop built
(`check_out_dir` first refuses an output folder that cannot take the run).
From then on the folder opens in `load_results` and `dualarm show` whatever
stops the run (`RunWriter`): it starts with the scenario, the provenance and a
"running" metrics.json that names the process; every `scenario.flush_period`
simulated seconds the new log samples go to partial/logs_NNNN.npz with their
manifest; at the end, or when the run fails or a SIGINT / SIGTERM stops it,
the whole logs and the results (app.results) replace them, with "status"
(complete, stopped, failed, interrupted) and "cause".  While the plots,
diagram and replay are written, metrics.json names the one being written, and
a signal there keeps everything written before it.  A run killed outright
(SIGKILL) leaves partial/, which `read_logs` joins, and metrics that say
"running" for a process that is gone (`results.run_status`: killed).
"""

import json
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

from pydrake.common.yaml import yaml_dump_typed

from dualarm_drake.app.export import recording_meshcat, write_block_diagram, write_replay
from dualarm_drake.app.results import (
    LOGS,
    MANIFEST,
    PARTIAL,
    describe_station,
    jsonable,
    manifest_text,
    provenance,
    write_atomic,
    write_npz,
    write_run,
)
from dualarm_drake.app.scenario import Scenario, ScenarioError, validate_scenario
from dualarm_drake.app.simulation import SimulationFailed, SimulationInterrupted, build_closed_loop, run_closed_loop
from dualarm_drake.station.closed_chain_ik import UnreachableError

#: Files by which an output folder is known to hold a run (of `dualarm simulate`, which writes
#: metrics.json first, or `dualarm hold`).
RUN_MARKERS = ("metrics.json", LOGS, MANIFEST, PARTIAL, "hold_summary.json", "hold.npz")


class OutputDirError(ValueError):
    """An output folder that cannot take a run (names the --out argument)."""


def check_out_dir(out_dir, overwrite: bool = False, flag: str = "--out") -> Path:
    """Raises OutputDirError unless `out_dir` can take a run: a new folder under a
    writable folder, an empty folder, or (with overwrite) a folder holding an
    earlier run.  Writes nothing (the write test leaves no file behind)."""
    out = Path(out_dir)
    if str(out_dir) == "":
        raise OutputDirError(f"{flag}: an empty path")
    try:
        if out.exists() or out.is_symlink():
            if not out.is_dir():
                raise OutputDirError(f"{flag} '{out}' exists and is not a folder")
            entries = sorted(p.name for p in out.iterdir())
            if entries:
                if not any(m in entries for m in RUN_MARKERS):
                    raise OutputDirError(f"{flag} '{out}' is not empty and holds no dualarm run "
                                         f"({', '.join(entries[:3])}{', ...' if len(entries) > 3 else ''}); "
                                         "give a new or empty folder")
                if not overwrite:
                    raise OutputDirError(f"{flag} '{out}' already holds a run; pass --overwrite to replace it")
            probe = out
        else:
            probe = out.parent
            while not (probe.exists() or probe.is_symlink()):
                probe = probe.parent
            if not probe.is_dir():
                raise OutputDirError(f"{flag} '{out}' lies under '{probe}', which is not a folder")
        try:
            os.rmdir(tempfile.mkdtemp(prefix=".dualarm-write-test-", dir=probe))
        except OSError as e:
            raise OutputDirError(f"{flag} '{out}': cannot write in '{probe}': {e.strerror or e}") from None
    except OSError as e:  # e.g. a name too long, a folder that cannot be listed
        raise OutputDirError(f"{flag} '{out}': {e.strerror or e}") from None
    return out


def prepare_out_dir(out_dir, overwrite: bool = False, flag: str = "--out") -> Path:
    """`check_out_dir`, then an empty `out_dir` (an earlier run in it is removed whole)."""
    out = check_out_dir(out_dir, overwrite, flag)
    try:
        if out.is_dir():  # the markers last: a folder killed half-emptied is still known as a run's
            for p in sorted(out.iterdir(), key=lambda p: p.name in RUN_MARKERS):
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    p.unlink()
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputDirError(f"{flag} '{out}': {e.strerror or e}") from None
    return out


def _write_json(path: Path, data) -> None:
    write_atomic(path, json.dumps(jsonable(data), indent=2))  # never a half-written metrics.json


class RunStopped(BaseException):
    """A SIGINT or SIGTERM outside the simulation's own handling (`_WriteSignals`)."""

    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.signal = int(signum)


class _WriteSignals:
    """While a run's folder is being written (main thread only), SIGINT and SIGTERM
    raise RunStopped, so the run records where it stopped; the simulation's own
    handler (simulation._StopSignals) takes over while it runs.  Until `resume`,
    a signal waits (the folder is emptied and started whole, or not at all)."""

    def __enter__(self):
        self._previous, self.pending = {}, None
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._previous[s] = signal.signal(s, self._raise)
        return self

    def _raise(self, signum, frame):
        if self.pending is False:
            raise RunStopped(signum)
        self.pending = signum

    def resume(self) -> None:
        """Signals raise from now on (and one that came before raises now)."""
        pending, self.pending = self.pending, False
        if pending:
            raise RunStopped(pending)

    def __exit__(self, *exc):
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        return False


class RunWriter:
    """Keeps a running scenario's folder openable (see the module docstring): from its
    start the scenario, the provenance and a "running" metrics.json (with the process
    id, so that a reader can tell a killed run); at every flush a chunk of logs and
    their manifest; at the end the whole logs and metrics."""

    def __init__(self, out_dir: Path, loop):
        self.out_dir = Path(out_dir)
        self.partial = self.out_dir / PARTIAL
        self.scenario = loop.scenario
        self.layout = describe_station(loop.station)
        self.count = self.rows = 0
        self.identity = {"scenario": self.scenario.name, "planned_duration_s": float(self.scenario.duration),
                         "pid": os.getpid(), "host": socket.gethostname()}

    def start(self) -> None:
        """The folder of a run that has not logged yet: it opens (load_results) from here on."""
        _write_json(self.out_dir / "metrics.json", {"status": "running", "cause": None, **self.identity,
                                                     "simulated_time_s": 0.0})
        write_atomic(self.out_dir / "scenario.yaml", yaml_dump_typed(self.scenario, schema=Scenario))
        _write_json(self.out_dir / "run.json", provenance())

    def flush(self, chunk: dict, status: dict) -> None:
        if len(chunk["t"]):
            self.partial.mkdir(exist_ok=True)
            write_npz(self.partial / f"logs_{self.count:04d}.npz", chunk)
            self.count += 1
            self.rows += len(chunk["t"])
            write_atomic(self.out_dir / MANIFEST, manifest_text(chunk, self.layout, self.rows))
        _write_json(self.out_dir / "metrics.json", {"status": "running", "cause": None, **self.identity, **status})

    def stopped(self, status: str, cause: str) -> None:
        """Marks the run stopped where no result could be made; the flushed chunks stay in partial/."""
        _write_json(self.out_dir / "metrics.json", {"status": status, "cause": cause, **self.identity,
                                                     "logs": "partial/ (see read_logs)"})

    def finish(self, result) -> list:
        for key, value in self.identity.items():  # in every later metrics.json too (save_results)
            result.metrics.setdefault(key, value)
        logs = self.out_dir / LOGS
        write_npz(logs, result.logs)
        write_atomic(self.out_dir / MANIFEST, manifest_text(result.logs, self.layout))
        _write_json(self.out_dir / "metrics.json", {**self.identity, **result.metrics})
        shutil.rmtree(self.partial, ignore_errors=True)
        return [logs, self.out_dir / MANIFEST, self.out_dir / "metrics.json"]

    def writing(self, result, what: str | None) -> None:
        """metrics.json says which artefact is being written (`what`), or (None) that all are."""
        m = {**self.identity, **result.metrics}
        if what is not None:
            m["writing"] = what
        _write_json(self.out_dir / "metrics.json", m)

    def stopped_while(self, result, what: str, signum: int) -> str:
        """Records in metrics.json that a signal stopped the run while it wrote `what`
        (everything written before stays); returns the cause."""
        m = result.metrics
        cause = (f"interrupted by {signal.Signals(signum).name} while writing {what}; the simulation had ended "
                 f"({m.get('status')}, t = {m.get('duration_s', 0.0):.4f} s of {self.scenario.duration:g} s)")
        if m.get("status") != "interrupted":
            m["simulation_status"], m["simulation_cause"] = m.get("status"), m.get("cause")
        m["status"], m["cause"] = "interrupted", cause
        _write_json(self.out_dir / "metrics.json", {**self.identity, **m})
        return cause


def build_checked_loop(scenario, meshcat=None):
    """build_closed_loop, with a station whose object pose no arm can reach
    reported as the scenario fields at fault (station.object X_WO, size)."""
    try:
        return build_closed_loop(scenario, meshcat=meshcat)
    except UnreachableError as e:  # the waypoints' own are ScenarioErrors naming the waypoint
        raise ScenarioError(f"station.object: the arms cannot hold the object at its X_WO and size: {e}") from None


def run_scenario_to_dir(scenario, out_dir, progress: bool = False, overwrite: bool = False,
                        target_realtime_rate: float | None = None, stream=None, plots: bool = True):
    """Simulates `scenario` and writes every artefact to `out_dir`: (metrics, files).

    The scenario is validated and its loop built before anything is written; an
    `out_dir` that holds an earlier run is refused unless `overwrite` (then it
    is replaced whole).  A failed run still writes its results (with the
    reason) and returns.  A run stopped by SIGINT / SIGTERM, in the simulation
    or while its artefacts are written, keeps what it has (the results, without
    plots and replay if the simulation was cut short), records where it stopped
    in metrics.json and raises SimulationInterrupted (`files` lists what is on
    disk).  With `progress`, each artefact is announced on `stream` (stderr).
    Without `plots` the figures are left for `dualarm show` to draw."""
    begin = time.perf_counter()
    stream = stream or sys.stderr
    check_out_dir(out_dir, overwrite)
    warnings = validate_scenario(scenario)
    meshcat = None
    if scenario.replay:
        meshcat = recording_meshcat()
    loop = build_checked_loop(scenario, meshcat=meshcat)
    files, result, what = [], None, "the run's start"
    with _WriteSignals() as signals:
        writer = RunWriter(out_dir, loop)
        out_dir = prepare_out_dir(out_dir, overwrite)
        writer.start()
        try:
            signals.resume()
            what = None  # the simulation: run_closed_loop handles the signals
            result, interrupted = _simulate(loop, writer, progress, target_realtime_rate)
            what = "the logs (logs.npz, logs.json, metrics.json)"
            if warnings:
                result.metrics["warnings"] = warnings
            files += writer.finish(result)
            # Results (logs with their manifest, metrics, summary, scenario, provenance) and plots,
            # rewritten whole over what the writer kept; the diagram after the run, so that a
            # broken Graphviz costs the SVG, not the run.
            what = "the results (logs, manifest, metrics, summary)"
            files += _announced(progress, stream, what, lambda: write_run(out_dir, loop, result, plots=False)[1])
            if interrupted is not None:  # what was simulated is on disk; the plots and replay are skipped
                interrupted.files = list(dict.fromkeys(files))
                raise interrupted
            for what, write in _artefacts(loop, result, out_dir, meshcat, plots):
                writer.writing(result, what)  # a kill from here on leaves a folder that says so
                files += _announced(progress, stream, what, write)
        except RunStopped as e:
            if result is None:  # before the simulation's end: the flushed chunks stay in partial/
                cause = f"interrupted by {signal.Signals(e.signal).name} during {what or 'the simulation'}"
                writer.stopped("interrupted", cause)
            else:
                cause = writer.stopped_while(result, what, e.signal)
            stop = SimulationInterrupted(cause, result, e.signal)
            stop.files = sorted(p for p in Path(out_dir).iterdir() if not p.name.startswith("."))
            raise stop from None
    result.metrics["total_wall_time_s"] = time.perf_counter() - begin
    writer.writing(result, None)
    return result.metrics, list(dict.fromkeys(files))


def _simulate(loop, writer, progress, target_realtime_rate):
    """run_closed_loop with `writer` flushing: (result, the SimulationInterrupted or None)."""
    try:
        return run_closed_loop(loop, progress=progress, target_realtime_rate=target_realtime_rate,
                               flush=writer.flush, handle_signals=True), None
    except SimulationInterrupted as e:
        return e.result, e
    except SimulationFailed as e:
        return e.result, None
    except Exception as e:  # past the simulation (e.g. the metrics): the flushed logs stay, with the cause
        writer.stopped("failed", f"{type(e).__name__}: {e}")
        raise


def _announced(progress, stream, what, write) -> list:
    """write() (returning its files), announced on `stream` first with `progress`."""
    if progress:
        stream.write(f"  writing {what} ...")
        stream.flush()
    start = time.perf_counter()
    files = list(write())
    if progress:
        stream.write(f" {time.perf_counter() - start:.1f} s\n")
        stream.flush()
    return files


def _artefacts(loop, result, out_dir, meshcat, plots=True):
    """(what, write) of every artefact after the results, in the order they are written."""
    from dualarm_drake.app.plotting import plot_run
    from dualarm_drake.app.results import load_results

    if plots:
        yield "the plots (task_errors, joint_torques, joints, wrenches, lyapunov, monitors)", \
            lambda: plot_run(load_results(out_dir), out_dir)
    yield "the block diagram (diagram.dot, diagram.svg)", lambda: write_block_diagram(loop.diagram, out_dir / "diagram")
    if meshcat is not None:
        yield "the replay (replay.html)", lambda: [write_replay(meshcat, loop, result.logs, out_dir / "replay.html")]


def export_diagrams(out_dir, scenario="transport"):
    """The block diagrams of the full closed loop and of each of its systems."""
    from dualarm_drake.app.scenario import load_scenario

    # The method's whole loop: the estimator and the Lyapunov monitor wired in too.
    loop = build_closed_loop(load_scenario(scenario) if isinstance(scenario, str) else scenario,
                             analysis_systems=True)
    out_dir = Path(out_dir)
    files = write_block_diagram(loop.diagram, out_dir / "closed_loop")
    files += write_block_diagram(loop.systems["station"], out_dir / "station")
    # The safety monitor's block also when the run leaves it out of the loop (app.monitoring.runtime_checks).
    systems = {**loop.systems, "safety_monitor": loop.derivation.monitor}
    for name in ("reference", "clik", "controller", "estimator", "lyapunov", "safety_monitor"):
        if systems.get(name) is not None:  # a constant-q_d scenario has no CLIK
            files += write_block_diagram(systems[name], out_dir / name)
    sensor = loop.systems["station"].GetSubsystemByName("grasp_wrench_sensor")
    files += write_block_diagram(sensor, out_dir / "grasp_wrench_sensor")
    return files
