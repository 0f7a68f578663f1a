"""Loading the dual-arm scene (model directives) into a MultibodyPlant.

Both the simulated station and the controller's model load the same scene
file, so the controller knows exactly the arms that are simulated, and nothing
about the object except what a scenario tells it.
"""

from dataclasses import dataclass

from pydrake.multibody.parsing import (
    LoadModelDirectives,
    Parser,
    ProcessModelDirectives,
)

from dualarm_drake.station.resources import register_package

# The joints of the project's iiwa 14 model (models/iiwa14.sdf), base to wrist.
ARM_JOINTS = tuple(f"iiwa_joint_{i}" for i in range(1, 8))
ARM_NAMES = ("iiwa_1", "iiwa_2")
GRASP_FRAME = "grasp"
DEFAULT_SCENE = "package://dualarm_drake/dual_iiwa.dmd.yaml"


@dataclass
class ArmHandles:
    """Model instances and grasp frames of the two arms in one plant."""

    instances: tuple
    grasp_frames: tuple  # (G1, G2)
    link7_bodies: tuple
    wrist_joints: tuple  # joint 7 of each arm (the wrist)


def resolve_scene_file(parser: Parser, scene_file: str) -> str:
    """An absolute path for `scene_file` (a path or a package:// URL)."""
    from pathlib import Path

    if scene_file.startswith("package://"):
        try:
            return parser.package_map().ResolveUrl(scene_file)
        except Exception as e:  # Drake raises RuntimeError with a long message
            raise FileNotFoundError(f"scene_file '{scene_file}' cannot be resolved: {e}") from None
    path = Path(scene_file)
    if not path.is_file():
        raise FileNotFoundError(f"scene_file '{scene_file}' does not exist")
    return str(path.resolve())


def add_arms(plant, scene_file: str = DEFAULT_SCENE) -> ArmHandles:
    """Adds the two arms of `scene_file` to `plant` (not finalized) and checks
    that the scene has what the project needs: two iiwa arms named iiwa_1 and
    iiwa_2, each with a `grasp` frame, welded to the world."""
    parser = Parser(plant)
    register_package(parser)
    path = resolve_scene_file(parser, scene_file)
    try:
        directives = LoadModelDirectives(path)
        ProcessModelDirectives(directives, plant, parser)
    except Exception as e:
        raise ValueError(f"scene_file '{scene_file}' could not be loaded: {e}") from None
    instances, frames, links, wrists = [], [], [], []
    for name in ARM_NAMES:
        if not plant.HasModelInstanceNamed(name):
            raise ValueError(f"scene_file '{scene_file}' has no model instance named '{name}'")
        instance = plant.GetModelInstanceByName(name)
        for joint in ARM_JOINTS:
            if not plant.HasJointNamed(joint, instance):
                raise ValueError(f"scene_file '{scene_file}': arm '{name}' has no joint '{joint}'")
        if not plant.HasFrameNamed(GRASP_FRAME, instance):
            raise ValueError(
                f"scene_file '{scene_file}': arm '{name}' has no frame '{GRASP_FRAME}' "
                f"(add it with add_frame: name: {name}::{GRASP_FRAME})"
            )
        instances.append(instance)
        frames.append(plant.GetFrameByName(GRASP_FRAME, instance))
        links.append(plant.GetBodyByName("iiwa_link_7", instance))
        wrists.append(plant.GetJointByName("iiwa_joint_7", instance))
    return ArmHandles(tuple(instances), tuple(frames), tuple(links), tuple(wrists))


def check_joint_order(plant, arms: ArmHandles) -> None:
    """The project indexes q = [q1; q2], v = [v1; v2] and u = [u1; u2] with the
    joints in order 1..7; this checks the finalized plant agrees."""
    k = 0
    for name, instance in zip(ARM_NAMES, arms.instances):
        for joint_name in ARM_JOINTS:
            joint = plant.GetJointByName(joint_name, instance)
            actuator = plant.GetJointActuatorByName(joint_name, instance)
            if (joint.position_start(), joint.velocity_start(), actuator.input_start()) != (k, k, k):
                raise RuntimeError(f"unexpected ordering of {name}::{joint_name} in the plant")
            k += 1
    if plant.num_positions() != 14 or plant.num_velocities() != 14 or plant.num_actuators() != 14:
        raise RuntimeError(
            f"expected 14 positions/velocities/actuators, got {plant.num_positions()}/"
            f"{plant.num_velocities()}/{plant.num_actuators()}"
        )
