"""The dual-arm station: two serial arms rigidly holding one object.

`MakeDualArmStation(config)` returns a Diagram holding a discrete (SAP)
MultibodyPlant and SceneGraph in which

- the two arms come from the scene file (model directives; station.scene's
  convention: n1 and n2 joints, arm names from the scene), with the
  ModelOptions of the config (rotor inertia, joint damping);
- the object (a box; its mass, centre of mass and, optionally, its inertia
  the config sets) is welded to grasp frame G1 of arm 1 by a WeldJoint at
  X_OG1, and held by grasp frame G2 of arm 2 through a weld constraint at
  X_OG2, closing the kinematic chain while keeping the state at
  2 (n1 + n2) (28 for two iiwa arms);
- a GraspWrenchSensor turns the plant's state, accelerations and net actuation
  into h = [h1; h2], the wrenches the hands exert on the object at their grasp
  points, in world (through the arms' joint-space dynamics).

Exported ports of the station diagram:

  input  "actuation"     joint torques tau (n1 + n2) = [tau_1; tau_2]
  input  "applied_spatial_force"   the plant's (optional; diagram.faults' external wrench)
  output "state"         [q1; q2; v1; v2] (2 (n1 + n2))
  output "h"             measured hand wrenches [f1; mu1; f2; mu2] (12), world
  output "generalized_acceleration", "net_actuation"   the plant's (n1 + n2 each; the
                         sensor's inputs beside "state", sampled at the plant's step)
  output "reaction_forces", "body_poses", "query_object"   (plant / scene graph)
"""

import copy
import typing
import warnings
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.schema import Transform
from pydrake.geometry import Box
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    WeldJoint,
)
from pydrake.systems.framework import DiagramBuilder

from dualarm_drake.framework.fields import number
from dualarm_drake.math.cooperative import PI_MARGIN, rotation_angle
from dualarm_drake.station.closed_chain_ik import grasp_targets, solve_closed_chain
from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.held_object import (  # noqa: F401 (the station's config API)
    ObjectConfig,
    object_grasp_frames,
    object_rotational_inertia,
    object_spatial_inertia,
)
from dualarm_drake.station.scene import (
    DEFAULT_SCENE,
    ArmConfig,
    ModelOptions,
    add_arms,
    arm_directives,
    check_joint_order,
)
from dualarm_drake.station.wrench_sensor import GraspWrenchSensor

# The default seed of a 7-joint (iiwa) arm for the closed-chain solve.
IIWA_Q_SEED = [0.0, 0.6, 0.0, -1.75, 0.0, 1.0, 0.0]

#: An arm whose solved joints differ from its seed by more than this (rad) in
#: some joint is reported to be on another IK branch than its seed.
BRANCH_JUMP_RAD = 1.0


#: Drake's discrete contact approximations that the SAP solver solves: the only
#: solver that supports the weld constraint holding the object on hand 2.
SAP_APPROXIMATIONS = ("sap", "similar", "lagged")


def default_plant_config() -> MultibodyPlantConfig:
    """A discrete SAP plant at 1 ms with sampled output ports (docs/method.md sections 7, 9)."""
    return MultibodyPlantConfig(time_step=0.001, discrete_contact_approximation="sap", use_sampled_output_ports=True)


#: The default plant's time step (s): the period of a CLIK or controller built without a plant.
DEFAULT_TIME_STEP = default_plant_config().time_step


@dataclass
class StationConfig:
    scene_file: str = DEFAULT_SCENE
    # Drake's plant config (applied with AddMultibodyPlant).  Its time_step is the one
    # period T of the plant, the CLIK and the controller (docs/method.md section 9).
    plant_config: MultibodyPlantConfig = field(default_factory=default_plant_config)
    object: ObjectConfig = field(default_factory=ObjectConfig)
    # Seed posture of each arm for solving the closed chain: [seed of arm 1 (n1), seed of
    # arm 2 (n2)].  None: q_seed for every arm whose joint count is len(q_seed).
    q_seeds: typing.Optional[list[list[float]]] = None
    # One seed for both arms (the iiwa's by default), used when q_seeds is not given.
    q_seed: list[float] = field(default_factory=lambda: list(IIWA_Q_SEED))
    # Rotor (reflected) inertia of the model files on (true) or off (false), in the
    # simulated plant and the controller's model alike.
    rotor_inertia: bool = True
    # Joint viscous damping (N m s/rad): None keeps the model files' (zero for the iiwa);
    # [d]: d on every arm joint; n1 + n2 numbers: one per joint of q = [q_1; q_2].
    joint_damping: typing.Optional[list[float]] = None
    # The arms placed inline (model, base pose, grasp frame), instead of scene_file (give one of the two).
    arms: typing.Optional[list[ArmConfig]] = None
    # Task frames (docs/method.md section 1, "Task frames"): arm i's task frame Ti at X_GiTi of its grasp frame Gi;
    # None: Ti = Gi, except for opposed grasps (frames half a turn apart), where Ti is oriented as O.
    X_G1T1: typing.Optional[Transform] = None
    X_G2T2: typing.Optional[Transform] = None

    def validate(self, prefix: str = "station"):
        """Raises ValueError naming the field (prefix.plant_config.time_step, ...); returns self.
        The per-joint lists (q_seed(s), joint_damping) depend on the scene: MakeDualArmStation
        checks them against its arms (`_arm_seeds`, the scene's ModelOptions)."""
        at = (lambda name: f"{prefix}.{name}") if prefix else (lambda name: name)
        if not isinstance(self.scene_file, str) or not self.scene_file:
            raise ValueError(f"{at('scene_file')}: expected a file name or package:// URL, got {self.scene_file!r}")
        plant = self.plant_config
        if not isinstance(plant, MultibodyPlantConfig):
            raise ValueError(f"{at('plant_config')}: expected a MultibodyPlantConfig, got {plant!r}")
        number(plant.time_step, at("plant_config.time_step"), positive=True)  # 0 would be a continuous plant
        if plant.discrete_contact_approximation not in SAP_APPROXIMATIONS:
            raise ValueError(f"{at('plant_config.discrete_contact_approximation')}: must be one of "
                             f"{SAP_APPROXIMATIONS} (the SAP solver: the weld constraint holding the object needs "
                             f"it), got {plant.discrete_contact_approximation!r}")
        # Drake aborts the process (not an exception) on some of these: checked before it sees them.
        for name in ("penetration_allowance", "stiction_tolerance"):
            number(getattr(plant, name), at(f"plant_config.{name}"), positive=True)
        number(plant.sap_near_rigid_threshold, at("plant_config.sap_near_rigid_threshold"), non_negative=True)
        try:  # the named options (contact_model, contact_surface_representation), as Drake parses them
            AddMultibodyPlant(plant, DiagramBuilder())
        except RuntimeError as e:
            raise ValueError(f"{at('plant_config')}: {' '.join(str(e).split())}") from None
        self.object.validate(at("object"))
        return self

    def with_time_step(self, time_step: float) -> "StationConfig":
        """A copy whose plant steps at `time_step` (s)."""
        config = copy.deepcopy(self)
        config.plant_config.time_step = time_step
        return config

    def scene(self):
        """The scene to load: station.arms as model directives, else scene_file."""
        if self.arms is None:
            return self.scene_file
        if self.scene_file != DEFAULT_SCENE:
            raise ValueError("station.arms and station.scene_file both place the arms: give one of the two")
        return arm_directives(self.arms)

    def model_options(self) -> ModelOptions:
        d = self.joint_damping
        if d is not None and len(d) == 1:
            d = d[0]
        return ModelOptions(rotor_inertia=self.rotor_inertia, joint_damping=d)


class TaskFrameNote(UserWarning):
    """The station chose task frames other than the grasp frames (opposed grasps)."""


def task_transforms(config: StationConfig, X_OG1: RigidTransform, X_OG2: RigidTransform):
    """(X_G1T1, X_G2T2, note): the scenario's task frames (identity where not
    given); when neither is given and the grasp frames are half a turn apart,
    where (3.2) is undefined, task frames oriented as O (R_GiTi = R_OGi^T, at
    the grasp points) and a note saying so (else note is None)."""
    given = (config.X_G1T1, config.X_G2T2)
    X_GT = []
    for name, X in zip(("X_G1T1", "X_G2T2"), given):
        if X is not None and not X.IsDeterministic():
            raise ValueError(f"station.{name} must be a fixed transform, not a random one")
        X_GT.append(RigidTransform() if X is None else X.GetDeterministicValue())
    R_G1G2 = (X_OG1.rotation().inverse() @ X_OG2.rotation()).matrix()
    theta = rotation_angle(R_G1G2)
    if any(X is not None for X in given) or theta <= np.pi - PI_MARGIN:
        return X_GT[0], X_GT[1], None
    X_GT = [RigidTransform(X.rotation().inverse(), np.zeros(3)) for X in (X_OG1, X_OG2)]
    note = (f"station: the grasp frames are opposed (relative rotation {np.degrees(theta):.6g} deg), where the "
            "absolute orientation (3.2) is undefined: the task frames are oriented as the object frame O at the "
            "grasp points (X_GiTi = [R_OGi^T, 0]); give station.X_G1T1 and station.X_G2T2 to choose others")
    return X_GT[0], X_GT[1], note


class IkBranchWarning(UserWarning):
    """An arm's closed-chain solution lies on another IK branch than its seed."""


@dataclass(frozen=True)
class BranchReport:
    """An arm that landed on another IK branch than its seed (MakeDualArmStation)."""

    arm: str
    joints: tuple  # 1-based joint numbers whose |q - q_seed| > BRANCH_JUMP_RAD
    distance: float  # |q_arm - q_seed,arm| (rad, Euclidean)
    seed_variant: int  # which seed converged (0: the arm's own; >0: a flipped variant)

    def message(self) -> str:
        how = "" if self.seed_variant == 0 else f" (only seed variant {self.seed_variant} converged)"
        return (f"station: arm '{self.arm}' landed on another IK branch than its seed{how}: joints "
                f"{list(self.joints)} moved by more than {BRANCH_JUMP_RAD} rad, |q - q_seed| = "
                f"{self.distance:.3g} rad; give station.q_seeds near the posture you want")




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
    # Arms that landed on another IK branch than their seed (also issued as IkBranchWarning).
    branch_reports: tuple = ()
    # (X_G1T1, X_G2T2): the task frames in the grasp frames (identity: the task frames are the grasp frames).
    X_GT: tuple = (RigidTransform(), RigidTransform())
    # Why the station chose task frames of its own (also issued as TaskFrameNote), or None.
    task_frame_note: typing.Optional[str] = None

    @property
    def X_OT1(self) -> RigidTransform:
        """Task frame 1 on the object (X_OG1 X_G1T1): what the controller's frame T1 holds."""
        return self.X_OG1 @ self.X_GT[0]

    @property
    def X_OT2(self) -> RigidTransform:
        return self.X_OG2 @ self.X_GT[1]

    @property
    def arm_names(self) -> tuple:
        return self.control_model.arm_names

    @property
    def joint_names(self) -> tuple:
        return self.control_model.joint_names

    @property
    def nq_arms(self) -> tuple:
        return self.control_model.nq_arms

    @property
    def nq(self) -> int:
        return self.control_model.nq

    @property
    def arm_slices(self) -> tuple:
        return self.control_model.arm_slices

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

    def get_generalized_acceleration_output_port(self):
        return self.diagram.GetOutputPort("generalized_acceleration")

    def get_net_actuation_output_port(self):
        return self.diagram.GetOutputPort("net_actuation")

    def get_reaction_forces_output_port(self):
        return self.diagram.GetOutputPort("reaction_forces")

    def get_body_poses_output_port(self):
        return self.diagram.GetOutputPort("body_poses")

    def get_query_object_output_port(self):
        return self.diagram.GetOutputPort("query_object")



def MakeDualArmStation(config: StationConfig | None = None, name: str = "station") -> StationParts:
    """Builds the station diagram (see the module docstring)."""
    config = (config or StationConfig()).validate()
    options = config.model_options()

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(config.plant_config, builder)
    plant.set_name("plant")
    obj = config.object
    scene = config.scene()
    X_OG1, X_OG2 = object_grasp_frames(obj)
    X_G1T1, X_G2T2, note = task_transforms(config, X_OG1, X_OG2)
    if note is not None:
        warnings.warn(note, TaskFrameNote, stacklevel=2)
    X_GT = None if note is None and config.X_G1T1 is None and config.X_G2T2 is None else (X_G1T1, X_G2T2)
    arms = add_arms(plant, scene, options, X_GT)

    instance = plant.AddModelInstance("object")
    body = plant.AddRigidBody("object", instance, object_spatial_inertia(obj))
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

    control_model = ControlModel(scene, options, X_GT)
    X_WO = obj.X_WO.GetDeterministicValue()
    arm_seeds = _arm_seeds(config, control_model)
    # The control model's frames are the task frames: solve for them at X_OTi = X_OGi X_GiTi.
    solution = solve_closed_chain(control_model, *grasp_targets(X_WO, X_OG1 @ X_G1T1, X_OG2 @ X_G2T2),
                                  seeds=_seeds(arm_seeds))
    q0 = solution.q
    reports = branch_reports(control_model, q0, arm_seeds, solution.seed_index)
    for report in reports:
        warnings.warn(report.message(), IkBranchWarning, stacklevel=2)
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
    # The sensor's other inputs, sampled by the plant (cheap to log; h follows from them).
    builder.ExportOutput(plant.get_generalized_acceleration_output_port(), "generalized_acceleration")
    builder.ExportOutput(plant.get_net_actuation_output_port(), "net_actuation")
    builder.ExportOutput(plant.get_reaction_forces_output_port(), "reaction_forces")
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    diagram = builder.Build()
    diagram.set_name(name)
    return StationParts(diagram, plant, scene_graph, arms, body, X_OG1, X_OG2, q0, config, control_model, weld,
                        tuple(reports), (X_G1T1, X_G2T2), note)


def _arm_seeds(config: StationConfig, model: ControlModel) -> tuple:
    """Each arm's seed (n_i): station.q_seeds, else station.q_seed for an arm
    with len(q_seed) joints; ValueError naming the field otherwise."""
    names, n = model.arm_names, model.nq_arms
    if config.q_seeds is not None:
        if len(config.q_seeds) != 2:
            raise ValueError(f"station.q_seeds must hold two seeds ({names[0]}, {names[1]}), "
                             f"got {len(config.q_seeds)}")
        seeds = []
        for i, seed in enumerate(config.q_seeds):
            a = np.asarray(seed, dtype=float)
            if a.shape != (n[i],) or not np.all(np.isfinite(a)):
                raise ValueError(f"station.q_seeds[{i}] (arm '{names[i]}') must be {n[i]} finite joint angles, "
                                 f"got {seed}")
            seeds.append(a)
        return tuple(seeds)
    q_seed = np.asarray(config.q_seed, dtype=float)
    if q_seed.ndim != 1 or not np.all(np.isfinite(q_seed)):
        raise ValueError(f"station.q_seed must be finite joint angles, got {config.q_seed}")
    for i in range(2):
        if n[i] != q_seed.size:
            raise ValueError(f"station.q_seed has {q_seed.size} joint angles but arm '{names[i]}' has {n[i]} joints: "
                             f"give each arm's seed in station.q_seeds: [[{n[0]} angles], [{n[1]} angles]]")
    return q_seed.copy(), q_seed.copy()


def _seeds(arm_seeds) -> list:
    """Seeds (n1 + n2) for the closed-chain solve: the arms' own postures, then
    variants with the elbow (joint n - 3) and the last wrist pitch (joint n - 1)
    flipped (joints 4 and 6 of the iiwa, 3 and 5 of a UR arm), then a generic
    posture; the IK converges to the nearest branch of each."""
    seeds = []
    for s_elbow, s_wrist in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        arms = []
        for seed in arm_seeds:
            arm = seed.copy()
            if arm.size >= 4:
                arm[-4] *= s_elbow
                arm[-2] *= s_wrist
            arms.append(arm)
        seeds.append(np.concatenate(arms))
    seeds.append(np.full(sum(a.size for a in arm_seeds), 0.1))
    return seeds


def branch_reports(model: ControlModel, q: np.ndarray, arm_seeds, seed_index) -> list:
    """The arms whose solution q differs from their own seed by more than
    BRANCH_JUMP_RAD in some joint, or that converged only from a variant seed."""
    reports = []
    for i, (sl, seed) in enumerate(zip(model.arm_slices, arm_seeds)):
        d = np.abs(q[sl] - seed)
        moved = tuple(int(j) + 1 for j in np.flatnonzero(d > BRANCH_JUMP_RAD))
        if moved or seed_index[i] != 0:
            reports.append(BranchReport(model.arm_names[i], moved, float(np.linalg.norm(q[sl] - seed)),
                                        int(seed_index[i])))
    return reports


@dataclass
class ObjectEstimate:
    """What the controller knows of the object: its mass and where its centre
    of mass is in the controller's frame 1 (p_G1Ocm_G1; G1 is task frame T1,
    the grasp frame unless the scenario gives task frames)."""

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
    of mass in the controller's frame 1: task frame T1)."""
    obj = parts.config.object
    return ObjectEstimate(obj.mass, parts.X_OT1.inverse() @ np.asarray(obj.p_OoOcm_O, dtype=float))


def closed_chain_gap(parts: StationParts, plant_context) -> float:
    """Distance between hand 2's grasp frame and the object's grasp-2 point (m)."""
    plant = parts.plant
    X_WO = plant.EvalBodyPoseInWorld(plant_context, parts.object_body)
    X_WG2 = plant.CalcRelativeTransform(plant_context, plant.world_frame(), parts.arms.grasp_frames[1])
    return float(np.linalg.norm((X_WO @ parts.X_OG2).translation() - X_WG2.translation()))
