"""J_a and J_r of the real arms against finite differences of the task variables (docs/method.md section 2)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualarm_drake.math.cooperative import CooperativeState, absolute_jacobian, relative_jacobian
from dualarm_drake.station.control_model import ControlModel

MODEL = {}


def _model(scene):
    if scene not in MODEL:
        MODEL[scene] = ControlModel(scene) if scene else ControlModel()
    return MODEL[scene]


def _task(model, context, q):
    model.plant.SetPositions(context, q)
    kin = model.calc(context, with_dynamics=False)
    X1, X2 = kin.X_WG1, kin.X_WG2
    s = CooperativeState.from_grasp_poses(
        X1.translation(), X1.rotation().matrix(), X2.translation(), X2.rotation().matrix()
    )
    return s, kin


def _vee_rate(R_plus, R_minus, R, h):
    """omega (world) with dR/dt = S(omega) R, from a central difference."""
    S = (R_plus - R_minus) / (2 * h) @ R.T
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


SCENES = [None, "package://dualarm_drake/dual_iiwa_rotated.dmd.yaml"]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scene=st.sampled_from(SCENES), null_relative=st.booleans())
def test_task_jacobians_match_finite_differences(seed, scene, null_relative):
    model = _model(scene)
    context = model.CreateDefaultContext()
    rng = np.random.default_rng(seed)
    lo, hi = model.q_lower, model.q_upper
    q = rng.uniform(0.8 * lo, 0.8 * hi)
    s, kin = _task(model, context, q)
    J_a = absolute_jacobian(kin.J_WG1, kin.J_WG2)
    J_r = relative_jacobian(kin.J_WG1, kin.J_WG2)
    dq = rng.normal(size=14)
    if null_relative:
        # A motion with no relative velocity: the relative axis k is then fixed,
        # and omega_a = (omega_1 + omega_2)/2 is exactly the rate of R_a.
        _, sv, Vt = np.linalg.svd(J_r)
        dq = Vt[6:].T @ rng.normal(size=8)
    dq /= np.linalg.norm(dq)
    h = 1e-6
    sp, _ = _task(model, context, q + h * dq)
    sm, _ = _task(model, context, q - h * dq)
    v_a, v_r = J_a @ dq, J_r @ dq
    scale = 1.0 + np.abs(v_a).max() + np.abs(v_r).max()
    np.testing.assert_allclose(v_a[:3], (sp.p_a - sm.p_a) / (2 * h), atol=1e-7 * scale)
    np.testing.assert_allclose(v_r[:3], (sp.p_r - sm.p_r) / (2 * h), atol=1e-7 * scale)
    # omega_r = omega_2 - omega_1 in world: dR_r1/dt R_r1^T = S(R_1^T omega_r).
    omega_r1 = _vee_rate(sp.R_r1, sm.R_r1, s.R_r1, h)
    np.testing.assert_allclose(v_r[3:], s.R_1 @ omega_r1, atol=1e-7 * scale)
    omega_Ra = _vee_rate(sp.R_a, sm.R_a, s.R_a, h)
    if null_relative:
        np.testing.assert_allclose(v_a[3:], omega_Ra, atol=1e-7 * scale)
    # (3.12): pdot_r = R_a pdot_r^a + S(omega_a) R_a p_r^a, with the true rate of R_a.
    pdot_r_a = (sp.p_r_a - sm.p_r_a) / (2 * h)
    np.testing.assert_allclose(
        v_r[:3], s.R_a @ pdot_r_a + np.cross(omega_Ra, s.R_a @ s.p_r_a), atol=1e-7 * scale
    )


def test_omega_a_caveat_on_the_arms():
    """Away from rigid-grasp motions, (omega_1 + omega_2)/2 is the chapter's
    definition, not the rate of R_a (docs/method.md section 2): measure the gap."""
    model = _model(None)
    context = model.CreateDefaultContext()
    rng = np.random.default_rng(11)
    gaps = []
    for _ in range(10):
        q = rng.uniform(0.8 * model.q_lower, 0.8 * model.q_upper)
        s, kin = _task(model, context, q)
        dq = rng.normal(size=14)
        dq /= np.linalg.norm(dq)
        h = 1e-6
        sp, _ = _task(model, context, q + h * dq)
        sm, _ = _task(model, context, q - h * dq)
        omega_a = (absolute_jacobian(kin.J_WG1, kin.J_WG2) @ dq)[3:]
        gaps.append(np.linalg.norm(omega_a - _vee_rate(sp.R_a, sm.R_a, s.R_a, h)) / np.linalg.norm(omega_a))
    # A relative rotation about a moving axis makes them differ (by a few % here).
    assert np.median(gaps) > 1e-4, gaps
    print(f"relative gap |omega_a - rate of R_a| / |omega_a|: median {np.median(gaps):.3g}, max {max(gaps):.3g}")


@pytest.mark.parametrize("scene", SCENES)
def test_grasp_jacobians_match_finite_differences(scene):
    """J_WG1, J_WG2 (linear rows first) against finite differences of the grasp poses."""
    model = _model(scene)
    context = model.CreateDefaultContext()
    rng = np.random.default_rng(5)
    for _ in range(10):
        q = rng.uniform(0.8 * model.q_lower, 0.8 * model.q_upper)
        _, kin = _task(model, context, q)
        dq = rng.normal(size=14)
        h = 1e-6
        _, kp = _task(model, context, q + h * dq)
        _, km = _task(model, context, q - h * dq)
        for J, Xp, Xm, X, arm in ((kin.J_WG1, kp.X_WG1, km.X_WG1, kin.X_WG1, slice(0, 7)),
                                  (kin.J_WG2, kp.X_WG2, km.X_WG2, kin.X_WG2, slice(7, 14))):
            v = J @ dq[arm]
            np.testing.assert_allclose(v[:3], (Xp.translation() - Xm.translation()) / (2 * h), atol=1e-6)
            w = _vee_rate(Xp.rotation().matrix(), Xm.rotation().matrix(), X.rotation().matrix(), h)
            np.testing.assert_allclose(v[3:], w, atol=1e-6)


def test_task_jacobian_and_pose_from_drake_on_the_arms():
    """task_jacobian_from_drake and task_pose (the CLIK's path: Drake's 6x14 Jacobians and 3x4
    poses) against the blocks of ControlModel.calc assembled here and Drake's AngleAxis."""
    from pydrake.common.eigen_geometry import AngleAxis
    from pydrake.math import RotationMatrix
    from pydrake.multibody.tree import JacobianWrtVariable

    from dualarm_drake.math.cooperative import task_jacobian_from_drake, task_pose

    model = _model(None)
    plant, W = model.plant, model.plant.world_frame()
    context = model.CreateDefaultContext()
    rng = np.random.default_rng(17)
    for _ in range(4):
        q = rng.uniform(0.8 * model.q_lower, 0.8 * model.q_upper)
        plant.SetPositions(context, q)
        kin = model.calc(context, with_dynamics=False)
        Jd = [plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, G, np.zeros(3), W, W)
              for G in (model.G1, model.G2)]
        J1, J2 = kin.J_WG1, kin.J_WG2
        np.testing.assert_allclose(task_jacobian_from_drake(*Jd), np.block([[0.5 * J1, 0.5 * J2], [-J1, J2]]),
                                   rtol=1e-15, atol=0)
        X1, X2 = (G.CalcPoseInWorld(context).GetAsMatrix34() for G in (model.G1, model.G2))
        p_a, R_a, p_r, p_r_a, R_r1, theta = task_pose(X1[:, 3], X1[:, :3], X2[:, 3], X2[:, :3])
        R1, R2 = kin.X_WG1.rotation().matrix(), kin.X_WG2.rotation().matrix()
        aa = RotationMatrix(R1.T @ R2).ToAngleAxis()
        assert abs(theta - aa.angle()) < 1e-12 and theta > 1e-3
        np.testing.assert_allclose(R_a, R1 @ RotationMatrix(AngleAxis(0.5 * aa.angle(), aa.axis())).matrix(),
                                   atol=1e-13)
        np.testing.assert_allclose(p_a, 0.5 * (kin.X_WG1.translation() + kin.X_WG2.translation()), atol=1e-15)
        np.testing.assert_allclose(p_r, kin.X_WG2.translation() - kin.X_WG1.translation(), atol=1e-15)
        np.testing.assert_allclose(R_a @ p_r_a, p_r, atol=1e-14)
        np.testing.assert_allclose(R_r1, R1.T @ R2, atol=1e-14)
