"""`dualarm bench` / `python benchmarks/run.py`: runs every benchmark and writes
the report (markdown) and the raw results (JSON).

Where the outputs go:
- a full run writes `--out` (default BENCHMARKS.md) and its raw results to
  benchmarks/latest.json beside it when that folder exists (else beside --out);
- a quick run (a smoke run; its numbers are not meant to be read) writes to a
  temporary folder unless --out is given, and never overwrites a full run's
  report or results: if the target holds one, it writes to the temporary
  folder instead and says so;
- the folders of the outputs are created before the run, and the raw results
  are written first, so a long run is not lost to a missing folder.
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from dualarm_drake.tools.bench.report import HEADLINES, headline_values, render_markdown
from dualarm_drake.tools.bench.timing import environment, transport_scenario

REPO_ROOT = Path(__file__).resolve().parents[3]
QUICK_MARKER = "**Quick mode: smoke-run numbers, not for reading.**"

QUICK = dict(loop_duration=0.1, loop_repeats=2, build_duration=0.05, build_repeats=1, iso_n=20, iso_repeats=2,
             pause_at=0.05, log_n=10, log_repeats=2, log_situ_duration=0.05, log_situ_repeats=1, paired_rounds=1,
             clik_n=10, clik_repeats=2, config_duration=0.3, horizons=[0.05, 0.1], horizon_repeats=1,
             memory=[(0.1, 0.005)], steps=[0.001, 0.005], step_duration=0.05)
FULL = dict(loop_duration=None, loop_repeats=7, build_duration=1.5, build_repeats=7, iso_n=500, iso_repeats=7,
            pause_at=1.5, log_n=200, log_repeats=7, log_situ_duration=1.0, log_situ_repeats=5, paired_rounds=7,
            clik_n=400, clik_repeats=9, config_duration=3.0, horizons=[0.5, 1.0, 2.0, 4.0], horizon_repeats=5,
            memory=[(6.0, 0.005), (60.0, 0.005), (6.0, 0.1), (60.0, 0.1)],
            steps=[0.001, 0.002, 0.005], step_duration=None)


def run_benchmarks(quick=False, progress=print) -> dict:
    from dualarm_drake.tools.bench.clik_peers import bench_clik_peers
    from dualarm_drake.tools.bench.logging_cost import bench_logging, bench_logging_in_situ, bench_logging_paired
    from dualarm_drake.tools.bench.loops import bench_build_up, bench_closed_loop, bench_systems_isolated
    from dualarm_drake.tools.bench.scaling import bench_horizon, bench_memory, bench_time_step

    p = dict(QUICK if quick else FULL)
    results = {"quick": quick, "environment": environment(), "parameters": p}
    t0 = time.perf_counter()
    progress("closed loop vs bare plant, without logging, Drake built-ins loop, force-loop scenario ...")
    results["closed_loop"] = bench_closed_loop(p["loop_duration"], p["loop_repeats"], progress)
    progress("logging, per logged signal ...")
    results["logging"] = bench_logging(p["pause_at"], p["log_n"], p["log_repeats"], progress)
    results["logging"]["in_situ"] = bench_logging_in_situ(p["log_situ_duration"], p["log_situ_repeats"], progress)
    results["logging"]["paired"] = bench_logging_paired(p["loop_duration"], p["paired_rounds"], progress)
    progress("per-tick cost in the running loop (built up one system at a time) ...")
    results["build_up"] = bench_build_up(p["build_duration"], p["build_repeats"], progress)
    progress("per-call cost of each LeafSystem in isolation ...")
    results["isolated"] = bench_systems_isolated(p["pause_at"], p["iso_n"], p["iso_repeats"], progress)
    progress("CLIK step vs peers ...")
    results["clik"] = bench_clik_peers(p["clik_n"], p["clik_repeats"], p["config_duration"], progress)
    progress("cost against the simulated horizon ...")
    results["horizon"] = bench_horizon(p["horizons"], p["horizon_repeats"], progress)
    progress("memory of long runs (subprocesses) ...")
    results["memory"] = bench_memory(p["memory"], progress)
    progress("time step ...")
    duration = p["step_duration"] or transport_scenario().duration
    results["time_step"] = bench_time_step(p["steps"], duration, progress)
    results["environment"]["load_average_end"] = list(os.getloadavg())
    results["elapsed_s"] = time.perf_counter() - t0
    return results


def _holds_full_run(path: Path) -> bool:
    """Whether `path` is a report or raw results of a full (not quick) run."""
    if not path.is_file():
        return False
    try:
        text = path.read_text()
    except OSError:
        return True  # unreadable: do not touch it
    if path.suffix == ".json":
        try:
            return json.loads(text).get("quick") is not True
        except (ValueError, AttributeError):
            return True
    return QUICK_MARKER not in text


def output_paths(out_path=None, quick=False, json_path=None, progress=print):
    """(report path, raw-results path) following the rules of the module docstring."""
    quick_dir = Path(tempfile.gettempdir()) / "dualarm_bench_quick"
    if out_path is None:
        out_path = quick_dir / "BENCHMARKS.md" if quick else Path("BENCHMARKS.md")
    out_path = Path(out_path)
    if quick and _holds_full_run(out_path):
        progress(f"{out_path} holds a full run's report: the quick run writes {quick_dir / out_path.name} instead")
        out_path = quick_dir / out_path.name
    if json_path is None:
        bench_dir = out_path.resolve().parent / "benchmarks"
        json_path = bench_dir / "latest.json" if not quick and bench_dir.is_dir() else out_path.with_suffix(".json")
    json_path = Path(json_path)
    if quick:
        if _holds_full_run(json_path):
            progress(f"{json_path} holds a full run's results: the quick run writes "
                     f"{quick_dir / json_path.name} instead")
            json_path = quick_dir / json_path.name
    for path in (out_path, json_path):
        path.parent.mkdir(parents=True, exist_ok=True)
    return out_path, json_path


def _default_before(out_path: Path):
    for folder in (out_path.resolve().parent, REPO_ROOT):
        candidate = folder / "benchmarks" / "before.json"
        if candidate.is_file():
            return candidate
    return None


def bench_main(out_path=None, quick=False, *, json_path=None, before_path=None, progress=print) -> int:
    """Runs the benchmarks and writes the report and the raw results (where:
    see the module docstring).  `before_path`: raw results of an earlier run
    (default benchmarks/before.json beside out_path, else the repository's),
    rendered as the "before" column.  Returns 0."""
    out_path, json_path = output_paths(out_path, quick, json_path, progress)
    if before_path is None:
        before_path = _default_before(out_path)
    before = json.loads(Path(before_path).read_text()) if before_path else None
    results = run_benchmarks(quick=quick, progress=progress)
    raw = json.dumps(results, indent=1)
    try:
        json_path.write_text(raw)
    except OSError as e:
        fd, name = tempfile.mkstemp(prefix="dualarm_bench_", suffix=".json")
        with os.fdopen(fd, "w") as f:
            f.write(raw)
        fallback = Path(name)
        raise OSError(f"cannot write {json_path} ({e}); the raw results are in {fallback}") from None
    out_path.write_text(render_markdown(results, before))
    heads = headline_values(results)
    for name in HEADLINES:
        progress(f"{name}: {'n/a' if heads[name] is None else f'{heads[name]:.2f}'}")
    progress(f"wrote {out_path}, {json_path}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="dualarm bench", description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="markdown report to write (default BENCHMARKS.md; quick: a temporary folder)")
    parser.add_argument("--quick", action="store_true", help="short smoke run of every benchmark")
    parser.add_argument("--json", help="raw results (default benchmarks/latest.json beside --out, or --out with .json)")
    parser.add_argument("--before", help="raw results of an earlier run, shown as 'before'")
    parser.add_argument("--rss-child", nargs=2, type=float, metavar=("DURATION", "LOG_PERIOD"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.rss_child:
        from dualarm_drake.tools.bench.scaling import rss_child

        print(json.dumps(rss_child(*args.rss_child)))
        return 0
    return bench_main(args.out, args.quick, json_path=args.json, before_path=args.before)


if __name__ == "__main__":
    sys.exit(main())
