"""Compiled numeric kernels of the 1 kHz hot path (CLIK step and controller law).

The control laws run every 1 ms tick on 3-, 6-, 12- and 14-vectors.  Written
with numpy, each such small operation costs about a microsecond of call
overhead, and a tick needs dozens of them (BENCHMARKS.md).  These functions are
the same formulas, compiled with numba (`njit`, cached on disk after the first
compilation), so a whole step costs a few microseconds.  Each kernel is a
direct transcription of the equations it cites; tests/test_kernels.py checks
every one against an independent numpy computation.

Conventions (as in the rest of the package):
  * Drake spatial Jacobians come in as the plant returns them: 6x14, angular
    rows first ("Jd"); the kernels reorder them to linear rows first.
  * Poses X_WGi are 3x4 matrices [R | p] (`RigidTransform.GetAsMatrix34()`).
  * Rotation matrices inside flat vectors are row-major 9-blocks.
  * Failure (a non-positive-definite matrix, a non-finite result) is reported
    to the caller as a status, never hidden: the callers raise with the cause.
"""

import math

import numpy as np
from numba import njit

from dualarm_drake.math.cooperative import PI_MARGIN  # (3.2) is undefined within it of a half turn

# Row offsets of the stacked cooperative reference (36), the order of
# reference_ports.REFERENCE_PORTS: p_ad, R_ad, v_ad, p_rd_a, R_rd1, pdot_rd_a, omega_rd1.
_P_AD, _R_AD, _V_AD, _P_RD, _R_RD, _PDOT_RD, _OMEGA_RD = 0, 3, 12, 18, 21, 30, 33

# Layout of the CLIK frame vector (33): p_a (3), R_a (9), p_r (3), R_r1 (9), R_1 (9).
FRAME_SIZE = 33
_F_PA, _F_RA, _F_PR, _F_RR1, _F_R1 = 0, 3, 12, 15, 24
FRAME_SLICES = {"p_a": slice(0, 3), "R_a": slice(3, 12), "p_r": slice(12, 15), "R_r1": slice(15, 24),
                "R_1": slice(24, 33)}

# Layout of the CLIK step vector (58): qdot (14), e (12), v_d (12), qdot_0 (14), omega_a (3), omega_a_next (3).
STEP_SIZE = 58
# Kernel status codes (more below for the CLIK tick).
OK, NOT_POSITIVE_DEFINITE, NOT_FINITE = 0, 1, 2
STEP_SLICES = {
    "qdot": slice(0, 14), "e": slice(14, 26), "v_d": slice(26, 38), "qdot_0": slice(38, 52),
    "omega_a": slice(52, 55), "omega_a_next": slice(55, 58),
}

NULL_SPACE_CODES = {"joint_limits": 0, "posture": 1, "none": 2}
TRANSPOSE_PINV_CODES = {"dynamic": 0, "euclidean": 1, "none": 1}

_LIN_FIRST = (3, 4, 5, 0, 1, 2)


# ----------------------------------------------------------------------------
# linear algebra


@njit(cache=True)
def cholesky_in_place(A, n):
    """Lower Cholesky factor of the leading n x n block of the symmetric A,
    in place (the strict upper triangle is left as it was).  Returns False if
    the block is not (numerically) positive definite."""
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        if not d > 0.0:  # also catches NaN
            return False
        d = math.sqrt(d)
        A[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    return True


@njit(cache=True)
def cholesky_solve_in_place(L, n, b):
    """b <- A^-1 b for A = L L^T (L from `cholesky_in_place`), b of length n."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * b[k]
        b[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= L[k, i] * b[k]
        b[i] = s / L[i, i]


@njit(cache=True)
def spd_solve(A, b):
    """x = A^-1 b for a symmetric positive-definite A (n x n); A and b are not
    modified.  Returns (x, ok); ok is False (x NaN) if A is not positive definite."""
    n = A.shape[0]
    L = A.copy()
    x = b.copy()
    if not cholesky_in_place(L, n):
        x[:] = np.nan
        return x, False
    cholesky_solve_in_place(L, n, x)
    return x, True


# ----------------------------------------------------------------------------
# CLIK (3.17)-(3.28), (3.20)


@njit(cache=True)
def task_jacobian_from_drake(Jd1, Jd2, J):
    """J = [J_a; J_r] (12x14) of (3.17), (3.19), linear rows first, from the
    grasp frames' Drake Jacobians Jd1, Jd2 (6x14, angular rows first):
    J_a = (J_1 + J_2)/2, J_r = J_2 - J_1 (each arm's Jacobian is zero in the
    other arm's columns, so the sums are the block forms of section 4)."""
    for r in range(6):
        d = _LIN_FIRST[r]
        for c in range(14):
            a = Jd1[d, c]
            b = Jd2[d, c]
            J[r, c] = 0.5 * (a + b)
            J[6 + r, c] = b - a


@njit(cache=True)
def clik_frame(Jd1, Jd2, X_WG1, X_WG2, J, A, frame):
    """What the CLIK needs at q_d alone: J (12x14) and A = J J^T (12x12)
    written in place, and the cooperative state (3.1)-(3.4) in `frame`
    (FRAME_SIZE): p_a = (p_1 + p_2)/2, R_a = R_1 Rot(k, theta/2),
    p_r = p_2 - p_1, R_r^1 = R_1^T R_2, R_1.  Returns theta, the angle of
    R_r^1 (the caller rejects theta near pi, where (3.2) is undefined)."""
    task_jacobian_from_drake(Jd1, Jd2, J)
    for i in range(12):
        for j in range(i, 12):
            s = 0.0
            for c in range(14):
                s += J[i, c] * J[j, c]
            A[i, j] = s
            A[j, i] = s
    for k in range(3):
        frame[_F_PA + k] = 0.5 * (X_WG1[k, 3] + X_WG2[k, 3])  # (3.1)
        frame[_F_PR + k] = X_WG2[k, 3] - X_WG1[k, 3]  # (3.3)
    # R_r^1 = R_1^T R_2  (3.4)
    Rr = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Rr[i, j] = X_WG1[0, i] * X_WG2[0, j] + X_WG1[1, i] * X_WG2[1, j] + X_WG1[2, i] * X_WG2[2, j]
            frame[_F_RR1 + 3 * i + j] = Rr[i, j]
            frame[_F_R1 + 3 * i + j] = X_WG1[i, j]
    # Rot(k, theta/2) for R_r^1 = Rot(k, theta)  (3.2)
    v0 = 0.5 * (Rr[2, 1] - Rr[1, 2])
    v1 = 0.5 * (Rr[0, 2] - Rr[2, 0])
    v2 = 0.5 * (Rr[1, 0] - Rr[0, 1])
    s = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    theta = math.atan2(s, 0.5 * (Rr[0, 0] + Rr[1, 1] + Rr[2, 2] - 1.0))
    if s > 1e-15:
        k0, k1, k2 = v0 / s, v1 / s, v2 / s
    else:
        k0, k1, k2 = 1.0, 0.0, 0.0  # theta ~ 0: any axis
    sn = math.sin(0.5 * theta)
    cs = 1.0 - math.cos(0.5 * theta)
    H = np.empty((3, 3))  # I + sin K + (1 - cos) K^2, K = S(k)
    H[0, 0] = 1.0 - cs * (k1 * k1 + k2 * k2)
    H[0, 1] = -sn * k2 + cs * k0 * k1
    H[0, 2] = sn * k1 + cs * k0 * k2
    H[1, 0] = sn * k2 + cs * k0 * k1
    H[1, 1] = 1.0 - cs * (k0 * k0 + k2 * k2)
    H[1, 2] = -sn * k0 + cs * k1 * k2
    H[2, 0] = -sn * k1 + cs * k0 * k2
    H[2, 1] = sn * k0 + cs * k1 * k2
    H[2, 2] = 1.0 - cs * (k0 * k0 + k1 * k1)
    for i in range(3):
        for j in range(3):
            frame[_F_RA + 3 * i + j] = X_WG1[i, 0] * H[0, j] + X_WG1[i, 1] * H[1, j] + X_WG1[i, 2] * H[2, j]
    return theta


@njit(cache=True)
def _orientation_error(R_d, a, R, b, out, o):
    """out[o:o+3] = e_O(R_d, R) = vee(M - M^T)/2, M = R_d R^T  (3.24), for the
    row-major 9-blocks R_d[a:a+9], R[b:b+9]."""
    M21 = R_d[a + 6] * R[b + 3] + R_d[a + 7] * R[b + 4] + R_d[a + 8] * R[b + 5]
    M12 = R_d[a + 3] * R[b + 6] + R_d[a + 4] * R[b + 7] + R_d[a + 5] * R[b + 8]
    M02 = R_d[a + 0] * R[b + 6] + R_d[a + 1] * R[b + 7] + R_d[a + 2] * R[b + 8]
    M20 = R_d[a + 6] * R[b + 0] + R_d[a + 7] * R[b + 1] + R_d[a + 8] * R[b + 2]
    M10 = R_d[a + 3] * R[b + 0] + R_d[a + 4] * R[b + 1] + R_d[a + 5] * R[b + 2]
    M01 = R_d[a + 0] * R[b + 3] + R_d[a + 1] * R[b + 4] + R_d[a + 2] * R[b + 5]
    out[o] = 0.5 * (M21 - M12)
    out[o + 1] = 0.5 * (M02 - M20)
    out[o + 2] = 0.5 * (M10 - M01)


@njit(cache=True)
def _rotate(R, a, x, out, o):
    """out[o:o+3] = R x for the row-major 9-block R[a:a+9] and a 3-vector x."""
    for i in range(3):
        out[o + i] = R[a + 3 * i] * x[0] + R[a + 3 * i + 1] * x[1] + R[a + 3 * i + 2] * x[2]


# The CLIK's constant parameters, packed once into one vector (`clik_parameters`).
_C_K, _C_QC, _C_IR, _C_QP, _C_QLO, _C_QHI = 0, 12, 26, 40, 54, 68
_C_DT, _C_KNULL, _C_NS, _C_SIGMA_T, _C_LAMBDA_MAX, _C_NEVER_DAMPED, _C_PREVIOUS_OMEGA = 82, 83, 84, 85, 86, 87, 88
CLIK_PARAMETERS_SIZE = 89

# The CLIK's per-context scalars (`ClikScratch.scalars`): the damping decision and the last exact SVD.
S_LAMBDA2, S_SIGMA_MIN, S_SIGMA_REF, S_HAS_REF, S_BAD_INDEX, S_THETA = 0, 1, 2, 3, 4, 5
CLIK_SCALARS_SIZE = 6

# clik_frame_tick / clik_step_tick status
NEED_SIGMA, NEXT_OUT_OF_LIMITS, HALF_TURN = 3, 4, 5


def clik_parameters(K, q_centre, inv_range2_n, q_posture, q_lower, q_upper, dt, k_null, null_space,
                    sigma_threshold, lambda_max, previous_omega):
    """Packs the CLIK's constants into the vector the tick kernels read."""
    P = np.zeros(CLIK_PARAMETERS_SIZE)
    P[_C_K:_C_K + 12] = K
    P[_C_QC:_C_QC + 14] = q_centre
    P[_C_IR:_C_IR + 14] = inv_range2_n
    P[_C_QP:_C_QP + 14] = q_posture
    P[_C_QLO:_C_QLO + 14] = q_lower
    P[_C_QHI:_C_QHI + 14] = q_upper
    P[_C_DT] = dt
    P[_C_KNULL] = k_null
    P[_C_NS] = NULL_SPACE_CODES[null_space]
    P[_C_SIGMA_T] = sigma_threshold
    P[_C_LAMBDA_MAX] = lambda_max
    P[_C_NEVER_DAMPED] = 1.0 if (sigma_threshold <= 0.0 or lambda_max == 0.0) else 0.0
    P[_C_PREVIOUS_OMEGA] = 1.0 if previous_omega else 0.0
    P.flags.writeable = False
    return P


@njit(cache=True)
def first_outside(q, P):
    """Index of the first joint of q outside [q_lower, q_upper] or not finite, -1 if none."""
    for i in range(14):
        if not (P[_C_QLO + i] <= q[i] <= P[_C_QHI + i]):  # a NaN fails both comparisons
            return i
    return -1


@njit(cache=True)
def damping_lambda2_of(sigma_min, sigma_threshold, lambda_max):
    """lambda^2 of the damped least-squares inverse (clik.damping_lambda2)."""
    if sigma_min >= sigma_threshold:
        return 0.0
    r = sigma_min / sigma_threshold
    return (1.0 - r * r) * lambda_max * lambda_max


@njit(cache=True)
def clik_frame_tick(Jd1, Jd2, X_WG1, X_WG2, P, S, J, A, J_ref, frame):
    """First half of a CLIK tick at q_d = q (within the joint limits, see
    `first_outside`): `clik_frame` (J, J J^T, the cooperative state) and the
    damping decision in S:

      sigma_min >= sigma_threshold is certified without an SVD while
      sigma_ref - ||J - J_ref||_F >= sigma_threshold (Weyl's inequality,
      J_ref the Jacobian of the last exact SVD); then lambda^2 = 0.

    Returns OK (S[S_LAMBDA2] set), NEED_SIGMA (the caller computes the exact
    sigma_min and calls `clik_set_sigma`) or HALF_TURN (S[S_THETA] the angle
    of R_r^1, within PI_MARGIN of pi)."""
    theta = clik_frame(Jd1, Jd2, X_WG1, X_WG2, J, A, frame)
    S[S_THETA] = theta
    if theta > math.pi - PI_MARGIN:
        return HALF_TURN
    S[S_LAMBDA2] = 0.0
    S[S_SIGMA_MIN] = np.nan  # unknown unless an SVD is made for this q_d
    if P[_C_NEVER_DAMPED] != 0.0:
        return OK
    if S[S_HAS_REF] != 0.0:
        d = 0.0
        for i in range(12):
            for j in range(14):
                x = J[i, j] - J_ref[i, j]
                d += x * x
        if S[S_SIGMA_REF] - math.sqrt(d) >= P[_C_SIGMA_T]:  # Weyl
            return OK
    return NEED_SIGMA


@njit(cache=True)
def clik_set_sigma(sigma_min, P, S, J, J_ref):
    """Records an exact sigma_min(J): the new reference of the Weyl test, and lambda^2."""
    J_ref[:, :] = J
    S[S_SIGMA_REF] = sigma_min
    S[S_HAS_REF] = 1.0
    S[S_SIGMA_MIN] = sigma_min
    S[S_LAMBDA2] = damping_lambda2_of(sigma_min, P[_C_SIGMA_T], P[_C_LAMBDA_MAX])


@njit(cache=True)
def clik_step_tick(J, A, frame, ref, omega_prev, q, P, S, out):
    """Second half of a CLIK tick: `clik_step` with omega_a = omega_ad
    (v_ad[3:]) or omega_prev ("previous"), then q_next = q + dt qdot in
    out[STEP_SIZE:STEP_SIZE + 14], checked against the joint limits.  Returns
    OK, NOT_POSITIVE_DEFINITE, NOT_FINITE or NEXT_OUT_OF_LIMITS (S[S_BAD_INDEX])."""
    if P[_C_PREVIOUS_OMEGA] != 0.0:
        omega_a = omega_prev
    else:
        omega_a = ref[_V_AD + 3:_V_AD + 6]
    status = clik_step(J, A, S[S_LAMBDA2], frame, ref, omega_a, q, P[_C_K:_C_K + 12], int(P[_C_NS]),
                       P[_C_KNULL], P[_C_QC:_C_QC + 14], P[_C_IR:_C_IR + 14], P[_C_QP:_C_QP + 14], out)
    if status != OK:
        return status
    dt = P[_C_DT]
    q_next = out[STEP_SIZE:STEP_SIZE + 14]
    for i in range(14):
        q_next[i] = q[i] + dt * out[i]  # q_d(t + dt) = q_d(t) + dt qdot
    bad = first_outside(q_next, P)
    if bad >= 0:
        S[S_BAD_INDEX] = bad
        return NEXT_OUT_OF_LIMITS
    return OK


@njit(cache=True)
def clik_step(J, A, lambda2, frame, ref, omega_a, q, K, null_space, k_null, q_centre, inv_range2_n, q_posture,
              out):
    """One CLIK step (3.20) at q_d = q, written into `out[:STEP_SIZE]` (see
    STEP_SLICES):

      e   = [p_ad - p_a; e_O(R_ad, R_a); R_a p_rd^a - p_r; R_1 e_O(R_rd^1, R_r^1)]   (3.24), (3.25)
      v_d = [v_ad; R_a pdot_rd^a + S(omega_a) R_a p_rd^a; R_1 omega_rd^1]           (3.27), (3.28)
      qdot = qdot_0 + J^T (A + lambda^2 I)^-1 (v_d + K e - J qdot_0)                (3.20)

    (the damped least-squares form of J# (v_d + K e) + (I - J# J) qdot_0, A =
    J J^T), with qdot_0 by `null_space` (NULL_SPACE_CODES): k_null * grad w(q)
    of the joint-limit criterion, k_null (q_posture - q), or 0; and
    omega_a_next = (J_a qdot)[3:].  Returns OK, NOT_POSITIVE_DEFINITE (A +
    lambda^2 I) or NOT_FINITE (qdot)."""
    e = np.empty(12)
    v_d = np.empty(12)
    tmp = np.empty(3)
    # e_a (3.24)
    for k in range(3):
        e[k] = ref[_P_AD + k] - frame[_F_PA + k]
    _orientation_error(ref, _R_AD, frame, _F_RA, e, 3)
    # e_r (3.25): R_a p_rd^a - p_r and R_1 e_O(R_rd^1, R_r^1)
    Rp = np.empty(3)
    _rotate(frame, _F_RA, ref[_P_RD:_P_RD + 3], Rp, 0)
    for k in range(3):
        e[6 + k] = Rp[k] - frame[_F_PR + k]
    _orientation_error(ref, _R_RD, frame, _F_RR1, tmp, 0)
    _rotate(frame, _F_R1, tmp, e, 9)
    # v_d (3.27), (3.28)
    for k in range(6):
        v_d[k] = ref[_V_AD + k]
    _rotate(frame, _F_RA, ref[_PDOT_RD:_PDOT_RD + 3], v_d, 6)
    w0, w1, w2 = omega_a[0], omega_a[1], omega_a[2]
    v_d[6] += w1 * Rp[2] - w2 * Rp[1]
    v_d[7] += w2 * Rp[0] - w0 * Rp[2]
    v_d[8] += w0 * Rp[1] - w1 * Rp[0]
    _rotate(frame, _F_R1, ref[_OMEGA_RD:_OMEGA_RD + 3], v_d, 9)
    # qdot_0
    qdot_0 = np.zeros(14)
    if null_space == 0:
        for i in range(14):
            qdot_0[i] = -k_null * (q[i] - q_centre[i]) * inv_range2_n[i]  # k_null * grad w
    elif null_space == 1:
        for i in range(14):
            qdot_0[i] = k_null * (q_posture[i] - q[i])
    # rhs = v_d + K e - J qdot_0
    y = np.empty(12)
    for r in range(12):
        s = v_d[r] + K[r] * e[r]
        for c in range(14):
            s -= J[r, c] * qdot_0[c]
        y[r] = s
    L = A.copy()
    for r in range(12):
        L[r, r] += lambda2
    status = OK
    if not cholesky_in_place(L, 12):
        status = NOT_POSITIVE_DEFINITE
        y[:] = np.nan
    else:
        cholesky_solve_in_place(L, 12, y)
    finite = True
    for c in range(14):
        s = qdot_0[c]
        for r in range(12):
            s += J[r, c] * y[r]
        out[c] = s
        if not math.isfinite(s):
            finite = False
    if status == OK and not finite:
        status = NOT_FINITE
    out[14:26] = e
    out[26:38] = v_d
    out[38:52] = qdot_0
    out[52:55] = omega_a
    for k in range(3):
        s = 0.0
        for c in range(14):
            s += J[3 + k, c] * out[c]
        out[55 + k] = s
    return status


# ----------------------------------------------------------------------------
# controller (3.38), (3.40), section 5


@njit(cache=True)
def _arm_jacobian(Jd, arm, Ji):
    """Ji (6x7, linear rows first) = arm `arm`'s block of the Drake Jacobian Jd (6x14)."""
    c0 = 7 * arm
    for r in range(6):
        d = _LIN_FIRST[r]
        for c in range(7):
            Ji[r, c] = Jd[d, c0 + c]


@njit(cache=True)
def _transpose_pinv_arm(Ji, Mi, t, dynamic, y):
    """y = (J_i^T)# t (6) for one arm (method.md section 5): Euclidean
    (J_i J_i^T)^-1 J_i t, or dynamically consistent (J_i M_i^-1 J_i^T)^-1
    J_i M_i^-1 t.  Returns False if a matrix is not positive definite."""
    if dynamic:
        L = Mi.copy()
        if not cholesky_in_place(L, 7):
            return False
        X = np.empty((7, 6))  # M_i^-1 J_i^T
        col = np.empty(7)
        for j in range(6):
            for c in range(7):
                col[c] = Ji[j, c]
            cholesky_solve_in_place(L, 7, col)
            X[:, j] = col
        G = np.empty((6, 6))
        for i in range(6):
            for j in range(6):
                s = 0.0
                for c in range(7):
                    s += Ji[i, c] * X[c, j]
                G[i, j] = s
        for j in range(6):  # J_i M_i^-1 t = X^T t (M_i symmetric)
            s = 0.0
            for c in range(7):
                s += X[c, j] * t[c]
            y[j] = s
    else:
        G = np.empty((6, 6))
        for i in range(6):
            for j in range(6):
                s = 0.0
                for c in range(7):
                    s += Ji[i, c] * Ji[j, c]
                G[i, j] = s
        for j in range(6):
            s = 0.0
            for c in range(7):
                s += Ji[j, c] * t[c]
            y[j] = s
    for i in range(6):  # symmetrise against round-off before the factorisation
        for j in range(i + 1, 6):
            G[j, i] = G[i, j]
    if not cholesky_in_place(G, 6):
        return False
    cholesky_solve_in_place(G, 6, y)
    return True


@njit(cache=True)
def _task_wrench(r1, r2, g_o, y, with_y, w):
    """w = W# (W y + g_o) (3.34), (3.31); W# g_o when not with_y.  r_i = p_i - p_o."""
    f0, f1, f2, m0, m1, m2 = g_o[0], g_o[1], g_o[2], g_o[3], g_o[4], g_o[5]
    a0, a1, a2 = r1[0], r1[1], r1[2]
    b0, b1, b2 = r2[0], r2[1], r2[2]
    if with_y:
        u0, u1, u2, n0, n1, n2 = y[0], y[1], y[2], y[3], y[4], y[5]
        v0, v1, v2, o0, o1, o2 = y[6], y[7], y[8], y[9], y[10], y[11]
        f0, f1, f2 = u0 + v0 + f0, u1 + v1 + f1, u2 + v2 + f2
        m0 = n0 + o0 + (a1 * u2 - a2 * u1) + (b1 * v2 - b2 * v1) + m0
        m1 = n1 + o1 + (a2 * u0 - a0 * u2) + (b2 * v0 - b0 * v2) + m1
        m2 = n2 + o2 + (a0 * u1 - a1 * u0) + (b0 * v1 - b1 * v0) + m2
    # W# h_ext (3.34): each hand takes half of h_ext, referred to p_o.
    f0, f1, f2, m0, m1, m2 = 0.5 * f0, 0.5 * f1, 0.5 * f2, 0.5 * m0, 0.5 * m1, 0.5 * m2
    w[0], w[1], w[2] = f0, f1, f2
    w[3] = m0 - (a1 * f2 - a2 * f1)
    w[4] = m1 - (a2 * f0 - a0 * f2)
    w[5] = m2 - (a0 * f1 - a1 * f0)
    w[6], w[7], w[8] = f0, f1, f2
    w[9] = m0 - (b1 * f2 - b2 * f1)
    w[10] = m1 - (b2 * f0 - b0 * f2)
    w[11] = m2 - (b0 * f1 - b1 * f0)


# The controller's constant parameters, packed once into one vector (`controller_parameters`).
_P_KP, _P_KD, _P_OCM, _P_GO, _P_LIM = 0, 14, 28, 31, 37
_P_PERIOD, _P_FILTERED, _P_FILTER_DAMPING, _P_PINV, _P_NS_TERM, _P_FF = 51, 52, 53, 54, 55, 56
CONTROLLER_PARAMETERS_SIZE = 57


def controller_parameters(kp, kd, p_G1Ocm, g_o_hat, limits, period, filtered, filter_damping, null_space,
                          feedforward):
    """Packs the controller's constants into the vector `controller_torque` reads."""
    P = np.zeros(CONTROLLER_PARAMETERS_SIZE)
    P[_P_KP:_P_KP + 14] = kp
    P[_P_KD:_P_KD + 14] = kd
    P[_P_OCM:_P_OCM + 3] = p_G1Ocm
    P[_P_GO:_P_GO + 6] = g_o_hat
    P[_P_LIM:_P_LIM + 14] = limits
    P[_P_PERIOD] = period
    P[_P_FILTERED] = 1.0 if filtered else 0.0
    P[_P_FILTER_DAMPING] = 1.0 if filter_damping else 0.0
    P[_P_PINV] = TRANSPOSE_PINV_CODES[null_space]
    P[_P_NS_TERM] = 0.0 if null_space == "none" else 1.0
    P[_P_FF] = 1.0 if feedforward else 0.0
    P.flags.writeable = False
    return P


@njit(cache=True)
def controller_torque(x, q_d, qdot_d, Jd1, Jd2, X_WG1, X_WG2, M, g_hat, qdot_prev, bias, w_extra, P, out):
    """The joint torque of the controller (see controller.py), written into
    out (2x14): out[0] = tau_commanded, out[1] = tau limited to +-limits.

      pd:        tau = Kp q~ + Kd (qdot_d - qdot) + g^ + J^T W# g^_o                      (3.38)
      filtered:  tau = J^T W# W y + (tau_j - J^T y) [null_space_term] + Kd (qdot_d - qdot)
                       + g^ + J^T W# g^_o,  y = (J^T)# tau_j, tau_j = Kp q~       (3.40)
                 (filter_damping: tau_j = Kp q~ + Kd (qdot_d - qdot), not added again)
      then       tau += J^T w_extra (+ M qddot_d + bias if feedforward)

    The feed-forward (controller.py, inertia_feedforward) uses qddot_d =
    (qdot_d - qdot_prev[:14]) / period once qdot_prev[14] != 0 (a previous
    qdot_d exists), else qddot_d = 0; bias = C(q, qdot_d) qdot_d.

    J = blockdiag(J_WG1, J_WG2); (J^T)# per arm, Euclidean (transpose_pinv 1) or
    dynamically consistent with the arms' M (0, see TRANSPOSE_PINV_CODES);
    p_o = p_1 + R_1 p_G1Ocm; the gains, p_G1Ocm, g^_o, the limits, the period
    and the switches are in P (`controller_parameters`).  Returns False if a
    matrix was not positive definite."""
    kp, kd, p_G1Ocm = P[_P_KP:_P_KP + 14], P[_P_KD:_P_KD + 14], P[_P_OCM:_P_OCM + 3]
    g_o_hat, limits, period = P[_P_GO:_P_GO + 6], P[_P_LIM:_P_LIM + 14], P[_P_PERIOD]
    filtered, filter_damping = P[_P_FILTERED] != 0.0, P[_P_FILTER_DAMPING] != 0.0
    transpose_pinv, null_space_term, feedforward = int(P[_P_PINV]), P[_P_NS_TERM] != 0.0, P[_P_FF] != 0.0
    kp_q = np.empty(14)
    kd_v = np.empty(14)
    for i in range(14):
        kp_q[i] = kp[i] * (q_d[i] - x[i])
        kd_v[i] = kd[i] * (qdot_d[i] - x[14 + i])
    r1 = np.empty(3)
    r2 = np.empty(3)
    for k in range(3):
        p_o = X_WG1[k, 3] + X_WG1[k, 0] * p_G1Ocm[0] + X_WG1[k, 1] * p_G1Ocm[1] + X_WG1[k, 2] * p_G1Ocm[2]
        r1[k] = X_WG1[k, 3] - p_o
        r2[k] = X_WG2[k, 3] - p_o
    J1 = np.empty((6, 7))
    J2 = np.empty((6, 7))
    _arm_jacobian(Jd1, 0, J1)
    _arm_jacobian(Jd2, 1, J2)
    tau = np.empty(14)
    w = np.empty(12)
    ok = True
    if not filtered:
        for i in range(14):
            tau[i] = kp_q[i] + kd_v[i]  # (3.38)
        _task_wrench(r1, r2, g_o_hat, w, False, w)  # J^T W# g^_o
    else:
        tau_j = np.empty(14)
        for i in range(14):
            tau_j[i] = kp_q[i] + kd_v[i] if filter_damping else kp_q[i]
        y = np.empty(12)
        dynamic = transpose_pinv == 0
        ok1 = _transpose_pinv_arm(J1, M[:7, :7], tau_j[:7], dynamic, y[:6])
        ok2 = _transpose_pinv_arm(J2, M[7:, 7:], tau_j[7:], dynamic, y[6:])
        ok = ok1 and ok2
        # (3.40) kinetostatic filtering: J^T W# W y (+ N tau_j = tau_j - J^T y) + J^T W# g^_o.
        _task_wrench(r1, r2, g_o_hat, y, True, w)
        if null_space_term:
            for r in range(12):
                w[r] -= y[r]
            for i in range(14):
                tau[i] = tau_j[i] if filter_damping else tau_j[i] + kd_v[i]
        else:
            for i in range(14):
                tau[i] = 0.0 if filter_damping else kd_v[i]
    for r in range(12):
        w[r] += w_extra[r]
    ff = np.zeros(14)
    if feedforward:
        for i in range(14):
            ff[i] = bias[i]
        if qdot_prev[14] != 0.0:
            qdd = np.empty(14)
            for i in range(14):
                qdd[i] = (qdot_d[i] - qdot_prev[i]) / period
            for i in range(14):
                s = 0.0
                for j in range(14):
                    s += M[i, j] * qdd[j]
                ff[i] += s
    for c in range(7):  # + J^T w, per arm
        s1 = g_hat[c] + ff[c]
        s2 = g_hat[7 + c] + ff[7 + c]
        for r in range(6):
            s1 += J1[r, c] * w[r]
            s2 += J2[r, c] * w[6 + r]
        tau[c] += s1
        tau[7 + c] += s2
    for i in range(14):
        out[0, i] = tau[i] if ok else np.nan
        out[1, i] = min(max(tau[i], -limits[i]), limits[i]) if ok else np.nan
    return ok


# ----------------------------------------------------------------------------
# task-space reference (reference.py)

# One row per segment of a TaskSpaceReference: duration T, p_a0 (3), dp_a (3),
# p_r0 (3), dp_r (3), then for R_a and for R_r^1: R_0, R_0 K, R_0 K^2 (9 each,
# row-major), phi, w = phi R_0 k (3).
_T_T, _T_PA0, _T_DPA, _T_PR0, _T_DPR, _T_ROT_A, _T_ROT_R = 0, 1, 4, 7, 10, 13, 44
_ROT_SIZE = 31
REFERENCE_TABLE_WIDTH = 75


@njit(cache=True)
def _rotation_at(table, i, o, s, sdot, out, o_R, o_w):
    """R(s) = R_0 + sin(s phi) R_0 K + (1 - cos(s phi)) R_0 K^2 into out[o_R:o_R+9]
    and its angular velocity sdot phi R_0 k into out[o_w:o_w+3]."""
    a = s * table[i, o + 27]
    sn = math.sin(a)
    cs = 1.0 - math.cos(a)
    for j in range(9):
        out[o_R + j] = table[i, o + j] + sn * table[i, o + 9 + j] + cs * table[i, o + 18 + j]
    for j in range(3):
        out[o_w + j] = sdot * table[i, o + 28 + j]


@njit(cache=True)
def reference_sample(t, breaks, table, hold_initial, hold_final, out):
    """The stacked reference (36, REFERENCE_PORTS order) at time t: the
    initial hold before breaks[0], the final hold from breaks[-1], else segment
    i (breaks[i] <= t < breaks[i + 1]) with the quintic time scaling
    s = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = (t - breaks[i]) / T_i:
    positions p_0 + s dp, rates sdot dp, rotations `_rotation_at`.  A
    non-finite t gives NaN."""
    n = table.shape[0]
    if not math.isfinite(t):  # no time: no reference (never silently a hold)
        out[:] = np.nan
        return
    if n == 0 or t < breaks[0]:
        out[:] = hold_initial
        return
    if t >= breaks[n]:
        out[:] = hold_final
        return
    i = np.searchsorted(breaks, t, side="right") - 1
    T = table[i, _T_T]
    tau = (t - breaks[i]) / T
    s = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    sdot = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / T
    for j in range(3):
        out[_P_AD + j] = table[i, _T_PA0 + j] + s * table[i, _T_DPA + j]
        out[_V_AD + j] = sdot * table[i, _T_DPA + j]
        out[_P_RD + j] = table[i, _T_PR0 + j] + s * table[i, _T_DPR + j]
        out[_PDOT_RD + j] = sdot * table[i, _T_DPR + j]
    _rotation_at(table, i, _T_ROT_A, s, sdot, out, _R_AD, _V_AD + 3)
    _rotation_at(table, i, _T_ROT_R, s, sdot, out, _R_RD, _OMEGA_RD)


def reference_table_row(T, p_a0, dp_a, p_r0, dp_r, rot_a, rot_r):
    """One row of the segment table; rot_* = (R_0, R_0 K, R_0 K^2, phi, w)."""
    row = np.empty(REFERENCE_TABLE_WIDTH)
    row[_T_T] = T
    for o, x in ((_T_PA0, p_a0), (_T_DPA, dp_a), (_T_PR0, p_r0), (_T_DPR, dp_r)):
        row[o:o + 3] = x
    for o, (R_0, R_0K, R_0K2, phi, w) in ((_T_ROT_A, rot_a), (_T_ROT_R, rot_r)):
        row[o:o + 9] = np.ravel(R_0)
        row[o + 9:o + 18] = np.ravel(R_0K)
        row[o + 18:o + 27] = np.ravel(R_0K2)
        row[o + 27] = phi
        row[o + 28:o + 31] = w
    return row


# ----------------------------------------------------------------------------
# wrist sensing (grasp_wrench_sensor.py) and the wrench split (estimator.py)


@njit(cache=True)
def _cross_into(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


# Constants of one hand (`hand_parameters`): R_BJc (9, row-major), the columns
# p_GJc, p_GBcm, p_BoBcm in B (3x3, row-major), mass, f_g = m g_vec (3), I_BBcm_B (9).
_H_RBJ, _H_OFF, _H_MASS, _H_FG, _H_I = 0, 9, 18, 19, 22
HAND_PARAMETERS_SIZE = 31


def hand_parameters(R_BJc, offsets_B, mass, f_g, I_BBcm_B):
    P = np.empty(HAND_PARAMETERS_SIZE)
    P[_H_RBJ:_H_RBJ + 9] = np.ravel(R_BJc)
    P[_H_OFF:_H_OFF + 9] = np.ravel(offsets_B)
    P[_H_MASS] = mass
    P[_H_FG:_H_FG + 3] = f_g
    P[_H_I:_H_I + 9] = np.ravel(I_BBcm_B)
    P.flags.writeable = False
    return P


@njit(cache=True)
def hand_wrench(R_WB, f_Jc, mu_Jc, w, alpha, a_Bo, P, h, o):
    """h[o:o+6] = [f; mu], the wrench the hand exerts on the object at p_G, in
    world (grasp_wrench_sensor.py): minus the wrench the object applies to link
    7, from the joint-7 reaction F_Jc = [mu_Jc; f_Jc] (on the link, at Jc, in
    Jc), link 7's weight and its rate of change of momentum:

      f  = R_WJc f_Jc + m g - m a_cm
      mu = R_WJc mu_Jc + p_GJc x f_J + r x m g - (I alpha + w x I w + r x m a_cm)

    with a_cm = a_Bo + alpha x r_cm + w x (w x r_cm), I = R_WB I_B R_WB^T,
    r = p_GBcm and r_cm = p_BoBcm in world; w, alpha, a_Bo: link 7's angular
    velocity, angular acceleration and origin acceleration (world)."""
    R_WJc = np.empty((3, 3))
    off = np.empty((3, 3))  # columns p_GJc, r, r_cm in W
    for i in range(3):
        for j in range(3):
            s = 0.0
            t = 0.0
            for k in range(3):
                s += R_WB[i, k] * P[_H_RBJ + 3 * k + j]
                t += R_WB[i, k] * P[_H_OFF + 3 * k + j]
            R_WJc[i, j] = s
            off[i, j] = t
    p_GJc = np.ascontiguousarray(off[:, 0])
    r = np.ascontiguousarray(off[:, 1])
    r_cm = np.ascontiguousarray(off[:, 2])
    f_J = np.empty(3)
    mu_J = np.empty(3)
    for i in range(3):
        f_J[i] = R_WJc[i, 0] * f_Jc[0] + R_WJc[i, 1] * f_Jc[1] + R_WJc[i, 2] * f_Jc[2]
        mu_J[i] = R_WJc[i, 0] * mu_Jc[0] + R_WJc[i, 1] * mu_Jc[1] + R_WJc[i, 2] * mu_Jc[2]
    c = np.empty(3)
    _cross_into(p_GJc, f_J, c)
    mu_J += c
    m = P[_H_MASS]
    f_g = P[_H_FG:_H_FG + 3]
    mu_g = np.empty(3)
    _cross_into(r, f_g, mu_g)
    # a_cm = a_Bo + alpha x r_cm + w x (w x r_cm)
    a_cm = np.empty(3)
    wr = np.empty(3)
    _cross_into(alpha, r_cm, a_cm)
    _cross_into(w, r_cm, wr)
    _cross_into(w, wr, c)
    for i in range(3):
        a_cm[i] += a_Bo[i] + c[i]
    # I_W x = R_WB I_B R_WB^T x for x = alpha, w
    I_alpha = np.zeros(3)
    I_w = np.zeros(3)
    xa = np.zeros(3)
    xw = np.zeros(3)
    for i in range(3):
        for k in range(3):
            xa[i] += R_WB[k, i] * alpha[k]
            xw[i] += R_WB[k, i] * w[k]
    ya = np.zeros(3)
    yw = np.zeros(3)
    for i in range(3):
        for k in range(3):
            ya[i] += P[_H_I + 3 * i + k] * xa[k]
            yw[i] += P[_H_I + 3 * i + k] * xw[k]
    for i in range(3):
        for k in range(3):
            I_alpha[i] += R_WB[i, k] * ya[k]
            I_w[i] += R_WB[i, k] * yw[k]
    f_dot = np.empty(3)
    for i in range(3):
        f_dot[i] = m * a_cm[i]
    mu_dot = np.empty(3)
    _cross_into(w, I_w, mu_dot)
    _cross_into(r, f_dot, c)
    for i in range(3):
        mu_dot[i] += I_alpha[i] + c[i]
        h[o + i] = f_J[i] + f_g[i] - f_dot[i]
        h[o + 3 + i] = mu_J[i] + mu_g[i] - mu_dot[i]


@njit(cache=True)
def split_wrench(X_WG1, X_WG2, p_G1Ocm_G1, h, out):
    """out = [W h; V# h] (12): h_ext = W h (3.31) about p_o = p_1 + R_1 p_G1Ocm_G1,
    h_int = V# h = [(f1 - f2)/2; (mu1 + S(p1 - p2) f2 - mu2)/2] (3.60)."""
    r1 = np.empty(3)
    r2 = np.empty(3)
    p12 = np.empty(3)
    for k in range(3):
        p_o = X_WG1[k, 3] + X_WG1[k, 0] * p_G1Ocm_G1[0] + X_WG1[k, 1] * p_G1Ocm_G1[1] + X_WG1[k, 2] * p_G1Ocm_G1[2]
        r1[k] = X_WG1[k, 3] - p_o
        r2[k] = X_WG2[k, 3] - p_o
        p12[k] = X_WG1[k, 3] - X_WG2[k, 3]
    f1 = h[0:3]
    mu1 = h[3:6]
    f2 = h[6:9]
    mu2 = h[9:12]
    c1 = np.empty(3)
    c2 = np.empty(3)
    c3 = np.empty(3)
    _cross_into(r1, f1, c1)
    _cross_into(r2, f2, c2)
    _cross_into(p12, f2, c3)
    for k in range(3):
        out[k] = f1[k] + f2[k]
        out[3 + k] = mu1[k] + mu2[k] + c1[k] + c2[k]
        out[6 + k] = 0.5 * (f1[k] - f2[k])
        out[9 + k] = 0.5 * (mu1[k] + c3[k] - mu2[k])
