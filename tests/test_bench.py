"""Smoke test of the benchmark entry point (quick mode: tiny horizons, few
repetitions).  Benchmarks are not tests: nothing here asserts a time; it
checks that every benchmark runs, that the report states the two headline
figures in the form that can be read back, and the parts of the report that
are computations rather than timings (peers solving the same problem, the
Pinocchio model matching Drake's Jacobians, the linear fit)."""

import importlib
import json
import math

import numpy as np
import pytest

from dualarm_drake.tools import bench


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "BENCHMARKS.md"
    lines = []
    assert bench.bench_main(out, quick=True, progress=lines.append) == 0
    return out, json.loads(out.with_suffix(".json").read_text()), lines


def test_report_states_both_headlines_on_their_own_lines(quick_run):
    out, results, lines = quick_run
    text = out.read_text()
    heads = bench.read_headlines(text)
    assert set(heads) == {"closed loop / bare plant", "CLIK / DoDifferentialInverseKinematics"}
    for key, value in heads.items():
        assert math.isfinite(value) and value > 0
        assert f"{key}: {value:.2f}" in text.splitlines()
    # the same figures as the raw results, and as printed
    np.testing.assert_allclose(heads["closed loop / bare plant"], results["closed_loop"]["ratio"]["median"], atol=5e-3)
    assert any(line.startswith("CLIK / DoDifferentialInverseKinematics: ") for line in lines)
    for section in ("## 1. Closed loop vs bare plant", "## 2. CLIK step vs peers", "## 3. Scaling", "## Machine"):
        assert section in text


def test_headline_ratio_is_loop_over_bare_of_the_same_repetitions(quick_run):
    _, results, _ = quick_run
    cl = results["closed_loop"]
    assert cl["ratio"]["n"] == cl["loop_wall_s"]["n"] == cl["bare_wall_s"]["n"] >= 2
    assert cl["ratio"]["min"] <= cl["ratio"]["median"] <= cl["ratio"]["max"]
    assert cl["ticks"] == round(cl["duration_s"] / 0.001)


def test_peers_solve_the_same_task(quick_run):
    """DoDifferentialInverseKinematics (an equality-constrained QP whose
    solution is J# V + (I - J# J) K (q_nom - q) when feasible) and the numpy
    floor return our qdot; the DifferentialInverseKinematicsSystem agrees to
    its QP solver's tolerance."""
    _, results, _ = quick_run
    agree = results["clik"]["agreement_rel"]
    assert agree["floor: 2 Jacobians + damped 12x14 solve"] < 1e-10
    assert agree["DoDifferentialInverseKinematics (J, V from the plant)"] < 1e-8
    key = "DifferentialInverseKinematicsSystem, 2 goal frames"
    if key in agree:
        assert agree[key] < 1e-3


def test_pinocchio_is_optional_and_matches_drake_when_present(quick_run):
    _, results, _ = quick_run
    notes = results["clik"]["notes"]
    if importlib.util.find_spec("pinocchio") is None:
        assert "not installed" in notes["Pinocchio"]
    else:
        max_diff = float(notes["Pinocchio"].rsplit(":", 1)[1])
        assert max_diff < 1e-12


def test_memory_child_and_scaling_sections_ran(quick_run):
    _, results, _ = quick_run
    (run,) = results["memory"]["runs"]
    assert "error" not in run, run
    assert run["samples"] == round(run["duration_s"] / run["log_period_s"]) + 1
    h = results["horizon"]
    assert len(h["durations_s"]) == len(h["wall_s"]) >= 2
    assert all("failure" not in row for row in results["time_step"]["rows"])


def test_read_headlines_parses_the_documented_form():
    text = "x\nclosed loop / bare plant: 1.32\nCLIK / DoDifferentialInverseKinematics: 0.21\n"
    assert bench.read_headlines(text) == {
        "closed loop / bare plant": 1.32, "CLIK / DoDifferentialInverseKinematics": 0.21}


def test_summary_is_median_and_extremes():
    s = bench.summary([3.0, 1.0, 2.0, 10.0])
    assert (s["median"], s["min"], s["max"], s["n"]) == (2.5, 1.0, 10.0, 4)


def test_benchmarks_run_module_is_importable():
    module = importlib.import_module("benchmarks.run")
    assert module.bench_main is bench.bench_main
