"""Task-space reference generator: the desired cooperative trajectory of
docs/method.md section 3 ((3.24)-(3.28)) as a Drake source system.  The waypoint
schema and its validation are in `dualarm_drake.systems.waypoints`.

A trajectory is an initial `CooperativeState` followed by a list of
`Waypoint`s.  Each waypoint gives a segment duration and, optionally, a new
absolute pose (p_Wa, R_Wa, world) and a new relative pose (p_r^a in the
absolute frame, R_r^1 in frame 1); a field left as None keeps the previous
value, so a waypoint that sets only the absolute pose is a rigid transport
(the grasp variables p_r^a, R_r^1 stay exactly constant, docs/method.md section 1).
An orientation is given as Drake RollPitchYaw degrees (rpy_Wa_deg, rpy_r1_deg)
or as a Drake schema rotation (R_Wa, R_r1; YAML ``!Rpy {deg: [...]}``,
``!AngleAxis {angle_deg: ..., axis: [...]}``, ``!Identity {}``), the absolute
pose also as one `schema.Transform` (X_Wa).

Segment i (from t_i, duration T_i) uses the quintic time scaling
s = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = (t - t_i) / T_i (zero velocity and
acceleration at both ends); positions move linearly in s and rotations about
one constant axis, R = R_i Rot(k, s phi) with R_i^T R_{i+1} = Rot(k, phi)
(Drake's AngleAxis, phi < pi), so the rates are exact derivatives of the poses:
pdot = sdot dp, omega = sdot phi R_i k (dR/dt = S(omega) R).  For R_r^1 the
"base" is frame 1, so omega_rd1 is expressed in frame 1, matching
`dualarm_drake.math.cooperative.CooperativeReference`.

The motion is exactly what Drake's trajectories give (a quintic
PiecewisePolynomial in t for the positions, a PiecewiseQuaternionSlerp in the
clock c = i + s for the orientations; tests/test_reference.py checks it to
1e-12), but it is sampled every 1 ms tick, and in the running transport loop a
Python callback that evaluates those trajectories through the bindings takes
a median 17.6 us per tick, this compiled sampler 5.1 us (the former kernel
4.9 us): so `sample_reference` writes the formulas once, compiled
(`dualarm_drake.math.compiled`), over one record per segment (SEGMENT).
"""

import math

import numpy as np
from pydrake.math import RotationMatrix

from dualarm_drake.math.compiled import compiled
from dualarm_drake.math.cooperative import CooperativeReference, CooperativeState
from dualarm_drake.math.spatial import skew
from dualarm_drake.systems.reference_ports import (
    REFERENCE_SIZE,
    REFERENCE_SLICES,
    DeclareReferenceOutputPorts,
    ReferenceSource,
    reference_from_vectors,
    reference_ports_doc,
    stack_reference,
    unstack_reference,
)
from dualarm_drake.systems.waypoints import (
    RELATIVE_ANGLE_MARGIN,
    SEGMENT_ANGLE_MARGIN,
    WaypointPose,
    validate_waypoints,
    waypoint_label,
    waypoint_target,
)


def _min_trace_on_arc(R_0, k, phi):
    """min over alpha in [0, phi] of trace(R_0 Rot(k, alpha)).

    With Rot = I + sin(a) K + (1 - cos(a)) K^2 the trace is
    A + B cos(a) + C sin(a), whose minimum on the real line is at
    a* = atan2(C, B) + pi; the arc minimum is at an end or at a*.
    """
    K = skew(k)
    tr_K2 = np.trace(R_0 @ K @ K)
    A = np.trace(R_0) + tr_K2
    B = -tr_K2
    C = np.trace(R_0 @ K)
    candidates = [0.0, phi]
    a_star = (math.atan2(C, B) + math.pi) % (2.0 * math.pi)
    if a_star <= phi:
        candidates.append(a_star)
    return min(A + B * math.cos(a) + C * math.sin(a) for a in candidates)


def _axis_angle(R_0, R_1):
    """(k, phi) with R_0^T R_1 = Rot(k, phi), phi in [0, pi] (Drake's AngleAxis);
    exactly (z, 0) when R_1 is R_0 (a kept orientation)."""
    if R_1 is R_0:
        return np.array([0.0, 0.0, 1.0]), 0.0
    aa = RotationMatrix(R_0.T @ R_1).ToAngleAxis()
    return np.asarray(aa.axis()).reshape(3), float(aa.angle())


#: One segment of a reference, as the compiled sampler reads it: duration T (s);
#: for the absolute pose (_a) and the relative pose (_r): the start position
#: p_0 and its change dp; the start orientation R_0 and the turn
#: R_0^T R_1 = Rot(k, phi) as R_0 K, R_0 K^2 (K = S(k), for Rodrigues' formula),
#: phi and w = phi R_0 k (the angular velocity per unit ds/dt).
SEGMENT = np.dtype([
    ("T", "f8"),
    ("p_a0", "f8", 3), ("dp_a", "f8", 3),
    ("R_a0", "f8", (3, 3)), ("R_a0K", "f8", (3, 3)), ("R_a0K2", "f8", (3, 3)), ("phi_a", "f8"), ("w_a", "f8", 3),
    ("p_r0", "f8", 3), ("dp_r", "f8", 3),
    ("R_r0", "f8", (3, 3)), ("R_r0K", "f8", (3, 3)), ("R_r0K2", "f8", (3, 3)), ("phi_r", "f8"), ("w_r", "f8", 3),
])

# Where each quantity starts in the stacked reference (from REFERENCE_SLICES; numba reads ints).
_P_AD, _R_AD, _V_AD = (REFERENCE_SLICES[name].start for name in ("p_ad", "R_ad", "v_ad"))
_P_RD_A, _R_RD1, _PDOT_RD_A, _OMEGA_RD1 = (REFERENCE_SLICES[name].start
                                           for name in ("p_rd_a", "R_rd1", "pdot_rd_a", "omega_rd1"))


@compiled
def quintic(tau):
    """The time scaling s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 and ds/dtau."""
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau)), 30.0 * tau**2 * (1.0 - tau) ** 2


def _turn(R_0, k, phi):
    """The SEGMENT fields of the turn R_0 Rot(k, s phi): R_0, R_0 K, R_0 K^2, phi, w."""
    K = skew(k)
    return R_0, R_0 @ K, R_0 @ K @ K, phi, phi * (R_0 @ k)


@compiled
def sample_reference(t, breaks, segments, held_before, held_after, out):
    """The stacked reference (36, REFERENCE_SLICES) at time t into `out`:
    `held_before` before breaks[0], `held_after` from breaks[-1] on, else, on
    segment i (breaks[i] <= t < breaks[i + 1]) with s = quintic(tau),
    tau = (t - breaks[i]) / T:

        p = p_0 + s dp,   R = R_0 Rot(k, s phi)
                            = R_0 + sin(s phi) R_0 K + (1 - cos(s phi)) R_0 K^2,
        pdot = sdot dp,   omega = sdot w = sdot phi R_0 k    (dR/dt = S(omega) R).

    R is exactly R_0 at s = 0 and on a segment that does not turn (phi = 0).
    A non-finite t gives NaN (no time, no reference: never a hold)."""
    if not math.isfinite(t):
        out[:] = np.nan
        return
    if t < breaks[0]:
        out[:] = held_before
        return
    if t >= breaks[-1]:
        out[:] = held_after
        return
    i = np.searchsorted(breaks, t, side="right") - 1
    seg = segments[i]
    s, ds_dtau = quintic((t - breaks[i]) / seg.T)
    sdot = ds_dtau / seg.T
    a, r = s * seg.phi_a, s * seg.phi_r
    out[_P_AD:_P_AD + 3] = seg.p_a0 + s * seg.dp_a
    out[_R_AD:_R_AD + 9] = (seg.R_a0 + math.sin(a) * seg.R_a0K + (1.0 - math.cos(a)) * seg.R_a0K2).ravel()
    out[_V_AD:_V_AD + 3] = sdot * seg.dp_a  # (3.27)
    out[_V_AD + 3:_V_AD + 6] = sdot * seg.w_a
    out[_P_RD_A:_P_RD_A + 3] = seg.p_r0 + s * seg.dp_r
    out[_R_RD1:_R_RD1 + 9] = (seg.R_r0 + math.sin(r) * seg.R_r0K + (1.0 - math.cos(r)) * seg.R_r0K2).ravel()
    out[_PDOT_RD_A:_PDOT_RD_A + 3] = sdot * seg.dp_r  # (3.28)
    out[_OMEGA_RD1:_OMEGA_RD1 + 3] = sdot * seg.w_r


def _hold(pose):
    """The stacked reference (36) of a pose held still: all rates zero."""
    held = stack_reference(CooperativeReference(p_ad=pose.p_a, R_ad=pose.R_a, v_ad=np.zeros(6), p_rd_a=pose.p_r_a,
                                                R_rd1=pose.R_r1, pdot_rd_a=np.zeros(3), omega_rd1=np.zeros(3)))
    held.flags.writeable = False
    return held


class TaskSpaceReference(ReferenceSource):
    """Desired cooperative trajectory through a list of waypoints
    (docs/method.md section 3: the p_ad, R_ad, p_rd^a, R_rd^1 of (3.24)-(3.25) and
    their rates, which feed v_ad (3.27) and v_rd (3.28)).

    Holds ``initial`` until ``start_time``, then moves through ``waypoints``
    in order (quintic time scaling, straight-line positions, constant-axis
    rotations; see the module docstring), then holds the last pose.  The
    system has no state and no inputs: every output is a function of time; a
    non-finite time gives NaN (never a hold).  The ports (made from
    `reference_ports.REFERENCE_PORT_SPECS`) are listed below."""

    __doc__ += "\n\n" + reference_ports_doc("TaskSpaceReference")

    def __init__(self, initial: CooperativeState, waypoints: list, start_time: float = 0.0):
        super().__init__()
        if not isinstance(initial, CooperativeState):
            raise ValueError(f"initial must be a CooperativeState, got {type(initial).__name__}")
        if isinstance(start_time, bool) or not isinstance(start_time, (int, float, np.integer, np.floating)):
            raise ValueError(f"start_time must be a number (s), got {start_time!r}")
        if not math.isfinite(start_time):
            raise ValueError(f"start_time must be finite, got {start_time!r}")
        validate_waypoints(waypoints)
        waypoints = list(waypoints)
        self._start_time = float(start_time)

        pose = initial_pose = WaypointPose(
            np.array(initial.p_a), np.array(initial.R_a), np.array(initial.p_r_a), np.array(initial.R_r1)
        )
        breaks = [self._start_time]
        segments = np.zeros(len(waypoints), dtype=SEGMENT)
        for i, wp in enumerate(waypoints):
            target, field_a, field_r = waypoint_target(wp, pose)
            k_a, phi_a = _axis_angle(pose.R_a, target.R_a)
            k_r, phi_r = _axis_angle(pose.R_r1, target.R_r1)
            for field, phi in ((field_a, phi_a), (field_r, phi_r)):
                if phi > math.pi - SEGMENT_ANGLE_MARGIN:
                    raise ValueError(
                        f"{waypoint_label(i, wp)}: {field}: the orientation turns by {math.degrees(phi):.3f} deg "
                        f"from the previous waypoint, within {SEGMENT_ANGLE_MARGIN} rad of a half turn, where the "
                        "direction of the turn is ambiguous; add an intermediate waypoint"
                    )
            # trace(R) = 1 + 2 cos(theta); reject theta > pi - margin along the arc.
            min_trace = _min_trace_on_arc(pose.R_r1, k_r, phi_r)
            if min_trace < 1.0 - 2.0 * math.cos(RELATIVE_ANGLE_MARGIN):
                theta = math.acos(max(-1.0, min(1.0, 0.5 * (min_trace - 1.0))))
                raise ValueError(
                    f"{waypoint_label(i, wp)}: {field_r}: the relative orientation R_r^1 reaches an angle of "
                    f"{math.degrees(theta):.3f} deg on the way to this waypoint, within "
                    f"{RELATIVE_ANGLE_MARGIN} rad of a half turn, where the absolute frame (3.2) is ill-defined"
                )
            T = float(wp.duration)
            segments[i] = (T, pose.p_a, target.p_a - pose.p_a, *_turn(pose.R_a, k_a, phi_a),
                           pose.p_r_a, target.p_r_a - pose.p_r_a, *_turn(pose.R_r1, k_r, phi_r))
            breaks.append(breaks[-1] + T)
            pose = target
        self._breaks = np.array(breaks)
        self._segments = segments
        self._held_before, self._held_after = _hold(initial_pose), _hold(pose)
        for x in (self._breaks, self._segments):
            x.flags.writeable = False
        DeclareReferenceOutputPorts(self, self._calc)

    def _calc(self, context, output):
        sample_reference(context.get_time(), self._breaks, self._segments, self._held_before, self._held_after,
                         output.get_mutable_value())

    def reference_at(self, t: float) -> CooperativeReference:
        """The desired cooperative reference at time t (a pure function of t)."""
        if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)) or not math.isfinite(t):
            raise ValueError(f"t must be a finite number, got {t!r}")
        out = np.empty(REFERENCE_SIZE)
        sample_reference(float(t), self._breaks, self._segments, self._held_before, self._held_after, out)
        return reference_from_vectors(unstack_reference(out))

    def start_time(self) -> float:
        """Time at which the first segment starts (the initial state is held until then)."""
        return self._start_time

    def end_time(self) -> float:
        """Time at which the last waypoint is reached (held afterwards)."""
        return float(self._breaks[-1])

    def waypoint_times(self) -> np.ndarray:
        """[start_time, t_1, ..., t_N]: the times at which each waypoint is reached."""
        return self._breaks


def AddTaskSpaceReference(builder, initial, waypoints, name="reference", start_time=0.0):
    """Adds a `TaskSpaceReference` named ``name`` to ``builder`` and returns it."""
    system = TaskSpaceReference(initial, waypoints, start_time=start_time)
    system.set_name(name)
    return builder.AddSystem(system)
