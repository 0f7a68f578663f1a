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

from dualarm_drake import kernels


class GraspWrenchSensor(LeafSystem):
    """h = [h1; h2] from the plant's wrist reactions (see the module docstring
    for the ports).  Per hand, the constant body-frame quantities are folded
    at construction (kernels.hand_parameters), and a sample is one compiled
    kernel per hand (kernels.hand_wrench)."""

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
            X_BJc = joint.frame_on_child().GetFixedPoseInBodyFrame()
            p_BoG_B = frame.GetFixedPoseInBodyFrame().translation()
            # Columns: p_GJc, p_GBcm, p_BoBcm (all in B); R_WB times them gives them in W.
            offsets_B = np.column_stack([X_BJc.translation() - p_BoG_B, p_BoBcm_B - p_BoG_B, p_BoBcm_B])
            self._hands.append((
                int(body.index()), int(joint.index()),
                kernels.hand_parameters(X_BJc.rotation().matrix(), offsets_B, mass, mass * self._gravity, I_BBcm_B),
            ))
        self.DeclareAbstractInputPort("reaction_forces", AbstractValue.Make([SpatialForce()]))
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractInputPort("body_spatial_velocities", AbstractValue.Make([SpatialVelocity()]))
        self.DeclareAbstractInputPort("body_spatial_accelerations", AbstractValue.Make([SpatialAcceleration()]))
        self.DeclareVectorOutputPort("h", 12, self._calc_h)

    def get_h_output_port(self):
        return self.GetOutputPort("h")

    def _calc_h(self, context, output):
        F_all = self.get_input_port(0).Eval(context)
        X_all = self.get_input_port(1).Eval(context)
        V_all = self.get_input_port(2).Eval(context)
        A_all = self.get_input_port(3).Eval(context)
        h = np.empty(12)
        for i, (b, j, params) in enumerate(self._hands):
            F_Jc, A_WB = F_all[j], A_all[b]
            kernels.hand_wrench(
                X_all[b].rotation().matrix(), F_Jc.translational(), F_Jc.rotational(), V_all[b].rotational(),
                A_WB.rotational(), A_WB.translational(), params, h, 6 * i,
            )
        output.SetFromVector(h)
