"""The dual-iiwa station: two iiwa 14 arms rigidly holding one object.

`MakeDualArmStation(config)` returns a Diagram holding a discrete (SAP)
MultibodyPlant and SceneGraph in which

- the two arms come from the scene file (model directives);
- the object (a box whose mass and centre of mass the config sets) is welded
  to grasp frame G1 of arm 1 by a WeldJoint, and held by grasp frame G2 of
  arm 2 through a weld constraint, closing the kinematic chain while keeping
  the state at 28 = 2 x (7 + 7);
- a GraspWrenchSensor turns the plant's state, accelerations and net actuation
  into h = [h1; h2], the wrenches the hands exert on the object at their grasp
  points, in world (through the arms' joint-space dynamics).

Exported ports of the station diagram:

  input  "actuation"     joint torques tau (14) = [tau_1; tau_2]
  input  "applied_spatial_force"   the plant's (optional; diagram.faults' external wrench)
  output "state"         [q1; q2; v1; v2] (28)
  output "h"             measured hand wrenches [f1; mu1; f2; mu2] (12), world
  output "reaction_forces", "body_poses", "query_object"   (plant / scene graph)
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.schema import Transform
from pydrake.geometry import Box
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import FixedOffsetFrame, SpatialInertia, WeldJoint
from pydrake.systems.framework import DiagramBuilder

from dualarm_drake.station.closed_chain_ik import grasp_targets, solve_grasp_configuration
from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.scene import DEFAULT_SCENE, add_arms, check_joint_order
from dualarm_drake.station.wrench_sensor import GraspWrenchSensor


def _default_object_pose():
    return Transform(translation=[0.0, 0.0, 0.85])


@dataclass
class ObjectConfig:
    """The held box.  Frame O is at the box centre; the grasp points are the
    centres of its -x face (hand 1) and +x face (hand 2), where the grasp
    frames of the hands (defined in the scene file) are welded with the
    orientation of O."""

    mass: float = 4.0
    size: list[float] = field(default_factory=lambda: [0.24, 0.2, 0.2])
    # Centre of mass in O (an off-centre centre of mass is allowed).
    p_OoOcm_O: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Pose of O in world at the start (the arms are solved to hold it there).
    X_WO: Transform = field(default_factory=_default_object_pose)


@dataclass
class StationConfig:
    scene_file: str = DEFAULT_SCENE
    time_step: float = 0.001
    object: ObjectConfig = field(default_factory=ObjectConfig)
    # Seed posture of each arm for solving the closed chain.
    q_seed: list[float] = field(default_factory=lambda: [0.0, 0.6, 0.0, -1.75, 0.0, 1.0, 0.0])
    use_sampled_output_ports: bool = True


def _check_object(obj: ObjectConfig) -> None:
    if not (np.isfinite(obj.mass) and obj.mass > 0):
        raise ValueError(f"object.mass must be a positive number, got {obj.mass}")
    size = np.asarray(obj.size, dtype=float)
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise ValueError(f"object.size must be three positive lengths, got {obj.size}")
    com = np.asarray(obj.p_OoOcm_O, dtype=float)
    if com.shape != (3,) or not np.all(np.isfinite(com)):
        raise ValueError(f"object.p_OoOcm_O must be three finite numbers, got {obj.p_OoOcm_O}")
    if np.any(np.abs(com) > size / 2):
        raise ValueError(f"object.p_OoOcm_O = {obj.p_OoOcm_O} lies outside the box of size {obj.size}")


def object_grasp_frames(obj: ObjectConfig):
    """X_OG1, X_OG2: where the hands' grasp frames sit on the object."""
    half = obj.size[0] / 2
    return RigidTransform([-half, 0.0, 0.0]), RigidTransform([half, 0.0, 0.0])


def object_spatial_inertia(obj: ObjectConfig) -> SpatialInertia:
    """M_OOo_O: a solid box's rotational inertia about its centre of mass Ocm,
    with Ocm at the (possibly off-centre) p_OoOcm_O, taken about Oo and
    expressed in O (Drake's SolidBoxWithMass about Ocm, shifted to Oo)."""
    M_OOcm_O = SpatialInertia.SolidBoxWithMass(obj.mass, *obj.size)
    return M_OOcm_O.Shift(-np.asarray(obj.p_OoOcm_O, dtype=float))  # p_OcmOo_O


@dataclass
class StationParts:
    """The station diagram and the handles a user needs to work with it."""

    diagram: object
    plant: object
    scene_graph: object
    arms: object  # ArmHandles
    object_body: object
    X_OG1: RigidTransform
    X_OG2: RigidTransform
    q0: np.ndarray  # a configuration closing the chain at config.object.X_WO
    config: StationConfig
    control_model: ControlModel
    weld_joint: object  # the WeldJoint holding the object on hand 1

    def g_o(self) -> np.ndarray:
        """The object's gravity wrench g_o = [-m g_W; 0] (3.30) (the left-hand-side
        term: what the hands must apply), with the plant's gravity g_W."""
        g_W = self.plant.gravity_field().gravity_vector()
        return np.concatenate((-self.object_body.default_mass() * g_W, np.zeros(3)))

    # The station diagram's ports (Drake's style), so wiring code names no port by string.
    def get_actuation_input_port(self):
        return self.diagram.GetInputPort("actuation")

    def get_applied_spatial_force_input_port(self):
        return self.diagram.GetInputPort("applied_spatial_force")

    def get_state_output_port(self):
        return self.diagram.GetOutputPort("state")

    def get_h_output_port(self):
        return self.diagram.GetOutputPort("h")

    def get_reaction_forces_output_port(self):
        return self.diagram.GetOutputPort("reaction_forces")

    def get_body_poses_output_port(self):
        return self.diagram.GetOutputPort("body_poses")

    def get_query_object_output_port(self):
        return self.diagram.GetOutputPort("query_object")



def MakeDualArmStation(config: StationConfig | None = None, name: str = "station") -> StationParts:
    """Builds the station diagram (see the module docstring)."""
    config = config or StationConfig()
    _check_object(config.object)
    if not (np.isfinite(config.time_step) and config.time_step > 0):
        raise ValueError(
            f"time_step must be positive (the weld constraint needs a discrete plant), got {config.time_step}"
        )
    if len(config.q_seed) != 7 or not np.all(np.isfinite(config.q_seed)):
        raise ValueError(f"q_seed must be 7 finite joint angles, got {config.q_seed}")

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=config.time_step,
            discrete_contact_approximation="sap",  # weld constraints need SAP
            use_sampled_output_ports=config.use_sampled_output_ports,
        ),
        builder,
    )
    plant.set_name("plant")
    arms = add_arms(plant, config.scene_file)

    obj = config.object
    instance = plant.AddModelInstance("object")
    body = plant.AddRigidBody("object", instance, object_spatial_inertia(obj))
    X_OG1, X_OG2 = object_grasp_frames(obj)
    G1, G2 = arms.grasp_frames
    # The weld joint's child frame is the object's grasp-1 frame, so its reaction
    # force is the wrench of hand 1 on the object at p_1 (expressed in G1).
    O_G1 = plant.AddFrame(FixedOffsetFrame("grasp_1", body.body_frame(), X_OG1))
    plant.AddFrame(FixedOffsetFrame("grasp_2", body.body_frame(), X_OG2))
    weld = plant.AddJoint(WeldJoint("grasp_1_weld", G1, O_G1, RigidTransform()))
    plant.AddWeldConstraint(
        G2.body(), G2.GetFixedPoseInBodyFrame(), body, X_OG2
    )
    if plant.geometry_source_is_registered():
        plant.RegisterVisualGeometry(
            body, RigidTransform(), Box(*obj.size), "object_visual", np.array([0.2, 0.45, 0.8, 1.0])
        )
    plant.Finalize()
    check_joint_order(plant, arms)

    control_model = ControlModel(config.scene_file)
    X_WO = obj.X_WO.GetDeterministicValue()
    seeds = _seeds(np.asarray(config.q_seed, dtype=float))
    q0 = solve_grasp_configuration(control_model, *grasp_targets(X_WO, X_OG1, X_OG2), seeds=seeds)
    plant.SetDefaultPositions(q0)

    sensor = builder.AddSystem(GraspWrenchSensor(plant, control_model))
    sensor.set_name("grasp_wrench_sensor")
    builder.Connect(plant.get_state_output_port(), sensor.get_state_input_port())
    builder.Connect(plant.get_generalized_acceleration_output_port(), sensor.get_generalized_acceleration_input_port())
    builder.Connect(plant.get_net_actuation_output_port(), sensor.get_net_actuation_input_port())

    builder.ExportInput(plant.get_actuation_input_port(), "actuation")
    builder.ExportInput(plant.get_applied_spatial_force_input_port(), "applied_spatial_force")
    builder.ExportOutput(plant.get_state_output_port(), "state")
    builder.ExportOutput(sensor.get_h_output_port(), "h")
    builder.ExportOutput(plant.get_reaction_forces_output_port(), "reaction_forces")
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    diagram = builder.Build()
    diagram.set_name(name)
    return StationParts(diagram, plant, scene_graph, arms, body, X_OG1, X_OG2, q0, config, control_model, weld)


def _seeds(q_seed):
    """Seeds for the closed-chain solve: the given posture, then variants with
    the elbow and wrist flipped (the IK converges to the nearest branch)."""
    seeds = []
    for s4, s6 in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        arm = q_seed.copy()
        arm[3] *= s4
        arm[5] *= s6
        seeds.append(np.r_[arm, arm])
    seeds.append(np.zeros(14) + 0.1)
    return seeds


@dataclass
class ObjectEstimate:
    """What the controller knows of the object: its mass and where its centre
    of mass is in grasp frame 1 (p_G1Ocm_G1)."""

    mass: float
    p_G1Ocm_G1: np.ndarray

    def checked(self) -> tuple[float, np.ndarray]:
        """(mass, p_G1Ocm_G1 as a float 3-vector), or ValueError naming the bad field."""
        p = np.asarray(self.p_G1Ocm_G1, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"object_estimate.p_G1Ocm_G1 must be 3 finite numbers, got {self.p_G1Ocm_G1}")
        if not np.isfinite(self.mass):
            raise ValueError(f"object_estimate.mass must be finite, got {self.mass}")
        return float(self.mass), p


def object_estimate_from_station(parts: StationParts) -> ObjectEstimate:
    """The exact object model, as the controller sees it (mass, and the centre
    of mass in grasp frame 1)."""
    obj = parts.config.object
    return ObjectEstimate(obj.mass, parts.X_OG1.inverse() @ np.asarray(obj.p_OoOcm_O, dtype=float))


def closed_chain_gap(parts: StationParts, plant_context) -> float:
    """Distance between hand 2's grasp frame and the object's grasp-2 point (m)."""
    plant = parts.plant
    X_WO = plant.EvalBodyPoseInWorld(plant_context, parts.object_body)
    X_WG2 = plant.CalcRelativeTransform(plant_context, plant.world_frame(), parts.arms.grasp_frames[1])
    return float(np.linalg.norm((X_WO @ parts.X_OG2).translation() - X_WG2.translation()))
