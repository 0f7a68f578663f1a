"""The authored iiwa 14 model against its parameter table, and the station's object inertia and gravity."""

import json

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from dualarm_drake.station.resources import model_path, models_dir, register_package
from dualarm_drake.tools.model_generation import (
    ARM_JOINTS,
    ARM_LINKS,
    FLANGE_FRAME,
    iiwa14_sdf_text,
    load_parameters,
)

PARAMS = load_parameters()


def _rpy(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _axis_angle(k, q):
    k = np.asarray(k, float) / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(q) * K + (1 - np.cos(q)) * K @ K


def table_fk(q):
    """Independent forward kinematics from the table: for each link, 4x4 pose in the base."""
    T = {"iiwa_link_0": np.eye(4)}
    for joint, qi in zip(ARM_JOINTS, q):
        j = PARAMS["joints"][joint]
        A = np.eye(4)
        A[:3, :3] = _rpy(*j["rpy"]) @ _axis_angle(j["axis"], qi)
        A[:3, 3] = j["xyz"]
        T[j["child"]] = T[j["parent"]] @ A
    F = np.eye(4)
    F[2, 3] = PARAMS["flange_offset_z"]
    T["flange"] = T["iiwa_link_7"] @ F
    return T


@pytest.fixture(scope="module")
def arm():
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    register_package(parser)
    instance = parser.AddModels(str(model_path("iiwa14.sdf")))[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", instance))
    plant.Finalize()
    return plant, instance


def test_committed_model_is_generated_from_table():
    assert model_path("iiwa14.sdf").read_text() == iiwa14_sdf_text(PARAMS), (
        "models/iiwa14.sdf is stale: run python -m dualarm_drake.tools.model_generation"
    )


def test_forward_kinematics_matches_table(arm):
    plant, instance = arm
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(7)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    worst_p = worst_R = 0.0
    for _ in range(50):
        q = rng.uniform(lo, hi)
        plant.SetPositions(context, q)
        expected = table_fk(q)
        for name in ARM_LINKS[1:] + ["flange"]:
            frame = plant.GetFrameByName(FLANGE_FRAME if name == "flange" else name, instance)
            X = plant.CalcRelativeTransform(context, plant.world_frame(), frame)
            worst_p = max(worst_p, np.abs(X.translation() - expected[name][:3, 3]).max())
            worst_R = max(worst_R, np.abs(X.rotation().matrix() - expected[name][:3, :3]).max())
    assert worst_p < 1e-9 and worst_R < 1e-9, (worst_p, worst_R)


def test_straight_arm_flange_height(arm):
    plant, instance = arm
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.zeros(7))
    X = plant.CalcRelativeTransform(context, plant.world_frame(), plant.GetFrameByName(FLANGE_FRAME, instance))
    np.testing.assert_allclose(X.translation(), [0.0, 0.0, 1.306], atol=1e-12)
    # The same from the table's segment lengths: 0.36 + 0.42 + 0.40 + 0.126 (KUKA data sheet).
    assert abs(table_fk(np.zeros(7))["flange"][2, 3] - (0.36 + 0.42 + 0.40 + 0.126)) < 1e-12


@pytest.mark.parametrize("link", ARM_LINKS)
def test_mass_properties_match_table(arm, link):
    plant, instance = arm
    M = plant.GetBodyByName(link, instance).default_spatial_inertia()
    L = PARAMS["links"][link]
    assert M.get_mass() == pytest.approx(L["mass"], abs=1e-12)
    np.testing.assert_allclose(M.get_com(), L["com"], atol=1e-12)
    I_cm = M.Shift(M.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
    ixx, iyy, izz, ixy, ixz, iyz = L["inertia"]
    np.testing.assert_allclose(I_cm, [[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], atol=1e-12)


def test_total_mass(arm):
    plant, instance = arm
    total = sum(plant.GetBodyByName(n, instance).default_mass() for n in ARM_LINKS[1:])
    assert total == pytest.approx(25.61, abs=1e-9)


@pytest.mark.parametrize("k", range(7))
def test_joint_limits_and_actuators_match_table(arm, k):
    plant, instance = arm
    name = ARM_JOINTS[k]
    j = PARAMS["joints"][name]
    joint = plant.GetJointByName(name, instance)
    assert joint.position_lower_limits()[0] == pytest.approx(j["lower"], abs=1e-12)
    assert joint.position_upper_limits()[0] == pytest.approx(j["upper"], abs=1e-12)
    assert joint.velocity_upper_limits()[0] == pytest.approx(j["velocity"], abs=1e-12)
    assert joint.acceleration_upper_limits()[0] == pytest.approx(j["acceleration"], abs=1e-12)
    actuator = plant.GetJointActuatorByName(name, instance)
    assert actuator.effort_limit() == pytest.approx(j["effort"], abs=1e-12)
    assert actuator.default_rotor_inertia() == pytest.approx(j["rotor_inertia"], abs=1e-15)
    assert actuator.default_gear_ratio() == pytest.approx(j["gear_ratio"], abs=1e-12)
    # Reflected inertia rho = I_rotor * N^2 reaches the mass matrix's diagonal.
    assert actuator.default_reflected_inertia() == pytest.approx(j["rotor_inertia"] * j["gear_ratio"] ** 2)


def test_reflected_inertia_enters_mass_matrix(arm):
    """M(q) of the model minus M(q) of the same model without rotors is diag(rho)."""
    plant, instance = arm
    context = plant.CreateDefaultContext()
    q = np.array(PARAMS["nominal_q"])
    plant.SetPositions(context, q)
    M = plant.CalcMassMatrix(context)
    bare = MultibodyPlant(0.0)
    parser = Parser(bare)
    register_package(parser)
    text = model_path("iiwa14.sdf").read_text()
    import re

    text = re.sub(r"<drake:rotor_inertia>.*?</drake:rotor_inertia>", "", text)
    bare_instance = parser.AddModelsFromString(text, "sdf")[0]
    bare.WeldFrames(bare.world_frame(), bare.GetFrameByName("iiwa_link_0", bare_instance))
    bare.Finalize()
    bare_context = bare.CreateDefaultContext()
    bare.SetPositions(bare_context, q)
    rho = [PARAMS["joints"][n]["rotor_inertia"] * PARAMS["joints"][n]["gear_ratio"] ** 2 for n in ARM_JOINTS]
    np.testing.assert_allclose(M - bare.CalcMassMatrix(bare_context), np.diag(rho), atol=1e-12)


def test_nothing_downloads_models():
    for path in models_dir().rglob("*"):
        if path.is_file() and path.suffix in (".sdf", ".yaml", ".xml", ".urdf"):
            assert "drake_models" not in path.read_text(), path


def test_missing_parameter_table(tmp_path):
    with pytest.raises(FileNotFoundError, match="parameter table not found"):
        load_parameters(tmp_path / "nope.json")


def test_malformed_parameter_table(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_parameters(bad)
    bad.write_text(json.dumps({**PARAMS, "joints": {k: v for k, v in PARAMS["joints"].items() if k != "iiwa_joint_4"}}))
    with pytest.raises(ValueError, match="iiwa_joint_4"):
        load_parameters(bad)


# ----------------------------------------------------------------------------
# the held object and gravity in the station (Drake's SpatialInertia, the plant's gravity)


@pytest.mark.parametrize("com", [(0.0, 0.0, 0.0), (0.06, 0.05, -0.04)])
def test_object_inertia_is_the_solid_box_about_its_centre_of_mass_shifted(com):
    """Closed form: I_Ocm = m/12 diag(sy^2 + sz^2, sx^2 + sz^2, sx^2 + sy^2),
    shifted to Oo by the parallel-axis theorem, I_Oo = I_Ocm + m (|p|^2 I - p p^T)."""
    from dualarm_drake.station.station import ObjectConfig, object_spatial_inertia

    obj = ObjectConfig(mass=4.0, size=[0.24, 0.2, 0.16], p_OoOcm_O=list(com))
    M = object_spatial_inertia(obj)
    m, (sx, sy, sz), p = obj.mass, obj.size, np.asarray(com)
    I_cm = m / 12 * np.diag([sy**2 + sz**2, sx**2 + sz**2, sx**2 + sy**2])
    I_Oo = I_cm + m * (p @ p * np.eye(3) - np.outer(p, p))
    assert M.get_mass() == pytest.approx(m, abs=1e-15)
    np.testing.assert_allclose(M.get_com(), p, rtol=0, atol=1e-15)
    np.testing.assert_allclose(M.CalcRotationalInertia().CopyToFullMatrix3(), I_Oo, rtol=0, atol=1e-15)


def test_object_gravity_wrench_uses_the_plants_gravity():
    """g_o = [-m g_W; 0] (3.30) with Drake's default gravity, 9.81 m/s^2 down."""
    from dualarm_drake.station.station import MakeDualArmStation, ObjectConfig, StationConfig

    parts = MakeDualArmStation(StationConfig(object=ObjectConfig(mass=2.5)))
    np.testing.assert_array_equal(parts.plant.gravity_field().gravity_vector(), [0.0, 0.0, -9.81])
    np.testing.assert_allclose(parts.g_o(), [0.0, 0.0, 2.5 * 9.81, 0.0, 0.0, 0.0], rtol=0, atol=1e-14)
