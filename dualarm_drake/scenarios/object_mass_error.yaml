# Object-mass error: the controller believes the box weighs half what it
# does (g^_o = 0.5 g_o in (3.52)).  The equilibrium moves so that
# W (J^T)# Kp q~_ss = g_o - g^_o, and the internal force stays zero (3.53).
name: object_mass_error
description: controller's object mass estimate 50 % of the true mass (3.52)-(3.53)
duration: 3.0
controller:
  mode: filtered
  object_mass_factor: 0.5
