"""The power balance that lyapunov.png draws closes on a moving transport with
the inertia feed-forward on: dV/dt (finite differences of V (3.44)) against
-qdot^T Kd qdot + supply, where the supply holds the feed-forward's power."""

import numpy as np
import pytest

from dualarm_drake.analysis.energy import power_balance
from dualarm_drake.app.scenario import load_scenario
from dualarm_drake.app.simulation import build_closed_loop, run_closed_loop
from dualarm_drake.app.summary import energy_channels, feedforward_power


@pytest.fixture(scope="module")
def moving_transport():
    scenario = load_scenario("transport")
    assert scenario.controller.inertia_feedforward
    scenario.replay, scenario.duration = False, 1.5  # the carry lasts 3 s: the reference moves throughout
    loop = build_closed_loop(scenario)
    return loop, run_closed_loop(loop).logs


def test_the_balance_closes_with_the_feedforward_power(moving_transport):
    loop, logs = moving_transport
    t, V, D = logs["t"], logs["V"][:, 0], logs["dissipation"][:, 0]
    supply = energy_channels(loop, logs)["supply"][:, 0]
    b = power_balance(t, V, D)
    residual = b.residual - 0.5 * (supply[1:] + supply[:-1])
    n = loop.station.control_model.nq
    v = logs["x"][:, loop.station.plant.num_positions():][:, :n]
    ff = feedforward_power(loop.station.control_model, logs["x"][:, :n], v, logs["qdot_d"], t)
    without = residual + 0.5 * (ff[1:] + ff[:-1])
    assert D.max() > 50.0  # a real motion, not a rest
    assert np.abs(residual).max() < 1e-3 * D.max()
    assert np.abs(without).max() > 20 * np.abs(residual).max()  # the feed-forward's power is what closed it
