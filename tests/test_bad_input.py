"""Bad input: every bad input listed here ends in exit code 2, a
one-line message on stderr naming the field or argument at fault, and nothing
written (no output folder, no results/, not even an empty one).  Also the
rules for an --out that holds a run, the guards on simulated time, ticks and
log samples, and the analytic pre-run checks (error, or warning with the bound).
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from dualarm_drake.app.cli import main
from dualarm_drake.app.scenario import ScenarioError, analytic_checks, load_scenario

SHORT = "name: t\nduration: 0.2\nreplay: false\n"


def _pose(text):
    return SHORT + "station:\n  object:\n    X_WO: " + text + "\n"


# (id, files to create {name: text or bytes}, argv (the folder's paths relative), words the message must hold)
CASES = [
    # "16 inputs end in a Python traceback"
    ("empty-file", {"s.yaml": ""}, ["simulate", "s.yaml"], ["s.yaml", "empty"]),
    ("comments-only-file", {"s.yaml": "# nothing\n"}, ["simulate", "s.yaml"], ["empty"]),
    ("X_WO-a-number", {"s.yaml": _pose("5")}, ["simulate", "s.yaml"], ["station.object.X_WO:", "5"]),
    ("X_WO-2-entry-translation", {"s.yaml": _pose("{translation: [0.0, 0.0]}")}, ["simulate", "s.yaml"],
     ["station.object.X_WO.translation:", "3 numbers"]),
    ("X_WO-nan-rotation", {"s.yaml": _pose("{translation: [0, 0, 0.85], rotation: !Rpy {deg: [0, .nan, 0]}}")},
     ["simulate", "s.yaml"], ["station.object.X_WO.rotation.deg[1]:", "finite"]),
    ("X_WO-nan-angle-axis", {"s.yaml": _pose("{rotation: !AngleAxis {angle_deg: .nan, axis: [0, 0, 1]}}")},
     ["simulate", "s.yaml"], ["station.object.X_WO.rotation.angle_deg:", "finite"]),
    ("duration-1e308", {"s.yaml": "name: t\nduration: 1e308\n"}, ["simulate", "s.yaml"],
     ["duration:", "limits.max_duration", "--max-duration"]),
    ("unsampled-output-ports", {"s.yaml": SHORT + "station: {plant_config: {use_sampled_output_ports: false}}\n"},
     ["simulate", "s.yaml"], ["station.plant_config.use_sampled_output_ports:", "algebraic loop"]),
    ("continuous-plant", {"s.yaml": SHORT + "station: {plant_config: {time_step: 0.0}}\n"},
     ["simulate", "s.yaml"], ["station.plant_config.time_step:", "positive"]),
    ("non-sap-plant", {"s.yaml": SHORT + "station: {plant_config: {discrete_contact_approximation: tamsi}}\n"},
     ["simulate", "s.yaml"], ["station.plant_config.discrete_contact_approximation:", "weld constraint", "tamsi"]),
    ("plant-config-unknown-key", {"s.yaml": SHORT + "station:\n  plant_config:\n    time_stpe: 0.001\n"},
     ["simulate", "s.yaml"], ["station.plant_config: unknown key(s) ['time_stpe']", "line 6",
                              "did you mean 'time_step'?"]),
    ("plant-stiction-zero", {"s.yaml": SHORT + "station: {plant_config: {stiction_tolerance: 0.0}}\n"},
     ["simulate", "s.yaml"], ["station.plant_config.stiction_tolerance:", "positive"]),  # Drake would abort
    ("plant-contact-model-unknown", {"s.yaml": SHORT + "station: {plant_config: {contact_model: pd}}\n"},
     ["simulate", "s.yaml"], ["station.plant_config:", "contact_model", "'pd'"]),
    ("simulator-bad-integrator", {"s.yaml": SHORT + "simulator_config: {integration_scheme: magic}\n"},
     ["simulate", "s.yaml"], ["simulator_config.integration_scheme:", "magic"]),
    ("simulator-negative-rate", {"s.yaml": SHORT + "simulator_config: {target_realtime_rate: -1.0}\n"},
     ["simulate", "s.yaml"], ["simulator_config.target_realtime_rate:", "non-negative"]),
    ("force-loop-flat-key", {"s.yaml": SHORT + "controller: {k_f: 0.5}\n"}, ["simulate", "s.yaml"],
     ["controller: unknown key(s) ['k_f']", "line 4"]),
    ("force-loop-bool", {"s.yaml": SHORT + "controller: {force_loop: true}\n"}, ["simulate", "s.yaml"],
     ["controller.force_loop:", "expected a mapping of ForceLoopConfig fields"]),
    ("nesting-20000-flow", {"s.yaml": "name: " + "[" * 20000 + "]" * 20000 + "\n"}, ["simulate", "s.yaml"],
     ["nested deeper than 64"]),
    ("nesting-3000-block", {"s.yaml": "".join(" " * i + f"k{i}:\n" for i in range(3000))},
     ["simulate", "s.yaml"], ["nested deeper than 64"]),
    ("out-is-a-file", {"f": "x"}, ["simulate", "transport", "--out", "f"], ["--out", "not a folder"]),
    ("out-under-a-file", {"f": "x"}, ["simulate", "transport", "--out", "f/run"], ["--out", "under 'f'"]),
    ("out-is-dev-null", {}, ["simulate", "transport", "--out", "/dev/null"], ["--out", "/dev/null"]),
    ("out-unwritable-proc", {}, ["simulate", "transport", "--out", "/proc/dualarm_run"], ["--out", "cannot write"]),
    ("hold-duration-0", {}, ["hold", "--duration", "0", "--out", "h"], ["--duration", "positive"]),
    ("hold-config-malformed-yaml", {"c.yaml": "object: {mass: [4.0\n"}, ["hold", "--config", "c.yaml"],
     ["--config", "not valid YAML"]),
    ("hold-config-bad-indent", {"c.yaml": "object:\n  mass: 4\n size: [1, 1]\n"}, ["hold", "--config", "c.yaml"],
     ["--config", "not valid YAML"]),
    # "Other bad input is handled poorly"
    ("X_WO-nan-translation", {"s.yaml": _pose("{translation: [0.0, .nan, 0.85]}")}, ["simulate", "s.yaml"],
     ["station.object.X_WO.translation[1]:", "finite"]),
    ("duration-1e9", {"s.yaml": "name: t\nduration: 1e9\n"}, ["simulate", "s.yaml"], ["duration:", "600"]),
    ("log-period-1e-7", {"s.yaml": "name: t\nduration: 5.0\nlog_period: 1e-7\n"}, ["simulate", "s.yaml"],
     ["log_period", "limits.max_log_samples"]),
    ("time-step-1e-7", {"s.yaml": "name: t\nduration: 5.0\nstation: {plant_config: {time_step: 1e-7}}\n"},
     ["simulate", "s.yaml"], ["station.plant_config.time_step", "limits.max_ticks"]),
    ("name-escapes-results", {"s.yaml": "name: ../../x\nduration: 0.2\n"}, ["simulate", "s.yaml"],
     ["name:", "../../x"]),
    ("name-absolute", {"s.yaml": "name: /tmp/x\nduration: 0.2\n"}, ["simulate", "s.yaml"], ["name:", "/tmp/x"]),
    ("out-holds-a-run", {"run/metrics.json": "{}"}, ["simulate", "transport", "--out", "run"],
     ["--out", "already holds a run", "--overwrite"]),
    # Item 3's further rules
    ("duplicate-key", {"s.yaml": SHORT + "duration: 0.3\n"}, ["simulate", "s.yaml"],
     ["line 4", "duplicate key 'duration'"]),
    ("duplicate-nested-key", {"s.yaml": SHORT + "controller:\n  kp: [1]\n  kp: [2]\n"}, ["simulate", "s.yaml"],
     ["duplicate key 'kp'"]),
    ("negative-k_f", {"s.yaml": SHORT + "controller: {force_loop: {k_f: -0.5}}\n"}, ["simulate", "s.yaml"],
     ["controller.force_loop.k_f", "non-negative"]),
    ("negative-object_mass_factor", {"s.yaml": SHORT + "controller: {object_mass_factor: -1.0}\n"},
     ["simulate", "s.yaml"], ["controller.object_mass_factor", "non-negative"]),
    ("negative-arm_gravity_factor", {"s.yaml": SHORT + "controller: {arm_gravity_factor: -0.1}\n"},
     ["simulate", "s.yaml"], ["controller.arm_gravity_factor", "non-negative"]),
    ("inf-in-kp", {"s.yaml": SHORT + "controller: {kp: [.inf, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]}\n"},
     ["simulate", "s.yaml"], ["controller.kp[0]:", "finite"]),
    ("nan-mass", {"s.yaml": SHORT + "station: {object: {mass: .nan}}\n"}, ["simulate", "s.yaml"],
     ["station.object.mass:", "finite"]),
    ("-inf-waypoint", {"s.yaml": SHORT + "waypoints:\n- {duration: 0.1, p_Wa: [0, -.inf, 0.9]}\n"},
     ["simulate", "s.yaml"], ["waypoints[0].p_Wa[1]:", "finite"]),
    ("huge-integer", {"s.yaml": "name: t\nduration: 1" + "0" * 400 + "\n"}, ["simulate", "s.yaml"],
     ["duration:", "out of range"]),
    ("kp-13-entries", {"s.yaml": SHORT + "controller: {kp: [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]}\n"},
     ["simulate", "s.yaml"], ["controller.kp", "14 entries"]),
    ("time-step-0", {"s.yaml": SHORT + "station: {plant_config: {time_step: 0.0}}\n"}, ["simulate", "s.yaml"],
     ["station.plant_config.time_step:", "positive"]),
    ("not-utf8", {"s.yaml": bytes(range(256))}, ["simulate", "s.yaml"], ["not UTF-8"]),
    ("top-level-list", {"s.yaml": "- 1\n- 2\n"}, ["simulate", "s.yaml"], ["top level: expected a mapping"]),
    ("scalar-tag", {"s.yaml": SHORT + "station: !Rpy 5\n"}, ["simulate", "s.yaml"], ["tag !Rpy"]),
    ("checks-unknown", {"s.yaml": SHORT + "checks: maybe\n"}, ["simulate", "s.yaml"], ["checks", "maybe"]),
    ("limits-wrong-type", {"s.yaml": SHORT + "limits: {max_ticks: lots}\n"}, ["simulate", "s.yaml"],
     ["limits.max_ticks:", "integer"]),
    ("force-loop-above-bound", {"s.yaml": SHORT + "controller: {force_loop: {k_f: 1.5}}\n"},
     ["simulate", "s.yaml"], ["controller.force_loop.k_f = 1.5", "K_F < (1 + a)/(1 - a) = 1", "checks: warn"]),
    ("clik-above-bound", {"s.yaml": SHORT + "clik: {k_rel_orientation: 2000.0}\n"}, ["simulate", "s.yaml"],
     ["clik.k_rel_orientation * station.plant_config.time_step = 2", "k T < 2"]),
    ("station-pose-unreachable", {"s.yaml": _pose("{translation: [5.0, 5.0, 5.0]}")}, ["simulate", "s.yaml"],
     ["station.object:", "X_WO", "cannot reach"]),
    ("waypoint-unreachable", {"s.yaml": SHORT + "waypoints:\n- {name: up, duration: 0.1, p_Wa: [0, 0, 2.2]}\n"},
     ["simulate", "s.yaml"], ["waypoints[0] 'up' is unreachable"]),
    ("cli-duration-nan", {}, ["simulate", "transport", "--duration", "nan"], ["--duration", "'nan'"]),
    ("cli-duration-above-limit", {}, ["simulate", "transport", "--duration", "1e6", "--out", "o"],
     ["duration:", "--max-duration"]),
    ("cli-max-ticks-not-integer", {}, ["simulate", "transport", "--max-ticks", "2.5"], ["--max-ticks"]),
    ("cli-unknown-flag", {}, ["simulate", "transport", "--frobnicate"], ["--frobnicate"]),
    ("missing-scenario", {}, ["simulate", "no_such_scenario"], ["no_such_scenario", "transport"]),
    ("hold-duration-nan", {}, ["hold", "--duration", "nan"], ["--duration", "'nan'"]),
    ("hold-duration-above-limit", {}, ["hold", "--duration", "1e4"], ["--duration", "--max-duration"]),
    ("hold-config-missing", {}, ["hold", "--config", "nope.yaml"], ["--config", "nope.yaml"]),
    ("hold-config-nan-mass", {"c.yaml": "object: {mass: .nan}\n"}, ["hold", "--config", "c.yaml"],
     ["--config", "object.mass:", "finite"]),
    ("hold-config-unknown-key", {"c.yaml": "objekt: {}\n"}, ["hold", "--config", "c.yaml"],
     ["--config", "unknown key(s) ['objekt']"]),
    ("hold-out-is-a-file", {"f": "x"}, ["hold", "--out", "f"], ["--out", "not a folder"]),
    # The fuzz's traceback and its class: every derived quantity (the inertia, the weight,
    # the run's ticks, samples and checks, the waypoints' total time) finite and in range before Drake.
    ("object-size-1.6e299", {"s.yaml": SHORT + "station: {object: {size: [1.6e299, 0.2, 0.2]}}\n"},
     ["simulate", "s.yaml"], ["station.object.size", "moments of inertia overflow"]),
    ("object-size-tiny", {"s.yaml": SHORT + "station: {object: {size: [1e-300, 1e-300, 1e-300]}}\n"},
     ["simulate", "s.yaml"], ["station.object.size", "underflow to zero"]),
    ("object-mass-huge", {"s.yaml": SHORT + "station: {object: {mass: 1e308}}\n"}, ["simulate", "s.yaml"],
     ["station.object.mass", "weight", "overflows"]),
    ("object-mass-tiny", {"s.yaml": SHORT + "station: {object: {mass: 5e-324}}\n"}, ["simulate", "s.yaml"],
     ["station.object.mass", "underflow to zero"]),
    ("object-inertia-huge", {"s.yaml": SHORT + "station: {object: {I_OcmOcm_O: [1e308, 1e308, 1e308, 0, 0, 0]}}\n"},
     ["simulate", "s.yaml"], ["station.object.I_OcmOcm_O", "overflow"]),
    ("object-com-shift-huge", {"s.yaml": SHORT + "station: {object: {mass: 1e300, I_OcmOcm_O: [1, 1, 1, 0, 0, 0], "
                                                 "p_OoOcm_O: [1e200, 0, 0]}}\n"},
     ["simulate", "s.yaml"], ["station.object.p_OoOcm_O", "overflows"]),
    ("hold-config-object-size-huge", {"c.yaml": "object: {size: [1e300, 1e300, 1e300]}\n"},
     ["hold", "--config", "c.yaml"], ["--config", "object.size", "overflow"]),
    ("time-step-5e-324", {"s.yaml": SHORT + "station: {plant_config: {time_step: 5e-324}}\n"}, ["simulate", "s.yaml"],
     ["station.plant_config.time_step = inf plant ticks", "limits.max_ticks"]),
    ("log-period-5e-324", {"s.yaml": SHORT + "log_period: 5e-324\n"}, ["simulate", "s.yaml"],
     ["log_period = inf log samples", "limits.max_log_samples"]),
    ("check-period-5e-324", {"s.yaml": SHORT + "monitors: {check_period: 5e-324}\n"}, ["simulate", "s.yaml"],
     ["monitors.check_period = inf monitor checks", "limits.max_ticks"]),
    ("waypoint-durations-overflow", {"s.yaml": SHORT + "waypoints:\n- {duration: 1.7e308}\n- {duration: 1.7e308}\n"},
     ["simulate", "s.yaml"], ["waypoints:", "add up to inf s"]),
    ("object-weight-estimate-overflows", {"s.yaml": SHORT + "controller: {object_mass_factor: 1e300}\n"
                                                            "station: {object: {mass: 1e10}}\n"},
     ["simulate", "s.yaml"], ["controller.object_mass_factor", "overflows"]),
]


def _tree(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.stat().st_mtime_ns if p.is_file() else None) for p in root.rglob("*")}


@pytest.mark.parametrize("files,argv,words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_exits_2_with_one_line_naming_the_field_and_writes_nothing(tmp_path, monkeypatch, capsys,
                                                                            files, argv, words):
    monkeypatch.chdir(tmp_path)  # a default results/<name> would appear here
    for name, content in files.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content) if isinstance(content, bytes) else path.write_text(content)
    before = _tree(tmp_path)
    code = main(list(argv))
    captured = capsys.readouterr()
    assert code == 2, captured.err
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("dualarm: error: "), captured.err
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert captured.out in ("", "scenario 't'\n")  # at most the banner of a scenario whose build failed
    assert _tree(tmp_path) == before  # nothing written, nothing touched
    assert not Path("/proc/dualarm_run").exists()


def test_unwritable_out_folder_is_refused(tmp_path, capsys):
    """A folder without write permission (skipped as root, whom permissions do not stop)."""
    if os.geteuid() == 0:
        pytest.skip("root writes anywhere; /proc stands for an unwritable folder in the table above")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert main(["simulate", "transport", "--out", str(locked / "run")]) == 2
        assert "cannot write" in capsys.readouterr().err
        assert list(locked.iterdir()) == []
    finally:
        locked.chmod(0o700)


# ---------------------------------------------------------------------------------------------
# --out that already holds a run


def test_overwrite_replaces_an_earlier_run_whole(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text('{"old": true}')
    (out / "task_errors.png").write_bytes(b"old plot")
    (out / "sub").mkdir()
    (out / "sub" / "stale.txt").write_text("stale")
    argv = ["simulate", "squeeze", "--out", str(out), "--duration", "0.03", "--no-replay", "--no-plots"]
    assert main(argv) == 2  # refused without --overwrite, untouched
    assert (out / "task_errors.png").read_bytes() == b"old plot"
    capsys.readouterr()
    assert main(argv + ["--overwrite"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert "sub" not in names and "partial" not in names
    assert {"metrics.json", "logs.npz", "diagram.dot"} <= set(names)
    assert "task_errors.png" not in names  # the old plot went with the old run (this one draws none)
    metrics = json.loads((out / "metrics.json").read_text())
    assert "old" not in metrics and metrics["status"] == "complete" and metrics["cause"] is None
    t = np.load(out / "logs.npz")["t"]
    assert t[-1] == pytest.approx(0.03)


def test_overwrite_never_empties_a_folder_that_holds_no_run(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    assert main(["simulate", "transport", "--out", str(out), "--overwrite"]) == 2
    assert "holds no dualarm run" in capsys.readouterr().err
    assert (out / "thesis.tex").read_text() == "precious"


def test_an_empty_out_folder_is_used(tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    assert main(["simulate", "squeeze", "--out", str(out), "--duration", "0.02", "--no-replay", "--no-plots"]) == 0
    assert (out / "metrics.json").is_file()


# ---------------------------------------------------------------------------------------------
# The guards on simulated time, ticks and log samples, and how a user raises them


def test_each_guard_trips_and_is_raised_by_its_flag(tmp_path, capsys):
    path = tmp_path / "long.yaml"
    path.write_text("name: long\nduration: 2000.0\n")
    out = str(tmp_path / "out")
    argv = ["simulate", str(path), "--check", "--out", out]
    # 2000 s > 600 s; then 2000 / 0.001 = 2e6 ticks > 1e6; then 2000 / 0.005 = 4e5 samples > 2.5e5.
    for extra, word in (([], "limits.max_duration = 600"), (["--max-duration", "2000"], "limits.max_ticks = 1000000"),
                        (["--max-duration", "2000", "--max-ticks", "2e6"], "limits.max_log_samples = 250000")):
        assert main(argv + extra) == 2
        assert word in capsys.readouterr().err
    assert main(argv + ["--max-duration", "2000", "--max-ticks", "2e6", "--max-log-samples", "4e5"]) == 0
    assert not Path(out).exists()


def test_limits_are_raised_in_the_scenario_file(tmp_path):
    path = tmp_path / "long.yaml"
    path.write_text("name: long\nduration: 700.0\nlimits: {max_duration: 700.0}\n")
    assert load_scenario(path).limits.max_duration == 700.0
    path.write_text("name: long\nduration: 701.0\nlimits: {max_duration: 700.0}\n")
    with pytest.raises(ScenarioError, match=r"duration: 701 s exceeds limits.max_duration = 700 s"):
        load_scenario(path)


def test_run_closed_loop_applies_the_guard_to_a_scenario_changed_after_the_build():
    from dualarm_drake.app.simulation import build_closed_loop, run_closed_loop

    scenario = load_scenario("squeeze")
    scenario.replay = False
    loop = build_closed_loop(scenario)
    scenario.duration = 1e9
    with pytest.raises(ScenarioError, match=r"duration: 1e\+09 s exceeds limits.max_duration"):
        run_closed_loop(loop)


# ---------------------------------------------------------------------------------------------
# The analytic pre-run checks: error by default, warning with `checks: warn`


@pytest.mark.parametrize("a,k_f,broken", [(0.0, 0.999, False), (0.0, 1.0, True), (0.8, 8.999, False),
                                          (0.8, 9.001, True), (0.5, 2.999, False), (0.5, 3.001, True)])
def test_force_loop_bound_is_one_plus_a_over_one_minus_a(tmp_path, a, k_f, broken):
    """K_F < (1 + a)/(1 - a) (docs/method.md section 5): 1 for a = 0, 3 for a = 0.5, 9 for a = 0.8."""
    path = tmp_path / "s.yaml"
    path.write_text(SHORT + f"checks: warn\ncontroller: {{force_loop: {{k_f: {k_f}, filter_a: {a}}}}}\n")
    found = analytic_checks(load_scenario(path))
    assert bool(found) == broken, found
    path.write_text(SHORT + "controller: {force_loop: null}\n")
    assert analytic_checks(load_scenario(path)) == []  # no force loop, no bound


def test_clik_bound_is_k_T_below_2(tmp_path):
    """The Euler step multiplies each error by 1 - k T (docs/method.md section 3): k T < 2."""
    path = tmp_path / "s.yaml"
    station = "station: {plant_config: {time_step: 0.002}}\n"
    path.write_text(SHORT + "checks: warn\n" + station + "clik: {k_abs_position: 999.0}\n")
    assert analytic_checks(load_scenario(path)) == []  # k T = 1.998
    path.write_text(SHORT + "checks: warn\n" + station + "clik: {k_abs_position: 1000.0}\n")
    (found,) = analytic_checks(load_scenario(path))
    assert "clik.k_abs_position * station.plant_config.time_step = 2 " in found and "1 - k T = -1" in found


def test_checks_warn_runs_and_records_the_warning(tmp_path, capsys):
    path = tmp_path / "s.yaml"
    path.write_text("name: t\nduration: 0.02\nreplay: false\ncontroller: {force_loop: {k_f: 1.5}}\n")
    out = tmp_path / "out"
    assert main(["simulate", str(path), "--out", str(out)]) == 2
    assert not out.exists()
    capsys.readouterr()
    assert main(["simulate", str(path), "--out", str(out), "--analytic-checks", "warn", "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "dualarm: warning: controller.force_loop.k_f = 1.5 breaks the force loop's stability bound" in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["warnings"] and "K_F < (1 + a)/(1 - a) = 1" in metrics["warnings"][0]


def test_shipped_scenarios_pass_the_checks():
    from dualarm_drake.app.scenario import shipped_scenarios

    for name in shipped_scenarios():
        assert analytic_checks(load_scenario(name)) == [], name


def test_check_mode_validates_without_writing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "transport", "--check"]) == 0
    assert "valid" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []
    assert main(["hold", "--check"]) == 0
    assert list(tmp_path.iterdir()) == []
