# An inconsistent set point: the desired relative position is 4 mm shorter
# than the box, which the closed chain cannot reach.  Under the PD law (3.38)
# this builds a steady internal force V# (J^T)# Kp q~ (3.39); under the
# filtered law (3.40) it builds none (3.43).  Compare inconsistent_pd and
# inconsistent_filtered.
name: inconsistent_filtered
description: relative position 4 mm shorter than the object, filtered law
duration: 3.0
controller:
  mode: filtered
waypoints:
- name: shorten
  duration: 1.0
  p_r_a: [0.236, 0.0, 0.0]
