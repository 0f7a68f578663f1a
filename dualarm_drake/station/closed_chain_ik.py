"""Solving the closed chain: joint angles that put both grasp frames where the
object's grasp points are.

Given the object pose X_WO and the grasp points X_OG1, X_OG2 on the object,
each arm's inverse kinematics is independent (6 equations, 7 unknowns), so
each is solved by a damped Gauss-Newton iteration to machine precision, with
a small pull toward the seed posture in the null space.  Joint limits are
checked, not clamped: a solution outside them is reported as unreachable.
"""

import numpy as np
from pydrake.math import RigidTransform

from dualarm_drake.math.spatial import drake_to_linear_first


class UnreachableError(ValueError):
    """The requested object pose cannot be held by one of the arms."""


def pose_error(X_WG, X_WG_desired) -> np.ndarray:
    """[p_d - p; rotation vector of R_d R^T] (6), in W."""
    e = np.empty(6)
    e[:3] = X_WG_desired.translation() - X_WG.translation()
    aa = (X_WG_desired.rotation() @ X_WG.rotation().inverse()).ToAngleAxis()
    e[3:] = aa.axis() * aa.angle()
    return e


def _solve_arm(model, context, frame, arm_slice, X_WG_desired, seed, max_iterations, tol):
    from pydrake.multibody.tree import JacobianWrtVariable

    plant = model.plant
    W = plant.world_frame()
    q = plant.GetPositions(context).copy()
    q[arm_slice] = seed
    for _ in range(max_iterations):
        plant.SetPositions(context, q)
        e = pose_error(plant.CalcRelativeTransform(context, W, frame), X_WG_desired)
        if np.linalg.norm(e[:3]) < tol and np.linalg.norm(e[3:]) < tol:
            return q[arm_slice], e
        J = drake_to_linear_first(
            plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame, np.zeros(3), W, W)
        )[:, arm_slice]
        damping = 1e-6 + 1e-2 * min(1.0, np.linalg.norm(e))
        JJt = J @ J.T + damping**2 * np.eye(6)
        dq = J.T @ np.linalg.solve(JJt, e)
        # Pull toward the seed in the null space (keeps the elbow where the seed put it).
        N = np.eye(7) - J.T @ np.linalg.solve(JJt, J)
        dq += 0.1 * N @ (seed - q[arm_slice])
        step = np.linalg.norm(dq)
        if step > 0.5:
            dq *= 0.5 / step
        q[arm_slice] += dq
    plant.SetPositions(context, q)
    e = pose_error(plant.CalcRelativeTransform(context, W, frame), X_WG_desired)
    return q[arm_slice], e


def solve_grasp_configuration(
    model,
    X_WG1_desired: RigidTransform,
    X_WG2_desired: RigidTransform,
    seeds,
    tol: float = 1e-12,
    max_iterations: int = 200,
) -> np.ndarray:
    """q (14) with X_WG1(q) = X_WG1_desired and X_WG2(q) = X_WG2_desired.

    `model` is a ControlModel; `seeds` a list of 14-vectors tried in order.
    Raises UnreachableError naming the arm, its residual and any joint limit
    violated if no seed converges inside the joint limits.
    """
    context = model.CreateDefaultContext()
    q = np.zeros(14)
    for arm_index, (frame, X_des) in enumerate(((model.G1, X_WG1_desired), (model.G2, X_WG2_desired))):
        arm = slice(7 * arm_index, 7 * arm_index + 7)
        name = f"iiwa_{arm_index + 1}"
        failures = []
        for seed in seeds:
            seed = np.asarray(seed, dtype=float)
            q_arm, e = _solve_arm(model, context, frame, arm, X_des, seed[arm], max_iterations, tol)
            err_p, err_R = np.linalg.norm(e[:3]), np.linalg.norm(e[3:])
            lo, hi = model.q_lower[arm], model.q_upper[arm]
            outside = [j + 1 for j in range(7) if not lo[j] <= q_arm[j] <= hi[j]]
            if err_p < 1e-9 and err_R < 1e-9 and not outside:
                q[arm] = q_arm
                break
            failures.append((err_p, err_R, outside))
        else:
            best = min(failures, key=lambda f: (bool(f[2]), f[0] + f[1]))
            why = (
                f"joints {best[2]} outside their limits"
                if best[2] and best[0] < 1e-9
                else f"residual {best[0]:.3g} m / {best[1]:.3g} rad"
            )
            p = X_des.translation()
            raise UnreachableError(
                f"arm '{name}' cannot reach its grasp pose at p = [{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}] m "
                f"(best of {len(failures)} seeds: {why}); move the object or the arm bases"
            )
    return q


def grasp_targets(X_WO: RigidTransform, X_OG1: RigidTransform, X_OG2: RigidTransform):
    return X_WO @ X_OG1, X_WO @ X_OG2



