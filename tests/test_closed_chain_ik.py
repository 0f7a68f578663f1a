"""The closed-chain solve (station/closed_chain_ik.py) through Drake's
InverseKinematics: targets made by forward kinematics from known joint angles,
so each test knows a solution exists (or, beyond a joint limit, that none
does inside the limits).

Tolerance: the solver promises `tol` = 1e-12 m / rad on the pose error, and
forward kinematics of a ~1 m arm rounds at ~1e-15, so 1e-12 is checked as is.
"""

import numpy as np
import pytest
from pydrake.math import RigidTransform

from dualarm_drake.station.closed_chain_ik import UnreachableError, pose_error, solve_grasp_configuration
from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.station import StationConfig

SEED = 4711
Q_SEED = np.array(StationConfig().q_seed)


@pytest.fixture(scope="module")
def model():
    return ControlModel()


def _grasp_poses(model, q):
    context = model.CreateDefaultContext()
    model.plant.SetPositions(context, q)
    W = model.plant.world_frame()
    return [model.plant.CalcRelativeTransform(context, W, G) for G in (model.G1, model.G2)]


def _check_solution(model, q, targets, tol=1e-12):
    assert np.all(q >= model.q_lower) and np.all(q <= model.q_upper), "joint limits"
    for X_WG, X_des in zip(_grasp_poses(model, q), targets):
        X_err = X_des.inverse() @ X_WG
        assert np.linalg.norm(X_err.translation()) <= tol
        assert X_err.rotation().ToAngleAxis().angle() <= tol


def _random_q(model, rng, margin=0.8):
    lo, hi = model.q_lower, model.q_upper
    return rng.uniform(margin * lo, margin * hi)


@pytest.mark.parametrize("k", range(4))
def test_solved_pose_matches_the_target(model, k):
    rng = np.random.default_rng(SEED + k)
    q_true = _random_q(model, rng)
    targets = _grasp_poses(model, q_true)
    seeds = [q_true + 0.3 * rng.standard_normal(14), np.r_[Q_SEED, Q_SEED]]
    q = solve_grasp_configuration(model, *targets, seeds=seeds)
    _check_solution(model, q, targets)


def test_solution_at_a_joint_limit_stays_inside(model):
    """The target is made with joint 2 of each arm at its upper limit: the
    optimizer meets the bound, and the polish must not step past it."""
    rng = np.random.default_rng(SEED + 10)
    q_true = _random_q(model, rng, margin=0.5)
    q_true[[1, 8]] = model.q_upper[[1, 8]]
    targets = _grasp_poses(model, q_true)
    q = solve_grasp_configuration(model, *targets, seeds=[q_true + 0.05 * rng.standard_normal(14)])
    _check_solution(model, q, targets)


def test_pose_reachable_only_beyond_the_elbow_limit_is_unreachable(model):
    """The distance from the shoulder (joints 1-2) to the wrist (joints 6-7)
    depends on q4 alone, |p_SW|^2 = a^2 + b^2 + 2 a b cos q4 (a = 0.42 m,
    b = 0.40 m); at q4 = -2.6 rad (limit -2.094) it is 0.22 m, shorter than any
    configuration inside the limits (0.41 m at |q4| = 2.094): no solution."""
    a, b = 0.42, 0.40
    assert np.sqrt(a**2 + b**2 + 2 * a * b * np.cos(2.6)) < np.sqrt(a**2 + b**2 + 2 * a * b * np.cos(model.q_upper[3]))
    q_true = np.r_[0.3, 0.5, 0.2, -2.6, 0.4, 0.6, 0.1, Q_SEED]
    assert q_true[3] < model.q_lower[3]
    targets = _grasp_poses(model, q_true)
    with pytest.raises(UnreachableError, match="arm 'iiwa_1' cannot reach") as info:
        solve_grasp_configuration(model, *targets, seeds=[q_true, np.r_[Q_SEED, Q_SEED]])
    assert "joint limits" in str(info.value)


def test_far_pose_for_arm_2_names_arm_2(model):
    X_WG1, X_WG2 = _grasp_poses(model, np.r_[Q_SEED, Q_SEED])
    far = RigidTransform(X_WG2.rotation(), X_WG2.translation() + [0.0, 0.0, 1.5])
    with pytest.raises(UnreachableError, match="arm 'iiwa_2' cannot reach.*residual"):
        solve_grasp_configuration(model, X_WG1, far, seeds=[np.r_[Q_SEED, Q_SEED]])


def test_solution_is_the_nearest_to_the_seed_on_its_branch(model):
    """Redundancy: among the solutions, the one nearest the seed (the IK's
    cost) - so a seed that is itself a solution is returned unchanged."""
    rng = np.random.default_rng(SEED + 20)
    q_true = _random_q(model, rng)
    targets = _grasp_poses(model, q_true)
    q = solve_grasp_configuration(model, *targets, seeds=[q_true])
    np.testing.assert_allclose(q, q_true, rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    "seeds,tol,match",
    [([], 1e-12, "seeds"), ([np.zeros(7)], 1e-12, r"seeds\[0\]"), ([np.full(14, np.nan)], 1e-12, r"seeds\[0\]"),
     ([np.zeros(14)], 0.0, "tol")],
)
def test_bad_arguments(model, seeds, tol, match):
    X = RigidTransform()
    with pytest.raises(ValueError, match=match):
        solve_grasp_configuration(model, X, X, seeds=seeds, tol=tol)


def test_pose_error_is_position_and_rotation_vector():
    """Independent: a pure rotation about z by 0.3 rad and a translation."""
    from pydrake.math import RotationMatrix

    X = RigidTransform([0.1, 0.2, 0.3])
    X_d = RigidTransform(RotationMatrix.MakeZRotation(0.3), [0.4, 0.2, 0.3])
    np.testing.assert_allclose(pose_error(X, X_d), [0.3, 0.0, 0.0, 0.0, 0.0, 0.3], rtol=0, atol=1e-15)
