"""Waypoint orientations and poses given as Drake schema types
(`pydrake.common.schema.Rotation` variants, `schema.Transform`), beside the
roll-pitch-yaw degrees: loading by yaml_load_typed (Drake's !Rpy / !AngleAxis
tags), the reference they give (against numpy rotations written here), and
clear errors for two forms of one quantity, random or malformed values.
"""

import math
import typing
from dataclasses import dataclass, field

import numpy as np
import pytest
from independent_algebra import Rz, rot_axis, rpy_deg
from pydrake.common import schema
from pydrake.common.yaml import yaml_load, yaml_load_typed
from pydrake.math import RollPitchYaw, RotationMatrix

from dualarm_drake.math.cooperative import CooperativeState
from dualarm_drake.systems.reference import TaskSpaceReference
from dualarm_drake.systems.waypoints import (
    RotationSchema,
    Waypoint,
    check_schema_yaml,
    validate_waypoints,
)


def initial_state():
    R1 = rpy_deg(10.0, 20.0, 30.0)
    return CooperativeState.from_grasp_poses([0.5, 0.2, 0.3], R1, [0.6, -0.2, 0.3], R1 @ rpy_deg(0.0, 0.0, 40.0))


@dataclass
class Plan:
    waypoints: list[Waypoint] = field(default_factory=list)


def load_plan(text):
    return yaml_load_typed(schema=Plan, data=text).waypoints


# --------------------------------------------------------------------------
# loading and the reference they give


def test_yaml_tags_load_as_drake_schema_rotations_and_transforms():
    wps = load_plan("""
waypoints:
  - {name: rpy, duration: 1.0, R_Wa: !Rpy {deg: [10, -30, 120]}}
  - {name: axis, duration: 1.0, R_r1: !AngleAxis {angle_deg: 25, axis: [0, 0, 2]}}
  - {name: pose, duration: 1.0, X_Wa: {translation: [0.4, -0.2, 0.7], rotation: !Rpy {deg: [-40, 15, 60]}}}
  - {name: level, duration: 1.0, R_Wa: !Identity {}}
""")
    assert isinstance(wps[0].R_Wa, schema.Rotation.Rpy) and wps[0].R_r1 is None and wps[0].X_Wa is None
    assert isinstance(wps[1].R_r1, schema.Rotation.AngleAxis)
    assert isinstance(wps[2].X_Wa, schema.Transform)
    assert isinstance(wps[3].R_Wa, schema.Rotation.Identity)
    s0 = initial_state()
    ref = TaskSpaceReference(s0, wps)
    r = ref.reference_at(1.0)
    np.testing.assert_allclose(r.R_ad, rpy_deg(10.0, -30.0, 120.0), rtol=0, atol=1e-14)
    np.testing.assert_allclose(r.R_rd1, s0.R_r1, rtol=0, atol=0)  # not set yet: exactly kept
    r = ref.reference_at(2.0)
    np.testing.assert_allclose(r.R_rd1, rot_axis([0, 0, 1], math.radians(25.0)), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(r.p_ad, s0.p_a)
    r = ref.reference_at(3.0)
    np.testing.assert_allclose(r.p_ad, [0.4, -0.2, 0.7], rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.R_ad, rpy_deg(-40.0, 15.0, 60.0), rtol=0, atol=1e-14)
    np.testing.assert_allclose(ref.reference_at(4.0).R_ad, np.eye(3), rtol=0, atol=1e-15)


def test_schema_rotation_gives_the_same_reference_as_rpy_degrees():
    s0 = initial_state()
    rpy = [Waypoint(duration=1.3, p_Wa=[0.6, 0.1, 0.55], rpy_Wa_deg=[10.0, -30.0, 120.0],
                    rpy_r1_deg=[5.0, 20.0, -35.0])]
    drake = [Waypoint(duration=1.3, p_Wa=[0.6, 0.1, 0.55], R_Wa=schema.Rotation.Rpy(deg=[10.0, -30.0, 120.0]),
                      R_r1=schema.Rotation(RollPitchYaw(np.deg2rad([5.0, 20.0, -35.0]))))]
    a, b = TaskSpaceReference(s0, rpy), TaskSpaceReference(s0, drake)
    for t in np.linspace(-0.1, 1.5, 33):
        ra, rb = a.reference_at(float(t)), b.reference_at(float(t))
        for name in ("p_ad", "R_ad", "v_ad", "p_rd_a", "R_rd1", "pdot_rd_a", "omega_rd1"):
            np.testing.assert_allclose(getattr(rb, name), getattr(ra, name), rtol=0, atol=1e-14, err_msg=name)


def test_angle_axis_turns_about_its_axis():
    s0 = initial_state()
    k = np.array([1.0, 2.0, -0.5])
    ref = TaskSpaceReference(s0, [Waypoint(duration=2.0, R_Wa=schema.Rotation.AngleAxis(angle_deg=50.0, axis=k))])
    R_goal = rot_axis(k, math.radians(50.0))  # absolute: R_Wa itself, not a turn from R_a0
    np.testing.assert_allclose(ref.reference_at(2.0).R_ad, R_goal, rtol=0, atol=1e-14)
    np.testing.assert_allclose(ref.reference_at(2.0).R_rd1, s0.R_r1, rtol=0, atol=0)


def test_transform_without_rotation_means_identity_and_keeps_the_grasp():
    s0 = initial_state()
    ref = TaskSpaceReference(s0, [Waypoint(duration=1.0, X_Wa=schema.Transform(translation=[0.1, 0.2, 0.9]))])
    r = ref.reference_at(1.0)
    np.testing.assert_allclose(r.p_ad, [0.1, 0.2, 0.9], rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.R_ad, np.eye(3), rtol=0, atol=1e-15)
    for t in (0.0, 0.5, 1.0):
        np.testing.assert_array_equal(ref.reference_at(t).p_rd_a, s0.p_r_a)
        np.testing.assert_array_equal(ref.reference_at(t).R_rd1, s0.R_r1)


def test_transform_with_world_base_frame_is_accepted():
    X = schema.Transform(base_frame="world", translation=[0.1, 0.2, 0.9])
    X.rotation = schema.Rotation.Rpy(deg=[0.0, 0.0, 30.0])
    ref = TaskSpaceReference(initial_state(), [Waypoint(duration=1.0, X_Wa=X)])
    np.testing.assert_allclose(ref.reference_at(1.0).R_ad, Rz(math.radians(30.0)), rtol=0, atol=1e-15)


def test_rotation_wrapper_and_variant_are_both_accepted():
    R = rpy_deg(15.0, -25.0, 70.0)
    wrapper = schema.Rotation(RotationMatrix(R))
    variant = schema.Rotation.Rpy(deg=[15.0, -25.0, 70.0])
    for value in (wrapper, variant):
        ref = TaskSpaceReference(initial_state(), [Waypoint(duration=1.0, R_Wa=value)])
        np.testing.assert_allclose(ref.reference_at(1.0).R_ad, R, rtol=0, atol=1e-14)


def test_half_turn_error_names_the_schema_field():
    s = CooperativeState.from_grasp_poses([0.5, 0.2, 0.3], np.eye(3), [0.6, -0.2, 0.3], np.eye(3))
    with pytest.raises(ValueError, match=r"waypoint 0 \('flip'\): R_Wa: .*ambiguous"):
        TaskSpaceReference(s, [Waypoint(duration=1.0, R_Wa=schema.Rotation.AngleAxis(angle_deg=180.0, axis=[0, 0, 1]),
                                        name="flip")])


# --------------------------------------------------------------------------
# bad input


def _rpy(*deg):
    return schema.Rotation.Rpy(deg=list(deg))


def _transform(**kwargs):
    return schema.Transform(**kwargs)


BOTH_FORMS = [
    (dict(rpy_Wa_deg=[0.0, 0.0, 10.0], R_Wa=_rpy(0.0, 0.0, 10.0)), ("rpy_Wa_deg", "R_Wa")),
    (dict(p_Wa=[0.1, 0.2, 0.3], X_Wa=_transform(translation=[0.1, 0.2, 0.3])), ("p_Wa", "X_Wa")),
    (dict(R_Wa=_rpy(0.0, 0.0, 10.0), X_Wa=_transform()), ("R_Wa", "X_Wa")),
    (dict(rpy_Wa_deg=[0.0, 0.0, 10.0], X_Wa=_transform()), ("rpy_Wa_deg", "X_Wa")),
    (dict(rpy_r1_deg=[0.0, 0.0, 10.0], R_r1=_rpy(0.0, 0.0, 10.0)), ("rpy_r1_deg", "R_r1")),
]


@pytest.mark.parametrize("kwargs,fields", BOTH_FORMS)
def test_two_forms_of_one_quantity_are_rejected(kwargs, fields):
    waypoints = [Waypoint(duration=1.0, name="ok"), Waypoint(duration=1.0, name="lift", **kwargs)]
    for call in (lambda: validate_waypoints(waypoints), lambda: TaskSpaceReference(initial_state(), waypoints)):
        with pytest.raises(ValueError) as info:
            call()
        msg = str(info.value)
        assert "waypoint 1" in msg and "'lift'" in msg and "twice" in msg, msg
        assert all(f in msg for f in fields), msg


def _random_translation():
    X = schema.Transform()
    X.translation = schema.UniformVector[3](min=[0.0, 0.0, 0.0], max=[1.0, 1.0, 1.0])
    return X


BAD = [
    (dict(R_Wa=schema.Rotation.Uniform()), "R_Wa", "deterministic"),
    (dict(R_r1=schema.Rotation.Rpy(deg=schema.UniformVector[3](min=[0, 0, 0], max=[1, 1, 1]))), "R_r1",
     "deterministic"),
    (dict(R_Wa=schema.Rotation.AngleAxis(angle_deg=30.0, axis=[0.0, 0.0, 0.0])), "R_Wa", "not a rotation"),
    (dict(R_Wa=_rpy(0.0, math.nan, 0.0)), "R_Wa", "NaN"),
    (dict(R_Wa=[0.0, 0.0, 30.0]), "R_Wa", "schema rotation"),
    (dict(R_r1=RotationMatrix()), "R_r1", "schema rotation"),
    (dict(X_Wa=_transform(base_frame="object")), "X_Wa", "base_frame"),
    (dict(X_Wa=_random_translation()), "X_Wa", "deterministic"),
    (dict(X_Wa=_transform(translation=[0.0, math.inf, 0.0])), "X_Wa", "finite"),
    (dict(X_Wa=_rpy(0.0, 0.0, 0.0)), "X_Wa", "Transform"),
]


@pytest.mark.parametrize("kwargs,field,what", BAD)
def test_bad_schema_value_raises_naming_waypoint_and_field(kwargs, field, what):
    waypoints = [Waypoint(duration=1.0, name="ok"), Waypoint(duration=1.0, name="lift", **kwargs)]
    with pytest.raises(ValueError) as info:
        TaskSpaceReference(initial_state(), waypoints)
    msg = str(info.value)
    assert msg.startswith(f"waypoint 1 ('lift'): {field}: ") and what in msg, msg


def test_random_rotation_from_yaml_is_rejected_not_sampled():
    wps = load_plan("waypoints: [{duration: 1.0, R_Wa: !Uniform {}}]")
    with pytest.raises(ValueError, match=r"waypoint 0: R_Wa: must be deterministic"):
        TaskSpaceReference(initial_state(), wps)


# --------------------------------------------------------------------------
# the raw-YAML rule for a scenario checker


HINTS = typing.get_type_hints(Waypoint)


@pytest.mark.parametrize("text", [
    "!Rpy {deg: [10, -30, 120]}",
    "!AngleAxis {angle_deg: 25, axis: [0, 0, 2]}",
    "!Identity {}",
    "!Rpy {}",
    "null",
])
def test_raw_yaml_rule_accepts_drake_rotations(text):
    raw = yaml_load(data=f"x: {text}")["x"]  # tags kept as "_tag"
    assert check_schema_yaml(raw, HINTS["R_Wa"]) is True
    if raw is not None:  # also when a loader dropped the tag
        assert check_schema_yaml({k: v for k, v in raw.items() if k != "_tag"}, HINTS["R_r1"]) is True


@pytest.mark.parametrize("text,what", [
    ("!Rpy {deg: [10, -30]}", "deg must be a list of 3 numbers"),
    ("!Rpy {deg: [10, .nan, 3]}", "deg[1] must be finite"),
    ("!Rpy {degrees: [1, 2, 3]}", "unknown key(s) ['degrees']"),
    ("!AngleAxis {angle_deg: 25, axis: [0, 0, 0]}", "axis must not be zero"),
    ("!AngleAxis {angle_deg: !Uniform {min: 0, max: 1}, axis: [0, 0, 1]}", "angle_deg must be a number"),
    ("!Rpy {deg: !UniformVector {min: [0, 0, 0], max: [1, 1, 1]}}", "deg must be a list of 3 numbers"),
    ("!Uniform {}", "random rotation"),
    ("!Quaternion {w: 1, x: 0, y: 0, z: 0}", "unknown rotation tag"),
    ("[0, 0, 30]", "expected a rotation"),
])
def test_raw_yaml_rule_rejects_bad_rotations(text, what):
    raw = yaml_load(data=f"x: {text}")["x"]
    with pytest.raises(ValueError) as info:
        check_schema_yaml(raw, HINTS["R_Wa"])
    assert what in str(info.value), str(info.value)


def test_raw_yaml_rule_for_transforms_and_other_types():
    ok = yaml_load(data="x: {base_frame: world, translation: [1, 2, 3], rotation: !Rpy {deg: [0, 0, 30]}}")["x"]
    assert check_schema_yaml(ok, HINTS["X_Wa"]) is True
    assert check_schema_yaml(None, HINTS["X_Wa"]) is True
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['rpy'\]"):
        check_schema_yaml({"translation": [1, 2, 3], "rpy": [0, 0, 1]}, HINTS["X_Wa"])
    with pytest.raises(ValueError, match=r"rotation: deg must be a list of 3 numbers"):
        check_schema_yaml({"rotation": {"_tag": "!Rpy", "deg": [1]}}, HINTS["X_Wa"])
    with pytest.raises(ValueError, match="translation"):
        check_schema_yaml({"translation": [1, 2]}, HINTS["X_Wa"])
    # Not the type of a schema field of Waypoint: the rule does not apply
    # (a plain Transform elsewhere, e.g. the station's object pose, may be random).
    for tp in (float, HINTS["p_Wa"], HINTS["name"], schema.Transform, RotationSchema):
        assert check_schema_yaml([0.0, 1.0, 2.0], tp) is False


def test_scenario_file_with_schema_waypoints_loads(tmp_path):
    from dualarm_drake.app.scenario import load_scenario

    path = tmp_path / "turn.yaml"
    path.write_text("""
name: turn
waypoints:
- name: carry
  duration: 3.0
  p_Wa: [0.0, 0.25, 0.95]
  R_Wa: !AngleAxis {angle_deg: 30, axis: [0, 0, 1]}
- name: squeeze
  duration: 1.0
  R_r1: !Identity {}
""")
    wps = load_scenario(str(path)).waypoints
    assert isinstance(wps[0].R_Wa, schema.Rotation.AngleAxis) and wps[0].R_Wa.angle_deg == 30.0
    assert isinstance(wps[1].R_r1, schema.Rotation.Identity) and wps[1].R_Wa is None
