"""The authored UR3e model against its parameter table (the project's copy,
models/ur3e_parameters.json): generated file, forward kinematics (the table's
fk_check poses, the chain of joint origins, and DH tables written out here),
mass properties, limits and actuators."""

import json

import numpy as np
import pytest
from independent_algebra import Rx, Ry, Rz, rot_axis
from pydrake.multibody.tree import RevoluteJoint
from ur3e_statics import ur3e_plant

from dualarm_drake.station.resources import model_path
from dualarm_drake.tools.ur3e_model import (
    TOOL_FRAME,
    UR3E_JOINTS,
    UR3E_LINKS,
    UR_BASE_FRAME,
    load_ur3e_parameters,
    ur3e_sdf_text,
)

PARAMS = load_ur3e_parameters()

# UR's published UR3e limits (user manual, "max joint torques"), written out here
# so that a table carrying the description's efforts (330/330/150/54/54/54) fails.
UR_EFFORT = [56.0, 56.0, 28.0, 12.0, 12.0, 12.0]
UR_VELOCITY_DEG = [180.0, 180.0, 180.0, 360.0, 360.0, 360.0]
UR_POSITION_DEG = [360.0, 360.0, 180.0, 360.0, 360.0, 360.0]


@pytest.fixture(scope="module")
def arm():
    plant, instance = ur3e_plant()
    return plant, instance


def rpy_matrix(r, p, y):
    return Rz(y) @ Ry(p) @ Rx(r)


def _pose(plant, context, name, instance):
    X = plant.CalcRelativeTransform(context, plant.world_frame(), plant.GetFrameByName(name, instance))
    return X.GetAsMatrix4()


def table_chain_fk(q):
    """Each link's pose in ur_base_link from the table's joint origins and axes
    (URDF convention: T_child = T_parent Trans(xyz) R(rpy) R(axis, q))."""
    T = {"ur_base_link": np.eye(4)}
    for name, qi in zip(UR3E_JOINTS, q):
        j = PARAMS["joints"][name]
        A = np.eye(4)
        A[:3, :3] = rpy_matrix(*j["rpy"]) @ rot_axis(j["axis"], qi)
        A[:3, 3] = j["xyz"]
        T[j["child"]] = T[j["parent"]] @ A
    t = PARAMS["tool0"]
    A = np.eye(4)
    A[:3, :3] = rpy_matrix(*t["rpy"])
    A[:3, 3] = t["xyz"]
    T["tool0"] = T[t["parent"]] @ A
    return T


def dh_fk(q, d, a, alpha):
    """tool0 in ur_base_link by standard DH, A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i),
    from UR's Base frame, which is ur_base_link turned by pi about z."""
    T = np.diag([-1.0, -1.0, 1.0, 1.0])
    for qi, di, ai, al in zip(q, d, a, alpha):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(al), np.sin(al)
        T = T @ np.array([[ct, -st * ca, st * sa, ai * ct], [st, ct * ca, -ct * sa, ai * st], [0, sa, ca, di],
                          [0, 0, 0, 1]])
    return T


def model_dh_lengths():
    """The model's DH lengths from the table's joint origins: the pan joint sits
    d1 up; the elbow and wrist 1 sit a2, a3 along the upper arm and forearm
    (their z); the offsets along the three parallel axes (y of the shoulder,
    upper arm and wrist 1 links) add to d4; wrist 3 sits d5 along wrist 2's
    axis; tool0 sits d6 along wrist 3's axis."""
    j = [PARAMS["joints"][n]["xyz"] for n in UR3E_JOINTS]
    d = [j[0][2], 0.0, 0.0, j[1][1] + j[2][1] + j[4][1], j[5][2], PARAMS["tool0"]["xyz"][1]]
    a = [0.0, -j[2][2], -j[3][2], 0.0, 0.0, 0.0]
    return d, a


def test_committed_model_is_generated_from_table():
    assert model_path("ur3e.sdf").read_text() == ur3e_sdf_text(PARAMS), (
        "models/ur3e.sdf is stale: run python -m dualarm_drake.tools.model_generation"
    )


def test_six_revolute_actuated_joints(arm):
    plant, instance = arm
    assert plant.num_positions() == plant.num_velocities() == plant.num_actuators() == 6
    for k, name in enumerate(UR3E_JOINTS):
        joint = plant.GetJointByName(name, instance)
        assert isinstance(joint, RevoluteJoint) and joint.position_start() == k
        np.testing.assert_array_equal(joint.revolute_axis(), PARAMS["joints"][name]["axis"])
        assert joint.default_damping() == 0.0
        actuator = plant.GetJointActuatorByName(name, instance)
        assert actuator.input_start() == k
        # The table gives no rotor inertia: the model has none.
        assert actuator.default_rotor_inertia() == 0.0 and actuator.default_reflected_inertia() == 0.0


@pytest.mark.parametrize("case", sorted(PARAMS["fk_check"]))
def test_forward_kinematics_at_the_tables_fk_check_poses(arm, case):
    """tool0 in ur_base_link against the table's poses (given to 1e-9)."""
    plant, instance = arm
    check = PARAMS["fk_check"][case]
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, check["q"])
    X = _pose(plant, context, TOOL_FRAME, instance)
    err_p = np.abs(X[:3, 3] - check["p_B_tool0"]).max()
    err_R = np.abs(X[:3, :3] - np.array(check["R_B_tool0_rows"])).max()
    assert err_p < 1e-9 and err_R < 1e-9, (case, err_p, err_R)


def test_forward_kinematics_matches_the_chain_of_joint_origins(arm):
    plant, instance = arm
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(11)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    worst = 0.0
    for _ in range(40):
        q = rng.uniform(lo, hi)
        plant.SetPositions(context, q)
        expected = table_chain_fk(q)
        for name in UR3E_LINKS[1:] + ("tool0",):
            X = _pose(plant, context, TOOL_FRAME if name == "tool0" else name, instance)
            worst = max(worst, np.abs(X - expected[name]).max())
    assert worst < 1e-12, worst


def test_forward_kinematics_matches_dh_tables(arm):
    """The model is a DH arm: with its millimetre lengths, standard DH gives its
    tool0 to round-off; UR's official DH lengths differ by at most 1.5e-4 m
    each, so tool0 moves by at most their sum (triangle inequality)."""
    plant, instance = arm
    context = plant.CreateDefaultContext()
    d, a = model_dh_lengths()
    np.testing.assert_allclose(d, [0.152, 0.0, 0.0, 0.131, 0.085, 0.092], atol=1e-15)
    np.testing.assert_allclose(a, [0.0, -0.244, -0.213, 0.0, 0.0, 0.0], atol=1e-15)
    official = PARAMS["dh_official"]
    alpha = [np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0]
    np.testing.assert_allclose(official["alpha"], alpha, atol=1e-15)
    bound = np.abs(np.subtract(official["d"], d)).sum() + np.abs(np.subtract(official["a"], a)).sum()
    assert bound < 1.5e-3
    rng = np.random.default_rng(5)
    worst_model = worst_official = 0.0
    for _ in range(200):
        q = rng.uniform(-np.pi, np.pi, 6)
        plant.SetPositions(context, q)
        X = _pose(plant, context, TOOL_FRAME, instance)
        worst_model = max(worst_model, np.abs(X - dh_fk(q, d, a, alpha)).max())
        T = dh_fk(q, official["d"], official["a"], official["alpha"])
        worst_official = max(worst_official, np.linalg.norm(X[:3, 3] - T[:3, 3]))
        np.testing.assert_allclose(X[:3, :3], T[:3, :3], atol=1e-12)  # lengths do not turn frames
    assert worst_model < 1e-12, worst_model
    assert 2e-4 < worst_official <= bound, (worst_official, bound)


def test_ur_base_frame_is_turned_half_a_turn(arm):
    plant, instance = arm
    X = _pose(plant, plant.CreateDefaultContext(), UR_BASE_FRAME, instance)
    np.testing.assert_allclose(X, np.diag([-1.0, -1.0, 1.0, 1.0]), atol=1e-15)


def test_straight_up_tool_height(arm):
    plant, instance = arm
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, [0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0])
    X = _pose(plant, context, TOOL_FRAME, instance)
    # d1 + |a2| + |a3| + d5 = 0.152 + 0.244 + 0.213 + 0.085, and the tool sideways by d4 + d6.
    np.testing.assert_allclose(X[:3, 3], [0.0, 0.131 + 0.092, 0.152 + 0.244 + 0.213 + 0.085], atol=1e-12)
    assert PARAMS["tool0_height_straight_up"] == pytest.approx(0.694, abs=1e-12)


@pytest.mark.parametrize("link", UR3E_LINKS)
def test_mass_properties_match_table(arm, link):
    """Mass, COM and the inertia about the COM, turned from the table's
    principal frame (com_rpy) into the link frame: I = R I_p R^T."""
    plant, instance = arm
    M = plant.GetBodyByName(link, instance).default_spatial_inertia()
    L = PARAMS["links"][link]
    assert M.get_mass() == pytest.approx(L["mass"], abs=1e-12)
    np.testing.assert_allclose(M.get_com(), L["com"], atol=1e-12)
    ixx, iyy, izz, ixy, ixz, iyz = L["inertia"]
    R = rpy_matrix(*L["com_rpy"])
    I_expected = R @ np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]) @ R.T
    I_cm = M.Shift(M.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
    np.testing.assert_allclose(I_cm, I_expected, atol=1e-15)


def test_total_moving_mass(arm):
    plant, instance = arm
    total = sum(plant.GetBodyByName(n, instance).default_mass() for n in UR3E_LINKS[1:])
    assert total == pytest.approx(2.0 + 3.42 + 1.26 + 0.8 + 0.8 + 0.35, abs=1e-12)


@pytest.mark.parametrize("k", range(6))
def test_limits_are_urs_published_ones(arm, k):
    plant, instance = arm
    name = UR3E_JOINTS[k]
    j = PARAMS["joints"][name]
    joint = plant.GetJointByName(name, instance)
    assert joint.position_lower_limits()[0] == pytest.approx(-np.radians(UR_POSITION_DEG[k]), abs=1e-12)
    assert joint.position_upper_limits()[0] == pytest.approx(np.radians(UR_POSITION_DEG[k]), abs=1e-12)
    assert joint.velocity_upper_limits()[0] == pytest.approx(np.radians(UR_VELOCITY_DEG[k]), abs=1e-12)
    assert (j["lower"], j["upper"], j["velocity"]) == (
        joint.position_lower_limits()[0], joint.position_upper_limits()[0], joint.velocity_upper_limits()[0])
    actuator = plant.GetJointActuatorByName(name, instance)
    assert actuator.effort_limit() == UR_EFFORT[k] == j["effort"]
    assert j["description_effort"] > actuator.effort_limit()  # the description's numbers are not used


def test_missing_and_malformed_tables(tmp_path):
    with pytest.raises(FileNotFoundError, match="parameter table not found"):
        load_ur3e_parameters(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_ur3e_parameters(bad)
    joints = {k: v for k, v in PARAMS["joints"].items() if k != "ur_elbow_joint"}
    bad.write_text(json.dumps({**PARAMS, "joints": joints}))
    with pytest.raises(ValueError, match="ur_elbow_joint"):
        load_ur3e_parameters(bad)
    joints = {**PARAMS["joints"], "ur_wrist_2_joint": {**PARAMS["joints"]["ur_wrist_2_joint"], "type": "prismatic"}}
    bad.write_text(json.dumps({**PARAMS, "joints": joints}))
    with pytest.raises(ValueError, match="ur_wrist_2_joint is not revolute"):
        load_ur3e_parameters(bad)
