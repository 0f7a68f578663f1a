"""SDFormat text of a serial arm's elements, shared by the model generators
(model_generation for the iiwa 14, ur3e_model for the UR3e): one writer per
element, so that both models are written the same way; and the reader of
their parameter tables."""

import json
from pathlib import Path


def read_table(path: Path, robot: str, keys, links, joints) -> dict:
    """A robot's parameter table (JSON), checked for the top-level `keys` and
    for every link and joint the model is built from; errors name the field."""
    try:
        params = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{robot} parameter table not found: {path}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{robot} parameter table {path} is not valid JSON: {e}") from None
    for key in keys:
        if key not in params:
            raise ValueError(f"{robot} parameter table {path} lacks the field '{key}'")
    for section, names in (("links", links), ("joints", joints)):
        for name in names:
            if name not in params[section]:
                raise ValueError(f"{robot} parameter table {path} lacks {section}.{name}")
    return params


def vec(values) -> str:
    """Numbers as SDFormat writes a vector: space-separated, exact (repr of float)."""
    return " ".join(repr(float(x)) for x in values)


def header(model: str, comment: list[str]) -> list[str]:
    """The XML declaration, a comment (its lines as given) and the opening tags."""
    return ['<?xml version="1.0"?>', *comment, '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">',
            f'  <model name="{model}">']


def footer() -> list[str]:
    return ["  </model>", "</sdf>", ""]


def link(name: str, joint: dict | None, mass, com, com_rpy_text: str, inertia, visuals: list[str]) -> list[str]:
    """A link placed by the joint that moves it (parent, xyz, rpy), with its
    inertia [ixx, iyy, izz, ixy, ixz, iyz] about the centre of mass `com`
    (SDFormat's inertial pose: `com` and the rotation `com_rpy_text`)."""
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    lines = [f'  <link name="{name}">']
    if joint is not None:
        lines.append(f'    <pose relative_to="{joint["parent"]}">{vec(joint["xyz"])} {vec(joint["rpy"])}</pose>')
    lines.append(
        f"""    <inertial>
      <pose>{vec(com)} {com_rpy_text}</pose>
      <mass>{float(mass)!r}</mass>
      <inertia><ixx>{ixx!r}</ixx><ixy>{ixy!r}</ixy><ixz>{ixz!r}</ixz><iyy>{iyy!r}</iyy><iyz>{iyz!r}</iyz><izz>{izz!r}</izz></inertia>
    </inertial>"""
    )
    lines.extend(visuals)
    lines.append("  </link>")
    return lines


def visual_cylinder(link_name: str, k: int, xyz, rpy, radius, length, colour: str) -> str:
    """Visual k of a link: a cylinder (its axis along z of its pose)."""
    return f"""    <visual name="{link_name}_visual_{k}">
      <pose>{vec(xyz)} {vec(rpy)}</pose>
      <geometry><cylinder><radius>{radius!r}</radius><length>{length!r}</length></cylinder></geometry>
      <material><diffuse>{colour}</diffuse></material>
    </visual>"""


def revolute_joint(name: str, j: dict, limit_extra: tuple = (), dynamics: str = "<damping>0.0</damping>",
                   extra: tuple = ()) -> str:
    """A revolute joint (parent, child, axis, position/effort/velocity limits);
    `limit_extra` lines go inside <limit>, `extra` lines after <axis>."""
    limit = "".join(f"\n        {line}" for line in limit_extra)
    tail = "".join(f"\n    {line}" for line in extra)
    return f"""  <joint name="{name}" type="revolute">
    <parent>{j["parent"]}</parent>
    <child>{j["child"]}</child>
    <axis>
      <xyz>{vec(j["axis"])}</xyz>
      <limit>
        <lower>{float(j["lower"])!r}</lower>
        <upper>{float(j["upper"])!r}</upper>
        <effort>{float(j["effort"])!r}</effort>
        <velocity>{float(j["velocity"])!r}</velocity>{limit}
      </limit>
      <dynamics>{dynamics}</dynamics>
    </axis>{tail}
  </joint>"""


def frame(name: str, attached_to: str, pose_text: str) -> str:
    """A frame fixed in `attached_to` at `pose_text` (x y z roll pitch yaw)."""
    return f"""  <frame name="{name}" attached_to="{attached_to}">
    <pose relative_to="{attached_to}">{pose_text}</pose>
  </frame>"""
