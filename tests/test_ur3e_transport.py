"""The shipped UR3e transports (transport_ur3e: square J; transport_mixed: iiwa +
UR3e) in the real Simulator: the object goes where the scenario says with the
grasp held, no commanded torque leaves the effort limits (the peak share is
measured, for both laws on the square case), and at rest the filtered law
commands the static torques g + J^T W# g_o of tests/ur3e_statics.py."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from ur3e_statics import SceneArms, static_hold

from dualarm_drake.station.resources import model_path

pytestmark = pytest.mark.slow

RUNS = [("transport_ur3e", "filtered"), ("transport_ur3e", "pd"), ("transport_mixed", "filtered")]
SCENES = {"transport_ur3e": "dual_ur3e.dmd.yaml", "transport_mixed": "iiwa_ur3e.dmd.yaml"}
# The largest share of an effort limit the run may command (measured 0.28 for
# every run: the static load of tests/test_ur3e_scenes.py, the motion is slow).
MAX_SHARE = 0.32


@pytest.fixture(scope="module", params=RUNS, ids=[f"{s}-{m}" for s, m in RUNS])
def run(request, shipped_run):
    name, mode = request.param
    return name, mode, *shipped_run(name, mode)


@pytest.fixture(scope="module", params=[r for r in RUNS if r[1] == "filtered"], ids=lambda r: f"{r[0]}-{r[1]}")
def filtered_run(request, shipped_run):
    name, mode = request.param
    return name, mode, *shipped_run(name, mode)


def test_object_arrives_with_the_grasp_held(run):
    name, mode, scenario, loop, result = run
    plant = loop.station.plant
    context = plant.CreateDefaultContext()
    nq = plant.num_positions()
    plant.SetPositions(context, result.logs["x"][-1][:nq])
    X_WO = plant.EvalBodyPoseInWorld(context, loop.station.object_body)
    (wp,) = scenario.waypoints
    np.testing.assert_allclose(X_WO.translation(), wp.p_Wa, atol=1e-4)
    R_goal = RotationMatrix(RollPitchYaw(np.radians(wp.rpy_Wa_deg)))
    assert (R_goal.inverse() @ X_WO.rotation()).ToAngleAxis().angle() < np.radians(0.01)
    m = result.metrics
    print(f"{name} ({mode}): tracking {m['absolute_position_error_max_m']:.2e} m, "
          f"internal force {m['internal_force_max_N']:.3f} N, gap {m['closed_chain_gap_max_m']:.1e} m")
    assert m["absolute_position_error_max_m"] < 1e-4
    assert m["relative_position_error_max_m"] < 1e-5 and m["relative_orientation_error_max_rad"] < 1e-5
    assert m["closed_chain_gap_max_m"] < 1e-5
    # The sample at t = 0 is the first step's reading, the start's transient from rest (1.86 N in the
    # mixed scene, whose first step is not static): bounded apart; the carry from the next sample on.
    f_int = np.linalg.norm(result.logs["h_int"][:, :3], axis=1)
    assert m["internal_force_max_N"] == f_int.max() and f_int[0] < 3.0
    assert f_int[1:].max() < 1.0


def test_commanded_torques_stay_inside_the_effort_limits(run):
    name, mode, scenario, loop, result = run
    limits = loop.station.plant.GetEffortUpperLimits()
    share = np.abs(result.logs["tau_commanded"]).max(axis=0) / limits
    print(f"{name} ({mode}): peak commanded torque {share.max():.3f} of its limit (joint {share.argmax() + 1})")
    assert result.metrics["saturated_samples"] == 0
    assert share.max() < MAX_SHARE


def test_filtered_law_at_rest_commands_the_static_torques(filtered_run):
    """After the motion (1.5 s of hold), tau = g(q) + J^T W# g_o (3.32), (3.34) at
    the simulated q, from an independent plant of the scene (the filtered law
    only: the PD law's rest torques carry the internal force its error leaves)."""
    name, mode, scenario, loop, result = filtered_run
    scene = SceneArms(model_path(SCENES[name]))
    q = result.logs["x"][-1][:scene.plant.num_positions()]
    q_arms = [q[idx] for *_, idx in scene.arms]
    for arm, q_arm in enumerate(q_arms):
        scene.set_arm(arm, q_arm)
    obj = scenario.station.object
    X_G1O = RigidTransform([obj.size[0] / 2, 0.0, 0.0])
    X_WO = scene.X_WG(0) @ X_G1O
    tau_1, tau_2, *_ = static_hold(scene, q_arms, obj.mass, obj.p_OoOcm_O, X_WO)
    tau = result.logs["tau_commanded"][-1]
    # Measured: within 1e-4 N m (square case) and 9.4e-4 N m (mixed pair: the
    # iiwa's null-space motion has not quite settled).
    np.testing.assert_allclose(tau, np.concatenate([tau_1, tau_2]), atol=3e-3)
