"""The chapter's own setting in REPRODUCTION.md: the rows of
dualarm_drake.analysis.reproduce.claims_square (dual_ur3e: square J, the pure
(3.40); dual_ur3e_rotated with an off-centre centre of mass; iiwa_ur3e: 12x13 J)
and the torque-limit rows of claims_limits (U12a-c), one test per row.

Each test takes the row's raw measurement (the simulated state, the wrist
reading, the logs) and re-derives the prediction with the explicit matrices of
tests/independent_algebra.py (nothing from dualarm_drake.math.grasp, the
controller or analysis.rest), then asserts it with the row's tolerance.  Rows
that disagree with the chapter assert the disagreement and the explanation
the row gives.  The closed-loop transports are marked slow.
"""

import numpy as np
import pytest
from independent_algebra import check_discrete_lyapunov_certificate, grasp_algebra

from dualarm_drake.analysis import reproduce as R
from dualarm_drake.analysis.certificate import lyapunov_certificate
from dualarm_drake.analysis.reproduce import claims_limits as L
from dualarm_drake.analysis.reproduce import claims_square as S

CLAIM = {f.__name__.removeprefix("claim_"): f for f in R.CLAIMS}
BOX_HALF_WIDTH = 0.08  # m: the UR3e scenarios' box is 0.16 m along x, hand 1 on its -x face centre


@pytest.fixture(scope="module")
def m(measurements):
    return measurements  # the session's (tests/conftest.py): run_all re-uses the rows' runs


def report(row):
    print(f"\n[{row.claim}] {row.verdict}\n  predicted {row.predicted}\n  measured  {row.measured}")


def test_new_rows_are_registered_in_report_order():
    names = [f.__name__ for f in R.CLAIMS]
    assert names.index("claim_11g") < names.index("claim_S3")
    for claim in ("S3", "S4a", "S4b", "S5a", "S5b", "S7", "S8a", "S8b", "S8d", "S10", "S11a", "R3", "R4a", "M3",
                  "M4a", "M4b", "U1d", "U1e", "U12a", "U12b", "U12c"):
        assert claim in CLAIM


def test_settings_are_the_shipped_scenarios(m):
    """The rows' stations and gains are those of the scenario files (read with the app's loader here)."""
    from dualarm_drake.app.scenario import load_scenario

    for name, setting in (("transport_ur3e", S.ur3e(m)), ("transport_mixed", S.mixed(m))):
        sc = load_scenario(name)
        st, ref = setting.station_config, sc.station
        assert st.scene_file == ref.scene_file and st.q_seeds == ref.q_seeds
        assert st.plant_config.time_step == ref.plant_config.time_step
        assert (st.object.mass, st.object.size, st.object.p_OoOcm_O) == (ref.object.mass, ref.object.size,
                                                                          ref.object.p_OoOcm_O)
        np.testing.assert_array_equal(st.object.X_WO.translation, ref.object.X_WO.translation)
        np.testing.assert_array_equal(setting.controller.kp, sc.controller.kp)
        np.testing.assert_array_equal(setting.controller.kd, sc.controller.kd)
        sections = S.scenario_sections(name)
        assert sections["clik"] == sc.clik and sections["duration"] == sc.duration
        assert [w.p_Wa for w in sections["waypoints"]] == [w.p_Wa for w in sc.waypoints]
    assert S.ur3e(m).model.nq_arms == (6, 6) and S.mixed(m).model.nq_arms == (7, 6)
    assert S.ur3e(m).controller.null_space_projector == "none"  # the chapter's (3.40)


# ---------------------------------------------------------------------------
# S, R, M: the rest states (3.39), (3.43), (3.59)


def _pd_case(m, claim, setting, p_G1Ocm_G1):
    row = CLAIM[claim](m)
    report(row)
    d = row.data
    model = setting.model
    n = model.nq
    q = d["x"][:n]
    a = grasp_algebra(model, q, p_G1Ocm_G1)
    assert np.abs(d["x"][n:]).max() < 1e-5  # at rest
    kp_q = np.asarray(d["kp"]) * (d["q_d"] - q)
    predicted = a["Vd"] @ a["JtT_E"] @ kp_q  # (3.39)
    if n == 12:
        np.testing.assert_allclose(a["JtT_E"], np.linalg.inv(a["J"].T), atol=1e-9)  # square: (J^T)# = J^-T
    measured = a["Vd"] @ d["h"]
    assert np.linalg.norm(measured[:3]) > 5.0
    np.testing.assert_allclose(measured, predicted, atol=1e-3 * np.abs(predicted).max())
    assert row.passed
    return measured


def _filtered_case(m, claim, pd_claim, setting, p_G1Ocm_G1):
    row = CLAIM[claim](m)
    report(row)
    model = setting.model
    n = model.nq
    h_int = grasp_algebra(model, row.data["x"][:n], p_G1Ocm_G1)["Vd"] @ row.data["h"]
    pd = CLAIM[pd_claim](m).data
    h_int_pd = grasp_algebra(model, pd["x"][:n], p_G1Ocm_G1)["Vd"] @ pd["h"]
    assert np.abs(h_int).max() <= 1e-3 * np.abs(h_int_pd).max()
    assert row.passed


def test_S3_pd_builds_3_39_on_square_J(m):
    _pd_case(m, "S3", S.ur3e(m), [BOX_HALF_WIDTH, 0, 0])


def test_S4a_pure_filter_builds_no_internal_force(m):
    _filtered_case(m, "S4a", "S3", S.ur3e(m), [BOX_HALF_WIDTH, 0, 0])


def test_S4b_rest_state_satisfies_3_43_with_J_inverse(m):
    row = CLAIM["S4b"](m)
    report(row)
    d = row.data
    model = S.ur3e(m).model
    q = d["x"][:12]
    a = grasp_algebra(model, q, [BOX_HALF_WIDTH, 0, 0])
    kp_q = np.asarray(d["kp"]) * (d["q_d"] - q)
    assert np.abs(kp_q).max() > 0.5  # the set point is not reached
    np.testing.assert_allclose(a["W"] @ np.linalg.solve(a["J"].T, kp_q), 0.0, atol=1e-3 * np.abs(kp_q).max())
    assert row.passed


def test_R3_R4a_rotated_bases_off_centre_com(m):
    setting = S.ur3e_rotated(m)
    q0 = setting.q0
    assert q0[0] == pytest.approx(np.radians(-30.0), abs=1e-6) and q0[6] == pytest.approx(np.radians(20.0), abs=1e-6)
    com = np.array([BOX_HALF_WIDTH, 0, 0]) + S.ROTATED_COM  # G1 is O shifted by -x half width, same orientation
    _pd_case(m, "R3", setting, com)
    _filtered_case(m, "R4a", "R3", setting, com)


def test_M3_M4a_mixed_pair_3_39_and_3_43(m):
    setting = S.mixed(m)
    _pd_case(m, "M3", setting, [BOX_HALF_WIDTH, 0, 0])
    _filtered_case(m, "M4a", "M3", setting, [BOX_HALF_WIDTH, 0, 0])


def test_M4b_mixed_pair_rest_state(m):
    row = CLAIM["M4b"](m)
    report(row)
    d = row.data
    q = d["x"][:13]
    a = grasp_algebra(S.mixed(m).model, q, [BOX_HALF_WIDTH, 0, 0])
    kp_q = np.asarray(d["kp"]) * (d["q_d"] - q)
    tol = 1e-3 * np.abs(kp_q).max()
    np.testing.assert_allclose(a["W"] @ a["JtT_M"] @ kp_q, 0.0, atol=tol)
    np.testing.assert_allclose(a["N_M"] @ kp_q, 0.0, atol=tol)
    assert np.abs(kp_q).max() > 0.5
    assert row.passed


def test_S7_arm_gravity_error_3_59(m):
    row = CLAIM["S7"](m)
    report(row)
    d = row.data
    q = d["x"][:12]
    a = grasp_algebra(S.ur3e(m).model, q, [BOX_HALF_WIDTH, 0, 0])
    predicted = -a["Vd"] @ np.linalg.solve(a["J"].T, (1 - d["factor"]) * a["g"])  # -V# J^-T (g - g^)
    np.testing.assert_allclose(a["Vd"] @ d["h"], predicted, atol=1e-3 * np.abs(predicted).max())
    assert row.passed


# ---------------------------------------------------------------------------
# S5: V and the power balance (documented disagreements)


def test_S5a_V_increases_only_after_it_settled(m):
    row = CLAIM["S5a"](m)
    report(row)
    d = row.data
    V, t = d["V"], d["t"]
    dV = np.diff(V)
    drop = V[0] - V[-1]
    assert (dV.max() <= 1e-9 * drop) == row.passed
    assert not row.passed and "floor" in row.disagreement
    assert t[np.argmax(dV > 0)] > 0.5  # non-increasing through the transient
    assert dV.max() < 1e-8 * V[-1]  # the increases: a floor relative to V, not the transient
    assert d["speed"] < 1e-5


def test_S5b_power_balance_first_order_after_the_start(m):
    row = CLAIM["S5b"](m)
    report(row)
    d = row.data
    assert not row.passed and d["worst_t"] == [0.0, 0.0]
    assert d["late_relative"][1] / d["late_relative"][0] == pytest.approx(0.5, abs=0.1)
    assert max(d["late_relative"]) < 0.01


# ---------------------------------------------------------------------------
# S8: the force loop on square J


def test_S8a_force_loop_regulates(m):
    row = CLAIM["S8a"](m)
    report(row)
    for hd, x, h, saturated in row.data["cases"]:
        a = grasp_algebra(S.ur3e(m).model, x[:12], [BOX_HALF_WIDTH, 0, 0])
        np.testing.assert_allclose(a["Vd"] @ h, hd, atol=0.01 * np.linalg.norm(hd))
        assert not saturated
    assert row.passed


def test_S8b_stability_bound(m):
    row = CLAIM["S8b"](m)
    report(row)
    assert row.data["low"] <= 1.03 and row.data["high"] >= 0.97
    stable = [k for k, _, s in row.data["history"] if s]
    unstable = [k for k, _, s in row.data["history"] if not s]
    assert max(stable) < min(unstable)
    assert row.passed


def test_S8d_squeeze_channel_is_the_outlier(m):
    row = CLAIM["S8d"](m)
    report(row)
    ev = row.data["eigenvalues"]
    near = ev[np.argsort(np.abs(ev + 0.5))[:6]]
    assert np.sum(np.abs(near + 0.5) <= 0.07) == 5  # five channels at -K_F
    assert row.data["outlier_along_grasp_axis"] > 0.99
    assert -0.5 < row.data["outlier"].real < 0.0  # still stable, less gain
    assert not row.passed and "squeeze" in row.disagreement


# ---------------------------------------------------------------------------
# S10, S11a: the certificate on square J


def _certified(A):
    check_discrete_lyapunov_certificate(A, lyapunov_certificate(A))


def test_S10_certified(m):
    row = CLAIM["S10"](m)
    report(row)
    A = row.data["A"]
    assert A.shape == (36, 36)  # plant 24 + wrist reading 12
    assert np.abs(np.linalg.eigvals(A)).max() < 1.0
    _certified(A)
    assert row.passed


def test_S11a_square_J_rest_state_isolated_and_certified(m):
    """The chapter's statement in its own setting: no eigenvalue on the unit
    circle (the 7-joint 11a has two at 1), and a certificate."""
    row = CLAIM["S11a"](m)
    report(row)
    ev = np.linalg.eigvals(row.data["A"])
    assert np.abs(ev - 1.0).min() > 1e-3
    assert np.abs(ev).max() < 1.0 - 1e-3
    _certified(row.data["A"])
    assert row.passed


# ---------------------------------------------------------------------------
# U12: torque limits


def _static_share(setting, parts, xs, p_G1Ocm_G1):
    limits = parts.plant.GetEffortUpperLimits()
    m_o = parts.config.object.mass
    g_o = np.r_[0.0, 0.0, m_o * 9.81, 0.0, 0.0, 0.0]  # the object's weight, held: -m g_vec
    share = np.zeros(parts.nq)
    for x in xs[::50]:
        a = grasp_algebra(parts.control_model, x[:parts.nq], p_G1Ocm_G1)
        share = np.maximum(share, np.abs(a["g"] + a["J"].T @ a["Wp"] @ g_o) / limits)
    return share


@pytest.mark.slow
@pytest.mark.parametrize("claim, scenario", [("U12a", "transport_ur3e"), ("U12b", "transport_mixed")])
def test_U12_transports_stay_inside_the_limits(m, claim, scenario):
    row = CLAIM[claim](m)
    report(row)
    runs = {mode: m.peek(("transport", scenario, mode)) for mode in ("pd", "filtered")}
    parts = runs["pd"]["parts"]
    predicted = _static_share(None, parts, runs["filtered"]["x"], [BOX_HALF_WIDTH, 0, 0])
    np.testing.assert_allclose(predicted, row.data["predicted"], atol=1e-9)
    limits = parts.plant.GetEffortUpperLimits()
    for r in runs.values():
        share = np.abs(r["tau_commanded"]).max(axis=0) / limits
        assert abs(share.max() - predicted.max()) <= 0.03
        assert share.max() < 0.32  # the ur3e helper's 28 % peak, with margin
        assert not np.any(r["saturated"] > 0)
    assert row.passed


def test_U12c_sideways_step_leaves_the_limits(m):
    """First tick from the laws written out here; the filtered law asks several
    times PD's torque and saturates; both converge under the plant's clamping."""
    row = CLAIM["U12c"](m)
    report(row)
    setting = S.ur3e(m)
    a = grasp_algebra(setting.model, setting.q0, [BOX_HALF_WIDTH, 0, 0])
    kp = np.asarray(setting.controller.kp)
    limits = setting.parts.plant.GetEffortUpperLimits()
    g_o = np.r_[0.0, 0.0, setting.parts.config.object.mass * 9.81, 0.0, 0.0, 0.0]
    for dy in L.STEP_Y:
        d = row.data["steps"][dy]
        kp_q = kp * (d["q_d"] - setting.q0)
        pd = kp_q + a["g"] + a["J"].T @ a["Wp"] @ g_o  # (3.38)
        filtered = a["g"] + a["J"].T @ a["Wp"] @ (a["W"] @ np.linalg.solve(a["J"].T, kp_q) + g_o)  # (3.40)
        np.testing.assert_allclose(d["tau0"]["pd"], pd, atol=1e-6 * np.abs(pd).max())
        np.testing.assert_allclose(d["tau0"]["filtered"], filtered, atol=1e-6 * np.abs(filtered).max())
        ratio = np.abs(filtered / limits).max() / np.abs(pd / limits).max()
        assert ratio > 4.0
        assert d["saturated"]["filtered"] > 0 and np.abs(filtered / limits).max() > 2.0
        assert not d["diverged"]["filtered"] and not d["diverged"]["pd"]
    assert row.data["steps"][0.02]["saturated"]["pd"] == 0
    assert row.passed


@pytest.mark.slow
def test_simulate_summary_counts_saturated_samples(tmp_path, capsys):
    """transport_ur3e with its carry replaced by an 8 cm sideways dash and -15 deg turn in 0.1 s leaves
    the limits (the filtered law asks 1.4 times a limit); `dualarm simulate` prints the
    saturated-sample count of its metrics."""
    import json
    import re

    import yaml

    from dualarm_drake.app.cli import main

    raw = yaml.safe_load((S.SCENARIOS / "transport_ur3e.yaml").read_text())
    raw["name"] = "transport_ur3e_fast"
    raw["duration"] = 0.5
    raw["waypoints"] = [dict(name="dash", duration=0.1, p_Wa=[0.0, 0.08, 0.85], rpy_Wa_deg=[0.0, 0.0, -15.0])]
    path = tmp_path / "fast.yaml"
    path.write_text(yaml.safe_dump(raw))
    out = tmp_path / "out"
    main(["simulate", str(path), "--no-replay", "--no-plots", "--out", str(out)])
    text = capsys.readouterr().out
    # the summary's line: "saturated samples (a joint at its effort limit)   <count> of <samples> logged"
    match = re.search(r"saturated samples \(a joint at its effort limit\)\s+(\d+) of \d+ logged", text)
    assert match, text
    metrics = json.loads(next(out.glob("*metrics*.json")).read_text())
    assert int(match.group(1)) == metrics["saturated_samples"] > 0
