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
        (GOOD.replace("  mode: pd", "  mode: magic"), r"controller.mode: must be one of"),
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


def test_the_plant_config_is_drakes_and_sets_the_one_time_step(tmp_path):
    """station.plant_config is Drake's MultibodyPlantConfig, merged over the station's default
    (a SAP plant at 1 ms); the built plant, the CLIK and the controller step at its time_step."""
    from pydrake.multibody.plant import MultibodyPlantConfig

    path = _write(tmp_path, GOOD + "station:\n  plant_config:\n    time_step: 0.002\n")
    scenario = load_scenario(path)
    plant_config = scenario.station.plant_config
    assert isinstance(plant_config, MultibodyPlantConfig)
    assert (plant_config.time_step, plant_config.discrete_contact_approximation) == (0.002, "sap")
    assert plant_config.use_sampled_output_ports is True
    loop = build_closed_loop(scenario)
    assert loop.station.plant.time_step() == 0.002
    assert loop.dual_arm_loop.controller.time_step == 0.002
    clik = loop.systems["clik"]  # inside the controller diagram
    assert clik.GetUniquePeriodicDiscreteUpdateAttribute().period_sec() == 0.002


@pytest.mark.parametrize("section", ["clik", "controller"])
def test_a_period_is_no_field_any_more(tmp_path, section):
    """The control period is the plant's time step: a `period` key is an unknown key, with its line."""
    path = _write(tmp_path, GOOD.replace("replay: false", f"replay: false\n{section}:\n  period: 0.002", 1)
                  if section == "clik" else GOOD.replace("  mode: pd", "  mode: pd\n  period: 0.002"))
    line = 1 + path.read_text().splitlines().index("  period: 0.002")
    with pytest.raises(ScenarioError, match=rf"{section}: unknown key\(s\) \['period'\] \('period': line {line}\)"):
        load_scenario(path)


@pytest.mark.parametrize("typo,where,meant", [
    ("duraton: 0.2", "top level", "duration"),
    ("  kpp: [1.0]", "controller", "kp"),
    ("  force_lop: {k_f: 0.5}", "controller", "force_loop"),
    ("  inertia_feed_forward: true", "controller", "inertia_feedforward"),
])
def test_unknown_keys_get_a_line_and_a_did_you_mean(tmp_path, typo, where, meant):
    """The line is the key's own line in the file (counted here from the text), the suggestion
    the dataclass field nearest in spelling."""
    text = GOOD.replace("duration: 0.2", typo) if where == "top level" else GOOD.replace("  mode: pd",
                                                                                          "  mode: pd\n" + typo)
    line = 1 + text.splitlines().index(typo)
    key = typo.strip().split(":")[0]
    with pytest.raises(ScenarioError) as e:
        load_scenario(_write(tmp_path, text))
    assert f"{where}: unknown key(s) ['{key}'] ('{key}': line {line}, did you mean '{meant}'?)" in str(e.value)


def test_an_unknown_key_far_from_every_field_gets_its_line_only(tmp_path):
    text = GOOD.replace("  mode: pd", "  mode: pd\n  zzzzzz: 1")
    with pytest.raises(ScenarioError, match=r"controller: unknown key\(s\) \['zzzzzz'\] \('zzzzzz': line 7\); "
                                            r"known keys"):
        load_scenario(_write(tmp_path, text))


def test_the_simulator_config_is_applied_to_the_run(tmp_path, monkeypatch):
    """simulator_config is Drake's SimulatorConfig, applied to the run's Simulator (read back with
    Drake's ExtractSimulatorConfig)."""
    from pydrake.systems.analysis import ExtractSimulatorConfig, Simulator

    import dualarm_drake.app.simulation as simulation

    made = []

    def recording_simulator(*args):
        made.append(Simulator(*args))
        return made[-1]

    monkeypatch.setattr(simulation, "Simulator", recording_simulator)
    scenario = load_scenario(_write(tmp_path, GOOD.replace("duration: 0.2", "duration: 0.01")
                                    + "simulator_config:\n  target_realtime_rate: 50.0\n"
                                    "  publish_every_time_step: true\n"))
    run_closed_loop(build_closed_loop(scenario))
    config = ExtractSimulatorConfig(made[-1])
    assert (config.target_realtime_rate, config.publish_every_time_step) == (50.0, True)


def test_a_q_seed_takes_the_length_of_the_scene_arms(tmp_path):
    """No side table of lengths: a 6-angle q_seed for the UR3e pair passes the scenario check (its length
    is checked against the scene's arms when the station is built), where a fixed length of 7 refused it."""
    from dualarm_drake.app.scenario import validate_scenario

    scenario = load_scenario("transport_ur3e", validate=False)
    scenario.station.q_seeds, scenario.station.q_seed = None, [0.0, -1.2, 1.6, -1.9, -1.57, 0.0]
    assert validate_scenario(scenario) == []
