# Two UR3e arms facing each other across the held object (the chapter's square
# case: 6 joints per arm, J is 12x12).  The bases stand on a 0.55 m high table,
# 0.84 m apart along world x and offset sideways by -+0.131 m (the UR3e's
# shoulder-to-wrist offset, d4 of its DH table), so that with the object at
# the default X_WO (0.85 m up, between the arms) each arm holds it with the
# elbow up (q3 = 2.11 rad), the wrist 2 joint at -pi/2 (as far as it gets
# from the wrist singularity q5 = 0) and the wrist point 0.22 m from the pan
# axis (the shoulder singularity is at 0).
# The bases are turned about their vertical axes (arm 1 by 30 deg, arm 2 by
# 160 deg = 180 - 20 deg, so that the arms face each other): that changes only
# the shoulder pan angle of the hold (q1 = -30 deg and +20 deg), and keeps q1
# away from 0 so that a base-frame mix-up shows.
# Each grasp frame sits 3 cm beyond the tool flange (ur_tool0, a short rigid
# tool) and is turned so that, holding the object, it is aligned with the
# object frame (x from hand 1 to hand 2, z up), as in dual_iiwa.dmd.yaml, with
# the wrist 3 joint at 0.  The held object is added by dualarm_drake.station.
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
