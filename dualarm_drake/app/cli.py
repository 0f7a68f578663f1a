"""The `dualarm` command."""

import argparse
import contextlib
import json
import math
import signal
import sys
import threading
import warnings
from pathlib import Path


class _UsageError(Exception):
    """A command-line argument argparse refused (main prints it on one line, exit code 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise _UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def _seconds(text):
    """argparse type: a positive, finite number of seconds."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive, finite number of seconds, got {text!r}")
    return value


def _count(text):
    """argparse type: a positive integer (also written 1e6)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if not (math.isfinite(value) and value >= 1 and value == int(value)):
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return int(value)


def _add_limit_flags(p):
    p.add_argument("--max-duration", type=_seconds, help="raise the guard on simulated time (default 600 s)")
    p.add_argument("--max-ticks", type=_count, help="raise the guard on plant steps (default 1e6)")
    p.add_argument("--overwrite", action="store_true", help="replace the run already in --out")


def _apply_limits(limits, args):
    if args.max_duration is not None:
        limits.max_duration = args.max_duration
    if args.max_ticks is not None:
        limits.max_ticks = args.max_ticks
    if getattr(args, "max_log_samples", None) is not None:
        limits.max_log_samples = args.max_log_samples


def cmd_hold(args):
    import numpy as np

    from dualarm_drake.app.hold import run_static_hold
    from dualarm_drake.app.plotting import plot_hold
    from dualarm_drake.app.run import check_out_dir, prepare_out_dir
    from dualarm_drake.app.scenario import RunLimits, check_hold_limits, load_station_config
    from dualarm_drake.station.station import StationConfig

    config = StationConfig() if args.config is None else load_station_config(args.config)
    limits = RunLimits()
    _apply_limits(limits, args)
    check_hold_limits(config, args.duration, limits)
    check_out_dir(args.out, args.overwrite)
    if args.check:
        from dualarm_drake.station.station import MakeDualArmStation

        MakeDualArmStation(config)  # the arms can hold the object where the config puts it
        print(f"hold config is valid ({args.duration:g} s); nothing was written")
        return 0
    print(f"static hold: {args.duration} s, object {config.object.mass} kg ...", flush=True)
    result = run_static_hold(config, duration=args.duration)
    out = prepare_out_dir(args.out, args.overwrite)
    np.savez(out / "hold.npz", t=result.t, h=result.h, x=result.x, h_int=result.h_int, q0=result.q0, g_o=result.g_o)
    summary = result.summary()
    (out / "hold_summary.json").write_text(json.dumps(summary, indent=2))
    plot_hold(result, out / "hold.png")
    f = summary["force_sum_N"]
    print(f"  hands' force sum  [{f[0]:.4f}, {f[1]:.4f}, {f[2]:.4f}] N   (object weight {summary['weight_N']:.4f} N)")
    print(f"  internal force    max |f_int| {summary['h_int_max_force_N']:.2e} N, "
          f"max |mu_int| {summary['h_int_max_moment_Nm']:.2e} N m")
    print(f"  closed-chain gap  {summary['closed_chain_gap_max_m']:.2e} m;  "
          f"joint drift {summary['joint_drift_max_rad']:.2e} rad")
    print(f"wrote {out / 'hold.npz'}, {out / 'hold_summary.json'}, {out / 'hold.png'}")


def _announce_compilation(stream=None, package=None) -> None:
    """Says so when the control laws have no compiled machine code cached yet
    (the first run after an install or a source change compiles them)."""
    import dualarm_drake
    import dualarm_drake.math.compiled  # noqa: F401  (importing it drops stale machine code)

    package = Path(package or Path(dualarm_drake.__file__).resolve().parent)
    if not any(package.rglob("__pycache__/*.nbi")):
        print("compiling the control laws (first run, ~35 s)...", file=stream or sys.stderr, flush=True)


def _print_summary(out: Path) -> None:
    from dualarm_drake.app.results import load_results
    from dualarm_drake.app.summary import format_summary

    summary = load_results(out).summary
    if summary is not None:
        print(format_summary(summary))


def _simulate_live(scenario, out: Path, rate: float) -> int:
    from pydrake.geometry import Meshcat

    from dualarm_drake.app.export import write_block_diagram
    from dualarm_drake.app.results import write_run
    from dualarm_drake.app.run import prepare_out_dir
    from dualarm_drake.app.show import run_live, wait_for_ctrl_c
    from dualarm_drake.app.simulation import build_closed_loop

    meshcat = Meshcat()
    print(f"Meshcat: open {meshcat.web_url()} in a browser; running at {rate:g}x real time (Ctrl-C ends)",
          flush=True)
    loop = build_closed_loop(scenario, meshcat=meshcat)
    try:
        result = run_live(loop, rate)
    except KeyboardInterrupt:
        print("\ninterrupted: nothing written", file=sys.stderr)
        return 130
    out = prepare_out_dir(out, overwrite=True)  # check_out_dir has already refused a run without --overwrite
    _, files = write_run(out, loop, result)
    files += write_block_diagram(loop.diagram, out / "diagram")
    _print_summary(out)
    print("wrote " + ", ".join(str(f) for f in files))
    wait_for_ctrl_c(meshcat)
    return 1 if result.metrics.get("failure") else 0


def _load_for_simulate(args):
    """The scenario with the command line's overrides applied and validated, and its warnings."""
    from dualarm_drake.app.scenario import load_scenario, validate_scenario

    scenario = load_scenario(args.scenario, validate=False)
    if args.analytic_checks is not None:
        scenario.checks = args.analytic_checks
    if args.duration is not None:
        scenario.duration = args.duration
    if args.no_replay or args.meshcat:
        scenario.replay = False
    _apply_limits(scenario.limits, args)
    return scenario, validate_scenario(scenario, where=str(args.scenario))


def cmd_simulate(args):
    from dualarm_drake.app.run import build_checked_loop, check_out_dir, run_scenario_to_dir
    from dualarm_drake.app.simulation import SimulationInterrupted

    if args.rate is not None and not args.meshcat:
        raise _UsageError("dualarm simulate: --rate sets the pace of --meshcat; a batch run goes as fast as it can "
                          "(add --meshcat or leave --rate out)")
    scenario, scenario_warnings = _load_for_simulate(args)
    out = Path(args.out or f"results/{scenario.name}")
    check_out_dir(out, args.overwrite)
    for w in scenario_warnings:
        print(f"dualarm: warning: {w}", file=sys.stderr)
    if args.check:
        scenario.replay = False
        build_checked_loop(scenario)  # the station's pose and every waypoint reachable
        print(f"scenario '{scenario.name}' is valid ({scenario.duration:g} s); nothing was written")
        return 0
    print(f"scenario '{scenario.name}': {scenario.description}".rstrip(": "), flush=True)
    _announce_compilation()
    if args.meshcat:
        return _simulate_live(scenario, out, 1.0 if args.rate is None else args.rate)
    try:
        metrics, files = run_scenario_to_dir(scenario, out, progress=True, overwrite=args.overwrite,
                                             plots=not args.no_plots)
    except SimulationInterrupted as e:
        print("wrote " + ", ".join(str(f) for f in e.files))
        print(f"dualarm: {e}", file=sys.stderr)
        return 128 + e.signal  # 130 for SIGINT (Ctrl-C), 143 for SIGTERM
    _print_summary(out)
    print("wrote " + ", ".join(str(f) for f in files))
    print(f"  wall time {metrics['total_wall_time_s']:.1f} s: the simulation {metrics['simulation_wall_time_s']:.1f} s "
          f"(real-time factor {metrics['real_time_factor']:.3g}), the rest building and writing")
    if metrics.get("failure"):
        print(f"dualarm: error: {metrics['failure']}", file=sys.stderr)
        return 1
    return _report_violations(metrics)


#: Exit code of a run that finished but violated its monitors' limits.
EXIT_VIOLATION = 3


def _report_violations(metrics) -> int:
    """The exit code of a finished run: EXIT_VIOLATION when a monitor was violated (the summary lists them)."""
    return EXIT_VIOLATION if metrics.get("violations") else 0


def cmd_show(args):
    from dualarm_drake.app.show import show_main

    return show_main(args.dir, args.out, args.format)


def cmd_list(args):
    from dualarm_drake.app.show import list_main

    return list_main()


def cmd_diagram(args):
    from dualarm_drake.app.run import export_diagrams

    files = export_diagrams(Path(args.out), scenario=args.scenario)
    print("wrote " + ", ".join(str(f) for f in files))


def cmd_reproduce(args):
    from dualarm_drake.analysis.reproduce import reproduce_main

    return reproduce_main(args.out)


def cmd_analyze(args):
    from dualarm_drake.app.analyze import analyze_main

    return analyze_main(args.scenario, args.out)


def cmd_identify(args):
    from dualarm_drake.app.identify import ExcitationConfig, identify_main

    chosen = {name: getattr(args, name) for name in ("angle_deg", "shift", "segment", "rest", "settle")
              if getattr(args, name) is not None}
    return identify_main(args.scenario, args.out, overwrite=args.overwrite, excitation=ExcitationConfig(**chosen))


def cmd_stress(args):
    from dualarm_drake.app.stress import stress_main

    return stress_main(args.out, quick=args.quick)


def cmd_bench(args):
    from dualarm_drake.tools.bench import bench_main

    return bench_main(args.out, quick=args.quick)


def cmd_sweep(args):
    from dualarm_drake.app.sweep.runner import sweep_main

    return sweep_main(args.sweep, out=args.out, workers=args.workers, scheduler=args.scheduler)


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default, except when there is none (None) or it is a flag's False."""

    def _get_help_string(self, action):
        if action.default in (None, False) or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    """The `dualarm` argument parser (every subcommand and option, with help)."""
    formatter = _DefaultsFormatter
    parser = _Parser(prog="dualarm", description=__doc__, formatter_class=formatter)
    sub = parser.add_subparsers(dest="command", required=True)

    def add(name, text):
        return sub.add_parser(name, help=text, description=text, formatter_class=formatter)

    p = add("hold", "hold the object still and report the measured grasp wrenches")
    p.add_argument("--config", help="station config YAML (StationConfig fields); the default scene if omitted")
    p.add_argument("--duration", type=_seconds, default=2.0, help="simulated time (s)")
    p.add_argument("--out", default="results/hold", help="output directory")
    p.add_argument("--check", action="store_true", help="validate --config, --duration and --out, and stop")
    _add_limit_flags(p)
    p.set_defaults(func=cmd_hold)
    p = add("simulate", "simulate a scenario (a YAML file, or a shipped one by name: see `dualarm list`)")
    p.add_argument("scenario", help="scenario file, or one of the shipped names (e.g. transport)")
    p.add_argument("--out", help="output directory (default results/<scenario name>)")
    p.add_argument("--duration", type=_seconds, help="override the scenario's duration (s)")
    p.add_argument("--no-replay", action="store_true", help="skip the Meshcat HTML replay")
    p.add_argument("--no-plots", action="store_true",
                   help="skip the plots (about 1 s each); `dualarm show DIR` draws them later")
    p.add_argument("--meshcat", action="store_true",
                   help="watch live in Meshcat (a browser tab) at --rate times real time; stays open until Ctrl-C")
    p.add_argument("--rate", type=_seconds,
                   help="real-time rate of --meshcat (default 1 = real time); only with --meshcat")
    p.add_argument("--check", action="store_true",
                   help="validate the scenario, its waypoints and --out, and stop: run nothing, write nothing")
    p.add_argument("--analytic-checks", choices=("error", "warn"),
                   help="override the scenario's `checks`: a broken stability bound is an error or a warning")
    _add_limit_flags(p)
    p.add_argument("--max-log-samples", type=_count, help="raise the guard on logged samples (default 250000)")
    p.set_defaults(func=cmd_simulate)
    p = add("show", "replot a saved run (a folder written by `simulate`) and print its summary")
    p.add_argument("dir", help="results folder of a run")
    p.add_argument("--out", help="where to write the plots (default: the results folder)")
    p.add_argument("--format", choices=("png", "svg", "pdf"), default="png", help="image format of the plots")
    p.set_defaults(func=cmd_show)
    p = add("list", "list the shipped scenarios with their descriptions")
    p.set_defaults(func=cmd_list)
    p = add("diagram", "export the block diagrams (full system and each LeafSystem)")
    p.add_argument("--out", default="diagrams", help="output directory")
    p.add_argument("--scenario", default="transport", help="scenario whose closed loop is drawn")
    p.set_defaults(func=cmd_diagram)
    p = add("reproduce", "measure every claim of the chapter and write REPRODUCTION.md")
    p.add_argument("--out", default="results/reproduction", help="output directory")
    p.set_defaults(func=cmd_reproduce)
    p = add("analyze", "Lyapunov analysis of a scenario: V, V_o, rest-state conditions, certificate")
    p.add_argument("scenario", help="scenario file, or one of the shipped names")
    p.add_argument("--out", help="write analysis.json and analysis.png here")
    p.set_defaults(func=cmd_analyze)
    p = add("identify", "excite the held object, identify its mass, centre of mass and inertia from the wrist "
                        "wrenches, and write them as a station.object block")
    p.add_argument("scenario", help="scenario file, or one of the shipped names")
    p.add_argument("--out", help="output directory (default results/identify_<scenario name>)")
    p.add_argument("--overwrite", action="store_true", help="replace what --out already holds")
    for flag, what in (("--angle-deg", "rotation about each axis of the absolute frame (deg)"),
                       ("--shift", "translation along each world axis (m)"),
                       ("--segment", "duration of each out and back segment (s)"),
                       ("--rest", "the rest before the motion (s)"), ("--settle", "the rest after it (s)")):
        p.add_argument(flag, type=float, default=None, help=f"excitation: {what}")
    p.set_defaults(func=cmd_identify)
    p = add("bench", "measure the closed loop and CLIK against peers; write BENCHMARKS.md")
    p.add_argument("--out", default=None,
                   help="markdown report (default BENCHMARKS.md; a quick run never overwrites a full run's report)")
    p.add_argument("--quick", action="store_true", help="tiny horizons and few repetitions (a smoke run)")
    p.set_defaults(func=cmd_bench)
    p = add("stress", "run every fault at two or three strengths; write ROBUSTNESS.md")
    p.add_argument("--out", default=".", help="directory for ROBUSTNESS.md and its plots (robustness/)")
    p.add_argument("--quick", action="store_true", help="one strength per fault, short runs (a smoke run)")
    p.set_defaults(func=cmd_stress)
    p = add("sweep", "run a parameter study (a sweep file, or a shipped one) on dask.distributed")
    p.add_argument("sweep", help="sweep file, or one of the shipped names (e.g. force_loop_stability)")
    p.add_argument("--out", help="output directory (default results/sweeps/<sweep name>); a rerun resumes it")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="local cluster: number of worker processes (default: one per core)")
    g.add_argument("--scheduler", help="an existing dask scheduler, tcp://HOST:PORT")
    p.set_defaults(func=cmd_sweep)
    return parser


def main(argv=None):
    from dualarm_drake.app.results import set_command

    parser = build_parser()
    set_command(["dualarm", *argv] if argv is not None else ["dualarm", *sys.argv[1:]])
    # Exit codes: 0 done; 1 the run failed (diverged, or the simulator raised); 2 bad input
    # (a one-line message naming the field or argument; nothing written); 128 + signal for a
    # run stopped by a signal (130 Ctrl-C, 143 SIGTERM), its logs and metrics kept.
    # SIGTERM outside a run's simulation (which stops between two chunks, keeping its logs) ends the
    # command with exit code 143 and a message instead of killing it.
    previous = _UNSET
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        try:
            args = parser.parse_args(argv)
        except SystemExit as e:  # --help
            return e.code if isinstance(e.code, int) else 0
        with _notes_on_stderr():
            return args.func(args) or 0
    except _Terminated:
        print("dualarm: terminated by SIGTERM", file=sys.stderr)
        return 128 + signal.SIGTERM
    except _UsageError as e:
        return _error(e)
    except (ValueError, FileNotFoundError) as e:  # ScenarioError, OutputDirError, ... name the field
        return _error(e)
    except OSError as e:  # a file that could not be written during the run
        return _error(e, code=1)
    except KeyboardInterrupt:
        print("dualarm: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not _UNSET:
            signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


_UNSET = object()


@contextlib.contextmanager
def _notes_on_stderr():
    """The station's TaskFrameNote (a UserWarning for library users) as one plain line,
    "dualarm: note: ...", on stderr, once per text however often the station is built;
    every other warning is shown as Python shows it."""
    from dualarm_drake.station.station import TaskFrameNote

    seen = set()
    with warnings.catch_warnings():
        show = warnings.showwarning
        warnings.simplefilter("always", TaskFrameNote)  # the once-per-text rule is below

        def show_note(message, category, filename, lineno, file=None, line=None):
            if not issubclass(category, TaskFrameNote):
                return show(message, category, filename, lineno, file, line)
            text = " ".join(str(message).split())
            if text not in seen:
                seen.add(text)
                print(f"dualarm: note: {text}", file=sys.stderr, flush=True)

        warnings.showwarning = show_note
        yield


class _Terminated(BaseException):
    """SIGTERM arrived outside a run's simulation."""


def _on_sigterm(signum, frame):
    raise _Terminated()


def _error(e, code=2):
    message = " ".join(str(e).split()) or type(e).__name__  # one line
    print(f"dualarm: error: {message}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
