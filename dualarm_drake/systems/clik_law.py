"""The CLIK law (3.20) with damped least squares, written once and compiled.

One CLIK step at q_d = q (docs/method.md section 3):

  qdot = J# (v_d + K e) + (I - J# J) qdot_0                               (3.20)

  J        task Jacobian [J_a; J_r] (12 x n, n = n1 + n2) of (3.17), (3.19)
  e        task error [e_a; e_r] (12) of (3.24), (3.25)
  v_d      desired task twist [v_ad; v_rd] (12) of (3.27), (3.28), with the
           omega_a of (3.28) either omega_ad ("desired") or the previous
           step's (J_a qdot)[3:] ("previous")
  K        diagonal gain (12)
  J#       damped least-squares inverse J^T (J J^T + lambda^2 I)^-1, with
           lambda^2 = `damping_lambda2`(sigma_min(J)): 0 at and above
           sigma_threshold (then J# is the pseudo-inverse of the full-row-rank
           J), (1 - (sigma_min/sigma_threshold)^2) lambda_max^2 below it
  qdot_0   null-space velocity, qdot_0 = gain * (target - q) elementwise
           (`NullSpaceAttractor`, chosen by criterion at construction)

Because J# J != I for a redundant J (n > 12), (3.20) is evaluated as
qdot = qdot_0 + J^T (J J^T + lambda^2 I)^-1 (v_d + K e - J qdot_0): one 12x12
solve, no pseudo-inverse is formed.

The damping needs sigma_min(J) only to tell whether it is below
sigma_threshold.  By Weyl's inequality |sigma_min(J) - sigma_min(J_ref)| <=
||J - J_ref||_2 <= ||J - J_ref||_F, so after one evaluation at J_ref the test
holds without another while sigma_ref - ||J - J_ref||_F >= sigma_threshold
(`weyl_certifies`).  Otherwise sigma_min comes from the A = J J^T the step
needs anyway: sqrt of A's smallest eigenvalue (`sigma_min_of_gram`, LAPACK's
syevd, about 6 us against about 10 us for an SVD of J from Python).  Its
rounding error is about eps sigma_max^2 / sigma_min, which is harmless for
lambda^2 (it needs sigma_min^2 = lambda_min(A) itself) but not for a logged
sigma_min near a singularity; `sigma_min_of_gram` says whether the value is
accurate to SIGMA_RTOL, and only such values become a Weyl reference.

Data (numpy structured records, so one compiled call takes them by name),
one record type per joint count n (`clik_law_dtype(n)`, `clik_tick_dtype(n)`;
numba compiles `clik_tick` once per n):
  CLIK_LAW   the constants of one ClikIntegrator (`clik_law`; n = 14: two iiwa)
  CLIK_TICK  everything one tick computes, and the Weyl reference kept
             between ticks (`new_tick`; n = 14)
The stacked reference input is read through reference_ports.REFERENCE_SLICES.

Cost: the whole compiled tick takes about 5 us (its ~60 small temporaries
and a few BLAS/LAPACK calls; the hand-unrolled kernels it replaces took about
2 us), the Drake queries around it about 10 us; see ClikIntegrator.

Caveat of the compiled code (numba's cache=True): the machine code of
`clik_tick` includes the functions of math/ it calls and the reference
slices; numba re-compiles it when this file changes, not when only those
change.  After editing them, delete dualarm_drake/systems/__pycache__/clik_law*.nb*.
"""

import functools
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from dualarm_drake.math.compiled import compiled
from dualarm_drake.math.cooperative import (
    PI_MARGIN,
    desired_task_velocity_of,
    task_error_of,
    task_jacobian_from_drake,
    task_pose,
)
from dualarm_drake.systems.reference_ports import REFERENCE_SLICES

NULL_SPACE_CRITERIA = ("joint_limits", "posture", "none")

#: sqrt(lambda_min(J J^T)) stands for sigma_min(J) while its relative rounding
#: error, about eps (sigma_max / sigma_min)^2, is at most this.
SIGMA_RTOL = 1e-10

_EPS = np.finfo(float).eps

# The quantities of the stacked reference input (one definition: reference_ports).
_P_AD = REFERENCE_SLICES["p_ad"]
_R_AD = REFERENCE_SLICES["R_ad"]
_V_AD = REFERENCE_SLICES["v_ad"]
_P_RD_A = REFERENCE_SLICES["p_rd_a"]
_R_RD1 = REFERENCE_SLICES["R_rd1"]
_PDOT_RD_A = REFERENCE_SLICES["pdot_rd_a"]
_OMEGA_RD1 = REFERENCE_SLICES["omega_rd1"]


class ClikStatus(IntEnum):
    """Outcome of `clik_tick` (its return value, an int)."""

    OK = 0
    HALF_TURN = 1  # R_r^1 within PI_MARGIN of a half turn: (3.2) undefined (tick.theta)
    SINGULAR = 2  # J J^T + lambda^2 I is singular
    NOT_FINITE = 3  # the step (3.20) is not finite (non-finite reference)
    NEXT_OUT_OF_LIMITS = 4  # q + dt qdot leaves the limits (tick.bad_joint)


_F = np.float64

@functools.cache
def clik_law_dtype(n: int) -> np.dtype:
    """The record of the law's constants (`clik_law`) for n = n1 + n2 joints."""
    return np.dtype([
        ("K", _F, (12,)),  # diagonal of K (3.20)
        ("null_gain", _F, (n,)),  # qdot_0 = null_gain * (null_target - q)
        ("null_target", _F, (n,)),
        ("q_lower", _F, (n,)),  # joint limits of the control model
        ("q_upper", _F, (n,)),
        ("dt", _F),  # q_d <- q_d + dt qdot
        ("sigma_threshold", _F),  # damping_lambda2
        ("lambda_max", _F),
        ("omega_a_previous", np.bool_),  # omega_a of (3.28): previous step's (True) or omega_ad (False)
    ], align=True)


@functools.cache
def clik_tick_dtype(n: int) -> np.dtype:
    """The record of one tick at q_d (`new_tick`, `clik_tick`) for n joints;
    arrays in world, linear rows first."""
    return np.dtype([
        ("J", _F, (12, n)),  # task Jacobian [J_a; J_r]
        ("A", _F, (12, 12)),  # J J^T
        ("theta", _F),  # angle of R_r^1 (3.2)
        ("sigma_min", _F),  # sigma_min(J) if this tick evaluated it, else NaN
        ("sigma_min_exact", np.bool_),  # sigma_min is accurate to SIGMA_RTOL
        ("lambda2", _F),  # lambda^2 of J#
        ("qdot", _F, (n,)),  # the qdot of (3.20)
        ("e", _F, (12,)),  # (3.24), (3.25)
        ("v_d", _F, (12,)),  # (3.27), (3.28)
        ("qdot_0", _F, (n,)),  # null-space velocity before projection
        ("omega_a", _F, (3,)),  # the omega_a used in (3.28)
        ("omega_a_next", _F, (3,)),  # (J_a qdot)[3:], the next step's omega_a (only if law.omega_a_previous)
        ("q_next", _F, (n,)),  # q + dt qdot
        ("bad_joint", np.int64),  # the joint of NEXT_OUT_OF_LIMITS, else -1
        ("J_ref", _F, (12, n)),  # Weyl reference, kept between ticks: a J ...
        ("sigma_ref", _F),  # ... and its sigma_min (-inf: none yet)
    ], align=True)


#: The records of two 7-joint arms (n = 14).
CLIK_LAW = clik_law_dtype(14)
CLIK_TICK = clik_tick_dtype(14)


# --------------------------------------------------------------------------
# construction (Python)


@dataclass(frozen=True)
class NullSpaceAttractor:
    """qdot_0 = gain * (target - q) (elementwise, n): the null-space velocity of (3.20)."""

    gain: np.ndarray
    target: np.ndarray


def null_space_attractor(criterion, k_null, q_lower, q_upper, q_posture) -> NullSpaceAttractor:
    """The qdot_0 of each criterion as gain * (target - q):

      "joint_limits"  k_null grad w(q), w(q) = -1/(2n) sum_i ((q_i - qbar_i)/(q_max,i - q_min,i))^2
                      (n = n1 + n2, qbar the range centres): gain = k_null / (n range^2), target = qbar
      "posture"       k_null (q_posture - q): gain = k_null, target = q_posture
      "none"          0: gain = 0 (target = qbar, unused)
    """
    q_lower, q_upper = np.asarray(q_lower, dtype=float), np.asarray(q_upper, dtype=float)
    q_centre = 0.5 * (q_lower + q_upper)
    if criterion == "joint_limits":
        return NullSpaceAttractor(k_null / (q_lower.size * (q_upper - q_lower) ** 2), q_centre)
    if criterion == "posture":
        return NullSpaceAttractor(np.full(q_lower.size, float(k_null)), np.asarray(q_posture, dtype=float))
    if criterion == "none":
        return NullSpaceAttractor(np.zeros(q_lower.size), q_centre)
    raise ValueError(f"criterion must be one of {NULL_SPACE_CRITERIA}, got {criterion!r}")


def clik_law(K, null_space: NullSpaceAttractor, q_lower, q_upper, dt, sigma_threshold, lambda_max,
             omega_a_previous) -> np.ndarray:
    """The law record (0-d, read-only, `clik_law_dtype(n)` for n = len(q_lower)) of these constants."""
    law = np.zeros((), dtype=clik_law_dtype(np.size(q_lower)))
    law["K"] = K
    law["null_gain"] = null_space.gain
    law["null_target"] = null_space.target
    law["q_lower"] = q_lower
    law["q_upper"] = q_upper
    law["dt"] = dt
    law["sigma_threshold"] = sigma_threshold
    law["lambda_max"] = lambda_max
    law["omega_a_previous"] = omega_a_previous
    law.flags.writeable = False
    return law


def new_tick(n: int = 14) -> np.ndarray:
    """A tick record (0-d, `clik_tick_dtype(n)`) with no Weyl reference yet."""
    tick = np.zeros((), dtype=clik_tick_dtype(n))
    tick["sigma_min"] = np.nan
    tick["sigma_ref"] = -np.inf
    tick["bad_joint"] = -1
    return tick


# --------------------------------------------------------------------------
# the law (compiled)


@compiled
def damping_lambda2(sigma_min, sigma_threshold, lambda_max):
    """lambda^2 of the damped least-squares inverse: 0 for sigma_min >= sigma_threshold,
    (1 - (sigma_min/sigma_threshold)^2) lambda_max^2 below it (continuous at the threshold)."""
    if sigma_min >= sigma_threshold:
        return 0.0
    r = sigma_min / sigma_threshold
    return (1.0 - r * r) * lambda_max * lambda_max


@compiled
def weyl_certifies(J, J_ref, sigma_ref, sigma_threshold):
    """sigma_min(J) >= sigma_threshold follows from sigma_min(J_ref) = sigma_ref:
    sigma_ref - ||J - J_ref||_F >= sigma_threshold (Weyl's inequality)."""
    return sigma_ref - np.linalg.norm(J - J_ref) >= sigma_threshold


@compiled
def sigma_min_of_gram(A):
    """(sigma_min(J), exact) from A = J J^T: sqrt(lambda_min(A)), and whether its
    relative error, about eps lambda_max(A) / lambda_min(A), is at most SIGMA_RTOL
    (a rounding-negative lambda_min gives 0, not exact)."""
    lam = np.linalg.eigvalsh(A)  # ascending
    sigma2 = max(lam[0], 0.0)
    return np.sqrt(sigma2), _EPS * lam[-1] <= SIGMA_RTOL * sigma2


@compiled
def first_outside(q, q_lower, q_upper):
    """Index of the first joint of q outside [q_lower, q_upper] or not finite, -1 if none."""
    inside = (q_lower <= q) & (q <= q_upper)  # a NaN fails both comparisons
    if inside.all():
        return -1
    return np.flatnonzero(~inside)[0]


@compiled
def spd_solve(A, b):
    """x = A^-1 b for a symmetric positive-definite A: A = L L^T (LAPACK potrf, via
    numba), then L y = b and L^T x = y by substitution (in x).  Raises LinAlgError
    if A is not (numerically) positive definite."""
    L = np.linalg.cholesky(A)
    x = b.copy()
    n = x.size
    for i in range(n):  # L y = b
        for k in range(i):
            x[i] -= L[i, k] * x[k]
        x[i] /= L[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        for k in range(i + 1, n):
            x[i] -= L[k, i] * x[k]
        x[i] /= L[i, i]
    return x


@compiled
def absolute_angular_velocity(J, qdot):
    """omega_a = (J_a qdot)[3:] (3.17): the absolute angular velocity of a joint velocity."""
    return J[3:6] @ qdot


@compiled
def clik_joint_velocity(J, A, lambda2, x, qdot_0):
    """(qdot, status) of (3.20) with x = v_d + K e and A = J J^T:

      qdot = qdot_0 + J^T (A + lambda^2 I)^-1 (x - J qdot_0)
           = J# x + (I - J# J) qdot_0,  J# = J^T (J J^T + lambda^2 I)^-1.

    status: OK, NOT_FINITE (qdot not finite, e.g. from a non-finite x) or
    SINGULAR (A + lambda^2 I not positive definite; qdot NaN)."""
    rhs = x - J @ qdot_0
    A_damped = A.copy()
    for i in range(A.shape[0]):
        A_damped[i, i] += lambda2  # J J^T + lambda^2 I
    try:
        y = spd_solve(A_damped, rhs)
    except Exception:  # LinAlgError: not positive definite
        return np.full(J.shape[1], np.nan), ClikStatus.SINGULAR.value
    qdot = J.T @ y
    qdot += qdot_0
    if not np.all(np.isfinite(qdot)):
        return qdot, ClikStatus.NOT_FINITE.value
    return qdot, ClikStatus.OK.value


@compiled
def task_jacobian_and_gram(Jd_WG1, Jd_WG2):
    """(J, A = J J^T): the task Jacobian (3.17), (3.19) from the grasp frames' Drake
    Jacobians (6 x n, [w; v]) and its Gram matrix, as every CLIK tick forms them
    (and `ClikIntegrator.sigma_min_at`, so a derived sigma_min equals the tick's)."""
    J = task_jacobian_from_drake(Jd_WG1, Jd_WG2)
    return J, J @ J.T


def sigma_min_of_task(J, A) -> float:
    """sigma_min(J) accurate to SIGMA_RTOL from A = J J^T: `sigma_min_of_gram`, and an
    SVD of J where that is not accurate (sigma_min < about 1e-3 sigma_max)."""
    sigma, exact = sigma_min_of_gram(A)
    if not exact:
        sigma = np.linalg.svd(J, compute_uv=False)[-1]
    return float(sigma)


@compiled
def clik_tick(Jd_WG1, Jd_WG2, X_WG1, X_WG2, reference, omega_previous, q, law, tick):
    """One CLIK tick at q_d = q (within the limits: `first_outside`) into `tick`
    (clik_tick_dtype(n)), with `law` (clik_law_dtype(n)):

    Jd_WG1, Jd_WG2  the grasp frames' Drake Jacobians at q (6 x n, [w; v])
    X_WG1, X_WG2    their poses at q (3x4 [R | p])
    reference       the stacked reference (reference_ports)
    omega_previous  omega_a of (3.28) if law.omega_a_previous (else unused)

    J, A = J J^T, the task pose (3.1)-(3.5), lambda^2 (Weyl test, else
    sigma_min_of_gram), e, v_d, qdot_0, the qdot of (3.20), omega_a_next and
    q_next = q + dt qdot.  Returns a ClikStatus value; the fields after the
    failing stage are not written.
    """
    law = law[()]
    tick = tick[()]
    tick.bad_joint = -1
    J, A = task_jacobian_and_gram(Jd_WG1, Jd_WG2)
    tick.J[:, :] = J
    tick.A[:, :] = A
    R_1, p_1 = X_WG1[:, :3], X_WG1[:, 3]  # X_WGi = [R_i | p_i]
    R_2, p_2 = X_WG2[:, :3], X_WG2[:, 3]
    p_a, R_a, p_r, p_r_a, R_r1, theta = task_pose(p_1, R_1, p_2, R_2)  # (3.1)-(3.5)
    tick.theta = theta
    if theta > np.pi - PI_MARGIN:
        return ClikStatus.HALF_TURN.value

    # lambda^2 of J#: 0 if never damped or certified by Weyl, else from sigma_min(J)
    tick.sigma_min = np.nan
    tick.sigma_min_exact = False
    tick.lambda2 = 0.0
    if law.lambda_max != 0.0 and law.sigma_threshold > 0.0 and not weyl_certifies(
            J, tick.J_ref, tick.sigma_ref, law.sigma_threshold):
        sigma, exact = sigma_min_of_gram(A)
        tick.sigma_min = sigma
        tick.sigma_min_exact = exact
        tick.lambda2 = damping_lambda2(sigma, law.sigma_threshold, law.lambda_max)
        tick.J_ref[:, :] = J  # the next Weyl reference (only an accurate sigma_min certifies)
        tick.sigma_ref = sigma if exact else -np.inf

    v_ad = reference[_V_AD]
    omega_a = omega_previous if law.omega_a_previous else v_ad[3:]
    e = task_error_of(p_a, R_a, p_r, R_r1, R_1, reference[_P_AD], reference[_R_AD].reshape(3, 3),
                      reference[_P_RD_A], reference[_R_RD1].reshape(3, 3))  # (3.24), (3.25)
    v_d = desired_task_velocity_of(R_a, R_1, v_ad, reference[_P_RD_A], reference[_PDOT_RD_A],
                                   reference[_OMEGA_RD1], omega_a)  # (3.27), (3.28)
    qdot_0 = law.null_gain * (law.null_target - q)
    qdot, status = clik_joint_velocity(J, A, tick.lambda2, v_d + law.K * e, qdot_0)  # (3.20)
    tick.e[:] = e
    tick.v_d[:] = v_d
    tick.qdot_0[:] = qdot_0
    tick.omega_a[:] = omega_a
    tick.qdot[:] = qdot
    if law.omega_a_previous:
        tick.omega_a_next[:] = absolute_angular_velocity(J, qdot)
    if status != ClikStatus.OK.value:
        return status

    q_next = q + law.dt * qdot  # q_d(t + dt) = q_d(t) + dt qdot
    tick.q_next[:] = q_next
    tick.bad_joint = first_outside(q_next, law.q_lower, law.q_upper)
    if tick.bad_joint >= 0:
        return ClikStatus.NEXT_OUT_OF_LIMITS.value
    return ClikStatus.OK.value
