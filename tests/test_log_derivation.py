"""The logged columns derived after the run (app.simulation.LogDerivation) are
what the systems' own output ports give in the running diagram's context at
each log sample: the station's "h" (GraspWrenchSensor), the estimator's h_ext
and h_int, the LyapunovMonitor's V and dissipation, the SafetyMonitor's
"signals", the CLIK's "sigma_min" and the controller's "sigma_min" and
"damped".  A real Simulator run of shipped scenarios is paused at log sample
times, the ports are evaluated there, and the derived rows of the logs must
equal them; the flushed chunks carry the derived columns too."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from dualarm_drake.app.scenario import load_scenario
from dualarm_drake.app.simulation import build_closed_loop, collect_logs, run_closed_loop

#: Log sample indices at which the run is paused (t = k log_period): the first
#: measured one and later ones.  (Not 0: AdvanceTo(0) after Initialize takes the
#: updates at t = 0, past the logger's first sample, which Initialize publishes.)
SAMPLES = (1, 2, 9, 30, 59)


def _scenario(name, **faults):
    sc = load_scenario(name)
    sc.replay = False
    sc.duration = 0.3
    sc.monitors.check_period = sc.log_period  # a run-time SafetyMonitor in the diagram, whose port is compared
    for k, v in faults.items():
        setattr(sc.faults, k, v)
    return sc


def _ports(loop):
    """(log name, output port, its system's context getter) of each derived column."""
    lp, parts = loop.dual_arm_loop, loop.station
    est, lyap, mon, clik, ctrl = lp.estimator, lp.lyapunov, loop.safety_monitor, lp.clik, lp.controller
    return [
        ("sigma_min", clik.get_sigma_min_output_port(), clik),
        ("arm_sigma_min", ctrl.get_sigma_min_output_port(), ctrl),
        ("damped", ctrl.get_damped_output_port(), ctrl),
        ("h", parts.get_h_output_port(), parts.diagram),
        ("h_ext", est.get_h_ext_output_port(), est),
        ("h_int", est.get_h_int_output_port(), est),
        ("V", lyap.get_V_output_port(), lyap),
        ("dissipation", lyap.get_dissipation_output_port(), lyap),
        ("monitor_signals", mon.get_signals_output_port(), mon),
    ]


def _assert_rows_equal(name, derived, expected):
    scale = max(1.0, float(np.abs(expected).max()))
    np.testing.assert_allclose(derived, expected, rtol=1e-12, atol=1e-12 * scale, err_msg=name)


@pytest.mark.parametrize("name, faults", [
    ("transport", {}),
    ("squeeze", {}),  # the force loop reads h every tick
    ("squeeze", {"wrist_bias": [1.0, -2.0, 0.5, 0.1, 0.0, -0.1] * 2}),  # the controller reads a faulted h
    # the controller reads a noisy q: its arm signals are those at the reading, not at x
    ("transport_ur3e", {"joint_position_noise_sigma": 0.02}),
])
def test_derived_columns_equal_the_systems_ports_at_the_sample_times(name, faults):
    loop = build_closed_loop(_scenario(name, **faults), analysis_systems=True)  # the estimator's ports too
    simulator = Simulator(loop.diagram)
    simulator.Initialize()
    root = simulator.get_context()
    period = loop.scenario.log_period
    seen = {}
    for k in SAMPLES:
        simulator.AdvanceTo(k * period)  # the logger's sample at k * period is the context here
        seen[k] = {col: np.array(port.Eval(system.GetMyContextFromRoot(root)), copy=True)
                   for col, port, system in _ports(loop)}
        if "wrist_bias" in faults:
            wrist = loop.faults.wrist
            seen[k]["h_reading"] = np.array(wrist.get_y_output_port().Eval(wrist.GetMyContextFromRoot(root)),
                                            copy=True)
    logs = collect_logs(loop, root)
    assert len(logs["t"]) == SAMPLES[-1] + 1
    # The run's own build leaves the estimator and the Lyapunov monitor out of its diagram and
    # derives their columns from unwired copies: the same run gives the same logs.
    shipped = build_closed_loop(_scenario(name, **faults))
    assert not {"estimator", "lyapunov"} & set(shipped.systems)
    assert not {"estimator", "lyapunov"} & {s.get_name() for s in shipped.diagram.GetSystems()}
    shipped_simulator = Simulator(shipped.diagram)
    shipped_simulator.AdvanceTo(SAMPLES[-1] * period)
    shipped_logs = collect_logs(shipped, shipped_simulator.get_context())
    assert set(shipped_logs) == set(logs)
    for col in logs:
        np.testing.assert_array_equal(shipped_logs[col], logs[col], err_msg=col)
    assert ("h_reading" in logs) == ("wrist_bias" in faults)
    moving = 0
    for k in SAMPLES:
        np.testing.assert_allclose(logs["t"][k], k * period, rtol=0, atol=1e-12)
        for col, expected in seen[k].items():
            _assert_rows_equal(f"{col} at sample {k}", logs[col][k], expected)
        moving += np.abs(seen[k]["h"]).max() > 1.0  # the comparison is not of zeros
    # Without the sensor's first reading (collect_logs alone) the sample before the first step is absent.
    assert np.all(np.isnan(logs["h"][0])) and np.all(np.isnan(logs["h_int"][0]))
    assert logs["measured_from"][0] == loop.station.plant.time_step()
    assert moving == len(SAMPLES)
    if "wrist_bias" in faults:  # the reading differs from the station's h by the bias, which the derived h lacks
        np.testing.assert_allclose(logs["h_reading"][-1] - logs["h"][-1], faults["wrist_bias"], atol=1e-9)


def test_every_flushed_chunk_holds_the_derived_columns_and_they_join_to_the_logs():
    loop = build_closed_loop(_scenario("transport"))
    chunks = []
    result = run_closed_loop(loop, flush=lambda chunk, status: chunks.append(chunk), flush_period=0.1)
    assert len(chunks) >= 3
    for chunk in chunks:
        assert set(chunk) == set(result.logs) - {"measured_from", "absolute_position_error",
                                                 "absolute_orientation_error", "relative_position_error",
                                                 "relative_orientation_error", "p_a", "R_a", "p_r_a", "R_r1"}
        assert not {"generalized_acceleration", "net_actuation", "reference"} & set(chunk)
    for name in chunks[0]:
        np.testing.assert_array_equal(np.concatenate([c[name] for c in chunks]), result.logs[name], err_msg=name)


def test_the_first_sample_is_the_sensors_first_reading_not_a_zero():
    """h[0] and h_int[0] are measured: the sensor's reading after the plant's first
    step (the wrench of that step, at the initial state), as a second simulation's
    sensor port gives it at t = dt; at rest, the hands carry the object's weight
    (their vertical forces sum to m g) and squeeze it by no more than they do later."""
    sc = _scenario("transport")
    sc.duration = 0.05
    loop = build_closed_loop(sc)
    logs = run_closed_loop(loop).logs
    assert logs["measured_from"][0] == 0.0
    h0 = logs["h"][0]
    simulator = Simulator(loop.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(loop.station.plant.time_step())
    parts = loop.station
    port = parts.get_h_output_port().Eval(parts.diagram.GetMyContextFromRoot(simulator.get_context()))
    np.testing.assert_array_equal(h0, port)
    m_g = loop.station.object_body.default_mass() * 9.81
    assert h0[2] + h0[8] == pytest.approx(m_g, rel=1e-3)
    assert min(h0[2], h0[8]) > 0.4 * m_g  # each hand carries about half
    assert np.linalg.norm(logs["h_int"][0, :3]) < 0.05 * m_g
