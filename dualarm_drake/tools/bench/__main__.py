"""`python -m dualarm_drake.tools.bench` (the memory benchmark's subprocesses use it too)."""

import sys

from dualarm_drake.tools.bench.cli import main

sys.exit(main())
