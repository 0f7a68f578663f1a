"""`python -m dualarm_drake`: the `dualarm` command."""

import sys

from dualarm_drake.app.cli import main

sys.exit(main())
