"""Scenario files: shipped ones load; bad input is reported by field or waypoint."""

import json

import numpy as np
import pytest

from dualarm_drake.app.scenario import ScenarioError, load_scenario, shipped_scenarios
from dualarm_drake.app.simulation import SimulationFailed, build_closed_loop, run_closed_loop

GOOD = """
name: test
duration: 0.2
replay: false
controller:
  mode: pd
waypoints:
- name: lift
  duration: 0.1
  p_Wa: [0.0, 0.0, 0.9]
"""


def _write(tmp_path, text):
    path = tmp_path / "scenario.yaml"
    path.write_text(text)
    return path


def test_shipped_scenarios_load():
    names = shipped_scenarios()
    for required in ("transport", "squeeze", "inconsistent_pd", "inconsistent_filtered", "object_mass_error",
                     "arm_gravity_error"):
        assert required in names
    for name in names:
        scenario = load_scenario(name)
        assert scenario.name == name


def test_good_scenario_loads(tmp_path):
    s = load_scenario(_write(tmp_path, GOOD))
    assert s.controller.mode == "pd"
    assert s.waypoints[0].name == "lift" and s.waypoints[0].p_Wa == [0.0, 0.0, 0.9]


@pytest.mark.parametrize(
    "text,match",
    [
        (GOOD.replace("duration: 0.2", "duraton: 0.2"), r"unknown key\(s\) \['duraton'\]"),
        (GOOD.replace("  mode: pd", "  mode: pd\n  kpp: 3"), r"controller: unknown key\(s\) \['kpp'\]"),
        (GOOD.replace("  p_Wa: [0.0, 0.0, 0.9]", "  p_Wa: [0.0, zero, 0.9]"),
         r"waypoints\[0\]\.p_Wa\[1\]: expected a number"),
        (GOOD.replace("duration: 0.2", "duration: fast"), r"^.*duration: expected a number"),
        (GOOD.replace("  duration: 0.1\n", ""), r"waypoints\[0\]\.duration: missing required field 'duration'"),
        (GOOD.replace("  duration: 0.1", "  duration: .nan"), r"waypoints\[0\]\.duration: must be finite"),
        (GOOD.replace("  duration: 0.1", "  duration: -0.1"), r"waypoint 0 \('lift'\).*duration"),
        (GOOD.replace("duration: 0.2", "duration: -1.0"), r"duration must be a positive"),
        (GOOD.replace("  p_Wa: [0.0, 0.0, 0.9]", "  p_Wa: [0.0, 0.9]"), r"waypoint 0 \('lift'\).*p_Wa"),
        (GOOD.replace("  mode: pd", "  mode: magic"), r"controller.mode must be one of"),
        (GOOD.replace("replay: false", "replay: 3"), r"replay: expected true or false"),
        (GOOD.replace("waypoints:", "waypoints: 5\nx:"), r"unknown key|expected a list"),
        ("name: [unclosed\n", r"not valid YAML"),
    ],
    ids=["unknown-top", "unknown-nested", "wrong-type-list-item", "wrong-type-top", "missing-field", "nan",
         "negative-waypoint-duration", "negative-duration", "wrong-length", "bad-option", "wrong-bool",
         "bad-structure", "bad-yaml"],
)
def test_bad_scenarios_name_the_field(tmp_path, text, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario(_write(tmp_path, text))


def test_missing_scenario_file_names_the_options(tmp_path):
    with pytest.raises(FileNotFoundError, match="transport"):
        load_scenario(tmp_path / "nope.yaml")


def test_unreachable_waypoint_is_named(tmp_path):
    text = GOOD.replace("  p_Wa: [0.0, 0.0, 0.9]", "  p_Wa: [0.0, 0.0, 2.2]")
    scenario = load_scenario(_write(tmp_path, text))
    with pytest.raises(ScenarioError, match=r"waypoints\[0\] 'lift' is unreachable: arm 'iiwa_\d'"):
        build_closed_loop(scenario)


def test_failed_simulation_keeps_logs_and_says_why(tmp_path):
    """A CLIK gain with k * period > 2 makes the discrete CLIK unstable: the run
    must stop with the CLIK's own error, and keep the logs up to then."""
    # k T = 2.5 breaks the CLIK's bound k T < 2, which the loader refuses unless `checks: warn`.
    text = GOOD.replace("duration: 0.2", "duration: 1.0") + "checks: warn\n" + (
        "clik:\n  k_abs_position: 2500.0\n  k_abs_orientation: 2500.0\n"
        "  k_rel_position: 2500.0\n  k_rel_orientation: 2500.0\n"
    )
    scenario = load_scenario(_write(tmp_path, text))
    loop = build_closed_loop(scenario)
    with pytest.raises(SimulationFailed, match=r"simulation failed at t = 0\.\d+ s: RuntimeError: CLIK") as info:
        run_closed_loop(loop)
    result = info.value.result
    t = result.logs["t"]
    assert 0 < len(t) and t[-1] < 1.0  # logs up to the failure
    assert np.all(np.isfinite(result.logs["x"]))
    assert "failure" in result.metrics
    json.dumps(result.metrics)  # the metrics stay writable


def test_readme_example_scenario_loads_and_builds(tmp_path):
    """The scenario shown in README.md stays valid."""
    import re
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    example = re.search(r"```yaml\n(.*?)```", readme, re.S).group(1)
    scenario = load_scenario(_write(tmp_path, example))
    scenario.replay = False
    loop = build_closed_loop(scenario)
    assert loop.station.config.object.p_OoOcm_O == [0.03, 0.0, 0.0]
    assert [wp.name for wp in scenario.waypoints] == ["lift", "squeeze"]


def test_periods_follow_the_station_time_step(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("name: s\nduration: 1.0\nstation: {time_step: 0.002}\n")
    scenario = load_scenario(path)
    assert scenario.clik.period == 0.002 and scenario.controller.period == 0.002


@pytest.mark.parametrize("section", ["clik", "controller"])
def test_a_period_that_contradicts_the_time_step_is_rejected(tmp_path, section):
    path = tmp_path / "s.yaml"
    path.write_text(f"name: s\nduration: 1.0\nstation: {{time_step: 0.001}}\n{section}: {{period: 0.002}}\n")
    with pytest.raises(ScenarioError, match=rf"{section}\.period \(0\.002 s\) differs from station\.time_step"):
        load_scenario(path)
