"""Scenarios: typed dataclasses loaded from YAML with `yaml_load_typed`.

A scenario file names the station (scene, object, Drake's MultibodyPlantConfig
as `station.plant_config`), the CLIK and controller settings (the force loop a
section of its own, `controller.force_loop`), Drake's SimulatorConfig
(`simulator_config`, as Drake's hardware_sim scenario holds it) and the task as
waypoints of the absolute and relative variables.  Before the typed load, the
raw YAML is checked against the schema (app/scenario_yaml.py) so that an
unknown key (with its line and the nearest field), a wrong type, a missing
field or a NaN is reported with its path (e.g. `waypoints[1].duration`); each
dataclass's `validate()` then checks its own fields, and the derived quantities
(the object's inertia and weight, the run's ticks, samples and checks) are
checked finite and in range before Drake sees them.

Bad input is refused before anything runs or is written: duplicate
keys, nesting deeper than MAX_NESTING, an empty file, a `name` that is not one
plain folder name, a NaN or inf anywhere, a run longer than its `limits`
(simulated time, plant ticks, log samples), and a scenario that breaks one of
the analytic stability conditions (`analytic_checks`: an error, or with
`checks: warn` a warning that states the bound).
"""

import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import GetIntegrationSchemes, SimulatorConfig

# ScenarioError and MAX_NESTING live with the raw-YAML layer and are part of this module's API.
from dualarm_drake.app.scenario_yaml import MAX_NESTING, ScenarioError, at_path, load_typed, read_yaml  # noqa: F401
from dualarm_drake.app.summary import TrackingTolerance
from dualarm_drake.diagram.faults import FaultConfig
from dualarm_drake.framework.fields import number
from dualarm_drake.station.station import StationConfig
from dualarm_drake.systems.clik import ClikConfig
from dualarm_drake.systems.controller import ControllerConfig
from dualarm_drake.systems.safety_monitor import MonitorConfig
from dualarm_drake.systems.waypoints import Waypoint, validate_waypoints

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"

#: What `checks` may say: an analytic condition broken before the run is an error, or a warning.
CHECKS = ("error", "warn")

# A scenario's name names its results folder (results/<name>): one plain folder name.
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]{0,99}$")


@dataclass
class RunLimits:
    """Guards that keep a run from not ending or not fitting in memory; raise
    them (here or with the CLI's --max-duration, --max-ticks, --max-log-samples)
    to run longer."""

    # Simulated time (s) of one run.
    max_duration: float = 600.0
    # Plant steps, duration / station.plant_config.time_step (a tick is about 0.4 ms of wall time).
    max_ticks: int = 1_000_000
    # Logged samples, duration / log_period (about 1.3 kB each in memory, more in the metrics).
    max_log_samples: int = 250_000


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
    # A constant joint-space set point q_d (n1 + n2 rad) for the controller, instead of waypoints:
    # no CLIK, qdot_d = 0 (the setting of the regulation analysis (3.38)-(3.43)).
    q_d: typing.Optional[list[float]] = None
    # Record a Meshcat replay (HTML) of the run.
    replay: bool = True
    # Analytic stability conditions broken before the run (`analytic_checks`): "error" or "warn".
    checks: str = "error"
    limits: RunLimits = field(default_factory=RunLimits)
    # Simulated time (s) between two flushes of the logs and metrics to the output folder.
    flush_period: float = 1.0
    # Safety monitors: the run's limits (systems/safety_monitor.py, analysis/monitors.py).
    monitors: MonitorConfig = field(default_factory=MonitorConfig)
    # Faults injected into the loop, reproducible from faults.seed (diagram/faults.py).
    faults: FaultConfig = field(default_factory=FaultConfig)
    # Drake's simulator config (applied with ApplySimulatorConfig), e.g. its target_realtime_rate.
    simulator_config: SimulatorConfig = field(default_factory=SimulatorConfig)
    # How close the final pose must come to the reference for the summary to judge the tracking
    # good (app.summary.TrackingTolerance); without it the tracking is reported, not judged.
    tracking: typing.Optional[TrackingTolerance] = None


# Fields that a scenario file must give (a dataclass default cannot say it).
def load_scenario(path_or_name, validate: bool = True) -> Scenario:
    """Loads a scenario from a YAML file, or a shipped one by name (e.g. "transport").
    validate=False checks only the file's form (keys, types, finite numbers); the
    caller then changes it (e.g. the command line's overrides) and calls
    `validate_scenario`."""
    path = resolve_scenario(path_or_name)
    text, raw = read_yaml(path, "scenario file")
    try:
        scenario = load_typed(text, raw, Scenario)
    except ScenarioError as e:
        raise ScenarioError(f"{path}: {e}") from None
    if validate:
        validate_scenario(scenario, where=str(path))
    return scenario


def load_station_config(path) -> StationConfig:
    """A StationConfig from a YAML file (e.g. `dualarm hold --config`), checked as a scenario's station is."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"--config '{path}' is not a file")
    try:
        text, raw = read_yaml(path, "station config")
    except ScenarioError as e:  # it names the file
        raise ScenarioError(f"--config {e}") from None
    try:
        config = load_typed(text, raw, StationConfig)
        _check_station(config, prefix="")
    except ScenarioError as e:
        raise ScenarioError(f"--config {path}: {e}") from None
    return config


def resolve_scenario(path_or_name) -> Path:
    try:
        path = Path(path_or_name)
        if path.is_file():
            return path
    except (ValueError, OSError) as e:  # e.g. an embedded NUL byte, a name too long
        raise ScenarioError(f"scenario '{path_or_name!s:.80}' is no usable path: {e}") from None
    names = shipped_scenarios()
    if str(path_or_name) in names:
        return SCENARIO_DIR / f"{path_or_name}.yaml"
    raise FileNotFoundError(f"scenario '{path_or_name}' is neither a file nor a shipped scenario {names}")


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def _number(value, what, positive=False, non_negative=False) -> float:
    try:
        return number(value, what, positive=positive, non_negative=non_negative)
    except ValueError as e:
        raise ScenarioError(str(e)) from None


def validate_simulator_config(config: SimulatorConfig, prefix: str = "simulator_config") -> None:
    """Drake's SimulatorConfig, each error naming its field (ApplySimulatorConfig would throw)."""
    schemes = GetIntegrationSchemes()
    if config.integration_scheme not in schemes:
        raise ScenarioError(f"{prefix}.integration_scheme: must be one of {schemes}, got {config.integration_scheme!r}")
    _number(config.max_step_size, f"{prefix}.max_step_size", positive=True)
    _number(config.accuracy, f"{prefix}.accuracy", positive=True)
    _number(config.start_time, f"{prefix}.start_time")
    if config.start_time != 0.0:
        raise ScenarioError(f"{prefix}.start_time: a run starts at t = 0 (the reference's time), got "
                            f"{config.start_time!r}")
    _number(config.target_realtime_rate, f"{prefix}.target_realtime_rate", non_negative=True)


def _check_station(config: StationConfig, prefix: str) -> None:
    """StationConfig.validate, and the sampled output ports that a run's loop needs."""
    at = f"{prefix}." if prefix else ""
    try:
        config.validate(prefix)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    if config.plant_config.use_sampled_output_ports is not True:
        raise ScenarioError(
            f"{at}plant_config.use_sampled_output_ports: must be true: with unsampled ports the wrist reading the "
            "controller uses is computed from the actuation it produces, an algebraic loop (docs/method.md section 7)")


def check_run_limits(scenario: Scenario, where: str = "scenario") -> None:
    """The guards of `RunLimits`: simulated time, plant ticks and log samples."""
    lim = scenario.limits
    _number(lim.max_duration, f"{where}: limits.max_duration", positive=True)
    for name in ("max_ticks", "max_log_samples"):
        v = getattr(lim, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
            raise ScenarioError(f"{where}: limits.{name}: must be a positive integer, got {v!r}")
    d = scenario.duration
    if d > lim.max_duration:
        raise ScenarioError(f"{where}: duration: {d:g} s exceeds limits.max_duration = {lim.max_duration:g} s "
                            "(raise it with limits.max_duration or --max-duration)")
    ticks = d / scenario.station.plant_config.time_step
    if ticks > lim.max_ticks:
        raise ScenarioError(f"{where}: duration / station.plant_config.time_step = {ticks:.4g} plant ticks exceeds "
                            f"limits.max_ticks = {lim.max_ticks} (raise it with limits.max_ticks or --max-ticks)")
    check = scenario.monitors.check_period
    if check is not None and check > 0 and d / check > lim.max_ticks:
        raise ScenarioError(f"{where}: duration / monitors.check_period = {d / check:.4g} monitor checks exceeds "
                            f"limits.max_ticks = {lim.max_ticks} (raise monitors.check_period, or limits.max_ticks)")
    samples = d / scenario.log_period
    if samples > lim.max_log_samples:
        raise ScenarioError(f"{where}: duration / log_period = {samples:.4g} log samples exceeds limits.max_log_samples"
                            f" = {lim.max_log_samples} (raise log_period, or limits.max_log_samples or "
                            "--max-log-samples)")


def check_hold_limits(config: StationConfig, duration: float, limits: RunLimits) -> None:
    """The guards of `RunLimits` for `dualarm hold --duration`."""
    if duration > limits.max_duration:
        raise ScenarioError(f"--duration: {duration:g} s exceeds {limits.max_duration:g} s "
                            "(raise it with --max-duration)")
    ticks = duration / config.plant_config.time_step
    if ticks > limits.max_ticks:
        raise ScenarioError(f"--duration / plant_config.time_step = {ticks:.4g} plant ticks exceeds {limits.max_ticks} "
                            "(raise it with --max-ticks)")


def analytic_checks(scenario: Scenario) -> list[str]:
    """The stability conditions the theory states, one message (with its bound)
    for each that the scenario breaks:

    - the force loop, K_F < (1 + a)/(1 - a) (a = force_loop.filter_a; rigid grasp,
      one-step-old wrist reading; docs/method.md section 5);
    - the discrete CLIK, k T < 2 for each task gain k and, with the posture
      criterion, k_null: the Euler step multiplies each error by 1 - k T
      (docs/method.md section 3)."""
    # Both bounds assume that the plant, the CLIK and the controller share one time step, the
    # plant's, which the loop builder gives them (docs/method.md, the force loop).
    broken = []
    loop = scenario.controller.force_loop
    if loop is not None:
        a = loop.filter_a
        bound = (1 + a) / (1 - a)
        if not loop.k_f < bound:
            broken.append(
                f"controller.force_loop.k_f = {loop.k_f:g} breaks the force loop's stability bound K_F < "
                f"(1 + a)/(1 - a) = {bound:.6g} (a = controller.force_loop.filter_a = {a:g}): the internal force "
                "diverges"
            )
    clik = scenario.clik
    gains = ["k_abs_position", "k_abs_orientation", "k_rel_position", "k_rel_orientation"]
    if clik.null_space_criterion == "posture":
        gains.append("k_null")
    T = scenario.station.plant_config.time_step
    for name in gains:
        kT = getattr(clik, name) * T
        if not kT < 2:
            broken.append(
                f"clik.{name} * station.plant_config.time_step = {kT:g} breaks the discrete CLIK's bound k T < 2: "
                f"the Euler step multiplies the error by 1 - k T = {1 - kT:g} each step"
            )
    return broken


def validate_scenario(scenario: Scenario, where: str = "scenario") -> list[str]:
    """Value checks that the types cannot express (run also on scenarios built in
    code).  Returns the warnings of `analytic_checks` when `checks` is "warn";
    with "error" the first broken condition raises."""
    for name in ("duration", "log_period", "flush_period"):
        value = getattr(scenario, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
            raise ScenarioError(f"{where}: {name} must be a positive number of seconds, got {value}")
    if scenario.log_period > scenario.duration:
        raise ScenarioError(f"{where}: log_period {scenario.log_period} exceeds duration {scenario.duration}")
    if not isinstance(scenario.name, str) or not _NAME.match(scenario.name) or scenario.name in (".", ".."):
        raise ScenarioError(f"{where}: name: {scenario.name!r} must be one plain folder name (letters, digits, "
                            "'_', '.', '+', '-'; it names the results folder results/<name>)")
    if scenario.checks not in CHECKS:
        raise ScenarioError(f"{where}: checks must be one of {CHECKS}, got {scenario.checks!r}")
    validate_simulator_config(scenario.simulator_config)
    _check_station(scenario.station, "station")
    if scenario.q_d is not None and scenario.waypoints:
        raise ScenarioError(f"{where}: q_d and waypoints both set the controller's set point: give one of the two")
    try:
        validate_waypoints(scenario.waypoints)
        scenario.clik.validate()
        scenario.controller.validate()
        scenario.monitors.validate()
        scenario.faults.validate()
        if scenario.tracking is not None:
            scenario.tracking.validate()
    except ValueError as e:
        raise ScenarioError(f"{where}: {e}") from None
    total = sum(float(wp.duration) for wp in scenario.waypoints)  # inf when it overflows
    if not math.isfinite(total):
        raise ScenarioError(f"{where}: waypoints: their durations add up to {total} s (not finite)")
    check_run_limits(scenario, where)
    broken = analytic_checks(scenario)
    if broken and scenario.checks == "error":
        raise ScenarioError(f"{where}: {broken[0]} (set `checks: warn` to run it anyway)")
    return broken
