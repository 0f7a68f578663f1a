"""Benchmarks of the closed loop and of the CLIK step (`dualarm bench`, `benchmarks/run.py`).

Everything is measured in one process and reported as ratios against a
baseline run in the same process, because the machine is shared and noisy:
runs are repeated and interleaved (baseline and subject alternate) and the
median and the spread (min, max) of the per-repetition values are reported.
No number here is asserted anywhere.

By concern:
- `timing`: statistics, the machine, the scenarios, the bare plant, timing a diagram;
- `loops`: the closed loop against the bare plant, itself without logging, the
  Drake built-ins loop (`drake_peer`) and the force-loop scenario; the loop
  built up one system at a time (with the floors of `skeleton`); each
  LeafSystem in isolation;
- `logging_cost`: what logging costs, per logged signal;
- `clik_peers`: the CLIK step against DoDifferentialInverseKinematics,
  DifferentialInverseKinematicsSystem, the numpy floor and Pinocchio;
- `scaling`: the horizon, the memory of long runs, the time step;
- `report`, `sections`: BENCHMARKS.md;
- `cli`: `run_benchmarks`, `bench_main` and the command line.
"""

from dualarm_drake.tools.bench.cli import bench_main, main, run_benchmarks
from dualarm_drake.tools.bench.report import HEADLINES, headline_values, read_headlines, render_markdown
from dualarm_drake.tools.bench.timing import summary

__all__ = ["HEADLINES", "bench_main", "headline_values", "main", "read_headlines", "render_markdown",
           "run_benchmarks", "summary"]
