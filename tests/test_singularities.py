"""The UR3e's singularities (dualarm_drake.station.singularities) against Drake's
geometric Jacobian of the model: the closed-form det J, sigma_min -> 0 on the
three singular sets, and sigma_min well away from 0 at the scenario postures."""

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable
from ur3e_statics import ur3e_plant

from dualarm_drake.station.singularities import (
    SINGULARITY_KINDS,
    jacobian_sigma_min,
    jacobian_singular_values,
    ur3e_dh_lengths,
    ur3e_jacobian_determinant,
    ur3e_shoulder_distance,
    ur3e_singular_configurations,
    ur3e_singularity_measures,
)

# The scenario postures (transport_ur3e and transport_mixed: the hold at the start
# and at the end of the carry, tests/test_ur3e_scenes.py) and the table's nominal.
HOLD = [0.0, -1.2174, 2.1105, 2.2485, -1.5708, 0.0]
END_ARM_1 = [0.3523, -1.0486, 1.4259, 2.7643, -2.1849, 0.0]
END_ARM_2 = [0.0117, -1.5118, 2.0577, 2.5958, -1.8443, 0.0]
NOMINAL = [0.0, -1.2, 1.6, -1.97, -1.5708, 0.0]


@pytest.fixture(scope="module")
def arm():
    plant, instance = ur3e_plant()
    return plant, instance, plant.GetFrameByName("ur_tool0", instance)


def _J(plant, frame, q):
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    W = plant.world_frame()
    return context, plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame, np.zeros(3), W, W)


def test_dh_lengths_are_the_tables():
    assert ur3e_dh_lengths() == pytest.approx(
        {"d1": 0.152, "a2": -0.244, "a3": -0.213, "d4": 0.131, "d5": 0.085, "d6": 0.092}, abs=1e-15)


def test_closed_form_determinant_matches_drakes_jacobian(arm):
    """det J (linear rows first) = a2 a3 s3 s5 (a2 c2 + a3 c23 + d5 s234) at random q."""
    plant, _, frame = arm
    rng = np.random.default_rng(3)
    for _ in range(100):
        q = rng.uniform(-np.pi, np.pi, 6)
        _, J = _J(plant, frame, q)
        det = np.linalg.det(np.vstack([J[3:], J[:3]]))
        assert det == pytest.approx(ur3e_jacobian_determinant(q), rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("q_near", [HOLD, END_ARM_1, NOMINAL], ids=["hold", "end", "nominal"])
@pytest.mark.parametrize("kind", SINGULARITY_KINDS)
def test_sigma_min_vanishes_on_each_singular_set(arm, q_near, kind):
    """At the closed-form configuration sigma_min of Drake's 6x6 J is 0 to
    round-off, and it grows linearly leaving it (a simple zero: doubling the
    step doubles sigma_min), while the other two measures stay away from 0."""
    plant, instance, frame = arm
    q = ur3e_singular_configurations(q_near)[kind]
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    assert np.all(lo <= q) and np.all(q <= hi)
    context, _ = _J(plant, frame, q)
    assert jacobian_sigma_min(plant, context, frame, instance) < 1e-12
    measures = ur3e_singularity_measures(q)
    assert measures[kind] < 1e-12
    assert min(v for k, v in measures.items() if k != kind) > 0.05, measures
    # Leave the set along a joint that moves off it at first order: q5, q3, or
    # for the shoulder the one of q2, q3, q4 that moves the wrist point most.
    joint = {"wrist": 4, "elbow": 2}.get(kind)
    if joint is None:
        def slope(j):
            dq = np.zeros(6)
            dq[j] = 1e-6
            return abs(ur3e_shoulder_distance(q + dq) - ur3e_shoulder_distance(q - dq))

        joint = max((1, 2, 3), key=slope)
    sigma = []
    for eps in (1e-4, 2e-4):
        q_off = q.copy()
        q_off[joint] += eps
        context, _ = _J(plant, frame, q_off)
        sigma.append(jacobian_sigma_min(plant, context, frame, instance))
    assert sigma[0] > 1e-7 and sigma[1] / sigma[0] == pytest.approx(2.0, rel=1e-3)


@pytest.mark.parametrize("q", [[0.0, -1.0, 0.7, 0.3, np.pi, 0.0], [0.0, -1.0, np.pi, 0.3, 1.0, 0.0]],
                         ids=["wrist-q5-pi", "elbow-folded"])
def test_the_other_branches_of_the_wrist_and_elbow_sets(arm, q):
    plant, instance, frame = arm
    context, _ = _J(plant, frame, q)
    assert jacobian_sigma_min(plant, context, frame, instance) < 1e-12


@pytest.mark.parametrize("q", [HOLD, END_ARM_1, END_ARM_2], ids=["hold", "end-arm-1", "end-arm-2"])
def test_scenario_postures_are_well_conditioned(arm, q):
    plant, instance, frame = arm
    context, J = _J(plant, frame, q)
    sigma = jacobian_singular_values(plant, context, frame, instance)
    np.testing.assert_allclose(sigma, np.linalg.svd(J, compute_uv=False), rtol=1e-12)
    assert sigma[-1] > 0.1
    m = ur3e_singularity_measures(q)
    assert m["wrist"] > 0.8 and m["elbow"] > 0.8 and m["shoulder"] > 0.18, m


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="6 finite UR3e joint angles"):
        ur3e_singularity_measures([0.0] * 7)
    with pytest.raises(ValueError, match="6 finite UR3e joint angles"):
        ur3e_singular_configurations([0.0, 0.0, np.nan, 0.0, 0.0, 0.0])
    # Upper arm level (q2 = 0) and the wrist pitched down (q2 + q3 + q4 = -pi/2):
    # |a2 + d5 sin(q234)| = 0.329 m > |a3| = 0.213 m, so no q3 brings the wrist
    # point back over the base.
    with pytest.raises(ValueError, match="no shoulder-singular configuration"):
        ur3e_singular_configurations([0.0, 0.0, 0.5, -0.5 - np.pi / 2, 1.0, 0.0])
