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
  # Closed-chain seeds, one per arm (rad): the postures that hold the box at
  # X_WO (for the iiwa: the hold nearest the project's iiwa seed
  # [0, 0.6, 0, -1.75, 0, 1, 0]; for the UR3e: the elbow up, the wrist 2 joint
  # at -pi/2).
  q_seeds:
  - [0.0, -0.2345, 0.0, -1.6002, 0.0, 0.2052, 0.0]  # iiwa_1
  - [0.0, -1.2174, 2.1105, 2.2485, -1.5708, 0.0]  # ur3e_2
controller:
  mode: filtered
  inertia_feedforward: true
  # UR3e gains (joints 1-6 of each UR3e; the iiwa keeps its defaults):
  # kp = w^2 m_ii and kd = 2 w m_ii (w = 25 rad/s, critical damping), rounded,
  # with m_ii the diagonal of the arm's mass matrix plus half the box's inertia
  # reflected through J_WG, at the hold.  The iiwa's (its first six, kp 800..200)
  # make the UR3e's wrist 3 (m_ii = 0.002 kg m^2) oscillate: 110 N m commanded
  # against its 12 N m within a second.
  # Measured with this file on the arms branch (1070ad7, filtered law, 4.5 s):
  # no saturated sample, peak commanded torque 27 % of a UR3e limit (its elbow)
  # and 17 % of an iiwa limit, tracking error 1e-5 m / 3.6e-5 rad, internal
  # force 0.39 N.
  kp: [800.0, 800.0, 600.0, 600.0, 300.0, 200.0, 100.0, 250.0, 250.0, 120.0, 35.0, 25.0, 2.0]
  kd: [100.0, 100.0, 60.0, 60.0, 30.0, 20.0, 10.0, 20.0, 20.0, 10.0, 2.5, 2.0, 0.15]
waypoints:
- name: carry
  duration: 3.0
  p_Wa: [0.03, 0.05, 0.92]
  rpy_Wa_deg: [0.0, 0.0, -15.0]
clik:
  null_space_criterion: posture
  k_null: 5.0
