"""Wrist force/torque sensing: the wrench each hand exerts on the object.

The plant's reaction-forces port reports, for every joint, the spatial force
that the parent applies to the child body at the joint's child frame Jc,
expressed in Jc; under SAP it includes the weld constraint's forces.  Joint 7
of each arm is the wrist: removing the gravity and the rate of change of
momentum of link 7 (and its massless tool) from the joint-7 reaction leaves
the wrench the object applies to the hand, whose negative is

  h_i = [f_i; mu_i]: the wrench hand i exerts on the object, at the grasp
  point p_i, expressed in world (method.md section 4).

This is what a wrist sensor with load compensation measures, and it treats
both hands alike, whether the hand holds the object by the weld joint or by
the weld constraint.

Ports:
  input  "reaction_forces"            (plant, vector of SpatialForce by JointIndex)
  input  "body_poses"                 (plant, vector of RigidTransform by BodyIndex)
  input  "body_spatial_velocities"    (plant, vector of SpatialVelocity)
  input  "body_spatial_accelerations" (plant, vector of SpatialAcceleration)
  output "h"                          [f1; mu1; f2; mu2] (12)
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialAcceleration, SpatialForce, SpatialVelocity
from pydrake.systems.framework import LeafSystem


class GraspWrenchSensor(LeafSystem):
    def __init__(self, plant, link7_bodies, wrist_joints, grasp_frames):
        super().__init__()
        self._gravity = np.asarray(plant.gravity_field().gravity_vector(), dtype=float)
        self._hands = []
        for body, joint, frame in zip(link7_bodies, wrist_joints, grasp_frames):
            if frame.body().index() != body.index():
                raise ValueError(f"grasp frame '{frame.name()}' is not on body '{body.name()}'")
            if joint.child_body().index() != body.index():
                raise ValueError(f"joint '{joint.name()}' does not drive body '{body.name()}'")
            M_BBo_B = body.default_spatial_inertia()
            mass = M_BBo_B.get_mass()
            p_BoBcm_B = M_BBo_B.get_com()
            I_BBcm_B = M_BBo_B.Shift(p_BoBcm_B).CalcRotationalInertia().CopyToFullMatrix3()
            self._hands.append(
                dict(
                    body=int(body.index()),
                    joint=int(joint.index()),
                    X_BJc=joint.frame_on_child().GetFixedPoseInBodyFrame(),
                    p_BoG_B=frame.GetFixedPoseInBodyFrame().translation(),
                    mass=mass,
                    p_BoBcm_B=p_BoBcm_B,
                    I_BBcm_B=I_BBcm_B,
                )
            )
        self.DeclareAbstractInputPort("reaction_forces", AbstractValue.Make([SpatialForce()]))
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractInputPort("body_spatial_velocities", AbstractValue.Make([SpatialVelocity()]))
        self.DeclareAbstractInputPort("body_spatial_accelerations", AbstractValue.Make([SpatialAcceleration()]))
        self.DeclareVectorOutputPort("h", 12, self._calc_h)

    def _calc_h(self, context, output):
        F_all = self.get_input_port(0).Eval(context)
        X_all = self.get_input_port(1).Eval(context)
        V_all = self.get_input_port(2).Eval(context)
        A_all = self.get_input_port(3).Eval(context)
        h = np.empty(12)
        for i, hand in enumerate(self._hands):
            X_WB = X_all[hand["body"]]
            R_WB = X_WB.rotation().matrix()
            p_WBo = X_WB.translation()
            p_WG = p_WBo + R_WB @ hand["p_BoG_B"]
            # Joint reaction on the link, at Jc, expressed in Jc -> in W at Jc.
            F_Jc = F_all[hand["joint"]]
            X_WJc = X_WB @ hand["X_BJc"]
            R_WJc = X_WJc.rotation().matrix()
            f_J = R_WJc @ F_Jc.translational()
            mu_J = R_WJc @ F_Jc.rotational() + np.cross(X_WJc.translation() - p_WG, f_J)
            # Gravity on the link, at its centre of mass.
            m = hand["mass"]
            p_WBcm = p_WBo + R_WB @ hand["p_BoBcm_B"]
            r = p_WBcm - p_WG
            f_g = m * self._gravity
            mu_g = np.cross(r, f_g)
            # Rate of change of the link's momentum, about p_G.
            w = V_all[hand["body"]].rotational()
            alpha = A_all[hand["body"]].rotational()
            a_Bo = A_all[hand["body"]].translational()
            r_cm = p_WBcm - p_WBo
            a_cm = a_Bo + np.cross(alpha, r_cm) + np.cross(w, np.cross(w, r_cm))
            I_W = R_WB @ hand["I_BBcm_B"] @ R_WB.T
            f_dot = m * a_cm
            mu_dot = I_W @ alpha + np.cross(w, I_W @ w) + np.cross(r, f_dot)
            h[6 * i : 6 * i + 3] = f_J + f_g - f_dot
            h[6 * i + 3 : 6 * i + 6] = mu_J + mu_g - mu_dot
        output.SetFromVector(h)
