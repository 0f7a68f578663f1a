# Rigid transport with the opposing grasp: two iiwa 14 arms on either side of
# the box's y axis, each hand facing the other across it (z_G1 = +y_O,
# z_G2 = -y_O, x axes aligned with x_O): the grasp frames are half a turn apart,
# where the absolute orientation (3.2) is undefined.  No task frames are given,
# so the station chooses them oriented as the object frame at the grasp points
# (X_GiTi = [R_OGi^T, 0]: the chapter's section 3.2, docs/method.md section 1) and says so in a note.
# The arms are placed inline (station.arms), their bases yawed to face the box,
# and the box's centre of mass is off its centre.  The bases stand 0.45 m from
# the box's centre: at 0.55 m arm 1 starts with joint 2 at -0.33 rad and the
# carry takes it through 0, where joints 1 and 3 are coaxial and the elbow's
# sideways motion costs joint 1 a speed of about v / (l sin q2), beyond its
# velocity limit (joint 3 turning back against it).  Closer, joint 2 starts at
# -0.56 rad and stays well away from 0.
name: transport_opposed
description: two iiwa 14 hold a box with opposed hands and carry it 0.17 m, turning it 20 deg (task frames as O)
duration: 4.5
station:
  arms:
  - name: iiwa_1
    file: package://dualarm_drake/iiwa14.sdf
    base: iiwa_link_0
    X_WB:
      translation: [0.0, -0.45, 0.0]
      rotation: !Rpy { deg: [0.0, 0.0, 90.0] }
    flange: iiwa_flange
    X_FG:
      translation: [0.0, 0.0, 0.05]
      rotation: !Rpy { deg: [0.0, 0.0, -90.0] }
  - name: iiwa_2
    file: package://dualarm_drake/iiwa14.sdf
    base: iiwa_link_0
    X_WB:
      translation: [0.0, 0.45, 0.0]
      rotation: !Rpy { deg: [0.0, 0.0, -90.0] }
    flange: iiwa_flange
    X_FG:
      translation: [0.0, 0.0, 0.05]
      rotation: !Rpy { deg: [0.0, 0.0, 90.0] }
  # Both arms leaning back from the box (joint 2 negative), elbows bent.
  q_seeds:
  - [0.0, -0.56, 0.0, -1.79, 0.0, 0.34, 0.0]
  - [0.0, -0.56, 0.0, -1.79, 0.0, 0.34, 0.0]
  object:
    mass: 3.0
    size: [0.2, 0.24, 0.2]
    p_OoOcm_O: [0.03, 0.0, -0.02]
    # The hands on the -y and +y face centres, facing each other.
    X_OG1:
      translation: [0.0, -0.12, 0.0]
      rotation: !Rpy { deg: [-90.0, 0.0, 0.0] }
    X_OG2:
      translation: [0.0, 0.12, 0.0]
      rotation: !Rpy { deg: [90.0, 0.0, 0.0] }
controller:
  mode: filtered
  inertia_feedforward: true
waypoints:
- name: carry
  duration: 3.0
  p_Wa: [0.1, 0.05, 0.98]
  rpy_Wa_deg: [0.0, 0.0, 20.0]
clik:
  null_space_criterion: posture
  k_null: 5.0
