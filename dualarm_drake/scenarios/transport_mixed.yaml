# Rigid transport on a mixed pair (models/iiwa_ur3e.dmd.yaml: an iiwa 14 as arm
# 1 and a UR3e as arm 2; J is 12x13): the same box and motion as
# transport_ur3e, carried 0.09 m and turned -15 deg with the grasp held.  The
# one-dimensional null space (the iiwa's redundancy) is held at the start
# posture.
#
# Why these numbers (tests/test_ur3e_scenes.py checks them with a plain Drake
# plant of the scene and h = W# g_o of (3.34)): holding the box still, at the
# start and at 21 poses along the path, the UR3e needs at most 28 % of UR's
# published effort limits (its elbow, 7.6 of 28 N m; margin 72 %; wrists at
# most 1.7 N m of 12 N m) and the iiwa at most 17 % of its own (joint 4,
# 28.5 of 176 N m); sigma_min of the UR3e's 6x6 J_WG stays >= 0.11
# (|sin q5| >= 0.96, |sin q3| >= 0.85, wrist point >= 0.19 m from the pan
# axis) and that of the iiwa's 6x7 J_WG >= 0.074.
#
# Closed-chain seeds, one per arm (rad):
#   iiwa_1: [0.0, 0.6, 0.0, -1.75, 0.0, 1.0, 0.0]   (the project's iiwa seed; the
#           hold at X_WO nearest it is [0, -0.2345, 0, -1.6002, 0, 0.2052, 0])
#   ur3e_2: [0.3491, -1.2174, 2.1105, 2.2485, -1.5708, 0.0]
# The grasp poses are the scene's default ones, the centres of the box's -x and
# +x faces, aligned with the box: X_OG1 = [-0.08, 0, 0], X_OG2 = [0.08, 0, 0].
name: transport_mixed
description: an iiwa 14 and a UR3e carry a 1.5 kg box 0.09 m and turn it -15 deg with the grasp held (J 12x13)
duration: 4.5
station:
  scene_file: package://dualarm_drake/iiwa_ur3e.dmd.yaml
  object:
    mass: 1.5
    size: [0.16, 0.12, 0.12]
    X_WO:
      translation: [0.0, 0.0, 0.85]
controller:
  mode: filtered
  inertia_feedforward: true
waypoints:
- name: carry
  duration: 3.0
  p_Wa: [0.03, 0.05, 0.92]
  rpy_Wa_deg: [0.0, 0.0, -15.0]
clik:
  null_space_criterion: posture
  k_null: 5.0
