# An asymmetric scene for testing frame conventions: the bases are yawed away
# from facing each other, one is raised and tilted, and the tools differ.
directives:
- add_model:
    name: iiwa_1
    file: package://dualarm_drake/iiwa14.sdf
- add_weld:
    parent: world
    child: iiwa_1::iiwa_link_0
    X_PC:
      translation: [-0.5, -0.15, 0.0]
      rotation: !Rpy { deg: [0.0, 0.0, 35.0] }
- add_frame:
    name: iiwa_1::grasp
    X_PF:
      base_frame: iiwa_1::iiwa_flange
      translation: [0.0, 0.0, 0.04]
      rotation: !Rpy { deg: [0.0, -90.0, 0.0] }
- add_model:
    name: iiwa_2
    file: package://dualarm_drake/iiwa14.sdf
- add_weld:
    parent: world
    child: iiwa_2::iiwa_link_0
    X_PC:
      translation: [0.55, 0.1, 0.1]
      rotation: !Rpy { deg: [4.0, -3.0, 160.0] }
- add_frame:
    name: iiwa_2::grasp
    X_PF:
      base_frame: iiwa_2::iiwa_flange
      translation: [0.0, 0.0, 0.07]
      rotation: !Rpy { deg: [90.0, 60.0, -90.0] }
