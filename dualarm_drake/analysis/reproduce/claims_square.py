"""The chapter's own setting: two 6-joint arms, square J (12x12),
the chapter's (3.40) without a null-space term; and the mixed pair (12x13 J).

The settings are the shipped scenarios' (dualarm_drake/scenarios/transport_ur3e.yaml,
transport_mixed.yaml): their station and controller sections are read here with
Drake's yaml_load_typed (the typed Scenario lives in app/, above this layer), so
the scene, the box, the seeds and the UR3e's gains are the scenario's.  Each
setting is its own `Measurements` (the harness of the 7-joint rows, with the
scene's station and gains), kept in the main one's cache, and the 7-joint
claim functions are measured again on it: the same set points (the box 4 mm
shorter, g^ = 0.95 g, the force set points), the same predictions, evaluated
at the measured state of this scene.

  S*  dual_ur3e (square J), projector "none": (J^T)# = J^-T, N = 0
  R*  dual_ur3e_rotated (bases turned 30 / 160 deg) with the box's centre of
      mass off-centre: the rest-state rows 3, 4a
  M*  iiwa_ur3e (iiwa 14 + UR3e, 12x13 J): (3.39) and (3.43)
"""

import dataclasses
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_typed

from dualarm_drake.analysis.certificate import lyapunov_certificate
from dualarm_drake.analysis.energy import power_balance
from dualarm_drake.analysis.reproduce.claims_force import claim_8a, claim_8b, claim_8d
from dualarm_drake.analysis.reproduce.claims_rest import claim_3, claim_4a, claim_4b, claim_5a, claim_5b, claim_7
from dualarm_drake.analysis.reproduce.claims_stability import claim_10
from dualarm_drake.analysis.reproduce.harness import Measurements, Row, fmt, max_abs
from dualarm_drake.station.station import StationConfig
from dualarm_drake.systems.clik import ClikConfig
from dualarm_drake.systems.controller import ControllerConfig
from dualarm_drake.systems.waypoints import Waypoint

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
#: The rotated-base variant's centre of mass in O (m): off the box centre in every axis.
ROTATED_COM = [0.02, 0.015, -0.01]


def scenario_sections(name: str) -> dict:
    """The station, controller, clik sections and waypoints of a shipped scenario,
    typed."""
    text = (SCENARIOS / f"{name}.yaml").read_text()
    raw = yaml.safe_load(text)
    station = yaml_load_typed(schema=StationConfig, data=text, child_name="station")
    controller = yaml_load_typed(schema=ControllerConfig, data=text, child_name="controller")
    clik = yaml_load_typed(schema=ClikConfig, data=text, child_name="clik")
    waypoints = [Waypoint(**w) for w in raw["waypoints"]]
    return dict(station=station, controller=controller, clik=clik, waypoints=waypoints,
                duration=float(raw["duration"]), name=raw["name"])


def _setting(m: Measurements, key: str, make) -> Measurements:
    return m.cached(("setting", key), make)


def ur3e(m: Measurements) -> Measurements:
    """dual_ur3e (square J), the chapter's (3.40): projector "none"."""
    def make():
        s = scenario_sections("transport_ur3e")
        cfg = dataclasses.replace(s["controller"], null_space_projector="none", inertia_feedforward=False)
        return Measurements(m.bisection_iterations, station_config=s["station"], controller=cfg, label="dual_ur3e")
    return _setting(m, "dual_ur3e", make)


def ur3e_rotated(m: Measurements) -> Measurements:
    """dual_ur3e_rotated with the centre of mass off-centre (ROTATED_COM); the
    seeds turned with the bases (q1 = -30 deg, +20 deg)."""
    def make():
        s = scenario_sections("transport_ur3e")
        st = s["station"]
        seeds = [list(q) for q in st.q_seeds]
        seeds[0][0], seeds[1][0] = np.radians(-30.0), np.radians(20.0)
        obj = dataclasses.replace(st.object, p_OoOcm_O=list(ROTATED_COM))
        station = dataclasses.replace(st, scene_file="package://dualarm_drake/dual_ur3e_rotated.dmd.yaml",
                                      object=obj, q_seeds=seeds)
        cfg = dataclasses.replace(s["controller"], null_space_projector="none", inertia_feedforward=False)
        return Measurements(m.bisection_iterations, station_config=station, controller=cfg,
                            label="dual_ur3e_rotated")
    return _setting(m, "dual_ur3e_rotated", make)


def mixed(m: Measurements) -> Measurements:
    """iiwa_ur3e (12x13 J), the scenario's gains, the dynamically consistent projector."""
    def make():
        s = scenario_sections("transport_mixed")
        cfg = dataclasses.replace(s["controller"], inertia_feedforward=False)
        return Measurements(m.bisection_iterations, station_config=s["station"], controller=cfg, label="iiwa_ur3e")
    return _setting(m, "iiwa_ur3e", make)


def _again(row: Row, claim: str, scene: str, sm: Measurements, notes: str | None = None) -> Row:
    """The 7-joint row `row`, measured on `sm`, relabelled for its scene."""
    n1, n2 = sm.model.nq_arms
    row.claim = claim
    row.title = f"{scene} (J 12x{n1 + n2}): {row.title}"
    if notes is not None:
        row.notes = notes
    row.data["scene"] = scene
    return row


# ---------------------------------------------------------------------------
# S: dual_ur3e, square J


def claim_S3(m: Measurements) -> Row:
    return _again(claim_3(ur3e(m)), "S3", "dual_ur3e", ur3e(m))


def claim_S4a(m: Measurements) -> Row:
    sm = ur3e(m)
    row = claim_4a(sm)
    row.equation = "(3.40), (3.43)"
    return _again(row, "S4a", "dual_ur3e", sm,
                  notes="the chapter's (3.40), no null-space term (J square: (J^T)# = J^-T, N = 0); same set point "
                        f"as S3; force ratio filtered/PD {row.data['ratio']:.2g}")


def claim_S4b(m: Measurements) -> Row:
    """(3.43) for square J: W J^-T Kp q~_ss = 0 (no null space, so no N condition)."""
    sm = ur3e(m)
    f = sm.filtered_short()
    cw = f.rest.get("W (J^T)# Kp q~")
    kp_q = max_abs(f.rest.kp_q_tilde)
    tol = 1e-3 * kp_q
    row = Row("S4b", "filtering: the rest state satisfies (3.43) though Kp q~ does not vanish", "(3.43), J square",
              "W J^-T Kp q~_ss = 0 (N = 0)",
              f"max|W J^-T Kp q~| = {cw.max_abs:.2g} N / N m (max|Kp q~| = {kp_q:.3g} N m)",
              f"1e-3 of max|Kp q~| ({tol:.2g})", bool(cw.max_abs <= tol),
              data=dict(x=f.loop.state(), q_d=f.loop.q_d, kp=f.loop.config.kp))
    return _again(row, "S4b", "dual_ur3e", sm)


def claim_S5a(m: Measurements) -> Row:
    sm = ur3e(m)
    row = _again(claim_5a(sm), "S5a", "dual_ur3e", sm)
    f = sm.filtered_short()
    s = f.loop.lyapunov(f.logs)
    dV = np.diff(s.V)
    k = int(np.argmax(dV))
    first = float(s.t[int(np.argmax(dV > 0))]) if np.any(dV > 0) else float("nan")
    speed = float(np.abs(f.logs["x"][k, sm.model.nq:]).max())
    row.data.update(largest_increase=float(dV[k]), t_increase=float(s.t[k]), first_increase=first, speed=speed,
                    V_end=float(s.V[-1]))
    row.disagreement = (f"the increases are a floor, not the transient: none before t = {first:.2f} s; the largest, "
                        f"{dV[k]:.2g} J at t = {s.t[k]:.2f} s, comes where V has settled ({s.V[-1]:.4g} J, "
                        f"{dV[k] / s.V[-1]:.1g} of V) and max|qdot| = {speed:.1g} rad/s, so the per-step dissipation "
                        "(~Kd |qdot|^2 T) is orders smaller: the SAP solve of the weld does that work; the UR3e's "
                        "gains give a drop 3 orders smaller than the iiwa's, so the same floor crosses 1e-9 of it")
    return row


def claim_S5b(m: Measurements) -> Row:
    sm = ur3e(m)
    row = _again(claim_5b(sm), "S5b", "dual_ur3e", sm)
    worst_t, late = [], []
    for f in (sm.filtered_short(), sm.filtered_short_half_step()):
        s = f.loop.lyapunov(f.logs)
        keep = (s.t >= 0.01) & (s.t <= 0.5 + 1e-12)
        residual = power_balance(s.t[keep], s.V[keep], s.dissipation[keep]).residual
        late.append(float(np.abs(residual).max() / s.dissipation.max()))
        worst_t.append(float(s.t[int(np.argmax(np.abs(s.balance_V.residual)))]))
    row.data.update(worst_t=worst_t, late_relative=late)
    row.disagreement = (f"the worst residual is the first step (t = {worst_t[0]:g} s, {worst_t[1]:g} s), where the "
                        "weld constraint's force builds from zero: that start transient shrinks with T by "
                        f"{row.data['r2'] / row.data['r1']:.2f}, not 0.5; from 10 ms on the worst residual is "
                        f"{late[0]:.2%} of the peak dissipation at 1 ms and {late[1]:.2%} at 0.5 ms (ratio "
                        f"{late[1] / late[0]:.2f})")
    return row


def claim_S7(m: Measurements) -> Row:
    sm = ur3e(m)
    row = claim_7(sm)
    return _again(row, "S7", "dual_ur3e", sm,
                  notes="g^ = 0.95 g (arms); J square, so (J^T)#_M = J^-T and no null-space term is involved")


def claim_S8a(m: Measurements) -> Row:
    return _again(claim_8a(ur3e(m)), "S8a", "dual_ur3e", ur3e(m))


def claim_S8b(m: Measurements) -> Row:
    return _again(claim_8b(ur3e(m)), "S8b", "dual_ur3e", ur3e(m))


def claim_S8d(m: Measurements) -> Row:
    sm = ur3e(m)
    row = claim_8d(sm)
    lin = sm.force_linearization(0.5, 0.0)
    w, vecs = np.linalg.eig(lin.A)
    near = np.argsort(np.abs(w - row.data["predicted"]))[:6]
    far = near[np.argmax(np.abs(w[near] - row.data["predicted"]))]
    hf = vecs[lin.block("controller:h_f"), far].real
    hf = hf / np.abs(hf).max()
    along = float(abs(hf[:3] @ sm.grasp_axis))
    row.data.update(outlier=complex(w[far]), outlier_h_f=hf, outlier_along_grasp_axis=along)
    row.disagreement = (f"one channel sits at {w[far].real:.3f}: its eigenvector's h_f part is "
                        f"{fmt(hf, 2)}, the force along the grasp axis (|f . u| = {along:.2f}), the squeeze. "
                        "A rigid grasp passes J^T V x to the reading as x at once (W V = 0), so the gap is the "
                        "SAP weld's compliance (the 7-joint row notes it as the spread): on the light UR3e "
                        "hands the squeeze reaches the next reading only in part, a loop gain of about "
                        f"{-w[far].real / 0.5:.2f} K_F in that channel (a reading, not derived here)")
    return _again(row, "S8d", "dual_ur3e", sm,
                  notes=f"{len(row.data['eigenvalues'])} states (plant {2 * sm.model.nq}, controller h_f 6, wrist "
                        "reading 12); the bound (S8b) is still K_F < 1")


def claim_S10(m: Measurements) -> Row:
    sm = ur3e(m)
    row = claim_10(sm)
    n = row.data["A"].shape[0]
    return _again(row, "S10", "dual_ur3e", sm,
                  notes=f"{n} states (plant {2 * sm.model.nq}, wrist reading 12); the rest state of S4 (the "
                        "default projector, identical to the pure law for square J)")


def claim_S11a(m: Measurements) -> Row:
    """11a in the chapter's own setting: the pure (3.40) on square J has an
    isolated rest state (no eigenvalue on the unit circle) and a certificate."""
    sm = ur3e(m)
    lin = sm.none_short_linearization()
    ev = lin.eigenvalues
    n_one = lin.count_near(1.0, 1e-6)
    cert = lyapunov_certificate(lin.A, rho_error=lin.spectral_radius_error)
    gap = cert.margin
    nearest = ev[np.argmin(np.abs(ev - 1.0))]
    ok = bool(n_one == 0 and cert.certified)
    return Row("S11a", "dual_ur3e (J 12x12): pure (3.40) on square J: an isolated rest state, certified",
               "(3.40), (3.44)-(3.48), the chapter's square J",
               "chapter: asymptotically stable: no eigenvalue on the unit circle; P = P^T > 0",
               f"{n_one} eigenvalues within 1e-6 of 1; spectral radius {lin.spectral_radius:.6f} (gap "
               f"{gap:.2g}, linearisation error {lin.spectral_radius_error:.1g}); eigenvalue nearest 1: "
               f"{nearest:.6f}; certificate: "
               f"{'yes' if cert.certified else 'no'} (P~ eigenvalues in [{cert.P_min_eig:.3g}, "
               f"{cert.P_max_eig:.3g}])", "no eigenvalue within 1e-6 of 1; certified", ok,
               notes=f"{lin.A.shape[0]} states (plant {2 * sm.model.nq}, wrist reading 12), projector \"none\", "
                     "the inconsistent set point of S3/S4; the 7-joint 11a has two eigenvalues at 1 (the "
                     "self-motions), which a square J does not have",
               disagreement="the rest state is not isolated or not certified",
               data=dict(eigenvalues=ev, A=lin.A, count=n_one, certified=cert.certified, gap=gap,
                         rho=lin.spectral_radius, scene="dual_ur3e"))


# ---------------------------------------------------------------------------
# R: dual_ur3e_rotated, off-centre centre of mass


def claim_R3(m: Measurements) -> Row:
    sm = ur3e_rotated(m)
    row = claim_3(sm)
    return _again(row, "R3", "dual_ur3e_rotated", sm,
                  notes=f"bases turned 30 / 160 deg, centre of mass at {fmt(ROTATED_COM, 3)} m in O; " + row.notes)


def claim_R4a(m: Measurements) -> Row:
    sm = ur3e_rotated(m)
    row = claim_4a(sm)
    row.equation = "(3.40), (3.43)"
    return _again(row, "R4a", "dual_ur3e_rotated", sm,
                  notes=f"as R3; the chapter's (3.40) (projector \"none\"); force ratio filtered/PD "
                        f"{row.data['ratio']:.2g}")


# ---------------------------------------------------------------------------
# M: iiwa_ur3e, 12x13 J


def claim_M3(m: Measurements) -> Row:
    return _again(claim_3(mixed(m)), "M3", "iiwa_ur3e", mixed(m))


def claim_M4a(m: Measurements) -> Row:
    sm = mixed(m)
    row = claim_4a(sm)
    return _again(row, "M4a", "iiwa_ur3e", sm,
                  notes="dynamically consistent null-space term on the iiwa (1 self-motion), none on the UR3e; "
                        f"force ratio filtered/PD {row.data['ratio']:.2g}")


def claim_M4b(m: Measurements) -> Row:
    return _again(claim_4b(mixed(m)), "M4b", "iiwa_ur3e", mixed(m))


#: The rows of this module, in report order.
SQUARE_CLAIMS = [claim_S3, claim_S4a, claim_S4b, claim_S5a, claim_S5b, claim_S7, claim_S8a, claim_S8b, claim_S8d,
                 claim_S10, claim_S11a, claim_R3, claim_R4a, claim_M3, claim_M4a, claim_M4b]
