"""Claims 3-7 of the reproduction (docs/method.md sections 5, 6): the rest states
of the PD and filtered laws at an inconsistent set point, V and the power
balance, and the gravity estimates."""

import numpy as np

from dualarm_drake.analysis.energy import power_balance
from dualarm_drake.analysis.reproduce.harness import SHORTEN, Measurements, Row, fmt, max_abs

# ---------------------------------------------------------------------------
# Claims 3, 4: inconsistent set point


def claim_3(m: Measurements) -> Row:
    run = m.pd_short()
    c = run.rest.get("h_int = V# h")
    tol = 1e-3 * max_abs(c.predicted)
    return Row("3", "PD: an inconsistent set point builds the predicted internal force", "(3.38), (3.39)",
               f"h_int,ss = V# (J^T)# Kp q~_ss = {fmt(c.predicted)}", f"V# h = {fmt(c.measured)}",
               f"1e-3 of max|h_int| ({tol:.2g})", bool(c.max_abs <= tol),
               notes=f"set point {1e3 * SHORTEN:.0f} mm shorter than the box; at rest (max |qdot| "
                     f"{run.rest.speed:.1g}); deviation {c.max_abs:.2g}",
               data=dict(x=run.loop.state(), h=run.loop.measured_h(), q_d=run.loop.q_d, kp=run.loop.config.kp))


def claim_4a(m: Measurements) -> Row:
    pd, f = m.pd_short(), m.filtered_short()
    h_pd = pd.rest.get("h_int = V# h").measured
    h_f = f.rest.get("h_int = V# h").measured
    tol = 1e-3 * max_abs(h_pd)
    ratio = np.linalg.norm(h_f[:3]) / np.linalg.norm(h_pd[:3])
    ratio_mu = np.linalg.norm(h_f[3:]) / np.linalg.norm(h_pd[3:])
    return Row("4a", "filtering: the same set point builds no internal force", "(3.40) + extension, (3.43)",
               "h_int,ss = 0", f"V# h = {fmt(h_f, 3)}; filtered/PD: force {ratio:.2g}, moment {ratio_mu:.2g}",
               f"1e-3 of the PD law's max|h_int| ({tol:.2g})", bool(max_abs(h_f) <= tol),
               notes="dynamically consistent null-space term (default); same station, same set point as 3",
               data=dict(h_int_pd=h_pd, h_int_filtered=h_f, x=f.loop.state(), h=f.loop.measured_h(),
                         q_d=f.loop.q_d, kp=f.loop.config.kp, ratio=ratio))


def claim_4b(m: Measurements) -> Row:
    f = m.filtered_short()
    cw, cn = f.rest.get("W (J^T)# Kp q~"), f.rest.get("N Kp q~")
    kp_q = max_abs(f.rest.kp_q_tilde)
    tol = 1e-3 * kp_q
    return Row("4b", "filtering: the rest state satisfies (3.43) though Kp q~ does not vanish", "(3.43)",
               "W (J^T)#_M Kp q~_ss = 0 and N_M Kp q~_ss = 0",
               f"max|W (J^T)# Kp q~| = {cw.max_abs:.2g} N / N m, max|N Kp q~| = {cn.max_abs:.2g} N m "
               f"(max|Kp q~| = {kp_q:.3g} N m)", f"1e-3 of max|Kp q~| ({tol:.2g})",
               bool(cw.max_abs <= tol and cn.max_abs <= tol),
               data=dict(x=f.loop.state(), q_d=f.loop.q_d, kp=f.loop.config.kp))


# ---------------------------------------------------------------------------
# Claim 5: V and the power balance


def claim_5a(m: Measurements) -> Row:
    f1, f2 = m.filtered_short(), m.filtered_short_half_step()
    s1, s2 = f1.loop.lyapunov(f1.logs), f2.loop.lyapunov(f2.logs)
    inc = max(s1.balance_V.max_increase_relative, s2.balance_V.max_increase_relative)
    sat = max(f1.logs["saturated"].max(), f2.logs["saturated"].max())
    return Row("5a", "V(t) is non-increasing", "(3.44), (3.48)",
               "V[k+1] <= V[k] (constant q_d, no saturation)",
               f"max increase / total drop = {inc:.2g} (T = 1 ms over 2 s, 0.5 ms over 0.5 s); V {s1.V[0]:.4g} -> "
               f"{s1.V[-1]:.4g} J", "1e-9 of the drop", bool(inc <= 1e-9 and sat == 0),
               notes=f"filtered law, inconsistent set point of 3/4; saturated samples: {int(sat)}",
               data=dict(t=s1.t, V=s1.V, D=s1.dissipation, t2=s2.t, V2=s2.V, D2=s2.dissipation))


def claim_5b(m: Measurements) -> Row:
    f1, f2 = m.filtered_short(), m.filtered_short_half_step()
    s1, s2 = f1.loop.lyapunov(f1.logs), f2.loop.lyapunov(f2.logs)
    horizon = s2.t[-1]
    keep = s1.t <= horizon + 1e-12
    r1 = power_balance(s1.t[keep], s1.V[keep], s1.dissipation[keep]).worst_relative
    r2 = s2.balance_V.worst_relative
    ratio = r2 / r1
    return Row("5b", "dV/dt = -qdot^T Kd qdot, residual first order in T", "(3.48)",
               "worst |dV/dt + qdot^T Kd qdot| / max(qdot^T Kd qdot) halves with T (ratio 0.5)",
               f"{r1:.3g} at 1 ms, {r2:.3g} at 0.5 ms: ratio {ratio:.3f}", "ratio 0.5 +- 0.1",
               bool(abs(ratio - 0.5) <= 0.1),
               notes=f"first {horizon:.1f} s of both runs (the transient); dV/dt by finite differences of V",
               data=dict(r1=r1, r2=r2))


# ---------------------------------------------------------------------------
# Claims 6, 7: gravity estimates


def claim_6a(m: Measurements) -> Row:
    run = m.mass_error()
    c = run.rest.get("W (J^T)# Kp q~")
    tol = 1e-3 * max_abs(c.predicted)
    dz = run.loop.plant.EvalBodyPoseInWorld(run.loop.plant_context, run.loop.parts.object_body).translation()[2] \
        - run.loop.parts.config.object.X_WO.GetDeterministicValue().translation()[2]
    return Row("6a", "object-mass error moves the equilibrium", "(3.52), (3.53)",
               f"W (J^T)# Kp q~_ss = g_o - g^_o = {fmt(c.predicted)}", f"{fmt(c.measured)}",
               f"1e-3 of max|g_o - g^_o| ({tol:.2g})", bool(c.max_abs <= tol),
               notes=f"m^ = 0.5 m; the box sits {1e3 * -dz:.2f} mm lower",
               data=dict(x=run.loop.state(), q_d=run.loop.q_d, kp=run.loop.config.kp, factor=0.5,
                         mass=run.loop.parts.config.object.mass))


def claim_6b(m: Measurements) -> Row:
    run = m.mass_error()
    c = run.rest.get("h_int = V# h")
    tol = 1e-3 * 0.5 * run.loop.parts.g_o()[2]
    return Row("6b", "object-mass error: still no internal force", "(3.53)", "h_int,ss = 0",
               f"V# h = {fmt(c.measured, 3)}", f"1e-3 of max|g_o - g^_o| ({tol:.2g})", bool(c.max_abs <= tol),
               data=dict(x=run.loop.state(), h=run.loop.measured_h()))


def claim_6c(m: Measurements) -> Row:
    run = m.mass_error()
    s = run.loop.lyapunov(run.logs)
    return Row("6c", "with g^_o, V_o is the Lyapunov function", "(3.56), (3.57)",
               "V_o non-increasing; dV_o/dt = -qdot^T Kd qdot",
               f"V_o max increase / drop = {s.balance_V_o.max_increase_relative:.2g}; power-balance residual "
               f"{s.balance_V_o.worst_relative:.3g} with V_o, {s.balance_V.worst_relative:.3g} with V",
               "1e-9 of the drop", bool(s.balance_V_o.max_increase_relative <= 1e-9),
               notes="V alone misses the balance by the work of the unmodelled weight; V_o closes it to the "
                     "integrator's first-order residual",
               data=dict(inc=s.balance_V_o.max_increase_relative, res_Vo=s.balance_V_o.worst_relative,
                         res_V=s.balance_V.worst_relative))


def claim_7(m: Measurements) -> Row:
    run = m.arm_error("dynamic")
    c = run.rest.get("h_int = V# h")
    tol = 1e-3 * max_abs(c.predicted)
    return Row("7", "arm-gravity error builds the predicted internal force", "(3.59)",
               f"h_int,ss = -V# (J^T)#_M (g - g^) = {fmt(c.predicted)}", f"V# h = {fmt(c.measured)}",
               f"1e-3 of max|h_int| ({tol:.2g})", bool(c.max_abs <= tol),
               notes="g^ = 0.95 g (arms). Sign per docs/method.md: the scanned chapter line's opposite sign "
                     f"(+V# (J^T)# (g - g^) = {fmt(-c.predicted, 3)}) is contradicted by the measurement",
               data=dict(x=run.loop.state(), h=run.loop.measured_h(), factor=0.95))
