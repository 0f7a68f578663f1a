"""Fault injection: each fault measured against its prediction
(docs/method.md, what the force loop predicts), computed here from
the closed forms and the hand-written V# of tests/independent_algebra; the
seed makes a run reproducible."""

import numpy as np
import pytest

from dualarm_drake.analysis.fault_response import bias_offset, force_loop_bound, noise_sigmas
from dualarm_drake.app.scenario import load_scenario
from dualarm_drake.app.simulation import build_closed_loop, run_closed_loop
from dualarm_drake.diagram.faults import FaultConfig, SignalFault, tick_noise
from tests.independent_algebra import grasp_matrices


def _run(duration, base="squeeze", log_period=None, controller=None, **faults):
    sc = load_scenario(base)
    sc.replay, sc.duration = False, duration
    if log_period:
        sc.log_period = log_period
    for k, v in (controller or {}).items():  # "force_loop.k_f": a field of the controller's force loop
        holder = sc.controller.force_loop if k.startswith("force_loop.") else sc.controller
        name = k.removeprefix("force_loop.")
        assert hasattr(holder, name), f"{k}: no such controller field"  # a typo would set nothing
        setattr(holder, name, v)
    for k, v in faults.items():
        setattr(sc.faults, k, v)
    loop = build_closed_loop(sc)
    return loop, run_closed_loop(loop)


def _hold(**faults):
    return _run(2.0, controller={"force_loop": None}, **faults)


def _V_dual(loop):
    """V# (3.60) at q0 from the independent block matrices."""
    model = loop.station.control_model
    c = model.CreateDefaultContext()
    model.plant.SetPositions(c, loop.station.q0)
    kin = model.calc(c, with_dynamics=False)
    p1, p2 = kin.X_WG1.translation(), kin.X_WG2.translation()
    return grasp_matrices(p1, p2, 0.5 * (p1 + p2))[3]


def _h_d(loop):
    force_loop = loop.scenario.controller.force_loop
    return np.zeros(6) if force_loop is None else np.asarray(force_loop.h_int_d)


# -- the force-loop bound with a delay ------------------------------------------------------------

@pytest.mark.parametrize("a", [0.0, 0.3, 0.5, 0.8])
def test_bound_closed_forms(a):
    """d = 0: the root a - (1 - a) K_F crosses -1 at (1 + a)/(1 - a); d = 1: the complex
    pair of z^2 - a z + (1 - a) K_F has |z|^2 = (1 - a) K_F, so K_F < 1/(1 - a) (the pair is
    complex there since a^2 < 4); a = 0: |z| = K_F^(1/(d+1)) for every d."""
    assert force_loop_bound(a, 0) == pytest.approx((1 + a) / (1 - a), rel=1e-8)
    assert force_loop_bound(a, 1) == pytest.approx(1 / (1 - a), rel=1e-8)
    if a == 0.0:
        for d in range(2, 6):
            assert force_loop_bound(0.0, d) == pytest.approx(1.0, rel=1e-8)
    for d in range(1, 5):
        assert force_loop_bound(a, d) <= force_loop_bound(a, d - 1) + 1e-9


def _deviation(result, loop):
    return float(np.linalg.norm(result.logs["h_int"][-1, :3] - _h_d(loop)[:3]))


@pytest.mark.parametrize("fault", ["wrist_delay_steps", "actuation_delay_steps"])
def test_a_one_step_delay_shrinks_the_filtered_bound_from_9_to_5(fault):
    """a = 0.8: K_F = 4.75 (below 5) settles on h_int,d, K_F = 5.25 (above 5, but below the
    undelayed 9) diverges to saturation."""
    bound = force_loop_bound(0.8, 1)
    below, above = 0.95 * bound, 1.05 * bound
    loop, r = _run(1.0, controller={"force_loop.filter_a": 0.8, "force_loop.k_f": below}, **{fault: 1})
    assert _deviation(r, loop) < 1e-3 and r.metrics["violations"] == []
    loop, r = _run(1.0, controller={"force_loop.filter_a": 0.8, "force_loop.k_f": above}, **{fault: 1})
    assert _deviation(r, loop) > 50.0
    assert {"internal_force", "saturated_fraction"} <= {v["monitor"] for v in r.metrics["violations"]}


def test_without_delay_the_same_gain_is_stable():
    loop, r = _run(1.0, controller={"force_loop.filter_a": 0.8, "force_loop.k_f": 1.05 * force_loop_bound(0.8, 1)})
    assert _deviation(r, loop) < 1e-3


# -- wrist bias and drift ---------------------------------------------------------------------------

def test_wrist_bias_leaves_the_steady_offset_minus_kf_over_one_plus_kf_V_dual_b():
    """K_F = 0.5: h_f = h_int + V# b is regulated, so h_int - h_int,d = -K_F/(1 + K_F) V# b.
    b = 5 N on f1_x and 1 N m on mu2_y: V# b = [2.5, 0, 0, 0, -0.5, 0] by (3.60)."""
    b = np.zeros(12)
    b[0], b[10] = 5.0, 1.0
    loop, r = _run(1.0, wrist_bias=b.tolist())
    V_dual = _V_dual(loop)
    np.testing.assert_allclose(V_dual @ b, [2.5, 0, 0, 0, -0.5, 0], atol=1e-12)
    predicted = -0.5 / 1.5 * (V_dual @ b)
    np.testing.assert_allclose(r.logs["h_int"][-1] - _h_d(loop), predicted, atol=1e-4)
    np.testing.assert_allclose(bias_offset(V_dual, b, 0.5, True, False), predicted, atol=1e-12)
    # The controller's reading carries the bias; the station's does not.
    np.testing.assert_allclose(r.logs["h_reading"][-1] - r.logs["h"][-1], b, atol=1e-9)


def test_integral_gain_moves_the_whole_bias_into_the_internal_force():
    b = np.zeros(12)
    b[0] = 5.0
    loop, r = _run(1.5, wrist_bias=b.tolist(), controller={"force_loop.integral_gain": 20.0})
    np.testing.assert_allclose(r.logs["h_int"][-1] - _h_d(loop), -(_V_dual(loop) @ b), atol=1e-3)


def test_drift_follows_the_bias_offset_quasi_statically():
    r_drift = np.zeros(12)
    r_drift[0] = 4.0  # N/s
    loop, r = _run(1.0, wrist_drift=r_drift.tolist())
    t = r.logs["t"][-1]
    predicted = -0.5 / 1.5 * (_V_dual(loop) @ (r_drift * t))
    np.testing.assert_allclose(r.logs["h_int"][-1] - _h_d(loop), predicted, atol=5e-3)


# -- wrist noise ------------------------------------------------------------------------------------

@pytest.mark.parametrize("k_f, a", [(0.5, 0.0), (1.0, 0.5)])
def test_wrist_noise_reaches_h_int_through_V_dual(k_f, a):
    """sigma per axis Sigma = diag(sigma^2): the reading's internal part has sigma
    sqrt(diag(V# Sigma V#^T)); the loop h_f[k] = lambda h_f[k-1] + (1 - a) n[k],
    lambda = a - (1 - a) K_F, passes K_F (1 - a)/sqrt(1 - lambda^2) of it into the true h_int."""
    sigma = np.array([2.0] * 3 + [0.2] * 3 + [1.0] * 3 + [0.3] * 3)
    loop, r = _run(2.0, log_period=0.001, controller={"force_loop.k_f": k_f, "force_loop.filter_a": a},
                   wrist_noise_sigma=sigma.tolist(), seed=11)
    V_dual = _V_dual(loop)
    s_vn = np.sqrt(np.diag(V_dual @ np.diag(sigma ** 2) @ V_dual.T))
    late = r.logs["t"] > 0.2
    reading_noise = (r.logs["h_reading"] - r.logs["h"])[late]
    np.testing.assert_allclose(reading_noise.std(axis=0), sigma, rtol=0.06)
    np.testing.assert_allclose((reading_noise @ V_dual.T).std(axis=0), s_vn, rtol=0.06)
    lam = a - (1 - a) * k_f
    predicted = k_f * (1 - a) / np.sqrt(1 - lam ** 2) * s_vn
    measured = r.logs["h_int"][late].std(axis=0)
    np.testing.assert_allclose(measured, predicted, rtol=0.07)
    np.testing.assert_allclose(noise_sigmas(V_dual, sigma, k_f, a, True)[2], predicted, rtol=1e-12)


def test_without_the_force_loop_wrist_faults_do_not_reach_the_arms():
    loop0, r0 = _run(0.3, controller={"force_loop": None})
    loop1, r1 = _run(0.3, controller={"force_loop": None}, wrist_noise_sigma=[3.0] * 12, wrist_bias=[1.0] * 12,
                     wrist_delay_steps=2, seed=4)
    np.testing.assert_array_equal(r0.logs["x"], r1.logs["x"])


# -- dropout, seed ----------------------------------------------------------------------------------

def test_dropout_holds_the_reading_at_its_rate():
    p = 0.3
    loop, r = _run(1.0, log_period=0.001, wrist_noise_sigma=[1.0] * 12, wrist_dropout_probability=p, seed=5)
    h = r.logs["h_reading"][1:]
    held = np.all(h[1:] == h[:-1], axis=1)
    n = len(held)
    assert abs(held.mean() - p) < 4 * np.sqrt(p * (1 - p) / n)


def test_seed_makes_runs_bit_identical_and_another_seed_differs():
    faults = dict(wrist_noise_sigma=[1.0] * 12, wrist_dropout_probability=0.2, joint_position_noise_sigma=1e-4,
                  joint_velocity_noise_sigma=1e-3)
    _, a = _run(0.3, seed=7, **faults)
    _, b = _run(0.3, seed=7, **faults)
    _, c = _run(0.3, seed=8, **faults)
    for name in ("x", "h", "h_reading", "h_int", "tau"):
        np.testing.assert_array_equal(a.logs[name], b.logs[name])
    assert not np.array_equal(a.logs["h_reading"], c.logs["h_reading"])
    assert not np.array_equal(a.logs["x"], c.logs["x"])


def test_tick_noise_is_a_function_of_seed_stream_and_tick():
    n1, u1 = tick_noise(3, 1, 1000, 12)
    tick_noise(3, 1, 5, 12)
    n2, u2 = tick_noise(3, 1, 1000, 12)
    np.testing.assert_array_equal(n1, n2)
    assert u1 == u2 and not np.array_equal(n1, tick_noise(3, 2, 1000, 12)[0])
    samples = np.array([tick_noise(0, 1, k, 12)[0] for k in range(4000)])
    assert abs(samples.std() - 1.0) < 0.02 and abs(samples.mean()) < 0.02


def test_signal_fault_delays_by_whole_steps():
    """Its unrestricted update, run alone: y at tick k is u of tick k - d (the logger
    publishes at t_k before the updates of t_k, i.e. what a reader at tick k sees)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Sine, VectorLogSink

    builder = DiagramBuilder()
    src = builder.AddSystem(Sine(1.0, 7.0, 0.0, 2))
    fault = builder.AddSystem(SignalFault(2, 0.001, delay_steps=3))
    log = builder.AddSystem(VectorLogSink(2, 0.001))
    builder.Connect(src.get_output_port(0), fault.get_u_input_port())
    builder.Connect(fault.get_y_output_port(), log.get_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.1)
    data = log.FindLog(sim.get_context())
    t, y = data.sample_times(), data.data()[0]
    k = np.arange(len(t))
    expected = np.where(k >= 3, np.sin(7.0 * (t - 0.003)), 0.0)  # the buffer starts at zero
    np.testing.assert_allclose(y, expected, atol=1e-12)


# -- estimate errors, external wrench, torque limits ------------------------------------------------

def test_com_error_leaves_h_int_zero():
    """(3.52), (3.53): a wrong g^_o (here placed at a centre of mass 3 cm off) moves the
    equilibrium, not the internal force: V# W# = 0 for every estimated p_o."""
    loop, r = _hold(object_com_error=[0.0, 0.03, 0.03])
    h = r.logs["h_int"][-1]
    assert np.linalg.norm(h[:3]) < 1e-3 and np.linalg.norm(h[3:]) < 5e-3
    assert r.metrics["absolute_orientation_error_max_rad"] > 1e-3  # the estimate error did act


def test_inertia_factor_changes_nothing():
    """The controller's object model holds no inertia (ObjectEstimate: mass, centre of mass)."""
    _, r0 = _run(0.3)
    _, r1 = _run(0.3, object_inertia_factor=2.0)
    np.testing.assert_array_equal(r0.logs["x"], r1.logs["x"])


def test_external_wrench_is_carried_by_the_hands_without_internal_force():
    """Over the window the hands' resultant W h = h_ext takes g_o - F_ext (3.30); after
    it, g_o again; the filtered law leaves h_int -> 0 as (3.53) for a gravity error."""
    F = np.array([0.0, 0.0, -20.0, 0.0, 2.0, 0.0])
    loop, r = _hold(external_wrench=F.tolist(), external_wrench_start=0.2, external_wrench_end=1.2)
    t, h_ext, h_int = r.logs["t"], r.logs["h_ext"], r.logs["h_int"]
    g_o = loop.station.g_o()
    inside, after = (t > 1.0) & (t < 1.2), t > 1.9
    np.testing.assert_allclose(h_ext[inside].mean(axis=0), g_o - F, atol=2e-2)
    np.testing.assert_allclose(h_ext[after].mean(axis=0), g_o, atol=2e-2)
    assert np.abs(h_int[(t > 1.1) & (t < 1.2)]).max() < 0.05


def test_torque_limit_scale_bounds_the_delivered_torque():
    loop, r = _run(0.5, torque_limit_scale=0.1)
    limits = 0.1 * loop.station.control_model.effort_limits
    assert np.all(np.abs(r.logs["tau_applied"]) <= limits + 1e-12)
    assert np.any(np.abs(r.logs["tau_applied"]) == limits)
    assert "saturated_fraction" in {v["monitor"] for v in r.metrics["violations"]}


# -- the diagram ------------------------------------------------------------------------------------

def test_a_fault_free_scenario_adds_no_system():
    loop = build_closed_loop(load_scenario("squeeze"))
    assert loop.faults.systems() == {}


def test_every_fault_is_a_named_system_of_the_diagram():
    sc = load_scenario("squeeze")
    f = sc.faults
    f.wrist_noise_sigma, f.joint_position_noise_sigma, f.actuation_delay_steps = [0.1] * 12, 1e-5, 1
    f.torque_limit_scale, f.external_wrench, f.external_wrench_end = 0.5, [1.0, 0, 0, 0, 0, 0], 1.0
    loop = build_closed_loop(sc)
    dot = loop.diagram.GetGraphvizString()
    for name in ("wrist_fault", "joint_fault", "actuation_delay", "torque_limit", "external_wrench"):
        assert loop.diagram.HasSubsystemNamed(name) and name in dot


@pytest.mark.parametrize("field, value", [
    ("wrist_noise_sigma", [-1.0] * 12), ("wrist_bias", [0.0] * 5), ("seed", -1), ("wrist_delay_steps", -2),
    ("wrist_dropout_probability", 1.0), ("torque_limit_scale", 0.0), ("external_wrench_end", -1.0),
    ("object_com_error", [float("nan")] * 3),
])
def test_bad_fault_values_name_the_field(field, value):
    config = FaultConfig()
    setattr(config, field, value)
    with pytest.raises(ValueError, match=f"faults.{field}"):
        config.validate()


def test_faults_and_monitors_load_from_yaml(tmp_path):
    path = tmp_path / "f.yaml"
    path.write_text("name: f\nduration: 0.1\nfaults:\n  seed: 3\n  wrist_delay_steps: 2\n"
                    "  wrist_bias: [1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]\nmonitors:\n  max_internal_force: 50.0\n")
    sc = load_scenario(path)
    assert sc.faults.seed == 3 and sc.faults.wrist_delay_steps == 2 and sc.faults.wrist_bias[0] == 1.0
    assert sc.monitors.max_internal_force == 50.0


def test_stress_rows_carry_measurement_prediction_and_verdict(tmp_path):
    from dualarm_drake.app.stress import Case, run_case, write_report

    b = [0.0] * 12
    b[0] = 5.0
    rows = [run_case(Case("wrist bias", "f1_x + 5 N", "squeeze", {"wrist_bias": b}, compared="offset"), 0.5),
            run_case(Case("wrist delay", "2 steps", "squeeze", {"wrist_delay_steps": 2},
                          {"force_loop.filter_a": 0.8, "force_loop.k_f": 4.0}, compared="stable"), 0.5)]
    assert rows[0]["verdict"] == ["ok"] and rows[0]["predicted"] == "-0.8333 N"
    assert rows[0]["measured"].endswith("-0.8333 N")
    assert rows[1]["measured"].startswith("unstable") and rows[1]["predicted"].startswith("unstable (K_F < 3.385")
    assert "internal_force" in rows[1]["verdict"]
    md, png = write_report(rows, tmp_path, 1.0)
    text = md.read_text()
    assert "| wrist bias | f1_x + 5 N | squeeze |" in text and png.is_file()
