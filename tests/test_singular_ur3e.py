"""A 6-joint arm's singularities in REPRODUCTION.md: rows U1d
(the damped CLIK driven through a UR3e wrist singularity) and U1e (the
controller's (J^T)# at the same configurations).

The wrist set and the task Jacobian are re-derived here from Drake's plant
(tests/independent_algebra.py and the closed form sin q5 = 0); the damped
least-squares bound |J^T (J J^T + lambda^2 I)^-1 x| <= |x| / (2 lambda) is
checked sample by sample, and the controller's task torque J^T W# W J^-T tau_j
is recomputed with explicit matrices.
"""

import numpy as np
import pytest
from independent_algebra import grasp_algebra

from dualarm_drake.analysis import reproduce as R
from dualarm_drake.analysis.reproduce import claims_limits as L
from dualarm_drake.analysis.reproduce import claims_square as S

CLAIM = {f.__name__.removeprefix("claim_"): f for f in R.CLAIMS}
P_G1OCM = [0.08, 0.0, 0.0]


@pytest.fixture(scope="module")
def m(measurements):
    return measurements  # the session's (tests/conftest.py): run_all re-uses the rows' runs


@pytest.fixture(scope="module")
def u1d(m):
    row = CLAIM["U1d"](m)
    print(f"\n[{row.claim}] {row.verdict}\n  predicted {row.predicted}\n  measured  {row.measured}")
    return row


def task_jacobian(model, q):
    a = grasp_algebra(model, q, P_G1OCM)
    J1, J2 = a["J"][:6, :6], a["J"][6:, 6:]
    return np.block([[0.5 * J1, 0.5 * J2], [-J1, J2]])  # (3.24)-(3.25): absolute, relative rows


def test_wrist_path_crosses_the_wrist_set(m):
    setting = S.ur3e(m)
    path = L.wrist_path(setting.q0, 6)
    q5 = np.array([path(t)[4] for t in np.linspace(0, 2, 201)])
    assert q5[0] == pytest.approx(-L.WRIST_SWEEP) and q5[-1] == pytest.approx(L.WRIST_SWEEP)
    assert np.all(np.diff(q5) >= 0)
    # at q5 = 0 arm 1's J_WG1 (Drake's, independent algebra) loses rank: joints 4 and 6 turn about one axis
    q = path(1.0)
    J1 = grasp_algebra(setting.model, q, P_G1OCM)["J"][:6, :6]
    assert np.linalg.svd(J1, compute_uv=False)[-1] < 1e-9
    assert np.linalg.svd(J1, compute_uv=False)[-2] > 0.05


def test_U1d_clik_reports_the_damped_region(m, u1d):
    """The CLIK's sigma_min output is sigma_min of J at its q_d (checked here),
    drops below the threshold exactly where arm 1's wrist nears sin q5 = 0."""
    d = u1d.data
    model = S.ur3e(m).model
    for n in list(d["damped"][::40]) + [0, len(d["t"]) - 1]:
        sigma = np.linalg.svd(task_jacobian(model, d["q_d"][n]), compute_uv=False)[-1]
        assert d["sigma_min"][n] == pytest.approx(sigma, rel=2e-3, abs=1e-6)
    assert d["sigma_min"].min() < 1e-3  # it does reach the singularity
    assert np.abs(np.sin(d["q_d"][:, 4])).min() < 1e-2
    inside = d["sigma_min"] < d["threshold"]
    assert inside.sum() == len(d["damped"]) > 50
    # the damped region is the stretch around the crossing, not the start or the end
    assert not inside[:500].any() and not inside[-500:].any()
    np.testing.assert_allclose(d["sin_q5"], np.abs(np.sin(d["q_d"][:, 4])), atol=1e-12)


def test_U1d_damped_qdot_bound(m, u1d):
    """|qdot| <= |v_d + K e| / (2 lambda), lambda^2 = (1 - (sigma/threshold)^2) lambda_max^2,
    at every damped sample, and qdot is the damped step J^T (J J^T + lambda^2 I)^-1 (v_d + K e)
    with J from Drake's plant here; the undamped J^-1 x is far larger."""
    d = u1d.data
    model = S.ur3e(m).model
    worst, undamped = 0.0, 0.0
    for i, n in enumerate(d["damped"]):
        J = task_jacobian(model, d["q_d"][n])
        sigma = np.linalg.svd(J, compute_uv=False)[-1]
        lam2 = (1 - (sigma / d["threshold"]) ** 2) * d["lambda_max"] ** 2
        x = d["v_d"][i] + d["k"] * d["e"][n]
        qdot = d["qdot_d"][n]
        worst = max(worst, np.linalg.norm(qdot) / (np.linalg.norm(x) / (2 * np.sqrt(lam2))))
        np.testing.assert_allclose(qdot, J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(12), x), rtol=1e-6,
                                   atol=1e-9)  # the damped step, written out
        undamped = max(undamped, np.linalg.norm(np.linalg.solve(J, x)))
    print(f"worst |qdot| / bound {worst:.3g}; undamped up to {undamped:.3g} rad/s")
    assert worst <= 1.0 + 1e-9
    assert undamped == pytest.approx(d["undamped"], rel=1e-6)
    assert undamped > 20 * np.linalg.norm(d["qdot_d"], axis=1).max()
    assert np.linalg.norm(d["qdot_d"], axis=1).max() < 5.0
    assert u1d.passed


def damped_lambda2(sigma, threshold=0.05, lambda_max=0.1):
    """The schedule written out: 0 at and above the threshold, (1 - (sigma/threshold)^2) lambda_max^2 below."""
    return 0.0 if sigma >= threshold else (1.0 - (sigma / threshold) ** 2) * lambda_max ** 2


def test_U1e_controller_pinv_is_damped_and_says_so(m, u1d):
    """U1e: the filtered law's task torque, recomputed here as J^T W# W (J^T)#_lambda tau_j
    with explicit (J_i J_i^T + lambda_i^2 I)^-1 J_i per arm, matches the controller's,
    stays inside the damped bound where the undamped J^-T leaves it (growing like
    1/sigma_min), and the "damped" flag is set exactly where sigma_min(J_i) < 0.05."""
    row = CLAIM["U1e"](m)
    print(f"\n[{row.claim}] {row.verdict}\n  predicted {row.predicted}\n  measured  {row.measured}")
    d = row.data
    assert d["threshold"] == 0.05 and d["lam"] == 0.1  # the defaults the schedule above writes out
    model = S.ur3e(m).model
    k = int(np.argmin(d["sigma_min"]))
    for n in (0, k, len(d["t"]) - 1):
        a = grasp_algebra(model, d["q"][n], d["p_G1Ocm_G1"])
        J = a["J"]
        y = []
        for i in (0, 1):
            J_i, t_i = J[6 * i:6 * i + 6, 6 * i:6 * i + 6], d["tau_j"][6 * i:6 * i + 6]
            s_i = np.linalg.svd(J_i, compute_uv=False)[-1]
            assert d["sigma_port"][n][i] == pytest.approx(s_i, rel=1e-9)
            assert d["damped"][n][i] == float(s_i < 0.05)
            y.append(np.linalg.solve(J_i @ J_i.T + damped_lambda2(s_i) * np.eye(6), J_i @ t_i))
        task = J.T @ a["Wp"] @ a["W"] @ np.concatenate(y)
        np.testing.assert_allclose(d["task_torque"][n], task, atol=1e-9 * np.abs(task).max())
        undamped = J.T @ a["Wp"] @ a["W"] @ np.linalg.solve(J.T, d["tau_j"])
        assert d["undamped"][n] == pytest.approx(np.linalg.norm(undamped), rel=1e-7)
        assert d["sigma_min"][n] == pytest.approx(np.linalg.svd(J, compute_uv=False)[-1], rel=1e-9)
    assert d["damped"][k].any() and not d["damped"][0].any()
    assert np.all(d["task"] <= d["bound"])
    assert d["task"][k] < 0.5 * d["undamped"][k]
    assert d["task"][0] == pytest.approx(d["undamped"][0], rel=1e-9)  # above the threshold: the undamped law
    near = d["sigma_min"] < 0.02
    product = d["undamped"][near] * d["sigma_min"][near]
    assert product.max() / product.min() < 3.0  # undamped ~ 1/sigma_min
    assert row.passed
