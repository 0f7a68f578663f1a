"""What theory predicts for the injected faults (docs/method.md, what the force loop
predicts); `dualarm stress` and the fault tests compare runs with these.

The force channel on a rigid grasp (docs/method.md section 5): the torque
J^T V x of tick k produces the internal force V x within the plant step, and the
controller sees it at tick k + 1 + d (d: the wrist delay or the actuation delay,
in steps), through h_f[k] = a h_f[k-1] + (1 - a) V# h[k] and
x[k] = h_int,d + K_F (h_int,d - h_f[k]) (3.60), (3.61).  So, per component,

  h_f[k] = a h_f[k-1] + (1 - a) (c - K_F h_f[k-1-d] + n[k])

with c a constant and n the reading's noise through V#, and the characteristic
polynomial z^(d+1) - a z^d + (1 - a) K_F.
"""

import numpy as np

from dualarm_drake.math.grasp import internal_force_basis_dual_closed_form


def force_loop_polynomial(k_f: float, a: float, delay_steps: int) -> np.ndarray:
    """Coefficients (highest power first) of z^(d+1) - a z^d + (1 - a) K_F."""
    p = np.zeros(delay_steps + 2)
    p[0], p[1] = 1.0, -a
    p[-1] += (1.0 - a) * k_f
    return p


def force_loop_spectral_radius(k_f: float, a: float, delay_steps: int) -> float:
    return float(np.max(np.abs(np.roots(force_loop_polynomial(k_f, a, delay_steps)))))


def force_loop_bound(a: float, delay_steps: int, k_max: float = 1e3, tol: float = 1e-10) -> float:
    """The largest K_F >= 0 with every root of the polynomial inside the unit circle
    (bisection on the spectral radius: the stable gains form one interval from K_F = 0,
    where the roots are a and 0)."""
    lo, hi = 0.0, k_max
    if force_loop_spectral_radius(hi, a, delay_steps) < 1.0:
        return float("inf")
    while hi - lo > tol * max(1.0, hi):
        mid = 0.5 * (lo + hi)
        if force_loop_spectral_radius(mid, a, delay_steps) < 1.0:
            lo = mid
        else:
            hi = mid
    return lo


def bias_offset(V_dual: np.ndarray, bias: np.ndarray, k_f: float, force_loop: bool, integral: bool) -> np.ndarray:
    """Steady offset of the true internal force from h_int,d under a constant wrist
    bias b (12): the loop regulates the biased reading h_f = h_int + V# b, so
    h_int = h_int,d + K_F (h_int,d - h_int - V# b) gives -K_F/(1 + K_F) V# b; with the
    integral term h_f = h_int,d, i.e. -V# b; without the force loop 0 (the reading is not used)."""
    vb = V_dual @ np.asarray(bias, dtype=float)
    if not force_loop:
        return np.zeros(6)
    if integral:
        return -vb
    return -k_f / (1.0 + k_f) * vb


def noise_sigmas(V_dual: np.ndarray, sigma: np.ndarray, k_f: float, a: float, force_loop: bool):
    """(sigma of V# n, sigma of h_f, sigma of the true h_int) per component (6 each)
    for white reading noise of sigma (12) per axis, at zero delay:
      V# n:   sqrt(diag(V# Sigma V#^T)),  Sigma = diag(sigma^2)
      h_f:    (1 - a) sigma_Vn / sqrt(1 - lambda^2),  lambda = a - (1 - a) K_F
              (K_F = 0: the filter's reduction sqrt((1 - a)/(1 + a)))
      h_int:  K_F sigma_hf (the loop feeds h_f back through K_F); 0 without the loop."""
    Sigma = np.diag(np.asarray(sigma, dtype=float) ** 2)
    s_vn = np.sqrt(np.diag(V_dual @ Sigma @ V_dual.T))
    lam = a - (1.0 - a) * (k_f if force_loop else 0.0)
    s_hf = (1.0 - a) * s_vn / np.sqrt(1.0 - lam ** 2)
    s_true = (k_f * s_hf) if force_loop else np.zeros(6)
    return s_vn, s_hf, s_true


def grasp_V_dual(p_W1, p_W2) -> np.ndarray:
    """V# (3.60) at the grasp points."""
    return internal_force_basis_dual_closed_form(p_W1, p_W2)
