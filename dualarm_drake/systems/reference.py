"""Task-space reference generator: the desired cooperative trajectory of
docs/method.md section 3 ((3.24)-(3.28)) as a Drake source system.  (Over 500
lines because the waypoint schema, its Drake schema types, their validation
and the raw-YAML rule, stays with the one system it configures.)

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
import typing
from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np
from pydrake.common import schema
from pydrake.math import RollPitchYaw, RotationMatrix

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

#: A desired relative orientation R_r^1 whose angle comes closer than this (rad)
#: to a half turn anywhere along a segment is rejected: the absolute frame of
#: (3.2) jumps there (see `cooperative.relative_rotation_axis_angle`), so a
#: controller tracking it would see its own R_a flip.
RELATIVE_ANGLE_MARGIN = 1e-2

#: A segment that turns by more than pi - SEGMENT_ANGLE_MARGIN between two
#: waypoints is rejected: at a half turn the rotation axis (k or -k), hence the
#: path, is ambiguous.  Such a turn needs an intermediate waypoint.
SEGMENT_ANGLE_MARGIN = 1e-2

#: Drake's YAML schema of one rotation: the type of `schema.Transform`'s
#: "rotation" field, one of schema.Rotation.Identity, .Rpy, .AngleAxis,
#: .Uniform (YAML tags !Identity, !Rpy, !AngleAxis, !Uniform).  A reference is
#: deterministic, so a random one (!Uniform, or a distribution inside !Rpy /
#: !AngleAxis) is rejected by `validate_waypoints`.
RotationSchema = {f.name: f.type for f in schema.Rotation.__fields__}["value"]
_ROTATION_VARIANTS = typing.get_args(RotationSchema)


@dataclass
class Waypoint:
    """One segment of a `TaskSpaceReference`; loadable with
    ``pydrake.common.yaml.yaml_load_typed``.

    duration: time (s) from the previous waypoint (or the start) to this one,
        > 0 (the NaN default makes a missing value fail validation).
    p_Wa: absolute position p_a (3, world, m).
    rpy_Wa_deg / R_Wa: absolute orientation R_a (world) as Drake RollPitchYaw
        degrees, or as a Drake schema rotation (`RotationSchema`, e.g.
        ``!AngleAxis {angle_deg: 30, axis: [0, 0, 1]}``).
    X_Wa: the whole absolute pose as a `schema.Transform` (base_frame unset or
        "world"); as in Drake, a missing translation / rotation means zero /
        identity, not "keep".
    p_r_a: relative position p_r^a (3, absolute frame, m).
    rpy_r1_deg / R_r1: relative orientation R_r^1 (frame 1), as above.
    name: label used in error messages.
    None keeps the previous value; each quantity is given in at most one form.
    """

    duration: float = math.nan
    p_Wa: Optional[list[float]] = None
    rpy_Wa_deg: Optional[list[float]] = None
    p_r_a: Optional[list[float]] = None
    rpy_r1_deg: Optional[list[float]] = None
    name: str = ""
    R_Wa: Optional[RotationSchema] = None
    R_r1: Optional[RotationSchema] = None
    X_Wa: Optional[schema.Transform] = None


_VECTOR_FIELDS = ("p_Wa", "rpy_Wa_deg", "p_r_a", "rpy_r1_deg")
# The forms of each quantity a waypoint may set; at most one may be given.
_FORMS = {
    "absolute position": ("p_Wa", "X_Wa"),
    "absolute orientation": ("rpy_Wa_deg", "R_Wa", "X_Wa"),
    "relative orientation": ("rpy_r1_deg", "R_r1"),
}


def _label(i, wp):
    name = getattr(wp, "name", "")
    return f"waypoint {i}" + (f" ({name!r})" if name else "")


def _checked_rotation(R, what):
    """R (3x3) if it is a finite rotation matrix, else ValueError."""
    R = np.asarray(R, dtype=float)
    if not np.isfinite(R).all() or np.abs(R.T @ R - np.eye(3)).max() > 1e-9 or np.linalg.det(R) < 0.0:
        raise ValueError(f"{what} is not a rotation (an AngleAxis with a zero axis?): {R.tolist()}")
    return R


def schema_rotation_matrix(value) -> np.ndarray:
    """The 3x3 matrix of a deterministic Drake schema rotation: a
    `schema.Rotation` or one of its variants (`RotationSchema`).  Raises
    ValueError for anything else, a random rotation, non-finite angles or a
    zero axis."""
    if isinstance(value, _ROTATION_VARIANTS):
        value = schema.Rotation(value=value)
    if not isinstance(value, schema.Rotation):
        raise ValueError(f"expected a Drake schema rotation (!Rpy, !AngleAxis, !Identity), got {value!r}")
    if not value.IsDeterministic():
        raise ValueError(f"must be deterministic (a reference is no random draw), got {value!r}")
    try:
        R = value.GetDeterministicValue().matrix()
    except RuntimeError as e:  # e.g. NaN angles
        raise ValueError(f"{value!r}: {e}") from None
    return _checked_rotation(R, repr(value))


def schema_transform_pose(value) -> tuple:
    """(p (3), R (3x3)) of a deterministic `schema.Transform` whose base_frame
    is unset or "world"; ValueError otherwise."""
    if not isinstance(value, schema.Transform):
        raise ValueError(f"expected a Drake schema Transform, got {value!r}")
    if value.base_frame not in (None, "world"):
        raise ValueError(f"base_frame must be unset or 'world', got {value.base_frame!r}")
    if not value.IsDeterministic():
        raise ValueError(f"must be deterministic (a reference is no random draw), got {value!r}")
    try:
        X = value.GetDeterministicValue()
    except RuntimeError as e:
        raise ValueError(f"{value!r}: {e}") from None
    p = np.asarray(X.translation(), dtype=float)
    if not np.isfinite(p).all():
        raise ValueError(f"translation must be finite, got {p.tolist()}")
    return p, _checked_rotation(X.rotation().matrix(), repr(value))


def validate_waypoints(waypoints):
    """Raises ValueError, naming the waypoint (index and name) and the field,
    unless every waypoint has a finite duration > 0, each vector field is None
    or 3 finite numbers, each schema field is None or a deterministic Drake
    schema value, and no quantity is given in two forms."""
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
        for field, convert in (("R_Wa", schema_rotation_matrix), ("R_r1", schema_rotation_matrix),
                               ("X_Wa", schema_transform_pose)):
            if getattr(wp, field) is not None:
                try:
                    convert(getattr(wp, field))
                except ValueError as e:
                    raise ValueError(f"{label}: {field}: {e}") from None
        for quantity, forms in _FORMS.items():
            given = [f for f in forms if getattr(wp, f) is not None]
            if len(given) > 1:
                raise ValueError(f"{label}: gives the {quantity} twice ({' and '.join(given)}); "
                                 f"give one of {', '.join(forms)}")


# The raw-YAML forms of a schema rotation: tag -> the fields it takes.
_ROTATION_YAML_FORMS = {"Identity": (), "Rpy": ("deg",), "AngleAxis": ("angle_deg", "axis")}
_TRANSFORM_YAML_FIELDS = ("base_frame", "translation", "rotation")


def _yaml_number(x, what):
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ValueError(f"{what} must be a number (a reference is deterministic), got {x!r}")
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {x!r}")
    return x


def _yaml_vector3(x, what):
    if not isinstance(x, list) or len(x) != 3:
        raise ValueError(f"{what} must be a list of 3 numbers (a reference is deterministic), got {x!r}")
    return [_yaml_number(v, f"{what}[{i}]") for i, v in enumerate(x)]


def _check_rotation_yaml(value):
    forms = "!Rpy {deg: [r, p, y]}, !AngleAxis {angle_deg: a, axis: [x, y, z]} or !Identity {}"
    if not isinstance(value, dict):
        raise ValueError(f"expected a rotation, {forms}; got {value!r}")
    keys = set(value) - {"_tag"}
    if "_tag" in value:
        form = str(value["_tag"]).lstrip("!")
        if form == "Uniform":
            raise ValueError("!Uniform is a random rotation; a reference must be deterministic")
        if form not in _ROTATION_YAML_FORMS:
            raise ValueError(f"unknown rotation tag {value['_tag']!r}; expected {forms}")
    else:  # the tag was dropped by the loader: tell the form by its keys
        fitting = [f for f, fields in _ROTATION_YAML_FORMS.items() if keys <= set(fields)]
        if not fitting:
            raise ValueError(f"keys {sorted(keys)} fit no rotation form; expected {forms}")
        form = fitting[0]
    unknown = sorted(keys - set(_ROTATION_YAML_FORMS[form]))
    if unknown:
        raise ValueError(f"!{form} takes {list(_ROTATION_YAML_FORMS[form])}, got unknown key(s) {unknown}")
    if "deg" in value:
        _yaml_vector3(value["deg"], "deg")
    if "angle_deg" in value:
        _yaml_number(value["angle_deg"], "angle_deg")
    if "axis" in value and not any(_yaml_vector3(value["axis"], "axis")):
        raise ValueError("axis must not be zero")


def _check_transform_yaml(value):
    if not isinstance(value, dict) or "_tag" in value:
        raise ValueError(f"expected a Transform mapping {{translation: [x, y, z], rotation: !Rpy {{deg: [...]}}}}, "
                         f"got {value!r}")
    unknown = sorted(set(value) - set(_TRANSFORM_YAML_FIELDS))
    if unknown:
        raise ValueError(f"unknown key(s) {unknown}; a Transform takes {list(_TRANSFORM_YAML_FIELDS)}")
    if value.get("base_frame") is not None and not isinstance(value["base_frame"], str):
        raise ValueError(f"base_frame must be a frame name, got {value['base_frame']!r}")
    if "translation" in value:
        _yaml_vector3(value["translation"], "translation")
    if "rotation" in value:
        try:
            _check_rotation_yaml(value["rotation"])
        except ValueError as e:
            raise ValueError(f"rotation: {e}") from None


def check_schema_yaml(value, tp) -> bool:
    """A rule for a raw-YAML checker (such as app/scenario.py's `_check`) for
    the types of Waypoint's Drake schema fields: Optional[RotationSchema]
    (R_Wa, R_r1) and Optional[schema.Transform] (X_Wa).

    Returns False when `tp` is neither (the checker goes on with its own
    rules; a plain schema.Transform elsewhere, e.g. a station pose that may be
    random, is not judged here) and True when `value` fits; otherwise raises
    ValueError saying what is wrong (the checker prefixes the path).  `value` is raw YAML: mappings,
    lists and scalars, a tag (!Rpy, ...) kept as the key "_tag" (as
    `pydrake.common.yaml.yaml_load` keeps it) or dropped (then the form is
    told by the keys).  Only deterministic values fit: a reference is no
    random draw."""
    check = {Optional[RotationSchema]: _check_rotation_yaml, Optional[schema.Transform]: _check_transform_yaml}.get(tp)
    if check is None:
        return False
    if value is not None:
        check(value)
    return True


def _rpy_deg_to_matrix(rpy_deg):
    return RollPitchYaw(np.deg2rad(np.asarray(rpy_deg, dtype=float))).ToRotationMatrix().matrix()


class _Pose(NamedTuple):
    """The four cooperative pose variables of a waypoint (docs/method.md section 1)."""

    p_a: np.ndarray  # world
    R_a: np.ndarray  # world
    p_r_a: np.ndarray  # absolute frame
    R_r1: np.ndarray  # frame 1


def _target(wp, pose):
    """The pose a waypoint asks for (None keeps the previous value), and the
    field that gave each orientation (for error messages)."""
    p_a, R_a, p_r_a, R_r1 = pose
    field_a, field_r = "rpy_Wa_deg", "rpy_r1_deg"
    if wp.X_Wa is not None:
        p_a, R_a = schema_transform_pose(wp.X_Wa)
        field_a = "X_Wa"
    if wp.p_Wa is not None:
        p_a = np.asarray(wp.p_Wa, dtype=float)
    if wp.rpy_Wa_deg is not None:
        R_a = _rpy_deg_to_matrix(wp.rpy_Wa_deg)
    if wp.R_Wa is not None:
        R_a, field_a = schema_rotation_matrix(wp.R_Wa), "R_Wa"
    if wp.p_r_a is not None:
        p_r_a = np.asarray(wp.p_r_a, dtype=float)
    if wp.rpy_r1_deg is not None:
        R_r1 = _rpy_deg_to_matrix(wp.rpy_r1_deg)
    if wp.R_r1 is not None:
        R_r1, field_r = schema_rotation_matrix(wp.R_r1), "R_r1"
    return _Pose(p_a, R_a, p_r_a, R_r1), field_a, field_r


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

        pose = initial_pose = _Pose(
            np.array(initial.p_a), np.array(initial.R_a), np.array(initial.p_r_a), np.array(initial.R_r1)
        )
        breaks = [self._start_time]
        segments = np.zeros(len(waypoints), dtype=SEGMENT)
        for i, wp in enumerate(waypoints):
            target, field_a, field_r = _target(wp, pose)
            k_a, phi_a = _axis_angle(pose.R_a, target.R_a)
            k_r, phi_r = _axis_angle(pose.R_r1, target.R_r1)
            for field, phi in ((field_a, phi_a), (field_r, phi_r)):
                if phi > math.pi - SEGMENT_ANGLE_MARGIN:
                    raise ValueError(
                        f"{_label(i, wp)}: {field}: the orientation turns by {math.degrees(phi):.3f} deg "
                        f"from the previous waypoint, within {SEGMENT_ANGLE_MARGIN} rad of a half turn, where the "
                        "direction of the turn is ambiguous; add an intermediate waypoint"
                    )
            # trace(R) = 1 + 2 cos(theta); reject theta > pi - margin along the arc.
            min_trace = _min_trace_on_arc(pose.R_r1, k_r, phi_r)
            if min_trace < 1.0 - 2.0 * math.cos(RELATIVE_ANGLE_MARGIN):
                theta = math.acos(max(-1.0, min(1.0, 0.5 * (min_trace - 1.0))))
                raise ValueError(
                    f"{_label(i, wp)}: {field_r}: the relative orientation R_r^1 reaches an angle of "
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
