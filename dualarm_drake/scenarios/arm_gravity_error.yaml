# Arm-gravity error: the controller's gravity model of the arms is 5 % low
# (g^ = 0.95 g).  The internal force is no longer zero:
# h_int,ss = -V# (J^T)# (g - g^) (3.59).
name: arm_gravity_error
description: controller's arm gravity model 5 % low (3.59)
duration: 3.0
controller:
  mode: filtered
  arm_gravity_factor: 0.95
