"""Scenarios: typed dataclasses loaded from YAML with `yaml_load_typed`.

A scenario file names the station (scene, object), the CLIK and controller
settings, and the task as waypoints of the absolute and relative variables.
Before the typed load, the raw YAML is checked against the schema so that an
unknown key, a wrong type, a missing field or a NaN is reported with its path
(e.g. `waypoints[1].duration`), and after it every waypoint is checked to be
reachable by both arms.
"""

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_typed

from dualarm_drake.diagram.faults import FaultConfig
from dualarm_drake.station.station import StationConfig
from dualarm_drake.systems.clik import ClikConfig
from dualarm_drake.systems.controller import ControllerConfig
from dualarm_drake.systems.safety_monitor import MonitorConfig
from dualarm_drake.systems.waypoints import Waypoint, check_schema_yaml, validate_waypoints

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"


class ScenarioError(ValueError):
    """A scenario file that cannot be run, with the field or waypoint at fault."""


@dataclass
class Scenario:
    name: str = "scenario"
    description: str = ""
    # Simulated time (s); the reference holds its last pose after the waypoints.
    duration: float = 5.0
    # Logging period (s) of every logged signal.
    log_period: float = 0.005
    station: StationConfig = field(default_factory=StationConfig)
    clik: ClikConfig = field(default_factory=ClikConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    waypoints: list[Waypoint] = field(default_factory=list)
    # Record a Meshcat replay (HTML) of the run.
    replay: bool = True
    # Safety monitors: the run's limits (systems/safety_monitor.py, analysis/monitors.py).
    monitors: MonitorConfig = field(default_factory=MonitorConfig)
    # Faults injected into the loop, reproducible from faults.seed (diagram/faults.py).
    faults: FaultConfig = field(default_factory=FaultConfig)


# Fields that a scenario file must give (a dataclass default cannot say it).
_REQUIRED = {Waypoint: ("duration",)}


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _check(value, tp, path: str) -> None:
    """Checks raw YAML `value` against type `tp`, raising ScenarioError at `path`."""
    try:
        if check_schema_yaml(value, tp):  # a waypoint's Drake schema rotation or transform
            return
    except ValueError as e:
        raise ScenarioError(f"{path}: {e}") from None
    origin = typing.get_origin(tp)
    if origin is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return
        return _check(value, args[0], path)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ScenarioError(f"{path}: expected a mapping of {_type_name(tp)} fields, got {value!r}")
        fields = {f.name: f for f in dataclasses.fields(tp)}
        unknown = sorted(set(value) - set(fields))
        if unknown:
            raise ScenarioError(f"{path}: unknown key(s) {unknown}; known keys: {sorted(fields)}")
        for name in _REQUIRED.get(tp, ()):
            if name not in value:
                raise ScenarioError(f"{path}: missing required field '{name}'")
        hints = typing.get_type_hints(tp)
        for name, item in value.items():
            _check(item, hints[name], f"{path}.{name}" if path else name)
        return
    if origin in (list, list):
        if not isinstance(value, list):
            raise ScenarioError(f"{path}: expected a list, got {value!r}")
        (item_tp,) = typing.get_args(tp) or (typing.Any,)
        for i, item in enumerate(value):
            _check(item, item_tp, f"{path}[{i}]")
        return
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{path}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{path}: must be finite, got {value!r}")
        return
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{path}: expected an integer, got {value!r}")
        return
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{path}: expected true or false, got {value!r}")
        return
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{path}: expected a string, got {value!r}")
        return
    # Drake schema types (e.g. Transform) are checked by yaml_load_typed below.


class _Loader(yaml.SafeLoader):
    """Accepts Drake's YAML tags (!Rpy, !AngleAxis, ...) as plain mappings."""


# The tag is kept as "_tag", as pydrake.common.yaml.yaml_load keeps it, so that errors name the form.
_Loader.add_multi_constructor(
    "!", lambda loader, suffix, node: {**loader.construct_mapping(node, deep=True), "_tag": "!" + suffix}
)


def load_scenario(path_or_name) -> Scenario:
    """Loads a scenario from a YAML file, or a shipped one by name (e.g. "transport")."""
    path = resolve_scenario(path_or_name)
    text = path.read_text()
    try:
        raw = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as e:
        raise ScenarioError(f"{path}: not valid YAML: {e}") from None
    if raw is None:
        raw = {}
    _check(raw, Scenario, "")
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text)
    except (RuntimeError, ValueError) as e:
        raise ScenarioError(f"{path}: {e}") from None
    _derive_periods(scenario, raw)
    validate_scenario(scenario, where=str(path))
    return scenario


def _derive_periods(scenario: Scenario, raw: dict) -> None:
    """One time step for the plant, the CLIK, the controller and the force loop:
    a period the file does not give is the station's time step."""
    for section in ("clik", "controller"):
        if "period" not in (raw.get(section) or {}):
            getattr(scenario, section).period = scenario.station.time_step


def resolve_scenario(path_or_name) -> Path:
    path = Path(path_or_name)
    if path.is_file():
        return path
    shipped = SCENARIO_DIR / f"{path_or_name}.yaml"
    if shipped.is_file():
        return shipped
    names = sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))
    raise FileNotFoundError(f"scenario '{path_or_name}' is neither a file nor a shipped scenario {names}")


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def validate_scenario(scenario: Scenario, where: str = "scenario") -> None:
    """Value checks that the types cannot express (run also on scenarios built in code)."""
    for name in ("duration", "log_period"):
        value = getattr(scenario, name)
        if not (np.isfinite(value) and value > 0):
            raise ScenarioError(f"{where}: {name} must be a positive number of seconds, got {value}")
    if scenario.log_period > scenario.duration:
        raise ScenarioError(f"{where}: log_period {scenario.log_period} exceeds duration {scenario.duration}")
    try:
        validate_waypoints(scenario.waypoints)
        scenario.clik.validate()
        scenario.controller.validate()
    except ValueError as e:
        raise ScenarioError(f"{where}: {e}") from None
    # The force loop's stability bound K_F < (1 + a)/(1 - a) and the feed-forward's
    # difference quotient assume that the plant, the CLIK and the controller share
    # one time step (docs/method.md, the force loop).
    dt = scenario.station.time_step
    for section in ("clik", "controller"):
        period = getattr(scenario, section).period
        if period != dt:
            raise ScenarioError(
                f"{where}: {section}.period ({period} s) differs from station.time_step ({dt} s); "
                "the plant, the CLIK and the controller run at one time step: leave the period out "
                "(it is then the station's time step) or make them equal"
            )
