# dual_ur3e.dmd.yaml with both bases turned about their vertical axes, for
# testing frame conventions: arm 1 by 30 deg, arm 2 by 160 deg (= 180 - 20 deg,
# so that the arms still face each other).  The bases stand where they stand
# in dual_ur3e.dmd.yaml, so the arms hold the object at the default X_WO in the
# same posture, with only the shoulder pan angle changed: q1 = -30 deg (arm 1)
# and +20 deg (arm 2) instead of 0, which a base-frame mix-up would not give.
# Tools and grasp frames as in dual_ur3e.dmd.yaml.
directives:
- add_model:
    name: ur3e_1
    file: package://dualarm_drake/ur3e.sdf
- add_weld:
    parent: world
    child: ur3e_1::ur_base_link
    X_PC:
      translation: [-0.42, -0.131, 0.55]
      rotation: !Rpy { deg: [0.0, 0.0, 30.0] }
- add_frame:
    name: ur3e_1::grasp
    X_PF:
      base_frame: ur3e_1::ur_tool0
      translation: [0.0, 0.0, 0.03]
      rotation: !Rpy { deg: [0.0, -90.0, 90.0] }
- add_model:
    name: ur3e_2
    file: package://dualarm_drake/ur3e.sdf
- add_weld:
    parent: world
    child: ur3e_2::ur_base_link
    X_PC:
      translation: [0.42, 0.131, 0.55]
      rotation: !Rpy { deg: [0.0, 0.0, 160.0] }
- add_frame:
    name: ur3e_2::grasp
    X_PF:
      base_frame: ur3e_2::ur_tool0
      translation: [0.0, 0.0, 0.03]
      rotation: !Rpy { deg: [0.0, 90.0, -90.0] }
