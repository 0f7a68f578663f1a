# Two UR3e arms facing each other across the held object (the chapter's square
# case: 6 joints per arm, J is 12x12).  The bases stand on a 0.55 m high table,
# 0.84 m apart along world x and offset sideways by -+0.131 m (the UR3e's
# shoulder-to-wrist offset, d4 of its DH table), so that with the object at
# the default X_WO (0.85 m up, between the arms) each arm holds it with the
# shoulder pan at 0, the elbow up (q3 = 2.11 rad), the wrist 2 joint at
# -pi/2 (as far as it gets from the wrist singularity q5 = 0) and the wrist
# centre 0.22 m from the pan axis (shoulder singularity at 0).
# Arm 2's base is turned 180 deg about z so that the two arms mirror each other.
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
      rotation: !Rpy { deg: [0.0, 0.0, 180.0] }
- add_frame:
    name: ur3e_2::grasp
    X_PF:
      base_frame: ur3e_2::ur_tool0
      translation: [0.0, 0.0, 0.03]
      rotation: !Rpy { deg: [0.0, 90.0, -90.0] }
