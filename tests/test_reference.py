"""Tests of the task-space reference generator (docs/method.md section 3, (3.24)-(3.28)).
(Over 500 lines: every check of the one system, the former sampler kernel's included.)

Every expected value is computed independently of dualarm_drake.systems.reference:
finite differences of the poses, the closed-form quintic, numpy rotation
matrices built from elementary rotations, hand-written waypoint targets, and
Drake's own trajectories (PiecewisePolynomial, PiecewiseQuaternionSlerp).
The schema-type waypoints are in test_reference_schema.py.
"""

import math

import numpy as np
import pytest
from hypothesis import given, reject, settings
from hypothesis import strategies as st
from independent_algebra import Rz, rot_axis, rpy_deg
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from dualarm_drake.math.cooperative import (
    CooperativeState,
    desired_task_velocity,
    relative_rotation_axis_angle,
)
from dualarm_drake.systems.reference import AddTaskSpaceReference, TaskSpaceReference
from dualarm_drake.systems.reference_ports import REFERENCE_PORTS, FunctionReferenceSource, reference_from_vectors
from dualarm_drake.systems.waypoints import (
    RELATIVE_ANGLE_MARGIN,
    SEGMENT_ANGLE_MARGIN,
    Waypoint,
    validate_waypoints,
)

# --------------------------------------------------------------------------
# independent numpy rotation helpers




def rotation_angle(R):
    return math.acos(max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0))))


def vee_of_skew(M, atol=1e-7):
    """vee(M) for a skew-symmetric M (asserting that it is skew)."""
    np.testing.assert_allclose(M, -M.T, atol=atol)
    return np.array([M[2, 1], M[0, 2], M[1, 0]])


def quintic(tau):
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


# --------------------------------------------------------------------------
# fixtures

# Non-symmetric, rotated grasp frames (relative rotation ~ 43 deg about a skew axis).
p_W1 = np.array([0.52, 0.21, 0.33])
R_W1 = rpy_deg(15.0, -25.0, 70.0)
p_W2 = np.array([0.61, -0.17, 0.41])
R_W2 = rpy_deg(-20.0, 10.0, 95.0)
START = 0.3


def initial_state():
    return CooperativeState.from_grasp_poses(p_W1, R_W1, p_W2, R_W2)


# Hand-written targets; None fields keep the previous value.
WAYPOINTS = [
    Waypoint(duration=1.2, p_Wa=[0.6, 0.1, 0.55], rpy_Wa_deg=[10.0, -30.0, 120.0], name="move"),
    Waypoint(duration=0.8, p_r_a=[0.05, -0.33, 0.02], rpy_r1_deg=[5.0, 20.0, -35.0], name="squeeze"),
    Waypoint(duration=1.5, p_Wa=[0.4, -0.2, 0.7], rpy_Wa_deg=[-40.0, 15.0, 60.0], name="transport"),
    Waypoint(duration=0.5, name="wait"),
    Waypoint(duration=1.0, rpy_r1_deg=[0.0, 0.0, 0.0], p_r_a=[0.0, -0.3, 0.0], name="release"),
]


def expected_targets(state):
    """(p_a, R_a, p_r_a, R_r1) reached at each waypoint, written out by hand."""
    p1, R1 = np.array([0.6, 0.1, 0.55]), rpy_deg(10.0, -30.0, 120.0)
    p_r, R_r = np.array([0.05, -0.33, 0.02]), rpy_deg(5.0, 20.0, -35.0)
    p3, R3 = np.array([0.4, -0.2, 0.7]), rpy_deg(-40.0, 15.0, 60.0)
    return [
        (p1, R1, state.p_r_a, state.R_r1),
        (p1, R1, p_r, R_r),
        (p3, R3, p_r, R_r),
        (p3, R3, p_r, R_r),
        (p3, R3, np.array([0.0, -0.3, 0.0]), np.eye(3)),
    ]


def waypoint_times():
    t = [START]
    for wp in WAYPOINTS:
        t.append(t[-1] + wp.duration)
    return t


@pytest.fixture(scope="module")
def reference():
    return TaskSpaceReference(initial_state(), WAYPOINTS, start_time=START)


def poses(ref_sys, t):
    r = ref_sys.reference_at(t)
    return r.p_ad, r.R_ad, r.p_rd_a, r.R_rd1


def assert_velocities_match_fd(ref_sys, t, h=1e-6, atol=2e-8):
    r = ref_sys.reference_at(t)
    p_a_p, R_a_p, p_r_p, R_r_p = poses(ref_sys, t + h)
    p_a_m, R_a_m, p_r_m, R_r_m = poses(ref_sys, t - h)
    pdot_ad = (p_a_p - p_a_m) / (2 * h)
    # omega_ad in world: dR_ad/dt = S(omega_ad) R_ad  (3.27)
    omega_ad = vee_of_skew((R_a_p - R_a_m) / (2 * h) @ r.R_ad.T)
    pdot_rd_a = (p_r_p - p_r_m) / (2 * h)
    # CooperativeReference: dR_rd1/dt = S(omega_rd1) R_rd1 (frame 1)  (3.28)
    omega_rd1 = vee_of_skew((R_r_p - R_r_m) / (2 * h) @ r.R_rd1.T)
    np.testing.assert_allclose(r.v_ad[:3], pdot_ad, atol=atol, err_msg=f"pdot_ad at t={t}")
    np.testing.assert_allclose(r.v_ad[3:], omega_ad, atol=atol, err_msg=f"omega_ad at t={t}")
    np.testing.assert_allclose(r.pdot_rd_a, pdot_rd_a, atol=atol, err_msg=f"pdot_rd_a at t={t}")
    np.testing.assert_allclose(r.omega_rd1, omega_rd1, atol=atol, err_msg=f"omega_rd1 at t={t}")


# --------------------------------------------------------------------------
# velocities vs finite differences


@pytest.mark.parametrize("t", np.linspace(0.0, 6.0, 61) + 0.0123)
def test_velocities_match_finite_differences(reference, t):
    assert_velocities_match_fd(reference, float(t))


def test_fixture_distinguishes_world_and_body_angular_velocity(reference):
    # Guards the test above: on the fixture, the body-frame vee(R^T dR/dt) is
    # far from the world/frame-1 vee(dR/dt R^T), so a swapped convention fails.
    t, h = START + 1.2 + 0.4, 1e-6  # inside "squeeze", R_rd1 turning
    R = poses(reference, t)[3]
    dR = (poses(reference, t + h)[3] - poses(reference, t - h)[3]) / (2 * h)
    w_left = vee_of_skew(dR @ R.T)
    w_body = vee_of_skew(R.T @ dR)
    assert np.linalg.norm(w_left - w_body) > 0.3 * np.linalg.norm(w_left) > 0.0


def _vec_or_none(lo, hi):
    return st.none() | st.lists(st.floats(lo, hi), min_size=3, max_size=3)


_waypoint = st.builds(
    Waypoint,
    duration=st.floats(0.2, 3.0),
    p_Wa=_vec_or_none(-1.0, 1.0),
    rpy_Wa_deg=_vec_or_none(-180.0, 180.0),
    p_r_a=_vec_or_none(-0.5, 0.5),
    # The fixture's relative angle is ~43 deg; small targets keep the
    # relative rotation well away from a half turn.
    rpy_r1_deg=_vec_or_none(-35.0, 35.0),
)


@settings(max_examples=60, deadline=None)
@given(waypoints=st.lists(_waypoint, min_size=1, max_size=4), u=st.floats(0.0, 1.0))
def test_velocities_match_finite_differences_random(waypoints, u):
    try:
        ref = TaskSpaceReference(initial_state(), waypoints, start_time=0.1)
    except ValueError as e:
        # Segments within a margin of a half turn are rejected by design (tested below); draw again.
        if "half turn" not in str(e):
            raise
        reject()
    t = 0.05 + u * (ref.end_time() + 0.1)
    assert_velocities_match_fd(ref, t, atol=1e-7)


# --------------------------------------------------------------------------
# endpoints, holds, waypoints


def test_starts_exactly_at_initial_state(reference):
    s = initial_state()
    for t in (-1.0, 0.0, 0.5 * START, START):
        r = reference.reference_at(t)
        np.testing.assert_array_equal(r.p_ad, s.p_a)
        np.testing.assert_array_equal(r.R_ad, s.R_a)
        np.testing.assert_array_equal(r.p_rd_a, s.p_r_a)
        np.testing.assert_array_equal(r.R_rd1, s.R_r1)
        for v in (r.v_ad, r.pdot_rd_a, r.omega_rd1):
            np.testing.assert_array_equal(v, 0.0)
    # It leaves the initial state continuously.
    r = reference.reference_at(START + 1e-7)
    np.testing.assert_allclose(r.p_ad, s.p_a, atol=1e-12)
    np.testing.assert_allclose(r.R_ad, s.R_a, atol=1e-12)


def test_reaches_each_waypoint_at_cumulative_durations(reference):
    times = waypoint_times()
    np.testing.assert_allclose(reference.waypoint_times(), times, rtol=0, atol=1e-15)
    assert reference.end_time() == pytest.approx(times[-1], abs=1e-15)
    for i, (t, (p_a, R_a, p_r_a, R_r1)) in enumerate(zip(times[1:], expected_targets(initial_state()))):
        for tt, atol in ((t, 1e-14), (t - 1e-9, 1e-8), (t + 1e-9, 1e-8)):
            r = reference.reference_at(tt)
            msg = f"waypoint {i} at t={tt}"
            np.testing.assert_allclose(r.p_ad, p_a, atol=atol, err_msg=msg)
            np.testing.assert_allclose(r.R_ad, R_a, atol=atol, err_msg=msg)
            np.testing.assert_allclose(r.p_rd_a, p_r_a, atol=atol, err_msg=msg)
            np.testing.assert_allclose(r.R_rd1, R_r1, atol=atol, err_msg=msg)


def test_holds_final_pose(reference):
    p_a, R_a, p_r_a, R_r1 = expected_targets(initial_state())[-1]
    for t in (reference.end_time(), reference.end_time() + 0.5, 100.0):
        r = reference.reference_at(t)
        np.testing.assert_allclose(r.p_ad, p_a, atol=1e-14)
        np.testing.assert_allclose(r.R_ad, R_a, atol=1e-14)
        np.testing.assert_allclose(r.p_rd_a, p_r_a, atol=1e-14)
        np.testing.assert_allclose(r.R_rd1, R_r1, atol=1e-14)
        for v in (r.v_ad, r.pdot_rd_a, r.omega_rd1):
            np.testing.assert_array_equal(v, 0.0)


def test_zero_velocity_and_acceleration_at_segment_boundaries(reference):
    h = 1e-3
    for t in waypoint_times():
        r = reference.reference_at(t)
        for v in (r.v_ad, r.pdot_rd_a, r.omega_rd1):
            np.testing.assert_allclose(v, 0.0, atol=1e-15)
        # Zero acceleration too: |v(t +- h)| = O(h^2) (30 |delta| h^2 / T^3 for
        # the quintic), far below the O(h) a nonzero acceleration would give.
        for tt in (t - h, t + h):
            r = reference.reference_at(tt)
            for v in (r.v_ad, r.pdot_rd_a, r.omega_rd1):
                assert np.linalg.norm(v) < 2e3 * h**2, (t, tt, v)


def test_none_fields_keep_previous_values(reference):
    times = waypoint_times()
    # "move" and "transport" set only absolute fields: the grasp stays exactly constant.
    for seg in (0, 2):
        prev = reference.reference_at(times[seg])
        for tt in np.linspace(times[seg], times[seg + 1], 23):
            r = reference.reference_at(float(tt))
            np.testing.assert_array_equal(r.p_rd_a, prev.p_rd_a)
            np.testing.assert_array_equal(r.R_rd1, prev.R_rd1)
            np.testing.assert_array_equal(r.pdot_rd_a, 0.0)
            np.testing.assert_array_equal(r.omega_rd1, 0.0)
    # "squeeze" sets only relative fields: the absolute pose stays exactly constant.
    prev = reference.reference_at(times[1])
    for tt in np.linspace(times[1], times[2], 23):
        r = reference.reference_at(float(tt))
        np.testing.assert_array_equal(r.p_ad, prev.p_ad)
        np.testing.assert_array_equal(r.R_ad, prev.R_ad)
        np.testing.assert_array_equal(r.v_ad, 0.0)
    # "wait" sets nothing: everything holds.
    prev = reference.reference_at(times[3])
    for tt in np.linspace(times[3], times[4], 11):
        r = reference.reference_at(float(tt))
        for a, b in zip(poses(reference, float(tt)), (prev.p_ad, prev.R_ad, prev.p_rd_a, prev.R_rd1)):
            np.testing.assert_array_equal(a, b)
        for v in (r.v_ad, r.pdot_rd_a, r.omega_rd1):
            np.testing.assert_array_equal(v, 0.0)


def test_transport_moves_and_turns_about_world_z():
    s = initial_state()
    p_goal = s.p_a + np.array([0.3, 0.0, 0.0])
    R_goal = Rz(math.radians(30.0)) @ s.R_a
    # Drake RollPitchYaw of R_goal (pitch within (-90, 90) deg here), in degrees.
    rpy = [
        math.degrees(math.atan2(R_goal[2, 1], R_goal[2, 2])),
        math.degrees(-math.asin(R_goal[2, 0])),
        math.degrees(math.atan2(R_goal[1, 0], R_goal[0, 0])),
    ]
    np.testing.assert_allclose(rpy_deg(*rpy), R_goal, atol=1e-14)
    T = 2.0
    ref = TaskSpaceReference(s, [Waypoint(duration=T, p_Wa=list(p_goal), rpy_Wa_deg=rpy, name="transport")])
    r = ref.reference_at(T)
    np.testing.assert_allclose(r.p_ad, p_goal, atol=1e-14)
    np.testing.assert_allclose(r.R_ad, R_goal, atol=1e-14)
    for tau in np.linspace(0.0, 1.0, 17):
        r = ref.reference_at(tau * T)
        sig = quintic(tau)
        # A turn about world z: R_ad = Rz(30 deg s) R_a0, omega_ad = (pi/6) sdot z.
        np.testing.assert_allclose(r.p_ad, s.p_a + [0.3 * sig, 0.0, 0.0], atol=1e-12)
        np.testing.assert_allclose(r.R_ad, Rz(math.radians(30.0) * sig) @ s.R_a, atol=1e-12)
        sdot = 30 * tau**2 * (1 - tau) ** 2 / T
        np.testing.assert_allclose(r.v_ad, [0.3 * sdot, 0, 0, 0, 0, math.radians(30.0) * sdot], atol=1e-12)
        # Rigid transport: the grasp variables are exactly constant.
        np.testing.assert_array_equal(r.p_rd_a, s.p_r_a)
        np.testing.assert_array_equal(r.R_rd1, s.R_r1)
        np.testing.assert_array_equal(r.pdot_rd_a, 0.0)
        np.testing.assert_array_equal(r.omega_rd1, 0.0)


@pytest.mark.parametrize("T", [0.37, 1.0, 4.5])
def test_quintic_time_scaling_closed_form(T):
    s0 = initial_state()
    dp = np.array([0.2, -0.1, 0.4])
    k, phi = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5]), math.radians(50.0)
    R_goal = s0.R_a @ rot_axis(k, phi)
    rpy = [
        math.degrees(math.atan2(R_goal[2, 1], R_goal[2, 2])),
        math.degrees(-math.asin(R_goal[2, 0])),
        math.degrees(math.atan2(R_goal[1, 0], R_goal[0, 0])),
    ]
    ref = TaskSpaceReference(s0, [Waypoint(duration=T, p_Wa=list(s0.p_a + dp), rpy_Wa_deg=rpy)], start_time=0.25)
    for tau in np.linspace(0.0, 1.0, 41):
        r = ref.reference_at(0.25 + tau * T)
        s_meas = (r.p_ad - s0.p_a) @ dp / (dp @ dp)
        np.testing.assert_allclose(s_meas, quintic(tau), atol=1e-12)
        np.testing.assert_allclose(r.p_ad, s0.p_a + quintic(tau) * dp, atol=1e-12)
        sdot = 30 * tau**2 * (1 - tau) ** 2 / T
        np.testing.assert_allclose(r.v_ad[:3], sdot * dp, atol=1e-12)
        # Constant axis: R_a0^T R_ad = Rot(k, s phi), omega_ad = sdot phi R_a0 k.
        np.testing.assert_allclose(s0.R_a.T @ r.R_ad, rot_axis(k, quintic(tau) * phi), atol=1e-12)
        np.testing.assert_allclose(r.v_ad[3:], sdot * phi * (s0.R_a @ k), atol=1e-12)
    assert quintic(0.5) == 0.5


def test_relative_rotation_about_constant_axis_in_frame_1():
    s0 = initial_state()
    k0, theta0 = relative_rotation_axis_angle(s0.R_r1)
    # Bend further about R_r1's own axis: the relative angle grows linearly in s.
    R_goal = rot_axis(k0, theta0 + math.radians(25.0))
    rpy = [
        math.degrees(math.atan2(R_goal[2, 1], R_goal[2, 2])),
        math.degrees(-math.asin(R_goal[2, 0])),
        math.degrees(math.atan2(R_goal[1, 0], R_goal[0, 0])),
    ]
    ref = TaskSpaceReference(s0, [Waypoint(duration=1.0, rpy_r1_deg=rpy)])
    for tau in np.linspace(0.0, 1.0, 11):
        r = ref.reference_at(tau)
        assert rotation_angle(r.R_rd1) == pytest.approx(theta0 + math.radians(25.0) * quintic(tau), abs=1e-7)
        sdot = 30 * tau**2 * (1 - tau) ** 2
        np.testing.assert_allclose(r.omega_rd1, math.radians(25.0) * sdot * k0, atol=1e-12)


# --------------------------------------------------------------------------
# consistency with the grasp frames and (3.28)


def grasp_frames(r):
    """Grasp poses whose cooperative variables (3.1)-(3.5) are the reference's."""
    k, theta = relative_rotation_axis_angle(r.R_rd1)
    R_1 = r.R_ad @ rot_axis(k, -0.5 * theta)  # (3.2): R_a = R_1 Rot(k, theta/2)
    R_2 = R_1 @ r.R_rd1  # (3.4)
    p_r = r.R_ad @ r.p_rd_a  # (3.5)
    return r.p_ad - 0.5 * p_r, R_1, r.p_ad + 0.5 * p_r, R_2


def grasp_twists(ref_sys, t, h=1e-6):
    fp = grasp_frames(ref_sys.reference_at(t + h))
    fm = grasp_frames(ref_sys.reference_at(t - h))
    f0 = grasp_frames(ref_sys.reference_at(t))
    v1 = np.r_[(fp[0] - fm[0]) / (2 * h), vee_of_skew((fp[1] - fm[1]) / (2 * h) @ f0[1].T)]
    v2 = np.r_[(fp[2] - fm[2]) / (2 * h), vee_of_skew((fp[3] - fm[3]) / (2 * h) @ f0[3].T)]
    return f0, v1, v2


@pytest.mark.parametrize("t", [START + 0.5, START + 1.6, START + 2.7, START + 3.3, START + 4.4])
def test_relative_twist_of_following_grasp_frames_is_v_rd(reference, t):
    (p1, R1, p2, R2), v1, v2 = grasp_twists(reference, t)
    state = CooperativeState.from_grasp_poses(p1, R1, p2, R2)
    r = reference.reference_at(t)
    np.testing.assert_allclose(state.p_r_a, r.p_rd_a, atol=1e-12)
    np.testing.assert_allclose(state.R_r1, r.R_rd1, atol=1e-12)
    np.testing.assert_allclose(state.R_a, r.R_ad, atol=1e-12)
    # (3.28) with omega_a = omega_ad is exactly d/dt of the grasp relative twist.
    v_d = desired_task_velocity(state, r, r.v_ad[3:])
    np.testing.assert_allclose(v2 - v1, v_d[6:], atol=2e-8)
    np.testing.assert_allclose(0.5 * (v1[:3] + v2[:3]), r.v_ad[:3], atol=2e-8)


@pytest.mark.parametrize("t", [START + 0.5, START + 2.7, START + 3.3])
def test_absolute_twist_of_grasp_frames_when_relative_axis_is_fixed(reference, t):
    # "move", "transport", "wait" keep R_r1 (hence its axis) fixed; docs/method.md
    # section 2: only then is (omega_1 + omega_2)/2 the angular velocity of R_a.
    _, v1, v2 = grasp_twists(reference, t)
    np.testing.assert_allclose(0.5 * (v1 + v2), reference.reference_at(t).v_ad, atol=2e-8)


# --------------------------------------------------------------------------
# the Drake system


def test_ports_match_reference_ports_and_system_is_stateless(reference):
    assert reference.num_input_ports() == 0
    assert [(reference.get_output_port(i).get_name(), reference.get_output_port(i).size())
            for i in range(reference.num_output_ports())] == [("reference", 36)] + list(REFERENCE_PORTS)
    ctx = reference.CreateDefaultContext()
    assert ctx.num_continuous_states() == 0
    assert ctx.num_discrete_state_groups() == 0
    assert ctx.num_abstract_states() == 0


def test_simulator_outputs_match_reference_at():
    builder = DiagramBuilder()
    ref_sys = AddTaskSpaceReference(builder, initial_state(), WAYPOINTS, name="ref", start_time=START)
    assert ref_sys.get_name() == "ref"
    for name, _ in REFERENCE_PORTS:
        builder.ExportOutput(ref_sys.GetOutputPort(name), name)
    builder.ExportOutput(ref_sys.GetOutputPort("reference"), "reference")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    ctx = simulator.get_context()
    for t in np.linspace(0.0, ref_sys.end_time() + 0.3, 37):
        simulator.AdvanceTo(float(t))
        assert ctx.get_time() == pytest.approx(t)
        expected = ref_sys.reference_at(ctx.get_time())
        vec = {name: diagram.GetOutputPort(name).Eval(ctx) for name, _ in REFERENCE_PORTS}
        # The stacked port is the seven in the order of REFERENCE_PORTS.
        np.testing.assert_array_equal(
            diagram.GetOutputPort("reference").Eval(ctx), np.concatenate([vec[name] for name, _ in REFERENCE_PORTS])
        )
        # Row-major rotations.
        assert vec["R_ad"][1] == expected.R_ad[0, 1] and vec["R_rd1"][3] == expected.R_rd1[1, 0]
        got = reference_from_vectors(vec)
        for field in ("p_ad", "R_ad", "v_ad", "p_rd_a", "R_rd1", "pdot_rd_a", "omega_rd1"):
            np.testing.assert_allclose(getattr(got, field), getattr(expected, field), rtol=0, atol=1e-15,
                                       err_msg=f"{field} at t={t}")


def test_outputs_follow_context_time(reference):
    # The cached sample must be recomputed when only the time changes.
    ctx = reference.CreateDefaultContext()
    port = reference.GetOutputPort("p_ad")
    for t in (0.1, 1.0, 2.5, 1.0, 7.0):
        ctx.SetTime(t)
        np.testing.assert_array_equal(port.Eval(ctx), reference.reference_at(t).p_ad)


# --------------------------------------------------------------------------
# bad input


BAD = [
    (dict(duration=-1.0), "duration"),
    (dict(duration=0.0), "duration"),
    (dict(duration=math.nan), "duration"),
    (dict(duration=math.inf), "duration"),
    (dict(), "duration"),  # not set
    (dict(duration=1.0, p_Wa=[0.1, math.nan, 0.2]), "p_Wa"),
    (dict(duration=1.0, rpy_Wa_deg=[0.0, math.inf, 0.0]), "rpy_Wa_deg"),
    (dict(duration=1.0, p_r_a=[0.1, 0.2]), "p_r_a"),
    (dict(duration=1.0, rpy_r1_deg=[0.0, 0.0, 0.0, 1.0]), "rpy_r1_deg"),
    (dict(duration=1.0, p_Wa=["a", "b", "c"]), "p_Wa"),
]


@pytest.mark.parametrize("kwargs,field", BAD)
def test_bad_waypoint_raises_naming_index_name_and_field(kwargs, field):
    waypoints = [Waypoint(duration=1.0, name="ok"), Waypoint(name="lift", **kwargs)]
    for call in (lambda: validate_waypoints(waypoints), lambda: TaskSpaceReference(initial_state(), waypoints)):
        with pytest.raises(ValueError) as info:
            call()
        msg = str(info.value)
        assert "waypoint 1" in msg and "'lift'" in msg and field in msg, msg


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="initial"):
        TaskSpaceReference("not a state", [])
    with pytest.raises(ValueError, match="start_time"):
        TaskSpaceReference(initial_state(), [], start_time=math.nan)
    with pytest.raises(ValueError, match="waypoints"):
        TaskSpaceReference(initial_state(), Waypoint(duration=1.0))
    with pytest.raises(ValueError, match="t must be"):
        TaskSpaceReference(initial_state(), []).reference_at(math.nan)


def test_no_waypoints_holds_initial_state():
    s = initial_state()
    ref = TaskSpaceReference(s, [], start_time=1.0)
    assert ref.end_time() == 1.0
    for t in (0.0, 1.0, 5.0):
        np.testing.assert_array_equal(ref.reference_at(t).R_rd1, s.R_r1)
        np.testing.assert_array_equal(ref.reference_at(t).v_ad, 0.0)


def _state_with_relative(R_r1):
    R1 = rpy_deg(10.0, 20.0, 30.0)
    return CooperativeState.from_grasp_poses([0.5, 0.2, 0.3], R1, [0.6, -0.2, 0.3], R1 @ R_r1)


def _rpy_of(R):
    return [
        math.degrees(math.atan2(R[2, 1], R[2, 2])),
        math.degrees(-math.asin(R[2, 0])),
        math.degrees(math.atan2(R[1, 0], R[0, 0])),
    ]


def test_relative_rotation_through_half_turn_is_rejected():
    # From Rot(z, 100 deg) to Rot(z, 260 deg): both ends at 100 deg, but the
    # constant-axis path passes through 180 deg.
    s = _state_with_relative(Rz(math.radians(100.0)))
    with pytest.raises(ValueError, match=r"waypoint 0 \('flip'\).*rpy_r1_deg"):
        TaskSpaceReference(s, [Waypoint(duration=1.0, rpy_r1_deg=[0.0, 0.0, -100.0], name="flip")])
    # Ending within the margin of a half turn.
    with pytest.raises(ValueError, match="rpy_r1_deg"):
        TaskSpaceReference(s, [Waypoint(duration=1.0, rpy_r1_deg=[0.0, 0.0, 179.9])])
    # Going the other way round is fine.
    TaskSpaceReference(s, [Waypoint(duration=1.0, rpy_r1_deg=[0.0, 0.0, -60.0])])


@settings(max_examples=40, deadline=None)
@given(
    rpy0=st.lists(st.floats(-180.0, 180.0), min_size=3, max_size=3),
    rpy1=st.lists(st.floats(-180.0, 180.0), min_size=3, max_size=3),
)
def test_half_turn_check_agrees_with_sampled_path(rpy0, rpy1):
    R0 = rpy_deg(*rpy0)
    if rotation_angle(R0) > math.pi - 0.05:
        return  # the initial state itself is (nearly) ill-defined
    s = _state_with_relative(R0)
    # Independent: sample the constant-axis path R0 Rot(k, s phi) densely.
    k, phi = relative_rotation_axis_angle(R0.T @ rpy_deg(*rpy1), pi_margin=0.0)
    wp = [Waypoint(duration=1.0, rpy_r1_deg=list(rpy1))]
    if phi > math.pi - SEGMENT_ANGLE_MARGIN - 1e-9:
        # A (near) half-turn segment has no well-defined direction: rejected as such.
        with pytest.raises(ValueError, match="rpy_r1_deg.*ambiguous"):
            TaskSpaceReference(s, wp)
        return
    max_angle = max(rotation_angle(R0 @ rot_axis(k, a)) for a in np.linspace(0.0, phi, 2001))
    wp = [Waypoint(duration=1.0, rpy_r1_deg=list(rpy1))]
    limit = math.pi - RELATIVE_ANGLE_MARGIN
    if max_angle < limit - 2e-3:
        TaskSpaceReference(s, wp)
    elif max_angle > limit + 1e-9:
        with pytest.raises(ValueError, match="rpy_r1_deg"):
            TaskSpaceReference(s, wp)


# --------------------------------------------------------------------------
# YAML


def test_waypoints_load_from_yaml():
    from dataclasses import dataclass, field

    @dataclass
    class Plan:
        waypoints: list[Waypoint] = field(default_factory=list)

    plan = yaml_load_typed(
        schema=Plan,
        data="""
waypoints:
  - {name: lift, duration: 1.5, p_Wa: [0.6, 0.0, 0.5], rpy_Wa_deg: [0, 0, 30]}
  - {name: squeeze, duration: 0.5, p_r_a: [0.0, -0.3, 0.0]}
""",
    )
    assert plan.waypoints[0] == Waypoint(duration=1.5, p_Wa=[0.6, 0.0, 0.5], rpy_Wa_deg=[0.0, 0.0, 30.0], name="lift")
    assert plan.waypoints[1].rpy_r1_deg is None and plan.waypoints[1].p_r_a == [0.0, -0.3, 0.0]
    ref = TaskSpaceReference(initial_state(), plan.waypoints)
    np.testing.assert_allclose(ref.reference_at(1.5).R_ad, Rz(math.radians(30.0)), atol=1e-15)
    np.testing.assert_allclose(ref.reference_at(2.0).p_rd_a, [0.0, -0.3, 0.0], atol=1e-15)


def test_half_turn_segment_of_the_absolute_orientation_is_rejected():
    """A 180 deg turn between two waypoints has no defined direction (k or -k)."""
    s = CooperativeState.from_grasp_poses([0.5, 0.2, 0.3], np.eye(3), [0.6, -0.2, 0.3], np.eye(3))
    with pytest.raises(ValueError, match=r"waypoint 0 \('flip'\): rpy_Wa_deg.*ambiguous"):
        TaskSpaceReference(s, [Waypoint(duration=1.0, rpy_Wa_deg=[0.0, 0.0, 180.0], name="flip")])
    # Split into two waypoints it is fine, and ends at the half turn.
    ref = TaskSpaceReference(s, [Waypoint(duration=1.0, rpy_Wa_deg=[0.0, 0.0, 90.0]),
                                 Waypoint(duration=1.0, rpy_Wa_deg=[0.0, 0.0, 180.0])])
    np.testing.assert_allclose(ref.reference_at(2.0).R_ad, rpy_deg(0.0, 0.0, 180.0), atol=1e-12)


# --------------------------------------------------------------------------
# the sampler against an independent closed form (ported from test_kernels.py)


def random_rotation(rng):
    q = rng.standard_normal(4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def random_unit(rng):
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


class TwoSegments:
    """A random two-segment plan (every quantity moves on each segment) and its
    closed form, written here: p_0 + s dp, R_0 Rot(k, s phi), sdot dp,
    sdot phi R_0 k with the quintic s; the holds before and after."""

    BREAKS = (0.5, 1.3, 2.6)

    def __init__(self, seed):
        rng = np.random.default_rng(seed)
        R_W1 = random_rotation(rng)
        k0 = random_unit(rng)
        R_W2 = R_W1 @ rot_axis(k0, rng.uniform(0.1, 1.0))  # relative angle < 60 deg
        self.initial = CooperativeState.from_grasp_poses(rng.standard_normal(3), R_W1, rng.standard_normal(3), R_W2)
        s0 = self.initial
        p_a, R_a, p_r, R_r = s0.p_a, s0.R_a, s0.p_r_a, s0.R_r1
        self.segments, self.waypoints = [], []
        for T in np.diff(self.BREAKS):
            dp_a, dp_r = rng.standard_normal(3), rng.standard_normal(3)
            k_a, k_r = random_unit(rng), random_unit(rng)
            phi_a, phi_r = rng.uniform(0.2, 2.5), rng.uniform(0.2, 0.8)  # R_r^1 stays below 152 deg
            self.segments.append((T, p_a, dp_a, p_r, dp_r, (R_a, k_a, phi_a), (R_r, k_r, phi_r)))
            p_a, p_r = p_a + dp_a, p_r + dp_r
            R_a, R_r = R_a @ rot_axis(k_a, phi_a), R_r @ rot_axis(k_r, phi_r)
            self.waypoints.append(Waypoint(duration=float(T), p_Wa=list(p_a), rpy_Wa_deg=_rpy_of(R_a), p_r_a=list(p_r),
                                           rpy_r1_deg=_rpy_of(R_r)))
        self.final = (p_a, R_a, p_r, R_r)
        self.system = TaskSpaceReference(s0, self.waypoints, start_time=self.BREAKS[0])

    def expected(self, t):
        if t < self.BREAKS[0]:
            s0 = self.initial
            return (s0.p_a, s0.R_a, np.zeros(6), s0.p_r_a, s0.R_r1, np.zeros(3), np.zeros(3))
        if t >= self.BREAKS[-1]:
            p_a, R_a, p_r, R_r = self.final
            return (p_a, R_a, np.zeros(6), p_r, R_r, np.zeros(3), np.zeros(3))
        i = max(j for j in range(len(self.segments)) if self.BREAKS[j] <= t)
        T, p_a0, dp_a, p_r0, dp_r, (R_a0, k_a, phi_a), (R_r0, k_r, phi_r) = self.segments[i]
        tau = (t - self.BREAKS[i]) / T
        s, sdot = quintic(tau), 30 * tau**2 * (1 - tau) ** 2 / T
        return (p_a0 + s * dp_a, R_a0 @ rot_axis(k_a, s * phi_a), np.r_[sdot * dp_a, sdot * phi_a * R_a0 @ k_a],
                p_r0 + s * dp_r, R_r0 @ rot_axis(k_r, s * phi_r), sdot * dp_r, sdot * phi_r * R_r0 @ k_r)


@pytest.fixture(scope="module", params=[1, 2, 3])
def two_segments(request):
    return TwoSegments(20250611 + request.param)


FIELDS = ("p_ad", "R_ad", "v_ad", "p_rd_a", "R_rd1", "pdot_rd_a", "omega_rd1")


@pytest.mark.parametrize("t", [-1.0, 0.4999, 0.5, 0.7, 1.2999, 1.3, 1.9, 2.6 - 1e-9, 2.6, 7.0])
def test_sample_matches_closed_form(two_segments, t):
    r = two_segments.system.reference_at(t)
    for field, expected in zip(FIELDS, two_segments.expected(t)):
        np.testing.assert_allclose(getattr(r, field), expected, rtol=0, atol=1e-12, err_msg=f"{field} at t={t}")


@pytest.mark.parametrize("t", [0.73, 1.31, 2.2])
def test_sample_rates_are_derivatives(two_segments, t):
    assert_velocities_match_fd(two_segments.system, t, atol=1e-7)


@pytest.mark.parametrize("t", [math.nan, math.inf, -math.inf])
def test_non_finite_time_gives_nan_on_every_port(two_segments, t):
    """No time, no reference: never a hold (before or after the waypoints)."""
    system = two_segments.system
    ctx = system.CreateDefaultContext()
    ctx.SetTime(t)
    for i in range(system.num_output_ports()):
        assert np.all(np.isnan(system.get_output_port(i).Eval(ctx))), system.get_output_port(i).get_name()


# --------------------------------------------------------------------------
# against Drake's trajectories (an independent implementation of the same motion)


class DrakeTrajectories:
    """The fixture's plan as Drake trajectories: positions p_i + s(t) dp as
    quintic PiecewisePolynomials in t built from their coefficients, rates by
    derivative(); orientations by a PiecewiseQuaternionSlerp over the waypoint
    orientations in the clock c(t) = i + s(t), omega = cdot * its angular
    velocity."""

    def __init__(self, state, targets, times):
        from pydrake.polynomial import Polynomial
        from pydrake.trajectories import PiecewisePolynomial, PiecewiseQuaternionSlerp

        poses = [(state.p_a, state.R_a, state.p_r_a, state.R_r1)] + list(targets)
        rows = []
        for i, T in enumerate(np.diff(times)):
            s = Polynomial(np.array([0.0, 0.0, 0.0, 10.0 / T**3, -15.0 / T**4, 6.0 / T**5]))  # in t - t_i
            p0, p1 = np.r_[poses[i][0], poses[i][2]], np.r_[poses[i + 1][0], poses[i + 1][2]]
            rows.append(np.array([[Polynomial(float(a)) + float(b - a) * s] for a, b in zip(p0, p1)]
                                 + [[Polynomial(float(i)) + s]]))
        self.times = times
        self.y = PiecewisePolynomial(rows, list(times))  # p_a (3), p_r_a (3), c
        self.ydot = self.y.derivative(1)
        clock = [float(i) for i in range(len(poses))]
        self.slerp_a = PiecewiseQuaternionSlerp(clock, [p[1] for p in poses])
        self.slerp_r = PiecewiseQuaternionSlerp(clock, [p[3] for p in poses])

    def at(self, t):
        y, ydot = self.y.value(t)[:, 0], self.ydot.value(t)[:, 0]
        c, cdot = y[6], ydot[6]
        return (y[0:3], self.slerp_a.orientation(c).rotation(),
                np.r_[ydot[0:3], cdot * self.slerp_a.angular_velocity(c)],
                y[3:6], self.slerp_r.orientation(c).rotation(), ydot[3:6], cdot * self.slerp_r.angular_velocity(c))


def test_sample_matches_drake_trajectories(reference):
    times = waypoint_times()
    drake = DrakeTrajectories(initial_state(), expected_targets(initial_state()), times)
    for t in np.r_[np.linspace(times[0], times[-1], 401)[:-1], times[1:-1]]:
        r = reference.reference_at(float(t))
        for field, expected in zip(FIELDS, drake.at(float(t))):
            np.testing.assert_allclose(getattr(r, field), expected, rtol=0, atol=1e-12, err_msg=f"{field} at t={t}")


@pytest.mark.parametrize("cls", [TaskSpaceReference, FunctionReferenceSource])
def test_docstring_lists_every_port_in_order(cls, reference):
    """Drake's @system block and the table: name and size of every port, in the order of the ports."""
    system = reference if cls is TaskSpaceReference else FunctionReferenceSource(reference.reference_at)
    ports = [(system.get_output_port(i).get_name(), system.get_output_port(i).size())
             for i in range(system.num_output_ports())]
    doc = cls.__doc__
    block = doc[doc.index("@system"):doc.index("@endsystem")]
    assert [line.strip()[2:] for line in block.splitlines() if line.strip().startswith("- ")] == [n for n, _ in ports]
    table = {line.split()[0]: line.split()[1] for line in doc[doc.index("@endsystem"):].splitlines()
             if line.strip() and line.split()[0] in dict(ports)}
    assert table == {name: str(size) for name, size in ports}
    for name, _ in ports:  # an accessor per port
        assert getattr(system, f"get_{name}_output_port")().get_name() == name
