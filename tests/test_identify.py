"""`dualarm identify` in Simulator runs: an object with an off-centre centre of mass,
held by the shipped iiwa and UR3e scenes, identified from the wrist wrenches
against the built plant's own SpatialInertia (the identifier's prior is a wrong
guess, a centred box 25 % heavier); the prior and the object-frame report in the
identifier's frame, task frame T1, where it differs from grasp frame G1 (the opposed
grasps' scene); the seeded wrist faults against what they
predict (a force bias b_f: a mass error -b_f . g / |g|^2; noise: standard
deviations that scale with its sigma); and the command's refusals."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from dualarm_drake.app.cli import main
from dualarm_drake.app.identify import ExcitationConfig, IdentifyResult, report, run_identification
from dualarm_drake.app.scenario import load_scenario, validate_scenario
from dualarm_drake.diagram.faults import FaultConfig
from dualarm_drake.station.held_object import ObjectConfig, object_spatial_inertia
from dualarm_drake.station.station import MakeDualArmStation, TaskFrameNote
from dualarm_drake.systems.object_identification import ObjectIdentification, station_prior, theta_in_T1

COM = [0.03, -0.02, 0.015]  # p_OoOcm_O of the held object (m)
#: The UR3e's box is small (I ~ 0.005 kg m^2): 7 deg in 0.6 s leaves its inertia under the
#: stated wrist noise, so its excitation turns further, faster (within its limits).
EXCITATION = {"transport": ExcitationConfig(),
              "transport_ur3e": ExcitationConfig(angle_deg=15.0, segment=0.4, rest=0.3, settle=0.2)}
NOISE = np.array([1.0] * 3 + [0.1] * 3 + [1.0] * 3 + [0.1] * 3)  # wrist sigma (N, N m), above the stated 0.5, 0.05
BIAS = np.array([0.0, 0.0, -1.0] + [0.0] * 9)  # hand 1's force, 1 N along gravity


def _identify(name, **faults):
    """(report, truth) of one identify run of scene `name` with the off-centre object;
    truth = (mass, p_OoOcm_O, I_OcmOcm_O, theta in T1 about p_1) of the built plant's object body."""
    scenario = load_scenario(name, validate=False)
    scenario.station.object.p_OoOcm_O = list(COM)
    scenario.faults = FaultConfig(**faults)
    validate_scenario(scenario)
    station = MakeDualArmStation(scenario.station)
    M_BBo_B = station.object_body.CalcSpatialInertiaInBodyFrame(station.plant.CreateDefaultContext())
    com = M_BBo_B.get_com()
    truth = (M_BBo_B.get_mass(), com, M_BBo_B.Shift(com).CalcRotationalInertia().CopyToFullMatrix3(),
             theta_in_T1(M_BBo_B, station.X_OT1))
    obj = scenario.station.object
    guess = SimpleNamespace(config=SimpleNamespace(object=ObjectConfig(mass=1.25 * obj.mass, size=list(obj.size))),
                            X_OT1=station.X_OT1)
    theta_0, sigma_0 = station_prior(guess)
    assert np.allclose(theta_0, theta_in_T1(object_spatial_inertia(guess.config.object), station.X_OT1))
    result = run_identification(scenario, EXCITATION[name], theta_0=theta_0, sigma_0=sigma_0)
    return report(result), truth


@pytest.fixture(scope="module", params=sorted(EXCITATION))
def clean(request):
    return (request.param, *_identify(request.param))


@pytest.fixture(scope="module")
def noisy():
    """The UR3e scene with wrist noise NOISE and 2 NOISE (other seeds)."""
    return [_identify("transport_ur3e", seed=seed, wrist_noise_sigma=list(scale * NOISE))
            for seed, scale in ((1, 1.0), (2, 2.0))]


def _assert_covered(rep, truth, k=3.0):
    mass, com, I_cm, _ = truth
    dm, dc = rep["mass"]["value"] - mass, np.asarray(rep["com"]["value"]) - com
    assert abs(dm) <= k * rep["mass"]["std"], (dm, rep["mass"]["std"])
    assert np.all(np.abs(dc) <= k * np.asarray(rep["com"]["std"])), (dc, rep["com"]["std"])
    dI = np.asarray(rep["inertia"]["value"]) - I_cm
    assert np.all(np.abs(dI) <= k * np.asarray(rep["inertia"]["std"])), (dI, rep["inertia"]["std"])


def test_identify_recovers_the_plants_object(clean):
    """m within 1 %, the COM within 2 mm, the principal moments within 10 %, every
    parameter known, and the reported standard deviations cover the errors (3 sigma)."""
    name, rep, truth = clean
    mass, com, inertia, _ = truth
    assert all(p["known"] for p in rep["parameters_T1"]), [p["name"] for p in rep["parameters_T1"] if not p["known"]]
    assert abs(rep["mass"]["value"] - mass) <= 0.01 * mass
    assert np.linalg.norm(np.asarray(rep["com"]["value"]) - com) <= 2e-3
    moments, true_moments = np.linalg.eigvalsh(rep["inertia"]["value"]), np.linalg.eigvalsh(inertia)
    np.testing.assert_array_less(np.abs(moments - true_moments), 0.1 * true_moments)
    _assert_covered(rep, truth)
    assert not rep["projected"]


def test_opposed_grasps_prior_and_report_are_in_the_task_frame():
    """transport_opposed (task frames chosen as O, rotated from the grasp frames) with an
    off-centre COM: the prior equals the plant's object body in the identifier's frame T1
    (the plant's task frame on arm 1), and the report of that exact T1 estimate gives back
    the body's mass, COM and central inertia in O."""
    scenario = load_scenario("transport_opposed", validate=False)
    scenario.station.object.p_OoOcm_O = list(COM)
    with pytest.warns(TaskFrameNote):
        validate_scenario(scenario)
        station = MakeDualArmStation(scenario.station)
    plant = station.plant
    context = plant.CreateDefaultContext()
    M_BBo_B = station.object_body.CalcSpatialInertiaInBodyFrame(context)
    mass, com = M_BBo_B.get_mass(), M_BBo_B.get_com()
    I_cm = M_BBo_B.Shift(com).CalcRotationalInertia().CopyToFullMatrix3()
    # T1 on the object from the plant's frames (the weld fixes it for every q).
    X_BT1 = plant.CalcRelativeTransform(context, station.object_body.body_frame(), station.arms.task_frames[0])
    X_BG1 = plant.CalcRelativeTransform(context, station.object_body.body_frame(), station.arms.grasp_frames[0])
    assert not np.allclose(X_BT1.rotation().matrix(), X_BG1.rotation().matrix(), atol=0.1)  # the frames differ
    R, p = X_BT1.rotation().matrix(), X_BT1.translation()
    c = R.T @ (com - p)  # p_T1Ocm_T1
    I_T1 = R.T @ I_cm @ R + mass * ((c @ c) * np.eye(3) - np.outer(c, c))  # parallel axes to p_1
    theta = np.concatenate(([mass], mass * c, np.diag(I_T1), [I_T1[0, 1], I_T1[0, 2], I_T1[1, 2]]))
    theta_0, _ = station_prior(station)
    np.testing.assert_allclose(theta_0, theta, atol=1e-12)
    std = 1e-6 * np.ones(10)
    exact = ObjectIdentification(theta, theta, std, np.diag(std**2), np.full(10, 1e6), np.ones(10, bool), 1.0,
                                 False, 1)
    rep = report(IdentifyResult(np.zeros(1), np.zeros((1, 43)), exact, theta_0, station.X_OT1, 0.0))
    assert rep["mass"]["value"] == pytest.approx(mass)
    np.testing.assert_allclose(rep["com"]["value"], com, atol=1e-9)
    np.testing.assert_allclose(rep["com"]["scenario"], com, atol=1e-12)
    np.testing.assert_allclose(rep["inertia"]["value"], I_cm, atol=1e-9)


def test_noise_is_covered_and_scales_the_standard_deviations(noisy):
    """Wrist noise sigma and 2 sigma: every parameter the data tell (m and m c across
    gravity at least) lies within 3 reported sigma of the plant's, every reported standard
    deviation doubles (within 10 %), and the inertia, some of whose entries this noise leaves
    under-excited, is reported as unknown rather than as numbers."""
    (rep1, truth), (rep2, _) = noisy
    theta = truth[3]
    for rep in (rep1, rep2):
        known = [i for i, p in enumerate(rep["parameters_T1"]) if p["known"]]
        assert {0, 1, 2} <= set(known) and not set(range(4, 10)) <= set(known), known
        for i in known:
            p = rep["parameters_T1"][i]
            assert abs(p["value"] - theta[i]) <= 3 * p["std"], (p, theta[i])
        assert rep["inertia"]["value"] is None
    ratios = [p2["std"] / p1["std"] for p1, p2 in zip(rep1["parameters_T1"], rep2["parameters_T1"])]
    np.testing.assert_allclose(ratios, 2.0, rtol=0.1)


def test_force_bias_gives_the_mass_error_it_predicts():
    """A bias b_f on hand 1's force reads as a weight: the mass error is
    -b_f . g / |g|^2 (the static rows f = m (a - g) + b_f), within 3 % of it."""
    rep, truth = _identify("transport_ur3e", wrist_bias=list(BIAS))
    g_W = np.array([0.0, 0.0, -9.81])
    predicted = -BIAS[:3] @ g_W / (g_W @ g_W)
    assert rep["mass"]["value"] - truth[0] == pytest.approx(predicted, rel=0.03)


def test_an_excitation_beyond_a_limit_is_refused_before_the_run(tmp_path, capsys):
    """The iiwa's z rotation in 0.3 s asks joint 1 for more than its velocity limit: refused,
    naming the limit and the joint, before any simulation (nothing written)."""
    out = tmp_path / "fast"
    assert main(["identify", "transport", "--out", str(out), "--segment", "0.3"]) == 2
    err = capsys.readouterr().err
    assert "velocity limit" in err and "iiwa_joint_1" in err, err
    assert not (out / "identified.json").exists()


def test_an_unexcited_estimate_says_so_instead_of_numbers(tmp_path, capsys):
    """A 0.5 deg, 2 mm excitation tells the mass (the rest does) but not the inertia: the
    inertia prints as 'not excited', identified.json holds null, no object block."""
    out = tmp_path / "still"
    code = main(["identify", "transport_ur3e", "--out", str(out), "--angle-deg", "0.5", "--shift", "0.002",
                 "--segment", "0.1", "--rest", "0.2", "--settle", "0.1"])
    printed = capsys.readouterr().out
    assert code == 1
    rep = json.loads((out / "identified.json").read_text())
    assert rep["inertia"]["value"] is None and rep["mass"]["value"] == pytest.approx(1.5, rel=1e-3)
    rows = {line.split()[0]: line for line in printed.splitlines() if line.strip()}
    assert "not excited" in rows["I_xx"] and "not excited" not in rows["m"], printed
    assert "did not tell every parameter" in printed
    assert not (out / "object.yaml").exists()
