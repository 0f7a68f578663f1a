# Rigid transport on two UR3e arms (models/dual_ur3e.dmd.yaml; 6 joints each, so
# J is 12x12, the chapter's square case): carry a 1.5 kg box 0.09 m (sideways
# and up) and turn it -15 deg about the vertical, keeping the grasp.  J has no
# null space, so the CLIK runs (3.20) without a null-space term.
#
# Why these numbers (tests/test_ur3e_scenes.py checks them with a plain Drake
# plant of the scene and h = W# g_o of (3.34)): holding the box still, at the
# start and at 21 poses along the path, no joint needs more than 28 % of UR's
# published effort limit (56/56/28/12/12/12 N m; the largest share is arm 1's
# elbow, 7.9 of 28 N m), a margin of 72 % (29 % with the centre of mass 4 cm
# off-centre); the wrist joints need at most 1.7 N m of their 12 N m.  Along
# the path sigma_min of each arm's 6x6 J_WG stays >= 0.11 (0.117 at the
# start), |sin q5| >= 0.81 (wrist), |sin q3| >= 0.85 (elbow) and the wrist
# point stays >= 0.19 m from the pan axis (shoulder).
#
# The grasp poses are the scene's default ones, the centres of the box's -x and
# +x faces, aligned with the box: X_OG1 = [-0.08, 0, 0], X_OG2 = [0.08, 0, 0].
name: transport_ur3e
description: two UR3e arms carry a 1.5 kg box 0.09 m and turn it -15 deg with the grasp held (square J)
duration: 4.5
station:
  scene_file: package://dualarm_drake/dual_ur3e.dmd.yaml
  object:
    mass: 1.5
    size: [0.16, 0.12, 0.12]
    X_WO:
      translation: [0.0, 0.0, 0.85]
  # Closed-chain seeds, one per arm (rad): the postures that hold the box at
  # X_WO (for a UR3e: the elbow up, the wrist 2 joint at -pi/2).
  q_seeds:
  - [0.0, -1.2174, 2.1105, 2.2485, -1.5708, 0.0]  # ur3e_1
  - [0.0, -1.2174, 2.1105, 2.2485, -1.5708, 0.0]  # ur3e_2
controller:
  mode: filtered
  inertia_feedforward: true
  # UR3e gains (joints 1-6 of each UR3e):
  # kp = w^2 m_ii and kd = 2 w m_ii (w = 25 rad/s, critical damping), rounded,
  # with m_ii the diagonal of the arm's mass matrix plus half the box's inertia
  # reflected through J_WG, at the hold.  The iiwa's (its first six, kp 800..200)
  # make the UR3e's wrist 3 (m_ii = 0.002 kg m^2) oscillate: 110 N m commanded
  # against its 12 N m within a second.
  # Measured with this file on the arms branch (1070ad7, filtered law, 4.5 s):
  # no saturated sample, peak commanded torque 28 % of a limit (arm 1's elbow),
  # tracking error 1e-5 m / 2.5e-5 rad, internal force 0.03 N.
  kp: [250.0, 250.0, 120.0, 35.0, 25.0, 2.0, 250.0, 250.0, 120.0, 35.0, 25.0, 2.0]
  kd: [20.0, 20.0, 10.0, 2.5, 2.0, 0.15, 20.0, 20.0, 10.0, 2.5, 2.0, 0.15]
waypoints:
- name: carry
  duration: 3.0
  p_Wa: [0.03, 0.05, 0.92]
  rpy_Wa_deg: [0.0, 0.0, -15.0]
clik:
  null_space_criterion: none
