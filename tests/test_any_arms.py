"""Any two serial arms from the scene: a 6-joint test
arm with an iiwa (6+7 = 13 joints, J 12x13) and with itself (6+6, the
chapter's square J), and the UR3e scenes, with rotated bases, an off-centre
centre of mass and grasp poses off the face centres.

Every check is against an independent computation: the grasp poses from the
plant's frames, h = W# g_o with W built here (tests/independent_algebra.py),
the laws with explicit matrices, the object's motion from the plant."""

import warnings

import numpy as np
import pytest
from fixture_arms import KD_IIWA, KP_IIWA, SEED_IIWA, gains, seeds, write_scene
from independent_algebra import grasp_matrices, jt_pinv
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable

from dualarm_drake.app.hold import run_static_hold
from dualarm_drake.app.scenario import Scenario
from dualarm_drake.app.simulation import build_closed_loop, run_closed_loop
from dualarm_drake.station.station import (
    IkBranchWarning,
    MakeDualArmStation,
    ObjectConfig,
    StationConfig,
    closed_chain_gap,
)
from dualarm_drake.systems.clik import ClikConfig
from dualarm_drake.systems.controller import ControllerConfig
from dualarm_drake.systems.controller_law import ControllerLaw
from dualarm_drake.systems.waypoints import Waypoint

LIN_FIRST = np.r_[3:6, 0:3]  # Drake [w; v] rows -> [v; w]
UR_SEED = [0.0, -1.2174, 2.1105, 2.2485, -1.5708, 0.0]  # elbow up, wrist 2 at -pi/2 (the ur3e scenes' posture)
KP_UR, KD_UR = [250.0, 250.0, 120.0, 35.0, 25.0, 2.0], [20.0, 20.0, 10.0, 2.5, 2.0, 0.15]  # the ur3e scenarios'

# The scenes: (scene file or fixture kind, seeds, kp, kd, object config keywords).
_FIXTURE_OBJECT = dict(
    mass=2.0, size=[0.24, 0.2, 0.2], p_OoOcm_O=[0.03, -0.02, 0.01],
    X_OG1=Transform(translation=[-0.12, 0.02, 0.01], rotation=Rotation.Rpy(deg=[10.0, 0.0, 5.0])),
    X_OG2=Transform(translation=[0.12, -0.03, 0.02], rotation=Rotation.Rpy(deg=[0.0, -10.0, 15.0])),
)
_UR_OBJECT = dict(
    mass=1.5, size=[0.16, 0.12, 0.12], p_OoOcm_O=[0.02, -0.015, 0.01],
    X_OG1=Transform(translation=[-0.08, 0.01, 0.005], rotation=Rotation.Rpy(deg=[5.0, 0.0, 4.0])),
    X_OG2=Transform(translation=[0.08, -0.01, 0.01], rotation=Rotation.Rpy(deg=[0.0, -4.0, 6.0])),
)
SCENES = {
    "fixture-6+7": ("6+7", seeds("6+7"), *gains("6+7"), _FIXTURE_OBJECT),
    "fixture-6+6": ("6+6", seeds("6+6"), *gains("6+6"), _FIXTURE_OBJECT),
    "ur3e-6+6": ("package://dualarm_drake/dual_ur3e.dmd.yaml", [UR_SEED, UR_SEED], KP_UR * 2, KD_UR * 2,
                 _UR_OBJECT),
    "iiwa-ur3e-7+6": ("package://dualarm_drake/iiwa_ur3e.dmd.yaml", [SEED_IIWA, UR_SEED], KP_IIWA + KP_UR,
                      KD_IIWA + KD_UR, _UR_OBJECT),
}
NQ = {"fixture-6+7": (7, 6), "fixture-6+6": (6, 6), "ur3e-6+6": (6, 6), "iiwa-ur3e-7+6": (7, 6)}


def station_config(key, tmp_path_factory) -> StationConfig:
    scene, q_seeds, _, _, obj = SCENES[key]
    if not scene.startswith("package://"):
        scene = write_scene(tmp_path_factory.mktemp(key), scene)
    return StationConfig(scene_file=scene, q_seeds=q_seeds, object=ObjectConfig(**obj))


@pytest.fixture(scope="module", params=list(SCENES))
def scene(request, tmp_path_factory):
    key = request.param
    config = station_config(key, tmp_path_factory)
    with warnings.catch_warnings():
        warnings.simplefilter("error", IkBranchWarning)  # the seeds hold the object on their own branch
        parts = MakeDualArmStation(config)
    return key, config, parts


def test_arms_joints_and_sizes_come_from_the_scene(scene):
    key, config, parts = scene
    n1, n2 = NQ[key]
    n = n1 + n2
    assert parts.nq_arms == (n1, n2) and parts.nq == n
    assert len(parts.arm_names) == 2 and len(parts.joint_names) == n
    plant = parts.plant
    assert plant.num_positions() == n and plant.num_velocities() == n and plant.num_actuators() == n
    assert parts.get_state_output_port().size() == 2 * n
    assert parts.get_actuation_input_port().size() == n
    # Each arm's joints, in q's order, are the revolute joints of its model instance, and the limits are theirs.
    model = parts.control_model
    for arm, sl in zip(parts.arm_names, parts.arm_slices):
        instance = plant.GetModelInstanceByName(arm)
        joints = [plant.get_joint(j) for j in plant.GetJointIndices(instance) if plant.get_joint(j).num_positions()]
        assert [j.position_start() for j in joints] == list(range(sl.start, sl.stop))
        np.testing.assert_array_equal(model.q_lower[sl], [j.position_lower_limits()[0] for j in joints])
        np.testing.assert_array_equal(model.q_upper[sl], [j.position_upper_limits()[0] for j in joints])
    context = model.CreateDefaultContext()
    model.plant.SetPositions(context, parts.q0)
    kin = model.calc(context)
    assert kin.J_WG1.shape == (6, n1) and kin.J_WG2.shape == (6, n2) and kin.J.shape == (12, n)


def test_the_solve_closes_the_chain_at_the_grasp_poses(scene):
    key, config, parts = scene
    plant = parts.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, parts.q0)
    X_WO = config.object.X_WO.GetDeterministicValue()
    for G, X_OG in zip(parts.arms.grasp_frames, (config.object.X_OG1, config.object.X_OG2)):
        X_err = (X_WO @ X_OG.GetDeterministicValue()).inverse() @ plant.CalcRelativeTransform(
            context, plant.world_frame(), G)
        assert np.linalg.norm(X_err.translation()) < 1e-9
        assert X_err.rotation().ToAngleAxis().angle() < 1e-9
    assert closed_chain_gap(parts, context) < 1e-9
    assert np.all(parts.q0 >= plant.GetPositionLowerLimits()) and np.all(parts.q0 <= plant.GetPositionUpperLimits())


def _independent_wrench_split(parts, context):
    """p1, p2 (grasp points) and p_o (centre of mass) in world, read from the plant's frames."""
    plant = parts.plant
    W = plant.world_frame()
    p1 = plant.CalcRelativeTransform(context, W, parts.arms.grasp_frames[0]).translation()
    p2 = plant.CalcRelativeTransform(context, W, parts.arms.grasp_frames[1]).translation()
    p_o = plant.EvalBodyPoseInWorld(context, parts.object_body) @ np.asarray(parts.config.object.p_OoOcm_O)
    return p1, p2, p_o


@pytest.mark.parametrize("mode", ["pd", "filtered"])
def test_static_hold_shares_the_load_as_W_pinv_g_o(scene, mode):
    key, config, parts = scene
    _, _, kp, kd, _ = SCENES[key]
    controller = ControllerConfig(mode=mode, kp=kp, kd=kd)
    result = run_static_hold(config, duration=1.0, controller=controller)
    context = parts.plant.CreateDefaultContext()
    parts.plant.SetPositions(context, parts.q0)
    p1, p2, p_o = _independent_wrench_split(parts, context)
    _, Wp, _, Vd = grasp_matrices(p1, p2, p_o)
    m = config.object.mass
    g_o = np.r_[0.0, 0.0, 9.81 * m, 0.0, 0.0, 0.0]  # what the hands must apply: the weight, up
    h = result.h[len(result.h) // 2:]
    np.testing.assert_allclose(h, np.tile(Wp @ g_o, (len(h), 1)), atol=0.01 * 9.81 * m)
    h_int = h @ Vd.T
    assert np.abs(h_int[:, :3]).max() < 0.01 * 9.81 * m  # h_int ~ 0 (3.43)
    assert np.abs(h_int[:, 3:]).max() < 0.002 * 9.81 * m
    assert result.closed_chain_gap < 1e-5
    n = parts.nq
    assert np.abs(result.x[:, :n] - parts.q0).max() < 1e-3
    assert np.abs(result.x[:, n:]).max() < 1e-3


def test_controller_law_against_explicit_matrices(scene):
    """(3.40) with the null-space term only on arms with more than 6 joints, and
    (3.38), against explicit matrices: per arm (J_i^T)# = (J_i M_i^-1 J_i^T)^-1
    J_i M_i^-1, for a square J_i simply J_i^-T."""
    key, config, parts = scene
    model = parts.control_model
    n1, n2 = model.nq_arms
    n = n1 + n2
    rng = np.random.default_rng(10)
    q = parts.q0 + 0.03 * rng.standard_normal(n)
    q_d, v, qdot_d = q + 0.03 * rng.standard_normal(n), 0.2 * rng.standard_normal(n), 0.2 * rng.standard_normal(n)
    plant, W = model.plant, model.plant.world_frame()
    c = model.CreateDefaultContext()
    plant.SetPositions(c, q)
    kV = JacobianWrtVariable.kV
    Jd1 = plant.CalcJacobianSpatialVelocity(c, kV, model.G1, np.zeros(3), W, W)
    Jd2 = plant.CalcJacobianSpatialVelocity(c, kV, model.G2, np.zeros(3), W, W)
    X1, X2 = model.G1.CalcPoseInWorld(c).GetAsMatrix34(), model.G2.CalcPoseInWorld(c).GetAsMatrix34()
    M, tau_g = plant.CalcMassMatrix(c), plant.CalcGravityGeneralizedForces(c)
    kp, kd = rng.uniform(50.0, 500.0, n), rng.uniform(5.0, 50.0, n)
    p_G1Ocm_G1 = np.array([0.1, 0.02, -0.01])
    g_o_hat = np.array([0.0, 0.0, 20.0, 0.0, 0.0, 0.0])
    J1, J2 = Jd1[LIN_FIRST, :n1], Jd2[LIN_FIRST, n1:]
    J = np.zeros((12, n))
    J[:6, :n1], J[6:, n1:] = J1, J2
    Wm, Wp, _, _ = grasp_matrices(X1[:, 3], X2[:, 3], X1[:, 3] + X1[:, :3] @ p_G1Ocm_G1)
    kp_q, damping = kp * (q_d - q), kd * (qdot_d - v)
    gravity = -tau_g + J.T @ Wp @ g_o_hat
    for mode, projector in (("filtered", "dynamic"), ("filtered", "euclidean"), ("filtered", "none"), ("pd", "none")):
        law = ControllerLaw(kp=kp, kd=kd, p_G1Ocm_G1=p_G1Ocm_G1, g_o_hat=g_o_hat, arm_gravity_factor=1.0,
                            effort_limits=np.full(n, 1e5), filtered=mode == "filtered", projector=projector,
                            filter_damping=False, feedforward=False, period=0.001, nq_arms=(n1, n2))
        tau = law.torque(state=np.r_[q, v], q_d=q_d, qdot_d=qdot_d, Jd_WG1=Jd1, Jd_WG2=Jd2, X_WG1=X1, X_WG2=X2,
                         tau_g=tau_g, M=M)[0]
        if mode == "pd":
            expected = kp_q + damping + gravity  # (3.38)
        else:
            y = []
            for Ji, sl, ni in ((J1, slice(0, n1), n1), (J2, slice(n1, n), n2)):
                if ni == 6:
                    y.append(np.linalg.solve(Ji.T, kp_q[sl]))  # square: (J_i^T)# = J_i^-T, whatever the weight
                else:
                    y.append(jt_pinv(Ji, M[sl, sl] if projector == "dynamic" else None) @ kp_q[sl])
            y = np.concatenate(y)
            expected = J.T @ Wp @ Wm @ y + damping + gravity  # (3.40)
            if projector != "none":
                null = kp_q - J.T @ y  # N tau_j: zero on a 6-joint arm (its null space is empty)
                for sl, ni in ((slice(0, n1), n1), (slice(n1, n), n2)):
                    if ni > 6:
                        expected[sl] += null[sl]
        scale = np.abs(expected).max()
        np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-9 * scale, err_msg=f"{mode}/{projector}")


def test_clik_step_with_the_scenes_J(scene):
    """J = [J_a; J_r] is 12 x n; with no damping and no null-space velocity (3.20)
    is qdot = J^T (J J^T)^-1 (v_d + K e), on two 6-joint arms J^-1 (v_d + K e)."""
    key, config, parts = scene
    from pydrake.systems.framework import DiagramBuilder

    from dualarm_drake.diagram.loop import initial_task_state
    from dualarm_drake.systems.clik import ClikIntegrator
    from dualarm_drake.systems.reference import TaskSpaceReference

    builder = DiagramBuilder()
    ref = builder.AddSystem(TaskSpaceReference(initial_task_state(parts), [
        Waypoint(duration=1.0, p_Wa=[0.01, 0.02, 0.86], rpy_Wa_deg=[0.0, 0.0, 5.0])]))
    clik = builder.AddSystem(ClikIntegrator(parts.control_model, ClikConfig(null_space_criterion="none"), parts.q0,
                                             parts.plant.time_step()))
    builder.Connect(ref.get_reference_output_port(), clik.get_reference_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    context.SetTime(0.4)
    cc = clik.GetMyContextFromRoot(context)
    J, sigma, lambda2 = clik.EvalTaskJacobian(cc)
    assert J.shape == (12, parts.nq) and lambda2 == 0.0 and sigma > 0.05
    # J = [J_a; J_r] from the grasp Jacobians (3.17), (3.19), built here.
    model = parts.control_model
    c = model.CreateDefaultContext()
    model.plant.SetPositions(c, parts.q0)
    kin = model.calc(c, with_dynamics=False)
    J_expected = np.block([[kin.J_WG1 / 2, kin.J_WG2 / 2], [-kin.J_WG1, kin.J_WG2]])
    np.testing.assert_allclose(J, J_expected, rtol=0, atol=1e-12)
    step = clik.EvalStep(cc)
    K = ClikConfig().gains()
    x = step.v_d + K * step.e
    np.testing.assert_allclose(step.qdot, J_expected.T @ np.linalg.solve(J_expected @ J_expected.T, x), rtol=1e-9,
                               atol=1e-12)
    if parts.nq == 12:  # the square case: the inverse of J
        np.testing.assert_allclose(step.qdot, np.linalg.solve(J_expected, x), rtol=1e-9, atol=1e-12)
    assert np.abs(x).max() > 1e-3  # the reference has moved on by t = 0.4 s


# ---------------------------------------------------------------------------
# closed loop: the transport of today's scene on the mixed pairs


def _transport(key, tmp_path_factory):
    config = station_config(key, tmp_path_factory)
    _, _, kp, kd, _ = SCENES[key]
    X_WO = config.object.X_WO.GetDeterministicValue().translation()
    scenario = Scenario(
        name=f"transport-{key}", duration=2.5, log_period=0.01, station=config,
        clik=ClikConfig(null_space_criterion="joint_limits"),
        controller=ControllerConfig(mode="filtered", kp=kp, kd=kd, inertia_feedforward=True),
        waypoints=[Waypoint(duration=1.5, p_Wa=list(X_WO + [0.0, 0.04, 0.03]), rpy_Wa_deg=[0.0, 0.0, 8.0])],
        replay=False,
    )
    loop = build_closed_loop(scenario)
    return loop, run_closed_loop(loop)


@pytest.fixture(scope="module", params=["fixture-6+7", "iiwa-ur3e-7+6", "ur3e-6+6"])
def transport(request, tmp_path_factory):
    return request.param, *_transport(request.param, tmp_path_factory)


def test_transport_follows_the_absolute_trajectory_with_the_grasp_held(transport):
    key, loop, result = transport
    logs, m = result.logs, result.metrics
    plant = loop.station.plant
    context = plant.CreateDefaultContext()
    n = loop.station.nq
    # The absolute frame from the grasp frames read off the plant (3.1)-(3.5) for grasp
    # frames that are not aligned with the object: compare it with the reference.
    err_p, err_R = [], []
    for xk, p_ad, R_ad in zip(logs["x"], logs["p_ad"], logs["R_ad"]):
        plant.SetPositions(context, xk[:n])
        X1, X2 = (plant.CalcRelativeTransform(context, plant.world_frame(), G) for G in loop.station.arms.grasp_frames)
        p_a = 0.5 * (X1.translation() + X2.translation())
        R_r = X1.rotation().inverse() @ X2.rotation()
        aa = R_r.ToAngleAxis()
        R_a = X1.rotation() @ RotationMatrix(AngleAxis(0.5 * aa.angle(), aa.axis()))  # (3.2)
        err_p.append(np.linalg.norm(p_a - p_ad))
        err_R.append((RotationMatrix(R_ad.reshape(3, 3)).inverse() @ R_a).ToAngleAxis().angle())
    assert max(err_p) < 1e-3, max(err_p)
    assert max(err_R) < np.radians(0.1), np.degrees(max(err_R))
    assert m["relative_position_error_max_m"] < 2e-5
    assert m["relative_orientation_error_max_rad"] < 2e-5
    assert m["closed_chain_gap_max_m"] < 1e-5
    assert m["saturated_samples"] == 0


def test_transport_builds_little_internal_force_and_carries_the_weight(transport):
    key, loop, result = transport
    logs = result.logs
    weight = 9.81 * loop.station.config.object.mass
    h_int = logs["h_int"][logs["t"] >= logs["measured_from"][0]]
    f_int = np.linalg.norm(h_int[:, :3], axis=1)
    # the first sample is the first step's reading, the start's transient from rest (1.86 N, 0.13 of
    # the weight, in the iiwa + UR3e scene): bounded apart; the carry from the next sample on
    assert f_int[0] < 0.2 * weight and f_int[1:].max() < 0.1 * weight
    assert np.linalg.norm(h_int[:, 3:], axis=1).max() < 0.05 * weight
    assert np.linalg.norm(h_int[-1]) < 0.01 * weight  # at rest at the end (3.43)
    np.testing.assert_allclose(logs["h_ext"][-1], loop.station.g_o(), atol=0.01 * weight)


# ---------------------------------------------------------------------------
# regulation: rest states with an arm-gravity error (3.59)


@pytest.mark.parametrize("key, projector", [("fixture-6+7", "dynamic"), ("fixture-6+6", "none")])
def test_regulation_comes_to_the_predicted_rest_state(key, projector, tmp_path_factory):
    """g^ = 0.95 g from a displaced start: the loop comes to rest and the rest
    conditions of docs/method.md section 5 hold there.  On two 6-joint arms the
    pure (3.40) ("none") has an isolated rest state (the chapter's square case:
    no self-motion to slide along, unlike the iiwa's row 11b)."""
    from dualarm_drake.analysis.regulation import RegulationLoop

    config = station_config(key, tmp_path_factory)
    _, _, kp, kd, _ = SCENES[key]
    cfg = ControllerConfig(mode="filtered", kp=kp, kd=kd, null_space_projector=projector, arm_gravity_factor=0.95)
    loop = RegulationLoop(cfg, station_config=config, log_period=0.01)
    n = loop.nq
    loop.set_state(loop.parts.q0 + 0.01 * np.sin(np.arange(n)))
    loop.advance_to(4.0)
    report = loop.rest_conditions()
    assert report.speed < 1e-5, report.table()
    for c in report.conditions:
        assert c.max_abs <= 1e-3 * max(c.scale, 1.0), report.table()
    # The arm-gravity error shows up as a steady internal force V# (J^T)# (g^ - g) (3.59), not zero.
    assert np.abs(report.get("h_int = V# h").predicted).max() > 0.05
