"""Nothing lost: `dualarm simulate` keeps its logs and metrics on disk
while it runs (partial/logs_NNNN.npz and a "running" metrics.json every
flush_period simulated seconds); SIGINT and SIGTERM stop it with the logs, the
metrics and the cause written (exit codes 130 and 143); SIGKILL leaves the
flushed chunks, which `read_logs` joins; an exception in the simulation is
recorded as the cause of a failed run (exit code 1).

A stopped run opens: whatever stopped it (a signal, SIGKILL, an
exception) and wherever (before the first sample, mid-run, while the plots are
written), the folder opens in `load_results` and `dualarm show`, says how far
the run got and why it stopped (`run_status`), and `--overwrite` replaces it."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dualarm_drake.app.cli import main
from dualarm_drake.app.results import load_results, read_logs, run_status
from dualarm_drake.app.run import OutputDirError, check_out_dir
from dualarm_drake.app.show import show_main

REPO = Path(__file__).resolve().parents[1]
LOG_PERIOD = 0.005
FLUSH = 0.1
DURATION = 30.0  # long enough that the signal always lands mid-run


def _scenario(tmp_path) -> Path:
    path = tmp_path / "long_transport.yaml"
    text = (REPO / "dualarm_drake" / "scenarios" / "transport.yaml").read_text()
    text = text.replace("name: transport", "name: long_transport").replace("duration: 4.5", f"duration: {DURATION}")
    path.write_text(text + f"flush_period: {FLUSH}\nlog_period: {LOG_PERIOD}\n")
    return path


#: The CLI with its plots phase held open until a signal comes: the signal lands in that phase on
#: any machine, however slow the test's own process is to send it.
_PLOTS_HELD = """
import sys, time
from dualarm_drake.app import plotting
from dualarm_drake.app.cli import main

def held(results, out_dir, fmt="png"):
    while True:
        time.sleep(0.01)

plotting.plot_run = held
sys.exit(main(sys.argv[1:]))
"""


def _start(tmp_path, *extra, hold_plots=False):
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    entry = ["-c", _PLOTS_HELD] if hold_plots else ["-m", "dualarm_drake.app.cli"]
    proc = subprocess.Popen(
        [sys.executable, *entry, "simulate", str(_scenario(tmp_path)), "--out", str(out), "--no-replay", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path,
    )
    return proc, out


def _wait_for_flushes(proc, out, count, timeout=600.0):
    """Waits until `count` chunks are on disk (the first run after a source change compiles for ~35 s)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"the run ended before its flushes: {proc.returncode}\n{proc.stderr.read()}")
        chunks = sorted((out / "partial").glob("logs_*.npz")) if (out / "partial").is_dir() else []
        if len(chunks) >= count:
            return chunks
        time.sleep(0.02)
    proc.kill()
    pytest.fail("no flush within the timeout")


def _wait_for_metrics(proc, out, ready, timeout=600.0) -> dict:
    """Waits until metrics.json exists and `ready(metrics)`; returns it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"the run ended first: {proc.returncode}\n{proc.stderr.read()}")
        try:
            metrics = json.loads((out / "metrics.json").read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            metrics = None
        if metrics is not None and ready(metrics):
            return metrics
        time.sleep(0.01)
    proc.kill()
    pytest.fail("metrics.json never got ready")


def _stop(proc, signum):
    proc.send_signal(signum)
    try:
        return proc.communicate(timeout=120)[1]
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the run did not stop after the signal")


def _opens(out, capsys) -> tuple:
    """The folder opens in load_results and `dualarm show`, is refused without --overwrite and
    taken with it; returns (results, status line, show's output)."""
    results = load_results(out)
    status = run_status(results.metrics, results.logs)
    capsys.readouterr()
    assert show_main(out) == 0
    shown = capsys.readouterr().out
    assert f"status: {status}" in shown
    with pytest.raises(OutputDirError, match="--overwrite"):
        check_out_dir(out)
    check_out_dir(out, overwrite=True)
    return results, status, shown


def _sample_times(n):
    return np.arange(n) * LOG_PERIOD


@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_the_run_and_keeps_logs_and_metrics_with_the_cause(tmp_path, signum, code, capsys):
    proc, out = _start(tmp_path)
    chunks = _wait_for_flushes(proc, out, 2)
    with np.load(chunks[0]) as f:
        first = dict(f)  # what the first flush put on disk
    running = json.loads((out / "metrics.json").read_text())
    assert running["status"] == "running" and running["simulated_time_s"] >= FLUSH - 1e-9
    proc.send_signal(signum)
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the run did not stop after the signal")
    assert proc.returncode == code, err
    assert f"interrupted by {signal.Signals(signum).name}" in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "interrupted"
    assert metrics["cause"].startswith(f"interrupted by {signal.Signals(signum).name} at t = ")
    t_stop = float(metrics["cause"].split("t = ")[1].split(" s")[0])
    assert 2 * FLUSH - 1e-9 <= t_stop < DURATION
    logs = np.load(out / "logs.npz")
    t = logs["t"]
    # Every sample up to the stop, on the log period's grid, none lost and none twice.
    np.testing.assert_allclose(t, _sample_times(len(t)), rtol=0, atol=1e-9)
    assert t[-1] == pytest.approx(t_stop, abs=LOG_PERIOD)
    assert logs["x"].shape == (len(t), 28) and np.all(np.isfinite(logs["x"]))
    # The first flushed chunk is the start of the final logs, sample for sample.
    n = len(first["t"])
    assert n >= round(FLUSH / LOG_PERIOD)
    for key in ("t", "x", "h", "tau", "q_d"):
        np.testing.assert_array_equal(first[key], logs[key][:n], err_msg=key)
    assert metrics["duration_s"] == pytest.approx(t[-1])
    assert not (out / "partial").exists()  # the chunks were merged into logs.npz
    assert not (out / "task_errors.png").exists()  # an interrupted run stops without its plots
    results, status, shown = _opens(out, capsys)
    assert status.startswith(f"interrupted: interrupted by {signal.Signals(signum).name} at t = ")
    assert f"logged up to t = {t[-1]:.4g} s of {DURATION:g} s" in status
    assert results.summary is not None and len(results.logs["t"]) == len(t)
    assert (out / "task_errors.png").exists()  # show makes the plots the run skipped


def test_a_killed_run_leaves_its_flushed_chunks(tmp_path, capsys):
    proc, out = _start(tmp_path)
    _wait_for_flushes(proc, out, 3)
    proc.kill()  # SIGKILL: nothing can be written after it
    proc.communicate(timeout=60)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "running"
    logs = read_logs(out)
    t = logs["t"]
    assert len(t) >= 3 * round(FLUSH / LOG_PERIOD)
    np.testing.assert_allclose(t, _sample_times(len(t)), rtol=0, atol=1e-9)
    assert logs["x"].shape == (len(t), 28)
    # metrics.json follows each chunk: a kill between the two leaves it one flush behind.
    assert t[-1] - FLUSH - LOG_PERIOD <= metrics["simulated_time_s"] <= t[-1] + LOG_PERIOD
    results, status, shown = _opens(out, capsys)
    assert status.startswith("killed: ") and f"logged up to t = {t[-1]:.4g} s" in status
    assert set(results.channels) == set(results.logs) and "h_int" in results.logs
    assert "no plots" in shown


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_a_run_stopped_before_its_first_sample_opens_and_is_replaced(tmp_path, signum, capsys):
    """The signal as soon as the run's folder exists (its "running" metrics.json): before
    any sample is logged or within the first chunk."""
    proc, out = _start(tmp_path)
    _wait_for_metrics(proc, out, lambda m: True)
    err = _stop(proc, signum)
    assert proc.returncode == (130 if signum == signal.SIGINT else -signal.SIGKILL), err
    results, status, shown = _opens(out, capsys)
    assert len(results.logs["t"]) < 2 * FLUSH / LOG_PERIOD
    assert status.startswith("interrupted: interrupted by SIGINT" if signum == signal.SIGINT else "killed: ")
    assert main(["simulate", str(_scenario(tmp_path)), "--out", str(out), "--overwrite", "--no-replay",
                 "--no-plots", "--duration", "0.05"]) == 0
    results = load_results(out)
    assert run_status(results.metrics, results.logs) == "complete; logged up to t = 0.05 s of 0.05 s"
    assert not (out / "partial").exists()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_a_run_stopped_while_its_plots_are_written_keeps_its_simulation(tmp_path, signum, capsys):
    proc, out = _start(tmp_path, "--duration", "0.3", hold_plots=True)
    _wait_for_metrics(proc, out, lambda m: str(m.get("writing", "")).startswith("the plots"))
    err = _stop(proc, signum)
    results, status, shown = _opens(out, capsys)
    t = results.logs["t"]
    np.testing.assert_allclose(t, _sample_times(round(0.3 / LOG_PERIOD) + 1), rtol=0, atol=1e-9)
    assert results.summary is not None
    if signum == signal.SIGINT:
        assert proc.returncode == 130, err
        assert "while writing the plots" in err
        assert results.metrics["status"] == "interrupted" and results.metrics["simulation_status"] == "complete"
        assert status.startswith("interrupted: interrupted by SIGINT while writing the plots")
    else:
        assert results.metrics["status"] == "complete"
        assert status.startswith("killed while writing the plots") and "the simulation: complete" in status
    assert "writing the results (logs, manifest, metrics, summary) ..." in err  # the phase after 100 % says so
    assert (out / "task_errors.png").exists()  # show made the plots


def test_an_exception_in_the_simulation_is_the_recorded_cause(tmp_path, capsys):
    """k T = 2.5 makes the discrete CLIK unstable (checks: warn runs it anyway): the
    CLIK raises during the run; the logs up to then and the cause are kept, exit 1."""
    path = tmp_path / "s.yaml"
    path.write_text("name: unstable\nduration: 1.0\nreplay: false\nchecks: warn\nflush_period: 0.01\n"
                    "clik: {k_abs_position: 2500.0, k_abs_orientation: 2500.0, k_rel_position: 2500.0, "
                    "k_rel_orientation: 2500.0}\n")
    out = tmp_path / "out"
    assert main(["simulate", str(path), "--out", str(out), "--no-plots"]) == 1
    assert "simulation failed at t = " in capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "failed" and metrics["cause"] == metrics["failure"]
    assert "RuntimeError: CLIK" in metrics["cause"]
    t = np.load(out / "logs.npz")["t"]
    assert 0 < len(t) and t[-1] < 1.0
    assert not (out / "partial").exists()
    _, status, _ = _opens(out, capsys)
    assert status.startswith("failed: simulation failed at t = ")


def test_an_exception_after_the_simulation_leaves_every_sample_and_the_cause(tmp_path, monkeypatch):
    """If making the result fails (here: the metrics raise), the samples flushed
    during the run and at its end are all on disk, and metrics.json says why."""
    from dualarm_drake.app import simulation
    from dualarm_drake.app.run import run_scenario_to_dir
    from dualarm_drake.app.scenario import load_scenario

    def boom(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(simulation, "compute_metrics", boom)
    scenario = load_scenario("squeeze")
    scenario.replay, scenario.duration, scenario.flush_period = False, 0.3, 0.1
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="boom"):
        run_scenario_to_dir(scenario, out)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "failed" and metrics["cause"] == "RuntimeError: boom"
    t = read_logs(out)["t"]
    np.testing.assert_allclose(t, _sample_times(len(t)), rtol=0, atol=1e-9)
    assert t[-1] == pytest.approx(0.3)  # the end-of-run flush came before the metrics
    results = load_results(out)  # the flushed chunks, described by their manifest
    assert run_status(results.metrics, results.logs) == "failed: RuntimeError: boom; logged up to t = 0.3 s of 0.3 s"
    assert set(results.channels) == set(results.logs)
