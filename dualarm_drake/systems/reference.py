"""Task-space reference generator: the desired cooperative trajectory of
method.md section 3 ((3.24)-(3.28)) as a Drake source system.

A trajectory is an initial `CooperativeState` followed by a list of
`Waypoint`s.  Each waypoint gives a segment duration and, optionally, a new
absolute pose (p_Wa, R_Wa, world) and a new relative pose (p_r^a in the
absolute frame, R_r^1 in frame 1); a field left as None keeps the previous
value, so a waypoint that sets only the absolute pose is a rigid transport
(the grasp variables p_r^a, R_r^1 stay exactly constant, method.md section 1).

Every segment uses the quintic time scaling

    s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5,   tau = (t - t_i) / T_i,

which has zero velocity and acceleration at both ends; positions move
linearly in s and rotations turn about one constant axis per segment,
R(s) = R_0 Rot(k, s phi) with R_0^T R_1 = Rot(k, phi), so the velocities are
exact derivatives of the poses:

    pdot = sdot (p_1 - p_0),   omega = sdot phi R_0 k   (dR/dt = S(omega) R).

For the relative orientation R_r^1 the "base" is frame 1, so omega_rd1 is
expressed in frame 1, matching `dualarm_drake.math.cooperative.CooperativeReference`.
"""

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.systems.framework import LeafSystem

from dualarm_drake import kernels
from dualarm_drake.math.cooperative import CooperativeReference, CooperativeState
from dualarm_drake.math.spatial import skew
from dualarm_drake.systems.reference_ports import (
    REFERENCE_PORT,
    REFERENCE_SIZE,
    DeclareReferenceOutputPorts,
    reference_from_vectors,
    stack_reference,
    unstack_reference,
)

#: A desired relative orientation R_r^1 whose angle comes closer than this (rad)
#: to a half turn anywhere along a segment is rejected: the absolute frame of
#: (3.2) jumps there (see `cooperative.relative_rotation_axis_angle`), so a
#: controller tracking it would see its own R_a flip.
RELATIVE_ANGLE_MARGIN = 1e-2

#: A segment that turns by more than pi - SEGMENT_ANGLE_MARGIN between two
#: waypoints is rejected: at a half turn the rotation axis (k or -k), hence the
#: path, is ambiguous.  Such a turn needs an intermediate waypoint.
SEGMENT_ANGLE_MARGIN = 1e-2

_I3 = np.eye(3)


@dataclass
class Waypoint:
    """One segment of a `TaskSpaceReference`; loadable with
    ``pydrake.common.yaml.yaml_load_typed``.

    duration: time (s) from the previous waypoint (or the start) to this one,
        > 0.  It has no meaningful default: the NaN default makes a missing
        value fail validation.
    p_Wa: absolute position p_a (3, world); None keeps the previous one.
    rpy_Wa_deg: absolute orientation R_a as Drake RollPitchYaw angles in
        degrees (world); None keeps the previous one.
    p_r_a: relative position p_r^a (3, absolute frame); None keeps it.
    rpy_r1_deg: relative orientation R_r^1 as roll-pitch-yaw degrees (frame 1);
        None keeps it.
    name: label used in error messages.
    """

    duration: float = math.nan
    p_Wa: Optional[list[float]] = None
    rpy_Wa_deg: Optional[list[float]] = None
    p_r_a: Optional[list[float]] = None
    rpy_r1_deg: Optional[list[float]] = None
    name: str = ""


_VECTOR_FIELDS = ("p_Wa", "rpy_Wa_deg", "p_r_a", "rpy_r1_deg")


def _label(i, wp):
    name = getattr(wp, "name", "")
    return f"waypoint {i}" + (f" ({name!r})" if name else "")


def validate_waypoints(waypoints):
    """Raises ValueError, naming the waypoint (index and name) and the field,
    unless every waypoint has a finite duration > 0 and each vector field is
    None or 3 finite numbers."""
    if isinstance(waypoints, (Waypoint, str, bytes)) or not hasattr(waypoints, "__iter__"):
        raise ValueError(f"waypoints must be a list of Waypoint, got {type(waypoints).__name__}")
    for i, wp in enumerate(waypoints):
        label = _label(i, wp)
        if not isinstance(wp, Waypoint):
            raise ValueError(f"{label}: must be a Waypoint, got {type(wp).__name__}")
        if not isinstance(wp.name, str):
            raise ValueError(f"{label}: name must be a str, got {type(wp.name).__name__}")
        d = wp.duration
        if isinstance(d, bool) or not isinstance(d, (int, float, np.integer, np.floating)):
            raise ValueError(f"{label}: duration must be a number (s), got {d!r}")
        if not math.isfinite(d):
            raise ValueError(f"{label}: duration must be finite (and set), got {d!r}")
        if d <= 0.0:
            raise ValueError(f"{label}: duration must be > 0 s, got {d!r}")
        for field in _VECTOR_FIELDS:
            x = getattr(wp, field)
            if x is None:
                continue
            try:
                a = np.asarray(x, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{label}: {field} must be 3 numbers or None, got {x!r}") from None
            if a.shape != (3,):
                raise ValueError(f"{label}: {field} must have length 3, got shape {a.shape}: {x!r}")
            if not np.isfinite(a).all():
                raise ValueError(f"{label}: {field} must be finite, got {x!r}")


def _rpy_deg_to_matrix(rpy_deg):
    return RollPitchYaw(np.deg2rad(np.asarray(rpy_deg, dtype=float))).ToRotationMatrix().matrix()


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


class _Rotation:
    """R(s) = R_0 Rot(k, s phi) = R_0 + sin(s phi) R_0 K + (1 - cos(s phi)) R_0 K^2,
    with angular velocity (per unit sdot) phi R_0 k in R_0's base frame."""

    __slots__ = ("R_0", "R_0K", "R_0K2", "k", "phi", "w")

    def __init__(self, R_0, R_1):
        aa = RotationMatrix(R_0.T @ R_1).ToAngleAxis()
        k = np.asarray(aa.axis()).reshape(3)
        self.k = k
        self.phi = float(aa.angle())
        K = skew(k)
        self.R_0 = R_0
        self.R_0K = R_0 @ K
        self.R_0K2 = self.R_0K @ K
        self.w = self.phi * (R_0 @ k)


class _Segment:
    __slots__ = ("p_a0", "dp_a", "rot_a", "p_r0", "dp_r", "rot_r")

    def __init__(self, start, end):
        self.p_a0, self.p_r0 = start[0], start[2]
        self.dp_a = end[0] - start[0]
        self.dp_r = end[2] - start[2]
        self.rot_a = _Rotation(start[1], end[1])
        self.rot_r = _Rotation(start[3], end[3])


def _hold(p_a, R_a, p_r_a, R_r1):
    """The stacked reference (36) of a pose held still (all rates zero)."""
    return stack_reference(CooperativeReference(p_ad=p_a, R_ad=R_a, v_ad=np.zeros(6), p_rd_a=p_r_a, R_rd1=R_r1,
                                                pdot_rd_a=np.zeros(3), omega_rd1=np.zeros(3)))


class TaskSpaceReference(LeafSystem):
    """Desired cooperative trajectory through a list of waypoints
    (method.md section 3: the p_ad, R_ad, p_rd^a, R_rd^1 of (3.24)-(3.25) and
    their rates, which feed v_ad (3.27) and v_rd (3.28)).

    Holds ``initial`` until ``start_time``, then moves through ``waypoints``
    in order (quintic time scaling, straight-line positions, constant-axis
    rotations; see the module docstring), then holds the last pose.  The
    system has no state and no inputs: every output is a function of time.

    Output ports (`dualarm_drake.systems.reference_ports.REFERENCE_PORTS`; rotations
    as row-major 9-vectors):
      - p_ad (3): desired absolute position, world.
      - R_ad (9): desired absolute orientation, world.
      - v_ad (6): [pdot_ad; omega_ad], omega_ad in world
        (dR_ad/dt = S(omega_ad) R_ad)                                 (3.27)
      - p_rd_a (3): desired relative position, absolute frame.
      - R_rd1 (9): desired relative orientation, frame 1.
      - pdot_rd_a (3): d p_rd_a / dt, absolute-frame components       (3.28)
      - omega_rd1 (3): angular velocity of R_rd1 in frame 1,
        dR_rd1/dt = S(omega_rd1) R_rd1                                (3.28)
      - reference (36): the seven above stacked in that order
        (`reference_ports.REFERENCE_SLICES`), the port the CLIK reads.
    """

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

        # Resolve the waypoints into absolute targets (None keeps the previous one).
        pose = (
            np.array(initial.p_a), np.array(initial.R_a), np.array(initial.p_r_a), np.array(initial.R_r1)
        )
        self._hold_initial = _hold(*pose)
        self._segments = []
        breaks = [self._start_time]
        self._durations = []
        for i, wp in enumerate(waypoints):
            target = (
                pose[0] if wp.p_Wa is None else np.asarray(wp.p_Wa, dtype=float),
                pose[1] if wp.rpy_Wa_deg is None else _rpy_deg_to_matrix(wp.rpy_Wa_deg),
                pose[2] if wp.p_r_a is None else np.asarray(wp.p_r_a, dtype=float),
                pose[3] if wp.rpy_r1_deg is None else _rpy_deg_to_matrix(wp.rpy_r1_deg),
            )
            segment = _Segment(pose, target)
            for field_name, turn in (("rpy_Wa_deg", segment.rot_a), ("rpy_r1_deg", segment.rot_r)):
                if turn.phi > math.pi - SEGMENT_ANGLE_MARGIN:
                    raise ValueError(
                        f"{_label(i, wp)}: {field_name}: the orientation turns by {math.degrees(turn.phi):.3f} deg "
                        f"from the previous waypoint, within {SEGMENT_ANGLE_MARGIN} rad of a half turn, where the "
                        "direction of the turn is ambiguous; add an intermediate waypoint"
                    )
            rot = segment.rot_r
            # trace(R) = 1 + 2 cos(theta); reject theta > pi - margin along the arc.
            min_trace = _min_trace_on_arc(rot.R_0, rot.k, rot.phi)
            if min_trace < 1.0 - 2.0 * math.cos(RELATIVE_ANGLE_MARGIN):
                theta = math.acos(max(-1.0, min(1.0, 0.5 * (min_trace - 1.0))))
                raise ValueError(
                    f"{_label(i, wp)}: rpy_r1_deg: the relative orientation R_r^1 reaches an angle of "
                    f"{math.degrees(theta):.3f} deg on the way to this waypoint, within "
                    f"{RELATIVE_ANGLE_MARGIN} rad of a half turn, where the absolute frame (3.2) is ill-defined"
                )
            self._segments.append(segment)
            self._durations.append(float(wp.duration))
            breaks.append(breaks[-1] + float(wp.duration))
            pose = target
        self._breaks = np.array(breaks)
        self._hold_final = _hold(*pose)
        for x in (self._hold_initial, self._hold_final, self._breaks):
            x.flags.writeable = False

        # The segments as one table for the compiled sampler (kernels.reference_sample).
        self._table = np.array([
            kernels.reference_table_row(
                T, seg.p_a0, seg.dp_a, seg.p_r0, seg.dp_r,
                *((rot.R_0, rot.R_0K, rot.R_0K2, rot.phi, rot.w) for rot in (seg.rot_a, seg.rot_r)),
            )
            for T, seg in zip(self._durations, self._segments)
        ]).reshape(-1, kernels.REFERENCE_TABLE_WIDTH)
        self._table.flags.writeable = False
        DeclareReferenceOutputPorts(self, lambda context: self._eval(context.get_time()))

    # Port accessors (Drake's style).
    def get_reference_output_port(self):
        """The stacked reference (36, REFERENCE_SLICES)."""
        return self.GetOutputPort(REFERENCE_PORT)

    def _eval(self, t):
        """The stacked REFERENCE_PORTS vector (36) at time t."""
        out = np.empty(REFERENCE_SIZE)
        kernels.reference_sample(t, self._breaks, self._table, self._hold_initial, self._hold_final, out)
        return out

    def reference_at(self, t: float) -> CooperativeReference:
        """The desired cooperative reference at time t (a pure function of t)."""
        if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)) or not math.isfinite(t):
            raise ValueError(f"t must be a finite number, got {t!r}")
        return reference_from_vectors(unstack_reference(self._eval(float(t))))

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
