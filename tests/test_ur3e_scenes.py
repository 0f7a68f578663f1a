"""The UR3e scenes (models/dual_ur3e.dmd.yaml, models/iiwa_ur3e.dmd.yaml) and their
shipped transport scenarios, with plain Drake plants (tests/ur3e_statics.py):
the arms' convention, the seeds the scenarios document, and the static joint
torques that hold the object, h = W# g_o (3.32), (3.34), against the effort
limits along the scenario's path."""

from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from independent_algebra import grasp_matrices
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.tree import MultibodyForces, RevoluteJoint, WeldJoint
from ur3e_statics import SceneArms, rigid_transport_poses, static_hold

from dualarm_drake.app.scenario import SCENARIO_DIR
from dualarm_drake.station.resources import model_path
from dualarm_drake.station.singularities import jacobian_sigma_min, ur3e_singularity_measures

# The arms' holds at the default X_WO (the scenarios' seeds): a UR3e of either
# scene, and the iiwa of iiwa_ur3e (the hold nearest the project's iiwa seed).
UR3E_HOLD = [0.0, -1.2174, 2.1105, 2.2485, -1.5708, 0.0]
IIWA_HOLD = [0.0, -0.2345, 0.0, -1.6002, 0.0, 0.2052, 0.0]

# scenario -> (scene file, arm names, the seeds written in the scenario file,
#              largest share of an effort limit per arm it may use, smallest sigma_min per arm)
CASES = {
    "transport_ur3e": ("dual_ur3e.dmd.yaml", ("ur3e_1", "ur3e_2"), (UR3E_HOLD, UR3E_HOLD), (0.30, 0.30),
                       (0.10, 0.10)),
    "transport_mixed": ("iiwa_ur3e.dmd.yaml", ("iiwa_1", "ur3e_2"), (IIWA_HOLD, UR3E_HOLD), (0.18, 0.30),
                        (0.07, 0.10)),
}
N_PATH = 21
OFF_CENTRE_COM = [0.03, 0.02, -0.02]


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    name = request.param
    scene_file, names, seeds, max_share, min_sigma = CASES[name]
    return name, SceneArms(model_path(scene_file)), names, seeds, max_share, min_sigma


def load_scenario(name):
    """The fields of a shipped scenario file that these tests use, read as plain
    YAML (the files use no tags), so that the tests do not depend on the
    station's config types: the object, the per-arm seeds, the waypoint."""
    raw = yaml.safe_load((SCENARIO_DIR / f"{name}.yaml").read_text())
    station, obj = raw["station"], raw["station"]["object"]
    assert set(obj["X_WO"]) == {"translation"}
    (wp,) = raw["waypoints"]
    assert set(wp) == {"name", "duration", "p_Wa", "rpy_Wa_deg"}  # a rigid transport of the absolute frame
    return SimpleNamespace(mass=float(obj["mass"]), size=obj["size"], X_WO=RigidTransform(obj["X_WO"]["translation"]),
                           q_seeds=[np.asarray(q, dtype=float) for q in station["q_seeds"]], waypoint=wp,
                           scene_file=station["scene_file"])


def _seeds(scenario, documented):
    """The scenario's per-arm seeds, which must be the ones documented here."""
    for q, q_doc in zip(scenario.q_seeds, documented):
        np.testing.assert_array_equal(q, q_doc)
    return scenario.q_seeds


def _grasps(scenario):
    half = scenario.size[0] / 2
    return RigidTransform([-half, 0.0, 0.0]), RigidTransform([half, 0.0, 0.0])


def _X_WO0(scenario):
    return scenario.X_WO


def _path(scenario):
    """X_WO along the single rigid-transport waypoint (p_a = p_O and R_a = R_O:
    the grasp frames are aligned with O and symmetric about it)."""
    wp = scenario.waypoint
    R1 = RotationMatrix(RollPitchYaw(np.radians(wp["rpy_Wa_deg"])))
    return rigid_transport_poses(_X_WO0(scenario), wp["p_Wa"], R1, N_PATH)


def test_scene_holds_two_arms_in_order_welded_to_the_world(case):
    name, scene, names, *_ = case
    assert load_scenario(name).scene_file == f"package://dualarm_drake/{CASES[name][0]}"
    plant = scene.plant
    assert tuple(a[0] for a in scene.arms) == names  # arm 1 first, in directive order
    n_joints = {"ur3e": 6, "iiwa": 7}
    for arm_name, instance, _, idx in scene.arms:
        assert len(idx) == n_joints[arm_name[:4]]
        for j in plant.GetJointIndices(instance):
            joint = plant.get_joint(j)
            assert isinstance(joint, (RevoluteJoint, WeldJoint)), joint.name()
        base = plant.GetBodyByName("ur_base_link" if arm_name.startswith("ur3e") else "iiwa_link_0", instance)
        assert not base.is_floating_base_body()
        assert isinstance(_joint_to_world(plant, base), WeldJoint)
    assert plant.num_positions() == sum(len(a[3]) for a in scene.arms)


def _joint_to_world(plant, body):
    for index in plant.GetJointIndices():
        joint = plant.get_joint(index)
        if joint.child_body().index() == body.index():
            assert joint.parent_body().index() == plant.world_body().index()
            return joint
    raise AssertionError(f"{body.name()} has no joint to its parent")


def test_documented_seeds_hold_the_object_at_the_start(case):
    """The seeds the scenario names solve the closed chain at its X_WO (to the
    4 decimals written), with the grasp frames aligned with O (x from hand 1
    to hand 2, z up) and G1, G2 on the -x and +x faces."""
    name, scene, names, seeds, *_ = case
    scenario = load_scenario(name)
    X_WO = _X_WO0(scenario)
    X_OG = _grasps(scenario)
    holds = [IIWA_HOLD if n.startswith("iiwa") else UR3E_HOLD for n in names]
    for arm, q_hold in enumerate(holds):
        scene.set_arm(arm, q_hold)
        X = scene.X_WG(arm)
        X_desired = X_WO @ X_OG[arm]
        assert np.abs(X.translation() - X_desired.translation()).max() < 5e-4
        assert np.abs(X.rotation().matrix() - X_desired.rotation().matrix()).max() < 5e-4
        q = scene.solve(arm, X_desired, _seeds(scenario, seeds)[arm])
        np.testing.assert_allclose(q, q_hold, atol=6e-5)  # the seed's branch, the documented posture


@pytest.mark.parametrize("com", [[0.0, 0.0, 0.0], OFF_CENTRE_COM], ids=["centred", "off-centre"])
def test_static_torques_stay_inside_the_effort_limits_along_the_path(case, com):
    """tau_i = g_i(q_i) + J_WGi^T h_i with h = W# g_o, at the start and along the
    scenario's path, inside UR's (and the iiwa's) effort limits with margin;
    the arms stay away from singularities (sigma_min of J_WGi, and the UR3e's
    closed-form measures)."""
    name, scene, names, seeds, max_share, min_sigma = case
    scenario = load_scenario(name)
    X_OG = _grasps(scenario)
    mass = scenario.mass
    q = _seeds(scenario, seeds)
    worst = np.zeros(2)
    lowest_sigma = np.full(2, np.inf)
    for X_WO in _path(scenario):
        q = [scene.solve(arm, X_WO @ X_OG[arm], q[arm]) for arm in (0, 1)]
        tau_1, tau_2, h, W, Wp = static_hold(scene, q, mass, com, X_WO)
        for arm, tau in enumerate((tau_1, tau_2)):
            worst[arm] = max(worst[arm], np.max(np.abs(tau) / scene.effort_limits(arm)))
            _, instance, frame, _ = scene.arms[arm]
            lowest_sigma[arm] = min(lowest_sigma[arm], jacobian_sigma_min(scene.plant, scene.context, frame,
                                                                           instance))
            if names[arm].startswith("ur3e"):
                m = ur3e_singularity_measures(q[arm])
                assert m["wrist"] > 0.8 and m["elbow"] > 0.8 and m["shoulder"] > 0.18, m
    assert np.all(worst < max_share), worst
    assert np.all(worst > 0.05)  # the load is there at all
    assert np.all(lowest_sigma > min_sigma), lowest_sigma


def test_load_sharing_and_torques_against_drake_inverse_dynamics(case):
    """At the start (off-centre COM): W W# = I, W h = g_o, the internal part
    V# h = 0 (3.60), and tau_i equals Drake's inverse dynamics at rest with the
    object's reaction -h_i applied to the arm at its grasp point."""
    name, scene, names, seeds, *_ = case
    scenario = load_scenario(name)
    X_WO = _X_WO0(scenario)
    X_OG = _grasps(scenario)
    mass = scenario.mass
    q = [scene.solve(arm, X_WO @ X_OG[arm], _seeds(scenario, seeds)[arm]) for arm in (0, 1)]
    tau_1, tau_2, h, W, Wp = static_hold(scene, q, mass, OFF_CENTRE_COM, X_WO)
    g_o = np.array([0.0, 0.0, mass * 9.81, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(W @ Wp, np.eye(6), atol=1e-15)
    np.testing.assert_allclose(W @ h, g_o, atol=1e-13)
    p1, p2 = scene.X_WG(0).translation(), scene.X_WG(1).translation()
    _, _, _, Vd = grasp_matrices(p1, p2, X_WO @ np.asarray(OFF_CENTRE_COM))
    np.testing.assert_allclose(Vd @ h, 0.0, atol=1e-12)
    plant, context = scene.plant, scene.context
    forces = MultibodyForces(plant)
    for arm in (0, 1):
        frame = scene.arms[arm][2]
        body = frame.body()
        f_i, mu_i = h[6 * arm:6 * arm + 3], h[6 * arm + 3:6 * arm + 6]
        p_BoG_W = plant.CalcRelativeTransform(context, plant.world_frame(), body.body_frame()).rotation() @ \
            frame.GetFixedPoseInBodyFrame().translation()
        # -h_i at G is, about Bo, torque -(mu_i + p_BoG x f_i) and force -f_i.
        F_Bo_W = SpatialForce(-(mu_i + np.cross(p_BoG_W, f_i)), -f_i)
        body.AddInForce(context, np.zeros(3), F_Bo_W, plant.world_frame(), forces)
    forces.mutable_generalized_forces()[:] += plant.CalcGravityGeneralizedForces(context)
    tau = plant.CalcInverseDynamics(context, np.zeros(plant.num_velocities()), forces)
    for arm, tau_arm in enumerate((tau_1, tau_2)):
        np.testing.assert_allclose(tau[scene.arms[arm][3]], tau_arm, atol=1e-11)


def test_rotated_scene_holds_in_the_same_posture_with_the_same_torques():
    """dual_ur3e_rotated turns the bases by 30 deg and 160 deg about z where
    dual_ur3e has 0 and 180 deg: the hold at the same X_WO is the same posture
    with q1 = -30 deg and +20 deg, and the static joint torques are the same."""
    plain, rotated = SceneArms(model_path("dual_ur3e.dmd.yaml")), SceneArms(model_path("dual_ur3e_rotated.dmd.yaml"))
    assert [a[0] for a in rotated.arms] == ["ur3e_1", "ur3e_2"]
    X_WO = RigidTransform([0.0, 0.0, 0.85])
    X_OG = RigidTransform([-0.08, 0.0, 0.0]), RigidTransform([0.08, 0.0, 0.0])
    q_plain = [plain.solve(arm, X_WO @ X_OG[arm], np.array(UR3E_HOLD)) for arm in (0, 1)]
    q_rot = [rotated.solve(arm, X_WO @ X_OG[arm], np.array(UR3E_HOLD)) for arm in (0, 1)]
    for arm, turn in ((0, np.radians(30.0)), (1, np.radians(-20.0))):
        np.testing.assert_allclose(q_rot[arm], q_plain[arm] - np.eye(6)[0] * turn, atol=1e-10)
    tau_plain = static_hold(plain, q_plain, 1.5, OFF_CENTRE_COM, X_WO)[:2]
    tau_rot = static_hold(rotated, q_rot, 1.5, OFF_CENTRE_COM, X_WO)[:2]
    np.testing.assert_allclose(np.concatenate(tau_rot), np.concatenate(tau_plain), atol=1e-10)


@pytest.mark.parametrize("name", sorted(CASES))
def test_ur3e_gains_follow_their_rule(name):
    """kp = w^2 m_ii and kd = 2 w m_ii (w = 25 rad/s) for each UR3e joint, m_ii the
    diagonal of the arm's mass matrix plus half the box's spatial inertia about
    its grasp point reflected through J_WG (M_G / 2 mapped by J^T M J), at the
    hold; the scenario's numbers are these rounded (within -20 % / +70 %: wrist
    3's kp = 1.24 N m/rad is rounded up to 2)."""
    scene_file, names, seeds, *_ = CASES[name]
    scene = SceneArms(model_path(scene_file))
    raw = yaml.safe_load((SCENARIO_DIR / f"{name}.yaml").read_text())["controller"]
    scenario = load_scenario(name)
    X_OG = _grasps(scenario)
    start = 0
    for arm, (arm_name, _, _, idx) in enumerate(scene.arms):
        n = len(idx)
        kp, kd = np.array(raw["kp"][start:start + n]), np.array(raw["kd"][start:start + n])
        start += n
        if not arm_name.startswith("ur3e"):
            continue
        q = scene.solve(arm, scenario.X_WO @ X_OG[arm], seeds[arm])
        scene.set_arm(arm, q)
        M_arm = scene.plant.CalcMassMatrix(scene.context)[np.ix_(idx, idx)]
        # The box (solid, size s, mass m) about grasp point Gi, in W (O aligned with W here),
        # linear rows first: [[m I, -m S(c)], [m S(c), I_G]] with c = p_GO.
        m, (sx, sy, sz) = scenario.mass, scenario.size
        c = -X_OG[arm].translation()
        S = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
        I_O = m / 12 * np.diag([sy**2 + sz**2, sx**2 + sz**2, sx**2 + sy**2])
        I_G = I_O + m * (c @ c * np.eye(3) - np.outer(c, c))
        M_G = np.block([[m * np.eye(3), -m * S], [m * S, I_G]])
        J = scene.J_WG(arm)
        m_ii = np.diag(M_arm) + np.diag(J.T @ (M_G / 2) @ J)
        w = 25.0
        for gains, rule in ((kp, w**2 * m_ii), (kd, 2 * w * m_ii)):
            ratio = gains / rule
            assert np.all(ratio > 0.8) and np.all(ratio < 1.7), (arm_name, np.round(ratio, 2))
