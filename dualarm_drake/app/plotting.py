"""Plots of runs (matplotlib, written to PNG files)."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _save(fig, title, path):
    """Titles, lays out, writes and closes `fig`; returns `path`."""
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_hold(result, path):
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    t = result.t
    for i, name in enumerate(("x", "y", "z")):
        axes[0].plot(t, result.h[:, i], label=f"f1_{name}")
        axes[0].plot(t, result.h[:, 6 + i], "--", label=f"f2_{name}")
    axes[0].axhline(result.g_o[2] / 2, color="k", lw=0.5)
    axes[0].set_ylabel("hand force on object [N]")
    axes[0].legend(ncol=3, fontsize=7)
    for i, name in enumerate(("x", "y", "z")):
        axes[1].plot(t, result.h_int[:, i], label=f"f_int_{name}")
        axes[1].plot(t, result.h_int[:, 3 + i], "--", label=f"mu_int_{name}")
    axes[1].set_ylabel("h_int [N, N m]")
    axes[1].legend(ncol=3, fontsize=7)
    axes[2].plot(t, result.x[:, :14] - result.q0)
    axes[2].set_ylabel("q - q0 [rad]")
    axes[2].set_xlabel("t [s]")
    _save(fig, "static hold: measured grasp wrenches", path)


def _measured(logs):
    return logs["t"] >= logs["measured_from"][0]


def plot_run(logs: dict, out_dir, title: str = "", arms=(("iiwa_1", 7), ("iiwa_2", 7))) -> list:
    """The four plots of a closed-loop run; returns the written paths.  arms: (name,
    joint count) of arm 1 and arm 2, in the order of q = [q_1; q_2]."""
    from pathlib import Path

    import numpy as np

    out_dir = Path(out_dir)
    t = logs["t"]
    paths = []

    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    axes[0].plot(t, 1e3 * logs["absolute_position_error"], label="|p_ad - p_a| (plant)")
    axes[0].plot(t, 1e3 * logs["relative_position_error"], label="|p_rd^a - p_r^a| (plant)")
    axes[0].set_ylabel("position error [mm]")
    axes[0].legend(fontsize=8)
    axes[1].plot(t, np.degrees(logs["absolute_orientation_error"]), label="angle(R_ad^T R_a) (plant)")
    axes[1].plot(t, np.degrees(logs["relative_orientation_error"]), label="angle(R_rd^1T R_r^1) (plant)")
    axes[1].set_ylabel("orientation error [deg]")
    axes[1].legend(fontsize=8)
    e = logs["e"]
    for name, rows in (("e_a pos", slice(0, 3)), ("e_a rot", slice(3, 6)), ("e_r pos", slice(6, 9)),
                       ("e_r rot", slice(9, 12))):
        axes[2].semilogy(t, np.linalg.norm(e[:, rows], axis=1) + 1e-16, label=name)
    axes[2].set_ylabel("CLIK error |e| (3.24)-(3.25)")
    axes[2].set_xlabel("t [s]")
    axes[2].legend(fontsize=8, ncol=4)
    paths.append(_save(fig, f"{title}: task-space tracking", out_dir / "task_errors.png"))

    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    start = 0
    for arm, (name, n_arm) in enumerate(arms):
        cols = slice(start, start + n_arm)
        start += n_arm
        for j in range(n_arm):
            axes[arm].plot(t, logs["tau"][:, cols.start + j], label=f"joint {j + 1}")
        sat = np.any(np.abs(logs["tau_commanded"][:, cols] - logs["tau"][:, cols]) > 1e-9, axis=1)
        if sat.any():
            axes[arm].plot(t[sat], np.zeros(sat.sum()), "rx", label="saturated")
        axes[arm].set_ylabel(f"{name} torque [N m]")
        axes[arm].legend(fontsize=7, ncol=4)
    axes[1].set_xlabel("t [s]")
    paths.append(_save(fig, f"{title}: joint torques (applied)", out_dir / "joint_torques.png"))

    m = _measured(logs)
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for i, c in enumerate("xyz"):
        axes[0].plot(t[m], logs["h"][m, i], label=f"f1_{c}")
        axes[0].plot(t[m], logs["h"][m, 6 + i], "--", label=f"f2_{c}")
    axes[0].set_ylabel("hand forces on object [N]")
    axes[0].legend(fontsize=7, ncol=6)
    for i, c in enumerate("xyz"):
        axes[1].plot(t[m], logs["h_int"][m, i], label=f"f_int_{c}")
    axes[1].set_ylabel("internal force [N]")
    axes[1].legend(fontsize=7, ncol=3)
    for i, c in enumerate("xyz"):
        axes[2].plot(t[m], logs["h_int"][m, 3 + i], label=f"mu_int_{c}")
    axes[2].set_ylabel("internal moment [N m]")
    axes[2].set_xlabel("t [s]")
    axes[2].legend(fontsize=7, ncol=3)
    paths.append(_save(fig, f"{title}: measured wrenches h and h_int = V# h", out_dir / "wrenches.png"))

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    V = logs["V"][:, 0]
    axes[0].plot(t, V, label="V (3.44)")
    axes[0].set_ylabel("V [J]")
    axes[0].legend(fontsize=8)
    if len(t) > 2:
        dV = np.gradient(V, t)
        axes[1].plot(t, dV, label="dV/dt (finite difference)")
    axes[1].plot(t, -logs["dissipation"][:, 0], "--", label="-qdot^T Kd qdot (3.48)")
    axes[1].set_ylabel("power [W]")
    axes[1].set_xlabel("t [s]")
    axes[1].legend(fontsize=8)
    title_V = (f"{title}: Lyapunov function V (3.44)\n(dV/dt = -qdot^T Kd qdot (3.48) holds while q_d is "
               "constant; a moving q_d feeds energy in)")
    paths.append(_save(fig, title_V, out_dir / "lyapunov.png"))
    return paths
