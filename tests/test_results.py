"""What a user sees of a run: the saved results (names, units, provenance), the
summary (each metric against an independent measurement of the same run, the
predicted steady state), the plots, the replay's annotations, `show`, `list`,
live viewing, and the command's small behaviours."""

import base64
import json
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
from independent_algebra import grasp_algebra, grasp_matrices
from pydrake.math import RotationMatrix

from dualarm_drake.app import cli
from dualarm_drake.app.results import load_results
from dualarm_drake.app.scenario import load_scenario, shipped_scenarios
from dualarm_drake.app.simulation import SimulationFailed, build_closed_loop, run_closed_loop

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def squeeze_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("squeeze")
    assert cli.main(["simulate", "squeeze", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def pd_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("pd")
    assert cli.main(["simulate", "inconsistent_pd", "--out", str(out), "--no-replay", "--no-plots"]) == 0
    return out


def _run(scenario):
    loop = build_closed_loop(scenario)
    try:
        return loop, run_closed_loop(loop)
    except SimulationFailed as e:
        return loop, e.result


@pytest.fixture(scope="module")
def short_transport():
    """The transport move in 1 s (errors large enough to measure), held 0.3 s."""
    scenario = load_scenario("transport")
    scenario.replay = False
    scenario.waypoints[0].duration = 1.0
    scenario.duration = 1.3
    return _run(scenario)


@pytest.fixture(scope="module")
def fast_move():
    """The transport move in 0.2 s: the commanded torque exceeds the effort limits."""
    scenario = load_scenario("transport")
    scenario.replay = False
    scenario.waypoints[0].duration = 0.2
    scenario.duration = 0.4
    return _run(scenario)


# ---------------------------------------------------------------------------
# The metrics against independent measurements


def test_orientation_and_position_metrics_against_the_object_pose(short_transport):
    loop, result = short_transport
    logs, m = result.logs, result.metrics
    plant = loop.station.plant
    context = plant.CreateDefaultContext()
    p_err, R_err = [], []
    for k in range(len(logs["t"])):
        plant.SetPositions(context, logs["x"][k, :plant.num_positions()])
        X = plant.EvalBodyPoseInWorld(context, loop.station.object_body)
        # In the default scene the absolute frame is the object frame.
        p_err.append(np.linalg.norm(X.translation() - logs["p_ad"][k]))
        R_ad = RotationMatrix(logs["R_ad"][k].reshape(3, 3))
        R_err.append((R_ad.inverse() @ X.rotation()).ToAngleAxis().angle())
    assert max(R_err) > 1e-4  # a measurable error: an arccos without its /2 reads 0 here
    assert m["absolute_orientation_error_max_rad"] == pytest.approx(max(R_err), rel=0.02)
    assert m["absolute_position_error_max_m"] == pytest.approx(max(p_err), rel=0.02)


def _independent_h_int(loop, logs):
    """V# h by the explicit block matrices of tests/independent_algebra (V# does not depend on p_o)."""
    plant = loop.station.plant
    context = plant.CreateDefaultContext()
    G1, G2 = loop.station.arms.grasp_frames
    out = []
    for x, h in zip(logs["x"], logs["h"]):
        plant.SetPositions(context, x[:plant.num_positions()])
        p1 = plant.CalcRelativeTransform(context, plant.world_frame(), G1).translation()
        p2 = plant.CalcRelativeTransform(context, plant.world_frame(), G2).translation()
        out.append(grasp_matrices(p1, p2, 0.5 * (p1 + p2))[3] @ h)
    return np.array(out)


def test_internal_force_metrics_against_the_measured_wrenches(squeeze_dir):
    r = load_results(squeeze_dir)
    scenario = r.scenario
    loop = build_closed_loop(scenario)
    logs = r.logs
    measured = logs["t"] >= logs["measured_from"][0]
    h_int = _independent_h_int(loop, {k: logs[k][measured] for k in ("x", "h")})
    f, mu = np.linalg.norm(h_int[:, :3], axis=1), np.linalg.norm(h_int[:, 3:], axis=1)
    assert f.max() == pytest.approx(20.0, rel=1e-3) and mu.max() == pytest.approx(0.5, rel=1e-3)
    assert r.metrics["internal_force_max_N"] == pytest.approx(f.max(), rel=1e-9)
    assert r.metrics["internal_moment_max_Nm"] == pytest.approx(mu.max(), rel=1e-9)
    rows = {row["name"]: row for row in r.summary["rows"]}
    assert rows["internal force |f_int|"]["final"] == pytest.approx(f[-1], rel=1e-9)
    assert rows["internal moment |mu_int|"]["peak"] == pytest.approx(mu.max(), rel=1e-9)


def test_saturation_count_against_the_effort_limits(fast_move):
    loop, result = fast_move
    logs = result.logs
    plant = loop.station.plant
    limits = np.array([plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()])
    over = np.any(np.abs(logs["tau_commanded"]) > limits, axis=1)
    assert over.sum() > 10
    assert result.metrics["saturated_samples"] == int(over.sum())
    assert np.all(np.abs(logs["tau"]) <= limits + 1e-9)


# ---------------------------------------------------------------------------
# The summary and its prediction


def test_summary_prints_the_predicted_pd_internal_force(pd_dir, capsys):
    r = load_results(pd_dir)
    p = r.summary["prediction"]
    assert p["equation"] == "(3.39)" and p["at_rest"]
    # (3.39) independently: V# (J^T)#_E Kp q~ at the final state (exact gravity: no g - g^ term).
    loop = build_closed_loop(r.scenario)
    A = grasp_algebra(loop.station.control_model, r.logs["x"][-1, :14], loop.station.X_OG1.inverse().translation())
    kp = np.asarray(r.scenario.controller.kp)
    predicted = A["Vd"] @ A["JtT_E"] @ (kp * (r.logs["q_d"][-1] - r.logs["x"][-1, :14]))
    np.testing.assert_allclose(p["predicted"], predicted, atol=1e-6)
    assert np.linalg.norm(predicted[:3]) == pytest.approx(8.30, abs=0.01)
    force = r.summary["verdicts"][0]
    assert force["judges"] == "internal force against its rest-state prediction (3.39)"
    assert force["ok"] and force["text"].startswith("AGREES") and r.summary["verdict"]["ok"]
    assert cli.main(["show", str(pd_dir), "--out", str(pd_dir / "replot")]) == 0
    out = capsys.readouterr().out
    assert "(3.39)" in out and "8.303" in out and "prediction (3.39): AGREES" in out
    rows = {row["name"]: row for row in r.summary["rows"]}
    assert rows["relative position error |p_rd^a - p_r^a|"]["final"] == pytest.approx(4.0, abs=0.01)  # mm
    assert rows["absolute position error |p_ad - p_a|"]["peak"] == pytest.approx(
        1e3 * r.metrics["absolute_position_error_max_m"], rel=1e-12)


def test_filtered_and_mass_error_predictions_are_zero():
    from dualarm_drake.app.summary import steady_state_prediction

    for name, equation in (("inconsistent_filtered", "(3.43)"), ("object_mass_error", "(3.53)")):
        scenario = load_scenario(name)
        scenario.replay = False
        loop = build_closed_loop(scenario)
        logs = {"t": np.array([0.0, 10.0]), "x": np.tile(np.r_[loop.station.q0, np.zeros(14)], (2, 1)),
                "h": np.zeros((2, 12)), "q_d": np.tile(loop.station.q0, (2, 1)), "h_int": np.zeros((2, 6))}
        p = steady_state_prediction(loop, logs)
        assert p["equation"] == equation
        assert np.all(np.asarray(p["predicted"]) == 0.0)


# ---------------------------------------------------------------------------
# The saved results


def test_results_carry_names_units_and_provenance(squeeze_dir):
    r = load_results(squeeze_dir)
    loop = build_closed_loop(r.scenario)
    plant = loop.station.plant
    x_cols = r.channels["x"]["columns"]
    assert len(x_cols) == r.logs["x"].shape[1] == plant.num_positions() + plant.num_velocities()
    joint = plant.GetJointByName("iiwa_joint_3", plant.GetModelInstanceByName("iiwa_2"))
    assert x_cols.index("q[iiwa_2:iiwa_joint_3]") == joint.position_start()
    assert x_cols.index("v[iiwa_2:iiwa_joint_3]") == plant.num_positions() + joint.velocity_start()
    np.testing.assert_array_equal(r.column("q[iiwa_2:iiwa_joint_3]"), r.logs["x"][:, joint.position_start()])
    assert r.channels["h_int"]["unit"] == "N, N m" and r.channels["t"]["unit"] == "s"
    assert r.channels["h_int"]["columns"][:3] == ["f_int_x", "f_int_y", "f_int_z"]
    assert r.channels["h"]["columns"][6] == "f_x[iiwa_2:grasp]"
    for name, spec in r.channels.items():
        assert spec["unit"] != "?", name
        width = 1 if r.logs[name].ndim == 1 else r.logs[name].shape[1]
        assert len(spec["columns"]) == width, name
    arms = r.layout["arms"]
    assert [a["name"] for a in arms] == ["iiwa_1", "iiwa_2"]
    assert sum(len(a["tau"]) for a in arms) == r.logs["tau"].shape[1]
    effort = [plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()]
    assert r.layout["limits"]["effort_N_m"] == effort
    assert r.scenario.controller.force_loop.k_f == 0.5 and r.scenario.controller.force_loop
    assert r.run["drake_version"] == metadata.version("drake")
    assert r.run["command"] == ["dualarm", "simulate", "squeeze", "--out", str(squeeze_dir)]
    assert r.run["package_version"] == metadata.version("dualarm-drake")


def test_load_results_names_a_folder_that_is_not_one(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a dualarm results folder"):
        load_results(tmp_path)


def test_plots_at_print_resolution_and_svg_on_request(squeeze_dir, tmp_path):
    for name in ("task_errors", "joint_torques", "joints", "wrenches", "lyapunov"):
        data = (squeeze_dir / f"{name}.png").read_bytes()
        width = int.from_bytes(data[16:20], "big")
        assert width >= 1500, (name, width)  # >= 150 dpi at the figures' 10-12 in width
    assert cli.main(["show", str(squeeze_dir), "--out", str(tmp_path), "--format", "svg"]) == 0
    svg = (tmp_path / "wrenches.svg").read_text()
    assert "<svg" in svg[:500]


# ---------------------------------------------------------------------------
# The replay


def _commands(html):
    return [base64.b64decode(b) for b in re.findall(r'base64,([A-Za-z0-9+/=]+)"\)', html)]


def test_replay_holds_the_annotations(squeeze_dir):
    html = (squeeze_dir / "replay.html").read_text()
    blobs = _commands(html)
    objects = b"".join(b for b in blobs if b"set_object" in b[:40])
    for path in ("f1/shaft", "f1/head", "f2/shaft", "mu1/shaft", "mu2/head", "f_int1/shaft", "f_int2/head",
                 "G1/x", "G2/z", "O/y", "reference_ghost", "object_path", "waypoints/0"):
        assert f"/annotations/{path}".encode() in objects, path
    animation = b"".join(b for b in blobs if b"set_animation" in b[:40])
    for path in ("f_int1", "f1/shaft", "reference_ghost", "O"):
        assert f"/annotations/{path}".encode() in animation, path
    assert any(b"set_target" in b for b in blobs)  # the camera is framed
    assert re.findall(r"<(?:script|link|img)[^>]+(?:src|href)=[\"']https?://", html, flags=re.I) == []


# ---------------------------------------------------------------------------
# The command


def test_list_prints_every_shipped_scenario(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for name in shipped_scenarios():
        assert re.search(rf"^{name}\s+{re.escape(load_scenario(name).description)}$", out, re.M), name


def test_every_option_has_help_and_defaults_are_shown():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        for action in p._actions:
            assert action.help, f"{name} {action.option_strings or action.dest}"
    def text(name):
        return " ".join(sub.choices[name].format_help().split())

    assert "(default: 2.0)" in text("hold")
    assert "(default 1 = real time)" in text("simulate")


def test_python_dash_m_runs_the_command():
    done = subprocess.run([sys.executable, "-m", "dualarm_drake", "--help"], capture_output=True, text=True,
                          cwd=REPO, env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "show" in done.stdout and "list" in done.stdout


def test_analyze_prints_its_errors_to_stderr(monkeypatch, capsys):
    from dualarm_drake.app import analyze

    def fail(*args, **kwargs):
        raise RuntimeError("scenario 'x': simulation failed")

    monkeypatch.setattr(analyze, "analyze_scenario", fail)
    assert analyze.analyze_main("transport") == 1
    captured = capsys.readouterr()
    assert "simulation failed" in captured.err and "simulation failed" not in captured.out


def test_first_run_compilation_is_announced(tmp_path, capsys):
    cli._announce_compilation(package=tmp_path)
    assert "compiling the control laws (first run" in capsys.readouterr().err
    (tmp_path / "__pycache__").mkdir()
    (tmp_path / "__pycache__" / "law.f-1.py311.nbi").write_bytes(b"")
    cli._announce_compilation(package=tmp_path)
    assert capsys.readouterr().err == ""


def test_a_broken_graphviz_costs_the_svg_only(tmp_path, monkeypatch):
    import dualarm_drake.app.export as export

    fake = tmp_path / "dot"
    fake.write_text("#!/bin/sh\necho 'dot: broken' >&2\nexit 3\n")
    fake.chmod(0o755)
    monkeypatch.setattr(export.shutil, "which", lambda name: str(fake))
    scenario = load_scenario("squeeze")
    loop = build_closed_loop(scenario)
    with pytest.warns(UserWarning, match="broken"):
        files = export.write_block_diagram(loop.diagram, tmp_path / "diagram")
    assert files == [tmp_path / "diagram.dot"] and (tmp_path / "diagram.dot").read_text().startswith("digraph")


def test_live_run_keeps_the_given_rate_and_ends_on_ctrl_c(monkeypatch, capsys):
    from pydrake.geometry import Meshcat

    from dualarm_drake.app import show

    scenario = load_scenario("squeeze")
    scenario.replay = False
    scenario.duration = 0.1
    meshcat = Meshcat()
    loop = build_closed_loop(scenario, meshcat=meshcat)
    # At a tenth of real time 0.1 s take 1 s of wall time (unpaced: about 0.1-0.4 s on 2 busy cores).
    result = show.run_live(loop, rate=0.1)
    assert result.failure is None and result.wall_time >= 0.95
    assert result.metrics["real_time_factor"] <= 0.1 * 1.1
    with pytest.raises(ValueError, match="--rate"):
        show.run_live(loop, rate=0.0)

    def interrupt(seconds):
        raise KeyboardInterrupt

    monkeypatch.setattr(show.time, "sleep", interrupt)
    show.wait_for_ctrl_c(meshcat)
    assert "Ctrl-C" in capsys.readouterr().err


def test_saved_metrics_json_is_what_the_run_returned(squeeze_dir):
    metrics = json.loads((squeeze_dir / "metrics.json").read_text())
    assert metrics["saturated_samples"] == 0 and metrics["internal_force_final"][0] == pytest.approx(20.0, rel=1e-6)
    # The real-time factor is the simulation's (simulated time / its wall time), apart from the whole command's.
    sim, total = metrics["simulation_wall_time_s"], metrics["total_wall_time_s"]
    assert 0 < sim < total and "writing" not in metrics and metrics["status"] == "complete"
    assert metrics["real_time_factor"] == pytest.approx(metrics["duration_s"] / sim, rel=0.05)
    assert load_results(squeeze_dir).summary["simulation_wall_time_s"] == pytest.approx(sim)


def test_noise_gets_a_floor_not_a_magnified_axis():
    import matplotlib.pyplot as plt

    from dualarm_drake.app.figures import linear_floor, log_floor

    fig, (a, b, c) = plt.subplots(3)
    noise = 3e-6 * np.sin(np.arange(50.0))
    a.plot(noise)
    linear_floor(a, noise, 1e-3, "N")
    assert a.get_ylim() == (-1e-3, 1e-3) and "below 1e-03 N" in " ".join(a.get_legend_handles_labels()[1])
    signal = 2.0 * np.sin(np.arange(50.0))
    b.plot(signal)
    linear_floor(b, signal, 1e-3, "N")
    assert b.get_ylim()[1] > 1.9 and not any("below" in label for label in b.get_legend_handles_labels()[1])
    log_floor(c, np.arange(50.0), [("e", np.r_[1e-15, np.full(49, 1e-3)], {})], 1e-9, "m")
    assert c.get_ylim()[0] == pytest.approx(0.5e-9) and "below 1e-09 m" in " ".join(c.get_legend_handles_labels()[1])
    plt.close(fig)
