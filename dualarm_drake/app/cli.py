"""The `dualarm` command."""

import argparse
import json
import math
import signal
import sys
import threading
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


def _load_for_simulate(args):
    """The scenario with the command line's overrides applied and validated, and its warnings."""
    from dualarm_drake.app.scenario import load_scenario, validate_scenario

    scenario = load_scenario(args.scenario, validate=False)
    if args.checks is not None:
        scenario.checks = args.checks
    if args.duration is not None:
        scenario.duration = args.duration
    if args.no_replay:
        scenario.replay = False
    _apply_limits(scenario.limits, args)
    return scenario, validate_scenario(scenario, where=str(args.scenario))


def cmd_simulate(args):
    from dualarm_drake.app.run import build_checked_loop, check_out_dir, run_scenario_to_dir
    from dualarm_drake.app.simulation import SimulationInterrupted

    scenario, warnings = _load_for_simulate(args)
    out = Path(args.out or f"results/{scenario.name}")
    check_out_dir(out, args.overwrite)
    for w in warnings:
        print(f"dualarm: warning: {w}", file=sys.stderr)
    if args.check:
        scenario.replay = False
        build_checked_loop(scenario)  # the station's pose and every waypoint reachable
        print(f"scenario '{scenario.name}' is valid ({scenario.duration:g} s); nothing was written")
        return 0
    print(f"scenario '{scenario.name}': {scenario.description}".rstrip(": "), flush=True)
    try:
        metrics, files = run_scenario_to_dir(scenario, out, progress=True, overwrite=args.overwrite)
    except SimulationInterrupted as e:
        print("wrote " + ", ".join(str(f) for f in e.files))
        print(f"dualarm: {e}", file=sys.stderr)
        return 128 + e.signal  # 130 for SIGINT (Ctrl-C), 143 for SIGTERM
    for key in ("absolute_position_error_max_m", "absolute_orientation_error_max_rad", "relative_position_error_max_m",
                "closed_chain_gap_max_m", "internal_force_max_N", "internal_moment_max_Nm", "saturated_samples",
                "real_time_factor"):
        print(f"  {key:40s} {metrics[key]:.4g}")
    print("wrote " + ", ".join(str(f) for f in files))
    if metrics.get("failure"):
        print(f"dualarm: error: {metrics['failure']}", file=sys.stderr)
        return 1
    return 0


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


def cmd_bench(args):
    from dualarm_drake.tools.bench import bench_main

    return bench_main(args.out, quick=args.quick)


def main(argv=None):
    parser = _Parser(prog="dualarm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("hold", help="hold the object still and report the measured grasp wrenches")
    p.add_argument("--config", help="station config YAML (StationConfig fields); default scene if omitted")
    p.add_argument("--duration", type=_seconds, default=2.0)
    p.add_argument("--out", default="results/hold")
    p.add_argument("--check", action="store_true", help="validate --config, --duration and --out, and stop")
    _add_limit_flags(p)
    p.set_defaults(func=cmd_hold)
    p = sub.add_parser("simulate", help="simulate a scenario (a YAML file, or a shipped one by name)")
    p.add_argument("scenario", help="scenario file, or one of the shipped names (e.g. transport)")
    p.add_argument("--out", help="output directory (default results/<scenario name>)")
    p.add_argument("--duration", type=_seconds, help="override the scenario's duration (s)")
    p.add_argument("--no-replay", action="store_true", help="skip the Meshcat HTML replay")
    p.add_argument("--check", action="store_true",
                   help="validate the scenario, its waypoints and --out, and stop: run nothing, write nothing")
    p.add_argument("--checks", choices=("error", "warn"),
                   help="override the scenario's `checks`: a broken stability bound is an error or a warning")
    _add_limit_flags(p)
    p.add_argument("--max-log-samples", type=_count, help="raise the guard on logged samples (default 250000)")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("diagram", help="export the block diagrams (full system and each LeafSystem)")
    p.add_argument("--out", default="diagrams")
    p.add_argument("--scenario", default="transport")
    p.set_defaults(func=cmd_diagram)
    p = sub.add_parser("reproduce", help="measure every claim of the chapter and write REPRODUCTION.md")
    p.add_argument("--out", default="results/reproduction")
    p.set_defaults(func=cmd_reproduce)
    p = sub.add_parser("analyze", help="Lyapunov analysis of a scenario: V, V_o, rest-state conditions, certificate")
    p.add_argument("scenario", help="scenario file, or one of the shipped names")
    p.add_argument("--out", help="write analysis.json and analysis.png here")
    p.set_defaults(func=cmd_analyze)
    p = sub.add_parser("bench", help="measure the closed loop and CLIK against peers; write BENCHMARKS.md")
    p.add_argument("--out", default="BENCHMARKS.md")
    p.add_argument("--quick", action="store_true", help="tiny horizons and few repetitions (a smoke run)")
    p.set_defaults(func=cmd_bench)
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
