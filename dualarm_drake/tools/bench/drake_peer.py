"""The peer a Drake user would build: the same station driven by Drake's own systems.

  PoseTrajectorySource --(X_WG1_desired, X_WG2_desired)--> one DifferentialInverseKinematicsIntegrator per arm
  integrators --(q_d1, q_d2)--> Multiplexer --(q_d)--> StateInterpolatorWithDiscreteDerivative --([q_d; v_d])-->
  JointStiffnessController --(actuation)--> station --(state)--> controller, VectorLogSink

- The reference is the transport scenario's own: the grasp-frame poses X_WG1(t),
  X_WG2(t) that realise its absolute/relative task trajectory (the inverse of
  (3.1)-(3.5), `grasp_poses_from_task`), sampled every KNOT_PERIOD and
  interpolated by Drake's PiecewisePose (cubic positions, slerped rotations).
  Drake has no C++ system that outputs a pose trajectory as a RigidTransform (the
  integrators' input type), so `PoseTrajectorySource` is the one Python system of
  the peer: one output per arm, each evaluating the PiecewisePose in C++.
- Each arm's integrator works on a plant of that arm alone (its directives from
  the scene file: same base weld, same grasp frame), 7 joints, with the posture
  q0 as nominal under the same joint-centering gain as our CLIK's posture
  null space, and the plant's joint position and velocity limits.
- The JointStiffnessController (tau = -tau_g(q) + Kp (q_d - q) + Kd (v_d - v))
  runs on the arms-only model (nq = nv = nu = 14) with the scenario's Kp, Kd.
  Its model carries the object's weight as two welded half-masses at the
  object's centre of mass, one on each hand (each hand holds half the object
  as a cantilever), so tau_g includes the object weight feed-forward, in C++.
  The object's inertia and the closed chain are not modelled: that is what
  our loop adds.

Every plant a Drake system is built from is kept on the returned `DrakePeerLoop`
(the systems hold references to them).
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsIntegrator,
    DifferentialInverseKinematicsParameters,
)
from pydrake.multibody.parsing import LoadModelDirectives, ModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.systems.controllers import JointStiffnessController
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Multiplexer, StateInterpolatorWithDiscreteDerivative, VectorLogSink
from pydrake.trajectories import PiecewisePose

from dualarm_drake.diagram.loop import initial_task_state
from dualarm_drake.framework.leaf_system import WitnessFreeLeafSystem
from dualarm_drake.math.cooperative import CooperativeState, grasp_poses_from_task, rotation_angle
from dualarm_drake.station.resources import register_package
from dualarm_drake.station.scene import ARM_NAMES, GRASP_FRAME, add_arms, check_joint_order, resolve_scene_file
from dualarm_drake.station.station import MakeDualArmStation
from dualarm_drake.systems.reference import TaskSpaceReference

KNOT_PERIOD = 0.01  # s between the sampled grasp poses of the PiecewisePose


class PoseTrajectorySource(WitnessFreeLeafSystem):
    """Outputs the poses of PiecewisePose trajectories at the context's time.

    Output ports (one per trajectory, abstract RigidTransform, frame A = world):
      ``<name>`` (RigidTransform): X_WE(t), the trajectory evaluated at t.
    """

    def __init__(self, trajectories: dict):
        super().__init__()
        self._trajectories = dict(trajectories)
        for name, trajectory in self._trajectories.items():
            self.DeclareAbstractOutputPort(
                name, lambda: AbstractValue.Make(RigidTransform()),
                lambda context, output, trajectory=trajectory: output.set_value(trajectory.GetPose(context.get_time())),
                prerequisites_of_calc={self.time_ticket()})


def arm_plant(scene_file: str, arm: str) -> MultibodyPlant:
    """A continuous MultibodyPlant of one arm of the scene (its add_model, add_weld
    and add_frame directives only), finalized."""
    plant = MultibodyPlant(time_step=0.0)
    parser = Parser(plant)
    register_package(parser)
    directives = LoadModelDirectives(resolve_scene_file(parser, scene_file))
    prefix = arm + "::"
    mine = [d for d in directives.directives
            if (d.add_model is not None and d.add_model.name == arm)
            or (d.add_weld is not None and d.add_weld.child.startswith(prefix))
            or (d.add_frame is not None and d.add_frame.name.startswith(prefix))]
    ProcessModelDirectives(ModelDirectives(directives=mine), plant, parser)
    plant.Finalize()
    if plant.num_positions() != 7:
        raise ValueError(f"scene_file '{scene_file}': arm '{arm}' has {plant.num_positions()} positions, expected 7")
    return plant


def controller_plant(station) -> MultibodyPlant:
    """The arms of the station's scene plus half the object's mass welded to each
    hand at the object's centre of mass (so -tau_g carries the object's weight,
    half per hand).  nq = nv = nu = 14."""
    obj = station.config.object
    plant = MultibodyPlant(time_step=0.0)
    arms = add_arms(plant, station.config.scene_file)
    p_OoOcm_O = np.asarray(obj.p_OoOcm_O, dtype=float)
    # The object's centre of mass seen from each grasp frame (the grasp frames have O's orientation).
    for i, (G, X_OG) in enumerate(zip(arms.grasp_frames, (station.X_OG1, station.X_OG2))):
        p_GOcm_G = X_OG.inverse() @ p_OoOcm_O
        half = plant.AddRigidBody(f"half_object_{i + 1}", arms.instances[i],
                                  SpatialInertia(0.5 * obj.mass, np.zeros(3), UnitInertia.SolidSphere(1e-3)))
        plant.WeldFrames(G, half.body_frame(), RigidTransform(p_GOcm_G))
    plant.Finalize()
    check_joint_order(plant, arms)
    return plant


def grasp_pose_trajectories(reference: TaskSpaceReference, duration: float, knot_period: float = KNOT_PERIOD):
    """(X_WG1(t), X_WG2(t)) as PiecewisePose, from the task reference's samples."""
    n = max(2, int(np.ceil(duration / knot_period)) + 1)
    times = np.linspace(0.0, duration, n)
    poses = ([], [])
    for t in times:
        ref = reference.reference_at(t)
        for pose_list, (p, R) in zip(poses, grasp_poses_from_task(ref.p_ad, ref.R_ad, ref.p_rd_a, ref.R_rd1)):
            pose_list.append(RigidTransform(RotationMatrix(R), p))
    zero = np.zeros((3, 1))
    return tuple(PiecewisePose.MakeCubicLinearWithEndLinearVelocity(list(times), p, zero, zero) for p in poses)


@dataclass
class DrakePeerLoop:
    """The built peer and everything it must outlive (see the module docstring)."""

    diagram: object
    station: object  # StationParts
    reference: TaskSpaceReference
    poses: tuple  # (X_WG1(t), X_WG2(t)) PiecewisePose
    arm_plants: tuple  # the integrators' plants
    controller_plant: MultibodyPlant
    integrators: tuple
    interpolator: StateInterpolatorWithDiscreteDerivative
    controller: JointStiffnessController
    logger: VectorLogSink

    def set_initial_state(self, root_context) -> None:
        """The integrators' states and the interpolator's history at q0 (the
        integrators' default state is q = 0, not the plant's default)."""
        q0 = self.station.q0
        for i, integrator in enumerate(self.integrators):
            integrator.SetPositions(integrator.GetMyMutableContextFromRoot(root_context), q0[7 * i: 7 * (i + 1)])
        self.interpolator.set_initial_position(self.interpolator.GetMyMutableContextFromRoot(root_context), q0)


def build_drake_peer_loop(scenario, log_period=None) -> DrakePeerLoop:
    """The Drake built-ins loop for `scenario` (its station, waypoints, controller
    gains and CLIK posture gain); logs the station state every `log_period`
    (default the scenario's)."""
    station = MakeDualArmStation(scenario.station)
    dt = scenario.station.plant_config.time_step
    x0 = initial_task_state(station)
    reference = TaskSpaceReference(x0, scenario.waypoints)
    poses = grasp_pose_trajectories(reference, max(scenario.duration, reference.end_time()))
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    source = builder.AddSystem(PoseTrajectorySource({"X_WG1_desired": poses[0], "X_WG2_desired": poses[1]}))
    source.set_name("grasp_poses")
    gain = scenario.clik.k_null if scenario.clik.null_space_criterion == "posture" else 0.0
    plants, integrators = [], []
    mux = builder.AddSystem(Multiplexer([7, 7]))
    for i, arm in enumerate(ARM_NAMES):
        plant = arm_plant(scenario.station.scene_file, arm)
        q0 = station.q0[7 * i: 7 * (i + 1)]
        plant.SetDefaultPositions(q0)
        params = DifferentialInverseKinematicsParameters(7, 7)
        params.set_nominal_joint_position(q0)
        params.set_joint_centering_gain(gain * np.eye(7))
        params.set_joint_position_limits((plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()))
        v_max = plant.GetVelocityUpperLimits()
        params.set_joint_velocity_limits((-v_max, v_max))
        integrator = builder.AddSystem(DifferentialInverseKinematicsIntegrator(
            plant, plant.GetFrameByName(GRASP_FRAME), dt, params))
        integrator.set_name(f"diff_ik_{i + 1}")
        builder.Connect(source.get_output_port(i), integrator.GetInputPort("X_AE_desired"))
        builder.Connect(integrator.GetOutputPort("joint_positions"), mux.get_input_port(i))
        plants.append(plant)
        integrators.append(integrator)
    interpolator = builder.AddSystem(StateInterpolatorWithDiscreteDerivative(14, dt, suppress_initial_transient=True))
    control_plant = controller_plant(station)
    kp = np.asarray(scenario.controller.kp, dtype=float)
    kd = np.asarray(scenario.controller.kd, dtype=float)
    controller = builder.AddSystem(JointStiffnessController(control_plant, kp, kd))
    controller.set_name("joint_stiffness")
    builder.Connect(mux.get_output_port(0), interpolator.get_input_port())
    builder.Connect(interpolator.get_output_port(), controller.get_input_port_desired_state())
    builder.Connect(station.get_state_output_port(), controller.get_input_port_estimated_state())
    builder.Connect(controller.get_output_port_actuation(), station.get_actuation_input_port())
    logger = builder.AddSystem(VectorLogSink(28, scenario.log_period if log_period is None else log_period))
    logger.set_name("log")
    builder.Connect(station.get_state_output_port(), logger.get_input_port())
    diagram = builder.Build()
    diagram.set_name(f"drake_peer_{scenario.name}")
    return DrakePeerLoop(diagram, station, reference, poses, tuple(plants), control_plant, tuple(integrators),
                         interpolator, controller, logger)


def peer_tracking(loop: DrakePeerLoop, root_context) -> dict:
    """Task-space tracking of the simulated arms against the task reference, from
    the logged state (the same measures as the closed loop's metrics), and the
    hands' own pose errors against the PiecewisePose they track."""
    log = loop.logger.FindLog(root_context)
    t, x = log.sample_times(), log.data().T
    model = loop.station.control_model
    context = model.CreateDefaultContext()
    rows = {k: [] for k in ("abs_p", "abs_R", "rel_p", "rel_R", "hand_p", "hand_R")}
    for tk, xk in zip(t, x):
        model.plant.SetPositions(context, xk[:14])
        kin = model.calc(context, with_dynamics=False)
        s = CooperativeState.from_grasp_poses(kin.X_WG1.translation(), kin.X_WG1.rotation().matrix(),
                                              kin.X_WG2.translation(), kin.X_WG2.rotation().matrix())
        ref = loop.reference.reference_at(tk)
        rows["abs_p"].append(np.linalg.norm(ref.p_ad - s.p_a))
        rows["abs_R"].append(rotation_angle(ref.R_ad.T @ s.R_a))
        rows["rel_p"].append(np.linalg.norm(ref.p_rd_a - s.p_r_a))
        rows["rel_R"].append(rotation_angle(ref.R_rd1.T @ s.R_r1))
        for X, traj in zip((kin.X_WG1, kin.X_WG2), loop.poses):
            X_d = traj.GetPose(tk)
            rows["hand_p"].append(np.linalg.norm(X_d.translation() - X.translation()))
            rows["hand_R"].append(rotation_angle(X_d.rotation().InvertAndCompose(X.rotation()).matrix()))
    m = {k: float(np.max(v)) if v else 0.0 for k, v in rows.items()}
    return {
        "samples": int(len(t)),
        "absolute_position_error_max_m": m["abs_p"],
        "absolute_orientation_error_max_rad": m["abs_R"],
        "relative_position_error_max_m": m["rel_p"],
        "relative_orientation_error_max_rad": m["rel_R"],
        "hand_position_error_max_m": m["hand_p"],
        "hand_orientation_error_max_rad": m["hand_R"],
    }

