# A mixed pair (J is 12x13): an iiwa 14 (arm 1) and a UR3e (arm 2) facing each
# other across the held object.  The iiwa stands on the floor at x = -0.55 m,
# with its grasp frame as in dual_iiwa.dmd.yaml; the UR3e stands on a 0.55 m
# high pedestal, placed and tooled as arm 2 of dual_ur3e.dmd.yaml, so that
# with the object at the default X_WO (0.85 m up) the UR3e holds it with the
# elbow up and the wrist 2 joint at -pi/2.  Both grasp frames are aligned with
# the object frame when holding it (x from hand 1 to hand 2, z up).
# The held object is added by dualarm_drake.station.
directives:
- add_model:
    name: iiwa_1
    file: package://dualarm_drake/iiwa14.sdf
- add_weld:
    parent: world
    child: iiwa_1::iiwa_link_0
    X_PC:
      translation: [-0.55, 0.0, 0.0]
- add_frame:
    name: iiwa_1::grasp
    X_PF:
      base_frame: iiwa_1::iiwa_flange
      translation: [0.0, 0.0, 0.05]
      rotation: !Rpy { deg: [0.0, -90.0, 0.0] }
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
