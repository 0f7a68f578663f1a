"""Diagram wiring: the closed loop of the chapter (`loop.AddDualArmLoop`) and the
CLIK alone against a reference function (`clik_alone.run_clik`)."""
