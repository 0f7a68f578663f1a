"""Running a scenario and writing its artefacts: logs (npz), metrics (json),
plots (png), the block diagram (dot, svg) and a Meshcat replay (html)."""

import json
from pathlib import Path

import numpy as np

from dualarm_drake.app.export import write_block_diagram
from dualarm_drake.app.plotting import plot_run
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
    files = write_block_diagram(loop.diagram, out_dir / "diagram")
    try:
        result = run_closed_loop(loop, progress=progress)
    except SimulationFailed as e:
        result = e.result
    np.savez_compressed(out_dir / "logs.npz", **result.logs)
    files.append(out_dir / "logs.npz")
    (out_dir / "metrics.json").write_text(json.dumps(result.metrics, indent=2))
    files.append(out_dir / "metrics.json")
    if len(result.logs["t"]) > 1:
        model = loop.station.control_model
        files += plot_run(result.logs, out_dir, title=scenario.name, arms=tuple(zip(model.arm_names, model.nq_arms)))
    if meshcat is not None:
        (out_dir / "replay.html").write_text(meshcat.StaticHtml())
        files.append(out_dir / "replay.html")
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
