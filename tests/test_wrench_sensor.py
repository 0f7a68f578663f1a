"""The hand wrench sensor (station/wrench_sensor.py): its formula against
identities, and its reading against Drake's own reaction forces and the
object's Newton-Euler equations, computed here independently.

Tolerances (first principles):
- formula identities: numpy against the compiled law on O(1) data, rounding
  of a 6x6 solve: 1e-12.
- continuous plant (forward dynamics by the articulated-body algorithm, no
  solver): the weld joint's reaction and the sensor's joint-space reading are
  two exact identities of the same dynamics; they differ by rounding, about
  eps |tau| / sigma_min(J)^2 with |tau| ~ 1e2 N m and sigma_min ~ 0.3 m,
  i.e. ~1e-13 N; tolerance 1e-9 of the wrench scale.
- discrete SAP plant: the step's accelerations and constraint impulses
  satisfy the momentum balance to SAP's stopping tolerance (relative 1e-6 of
  the momentum); both readings are exact identities of that balance, so they
  agree to 1e-6 of the wrench scale (an O(dt) error, e.g. evaluating at the
  post-step state, is 6e-4 of it here).
"""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, WeldJoint
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.resources import model_path
from dualarm_drake.station.scene import add_arms, check_joint_order
from dualarm_drake.station.station import (
    MakeDualArmStation,
    ObjectConfig,
    StationConfig,
    object_grasp_frames,
    object_spatial_inertia,
)
from dualarm_drake.station.wrench_sensor import GraspWrenchSensor, hand_wrench, hand_wrenches, pre_step_state

ROTATED_SCENE = "package://dualarm_drake/dual_iiwa_rotated.dmd.yaml"
OFF_CENTRE = [0.06, 0.05, -0.04]
SEED = 20260


def S(x):
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


# ----------------------------------------------------------------------------
# the formula


@pytest.mark.parametrize("seed", range(3))
def test_hand_wrench_inverts_the_jacobian_transpose(seed):
    """J^T h = r for r built from h (linear-first wrench, Drake-ordered J rows
    [w; v]), plus a null-space part of J that no wrench produces."""
    rng = np.random.default_rng(SEED + seed)
    J_drake = rng.standard_normal((6, 7))
    J_v, J_w = J_drake[3:], J_drake[:3]
    h = 10 * rng.standard_normal(6)  # [f; mu]
    r = J_v.T @ h[:3] + J_w.T @ h[3:]
    n = np.linalg.svd(np.vstack([J_v, J_w]))[2][-1]  # J n = 0
    for fn in (hand_wrench, hand_wrench.py_func):
        np.testing.assert_allclose(fn(J_drake, r + 3.0 * n), h, rtol=0, atol=1e-12)


def test_hand_wrenches_takes_each_arms_columns():
    rng = np.random.default_rng(SEED + 10)
    J1, J2 = rng.standard_normal((6, 14)), rng.standard_normal((6, 14))
    h = rng.standard_normal(12)
    r = np.r_[J1[3:, :7].T @ h[:3] + J1[:3, :7].T @ h[3:6], J2[3:, 7:].T @ h[6:9] + J2[:3, 7:].T @ h[9:]]
    np.testing.assert_allclose(hand_wrenches(J1, J2, r, 7), h, rtol=0, atol=1e-12)


def test_pre_step_state_undoes_the_discrete_step():
    """x_{n+1} = [q_n + dt v_{n+1}; v_{n+1}] with v_{n+1} = v_n + dt vdot."""
    rng = np.random.default_rng(SEED + 20)
    q, v, vdot, dt = rng.standard_normal(14), rng.standard_normal(14), 5 * rng.standard_normal(14), 1e-3
    v_next = v + dt * vdot
    x_next = np.r_[q + dt * v_next, v_next]
    for fn in (pre_step_state, pre_step_state.py_func):
        np.testing.assert_allclose(fn(x_next, vdot, dt, np.empty(28)), np.r_[q, v], rtol=0, atol=1e-15)


# ----------------------------------------------------------------------------
# the reading against Drake's reactions


def _damped_scene(tmp_path, damping):
    """The default scene with every arm joint damped (N m s/rad)."""
    sdf = model_path("iiwa14.sdf").read_text().replace(
        "<damping>0.0</damping>", f"<damping>{damping}</damping>"
    )
    assert f"<damping>{damping}</damping>" in sdf
    (tmp_path / "iiwa14_damped.sdf").write_text(sdf)
    scene = model_path("dual_iiwa.dmd.yaml").read_text().replace(
        "package://dualarm_drake/iiwa14.sdf", (tmp_path / "iiwa14_damped.sdf").as_uri()
    )
    (tmp_path / "scene.dmd.yaml").write_text(scene)
    return str(tmp_path / "scene.dmd.yaml")


def _continuous_hand_one_holds(scene_file):
    """A continuous plant: the two arms, the object welded to hand 1 only (hand
    2 free), and the sensor on it."""
    obj = ObjectConfig(mass=4.0, p_OoOcm_O=OFF_CENTRE)
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(0.0))
    arms = add_arms(plant, scene_file)
    body = plant.AddRigidBody("object", plant.AddModelInstance("object"), object_spatial_inertia(obj))
    X_OG1, _ = object_grasp_frames(obj)
    O_G1 = plant.AddFrame(FixedOffsetFrame("grasp_1", body.body_frame(), X_OG1))
    weld = plant.AddJoint(WeldJoint("grasp_1_weld", arms.grasp_frames[0], O_G1, RigidTransform()))
    plant.Finalize()
    check_joint_order(plant, arms)
    sensor = builder.AddSystem(GraspWrenchSensor(plant, ControlModel(scene_file)))
    builder.Connect(plant.get_state_output_port(), sensor.get_state_input_port())
    builder.Connect(plant.get_generalized_acceleration_output_port(), sensor.get_generalized_acceleration_input_port())
    builder.Connect(plant.get_net_actuation_output_port(), sensor.get_net_actuation_input_port())
    return builder.Build(), plant, sensor, arms, weld


def _weld_reaction_in_world(plant, plant_context, weld, G1):
    """h1 from the weld joint: the force hand 1 (parent) applies to the object
    (child) at p_1, in Jc = object's grasp-1 frame, aligned with G1."""
    F = plant.get_reaction_forces_output_port().Eval(plant_context)[weld.index()]
    R_WG1 = plant.CalcRelativeTransform(plant_context, plant.world_frame(), G1).rotation().matrix()
    return np.r_[R_WG1 @ F.translational(), R_WG1 @ F.rotational()]


@pytest.mark.parametrize("damping", [0.0, 0.8])
def test_continuous_plant_reading_is_the_weld_reaction(tmp_path, damping):
    scene = _damped_scene(tmp_path, damping) if damping else "package://dualarm_drake/dual_iiwa.dmd.yaml"
    diagram, plant, sensor, arms, weld = _continuous_hand_one_holds(scene)
    rng = np.random.default_rng(SEED + 30)
    context = diagram.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(context)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    worst = 0.0
    for _ in range(3):
        plant.SetPositions(pc, rng.uniform(0.6 * lo, 0.6 * hi))
        plant.SetVelocities(pc, rng.uniform(-1.0, 1.0, 14))
        plant.get_actuation_input_port().FixValue(pc, rng.uniform(-30.0, 30.0, 14))
        h = sensor.get_h_output_port().Eval(sensor.GetMyContextFromRoot(context))
        h1 = _weld_reaction_in_world(plant, pc, weld, arms.grasp_frames[0])
        scale = np.abs(h1).max()
        assert scale > 10.0  # the object really loads the hand
        worst = max(worst, np.abs(h[:6] - h1).max() / scale, np.abs(h[6:]).max() / scale)  # hand 2 holds nothing
    assert worst < 1e-9, worst


def _driven_station(config, tau_offset):
    """The station driven by its gravity torques at q0 plus a constant offset."""
    parts = MakeDualArmStation(config)
    builder = DiagramBuilder()
    station = builder.AddSystem(parts.diagram)
    model = parts.control_model
    c0 = model.CreateDefaultContext()
    model.plant.SetPositions(c0, parts.q0)
    u = builder.AddSystem(ConstantVectorSource(model.calc(c0).g + tau_offset))
    builder.Connect(u.get_output_port(), parts.get_actuation_input_port())
    return parts, station, builder.Build()


def _object_newton_euler(plant, pc, body, p_W):
    """[f; mu] (12 -> 6): the total wrench on the object about p_W needed for
    its motion (momentum rate minus gravity), from its pose, velocity and
    acceleration (the plant's body ports) and its inertia."""
    b = int(body.index())
    X = plant.get_body_poses_output_port().Eval(pc)[b]
    V = plant.get_body_spatial_velocities_output_port().Eval(pc)[b]
    A = plant.get_body_spatial_accelerations_output_port().Eval(pc)[b]
    M = body.default_spatial_inertia()
    R = X.rotation().matrix()
    r_cm = R @ M.get_com()  # Oo -> Ocm in W
    I_cm = R @ M.Shift(M.get_com()).CalcRotationalInertia().CopyToFullMatrix3() @ R.T
    w, alpha = V.rotational(), A.rotational()
    a_cm = A.translational() + np.cross(alpha, r_cm) + np.cross(w, np.cross(w, r_cm))
    m = M.get_mass()
    g = plant.gravity_field().gravity_vector()
    f = m * (a_cm - g)
    mu_cm = I_cm @ alpha + np.cross(w, I_cm @ w)
    p_cm = X.translation() + r_cm
    return np.r_[f, mu_cm + np.cross(p_cm - p_W, f)]


@pytest.mark.parametrize("damping", [0.0, 0.8])
def test_sampled_reading_is_the_last_steps_wrench(tmp_path, damping):
    """With sampled ports the reading at t is the wrench of the step from
    t - dt: the same run without sampled ports (same trajectory, open loop)
    gives it at t - dt as the weld joint's reaction (hand 1) and, for hand 2
    (the weld constraint), as the object's Newton-Euler balance minus hand 1."""
    readings = {}
    for sampled, t in ((True, 0.2), (False, 0.2 - 1e-3)):
        config = StationConfig(object=ObjectConfig(mass=4.0, p_OoOcm_O=OFF_CENTRE), scene_file=ROTATED_SCENE)
        if damping:
            config.scene_file = _damped_scene(tmp_path, damping)
        config.plant_config.use_sampled_output_ports = sampled
        parts, station, diagram = _driven_station(config, np.r_[np.full(7, 2.0), np.full(7, -1.5)])
        simulator = Simulator(diagram)
        simulator.AdvanceTo(t)
        context = simulator.get_context()
        pc = parts.plant.GetMyContextFromRoot(context)
        h = station.GetOutputPort("h").Eval(station.GetMyContextFromRoot(context))
        if sampled:
            readings["sensor"] = h
            readings["speed"] = np.abs(parts.plant.GetVelocities(pc)).max()
            continue
        G1, G2 = parts.arms.grasp_frames
        W = parts.plant.world_frame()
        h1 = _weld_reaction_in_world(parts.plant, pc, parts.weld_joint, G1)
        p1 = parts.plant.CalcRelativeTransform(pc, W, G1).translation()
        p2 = parts.plant.CalcRelativeTransform(pc, W, G2).translation()
        total_p2 = _object_newton_euler(parts.plant, pc, parts.object_body, p2)  # h1 + h2 about p2
        h1_p2 = np.r_[h1[:3], h1[3:] + np.cross(p1 - p2, h1[:3])]
        readings["drake"] = np.r_[h1, total_p2 - h1_p2]
    assert readings["speed"] > 0.05  # the arms really move: inertial terms matter
    scale = np.abs(readings["drake"]).max()
    np.testing.assert_allclose(readings["sensor"], readings["drake"], rtol=0, atol=1e-6 * scale)


def test_reads_zero_before_the_first_step():
    """Sampled ports hold no sample before the plant's first step (its
    accelerations and net actuation read zero): h reads zero, like the plant's
    reaction port; after the first step the hands carry the object."""
    parts, station, diagram = _driven_station(StationConfig(), np.zeros(14))
    simulator = Simulator(diagram)
    simulator.Initialize()
    h_port = station.GetOutputPort("h")
    context = simulator.get_context()
    np.testing.assert_array_equal(h_port.Eval(station.GetMyContextFromRoot(context)), np.zeros(12))
    simulator.AdvanceTo(parts.plant.time_step())
    h = h_port.Eval(station.GetMyContextFromRoot(context))
    assert np.abs(h[2] + h[8]) > 0.5 * parts.g_o()[2]  # the vertical forces carry the weight


def test_contexts_share_no_scratch_across_threads():
    """Two contexts of one sensor, at two different states, read each its own
    h while two threads evaluate them in turn with the interpreter switching
    threads as often as it can: with a plant context shared by the contexts
    (a mutable member), a switch between setting the state and the inverse
    dynamics mixes the two states.  A cloned context reads the same h."""
    import sys
    import threading

    parts, station, diagram = _driven_station(
        StationConfig(object=ObjectConfig(mass=4.0, p_OoOcm_O=OFF_CENTRE), scene_file=ROTATED_SCENE),
        np.r_[np.full(7, 2.0), np.full(7, -1.5)])
    sensor = parts.diagram.GetSubsystemByName("grasp_wrench_sensor")
    simulator = Simulator(diagram)
    inputs = []
    for t in (0.05, 0.2):
        simulator.AdvanceTo(t)
        sc = sensor.GetMyContextFromRoot(simulator.get_context())
        inputs.append([port.Eval(sc).copy() for port in (sensor.get_state_input_port(),
                       sensor.get_generalized_acceleration_input_port(), sensor.get_net_actuation_input_port())])
    contexts, expected = [], []
    for values in inputs:
        context = sensor.CreateDefaultContext()
        for port, value in zip((sensor.get_state_input_port(), sensor.get_generalized_acceleration_input_port(),
                                sensor.get_net_actuation_input_port()), values):
            port.FixValue(context, value)
        contexts.append(context)
        expected.append(sensor.get_h_output_port().Eval(context).copy())
    assert np.abs(expected[0] - expected[1]).max() > 1.0  # the two states load the hands differently
    clone = contexts[1].Clone()
    np.testing.assert_array_equal(sensor.get_h_output_port().Eval(clone), expected[1])

    errors = [0.0, 0.0]

    def read(i):
        port, state = sensor.get_state_input_port(), inputs[i][0]
        for _ in range(400):
            port.FixValue(contexts[i], state)  # invalidates h: the next Eval computes it again
            errors[i] = max(errors[i], np.abs(sensor.get_h_output_port().Eval(contexts[i]) - expected[i]).max())

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=read, args=(i,)) for i in (0, 1)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        sys.setswitchinterval(interval)
    assert errors == [0.0, 0.0]


# ----------------------------------------------------------------------------
# construction checks


def test_arms_model_must_be_the_plants_arms():
    parts = MakeDualArmStation()
    with pytest.raises(ValueError, match="arms_model"):
        GraspWrenchSensor(parts.plant, ControlModel(ROTATED_SCENE))


def test_ports_are_named_and_sized():
    parts = MakeDualArmStation()
    sensor = parts.diagram.GetSubsystemByName("grasp_wrench_sensor")
    assert sensor.get_state_input_port().size() == 28
    assert sensor.get_generalized_acceleration_input_port().size() == 14
    assert sensor.get_net_actuation_input_port().size() == 14
    assert sensor.get_h_output_port().size() == 12
    assert parts.get_h_output_port().size() == 12


def _sensor_and_sampled_weld(time_step, t=0.2):
    """(h at t - dt, h at t, hand 1's sampled weld reaction at t) of the driven station."""
    config = StationConfig(object=ObjectConfig(mass=4.0, p_OoOcm_O=OFF_CENTRE), scene_file=ROTATED_SCENE)
    config.plant_config.time_step = time_step
    parts, station, diagram = _driven_station(config, np.r_[np.full(7, 2.0), np.full(7, -1.5)])
    simulator = Simulator(diagram)
    h = []
    for t_k in (t - time_step, t):
        simulator.AdvanceTo(t_k)
        context = simulator.get_context()
        h.append(station.GetOutputPort("h").Eval(station.GetMyContextFromRoot(context)).copy())
    pc = parts.plant.GetMyContextFromRoot(simulator.get_context())
    return h[0], h[1], _weld_reaction_in_world(parts.plant, pc, parts.weld_joint, parts.arms.grasp_frames[0])


def test_drakes_sampled_weld_reaction_lags_by_less_than_a_step():
    """Drake's sampled reaction port evaluates the last step's forces with the
    kinematics of the state after it, so it differs from the step's wrench (the
    sensor, checked exactly above) by part of the wrench's change over one
    step: |h1 - F_weld| <= dt |dh1/dt|, and first order in dt (the wrist-vs-weld
    comparison of test_station, with its bound derived)."""
    gaps = []
    for dt in (1e-3, 5e-4):
        h_prev, h, h1_weld = _sensor_and_sampled_weld(dt)
        gap = np.abs(h[:6] - h1_weld).max()
        change = np.abs(h[:6] - h_prev[:6]).max()  # dt |dh1/dt|
        assert 0.0 < gap <= change
        gaps.append(gap)
    assert 1.7 < gaps[0] / gaps[1] < 2.3


def _v_cm(plant, pc, body):
    """The velocity of the object's centre of mass in world."""
    V = body.EvalSpatialVelocityInWorld(pc)
    r_cm = body.EvalPoseInWorld(pc).rotation().matrix() @ body.default_spatial_inertia().get_com()
    return V.translational() + np.cross(V.rotational(), r_cm)


def test_first_step_reading_of_the_mixed_pair_is_the_wrench_the_plant_applied():
    """transport_mixed (iiwa 14 and UR3e) in its closed loop: the first step's reading (the
    logs' h at t = 0, whose internal force is the largest of the run's start) is what the
    plant applied in that step: hand 1's is the weld joint's sampled reaction, the hands'
    total force the object's momentum change over the step minus its weight.  Its unequal
    sharing is the weld constraint on hand 2 settling: the chain starts closed, the
    compliant constraint stretches to its loaded length over the first steps, and hand 1
    carries more meanwhile."""
    from dualarm_drake.app.scenario import load_scenario
    from dualarm_drake.app.simulation import build_closed_loop
    from dualarm_drake.station.station import closed_chain_gap

    scenario = load_scenario("transport_mixed")
    scenario.replay = False
    loop = build_closed_loop(scenario)
    parts, plant = loop.station, loop.station.plant
    simulator = Simulator(loop.diagram)
    simulator.Initialize()
    root = simulator.get_context()
    pc = plant.GetMyContextFromRoot(root)
    station_context = parts.diagram.GetMyContextFromRoot(root)
    body, dt, W = parts.object_body, plant.time_step(), plant.world_frame()
    R_WG1 = plant.CalcRelativeTransform(pc, W, parts.arms.grasp_frames[0]).rotation().matrix()  # step 1's start
    v0, gap0 = _v_cm(plant, pc, body), closed_chain_gap(parts, pc)
    simulator.AdvanceTo(dt)
    h = parts.diagram.GetOutputPort("h").Eval(station_context)
    F = plant.get_reaction_forces_output_port().Eval(pc)[parts.weld_joint.index()]  # step 1's, sampled
    m, g = body.default_mass(), plant.gravity_field().gravity_vector()
    weight = m * np.linalg.norm(g)
    np.testing.assert_allclose(h[:6], np.r_[R_WG1 @ F.translational(), R_WG1 @ F.rotational()],
                               rtol=0, atol=1e-6 * weight)
    np.testing.assert_allclose(h[:3] + h[6:9], m * (_v_cm(plant, pc, body) - v0) / dt - m * g,
                               rtol=0, atol=1e-6 * weight)
    assert h[2] - h[8] > 0.1 * weight  # hand 1 carries the larger share at the first step
    simulator.AdvanceTo(15 * dt)
    h = parts.diagram.GetOutputPort("h").Eval(station_context)
    assert abs(h[2] - h[8]) < 1e-3 * weight  # shared once the constraint is loaded
    assert gap0 < 1e-9 < 1e-6 < closed_chain_gap(parts, pc)  # closed at the start, then stretched
