# Monte Carlo over the fault settings (diagram/faults.py) on the squeeze scenario
# (force loop (3.61), K_F = 0.5, 20 N squeeze): hand 1's wrist F/T sensor gets a
# random bias and random noise on its x force, and the controller's estimate of
# the object's centre of mass a random error along x.  docs/method.md ("Faults")
# predicts the steady internal-force offset of a bias b, -K_F/(1 + K_F) V# b
# (|b_x|/6 here: V# halves f1_x into f_int,x, K_F/(1 + K_F) = 1/3), a noise
# sigma through V# and the loop, and no internal force from the COM error (3.53).
#
# Shipped size: 24 samples of 1 s, about 30 s on 2 cores.  Full size: samples 1000.
name: fault_monte_carlo
description: wrist F/T bias and noise and an object-COM estimate error drawn at random on the squeeze force loop
scenario: squeeze
duration: 1.0
variation: random
samples: 24
seed: 7
parameters:
  - path: faults.wrist_bias[0]
    low: -5.0
    high: 5.0
  - path: faults.wrist_noise_sigma[0]
    low: 0.0
    high: 2.0
  - path: faults.object_com_error[0]
    low: -0.02
    high: 0.02
metrics:
  - internal_force_error_final_N
  - internal_force_max_N
  - saturated_samples
  - absolute_position_error_max_m
plot:
  color: internal_force_error_final_N
