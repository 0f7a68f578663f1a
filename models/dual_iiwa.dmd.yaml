# The default dual-arm scene: two iiwa 14 arms facing each other, bases 1.1 m
# apart on the world x axis, each with a grasp frame 5 cm beyond its flange
# (a rigid tool).  The grasp frames are turned so that, holding the object,
# both are aligned with the object frame (x from hand 1 to hand 2, z up):
# the relative orientation R_r^1 is then the identity, far from the half-angle
# singularity of (3.2) at theta = pi that two facing flange frames would have.
# The held object is added by dualarm_drake.station from the scenario's object
# settings, because its mass and centre of mass are inputs.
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
    name: iiwa_2
    file: package://dualarm_drake/iiwa14.sdf
- add_weld:
    parent: world
    child: iiwa_2::iiwa_link_0
    X_PC:
      translation: [0.55, 0.0, 0.0]
      rotation: !Rpy { deg: [0.0, 0.0, 180.0] }
- add_frame:
    name: iiwa_2::grasp
    X_PF:
      base_frame: iiwa_2::iiwa_flange
      translation: [0.0, 0.0, 0.05]
      rotation: !Rpy { deg: [90.0, 90.0, -90.0] }
