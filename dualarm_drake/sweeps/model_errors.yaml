# Model errors: the controller's object mass estimate (object_mass_factor,
# m^ = factor * m, (3.52)) x its arm gravity model (arm_gravity_factor,
# g^ = factor * g, (3.59)), kinetostatic filter, no force loop.  docs/method.md
# section 5 predicts the internal force at rest: zero for any object-mass error
# (3.53), h_int,ss = -V# (J^T)# (g - g^) for an arm-gravity error (3.59); the
# prediction (h_int_predicted, analysis.rest) is evaluated at each run's final state.
#
# Shipped size: 3 x 4 = 12 runs of 2 s, about 15 s on 2 cores (measured h_int within 2e-5 N of the prediction).
# Full size: object_mass_factor start 0.0, stop 2.0, num 21; arm_gravity_factor
#   start 0.8, stop 1.2, num 21 (441 runs), and duration 3.0 for a tighter rest.
name: model_errors
description: internal force left by object-mass and arm-gravity estimate errors, against (3.53) and (3.59)
scenario: arm_gravity_error
duration: 2.0
variation: grid
parameters:
  - path: controller.object_mass_factor
    values: [0.5, 1.0, 1.5]
  - path: controller.arm_gravity_factor
    values: [0.9, 0.95, 1.0, 1.05]
metrics:
  - internal_force_final_N
  - internal_force_predicted_N
  - internal_force_prediction_error_N
  - h_int_final
  - h_int_predicted
  - absolute_position_error_max_m
  - saturated_samples
plot:
  x: controller.object_mass_factor
  y: controller.arm_gravity_factor
  color: internal_force_final_N
  predicted: internal_force_predicted_N
