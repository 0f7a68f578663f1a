"""The plots of a run read by a program as a reader would look at them: no legend or
note on the data, every time axis labelled `t [s]`, seven joint colours a person can
tell apart, monitors.png like the others, the settling time of the symlog rule;
and the summary's text (units that fit each value, one verdict per thing judged)."""

import re

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402
from PIL import Image  # noqa: E402

from dualarm_drake.app import cli, plotting  # noqa: E402
from dualarm_drake.app.figures import DPI  # noqa: E402
from dualarm_drake.app.results import load_results  # noqa: E402
from dualarm_drake.app.summary import TrackingTolerance, format_quantity, format_summary  # noqa: E402
from dualarm_drake.systems.safety_monitor import RUNTIME_SIGNALS  # noqa: E402


def _simulate(tmp_path_factory, name, duration):
    out = tmp_path_factory.mktemp(name)
    # the figures are drawn by _figures (and by `dualarm show` below), not by the run
    argv = ["simulate", name, "--no-replay", "--no-plots", "--duration", str(duration), "--out", str(out)]
    assert cli.main(argv) == 0
    return out


@pytest.fixture(scope="module")
def transport_dir(tmp_path_factory):
    return _simulate(tmp_path_factory, "transport", 0.6)  # mid-move: every panel has data


@pytest.fixture(scope="module")
def squeeze_dir(tmp_path_factory):
    return _simulate(tmp_path_factory, "squeeze", 0.4)  # a hold at 20 N: flat panels, some with nothing to show


@pytest.fixture(scope="module")
def transport_mixed_dir(tmp_path_factory):
    return _simulate(tmp_path_factory, "transport_mixed", 0.1)  # the first step's internal force, and the move's start


def _figures(results, out):
    """{file stem: figure} of plot_run, each drawn as it was saved, and the files written."""
    figures = {}
    save = plotting.save

    def keep(fig, title, path, fmt="png"):
        written = save(fig, title, path, fmt)
        figures[written.stem] = fig
        return written

    plotting.save = keep
    try:
        files = plotting.plot_run(results, out)
    finally:
        plotting.save = save
    assert sorted(f.stem for f in files) == sorted(figures)
    for fig in figures.values():
        FigureCanvasAgg(fig).draw()  # a closed figure has lost its canvas
    return figures, files


@pytest.fixture(scope="module")
def transport_figures(transport_dir, tmp_path_factory):
    return _figures(load_results(transport_dir), tmp_path_factory.mktemp("transport_plots"))


@pytest.fixture(scope="module")
def squeeze_figures(squeeze_dir, tmp_path_factory):
    return _figures(load_results(squeeze_dir), tmp_path_factory.mktemp("squeeze_plots"))


@pytest.fixture(scope="module")
def transport_mixed_figures(transport_mixed_dir, tmp_path_factory):
    return _figures(load_results(transport_mixed_dir), tmp_path_factory.mktemp("transport_mixed_plots"))


def _segments(ax):
    """Every drawn data segment of `ax` in display coordinates, as (n, 2, 2)."""
    out = []
    for line in ax.lines:
        path = line.get_transform().transform_path(line.get_path())
        v = path.vertices
        if len(v) == 1 or line.get_linestyle() in ("None", "none", ""):
            out += [np.stack([p, p]) for p in v]  # markers: points
        elif len(v) > 1:
            out += list(np.stack([v[:-1], v[1:]], axis=1))
    for c in ax.collections:
        if isinstance(c, LineCollection):
            for seg in c.get_segments():
                d = c.get_transform().transform(np.asarray(seg))
                out += list(np.stack([d[:-1], d[1:]], axis=1))
    return np.array(out).reshape(-1, 2, 2)


def _hits_box(segments, box):
    """Which segments cross the rectangle `box` (x0, y0, x1, y1): Liang-Barsky clipping."""
    x0, y0, x1, y1 = box
    p, d = segments[:, 0], segments[:, 1] - segments[:, 0]
    lo, hi = np.zeros(len(p)), np.ones(len(p))
    inside = np.ones(len(p), bool)
    for axis, (a, b) in enumerate(((x0, x1), (y0, y1))):
        for q_sign, bound in ((-1, a), (1, b)):
            pk = q_sign * d[:, axis]
            qk = q_sign * (bound - p[:, axis])
            parallel = pk == 0
            inside &= ~(parallel & (qk < 0))
            with np.errstate(divide="ignore", invalid="ignore"):
                r = qk / pk
            lo = np.where(~parallel & (pk < 0), np.maximum(lo, r), lo)
            hi = np.where(~parallel & (pk > 0), np.minimum(hi, r), hi)
    return inside & (lo <= hi)


def _covered(fig):
    """[(axes title or label, artist text)] of every legend, text or annotation that lies on data of its axes."""
    renderer = fig.canvas.get_renderer()
    out = []
    for ax in fig.axes:
        frame = ax.get_window_extent(renderer)
        segs = _segments(ax)
        artists = list(ax.texts) + ([ax.get_legend()] if ax.get_legend() else [])
        for artist in artists:
            b = artist.get_window_extent(renderer)
            box = (max(b.x0, frame.x0) + 1, max(b.y0, frame.y0) + 1, min(b.x1, frame.x1) - 1, min(b.y1, frame.y1) - 1)
            if box[0] >= box[2] or box[1] >= box[3] or not len(segs):
                continue  # outside the axes, where no data is drawn
            if _hits_box(segs, box).any():
                what = artist.get_text() if hasattr(artist, "get_text") else "legend"
                out.append((ax.get_title() or ax.get_ylabel(), what))
    return out


def test_the_overlap_check_sees_a_legend_on_the_data(tmp_path):
    """The check itself, on a legend placed over a line and one placed beside the axes."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1], label="a line under the legend")
    ax.legend(loc="upper right")
    fig.canvas.draw()
    assert _covered(fig) == [("", "legend")]
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.text(0.7, 0.1, "a note in empty space", transform=ax.transAxes)
    fig.canvas.draw()
    assert _covered(fig) == []
    plt.close(fig)


@pytest.mark.parametrize("run", ["transport", "squeeze", "transport_mixed"])
def test_no_legend_or_note_covers_data_and_every_time_axis_is_labelled(run, request):
    results = load_results(request.getfixturevalue(f"{run}_dir"))
    figures, files = request.getfixturevalue(f"{run}_figures")
    assert {"task_errors", "joint_torques", "joints", "wrenches", "lyapunov", "monitors"} <= set(figures)
    for name, fig in figures.items():
        assert _covered(fig) == [], name
        assert results.scenario.name in fig.get_suptitle(), name
        for ax in fig.axes:
            label = ax.get_xlabel()
            assert label.startswith("t [s]") or label == "x [m] (world)", (name, ax.get_ylabel(), label)
            assert any(t.get_visible() and t.get_text() for t in ax.get_xticklabels()), (name, ax.get_ylabel())
            drawn = any(len(line.get_xdata()) for line in ax.lines)
            says = [t.get_text() for t in ax.texts if t.get_text().startswith("nothing to show")]
            assert drawn != bool(says), (name, ax.get_ylabel())  # data, or a text saying there is none
    dpis = {f.name: Image.open(f).info["dpi"] for f in files}
    assert {round(d[0]) for d in dpis.values()} == {DPI}, dpis


def test_the_squeeze_transient_has_a_panel_that_shows_it(squeeze_dir, squeeze_figures):
    """squeeze reaches its internal force in a few ms of a 0.4 s run: some panel of wrenches.png
    spans that transient (from the logs and the scenario's h_int,d) over at least a sixth of its
    width, with at least 5 samples in its range and the decay taking a fifth of its height; and
    it says the decay's fast part falls between two log samples."""
    results = load_results(squeeze_dir)
    logs, t = results.logs, results.logs["t"]
    h_int_d = np.asarray(results.scenario.controller.force_loop.h_int_d)
    dev = np.abs(logs["h_int"][:, :3] - h_int_d[:3]).max(axis=1)
    assert dev[0] > 1e-2  # there is a transient to show
    t_tr = t[np.flatnonzero(dev > 1e-3 * dev[0])[-1]]  # down to 0.1 % of the first deviation
    assert t_tr < 0.05 * t[-1]
    figures, _ = squeeze_figures
    showing = []
    for ax in figures["wrenches"].axes:
        x0, x1 = ax.get_xlim()
        if not (x0 <= 0.0 and x1 >= t_tr):
            continue
        box, to_px = ax.get_window_extent(), ax.transData.transform
        y = ax.get_ylim()[1]
        share = (to_px((t_tr, y))[0] - to_px((0.0, y))[0]) / box.width
        for line in ax.lines:
            x, v = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
            if len(x) < 2:
                continue
            inside = (x >= x0) & (x <= x1)
            at = [np.argmin(np.abs(x)), np.argmin(np.abs(x - t_tr))]
            drop = abs(to_px((x[at[0]], v[at[0]]))[1] - to_px((x[at[1]], v[at[1]]))[1]) / box.height
            if share > 1 / 6 and inside.sum() >= 5 and drop > 0.2:
                showing.append(ax)
    assert showing, "no panel shows the internal force's transient"
    if dev[1] < 0.1 * dev[0]:  # the decay is faster than the log period: the panel says so
        legends = " ".join(tx.get_text() for ax in showing if ax.get_legend() for tx in ax.get_legend().get_texts())
        assert "between two samples" in legends, legends


def _internal_wrench_panels(figure):
    return [next(ax for ax in figure.axes if ax.get_ylabel().startswith(f"internal {what}"))
            for what in ("force", "moment")]


@pytest.mark.parametrize("run", ["transport_mixed", "transport"])
def test_the_first_steps_internal_wrench_does_not_set_the_scale(run, request):
    """transport_mixed's first logged h_int (the first plant step's, its weld constraint on
    hand 2 still unloaded) is several times anything after it: the internal force and moment
    panels are scaled to the later samples, every one of them inside, and the first sample's
    values off the scale are marked at the edge and named in the legend.  transport's first
    sample is no outlier: its panels hold every sample, with no such mark."""
    results = load_results(request.getfixturevalue(f"{run}_dir"))
    figures, _ = request.getfixturevalue(f"{run}_figures")
    logs = results.logs
    measured = logs["t"] >= logs["measured_from"][0]
    h_int = logs["h_int"][measured]
    for ax, cols in zip(_internal_wrench_panels(figures["wrenches"]), (slice(0, 3), slice(3, 6))):
        first, rest = h_int[0, cols], h_int[1:, cols]
        bottom, top = ax.get_ylim()
        assert bottom <= rest.min() and rest.max() <= top, ax.get_ylabel()
        marks = [line for line in ax.lines if "the first step" in line.get_label()]
        outside = (first < bottom) | (first > top)
        assert len(marks) == np.count_nonzero(outside), ax.get_ylabel()
        if run == "transport":
            assert not marks and bottom <= first.min() and first.max() <= top
            continue
        stretch = max(rest.max(), first.max()) - min(rest.min(), first.min())
        assert stretch > 3 * np.ptp(rest) and marks, ax.get_ylabel()  # an outlier, and marked
        assert top - bottom < 1.2 * np.ptp(rest)  # the scale is the later samples'
        for line, value in zip(marks, first[outside]):
            assert f"{value:.3g}" in line.get_label() and line.get_ydata()[0] in (bottom, top)


def test_the_seven_joints_have_colours_a_person_can_tell_apart(transport_figures):
    figures, _ = transport_figures
    styles = []
    for name in ("joints", "joint_torques"):
        for ax in figures[name].axes:
            joints = [line for line in ax.lines if line.get_label().startswith("iiwa_joint")]
            assert len(joints) == 7, (name, ax.get_ylabel())
            rgb = np.array([to_rgb(line.get_color()) for line in joints])
            distance = np.linalg.norm(rgb[:, None] - rgb[None], axis=2)[np.triu_indices(7, 1)]
            assert distance.min() > 0.25, (name, distance.min())
            # The limits are drawn in a colour no joint has.
            limit = [to_rgb(line.get_color()) for line in ax.lines if "100 %" in line.get_label()]
            assert limit and np.linalg.norm(rgb - limit[0], axis=1).min() > 0.25
            styles.append({line.get_linestyle() for line in joints})
    assert all(len(s) == 1 for s in styles) and len({s.pop() for s in styles}) == 2  # one line style per arm


def test_monitors_plot_shows_each_signal_against_its_absolute_limit(transport_dir, transport_figures):
    figures, _ = transport_figures
    config = load_results(transport_dir).scenario.monitors
    legends = " | ".join(t.get_text() for ax in figures["monitors"].axes for t in ax.get_legend().get_texts())
    for expected in (f"at most {config.max_internal_force:.4g} N", f"at most {config.max_internal_moment:.4g} N m",
                     f"at most {1e3 * config.max_closed_chain_gap:.4g} mm",
                     f"at most {1e3 * config.max_task_position_error:.4g} mm",
                     f"at least {np.degrees(config.min_joint_limit_margin):.4g} deg",
                     f"at most {100 * config.max_joint_velocity_share:.4g} %"):
        assert expected in legends
    assert len(figures["monitors"].axes) == len(RUNTIME_SIGNALS)  # one panel per signal, no empty one
    assert not any(name in legends for name, *_ in RUNTIME_SIGNALS)  # readable names, not snake_case
    assert "no violation" in figures["monitors"].get_suptitle()


def test_settling_time_against_the_closed_form():
    """A first-order step y = 1 - exp(-t / tau) is within 2 % of its range of its end value from
    t = tau ln(1 / 0.02) on (the end value is ~1: tau << the run); the symlog rule takes it."""
    t = np.linspace(0.0, 2.0, 20001)
    tau = 0.01
    y = 1.0 - np.exp(-t / tau)
    assert plotting.settling_time(t, y[:, None]) == pytest.approx(tau * np.log(1 / plotting.SETTLED), abs=2e-4)
    assert plotting.settling_time(t, np.c_[y, np.sin(t)]) > 1.5  # a signal still moving keeps it late


# ---------------------------------------------------------------------------
# The summary's text


@pytest.mark.parametrize("value, unit, text", [
    (5.273e-06, "mm", "5.273 nm"), (4.0, "mm", "4 mm"), (0.02, "m", "20 mm"), (19.997, "N", "20 N"),
    (1.2e-4, "N m", "120 \u00b5N m"), (2500.0, "J", "2.5 kJ"), (0.0, "mm", "0 mm"), (12.5, "deg", "12.5 deg"),
    (-3e-4, "J", "-300 \u00b5J"), (0.99996e-3, "m", "1 mm"), (45.0, "%", "45 %")])
def test_values_print_in_units_that_fit_their_size(value, unit, text):
    assert format_quantity(value, unit) == text


def test_summary_says_what_each_verdict_judges(transport_dir, capsys):
    summary = load_results(transport_dir).summary
    units = {row["unit"] for row in summary["rows"]}
    assert not any(u.startswith("of ") for u in units)  # no "0 of 901" as a unit
    n = len(load_results(transport_dir).logs["t"])
    assert summary["saturated"] == {"samples": 0, "of": n, "last": False}
    judged = {v["judges"]: v for v in summary["verdicts"]}
    assert judged["safety monitors"]["text"] == "no violation"
    tracking = judged["tracking against the scenario's tolerance"]  # transport.yaml states one: 1 mm, 0.01 rad
    assert tracking["ok"] is True and tracking["text"].startswith("WITHIN")
    text = format_summary(summary)
    assert not re.search(r"\s{2,}-(\s{2,}|$)", text, re.M) and ": 0:" not in text  # no "-" cell, no "law: 0:"
    assert "safety monitors: no violation" in text
    # `dualarm show` prints it within the summary, before the list of files, and redraws monitors.png too.
    assert not (transport_dir / "monitors.png").exists()  # the run drew no plots
    assert cli.main(["show", str(transport_dir)]) == 0
    out = capsys.readouterr().out
    assert out.index("safety monitors: no violation") < out.index("wrote ")
    assert (transport_dir / "monitors.png").is_file()


def test_tracking_without_a_tolerance_is_reported_not_judged(squeeze_dir):
    judged = {v["judges"]: v for v in load_results(squeeze_dir).summary["verdicts"]}
    assert judged["tracking"]["ok"] is None and "not judged" in judged["tracking"]["text"]


def test_tracking_is_judged_against_the_scenario_tolerance(transport_dir):
    from dualarm_drake.app.summary import tracking_verdict

    logs = load_results(transport_dir).logs
    error = max(logs["absolute_position_error"][-1], logs["relative_position_error"][-1])
    angle = max(logs["absolute_orientation_error"][-1], logs["relative_orientation_error"][-1])
    loose = tracking_verdict(logs, TrackingTolerance(position=2 * error, orientation=2 * angle + 1e-9))
    tight = tracking_verdict(logs, TrackingTolerance(position=0.5 * error, orientation=2 * angle + 1e-9))
    assert loose["ok"] is True and loose["text"].startswith("WITHIN")
    assert tight["ok"] is False and tight["text"].startswith("OUTSIDE")
    with pytest.raises(ValueError, match="tracking.position"):
        TrackingTolerance(position=-1.0).validate()


def test_a_scenario_states_its_tracking_tolerance(tmp_path):
    from dualarm_drake.app.scenario import ScenarioError, load_scenario

    path = tmp_path / "s.yaml"
    path.write_text("name: s\nduration: 0.2\ntracking: {position: 0.002, orientation: 0.01}\n")
    assert load_scenario(path).tracking == TrackingTolerance(position=0.002, orientation=0.01)
    path.write_text("name: s\nduration: 0.2\ntracking: {position: .nan}\n")
    with pytest.raises(ScenarioError, match="tracking.position"):
        load_scenario(path)


# ---------------------------------------------------------------------------
# The command line's text


def test_the_task_frame_note_is_one_plain_line_in_the_cli_and_a_warning_in_the_library(tmp_path, capsys):
    import warnings

    from dualarm_drake.app.scenario import load_scenario
    from dualarm_drake.station.station import MakeDualArmStation, TaskFrameNote

    filters, show = list(warnings.filters), warnings.showwarning
    out = tmp_path / "opposed"
    assert cli.main(["simulate", "transport_opposed", "--duration", "0.01", "--no-replay", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    notes = [line for line in err.splitlines() if "note:" in line]
    assert len(notes) == 1, err  # once, though the run builds the station more than once
    assert notes[0].startswith("dualarm: note: station: the grasp frames are opposed"), notes
    assert "TaskFrameNote" not in err and "UserWarning" not in err and ".py:" not in err, err
    # A library user still gets the warning: the CLI has put Python's handling back.
    assert warnings.filters == filters and warnings.showwarning is show
    with pytest.warns(TaskFrameNote, match="grasp frames are opposed"):
        MakeDualArmStation(load_scenario("transport_opposed").station)
