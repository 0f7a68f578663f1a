"""Safety monitors: each monitor trips on a run built to violate it,
at the time and with the value the logs (or an independent computation) give,
and stays quiet on every shipped scenario; stop_on_violation ends the run there
and keeps everything; the CLI exits with 3."""

import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from dualarm_drake.analysis.monitors import (
    detect_instability,
    draw_violation_markers,
    evaluate_monitors,
)
from dualarm_drake.app.cli import main
from dualarm_drake.app.plotting import plot_monitors
from dualarm_drake.app.scenario import load_scenario, shipped_scenarios
from dualarm_drake.app.simulation import build_closed_loop, run_closed_loop
from dualarm_drake.app.summary import summarize
from dualarm_drake.math.cooperative import CooperativeState
from dualarm_drake.station.station import closed_chain_gap
from dualarm_drake.systems.safety_monitor import RUNTIME_SIGNALS, MonitorConfig


def _run(name, duration=None, **monitors):
    sc = load_scenario(name)
    sc.replay = False
    if duration is not None:
        sc.duration = duration
    for k, v in monitors.items():
        setattr(sc.monitors, k, v)
    loop = build_closed_loop(sc)
    return loop, run_closed_loop(loop)


def _by_name(result):
    return {v["monitor"]: v for v in result.metrics["violations"]}


@pytest.mark.parametrize("name", shipped_scenarios())
def test_shipped_scenarios_violate_no_default_limit(name, shipped_run):
    _, _, result = shipped_run(name)
    assert result.metrics["violations"] == []
    worst = result.metrics["monitor_worst"]
    assert set(worst) == {s[0] for s in RUNTIME_SIGNALS} and all(np.isfinite(list(worst.values())))


def test_runtime_signals_match_independent_computations():
    """At a mid-motion instant of transport: the gap from the plant's object pose
    (station.closed_chain_gap), |f_int| and |mu_int| from the estimator, p_a and
    p_r against the reference from CooperativeState, the joint margin and the joint
    speed's share from the plant's position and velocity limits."""
    sc = load_scenario("transport")
    sc.replay = False
    sc.monitors.check_period = 0.0  # the run-time monitor in the diagram
    loop = build_closed_loop(sc, analysis_systems=True)  # the estimator too
    sim = Simulator(loop.diagram)
    sim.AdvanceTo(1.2)
    root = sim.get_context()
    mon = loop.safety_monitor
    signals = mon.get_signals_output_port().Eval(mon.GetMyContextFromRoot(root))
    plant = loop.station.plant
    pc = plant.GetMyContextFromRoot(root)
    est = loop.dual_arm_loop.estimator
    h_int = est.get_h_int_output_port().Eval(est.GetMyContextFromRoot(root))
    q = plant.GetPositions(pc)
    G1, G2 = loop.station.arms.grasp_frames
    X1 = plant.CalcRelativeTransform(pc, plant.world_frame(), G1)
    X2 = plant.CalcRelativeTransform(pc, plant.world_frame(), G2)
    s = CooperativeState.from_grasp_poses(X1.translation(), X1.rotation().matrix(), X2.translation(),
                                          X2.rotation().matrix())
    ref = loop.dual_arm_loop.reference.reference_at(1.2)
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    gap = closed_chain_gap(loop.station, pc)
    assert gap > 1e-9  # mid-motion: the weld constraint's compliance is visible
    np.testing.assert_allclose(signals[2], gap, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(signals[0], np.linalg.norm(h_int[:3]), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(signals[1], np.linalg.norm(h_int[3:]), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(signals[3], np.linalg.norm(s.p_a - ref.p_ad), rtol=1e-9, atol=1e-12)
    # |p_r - R_ad p_rd^a| (world), beside |R_a^T p_r - p_rd^a| (equal up to the orientation error times |p_r|)
    np.testing.assert_allclose(signals[4], np.linalg.norm(s.p_r - ref.R_ad @ ref.p_rd_a), rtol=1e-9, atol=1e-12)
    assert abs(signals[4] - np.linalg.norm(s.p_r_a - ref.p_rd_a)) < 1e-3 * np.linalg.norm(s.p_r)
    np.testing.assert_allclose(signals[5], min(np.min(q - lower), np.min(upper - q)), rtol=0, atol=1e-12)
    share = np.abs(plant.GetVelocities(pc)) / plant.GetVelocityUpperLimits()
    assert share.max() > 0.05  # mid-motion
    np.testing.assert_allclose(signals[6], share.max(), rtol=1e-12, atol=0)


def test_internal_force_trips_at_the_first_tick_above_the_limit():
    loop, result = _run("squeeze", duration=0.3, max_internal_force=10.0, check_period=0.0)
    v = _by_name(result)["internal_force"]
    logs = result.logs
    f = np.linalg.norm(logs["h_int"][:, :3], axis=1)
    measured = logs["t"] >= logs["measured_from"][0]
    first_logged = logs["t"][measured][np.argmax(f[measured] > 10.0)]
    dt = loop.station.plant.time_step()
    # With check_period 0 the monitor sees every tick (the state before the step, as the controller does),
    # the log every 5 ms.
    assert v["value"] > 10.0 and v["source"] == "tick"
    assert v["time_s"] <= first_logged + dt + 1e-12
    # Every logged sample is a ticked state, so the tick-exact worst is at least the logged maximum
    # (the 20 N squeeze; the first ticks overshoot it by a few hundredths between the samples).
    assert f[measured].max() - 1e-9 <= v["worst"] < 20.2
    # The verdict from the logs alone (the logged monitor signals) names the same violation.
    from_logs = {x["monitor"]: x for x in evaluate_monitors(loop.scenario.monitors, logs)}
    assert from_logs["internal_force"]["time_s"] <= v["time_s"] + loop.scenario.log_period


def test_by_default_the_verdict_comes_from_the_logs():
    """check_period None, no stop_on_violation: no run-time monitor in the diagram;
    the verdict and the worst values come from the monitor signals derived at the
    log samples, and equal the run-time record of a monitor that checks at the log
    period (the same samples, the same function), while checks at every tick see
    the ticks between the samples too."""
    loop, result = _run("squeeze", duration=0.3, max_internal_force=10.0)
    assert loop.scenario.monitors.check_period is None and loop.safety_monitor is None
    assert "safety_monitor" not in loop.systems
    logs, v = result.logs, _by_name(result)["internal_force"]
    f = logs["monitor_signals"][:, 0]
    np.testing.assert_array_equal(f, np.linalg.norm(logs["h_int"][:, :3], axis=1))
    assert v["source"] == "log" and v["time_s"] == logs["t"][np.argmax(f > 10.0)] and v["value"] == f[f > 10.0][0]
    for i, (name, *_rest, sense) in enumerate(RUNTIME_SIGNALS):
        f_i = logs["monitor_signals"][:, i]
        worst = f_i.max() if sense == "max" else f_i.min()
        assert result.metrics["monitor_worst"][name] == worst, name

    # A run-time monitor checking at the log period: the same first violation, and its
    # worst over its checks (every sample but the last: the sample at t = duration is
    # logged at the end of the last step, whose check would come with the next step).
    checked_loop, checked = _run("squeeze", duration=0.3, max_internal_force=10.0,
                                 check_period=loop.scenario.log_period)
    assert checked_loop.safety_monitor is not None
    w = _by_name(checked)["internal_force"]
    assert w["source"] == "tick"
    if v["time_s"] == 0.0:  # the logs' h at t = 0 is the first step's reading; the diagram's
        # monitor reads the sampled port, a measurement from the first step on: its first check
        # of the wrench is one log period later
        assert w["time_s"] == pytest.approx(loop.scenario.log_period) and w["value"] > 10.0
    else:
        assert (w["time_s"], w["value"]) == (v["time_s"], v["value"])
    np.testing.assert_array_equal(checked.logs["monitor_signals"], logs["monitor_signals"])
    for i, (name, *_rest, sense) in enumerate(RUNTIME_SIGNALS):
        s_i = logs["monitor_signals"][:-1, i]
        assert checked.metrics["monitor_worst"][name] == (s_i.max() if sense == "max" else s_i.min()), name
    # Every tick (check_period 0) sees the ticks between the samples too: a worse worst.
    _, ticked = _run("squeeze", duration=0.3, max_internal_force=10.0, check_period=0.0)
    assert ticked.metrics["monitor_worst"]["internal_force"] > result.metrics["monitor_worst"]["internal_force"]


def test_internal_moment_trips():
    _, result = _run("squeeze", duration=0.2, max_internal_moment=0.2)
    v = _by_name(result)["internal_moment"]
    assert v["value"] > 0.2 and abs(v["worst"] - 0.5) < 1e-3  # the 0.5 N m twist


def test_gap_trips_and_its_worst_bounds_the_chunked_maximum():
    _, result = _run("transport", max_closed_chain_gap=1e-7, check_period=0.0)
    v = _by_name(result)["closed_chain_gap"]
    assert v["value"] > 1e-7
    # run_closed_loop samples the gap every 50 ms (chunks): the per-tick worst cannot be smaller.
    assert v["worst"] >= result.metrics["closed_chain_gap_max_m"] - 1e-15
    assert v["worst"] < 1.5 * result.metrics["closed_chain_gap_max_m"]


def test_task_position_error_trips_on_a_mass_estimate_error():
    """(3.52): m^ = m/2 lets the box sink about 1.5 mm (method.md, rows 6a, 6b)."""
    _, result = _run("object_mass_error", max_task_position_error=0.001, check_period=0.0)
    v = _by_name(result)["task_position_error"]
    trace = result.logs["absolute_position_error"]
    assert v["value"] > 0.001
    assert abs(v["worst"] - trace.max()) < 2e-5  # the tick-exact worst beside the 5 ms trace
    first_logged = result.logs["t"][np.argmax(trace > 0.001)]
    assert v["time_s"] <= first_logged + 0.001 + 1e-12


def test_relative_position_error_trips_on_an_unreachable_relative_set_point():
    _, result = _run("inconsistent_filtered", max_task_position_error=0.002)
    v = _by_name(result)["relative_position_error"]
    assert 0.002 < v["worst"] < 0.0041  # the set point is 4 mm shorter than the box


def test_task_orientation_error_trips_at_the_logged_sample():
    _, result = _run("transport", max_task_orientation_error=1e-4)
    v = _by_name(result)["task_orientation_error"]
    logs = result.logs
    err = np.maximum(logs["absolute_orientation_error"], logs["relative_orientation_error"])
    k = int(np.argmax(err > 1e-4))
    assert v["time_s"] == logs["t"][k] and v["value"] == err[k] and v["worst"] == err.max()


def test_joint_limit_margin_trips_at_the_start():
    sc = load_scenario("squeeze")
    loop0 = build_closed_loop(sc)
    plant = loop0.station.plant
    q0 = loop0.station.q0
    margin0 = min(np.min(q0 - plant.GetPositionLowerLimits()), np.min(plant.GetPositionUpperLimits() - q0))
    _, result = _run("squeeze", duration=0.05, min_joint_limit_margin=margin0 + 1e-3)
    v = _by_name(result)["joint_limit_margin"]
    assert v["time_s"] == 0.0 and abs(v["value"] - margin0) < 1e-12


def test_joint_velocity_trips_at_the_first_logged_sample_above_a_velocity_limit():
    """transport's carry in 1.2 s instead of 3 s drives a joint past its velocity limit:
    the monitor (from the logs by default) trips at the first logged sample where some
    |qdot_i| exceeds the plant's limit for joint i, with that sample's largest share."""
    sc = load_scenario("transport")
    sc.replay, sc.duration, sc.waypoints[0].duration = False, 0.6, 1.2
    loop = build_closed_loop(sc)
    result = run_closed_loop(loop)
    plant, logs = loop.station.plant, result.logs
    share = np.abs(logs["x"][:, plant.num_positions():]) / plant.GetVelocityUpperLimits()
    over = np.flatnonzero(np.any(share > 1.0, axis=1))
    assert len(over), "the fast carry stays inside the velocity limits"
    k = over[0]
    v = _by_name(result)["joint_velocity_share"]
    assert v["source"] == "log" and v["limit"] == 1.0 and v["unit"] == "1"
    assert v["time_s"] == logs["t"][k] and v["value"] == pytest.approx(share[k].max(), rel=1e-12)
    assert v["worst"] == pytest.approx(share.max(), rel=1e-12)
    assert v["worst_time_s"] == logs["t"][np.argmax(share.max(axis=1))]
    assert share[k - 1].max() <= 1.0 < v["value"]
    assert result.metrics["monitor_worst"]["joint_velocity_share"] == pytest.approx(share.max(), rel=1e-12)
    # The summary's row (in %) and its monitor verdict.
    summary = summarize(loop, logs, result.metrics)
    row = next(r for r in summary["rows"] if r["name"].startswith("joint speed"))
    assert row["peak"] == pytest.approx(100 * share.max(), rel=1e-12)
    assert row["final"] == pytest.approx(100 * share[-1].max(), rel=1e-12)
    assert any(line.startswith("joint_velocity_share: ") for line in summary["verdicts"][-1]["details"])


@pytest.fixture(scope="module")
def unstable():
    """The issue's K_F = 1.5 (bound 1 without the filter): a growing oscillation."""
    sc = load_scenario("squeeze")
    sc.replay, sc.duration = False, 1.0
    sc.controller.force_loop.k_f = 1.5
    sc.checks = "warn"  # the pre-run check would refuse the broken bound
    loop = build_closed_loop(sc)
    return loop, run_closed_loop(loop)


def test_unstable_force_loop_trips_instability_saturation_and_force(unstable):
    _, result = unstable
    names = set(_by_name(result))
    assert {"force_loop_instability", "saturated_fraction", "internal_force"} <= names
    v = _by_name(result)
    logs = result.logs
    sat = np.any(np.abs(logs["tau_commanded"] - logs["tau"]) > 1e-9, axis=1)
    assert v["saturated_fraction"]["worst"] == np.count_nonzero(sat) / len(sat)
    # The oscillation is detected before it saturates the torques.
    assert v["force_loop_instability"]["time_s"] <= logs["t"][np.argmax(sat)] + 0.05


def test_stable_force_loop_near_its_bound_is_not_called_unstable():
    sc = load_scenario("squeeze")
    sc.replay, sc.duration, sc.controller.force_loop.k_f = False, 1.0, 0.9  # eigenvalue -0.9: slow decay
    r = run_closed_loop(build_closed_loop(sc))
    assert "force_loop_instability" not in _by_name(r)


def test_instability_detector_on_synthetic_signals():
    """A growing alternating oscillation trips it; a decaying one, a step of the force
    (a pushed object) and 5 N of white noise do not."""
    t = np.arange(0, 1.0, 0.005)
    k = np.arange(len(t))
    config = MonitorConfig()
    h = np.zeros((len(t), 6))
    h[:, 0] = 20.0 + 0.1 * (-1.0) ** k * np.exp(10.0 * t)  # +-0.1 N growing to +-2 kN
    hit = detect_instability(config, t, h)
    assert hit is not None
    # Tripped once the alternation exceeds floor/2 per side for three 20 ms windows.
    t_floor = np.log(config.instability_floor / 2 / 0.1) / 10.0
    assert t_floor < hit[0] <= t_floor + config.instability_windows * config.instability_window + 0.011
    h[:, 0] = 20.0 + 50.0 * (-1.0) ** k * np.exp(-20.0 * t)
    assert detect_instability(config, t, h) is None
    h[:, 0] = np.where(t > 0.3, 80.0, 0.0)
    assert detect_instability(config, t, h) is None
    h[:, :3] = np.random.default_rng(0).normal(0.0, 5.0, size=(len(t), 3))
    assert detect_instability(config, t, h) is None


def test_stop_on_violation_ends_the_run_there_and_the_cli_exits_3(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("name: stopper\nduration: 1.0\nchecks: warn\ncontroller:\n"
                    "  mode: filtered\n  force_loop:\n    k_f: 1.5\n"
                    "    h_int_d: [20.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n"
                    "monitors:\n  stop_on_violation: true\n  check_period: 0\n  max_internal_force: 60.0\n")
    out = tmp_path / "out"
    code = main(["simulate", str(path), "--no-replay", "--out", str(out)])
    assert code == 3
    metrics = json.loads((out / "metrics.json").read_text())
    v = {x["monitor"]: x for x in metrics["violations"]}["internal_force"]
    assert "internal_force" in metrics["stopped_on_violation"]
    assert metrics["status"] == "stopped" and metrics["cause"].startswith("stopped by the safety monitor: ")
    logs = np.load(out / "logs.npz")
    assert logs["t"][-1] <= v["time_s"] + 1e-9 < 1.0  # stopped at the violating tick, logs kept up to it
    assert np.linalg.norm(logs["h_int"][-1, :3]) < 200.0
    assert (out / "monitors.png").is_file()


def test_a_quiet_run_exits_0(tmp_path):
    out = tmp_path / "out"
    assert main(["simulate", "squeeze", "--no-replay", "--no-plots", "--duration", "0.1", "--out", str(out)]) == 0
    assert json.loads((out / "metrics.json").read_text())["violations"] == []


def test_monitor_config_rejects_bad_limits():
    with pytest.raises(ValueError, match="monitors.max_internal_force"):
        MonitorConfig(max_internal_force=-1.0).validate()
    with pytest.raises(ValueError, match="monitors.max_joint_velocity_share"):
        MonitorConfig(max_joint_velocity_share=float("nan")).validate()
    with pytest.raises(ValueError, match="monitors.instability_windows"):
        MonitorConfig(instability_windows=0).validate()


def test_violation_markers_are_drawn(tmp_path, unstable):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    loop, result = unstable
    violations = result.metrics["violations"]
    fig, axes = plt.subplots(2)
    draw_violation_markers(axes, violations)
    for ax in axes:
        xs = sorted(line.get_xdata()[0] for line in ax.lines)
        assert xs == sorted(v["time_s"] for v in violations)
    plt.close(fig)
    plot_monitors(result.logs, violations, loop.scenario.monitors, tmp_path / "m.png")
    assert (tmp_path / "m.png").stat().st_size > 1000
