"""Singularities of an arm's geometric Jacobian, and the UR3e's in closed form.

`jacobian_singular_values` gives the singular values of one arm's 6 x n_i
geometric Jacobian J_WF (Drake's CalcJacobianSpatialVelocity of a frame F on
the arm, with respect to the arm's joint velocities, measured and expressed in
W; angular rows in rad/s, linear rows in m/s).  For a 6-joint arm J_WF is
square, so its smallest singular value sigma_min goes to 0 where the arm loses
a direction of motion; a redundant arm (7 joints) is singular only where
sigma_min of its 6 x 7 J goes to 0.

The UR3e's geometry (standard DH, UR's Base frame, theta_i = q_i; the model's
lengths are the table's millimetre values, `ur3e_dh_lengths`) gives its
singular set in closed form:

  det J = a2 a3 sin(q3) sin(q5) (a2 cos q2 + a3 cos(q2 + q3) + d5 sin(q2 + q3 + q4))

with J's rows linear first (the project's order; Drake's [angular; linear]
order flips the sign).  det J is the same for any reference point on the
flange and any expressed-in frame: the two change J by factors of
determinant 1.  Three factors, three singularities:

  wrist     sin q5 = 0: the axes of joints 4 and 6 are parallel;
  elbow     sin q3 = 0: the arm stretched (q3 = 0) or folded back (q3 = +-pi);
  shoulder  a2 cos q2 + a3 cos(q2 + q3) + d5 sin(q2 + q3 + q4) = 0: the wrist
            point (where the joint 5 axis meets the arm's plane) lies on the
            shoulder-pan axis; the factor is that point's signed distance
            from the axis, in m.

`ur3e_singularity_measures` returns |sin q5|, |sin q3| and that distance;
`ur3e_singular_configurations` returns one configuration on each singular
set, next to a given posture.  Both read only the DH lengths; the Jacobian
test in tests/ checks them against Drake's J of the model.
"""

import json
import math

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable

from dualarm_drake.station.resources import model_path

UR3E_PARAMETER_FILE = "ur3e_parameters.json"
SINGULARITY_KINDS = ("wrist", "elbow", "shoulder")


def jacobian_singular_values(plant, context, frame, instance) -> np.ndarray:
    """Singular values (descending) of J_WF, the 6 x n geometric Jacobian of
    `frame`'s origin in W with respect to the velocities of model `instance`."""
    W = plant.world_frame()
    J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame, np.zeros(3), W, W)
    columns = []
    for index in plant.GetJointIndices(instance):
        joint = plant.get_joint(index)
        columns.extend(range(joint.velocity_start(), joint.velocity_start() + joint.num_velocities()))
    if not columns:
        raise ValueError(f"model instance {plant.GetModelInstanceName(instance)} has no joint velocities")
    return np.linalg.svd(J[:, sorted(columns)], compute_uv=False)


def jacobian_sigma_min(plant, context, frame, instance) -> float:
    """sigma_min of J_WF (see jacobian_singular_values): 0 at a singularity."""
    return float(jacobian_singular_values(plant, context, frame, instance)[-1])


def ur3e_dh_lengths(params: dict | None = None) -> dict:
    """The DH lengths d1, a2, a3, d4, d5, d6 (m) of the UR3e model, read from
    the joint origins of its parameter table (models/ur3e_parameters.json):
    the joints 2, 3, 4 are parallel, so the offsets along them add up to d4."""
    if params is None:
        params = json.loads(model_path(UR3E_PARAMETER_FILE).read_text())
    j = [params["joints"][name]["xyz"] for name in params["joint_order"]]
    return {
        "d1": j[0][2],
        "a2": -j[2][2],
        "a3": -j[3][2],
        "d4": j[1][1] + j[2][1] + j[4][1],
        "d5": j[5][2],
        "d6": params["tool0"]["xyz"][1],
    }


def _q6(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q must be 6 finite UR3e joint angles, got {q!r}")
    return q


def ur3e_shoulder_distance(q, lengths: dict | None = None) -> float:
    """a2 cos q2 + a3 cos(q2 + q3) + d5 sin(q2 + q3 + q4) (m): the wrist point's
    signed distance from the shoulder-pan axis (0: shoulder singularity)."""
    q = _q6(q)
    L = lengths or ur3e_dh_lengths()
    return L["a2"] * math.cos(q[1]) + L["a3"] * math.cos(q[1] + q[2]) + L["d5"] * math.sin(q[1] + q[2] + q[3])


def ur3e_jacobian_determinant(q, lengths: dict | None = None) -> float:
    """det J of the UR3e at q, J's rows linear first, closed form (see the module docstring)."""
    q = _q6(q)
    L = lengths or ur3e_dh_lengths()
    return L["a2"] * L["a3"] * math.sin(q[2]) * math.sin(q[4]) * ur3e_shoulder_distance(q, L)


def ur3e_singularity_measures(q, lengths: dict | None = None) -> dict:
    """Distances from the three singular sets: wrist |sin q5|, elbow |sin q3|
    (both in [0, 1], 1 farthest) and shoulder |distance of the wrist point from
    the pan axis| (m)."""
    q = _q6(q)
    return {
        "wrist": abs(math.sin(q[4])),
        "elbow": abs(math.sin(q[2])),
        "shoulder": abs(ur3e_shoulder_distance(q, lengths)),
    }


def ur3e_singular_configurations(q_near, lengths: dict | None = None) -> dict:
    """One configuration on each singular set, next to the posture `q_near`:

      wrist     q_near with q5 = 0;
      elbow     q_near with q3 = 0;
      shoulder  q_near with q3 and q4 changed, q2 + q3 + q4 kept (the tool's
                pitch in the arm's plane), so that the wrist point is on the pan
                axis: cos(q2 + q3) = -(a2 cos q2 + d5 sin(q2 + q3 + q4)) / a3,
                taking the root with q3 in [-pi, pi] nearest q_near's.

    Raises ValueError if the shoulder set cannot be reached by changing q3 at
    this q2 (the upper arm leans too far for the forearm to bring the wrist
    point back over the base)."""
    q = _q6(q_near)
    L = lengths or ur3e_dh_lengths()
    wrist, elbow = q.copy(), q.copy()
    wrist[4] = 0.0
    elbow[2] = 0.0
    q234 = q[1] + q[2] + q[3]
    c23 = -(L["a2"] * math.cos(q[1]) + L["d5"] * math.sin(q234)) / L["a3"]
    if abs(c23) > 1.0:
        raise ValueError(
            f"no shoulder-singular configuration at q2 = {q[1]:.4f} rad with q2 + q3 + q4 = {q234:.4f} rad "
            f"(would need cos(q2 + q3) = {c23:.4f}); choose another q_near"
        )
    candidates = []
    for q23 in (math.acos(c23), -math.acos(c23)):
        for turn in (-2 * math.pi, 0.0, 2 * math.pi):
            q3 = q23 + turn - q[1]
            if -math.pi <= q3 <= math.pi:
                candidates.append(q3)
    if not candidates:
        raise ValueError(f"no shoulder-singular configuration with the elbow in [-pi, pi] at q2 = {q[1]:.4f} rad")
    q3 = min(candidates, key=lambda x: abs(x - q[2]))
    shoulder = q.copy()
    shoulder[2] = q3
    q4 = q234 - q[1] - q3
    shoulder[3] = min((q4 - 2 * math.pi, q4, q4 + 2 * math.pi), key=lambda x: abs(x - q[3]))
    return {"wrist": wrist, "elbow": elbow, "shoulder": shoulder}
