"""Entry point of the project's benchmarks: writes BENCHMARKS.md.

  python benchmarks/run.py [--quick] [--out BENCHMARKS.md] [--json PATH] [--before benchmarks/before.json]
  python -m benchmarks.run ...        (from the repository root)

The measurements live in `dualarm_drake.tools.bench` (so that `dualarm bench`
works from an installed package too); this file only calls them.  A full run
writes BENCHMARKS.md and benchmarks/latest.json (its raw results); a --quick
run (a smoke run) writes to a temporary folder unless --out is given, and
never over a full run's report.  Pinocchio is an optional peer:
`pip install -e '.[bench]'` (or `pip install pin`); without it that peer is
skipped with a note.  `benchmarks/before.json` holds the raw results of the
"before" run (main at the start of the refactor, measured by this benchmark
code), shown as the "before" column.
"""

import sys

from dualarm_drake.tools.bench import main

if __name__ == "__main__":
    sys.exit(main())
