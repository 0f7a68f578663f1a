"""Solving the closed chain: joint angles that put both grasp frames where the
object's grasp points are.

Given the object pose X_WO and the grasp points X_OG1, X_OG2 on the object,
each arm's inverse kinematics is independent (6 equations, n_i unknowns: 7 for
the iiwa, 6 for a square arm, whose solutions are isolated branches).  Per
arm and per seed, Drake's InverseKinematics solves

  min |q_i - q_seed,i|^2  s.t.  p_WGi(q) = p_WGi,d,  angle(R_WGi(q), R_WGi,d) <= THETA_BOUND,
                                q_lower <= q <= q_upper   (the plant's joint limits)

with the other arm's joints locked, and a few Newton steps on the pose error
(minimum-norm steps through the grasp-frame Jacobian) then polish the solution
to `tol` (1e-12): the orientation bound is not tight because an angle bound of
zero has no gradient at its solution.  The polish never leaves the joint
limits: a joint whose step would leave them is held where it is and the
others take the step; a solution outside the limits is reported as
unreachable, never clamped.
"""

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import Solve

from dualarm_drake.math.spatial import LINEAR_FIRST_ROWS

# The orientation constraint's angle bound (rad) and the position constraint's
# half-width (m) for the optimizer; the Newton polish takes both to `tol`.
THETA_BOUND = 1e-6
POSITION_TOLERANCE = 1e-9
MAX_STEP = 0.5  # rad: the polish's longest step (it starts next to the solution)
_ORIGIN = np.zeros(3)


class UnreachableError(ValueError):
    """The requested object pose cannot be held by one of the arms."""


def pose_error(X_WG, X_WG_desired) -> np.ndarray:
    """[p_d - p; rotation vector of R_d R^T] (6), in W."""
    e = np.empty(6)
    e[:3] = X_WG_desired.translation() - X_WG.translation()
    aa = (X_WG_desired.rotation() @ X_WG.rotation().inverse()).ToAngleAxis()
    e[3:] = aa.axis() * aa.angle()
    return e


def _polish(plant, context, frame, arm, q, X_WG_desired, tol, max_iterations):
    """Newton steps on pose_error within the joint limits; returns (q, e)."""
    W = plant.world_frame()
    lower, upper = plant.GetPositionLowerLimits()[arm], plant.GetPositionUpperLimits()[arm]
    q = q.copy()
    for _ in range(max_iterations):
        plant.SetPositions(context, q)
        e = pose_error(plant.CalcRelativeTransform(context, W, frame), X_WG_desired)
        if np.linalg.norm(e[:3]) <= tol and np.linalg.norm(e[3:]) <= tol:
            return q, e
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame, _ORIGIN, W, W)
        J = J[LINEAR_FIRST_ROWS][:, arm]
        n = J.shape[1]
        free = np.ones(n, dtype=bool)
        while free.any():  # hold the joints whose step would leave their limits
            dq = np.zeros(n)
            dq[free] = np.linalg.lstsq(J[:, free], e, rcond=None)[0]
            dq *= min(1.0, MAX_STEP / max(np.linalg.norm(dq), 1e-300))
            q_arm = q[arm] + dq
            leaving = free & ((q_arm < lower) | (q_arm > upper))
            if not leaving.any():
                break
            free &= ~leaving
        else:
            break  # every joint held: no step left
        q[arm] = q_arm
    plant.SetPositions(context, q)
    return q, pose_error(plant.CalcRelativeTransform(context, W, frame), X_WG_desired)


def _arm_joints(plant, instance):
    return [plant.get_joint(j) for j in plant.GetJointIndices(instance) if plant.get_joint(j).num_positions() > 0]


def _solve_arm(model, arm_index, X_WG_desired, seed, tol, max_iterations):
    """(q (n1 + n2), e (6), solver_ok) for one arm from one seed (n1 + n2); the
    other arm is locked at the seed."""
    plant = model.plant
    frame = (model.G1, model.G2)[arm_index]
    arm = model.arm_slices[arm_index]
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, seed)
    for joint in _arm_joints(plant, model.arms.instances[1 - arm_index]):
        joint.Lock(context)
    ik = InverseKinematics(plant, context)  # joint limits from the plant
    W = plant.world_frame()
    p = X_WG_desired.translation()
    ik.AddPositionConstraint(frame, _ORIGIN, W, p - POSITION_TOLERANCE, p + POSITION_TOLERANCE)
    ik.AddOrientationConstraint(W, X_WG_desired.rotation(), frame, RotationMatrix(), THETA_BOUND)
    prog = ik.get_mutable_prog()
    q_vars = ik.q()
    prog.AddQuadraticErrorCost(np.eye(model.nq_arms[arm_index]), seed[arm], q_vars[arm])  # stay on the seed's branch
    prog.SetInitialGuess(q_vars, seed)
    result = Solve(prog)
    q = result.GetSolution(q_vars)
    polished, e = _polish(plant, plant.CreateDefaultContext(), frame, arm, q, X_WG_desired, tol, max_iterations)
    if not result.is_success():  # report the nearer of the optimizer's point and the polished one
        e_ik = _error_at(plant, frame, q, X_WG_desired)
        if _size(e_ik) < _size(e):
            return q, e_ik, False
    return polished, e, result.is_success()


def _size(e):
    return np.linalg.norm(e[:3]) + np.linalg.norm(e[3:])


def _error_at(plant, frame, q, X_WG_desired):
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    return pose_error(plant.CalcRelativeTransform(context, plant.world_frame(), frame), X_WG_desired)


class ClosedChainSolution:
    """What `solve_closed_chain` found: q (n1 + n2), and per arm the index of
    the seed it converged from (`seed_index`) and its residual (m, rad)."""

    def __init__(self, q, seed_index, residual):
        self.q, self.seed_index, self.residual = q, tuple(seed_index), tuple(residual)


def solve_closed_chain(
    model,
    X_WG1_desired: RigidTransform,
    X_WG2_desired: RigidTransform,
    seeds,
    tol: float = 1e-12,
    max_iterations: int = 200,
) -> ClosedChainSolution:
    """q (n1 + n2) with X_WG1(q) = X_WG1_desired and X_WG2(q) = X_WG2_desired to
    `tol` (m and rad), inside the joint limits, with the seed each arm took.

    `model` is a ControlModel; `seeds` a list of (n1 + n2)-vectors tried in
    order (each arm takes the first seed from which it converges).
    `max_iterations` bounds the Newton polish.  Raises UnreachableError naming
    the arm, its residual and any joint limit violated if no seed converges
    inside the joint limits: the grasp poses cannot close the chain there.
    """
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive number, got {tol}")
    n = model.nq
    seeds = [np.asarray(seed, dtype=float) for seed in seeds]
    if not seeds:
        raise ValueError(f"seeds must hold at least one {n}-vector")
    for k, seed in enumerate(seeds):
        if seed.shape != (n,) or not np.all(np.isfinite(seed)):
            raise ValueError(f"seeds[{k}] must be {n} finite joint angles (n1 + n2 = "
                             f"{model.nq_arms[0]} + {model.nq_arms[1]}), got shape {seed.shape}")
    q = np.zeros(n)
    lo, hi = model.q_lower, model.q_upper
    seed_index, residual = [], []
    for arm_index, X_des in enumerate((X_WG1_desired, X_WG2_desired)):
        arm = model.arm_slices[arm_index]
        name = model.arm_names[arm_index]
        failures = []
        for k, seed in enumerate(seeds):
            q_all, e, solver_ok = _solve_arm(model, arm_index, X_des, seed, tol, max_iterations)
            q_arm = q_all[arm]
            err_p, err_R = np.linalg.norm(e[:3]), np.linalg.norm(e[3:])
            outside = [j + 1 for j in range(q_arm.size) if not lo[arm][j] <= q_arm[j] <= hi[arm][j]]
            if err_p <= tol and err_R <= tol and not outside:
                q[arm] = q_arm
                seed_index.append(k)
                residual.append((err_p, err_R))
                break
            failures.append((err_p, err_R, outside, solver_ok))
        else:
            best = min(failures, key=lambda f: (bool(f[2]), f[0] + f[1]))
            why = (
                f"joints {best[2]} outside their limits"
                if best[2]
                else f"residual {best[0]:.3g} m / {best[1]:.3g} rad"
            )
            if not any(f[3] for f in failures):
                why += "; InverseKinematics found no solution within the joint limits"
            p = X_des.translation()
            raise UnreachableError(
                f"arm '{name}' cannot reach its grasp pose at p = [{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}] m, so the "
                f"grasp poses cannot close the chain (best of {len(failures)} seeds: {why}); move the object, "
                "the grasp poses or the arm bases"
            )
    return ClosedChainSolution(q, seed_index, residual)


def solve_grasp_configuration(model, X_WG1_desired, X_WG2_desired, seeds, tol: float = 1e-12,
                              max_iterations: int = 200) -> np.ndarray:
    """q (n1 + n2) of `solve_closed_chain` (the same arguments and errors)."""
    return solve_closed_chain(model, X_WG1_desired, X_WG2_desired, seeds, tol, max_iterations).q


def grasp_targets(X_WO: RigidTransform, X_OG1: RigidTransform, X_OG2: RigidTransform):
    return X_WO @ X_OG1, X_WO @ X_OG2
