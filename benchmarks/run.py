"""Entry point of the project's benchmarks (issue 5): writes BENCHMARKS.md.

  python benchmarks/run.py [--quick] [--out BENCHMARKS.md] [--before benchmarks/before.json]
  python -m benchmarks.run ...        (from the repository root)

The measurements live in `dualarm_drake.tools.bench` (so that `dualarm bench` works
from an installed package too); this file only calls them.  Pinocchio is an
optional peer: `pip install -e '.[bench]'` (or `pip install pin`); without it
that peer is skipped with a note.  `benchmarks/before.json` holds the raw
results of the run made before the speed work, shown as the "before" column.
"""

import sys

from dualarm_drake.tools.bench import bench_main, main

__all__ = ["bench_main", "main"]

if __name__ == "__main__":
    sys.exit(main())
