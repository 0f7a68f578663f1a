"""Compiles the numba laws into their on-disk cache, half of them per process.

A fresh clone has no cache, and every test process would compile the laws it
meets itself.  `tests/conftest.py`
runs this script twice in parallel before the suite's workers start: part
"clik" evaluates the CLIK's discrete update (clik_tick and its callees), part
"law" the controller's torque, the wrist sensor, the estimator and the monitors,
of the shipped force-loop scenario.  The workers then load the machine code.

    python tests/compile_laws.py clik|law
"""

import sys


def compile_part(part: str) -> None:
    from dualarm_drake.app.scenario import load_scenario, validate_scenario
    from dualarm_drake.app.simulation import build_closed_loop

    scenario = load_scenario("squeeze")  # the force loop: the longest torque law
    scenario.replay = False
    validate_scenario(scenario)
    closed = build_closed_loop(scenario, analysis_systems=part == "law")
    root = closed.diagram.CreateDefaultContext()
    loop = closed.dual_arm_loop
    if part == "clik":
        clik_context = loop.clik.GetMyContextFromRoot(root)
        loop.clik.EvalUniquePeriodicDiscreteUpdate(clik_context)
    elif part == "law":
        for system in closed.diagram.GetSystems():  # every output but the CLIK's update
            context = system.GetMyContextFromRoot(root)
            for i in range(system.num_output_ports()):
                system.get_output_port(i).Eval(context)
    else:
        raise SystemExit(f"compile_laws.py: part must be 'clik' or 'law', not {part!r}")


if __name__ == "__main__":
    compile_part(sys.argv[1])
