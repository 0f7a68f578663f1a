"""Independent statics of the shipped UR3e scenes (plain Drake, nothing from
dualarm_drake's station or controller): load a scene's model directives into a
MultibodyPlant, find its two arms (the model instances holding a `grasp`
frame, in directive order), solve each arm's inverse kinematics for the
grasp poses X_WGi = X_WO X_OGi (Drake's InverseKinematics, then Newton steps
to 1e-12), and the joint torques that hold the object still:

  h = W# g_o                          (3.32) with h_int = 0, W# of (3.34)
  tau_i = g_i(q_i) + J_WGi(q_i)^T h_i   (the arm's gravity torque plus the
                                        hand wrench h_i it exerts on the object)

with g_o = [-m g_W; 0] (3.30) about the object's centre of mass, J_WGi the
6 x n_i geometric Jacobian of Gi (linear rows first) and g_i = -tau_g (Drake's
CalcGravityGeneralizedForces is the generalized force of gravity).
"""

import numpy as np
from independent_algebra import grasp_matrices
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import LoadModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import Solve


def ur3e_plant():
    """(plant, instance): one UR3e (models/ur3e.sdf) welded to the world at its
    base link, finalized."""
    from dualarm_drake.station.resources import model_path

    plant = MultibodyPlant(0.0)
    instance = Parser(plant).AddModels(str(model_path("ur3e.sdf")))[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("ur_base_link", instance))
    plant.Finalize()
    return plant, instance


class SceneArms:
    """A finalized plant of a scene and, per arm, (name, instance, grasp frame,
    position indices)."""

    def __init__(self, scene_path):
        from dualarm_drake.station.resources import register_package  # only the package map

        self.plant = MultibodyPlant(0.0)
        parser = Parser(self.plant)
        register_package(parser)
        ProcessModelDirectives(LoadModelDirectives(str(scene_path)), self.plant, parser)
        self.plant.Finalize()
        self.arms = []
        for k in range(self.plant.num_model_instances()):
            instance = self.plant.GetModelInstanceByName(self.plant.GetModelInstanceName(_index(k)))
            if not self.plant.HasFrameNamed("grasp", instance):
                continue
            joints = [self.plant.get_joint(j) for j in self.plant.GetJointIndices(instance)]
            idx = [j.position_start() for j in joints if j.num_positions() == 1]
            self.arms.append((self.plant.GetModelInstanceName(instance), instance,
                              self.plant.GetFrameByName("grasp", instance), np.array(sorted(idx))))
        self.context = self.plant.CreateDefaultContext()

    def set_arm(self, arm, q_arm):
        q = self.plant.GetPositions(self.context)
        q[self.arms[arm][3]] = q_arm
        self.plant.SetPositions(self.context, q)

    def X_WG(self, arm):
        return self.plant.CalcRelativeTransform(self.context, self.plant.world_frame(), self.arms[arm][2])

    def J_WG(self, arm):
        """6 x n_i, linear rows first, columns of this arm's joints."""
        W = self.plant.world_frame()
        J = self.plant.CalcJacobianSpatialVelocity(self.context, JacobianWrtVariable.kV, self.arms[arm][2],
                                                   np.zeros(3), W, W)
        return np.vstack([J[3:], J[:3]])[:, self.arms[arm][3]]

    def gravity_torque(self, arm):
        return -self.plant.CalcGravityGeneralizedForces(self.context)[self.arms[arm][3]]

    def effort_limits(self, arm):
        return self.plant.GetEffortUpperLimits()[self.arms[arm][3]]

    def solve(self, arm, X_WG_desired, seed, tol=1e-12):
        """q_arm with X_WGi(q_arm) = X_WG_desired to tol, from `seed` (IK
        nearest the seed, then Newton steps on the pose error)."""
        plant, (name, _, frame, idx) = self.plant, self.arms[arm]
        q_full = plant.GetPositions(self.context).copy()
        q_full[idx] = seed
        ik = InverseKinematics(plant)
        p = X_WG_desired.translation()
        ik.AddPositionConstraint(frame, np.zeros(3), plant.world_frame(), p - 1e-9, p + 1e-9)
        ik.AddOrientationConstraint(plant.world_frame(), X_WG_desired.rotation(), frame, RotationMatrix(), 1e-7)
        prog = ik.get_mutable_prog()
        prog.AddQuadraticErrorCost(np.eye(len(q_full)), q_full, ik.q())
        prog.SetInitialGuess(ik.q(), q_full)
        result = Solve(prog)
        if not result.is_success():
            raise AssertionError(f"{name}: no IK solution for p = {p}")
        q_arm = result.GetSolution(ik.q())[idx]
        for _ in range(50):
            self.set_arm(arm, q_arm)
            X = self.X_WG(arm)
            e = np.concatenate([X_WG_desired.translation() - X.translation(),
                                (X_WG_desired.rotation() @ X.rotation().inverse()).ToAngleAxis().angle()
                                * (X_WG_desired.rotation() @ X.rotation().inverse()).ToAngleAxis().axis()])
            if np.abs(e).max() < tol:
                return q_arm
            q_arm = q_arm + np.linalg.lstsq(self.J_WG(arm), e, rcond=None)[0]
        raise AssertionError(f"{name}: Newton polish did not converge (error {np.abs(e).max():.3g})")


def _index(k):
    from pydrake.multibody.tree import ModelInstanceIndex

    return ModelInstanceIndex(k)


def rigid_transport_poses(X_WO0: RigidTransform, p_WO1, R_WO1: RotationMatrix, n: int):
    """X_WO(s), s = 0..1 in n steps: positions linear in s, the rotation about one
    constant axis (the reference's path, systems/reference.py)."""
    aa = (X_WO0.rotation().inverse() @ R_WO1).ToAngleAxis()
    out = []
    for s in np.linspace(0.0, 1.0, n):
        from pydrake.common.eigen_geometry import AngleAxis

        R = X_WO0.rotation() @ RotationMatrix(AngleAxis(s * aa.angle(), aa.axis()))
        out.append(RigidTransform(R, (1 - s) * X_WO0.translation() + s * np.asarray(p_WO1)))
    return out


def static_hold(scene: SceneArms, q_arms, mass, p_OoOcm_O, X_WO):
    """(tau_1, tau_2, h, W, Wp) holding the object still at the arms' current q."""
    for arm, q in enumerate(q_arms):
        scene.set_arm(arm, q)
    p1, p2 = scene.X_WG(0).translation(), scene.X_WG(1).translation()
    p_o = X_WO @ np.asarray(p_OoOcm_O, dtype=float)
    W, Wp, _, _ = grasp_matrices(p1, p2, p_o)
    g_W = scene.plant.gravity_field().gravity_vector()
    g_o = np.concatenate([-mass * g_W, np.zeros(3)])  # (3.30)
    h = Wp @ g_o
    taus = [scene.gravity_torque(arm) + scene.J_WG(arm).T @ h[6 * arm:6 * arm + 6] for arm in (0, 1)]
    return taus[0], taus[1], h, W, Wp
