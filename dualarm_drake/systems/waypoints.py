"""Waypoints of the task-space reference: the schema a scenario file fills, its
Drake schema types, their validation and the raw-YAML rule (split from
`reference`, which turns validated waypoints into the motion).

A waypoint gives a segment duration and, optionally, a new absolute pose (p_Wa,
R_Wa, world) and a new relative pose (p_r^a in the absolute frame, R_r^1 in
frame 1); a field left as None keeps the previous value.  An orientation is
given as Drake RollPitchYaw degrees (rpy_Wa_deg, rpy_r1_deg) or as a Drake
schema rotation (R_Wa, R_r1; YAML ``!Rpy {deg: [...]}``, ``!AngleAxis
{angle_deg: ..., axis: [...]}``, ``!Identity {}``), the absolute pose also as
one `schema.Transform` (X_Wa).
"""

import math
import typing
from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np
from pydrake.common import schema
from pydrake.math import RollPitchYaw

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


def waypoint_label(i, wp):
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
        label = waypoint_label(i, wp)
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


def rpy_deg_to_matrix(rpy_deg):
    return RollPitchYaw(np.deg2rad(np.asarray(rpy_deg, dtype=float))).ToRotationMatrix().matrix()


class WaypointPose(NamedTuple):
    """The four cooperative pose variables of a waypoint (docs/method.md section 1)."""

    p_a: np.ndarray  # world
    R_a: np.ndarray  # world
    p_r_a: np.ndarray  # absolute frame
    R_r1: np.ndarray  # frame 1


def waypoint_target(wp, pose):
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
        R_a = rpy_deg_to_matrix(wp.rpy_Wa_deg)
    if wp.R_Wa is not None:
        R_a, field_a = schema_rotation_matrix(wp.R_Wa), "R_Wa"
    if wp.p_r_a is not None:
        p_r_a = np.asarray(wp.p_r_a, dtype=float)
    if wp.rpy_r1_deg is not None:
        R_r1 = rpy_deg_to_matrix(wp.rpy_r1_deg)
    if wp.R_r1 is not None:
        R_r1, field_r = schema_rotation_matrix(wp.R_r1), "R_r1"
    return WaypointPose(p_a, R_a, p_r_a, R_r1), field_a, field_r
