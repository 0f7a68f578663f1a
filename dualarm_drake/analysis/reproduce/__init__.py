"""Reproduction of the chapter's claims as measured rows.

Every claim of docs/method.md sections 3, 5 and 6 becomes one or more `Row`s: the
prediction (a formula of docs/method.md evaluated at the measured state, or a
number it states), the value measured in a Drake Simulator run of the real
station (MakeDualArmStation: discrete SAP plant, 1 ms, wrist wrench sensor),
the tolerance and the verdict.  A row whose measurement disagrees with the
chapter (or with docs/method.md) says so and gives the reason found; nothing is
tuned to make it agree.

The CLIK claims (1, 2) drive the ClikIntegrator alone: it is a kinematic
integrator and does not see the plant.  The joint-space claims (3-11) run
`dualarm_drake.analysis.regulation.RegulationLoop`: station +
KinetostaticFilterController + constant q_d (qdot_d = 0).

  harness.py           Row, Measurements (the runs shared between claims, cached)
  claims_clik.py       claims 1-2: the CLIK alone
  claims_rest.py       claims 3-7: rest states, V and the power balance, gravity estimates
  claims_force.py      claim 8: the internal-force loop
  claims_stability.py  claims 9-11: disturbance, certificate, beyond the chapter
  claims_square.py     the square case (two UR3e: S rows, rotated bases R), the mixed pair (M rows)
  claims_limits.py     a 6-joint arm's wrist singularity and torque limits (U rows)
  report.py            CLAIMS in report order, REPRODUCTION.md, run_all, reproduce_main
  plots.py             the report's figures

Claim functions: each `claim_<n><letter>(m: Measurements) -> Row`; `CLAIMS`
lists them in report order.  `run_all(out_dir)` writes REPRODUCTION.md and the
plots, `reproduce_main(out_dir)` is `dualarm reproduce --out DIR`.
"""

from dualarm_drake.analysis.reproduce.harness import Measurements, Row
from dualarm_drake.analysis.reproduce.report import CLAIMS, format_table, reproduce_main, run_all, write_report
from dualarm_drake.diagram.clik_alone import run_clik  # its home is diagram.clik_alone; re-exported for old imports

__all__ = ["CLAIMS", "Measurements", "Row", "format_table", "reproduce_main", "run_all", "run_clik", "write_report"]
