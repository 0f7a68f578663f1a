"""The controller's model of the two arms, without the object.

This is what a real dual-arm controller knows: g(q), M(q), and the grasp-frame
poses and Jacobians J_1, J_2, computed from the same model files that the
simulation uses.  The object is not part of it (its weight enters the control
laws only through the estimate g_o of docs/method.md section 5).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from dualarm_drake.math.spatial import LINEAR_FIRST_ROWS
from dualarm_drake.station.scene import DEFAULT_SCENE, add_arms, check_joint_order


@dataclass
class ArmKinematics:
    """Everything the control laws need at one configuration (world frame W).

    J_WG1, J_WG2 are 6x7 geometric Jacobians of the grasp frame origins, linear
    rows first; J is blockdiag(J_WG1, J_WG2) (12x14) of docs/method.md section 4.
    """

    X_WG1: object
    X_WG2: object
    J_WG1: np.ndarray
    J_WG2: np.ndarray
    g: np.ndarray | None = None  # g(q) of (3.29): left-hand-side gravity term
    M: np.ndarray | None = None
    _J: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def J(self) -> np.ndarray:
        """blockdiag(J_WG1, J_WG2) (12x14), built on first use and kept (read-only)."""
        if self._J is None:
            J = np.zeros((12, 14))
            J[:6, :7] = self.J_WG1
            J[6:, 7:] = self.J_WG2
            J.flags.writeable = False
            self._J = J
        return self._J


_ORIGIN = np.zeros(3)
_ORIGIN.flags.writeable = False


class ControlModel:
    """A MultibodyPlant of the two arms only, and the quantities computed from it."""

    def __init__(self, scene_file: str = DEFAULT_SCENE):
        self.plant = MultibodyPlant(time_step=0.0)
        self.arms = add_arms(self.plant, scene_file)
        self.plant.Finalize()
        check_joint_order(self.plant, self.arms)
        self.scene_file = scene_file
        self.G1, self.G2 = self.arms.grasp_frames
        self.q_lower = self.plant.GetPositionLowerLimits()
        self.q_upper = self.plant.GetPositionUpperLimits()
        self.v_upper = self.plant.GetVelocityUpperLimits()
        self.effort_limits = np.array(
            [self.plant.get_joint_actuator(i).effort_limit() for i in self.plant.GetJointActuatorIndices()]
        )

    def CreateDefaultContext(self):
        return self.plant.CreateDefaultContext()

    def calc(self, context, with_dynamics: bool = True) -> ArmKinematics:
        """Kinematics (and, if asked, g and M) at the configuration in `context`."""
        plant, W, kV = self.plant, self.plant.world_frame(), JacobianWrtVariable.kV
        # Each arm's 6x7 block of its 6x14 Drake Jacobian, rows reordered to linear first.
        kin = ArmKinematics(
            X_WG1=plant.CalcRelativeTransform(context, W, self.G1),
            X_WG2=plant.CalcRelativeTransform(context, W, self.G2),
            J_WG1=plant.CalcJacobianSpatialVelocity(context, kV, self.G1, _ORIGIN, W, W)[LINEAR_FIRST_ROWS, :7],
            J_WG2=plant.CalcJacobianSpatialVelocity(context, kV, self.G2, _ORIGIN, W, W)[LINEAR_FIRST_ROWS, 7:],
        )
        if with_dynamics:
            kin.g = -plant.CalcGravityGeneralizedForces(context)  # docs/method.md section 7
            kin.M = plant.CalcMassMatrix(context)
        return kin
