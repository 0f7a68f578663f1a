"""The object's inertial parameters: the Newton-Euler regressor against Drake's
own inverse dynamics of a free body, physical consistency against Drake's
SpatialInertia, and the estimator's observability at rest."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import MultibodyForces, RotationalInertia, SpatialInertia

from dualarm_drake.math.inertial import (
    body_from_theta,
    is_consistent,
    project_consistent,
    pseudo_inertia,
    regressor,
    theta_from_body,
)
from dualarm_drake.systems.object_identification import (
    IdentificationConfig,
    estimate_from_information,
    theta_in_T1,
    values_in_object_frame,
)


def _random_body(rng):
    """(mass, c, I about the COM) of a random physically valid body."""
    mass = rng.uniform(0.5, 5.0)
    c = rng.uniform(-0.1, 0.1, 3)
    R = RotationMatrix(RollPitchYaw(rng.uniform(-np.pi, np.pi, 3))).matrix()
    a, b = rng.uniform(0.01, 0.05, 2)
    principal = np.array([a, b, rng.uniform(abs(a - b) + 1e-3, a + b - 1e-3)])  # triangle inequality
    return mass, c, R @ np.diag(principal) @ R.T


def _rotational(I_cm):
    return RotationalInertia(I_cm[0, 0], I_cm[1, 1], I_cm[2, 2], I_cm[0, 1], I_cm[0, 2], I_cm[1, 2])


@pytest.mark.parametrize("seed", range(5))
def test_regressor_is_drakes_inverse_dynamics_of_a_free_body(seed):
    """Y theta = the wrench about the body origin that Drake's CalcInverseDynamics needs
    (minus gravity's generalized force) at a random pose, twist and acceleration."""
    rng = np.random.default_rng(seed)
    mass, c, I_cm = _random_body(rng)
    plant = MultibodyPlant(0.0)
    body = plant.AddRigidBody("body", SpatialInertia.MakeFromCentralInertia(mass, c, _rotational(I_cm)))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    X_WB = RigidTransform(RollPitchYaw(rng.uniform(-np.pi, np.pi, 3)), rng.normal(size=3))
    plant.SetFreeBodyPose(context, body, X_WB)
    v, vdot = rng.normal(size=6), rng.normal(size=6)  # [w; v] of Bo in W, and their derivatives
    plant.SetVelocities(context, v)
    tau = plant.CalcInverseDynamics(context, vdot, MultibodyForces(plant)) - plant.CalcGravityGeneralizedForces(context)
    R_BW = X_WB.rotation().matrix().T
    g_W = plant.gravity_field().gravity_vector()
    Y = regressor(R_BW @ v[:3], R_BW @ vdot[:3], R_BW @ (vdot[3:] - g_W))
    expected = np.concatenate((R_BW @ tau[3:], R_BW @ tau[:3]))  # [f; n] in B
    np.testing.assert_allclose(Y @ theta_from_body(mass, c, I_cm), expected, atol=1e-11 * (1 + np.abs(expected).max()))


def test_theta_round_trips_through_drakes_spatial_inertia():
    rng = np.random.default_rng(7)
    mass, c, I_cm = _random_body(rng)
    M_OOo_O = SpatialInertia.MakeFromCentralInertia(mass, c, _rotational(I_cm))
    X_OT1 = RigidTransform(RollPitchYaw(0.3, -0.4, 0.9), [-0.12, 0.02, 0.01])
    theta = theta_in_T1(M_OOo_O, X_OT1)
    # Independently: Drake's own shift and re-expression of the inertia about the task frame's origin.
    M = M_OOo_O.Shift(X_OT1.translation()).ReExpress(X_OT1.rotation().inverse())
    np.testing.assert_allclose(theta[4:7], np.diag(M.CalcRotationalInertia().CopyToFullMatrix3()), atol=1e-14)
    m, p_O, I_O = values_in_object_frame(theta, X_OT1)
    assert m == pytest.approx(mass)
    np.testing.assert_allclose(p_O, c, atol=1e-14)
    np.testing.assert_allclose(I_O, I_cm, atol=1e-14)
    assert np.allclose(body_from_theta(theta_from_body(mass, c, I_cm))[2], I_cm)


def test_pseudo_inertia_is_a_point_mass_second_moment():
    c = np.array([0.1, -0.2, 0.3])
    J = pseudo_inertia(theta_from_body(2.0, c, np.zeros((3, 3))))
    np.testing.assert_allclose(J[:3, :3], 2.0 * np.outer(c, c), atol=1e-15)  # sum m p p^T


def test_consistency_agrees_with_drakes_check_and_projection_lands_inside():
    rng = np.random.default_rng(3)
    agree = inconsistent = 0
    for _ in range(300):
        mass, c, I_cm = _random_body(rng)
        theta = theta_from_body(mass, c, I_cm) + rng.normal(scale=[0.5] + [0.05] * 3 + [0.01] * 6)
        valid_drake = theta[0] > 0 and SpatialInertia(
            theta[0], theta[1:4] / theta[0],
            _unit(theta), skip_validity_check=True).IsPhysicallyValid()
        agree += is_consistent(theta) == valid_drake
        projected, changed = project_consistent(theta)
        assert changed != is_consistent(theta, 1e-6)
        assert is_consistent(projected, 0.99e-6)
        inconsistent += not valid_drake
    assert inconsistent > 30 and agree == 300


def _unit(theta):
    from pydrake.multibody.tree import UnitInertia

    G = theta[4:10] / theta[0]
    return UnitInertia(G[0], G[1], G[2], G[3], G[4], G[5])


def test_at_rest_only_mass_and_com_across_gravity_are_known():
    """Static samples (a = alpha = omega = 0) at one orientation: the information tells m
    and the two components of m c across gravity, nothing else."""
    theta = theta_from_body(2.0, np.array([0.02, -0.01, 0.03]), np.diag([0.01, 0.02, 0.025]))
    g_B = np.array([0.0, 0.0, -9.81])
    Y = regressor(np.zeros(3), np.zeros(3), -g_B)
    A, b, yy = np.zeros((10, 10)), np.zeros(10), 0.0
    for _ in range(1000):
        A += Y.T @ Y
        b += Y.T @ (Y @ theta)
        yy += (Y @ theta) @ (Y @ theta)
    sigma_0 = np.array([2.0] + [0.5] * 3 + [0.1] * 6)
    est = estimate_from_information(A, b, yy, 6000.0, 1000, theta * 1.3, sigma_0, 1.0, 100.0)
    np.testing.assert_array_equal(est.known, [True, True, True] + [False] * 7)
    assert est.theta[0] == pytest.approx(2.0, rel=1e-6)
    np.testing.assert_allclose(est.theta[1:3], theta[1:3], rtol=1e-4)  # the prior, 30 % off, pulls ~1e-5
    assert not np.isfinite(est.condition) or est.condition > 1e8


def test_config_names_the_bad_field():
    with pytest.raises(ValueError, match="identification.cutoff_hz"):
        IdentificationConfig(cutoff_hz=600.0).validate(0.001)
    with pytest.raises(ValueError, match="identification.force_sigma"):
        IdentificationConfig(force_sigma=0.0).validate(0.001)
