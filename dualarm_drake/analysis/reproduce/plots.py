"""The reproduction's figures (PNG, dpi 170), from the rows' data and the
cached runs of `Measurements`."""

from pathlib import Path

import numpy as np

from dualarm_drake.analysis.reproduce.harness import NULL_TORQUE, SHORTEN, Measurements


def make_plots(m: Measurements, rows, out_dir) -> list:
    """The report's figures (PNG, dpi 170); returns (title, path) pairs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    by = {r.claim: r for r in rows}
    plots = []

    def save(fig, name, title):
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=170)
        plt.close(fig)
        plots.append((title, path))

    if "1a" in by and "1b" in by:
        fig, ax = plt.subplots(1, 2, figsize=(8, 3))
        d = by["1a"].data
        for b, name in enumerate(("e_a pos", "e_a rot", "e_r pos", "e_r rot")):
            ax[0].semilogy(d["t"], d["norms"][:, b], label=f"{name} (k = {d['k'][b]:g})")
        ax[0].set_xlabel("t [s]")
        ax[0].set_ylabel("|e| block")
        ax[0].legend(fontsize=7)
        ax[0].set_title("1a: CLIK error decay", fontsize=9)
        d = by["1b"].data
        ax[1].semilogy(d["t"], d["e_open"] + 1e-16, label="K = 0 (open loop)")
        ax[1].semilogy(d["t"], d["e_closed"] + 1e-16, label="K = 50")
        ax[1].set_ylim(1e-7, None)
        ax[1].set_xlabel("t [s]")
        ax[1].set_ylabel("|e|")
        ax[1].legend(fontsize=7)
        ax[1].set_title("1b-1c: drift vs closed loop", fontsize=9)
        save(fig, "clik.png", "Claims 1a-1c: CLIK errors")

    pd, f = m.pd_short(), m.filtered_short()
    fig, ax = plt.subplots(1, 2, figsize=(8, 3), sharex=True)
    for run, style, name in ((pd, "-", "PD (3.38)"), (f, "--", "filtered (3.40)")):
        t, h = run.loop.h_int_log(run.logs, every=5 if run is f else 1)
        ax[0].plot(t, np.linalg.norm(h[:, :3], axis=1), style, label=name)
        ax[1].plot(t, np.linalg.norm(h[:, 3:], axis=1), style, label=name)
    ax[0].set_ylabel("|f_int| [N]")
    ax[1].set_ylabel("|mu_int| [N m]")
    for a in ax:
        a.set_xlabel("t [s]")
        a.legend(fontsize=7)
    fig.suptitle(f"3-4: set point {1e3 * SHORTEN:.0f} mm shorter than the box", fontsize=9)
    save(fig, "internal_force.png", "Claims 3-4: internal force, PD vs filtered")

    if "5a" in by:
        d = by["5a"].data
        fig, ax = plt.subplots(1, 2, figsize=(8, 3))
        ax[0].plot(d["t"], d["V"], label="T = 1 ms")
        ax[0].plot(d["t2"], d["V2"], "--", label="T = 0.5 ms")
        ax[0].set_xlabel("t [s]")
        ax[0].set_ylabel("V [J]")
        ax[0].legend(fontsize=7)
        ax[0].set_title("5a: V (3.44)", fontsize=9)
        keep = d["t"] <= 0.5
        ax[1].plot(d["t"][keep][1:], np.diff(d["V"][keep]) / np.diff(d["t"][keep]), label="dV/dt")
        ax[1].plot(d["t"][keep], -d["D"][keep], "--", label="-qdot^T Kd qdot")
        ax[1].set_xlabel("t [s]")
        ax[1].set_ylabel("[W]")
        ax[1].legend(fontsize=7)
        ax[1].set_title("5b: power balance (3.48)", fontsize=9)
        save(fig, "lyapunov.png", "Claim 5: Lyapunov function and power balance")

    fig, ax = plt.subplots(1, 2, figsize=(8, 3))
    for name, hd in m.force_set_points():
        run = m.force_loop(hd, k_f=0.5, a=0.0, duration=0.5, log_period=0.01)
        t, h = run.loop.h_int_log(run.logs)
        ax[0].plot(t, np.linalg.norm(h - hd, axis=1) / np.linalg.norm(hd) + 1e-12, label=name[:22])
    ax[0].set_yscale("log")
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel("|h_int - h_int,d| / |h_int,d|")
    ax[0].legend(fontsize=6)
    ax[0].set_title("8a: force loop, K_F = 0.5", fontsize=9)
    for a, style in ((0.0, "o"), (0.8, "s")):
        key = ("bisection", a, 0.5 if a == 0 else 6.0, 1.5 if a == 0 else 12.0)
        bisection = m.peek(key)
        if bisection is not None:
            hist = bisection["history"]
            k = np.array([h["k_f"] for h in hist])
            ratio = np.array([h["ratio"] for h in hist])
            ax[1].semilogy(k / ((1 + a) / (1 - a)), ratio, style, label=f"a = {a:g}")
    ax[1].axvline(1.0, color="k", lw=0.5)
    ax[1].axhline(1.0, color="k", lw=0.5)
    ax[1].set_xlabel("K_F / predicted bound")
    ax[1].set_ylabel("late / early error peak")
    ax[1].legend(fontsize=7)
    ax[1].set_title("8b-8c: bisection runs", fontsize=9)
    save(fig, "force_loop.png", "Claim 8: internal-force loop")

    if "10" in by and "11a" in by:
        fig, ax = plt.subplots(1, 2, figsize=(8, 3.3))
        th = np.linspace(0, 2 * np.pi, 400)
        for a in ax:
            a.plot(np.cos(th), np.sin(th), "k-", lw=0.5)
        for r, style, name in ((by["10"], "x", "with null-space term (10)"), (by["11a"], "+", "pure (3.40) (11a)")):
            ev = r.data["eigenvalues"]
            ax[0].plot(ev.real, ev.imag, style, label=name)
            ax[1].plot(ev.real, ev.imag, style, label=name)
        ax[0].set_aspect("equal")
        ax[0].legend(fontsize=6)
        ax[1].set_xlim(0.98, 1.002)
        ax[1].set_ylim(-0.012, 0.012)
        ax[1].set_title("near 1", fontsize=9)
        fig.suptitle("10, 11a: eigenvalues of the one-step map at the rest state of 4", fontsize=9)
        save(fig, "eigenvalues.png", "Claims 10-11a: eigenvalues of the linearised loop")

    if "11b" in by and "11c" in by:
        fig, ax = plt.subplots(figsize=(5, 3))
        for r, style, name in ((by["11b"], "-", "pure (3.40)"), (by["11c"], "--", "null-space term")):
            ax.plot(r.data["t"], 1e3 * r.data["s"][:, 0], style, label=f"{name}, s1")
            ax.plot(r.data["t"], 1e3 * r.data["s"][:, 1], style, label=f"{name}, s2")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("self-motion coordinate [mrad]")
        ax.legend(fontsize=7)
        ax.set_title("11b-c: g^ = 0.95 g", fontsize=9)
        save(fig, "elbow_drift.png", "Claims 11b-c: elbows under an arm-gravity error")

    if "11f" in by:
        d = by["11f"].data
        fig, ax = plt.subplots(figsize=(5, 3))
        e = m.null_space_step("euclidean")
        ax.plot(1e3 * e["t"], np.linalg.norm(d["transient_e"][:, :3], axis=1), label="Euclidean N")
        ax.plot(1e3 * d["t"], np.linalg.norm(d["transient_d"][:, :3], axis=1), "--", label="dynamically consistent")
        ax.set_xlabel("t after the step [ms]")
        ax.set_ylabel("|f_int| change [N]")
        ax.legend(fontsize=7)
        ax.set_title(f"11d-f: {NULL_TORQUE:g} N m null-space torque step", fontsize=9)
        save(fig, "null_space_step.png", "Claims 11d-f: null-space torque step")
    return plots
