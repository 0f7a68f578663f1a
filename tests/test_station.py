"""The dual-arm station: closed chain, wrist wrenches, and the static hold."""

import numpy as np
import pytest
from pydrake.common.schema import Rotation, Transform

from dualarm_drake.app.hold import run_static_hold
from dualarm_drake.station.closed_chain_ik import UnreachableError
from dualarm_drake.station.station import MakeDualArmStation, ObjectConfig, StationConfig, closed_chain_gap

ROTATED_SCENE = "package://dualarm_drake/dual_iiwa_rotated.dmd.yaml"
OFF_CENTRE = [0.06, 0.05, -0.04]


def _config(scene=None, com=(0.0, 0.0, 0.0), mass=4.0, X_WO=None):
    c = StationConfig(object=ObjectConfig(mass=mass, p_OoOcm_O=list(com)))
    if scene:
        c.scene_file = scene
    if X_WO is not None:
        c.object.X_WO = X_WO
    return c


def test_state_is_two_arms_only():
    parts = MakeDualArmStation()
    assert parts.plant.num_multibody_states() == 28
    assert parts.plant.time_step() == 0.001
    assert parts.plant.get_discrete_contact_approximation().name == "kSap"
    assert parts.plant.num_constraints() == 1


@pytest.mark.parametrize("scene", [None, ROTATED_SCENE])
def test_initial_configuration_closes_the_chain(scene):
    X_WO = Transform(translation=[0.05, 0.1, 0.8], rotation=Rotation.Rpy(deg=[5.0, -8.0, 20.0]))
    parts = MakeDualArmStation(_config(scene, X_WO=X_WO))
    plant = parts.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, parts.q0)
    W = plant.world_frame()
    X_WO_expected = X_WO.GetDeterministicValue()
    for G, X_OG in zip(parts.arms.grasp_frames, (parts.X_OG1, parts.X_OG2)):
        X_WG = plant.CalcRelativeTransform(context, W, G)
        X_err = (X_WO_expected @ X_OG).inverse() @ X_WG
        assert np.linalg.norm(X_err.translation()) < 1e-9
        assert X_err.rotation().ToAngleAxis().angle() < 1e-9
    # The object, placed by the weld joint on hand 1, is where it was asked to be.
    X_WO_sim = plant.EvalBodyPoseInWorld(context, parts.object_body)
    assert np.linalg.norm(X_WO_sim.translation() - X_WO_expected.translation()) < 1e-9
    assert closed_chain_gap(parts, context) < 1e-9
    assert np.all(parts.q0 >= plant.GetPositionLowerLimits()) and np.all(parts.q0 <= plant.GetPositionUpperLimits())


def _check_hold(result, com_W=None):
    """The measured wrenches of a 2 s hold against physics computed here."""
    h = result.h[len(result.h) // 2 :]  # second half of the run
    weight = result.g_o[2]
    f_sum = h[:, 0:3] + h[:, 6:9]
    assert np.abs(f_sum[:, 2] - weight).max() < 0.005 * weight
    assert np.abs(f_sum[:, :2]).max() < 0.005 * weight
    # Moments about the centre of mass balance (h_ext = W h = g_o, from the cross product).
    p1, p2, p_o = result.p1, result.p2, result.p_o
    moment = h[:, 3:6] + h[:, 9:12] + np.cross(p1 - p_o, h[:, 0:3]) + np.cross(p2 - p_o, h[:, 6:9])
    assert np.abs(moment).max() < 0.005 * weight * np.linalg.norm(p2 - p1)
    # The load sharing asked for: h = W# g_o; no internal force.
    np.testing.assert_allclose(h, np.tile(result.h_expected, (len(h), 1)), atol=0.02)
    assert np.abs(result.h_int[:, :3]).max() < 0.5
    assert np.abs(result.h_int[:, 3:]).max() < 0.05
    assert result.closed_chain_gap < 1e-5
    assert np.abs(result.x[:, :14] - result.q0).max() < 1e-4  # no drift
    assert np.abs(result.x[:, 14:]).max() < 1e-3


@pytest.mark.parametrize(
    "scene,com",
    [(None, (0.0, 0.0, 0.0)), (None, OFF_CENTRE), (ROTATED_SCENE, (0.0, 0.0, 0.0)), (ROTATED_SCENE, OFF_CENTRE)],
    ids=["default-centred", "default-off-centre", "rotated-centred", "rotated-off-centre"],
)
def test_static_hold_measures_the_load_sharing(scene, com):
    result = run_static_hold(_config(scene, com), duration=2.0)
    _check_hold(result)


def test_off_centre_load_is_shared_unequally():
    """With the centre of mass off the grasp axis, W# g_o asks for moments at the
    hands; the measurement must show them (independent of W#: lever arm x weight/2)."""
    result = run_static_hold(_config(None, OFF_CENTRE), duration=1.0)
    h = result.h[-1]
    half = result.g_o[2] / 2
    r1, r2 = result.p1 - result.p_o, result.p2 - result.p_o
    # Each hand carries half the weight and the moment of that half about p_o is taken by its wrist.
    np.testing.assert_allclose(h[3:6], -np.cross(r1, [0, 0, half]), atol=0.02)
    np.testing.assert_allclose(h[9:12], -np.cross(r2, [0, 0, half]), atol=0.02)


def test_unreachable_object_pose_names_the_arm():
    far = Transform(translation=[0.0, 0.0, 2.5])
    with pytest.raises(UnreachableError, match="iiwa_1.*cannot reach"):
        MakeDualArmStation(_config(X_WO=far))


@pytest.mark.parametrize(
    "change,match",
    [
        (dict(mass=-1.0), "object.mass"),
        (dict(mass=float("nan")), "object.mass"),
        (dict(p_OoOcm_O=[0.0, 0.5, 0.0]), "outside the box"),
        (dict(size=[0.2, 0.2]), "object.size"),
    ],
)
def test_bad_object_config(change, match):
    c = StationConfig()
    for k, v in change.items():
        setattr(c.object, k, v)
    with pytest.raises(ValueError, match=match):
        MakeDualArmStation(c)


def test_missing_scene_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="scene_file"):
        MakeDualArmStation(StationConfig(scene_file=str(tmp_path / "missing.dmd.yaml")))


def test_scene_with_missing_model_file(tmp_path):
    scene = tmp_path / "scene.dmd.yaml"
    scene.write_text("directives:\n- add_model:\n    name: iiwa_1\n    file: package://dualarm_drake/no_such_arm.sdf\n")
    with pytest.raises(ValueError, match="no_such_arm.sdf"):
        MakeDualArmStation(StationConfig(scene_file=str(scene)))


def test_scene_without_grasp_frame(tmp_path):
    from dualarm_drake.station.resources import model_path

    text = model_path("dual_iiwa.dmd.yaml").read_text()
    scene = tmp_path / "scene.dmd.yaml"
    scene.write_text(text.replace("name: iiwa_2::grasp", "name: iiwa_2::tool"))
    with pytest.raises(ValueError, match="iiwa_2.*grasp"):
        MakeDualArmStation(StationConfig(scene_file=str(scene)))


def test_malformed_model_file(tmp_path):
    (tmp_path / "broken.sdf").write_text("<sdf version='1.9'><model name='x'><link name='a'>")
    scene = tmp_path / "scene.dmd.yaml"
    scene.write_text(f"directives:\n- add_model:\n    name: iiwa_1\n    file: {tmp_path / 'broken.sdf'}\n")
    with pytest.raises(ValueError, match="broken.sdf"):
        MakeDualArmStation(StationConfig(scene_file=str(scene)))
