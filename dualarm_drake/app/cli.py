"""The `dualarm` command."""

import argparse
import json
import sys
from pathlib import Path


def _load_station_config(path):
    from pydrake.common.yaml import yaml_load_typed

    from dualarm_drake.station.station import StationConfig

    if path is None:
        return StationConfig()
    path = Path(path)
    if not path.is_file():
        raise SystemExit(f"dualarm: station config '{path}' does not exist")
    try:
        return yaml_load_typed(schema=StationConfig, filename=str(path))
    except RuntimeError as e:
        raise SystemExit(f"dualarm: station config '{path}' is malformed: {e}") from None


def cmd_hold(args):
    import numpy as np

    from dualarm_drake.app.hold import run_static_hold
    from dualarm_drake.app.plotting import plot_hold

    config = _load_station_config(args.config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"static hold: {args.duration} s, object {config.object.mass} kg ...", flush=True)
    result = run_static_hold(config, duration=args.duration)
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


def cmd_simulate(args):
    from dualarm_drake.app.run import run_scenario_to_dir
    from dualarm_drake.app.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario.duration = args.duration
    if args.no_replay:
        scenario.replay = False
    out = Path(args.out or f"results/{scenario.name}")
    print(f"scenario '{scenario.name}': {scenario.description}".rstrip(": "), flush=True)
    metrics, files = run_scenario_to_dir(scenario, out, progress=True)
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


def cmd_sweep(args):
    from dualarm_drake.app.sweep.runner import sweep_main

    return sweep_main(args.sweep, out=args.out, workers=args.workers, scheduler=args.scheduler)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="dualarm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("hold", help="hold the object still and report the measured grasp wrenches")
    p.add_argument("--config", help="station config YAML (StationConfig fields); default scene if omitted")
    p.add_argument("--duration", type=float, default=2.0)
    p.add_argument("--out", default="results/hold")
    p.set_defaults(func=cmd_hold)
    p = sub.add_parser("simulate", help="simulate a scenario (a YAML file, or a shipped one by name)")
    p.add_argument("scenario", help="scenario file, or one of the shipped names (e.g. transport)")
    p.add_argument("--out", help="output directory (default results/<scenario name>)")
    p.add_argument("--duration", type=float, help="override the scenario's duration (s)")
    p.add_argument("--no-replay", action="store_true", help="skip the Meshcat HTML replay")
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
    p = sub.add_parser("sweep", help="run a parameter study (a sweep file, or a shipped one) on dask.distributed")
    p.add_argument("sweep", help="sweep file, or one of the shipped names (e.g. force_loop_stability)")
    p.add_argument("--out", help="output directory (default results/sweeps/<sweep name>); a rerun resumes it")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="local cluster: number of worker processes (default: one per core)")
    g.add_argument("--scheduler", help="an existing dask scheduler, tcp://HOST:PORT")
    p.set_defaults(func=cmd_sweep)
    args = parser.parse_args(argv)
    try:
        return args.func(args) or 0
    except (ValueError, FileNotFoundError) as e:
        print(f"dualarm: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
