"""Bad scenes and bad sizes give one-line errors that name the cause:
an arm without a grasp frame, not exactly two arms, a prismatic joint, a
floating base, an unactuated joint, grasp poses that cannot close the chain,
seeds and gains of the wrong size; and a start on another IK branch than
the seed is reported, not silent."""

import warnings

import numpy as np
import pytest
from fixture_arms import SEED_6_2, SEED_IIWA, gains, seeds, write_scene
from pydrake.common.schema import Transform

from dualarm_drake.station.closed_chain_ik import UnreachableError
from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.station import (
    BRANCH_JUMP_RAD,
    IkBranchWarning,
    MakeDualArmStation,
    ObjectConfig,
    StationConfig,
)
from dualarm_drake.systems.clik import ClikConfig, ClikIntegrator
from dualarm_drake.systems.controller import ControllerConfig, KinetostaticFilterController
from dualarm_drake.systems.lyapunov import LyapunovMonitor


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    """The test arm with an iiwa (7 + 6 joints) and its station."""
    scene = write_scene(tmp_path_factory.mktemp("mixed"), "6+7")
    return scene, MakeDualArmStation(StationConfig(scene_file=scene, q_seeds=seeds("6+7")))


@pytest.mark.parametrize(
    "variant, match",
    [
        ("prismatic", r"arm 'arm6_2': joint 'j3' is a prismatic joint; the project handles revolute arm joints only"),
        ("floating", r"arm 'arm6_2': body 'link0' is not connected to the world \(a floating base\)"),
        ("unactuated", r"arm 'arm6_2': joint 'j4' has no actuator"),
        ("five", r"arm 'arm6_2' has 5 revolute joints between the world and its grasp frame; holding a rigid grasp"),
    ],
)
def test_bad_arm_models_name_the_cause(tmp_path, variant, match):
    scene = write_scene(tmp_path, "6+7", variant)
    for build in (lambda: ControlModel(scene),
                  lambda: MakeDualArmStation(StationConfig(scene_file=scene, q_seeds=seeds("6+7")))):
        with pytest.raises(ValueError, match=match):
            build()


def test_an_arm_without_grasp_frame_is_named(tmp_path):
    scene = write_scene(tmp_path, "6+7", grasp=False)
    with pytest.raises(ValueError, match=r"exactly two arms .* found 1: \['iiwa_1'\].*\['arm6_2'\] have joints but "
                                         r"no frame 'grasp'"):
        ControlModel(scene)


def test_three_arms_are_refused(tmp_path):
    scene = write_scene(tmp_path, "6+7")
    text = open(scene).read()
    third = text.split("- add_model:\n    name: arm6_2")[1]
    third = third.replace("arm6_2", "arm6_3").replace("0.62, 0.04", "0.0, 0.9")
    with open(scene, "w") as f:
        f.write(text + "- add_model:\n    name: arm6_3" + third)
    with pytest.raises(ValueError, match=r"exactly two arms .* found 3: \['iiwa_1', 'arm6_2', 'arm6_3'\]"):
        ControlModel(scene)


def test_grasp_poses_that_cannot_close_the_chain_say_so_with_the_residual(mixed):
    scene, _ = mixed
    far = ObjectConfig(X_OG2=Transform(translation=[1.5, 0.0, 0.0]))  # hand 2 1.5 m from the box centre
    with pytest.raises(UnreachableError, match=r"arm 'arm6_2' cannot reach its grasp pose .* the grasp poses cannot "
                                               r"close the chain .*residual [0-9.e-]+ m / [0-9.e-]+ rad"):
        MakeDualArmStation(StationConfig(scene_file=scene, q_seeds=seeds("6+7"), object=far))


@pytest.mark.parametrize(
    "q_seeds, q_seed, match",
    [
        ([SEED_IIWA, SEED_6_2[:5]], None, r"station.q_seeds\[1\] \(arm 'arm6_2'\) must be 6 finite joint angles"),
        ([SEED_IIWA], None, r"station.q_seeds must hold two seeds \(iiwa_1, arm6_2\)"),
        (None, SEED_IIWA, r"station.q_seed has 7 joint angles but arm 'arm6_2' has 6 joints: give each arm's seed in "
                          r"station.q_seeds"),
        ([SEED_IIWA, [np.nan] * 6], None, r"station.q_seeds\[1\]"),
    ],
)
def test_seeds_of_the_wrong_size_name_the_field(mixed, q_seeds, q_seed, match):
    scene, _ = mixed
    config = StationConfig(scene_file=scene, q_seeds=q_seeds)
    if q_seed is not None:
        config.q_seed = q_seed
    with pytest.raises(ValueError, match=match):
        MakeDualArmStation(config)


def test_gains_and_postures_of_the_wrong_size_name_the_field_and_the_size(mixed):
    _, parts = mixed
    model = parts.control_model
    kp, kd = gains("6+7")
    dt = parts.plant.time_step()
    with pytest.raises(ValueError, match=r"controller.kp: must have 13 entries \(one per joint of the scene's arms\), "
                                         r"got 14"):
        KinetostaticFilterController(model, ControllerConfig(kd=kd), _estimate(parts), dt)
    with pytest.raises(ValueError, match=r"controller.kd: must have 13 entries"):
        KinetostaticFilterController(model, ControllerConfig(kp=kp, kd=kd + [1.0]), _estimate(parts), dt)
    with pytest.raises(ValueError, match=r"clik.q_posture: must have 13 entries"):
        ClikIntegrator(model, ClikConfig(null_space_criterion="posture", q_posture=[0.0] * 14), parts.q0, dt)
    with pytest.raises(ValueError, match=r"q_d0 must have 13 entries"):
        ClikIntegrator(model, ClikConfig(), np.zeros(14), dt)
    with pytest.raises(ValueError, match=r"kp must be 13 non-negative numbers"):
        LyapunovMonitor(parts.plant, kp[:-1], kd)
    with pytest.raises(ValueError, match=r"joint_damping must be a number or 13 numbers .*got 14"):
        MakeDualArmStation(StationConfig(scene_file=parts.config.scene_file, q_seeds=seeds("6+7"),
                                         joint_damping=[0.1] * 14))


def _estimate(parts):
    from dualarm_drake.station.station import object_estimate_from_station

    return object_estimate_from_station(parts)


def test_a_start_on_another_branch_than_the_seed_is_reported(mixed):
    scene, parts = mixed
    # Arm 2's seed with its last wrist joint 2.5 rad away from the posture that holds the
    # box: the solve lands 2.5 rad from that seed (a 6-joint arm's solutions are isolated).
    seed_2 = parts.q0[7:].copy()
    seed_2[5] += 2.5
    config = StationConfig(scene_file=scene, q_seeds=[SEED_IIWA, list(seed_2)])
    with pytest.warns(IkBranchWarning, match=r"arm 'arm6_2' landed on another IK branch than its seed.*joints \[6\]"):
        moved = MakeDualArmStation(config)
    (report,) = moved.branch_reports
    assert report.arm == "arm6_2" and report.joints == (6,)
    np.testing.assert_allclose(moved.q0, parts.q0, atol=1e-9)  # the same posture: 2.5 rad from the seed
    assert report.distance == pytest.approx(np.linalg.norm(moved.q0[7:] - seed_2), rel=1e-12)
    assert report.distance > BRANCH_JUMP_RAD
    # Seeded at the posture itself: no report.
    with warnings.catch_warnings():
        warnings.simplefilter("error", IkBranchWarning)
        same = MakeDualArmStation(StationConfig(scene_file=scene, q_seeds=[list(parts.q0[:7]), list(parts.q0[7:])]))
    assert same.branch_reports == ()
