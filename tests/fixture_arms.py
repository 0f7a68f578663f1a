"""A small 6-joint test arm (SDF written into a test's tmp_path) and scenes
that pair it with itself or with the project's iiwa, with rotated bases.

The arm: base yaw (z), shoulder and elbow pitch (y), and a spherical wrist
(z, y, z), 0.25 + 0.1 m to the shoulder, a 0.4 m upper arm, a 0.35 m forearm
and 0.12 m to the flange.  `variant` makes the broken models the bad-input
tests need: "prismatic" (joint 3 prismatic), "unactuated" (joint 4 without an
actuator), "floating" (the scene does not weld the base), "five" (joint 6 fixed).
"""

import numpy as np

# (name, parent offset along z of the parent link (m), axis)
_JOINTS = [
    ("j1", 0.25, "0 0 1"),
    ("j2", 0.10, "0 1 0"),
    ("j3", 0.40, "0 1 0"),
    ("j4", 0.20, "0 0 1"),
    ("j5", 0.15, "0 1 0"),
    ("j6", 0.08, "0 0 1"),
]
_MASSES = [4.0, 3.0, 3.0, 2.0, 1.5, 1.0, 0.5]
EFFORT = [150.0, 150.0, 80.0, 30.0, 30.0, 20.0]
LIMIT = 2.9

#: Seeds that hold the default object (X_WO at 0.85 m) in the scenes below: the test arm
#: as arm 1 (on the -x side) and as arm 2 (elbow and wrist bent, sigma_min(J_i) about 0.2).
SEED_6_1 = [-0.1, -0.05, 1.85, 0.0, -1.15, 0.0]
SEED_6_2 = [0.3, 0.15, 1.8, 0.1, -1.2, -0.2]
SEED_IIWA = [0.0, 0.6, 0.0, -1.75, 0.0, 1.0, 0.0]
#: PD gains per joint.
KP_6, KD_6 = [600.0, 600.0, 400.0, 100.0, 100.0, 50.0], [60.0, 60.0, 40.0, 10.0, 10.0, 5.0]
KP_IIWA = [800.0, 800.0, 600.0, 600.0, 300.0, 200.0, 100.0]
KD_IIWA = [100.0, 100.0, 60.0, 60.0, 30.0, 20.0, 10.0]


def _inertial(m, length):
    i = m * (length ** 2 + 0.01) / 12.0
    return (f"<inertial><pose>0 0 {length / 2} 0 0 0</pose><mass>{m}</mass><inertia><ixx>{i}</ixx><ixy>0</ixy>"
            f"<ixz>0</ixz><iyy>{i}</iyy><iyz>0</iyz><izz>{m * 0.002}</izz></inertia></inertial>")


def arm_sdf(variant: str = "") -> str:
    links = ['<link name="link0">' + _inertial(_MASSES[0], 0.2) + "</link>"]
    joints = []
    lengths = [j[1] for j in _JOINTS[1:]] + [0.12]
    for k, (name, offset, axis) in enumerate(_JOINTS):
        parent, child = f"link{k}", f"link{k + 1}"
        links.append(f'<link name="{child}"><pose relative_to="{parent}">0 0 {offset} 0 0 0</pose>'
                     + _inertial(_MASSES[k + 1], lengths[k]) + "</link>")
        kind = "prismatic" if (variant == "prismatic" and k == 2) else "revolute"
        if variant == "five" and k == 5:  # the last joint welded: a 5-joint arm
            joints.append(f'<joint name="{name}" type="fixed"><parent>{parent}</parent><child>{child}</child></joint>')
            continue
        effort = 0.0 if (variant == "unactuated" and k == 3) else EFFORT[k]
        lower, upper = (-0.1, 0.1) if kind == "prismatic" else (-LIMIT, LIMIT)
        joints.append(
            f'<joint name="{name}" type="{kind}"><pose relative_to="{child}"/><parent>{parent}</parent>'
            f"<child>{child}</child><axis><xyz>{axis}</xyz><limit><lower>{lower}</lower><upper>{upper}</upper>"
            f"<effort>{effort}</effort><velocity>3.0</velocity></limit>"
            f"<dynamics><damping>0.0</damping></dynamics></axis>"
            f"<drake:rotor_inertia>2e-5</drake:rotor_inertia><drake:gear_ratio>100.0</drake:gear_ratio></joint>")
    flange = '<frame name="flange" attached_to="link6"><pose relative_to="link6">0 0 0.12 0 0 0</pose></frame>'
    return ('<?xml version="1.0"?><sdf version="1.9" xmlns:drake="http://drake.mit.edu"><model name="arm6">'
            + "".join(links) + "".join(joints) + flange + "</model></sdf>")


def _arm6(name, sdf, X_PC, weld=True, grasp=True):
    out = f"- add_model:\n    name: {name}\n    file: file://{sdf}\n"
    if weld:
        out += (f"- add_weld:\n    parent: world\n    child: {name}::link0\n    X_PC:\n"
                f"      translation: {X_PC[0]}\n      rotation: !Rpy {{ deg: {X_PC[1]} }}\n")
    if grasp:
        # The grasp frame's x axis 50 deg off the flange's z axis (so that holding the object the
        # wrist bends by about 1.2 rad, away from its singularity at j5 = 0): from hand 1 to hand 2.
        rot = "[0.0, 40.0, 180.0]" if X_PC[0][0] > 0 else "[0.0, -40.0, 0.0]"
        out += (f"- add_frame:\n    name: {name}::grasp\n    X_PF:\n      base_frame: {name}::flange\n"
                f"      translation: [0.0, 0.0, 0.03]\n      rotation: !Rpy {{ deg: {rot} }}\n")
    return out


_IIWA_1 = """- add_model:
    name: iiwa_1
    file: package://dualarm_drake/iiwa14.sdf
- add_weld:
    parent: world
    child: iiwa_1::iiwa_link_0
    X_PC:
      translation: [-0.55, 0.02, 0.0]
      rotation: !Rpy { deg: [0.0, 0.0, 8.0] }
- add_frame:
    name: iiwa_1::grasp
    X_PF:
      base_frame: iiwa_1::iiwa_flange
      translation: [0.0, 0.0, 0.05]
      rotation: !Rpy { deg: [0.0, -90.0, 0.0] }
"""

# Rotated bases: arm 2 faces arm 1 (yaw near 180 deg) with a small tilt.
BASE_2 = ([0.62, 0.04, 0.05], [3.0, -2.0, 172.0])
BASE_1 = ([-0.62, -0.03, 0.02], [-2.0, 3.0, 6.0])


def write_scene(tmp_path, kind: str, variant: str = "", **arm_kw) -> str:
    """A scene file in tmp_path: "6+7" (iiwa arm 1 + test arm 2), "6+6" (two
    test arms), with `variant` applied to the test arm(s) (see module docstring)."""
    sdf = tmp_path / f"arm6{variant}.sdf"
    sdf.write_text(arm_sdf(variant))
    weld = variant != "floating"
    if kind == "6+7":
        body = _IIWA_1 + _arm6("arm6_2", sdf, BASE_2, weld=weld, **arm_kw)
    elif kind == "6+6":
        body = _arm6("arm6_1", sdf, BASE_1, weld=weld, **arm_kw) + _arm6("arm6_2", sdf, BASE_2, weld=weld, **arm_kw)
    else:
        raise ValueError(kind)
    scene = tmp_path / f"scene_{kind.replace('+', '_')}{variant}.dmd.yaml"
    scene.write_text("directives:\n" + body)
    return str(scene)


def seeds(kind: str):
    return [list(SEED_IIWA), list(SEED_6_2)] if kind == "6+7" else [list(SEED_6_1), list(SEED_6_2)]


def gains(kind: str):
    if kind == "6+7":
        return KP_IIWA + KP_6, KD_IIWA + KD_6
    return KP_6 * 2, KD_6 * 2


def rpy_matrix(deg):
    r, p, y = np.radians(deg)
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx
