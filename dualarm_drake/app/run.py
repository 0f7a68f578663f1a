"""Running a scenario and writing its artefacts: logs (npz), metrics (json),
plots (png), the block diagram (dot, svg) and a Meshcat replay (html)."""

from pathlib import Path

from dualarm_drake.app.export import write_block_diagram, write_replay
from dualarm_drake.app.results import write_run
from dualarm_drake.app.simulation import SimulationFailed, build_closed_loop, run_closed_loop


def run_scenario_to_dir(scenario, out_dir, progress: bool = False):
    """Simulates `scenario` and writes every artefact to `out_dir`.  A failed
    run still writes its logs and metrics (with the reason) before returning."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    meshcat = None
    if scenario.replay:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    loop = build_closed_loop(scenario, meshcat=meshcat)
    try:
        result = run_closed_loop(loop, progress=progress)
    except SimulationFailed as e:
        result = e.result
    # Results (logs with their manifest, metrics, summary, scenario, provenance) and plots;
    # the diagram after the run, so that a broken Graphviz costs the SVG, not the run.
    _, files = write_run(out_dir, loop, result)
    files += write_block_diagram(loop.diagram, out_dir / "diagram")
    if meshcat is not None:
        files.append(write_replay(meshcat, loop, result.logs, out_dir / "replay.html"))
    return result.metrics, files


def export_diagrams(out_dir, scenario="transport"):
    """The block diagrams of the full closed loop and of each of its systems."""
    from dualarm_drake.app.scenario import load_scenario

    loop = build_closed_loop(load_scenario(scenario) if isinstance(scenario, str) else scenario)
    out_dir = Path(out_dir)
    files = write_block_diagram(loop.diagram, out_dir / "closed_loop")
    files += write_block_diagram(loop.systems["station"], out_dir / "station")
    for name in ("reference", "clik", "controller", "estimator", "lyapunov"):
        files += write_block_diagram(loop.systems[name], out_dir / name)
    sensor = loop.systems["station"].GetSubsystemByName("grasp_wrench_sensor")
    files += write_block_diagram(sensor, out_dir / "grasp_wrench_sensor")
    return files
