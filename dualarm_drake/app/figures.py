"""The figure conventions every plot of the project shares (matplotlib, Agg).

A figure is laid out by matplotlib's constrained layout and written at print
resolution (DPI); its legends and notes sit to the right of the axes, off the
data; a panel with nothing to draw says so in words; values below a noise floor
are drawn at the floor and said to be.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

DPI = 170


def figure(rows, cols, size, **kw):
    return plt.subplots(rows, cols, figsize=size, layout="constrained", **kw)


def save(fig, title, path, fmt="png"):
    """Titles, writes and closes `fig` (laid out by its constrained layout); returns the path written."""
    fig.suptitle(title, fontsize=10)
    path = Path(path).with_suffix("." + fmt)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def note(ax, text):
    """A note in the legend (outside the axes), as an entry without a line."""
    ax.plot([], [], ls="none", label=text)


def legend(ax, ncol=1):
    """The legend of `ax` to the right of the axes, off the data; none for an axes without labels."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=7, ncol=ncol)


def nothing(ax, text):
    """Says in the panel that it has nothing to draw."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.35")
    ax.set_yticks([])


def log_floor(ax, t, series, floor, unit):
    """Plots each (label, values, style) on a log axis, values below `floor` drawn at it; a panel
    whose every value is below the floor says so instead."""
    values = [np.abs(np.asarray(y, dtype=float)) for _, y, _ in series]
    top = max((float(np.max(y)) for y in values if y.size), default=0.0)
    if top < floor:
        if len(ax.get_shared_x_axes().get_siblings(ax)) == 1:
            ax.set_xlim(t[0], t[-1])
        nothing(ax, f"nothing to show:\nevery value stays below {floor:.0e} {unit}\n(numerical noise)")
        return
    below = False
    for (label, _, kw), y in zip(series, values):
        below |= bool(np.any(y < floor))
        ax.semilogy(t, np.maximum(y, floor), label=label, **kw)
    bottom = min((float(np.min(y)) for y in values if y.size), default=floor)
    ax.set_ylim(max(bottom, floor) / 2, top * 3)  # from the smallest value drawn: no empty decades
    if below:
        note(ax, f"below {floor:.0e} {unit}: numerical noise, drawn at the floor")


def linear_floor(ax, values, floor, unit):
    """A linear axis at least +-floor wide, with a note if every value is below it."""
    values = np.asarray(values, dtype=float)
    peak = float(np.max(np.abs(values))) if values.size else 0.0
    if peak < floor:
        ax.set_ylim(-floor, floor)
        note(ax, f"every |value| below {floor:.0e} {unit}: noise, drawn on a +-{floor:.0e} {unit} scale")


#: The first sample is left off a panel's scale when it would stretch the axis more than this many times.
FIRST_SAMPLE_STRETCH = 2.0


def scale_past_first_sample(ax, t, values, labels, unit) -> np.ndarray:
    """Scales `ax` (a linear axis of the columns of `values`, one per label) to the
    samples after the first when the first alone would stretch the axis more than
    FIRST_SAMPLE_STRETCH times: the first measured wrench is the first plant step's,
    with the weld constraint holding hand 2 still unloaded (docs/method.md, "First
    sample").  Each of its values off the scale is marked at the axis edge and
    named with its value in the legend.  Returns the values that set the scale."""
    values = np.asarray(values, dtype=float)
    if len(values) < 3:
        return values
    rest = values[1:]
    lo, hi = float(rest.min()), float(rest.max())
    span = hi - lo
    first = values[0]
    if span <= 0.0 or max(hi, first.max()) - min(lo, first.min()) <= FIRST_SAMPLE_STRETCH * span:
        return values
    bottom, top = lo - 0.05 * span, hi + 0.05 * span
    ax.set_ylim(bottom, top)
    for i, (v, label) in enumerate(zip(first, labels)):
        if bottom <= v <= top:
            continue
        ax.plot([t[0]], [top if v > top else bottom], ls="none", marker="^" if v > top else "v", ms=7,
                color=f"C{i}", clip_on=False, zorder=6,
                label=f"t = {t[0]:.3g} s (the first step): {label} = {v:.3g} {unit}, off the scale")
    return rest
