"""The `dualarm` command."""

import argparse
import json
import sys
from pathlib import Path


def _load_station_config(path):
    from pydrake.common.yaml import yaml_load_typed

    from dualarm_drake.station import StationConfig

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

    from dualarm_drake.plotting import plot_hold
    from dualarm_drake.static_hold import run_static_hold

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
    print(f"  closed-chain gap  {summary['closed_chain_gap_max_m']:.2e} m;  joint drift {summary['joint_drift_max_rad']:.2e} rad")
    print(f"wrote {out / 'hold.npz'}, {out / 'hold_summary.json'}, {out / 'hold.png'}")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="dualarm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("hold", help="hold the object still and report the measured grasp wrenches")
    p.add_argument("--config", help="station config YAML (StationConfig fields); default scene if omitted")
    p.add_argument("--duration", type=float, default=2.0)
    p.add_argument("--out", default="results/hold")
    p.set_defaults(func=cmd_hold)
    args = parser.parse_args(argv)
    try:
        args.func(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"dualarm: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
