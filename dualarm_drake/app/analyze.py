"""`dualarm analyze SCENARIO`: the Lyapunov tooling of dualarm_drake.analysis
applied to a scenario's run (docs/method.md sections 5, 6).

* V (3.44), V_o (3.56) and their power balance (3.48) on the segment where the
  reference holds still (`analysis.energy`);
* the regulation loop (`analysis.regulation`: station + controller, q_d frozen
  at the CLIK's last value) started from the run's final state and settled:
  the rest conditions there (`analysis.rest`), the linearisation of its
  one-step map (`analysis.linearization`) and the Lyapunov certificate
  (`analysis.certificate`).  The scenario's CLIK does not read the plant, so
  the full loop is block-triangular and this block carries its stability.
"""

import copy
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dualarm_drake.analysis.certificate import LyapunovCertificate, lyapunov_certificate
from dualarm_drake.analysis.energy import LyapunovSeries, lyapunov_series
from dualarm_drake.analysis.linearization import Linearization, linearize_step_map
from dualarm_drake.analysis.regulation import RegulationLoop
from dualarm_drake.analysis.rest import RestReport
from dualarm_drake.app.scenario import load_scenario
from dualarm_drake.app.simulation import SimulationFailed, build_closed_loop, run_closed_loop
from dualarm_drake.station.station import object_estimate_from_station


@dataclass
class ScenarioAnalysis:
    name: str
    metrics: dict
    hold_from: float  # start of the segment where the reference holds still (s)
    lyapunov: LyapunovSeries  # on the hold segment
    supply_max: float  # max |qdot^T Kd qdot_d + q~^T Kp qdot_d| on the hold segment (0 for a constant q_d)
    balance_with_supply: float  # max |dV/dt + qdot^T Kd qdot - supply| on the hold segment (W)
    saturated_in_hold: int
    rest: RestReport  # at the end of the regulation loop's settle
    linearization: Linearization
    certificate: LyapunovCertificate
    unit_circle_eigenvalues: int
    files: list = field(default_factory=list)

    def table(self) -> str:
        bV, bVo = self.lyapunov.balance_V, self.lyapunov.balance_V_o
        lin, cert = self.linearization, self.certificate
        rows = [
            ("V (3.44) at hold start / end [J]", f"{self.lyapunov.V[0]:.5g} / {self.lyapunov.V[-1]:.5g}"),
            ("V max increase (relative to its drop)", f"{bV.max_increase_relative:.3g}"),
            ("V_o (3.56) max increase (relative)", f"{bVo.max_increase_relative:.3g}"),
            ("power balance max |dV/dt + qdot^T Kd qdot| [W]",
             f"{np.abs(bV.residual).max():.3g} (max qdot^T Kd qdot {self.lyapunov.dissipation.max():.3g} W)"),
            ("power balance with V_o [W]", f"{np.abs(bVo.residual).max():.3g}"),
            ("energy supply of a moving q_d on the hold [W]", f"{self.supply_max:.3g}"),
            ("power balance with that supply [W]", f"{self.balance_with_supply:.3g}"),
            ("saturated samples on the hold", f"{self.saturated_in_hold}"),
            ("rest: max |qdot| [rad/s]", f"{self.rest.speed:.3g}"),
        ]
        for c in self.rest.conditions:
            rows.append((f"rest {c.equation} {c.name}: max |measured - predicted|", f"{c.max_abs:.3g}"))
        rows += [
            ("linearisation", f"{lin.A.shape[0]} states, {lin.method}"),
            ("spectral radius", f"{lin.spectral_radius:.8f}"),
            ("margin 1 - rho / linearisation error", f"{cert.margin:.3g} / {cert.rho_error:.3g}"),
            ("eigenvalues within 1e-6 of 1", f"{self.unit_circle_eigenvalues}"),
            ("Lyapunov certificate (RealDiscreteLyapunovEquation)",
             f"{'yes' if cert.certified else 'no'}: {cert.reason}"),
        ]
        width = max(len(r[0]) for r in rows)
        return "\n".join(f"  {k:{width}s}  {v}" for k, v in rows)

    def to_json(self) -> dict:
        return {
            "scenario": self.name,
            "hold_from_s": self.hold_from,
            "V_hold_start": float(self.lyapunov.V[0]), "V_final": float(self.lyapunov.V[-1]),
            "V_max_increase_relative": self.lyapunov.balance_V.max_increase_relative,
            "V_o_max_increase_relative": self.lyapunov.balance_V_o.max_increase_relative,
            "power_balance_max_residual_W_V": float(np.abs(self.lyapunov.balance_V.residual).max()),
            "power_balance_max_residual_W_V_o": float(np.abs(self.lyapunov.balance_V_o.residual).max()),
            "dissipation_max_W": float(self.lyapunov.dissipation.max()),
            "supply_max_W": self.supply_max,
            "power_balance_with_supply_W": self.balance_with_supply,
            "saturated_in_hold": self.saturated_in_hold,
            "rest_speed": self.rest.speed,
            "rest_conditions": {f"{c.equation} {c.name}": {"measured": c.measured.tolist(),
                                                           "predicted": c.predicted.tolist(),
                                                           "max_abs_residual": c.max_abs}
                                for c in self.rest.conditions},
            "linearization_method": self.linearization.method,
            "states": int(self.linearization.A.shape[0]),
            "spectral_radius": self.linearization.spectral_radius,
            "margin": self.certificate.margin,
            "spectral_radius_error": self.certificate.rho_error,
            "eigenvalues_at_1": self.unit_circle_eigenvalues,
            "certified": self.certificate.certified,
            "certificate": self.certificate.reason,
            "P_min_eig": self.certificate.P_min_eig,
        }


def analyze_scenario(scenario, out_dir=None, settle: float = 1.0, progress: bool = False) -> ScenarioAnalysis:
    """Runs the scenario's closed loop and applies the tooling:

    * V, V_o and their power balance on the segment where the reference holds
      still (after its last waypoint; the whole run if it has none);
    * the regulation loop (station + controller, q_d frozen at the CLIK's last
      value) started from the run's final state and settled for `settle` s:
      the rest conditions there, the linearisation and the certificate."""
    scenario = copy.deepcopy(scenario)
    scenario.replay = False
    loop = build_closed_loop(scenario)
    try:
        result = run_closed_loop(loop, progress=progress)
    except SimulationFailed as e:
        raise RuntimeError(f"scenario '{scenario.name}': {e}") from None
    logs = result.logs
    t = logs["t"]
    hold_from = float(loop.dual_arm_loop.reference.end_time())
    hold = t >= min(hold_from, t[-1] - 10 * scenario.log_period)
    station = loop.station
    est = object_estimate_from_station(station)
    cfg = scenario.controller
    series = lyapunov_series(station.plant, cfg, est, t[hold], logs["x"][hold], logs["q_d"][hold])
    nq = station.nq
    q, v = logs["x"][hold, :nq], logs["x"][hold, nq:]
    q_tilde = logs["q_d"][hold] - q
    qdot_d = logs["qdot_d"][hold]
    supply = np.einsum("ij,ij->i", v * np.asarray(cfg.kd), qdot_d) + np.einsum(
        "ij,ij->i", q_tilde * np.asarray(cfg.kp), qdot_d)
    # A moving q_d (the CLIK's null-space motion, say) feeds energy in:
    # dV/dt = -qdot^T Kd qdot + qdot^T Kd qdot_d + q~^T Kp qdot_d (filtered or PD law, closed-chain motion).
    with_supply = series.balance_V.residual - 0.5 * (supply[1:] + supply[:-1])
    saturated = int(np.count_nonzero(np.any(np.abs(logs["tau_commanded"][hold] - logs["tau"][hold]) > 1e-9, axis=1)))

    reg = RegulationLoop(cfg, q_d=logs["q_d"][-1], station_config=scenario.station, object_estimate=est,
                         log_period=scenario.log_period)
    reg.set_state(logs["x"][-1, :nq], logs["x"][-1, nq:])
    n_settle = max(1, int(round(settle / reg.time_step)))
    reg.advance_to(n_settle * reg.time_step)
    rest = reg.rest_conditions()
    lin = linearize_step_map(reg)
    cert = lyapunov_certificate(lin.A, rho_error=lin.spectral_radius_error)
    analysis = ScenarioAnalysis(
        name=scenario.name, metrics=result.metrics, hold_from=hold_from, lyapunov=series,
        supply_max=float(np.abs(supply).max()), balance_with_supply=float(np.abs(with_supply).max()),
        saturated_in_hold=saturated, rest=rest, linearization=lin,
        certificate=cert, unit_circle_eigenvalues=lin.count_near(1.0, 1e-6),
    )
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "analysis.json").write_text(json.dumps(analysis.to_json(), indent=2))
        analysis.files.append(out_dir / "analysis.json")
        analysis.files.append(_plot_analysis(analysis, out_dir / "analysis.png"))
    return analysis


def _plot_analysis(analysis: ScenarioAnalysis, path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = analysis.lyapunov
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    axes[0].plot(s.t, s.V, label="V (3.44)")
    axes[0].plot(s.t, s.V_o - (s.V_o[0] - s.V[0]), "--", label="V_o (3.56), shifted")
    axes[0].set_xlabel("t [s]")
    axes[0].set_ylabel("[J]")
    axes[0].legend(fontsize=7)
    axes[0].set_title("hold segment", fontsize=9)
    ev = analysis.linearization.eigenvalues
    th = np.linspace(0, 2 * np.pi, 200)
    axes[1].plot(np.cos(th), np.sin(th), "k-", lw=0.5)
    axes[1].plot(ev.real, ev.imag, "x", ms=4)
    axes[1].set_aspect("equal")
    axes[1].set_title(f"eigenvalues of the step map (rho = {analysis.linearization.spectral_radius:.5f})",
                      fontsize=9)
    fig.suptitle(f"{analysis.name}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=170)
    plt.close(fig)
    return Path(path)


def analyze_main(scenario_path_or_name, out_dir=None) -> int:
    """`dualarm analyze SCENARIO`: runs the analysis, prints its table, and
    (with out_dir) writes analysis.json and analysis.png.  Returns the exit
    code (0; 1 if the scenario's run failed)."""
    scenario = load_scenario(scenario_path_or_name)
    print(f"analyze '{scenario.name}': {scenario.description}".rstrip(": "), flush=True)
    try:
        analysis = analyze_scenario(scenario, out_dir=out_dir, progress=True)
    except RuntimeError as e:
        print(f"dualarm: error: {e}", file=sys.stderr)
        return 1
    print(analysis.table())
    if analysis.files:
        print("wrote " + ", ".join(str(f) for f in analysis.files))
    return 0
