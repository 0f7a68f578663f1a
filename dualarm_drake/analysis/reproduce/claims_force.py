"""Claim 8 of the reproduction (docs/method.md section 5): the internal-force loop
(3.61), its set points, its stability bound with the one-sample-old wrist
reading, and its eigenvalues."""

import numpy as np

from dualarm_drake.analysis.reproduce.harness import Measurements, Row, fmt

# ---------------------------------------------------------------------------
# Claim 8: the internal-force loop


def claim_8a(m: Measurements) -> Row:
    worst, parts, data = 0.0, [], []
    for name, hd in m.force_set_points():
        run = m.force_loop(hd, k_f=0.5, a=0.0, duration=0.5, log_period=0.01)
        c = run.rest.get("h_int = V# h")
        err = float(np.abs(c.measured - hd).max()) / np.linalg.norm(hd)
        worst = max(worst, err)
        parts.append(f"{name}: {fmt(c.measured, 4)}")
        data.append((hd, run.loop.state(), run.loop.measured_h(), bool(run.logs["saturated"].max() > 0)))
    return Row("8a", "force loop regulates the internal force", "(3.61), (3.63)",
               "h_int,ss = h_int,d for every set point", "; ".join(parts),
               "1 % of |h_int,d|", bool(worst <= 0.01),
               notes=f"K_F = 0.5, no filter, 0.5 s each; worst max|h_int - h_int,d| / |h_int,d| = {worst:.2g}",
               data=dict(cases=data))


def _bound_row(m, a, lo, hi, claim):
    b = m.largest_stable_gain(a, lo, hi)
    predicted = (1 + a) / (1 - a)
    est = b["estimate"]
    tol = 0.03 * predicted
    label = "K_F < 1" if a == 0 else f"K_F < (1 + a)/(1 - a) = {predicted:g} (a = {a})"
    return Row(claim, f"force-loop stability bound {'without' if a == 0 else 'with'} the low-pass",
               "(3.61) with a one-sample-old reading (docs/method.md section 5)",
               label, f"largest stable K_F in [{b['low']:.4g}, {b['high']:.4g}] (bisection, "
                      f"{len(b['history'])} kicked {int(round(1000 * 0.25))} ms runs)",
               f"3 % ({tol:.2g})", bool(abs(est - predicted) <= tol),
               notes="stable: the force error's late peak below its early peak, no saturation; "
                     "the chapter states no bound",
               data=dict(low=b["low"], high=b["high"], a=a,
                         history=[(r["k_f"], r["ratio"], r["stable"]) for r in b["history"]]))


def claim_8b(m: Measurements) -> Row:
    return _bound_row(m, 0.0, 0.5, 1.5, "8b")


def claim_8c(m: Measurements) -> Row:
    return _bound_row(m, 0.8, 6.0, 12.0, "8c")


def _eigen_row(m, k_f, a, claim):
    lin = m.force_linearization(k_f, a)
    predicted = a - (1 - a) * k_f
    near = lin.eigenvalues_near(predicted, 6)
    dev = float(np.abs(near - predicted).max())
    tol = 0.05 * (1 - a) * k_f
    others = lin.eigenvalues[np.argsort(np.abs(lin.eigenvalues - predicted))[6:]]
    return Row(claim, f"force channel eigenvalue (K_F = {k_f:g}, a = {a:g})",
               "(3.61), linearised with the sensor" + (" and filter" if a else "") + " state",
               f"6 eigenvalues at a - (1 - a) K_F = {predicted:.4g}",
               f"{fmt(np.sort(near.real), 4)} (max |imag| {np.abs(near.imag).max():.1g})",
               f"5 % of (1 - a) K_F ({tol:.2g})", bool(dev <= tol),
               notes=f"{lin.A.shape[0]} states (plant 28, controller h_f 6, wrist reading 12); next nearest "
                     f"eigenvalue {others[0]:.3g}; spectral radius {lin.spectral_radius:.5f}; the spread is the "
                     "SAP weld's compliance (the force reaches its rigid value over ~2 steps)",
               data=dict(eigenvalues=lin.eigenvalues, predicted=predicted, k_f=k_f, a=a))


def claim_8d(m: Measurements) -> Row:
    return _eigen_row(m, 0.5, 0.0, "8d")


def claim_8e(m: Measurements) -> Row:
    return _eigen_row(m, 3.0, 0.8, "8e")


def claim_8f(m: Measurements) -> Row:
    """The chapter's (3.63) as it states it: h_int -> h_int,d for any K_F."""
    u = m.grasp_axis
    hd = np.r_[10.0 * u, 0.5 * u]
    run = m.force_loop(hd, k_f=1.5, a=0.0, duration=0.2)
    t, h_int = run.loop.h_int_log(run.logs)
    err = float(np.linalg.norm(h_int[-1] - hd)) if len(h_int) else float("inf")
    sat = bool(run.logs["saturated"].max() > 0)
    return Row("8f", "the chapter's force loop for any gain (K_F = 1.5)", "(3.63) as stated in the chapter",
               "h_int -> h_int,d (no bound on K_F)",
               f"|h_int - h_int,d| = {err:.3g} N after 0.2 s, torques saturated: {sat}",
               "1 % of |h_int,d|", bool(err <= 0.01 * np.linalg.norm(hd)),
               disagreement="the chapter omits the bound: with the one-sample-old wrist reading the force "
                            "channel is h_int[k+1] = const - K_F h_int[k], unstable for K_F >= 1 (8b, 8d)",
               data=dict(err=err, saturated=sat, hd=hd))
