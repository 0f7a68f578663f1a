"""The suite's shared expensive runs and how pytest-xdist schedules them.

Session-scoped (one per worker process), for any module that needs them:

* `measurements`: the reproduction's runs (dualarm_drake.analysis.reproduce.Measurements), shared by
  test_reproduce, test_square_case and test_singular_ur3e: `run_all` then re-uses every row's runs.
* `shipped_run(name, mode=None)`: a shipped scenario's closed loop, run once (replay off, the scenario
  as shipped but for the controller's mode), as (scenario, loop, result); treat all three as read-only.
  Shared by test_monitors, test_transport and test_ur3e_transport.

Compilation: under xdist, a fresh clone compiles the laws once, in two processes, before the workers start
(`pytest_sessionstart`, tests/compile_laws.py).

Scheduling (README's `--dist loadgroup`): every module is one xdist group, as under loadscope, except
that the modules of a SHARED_GROUPS entry form one group, so their shared runs are made once.  The
shared groups are collected first: the largest piece of work starts at once, and the other worker takes
the small modules meanwhile (instead of the big group starting last and running alone at the end).
"""

import copy
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

#: Modules that share a session fixture's runs and so run on one worker (group name -> module names),
#: the largest group first.
SHARED_GROUPS = {
    "reproduce": ("test_reproduce", "test_square_case", "test_singular_ur3e"),
    "shipped": ("test_monitors", "test_transport", "test_ur3e_transport"),
}
_GROUP_OF = {module: group for group, modules in SHARED_GROUPS.items() for module in modules}
_MISSING = sorted(m for m in _GROUP_OF if not (Path(__file__).parent / f"{m}.py").is_file())
if _MISSING:
    raise pytest.UsageError(f"tests/conftest.py SHARED_GROUPS names modules that do not exist: {_MISSING}")


def _laws_are_compiled() -> bool:
    """Whether numba's cache holds the two largest laws for today's sources."""
    from dualarm_drake.math import compiled  # drops machine code of other sources

    cache = compiled._PACKAGE / "systems" / "__pycache__"
    return all(any(cache.glob(f"{name}-*.nbi")) for name in ("clik_law.clik_tick", "controller_law.joint_torque"))


def pytest_sessionstart(session):
    """Before the xdist workers start: the laws compiled once, in two parallel processes
    (tests/compile_laws.py), instead of by every worker and every CLI subprocess on its own."""
    if hasattr(session.config, "workerinput") or not getattr(session.config.option, "numprocesses", None):
        return  # a worker, or one process that compiles just the laws its tests meet
    if _laws_are_compiled():
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    start = time.perf_counter()
    script = Path(__file__).with_name("compile_laws.py")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(script.parents[1]), os.environ.get("PYTHONPATH", "")])}
    procs = [subprocess.Popen([sys.executable, str(script), part], env=env, stderr=subprocess.PIPE, text=True)
             for part in ("clik", "law")]
    for proc in procs:
        err = proc.communicate()[1]
        if proc.returncode != 0:
            raise pytest.UsageError(f"tests/compile_laws.py failed ({proc.returncode}):\n{err}")
    if reporter is not None:
        reporter.write_line(f"compiled the laws (numba cache) in {time.perf_counter() - start:.0f} s")


def _module(item) -> str:
    return Path(item.nodeid.split("::")[0]).stem


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(_GROUP_OF.get(_module(item), _module(item))))
    order = {group: i for i, group in enumerate(SHARED_GROUPS)}  # largest first
    items.sort(key=lambda item: order.get(_GROUP_OF.get(_module(item)), len(order)))  # stable within a group


@pytest.fixture(scope="session")
def measurements():
    from dualarm_drake.analysis import reproduce as R

    return R.Measurements(bisection_iterations=7)


@pytest.fixture(scope="session")
def shipped_run():
    from dualarm_drake.app.scenario import load_scenario
    from dualarm_drake.app.simulation import build_closed_loop, run_closed_loop

    cache = {}

    def run(name, mode=None):
        scenario = load_scenario(name)
        scenario.replay = False
        if mode is not None:
            scenario.controller.mode = mode
        key = (name, scenario.controller.mode)
        if key not in cache:
            loop = build_closed_loop(scenario)
            cache[key] = (copy.deepcopy(scenario), loop, run_closed_loop(loop))
        return cache[key]

    return run
