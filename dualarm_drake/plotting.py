"""Plots of runs (matplotlib, written to PNG files)."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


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
    fig.suptitle("static hold: measured grasp wrenches")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
