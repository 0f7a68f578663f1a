"""Independent numpy reference for the tests: J, M, g and the grasp matrices
W, W#, V, V# of docs/method.md sections 4-5, built from the arms' plant with
explicit matrices, and (J^T)# by explicit inverses.  Imports nothing from
dualarm_drake (not math.grasp, the controller, its law or kernels)."""

import math

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable


def S(x):
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


I3, O3 = np.eye(3), np.zeros((3, 3))


def grasp_matrices(p1, p2, p_o):
    """W, W# (3.34), V and V# = the last six rows of inv([W# V]) (3.60) as explicit
    block matrices of the grasp points p1, p2 and the centre of mass p_o."""
    r1, r2 = p1 - p_o, p2 - p_o
    W = np.block([[I3, O3, I3, O3], [S(r1), I3, S(r2), I3]])
    Wp = np.block([[I3 / 2, O3], [-S(r1) / 2, I3 / 2], [I3 / 2, O3], [-S(r2) / 2, I3 / 2]])
    V = np.block([[I3, O3], [O3, I3], [-I3, O3], [S(p2 - p1), -I3]])
    Vd = np.linalg.inv(np.hstack([Wp, V]))[6:]
    return W, Wp, V, Vd


def jt_pinv(J, M=None):
    """(J^T)# = (J J^T)^-1 J, or with M the dynamically consistent (J M^-1 J^T)^-1 J M^-1,
    by explicit inverses."""
    if M is None:
        return np.linalg.inv(J @ J.T) @ J
    Minv = np.linalg.inv(M)
    return np.linalg.inv(J @ Minv @ J.T) @ J @ Minv


def grasp_algebra(model, q, p_G1Ocm_G1):
    """J = blockdiag(J_WG1, J_WG2) (12 x n, linear rows first), M, g, W, W# ("Wp"),
    V, V# ("Vd"), both (J^T)# and null-space projectors, p1, p2, p_o and a basis Z
    of the null space of J, at q (arm 1: the first model.nq_arms[0] joints)."""
    plant = model.plant
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q)
    Wf = plant.world_frame()
    n, n1 = plant.num_positions(), model.nq_arms[0]
    J = np.zeros((12, n))
    for i, (frame, cols) in enumerate(((model.G1, slice(0, n1)), (model.G2, slice(n1, n)))):
        Jw_v = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, frame, np.zeros(3), Wf, Wf)
        J[6 * i:6 * i + 3, cols] = Jw_v[3:6, cols]  # linear rows first
        J[6 * i + 3:6 * i + 6, cols] = Jw_v[0:3, cols]
    X1 = plant.CalcRelativeTransform(ctx, Wf, model.G1)
    X2 = plant.CalcRelativeTransform(ctx, Wf, model.G2)
    p1, p2 = X1.translation(), X2.translation()
    p_o = p1 + X1.rotation().matrix() @ np.asarray(p_G1Ocm_G1)
    W, Wp, V, Vd = grasp_matrices(p1, p2, p_o)
    M = plant.CalcMassMatrix(ctx)
    Minv = np.linalg.inv(M)
    JtT_E = jt_pinv(J)
    JtT_M = jt_pinv(J, M)
    return dict(J=J, M=M, Minv=Minv, g=-plant.CalcGravityGeneralizedForces(ctx), W=W, Wp=Wp, V=V, Vd=Vd,
                JtT_E=JtT_E, JtT_M=JtT_M, N_E=np.eye(n) - J.T @ JtT_E, N_M=np.eye(n) - J.T @ JtT_M,
                p1=p1, p2=p2, p_o=p_o, Z=np.linalg.svd(J)[2][12:].T)


# Rotations, written out (Drake's RollPitchYaw: R = Rz(yaw) Ry(pitch) Rx(roll)).


def Rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_deg(r, p, y):
    """Drake's RollPitchYaw convention: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return Rz(math.radians(y)) @ Ry(math.radians(p)) @ Rx(math.radians(r))


def rot_axis(k, angle):
    k = np.asarray(k, dtype=float) / np.linalg.norm(k)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


def check_discrete_lyapunov_certificate(A, cert):
    """The certificate of x[k+1] = A x[k] checked here, in its balanced
    coordinates (D the balancing scales): P~ > 0 and A~^T P~ A~ - P~ < 0."""
    d = cert.D
    A_b = A * d[None, :] / d[:, None]
    P_b = cert.P * d[:, None] * d[None, :]
    assert np.linalg.eigvalsh(P_b).min() > 0
    assert np.linalg.eigvalsh(A_b.T @ P_b @ A_b - P_b).max() < 0
