"""Benchmarks of the closed loop and of the CLIK step (`dualarm bench`, `benchmarks/run.py`).

Everything is measured in one process and reported as ratios against a
baseline run in the same process, because the machine is shared and noisy:
runs are repeated and interleaved (baseline and subject alternate) and the
median and the spread (min, max) of the per-repetition values are reported.

1. Closed loop vs bare plant: the wall time of the shipped transport
   scenario (`build_closed_loop` + `run_closed_loop`, replay off, logging at
   the scenario's log period) over the wall time of the same station plant
   stepped with fixed actuation (its gravity torques at q0, a
   ConstantVectorSource) over the same horizon.  Also the real-time factor,
   the per-tick cost of each LeafSystem in the running loop (the loop built up
   one system at a time) and in isolation (a hot loop on a context taken from
   the running loop, cache invalidated each call).
2. CLIK step vs peers on the same 12x14 cooperative task and configurations
   (sampled along the transport run): our ClikIntegrator update, Drake's
   DoDifferentialInverseKinematics with the stacked Jacobian, Drake's
   DifferentialInverseKinematicsSystem with the two grasp frames as goals, the
   floor (two Jacobians from the plant + one damped 12x14 solve in numpy), and
   Pinocchio's Jacobians when `pin` is installed (the `bench` extra).
3. Scaling: wall time against the simulated horizon, peak RSS of long runs
   (each in a subprocess), and the time step (1, 2, 5 ms) with the accuracy
   each gives.

`bench_main(out_path, quick)` writes BENCHMARKS.md (and a JSON of the raw
results next to it).  Quick mode shortens every horizon and repetition count
(a smoke run of every code path, seconds instead of minutes); its numbers are
not meant to be read.  No number here is asserted anywhere.
"""

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

HEADLINE_LOOP = "closed loop / bare plant"
HEADLINE_CLIK = "CLIK / DoDifferentialInverseKinematics"
TARGET_LOOP = 1.5
TARGET_CLIK = 0.25
TARGET_FLOOR = 2.0


# ----------------------------------------------------------------------------
# statistics and environment


def summary(values) -> dict:
    """Median and spread of repeated measurements."""
    a = np.asarray(values, dtype=float)
    return {
        "median": float(np.median(a)),
        "min": float(a.min()),
        "max": float(a.max()),
        "q1": float(np.percentile(a, 25)),
        "q3": float(np.percentile(a, 75)),
        "n": int(a.size),
    }


def environment() -> dict:
    import pydrake

    info = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "drake": getattr(pydrake, "__version__", "?"),
        "numpy": np.__version__,
        "cpus": os.cpu_count(),
        "load_average": list(os.getloadavg()),
    }
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from importlib.metadata import version

        info["drake"] = version("drake")
    except Exception:
        pass
    pin = _pinocchio()
    info["pinocchio"] = pin.__version__ if pin is not None else None
    try:
        root = Path(__file__).resolve().parents[2]
        commit = subprocess.run(
            ["git", "-C", str(root), "describe", "--always"], capture_output=True, text=True, timeout=10
        ).stdout.strip() or None
        # "-dirty" if anything but the benchmark's own outputs differs from the commit.
        changed = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--", ".",
             ":!BENCHMARKS.md", ":!benchmarks/latest.json"], capture_output=True, text=True, timeout=10
        ).stdout.strip()
        info["git"] = None if commit is None else commit + ("-dirty" if changed else "")
    except Exception:
        info["git"] = None
    return info


def _pinocchio():
    try:
        import pinocchio
    except ImportError:
        return None
    return pinocchio


@contextmanager
def _quiet_stdout():
    """Silences C-level writes to stdout (OSQP prints a line per solve)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _per_call_us(fn, n, repeats, setup=None):
    """Per-call wall times (us) of `fn`, one median-able value per batch of n
    calls; `setup` (e.g. the cache invalidation that makes each call do its
    work) runs before each call, outside the timed region."""
    clock = time.perf_counter
    out = []
    for _ in range(repeats):
        total = 0.0
        if setup is None:
            t0 = clock()
            for _ in range(n):
                fn()
            total = clock() - t0
        else:
            for _ in range(n):
                setup()
                t0 = clock()
                fn()
                total += clock() - t0
        out.append(1e6 * total / n)
    return out


# ----------------------------------------------------------------------------
# 1. closed loop vs bare plant


def transport_scenario(duration=None, log_period=None, time_step=None):
    from dualarm_drake.app.scenario import load_scenario

    scenario = load_scenario("transport")
    scenario.replay = False
    if duration is not None:
        scenario.duration = float(duration)
    if log_period is not None:
        scenario.log_period = float(log_period)
    if time_step is not None:
        scenario.station.time_step = scenario.clik.period = scenario.controller.period = float(time_step)
    return scenario


def _station_gravity(station):
    context = station.plant.CreateDefaultContext()
    station.plant.SetPositions(context, station.q0)
    return -station.plant.CalcGravityGeneralizedForces(context)


def build_bare_plant(scenario, actuation=None):
    """The station of `scenario` driven by a C++ source: its gravity torques at
    q0 (ConstantVectorSource), or `actuation` = (t, tau) replayed by a
    first-order-hold TrajectorySource.  Returns the diagram."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from dualarm_drake.station.station import MakeDualArmStation

    station = MakeDualArmStation(scenario.station)
    builder = DiagramBuilder()
    plant_system = builder.AddSystem(station.diagram)
    if actuation is None:
        source = builder.AddSystem(ConstantVectorSource(_station_gravity(station)))
    else:
        t, tau = actuation
        source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, np.asarray(tau).T)))
    builder.Connect(source.get_output_port(), plant_system.GetInputPort("actuation"))
    return builder.Build()


def time_diagram(diagram, duration, warmup=0.0) -> float:
    """Wall time (s) of simulating `duration` s after Initialize and an untimed
    `warmup` s (the first ticks of a fresh loop cost more: first calls, log
    buffers growing)."""
    from pydrake.systems.analysis import Simulator

    simulator = Simulator(diagram)
    simulator.Initialize()
    if warmup > 0.0:
        simulator.AdvanceTo(warmup)
    t0 = time.perf_counter()
    simulator.AdvanceTo(warmup + duration)
    return time.perf_counter() - t0


def time_closed_loop(scenario):
    """(wall time of run_closed_loop's simulation, its total incl. metrics, build time, RunResult)."""
    from dualarm_drake.app.simulation import build_closed_loop, run_closed_loop

    t0 = time.perf_counter()
    loop = build_closed_loop(scenario)
    t1 = time.perf_counter()
    result = run_closed_loop(loop)
    t2 = time.perf_counter()
    return result.wall_time, t2 - t1, t1 - t0, result


def bench_closed_loop(duration, repeats, progress) -> dict:
    scenario = transport_scenario(duration)
    loop_walls, bare_walls, ratios, totals, builds = [], [], [], [], []
    result = None
    for r in range(repeats):
        order = ("bare", "loop") if r % 2 == 0 else ("loop", "bare")
        for which in order:
            if which == "bare":
                bare_walls.append(time_diagram(build_bare_plant(scenario), scenario.duration))
            else:
                wall, total, build, result = time_closed_loop(scenario)
                loop_walls.append(wall)
                totals.append(total)
                builds.append(build)
        ratios.append(loop_walls[-1] / bare_walls[-1])
        progress(f"  closed loop {loop_walls[-1]:.3f} s, bare plant {bare_walls[-1]:.3f} s, ratio {ratios[-1]:.2f}")
    # The same plant replaying the loop's own torques: is the plant dearer when it moves?
    replay = [time_diagram(build_bare_plant(scenario, (result.logs["t"], result.logs["tau"])), scenario.duration)
              for _ in range(max(1, repeats // 2))]
    ticks = round(scenario.duration / scenario.station.time_step)
    return {
        "duration_s": scenario.duration,
        "ticks": ticks,
        "log_period_s": scenario.log_period,
        "ratio": summary(ratios),
        "loop_wall_s": summary(loop_walls),
        "loop_total_s": summary(totals),
        "build_s": summary(builds),
        "bare_wall_s": summary(bare_walls),
        "bare_replay_wall_s": summary(replay),
        "real_time_factor": summary([scenario.duration / w for w in loop_walls]),
        "loop_us_per_tick": 1e6 * float(np.median(loop_walls)) / ticks,
        "bare_us_per_tick": 1e6 * float(np.median(bare_walls)) / ticks,
        "metrics": {k: v for k, v in result.metrics.items() if isinstance(v, (int, float))},
    }


def _build_partial_loop(scenario, stage):
    """The closed loop built up to `stage`: "controller" (q_d = q0, qdot_d = 0
    from C++ sources), "clik" (+ ClikIntegrator, the reference held at the
    initial task state by C++ sources).  No loggers."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from dualarm_drake.app.simulation import initial_task_state
    from dualarm_drake.math.cooperative import CooperativeReference
    from dualarm_drake.station.station import MakeDualArmStation, object_estimate_from_station
    from dualarm_drake.systems.clik import ClikIntegrator
    from dualarm_drake.systems.controller import KinetostaticFilterController
    from dualarm_drake.systems.reference_ports import REFERENCE_PORT, stack_reference

    station = MakeDualArmStation(scenario.station)
    builder = DiagramBuilder()
    st = builder.AddSystem(station.diagram)
    ctrl = builder.AddSystem(
        KinetostaticFilterController(station.control_model, scenario.controller, object_estimate_from_station(station))
    )
    builder.Connect(st.GetOutputPort("state"), ctrl.GetInputPort("state"))
    builder.Connect(st.GetOutputPort("h"), ctrl.GetInputPort("h"))
    builder.Connect(ctrl.GetOutputPort("actuation"), st.GetInputPort("actuation"))
    if stage == "controller":
        q_d = builder.AddSystem(ConstantVectorSource(station.q0))
        qdot_d = builder.AddSystem(ConstantVectorSource(np.zeros(14)))
        builder.Connect(q_d.get_output_port(), ctrl.GetInputPort("q_d"))
        builder.Connect(qdot_d.get_output_port(), ctrl.GetInputPort("qdot_d"))
    else:
        clik = builder.AddSystem(ClikIntegrator(station.control_model, scenario.clik, station.q0))
        stacked = stack_reference(CooperativeReference.from_state(initial_task_state(station)))
        source = builder.AddSystem(ConstantVectorSource(stacked))
        builder.Connect(source.get_output_port(), clik.GetInputPort(REFERENCE_PORT))
        builder.Connect(clik.GetOutputPort("q_d"), ctrl.GetInputPort("q_d"))
        builder.Connect(clik.GetOutputPort("qdot_d"), ctrl.GetInputPort("qdot_d"))
    return builder.Build()


SKELETON = "skeleton (same ports and events, no work)"
SKELETON_QUERIES = "skeleton + the Drake queries"
MERGED = "merged skeleton (one system for all three, no work)"
MERGED_QUERIES = "merged skeleton + the Drake queries"
FULL_NO_LOG = "+ reference (full loop, no logging)"
SHIPPED = "+ logging (shipped loop)"
SQUEEZE = "squeeze scenario (force loop: the wrist sensor every tick)"


BUILD_UP_WARMUP = 0.25  # s simulated before the timed part of each build-up run


def bench_build_up(duration, repeats, progress) -> dict:
    """Per-tick wall time of the loop built up one system at a time, in the
    running simulation (so each increment is that system's in-situ cost), and
    of the Python-LeafSystem skeletons of `bench_skeleton` (the floor of this
    structure); every stage's ratio to the bare plant of the same repetition.
    Steady state: `duration` s timed after BUILD_UP_WARMUP s untimed."""
    import gc

    from dualarm_drake.app.scenario import load_scenario
    from dualarm_drake.app.simulation import build_closed_loop
    from dualarm_drake.tools.bench_skeleton import build_merged_skeleton_loop, build_skeleton_loop

    total = BUILD_UP_WARMUP + duration
    scenario = transport_scenario(total)
    no_logging = transport_scenario(total, log_period=total)
    squeeze = load_scenario("squeeze")
    squeeze.duration = total
    stages = {
        "plant": lambda: build_bare_plant(scenario),
        SKELETON: lambda: build_skeleton_loop(scenario, queries=False),
        SKELETON_QUERIES: lambda: build_skeleton_loop(scenario, queries=True),
        MERGED: lambda: build_merged_skeleton_loop(scenario, queries=False),
        MERGED_QUERIES: lambda: build_merged_skeleton_loop(scenario, queries=True),
        "+ controller": lambda: _build_partial_loop(scenario, "controller"),
        "+ clik": lambda: _build_partial_loop(scenario, "clik"),
        FULL_NO_LOG: lambda: build_closed_loop(no_logging).diagram,
        SHIPPED: lambda: build_closed_loop(scenario).diagram,
        SQUEEZE: lambda: build_closed_loop(squeeze).diagram,
    }
    ticks = round(duration / scenario.station.time_step)
    walls = {name: [] for name in stages}
    for r in range(repeats):
        names = list(stages) if r % 2 == 0 else list(reversed(stages))
        for name in names:
            walls[name].append(time_diagram(stages[name](), duration, warmup=BUILD_UP_WARMUP))
            gc.collect()  # the previous diagram's memory, outside the timed part
    per_tick = {name: 1e6 * float(np.median(w)) / ticks for name, w in walls.items()}
    ratios = {name: summary([a / b for a, b in zip(w, walls["plant"])]) for name, w in walls.items()}
    chain = ["plant", "+ controller", "+ clik", FULL_NO_LOG, SHIPPED]
    increments = {chain[i]: per_tick[chain[i]] - per_tick[chain[i - 1]] for i in range(1, len(chain))}
    progress("  " + ", ".join(f"{n} {per_tick[n]:.0f} us ({ratios[n]['median']:.2f})" for n in stages))
    return {"duration_s": duration, "warmup_s": BUILD_UP_WARMUP, "us_per_tick": per_tick, "increment_us": increments,
            "ratio_to_plant": ratios,
            "spread_us_per_tick": {n: [1e6 * min(w) / ticks, 1e6 * max(w) / ticks] for n, w in walls.items()}}


def bench_systems_isolated(pause_at, n, repeats, progress) -> dict:
    """Per-call cost of each LeafSystem's work, on a context copied from the
    running loop at t = pause_at and invalidated before every call (hot loop).
    "tick": what the 1 kHz step needs of it; "log": what a log sample adds."""
    from pydrake.systems.analysis import Simulator

    from dualarm_drake.app.simulation import build_closed_loop
    from dualarm_drake.systems.reference_ports import REFERENCE_PORT

    scenario = transport_scenario(max(pause_at, 0.01))
    loop = build_closed_loop(scenario)
    simulator = Simulator(loop.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(pause_at)
    root = simulator.get_context()
    systems = dict(loop.systems)
    systems["grasp_wrench_sensor"] = loop.systems["station"].GetSubsystemByName("grasp_wrench_sensor")

    def outputs(*names):
        resolved = {}  # system id -> its ports, looked up once (outside the timed calls)

        def work(s, c):
            ports = resolved.get(id(s))
            if ports is None:
                ports = resolved[id(s)] = [s.GetOutputPort(name) for name in names]
            for port in ports:
                port.Eval(c)

        return work

    def outputs_and_update(*names):
        out = outputs(*names)
        return lambda s, c: (out(s, c), s.EvalUniquePeriodicDiscreteUpdate(c))

    none = None
    work = {
        # system: (tick work, log-sample work)
        "reference": (outputs(REFERENCE_PORT), none),
        "clik": (outputs_and_update("qdot_d", "q_d"), outputs("e", "sigma_min")),
        "controller": (outputs_and_update("actuation"), outputs("tau_commanded")),
        "estimator": (none, outputs("h_ext", "h_int")),
        "lyapunov": (none, outputs("V", "dissipation")),
        "grasp_wrench_sensor": (none, outputs("h")),
    }
    ratio = scenario.station.time_step / scenario.log_period  # log samples per tick
    results = {}
    for name, (tick, log) in work.items():
        row = _time_system(systems[name], systems[name].GetMyContextFromRoot(root), tick, log, n, repeats)
        row["per_tick_us"] = (row["tick_us"]["median"] if "tick_us" in row else 0.0) + ratio * (
            row["log_sample_us"]["median"] if "log_sample_us" in row else 0.0)
        results[name] = row
    progress("  " + ", ".join(f"{k} {v['per_tick_us']:.0f} us" for k, v in results.items()))
    return {"paused_at_s": pause_at, "log_samples_per_tick": ratio, "systems": results}


def _time_system(system, source, tick, log, n, repeats) -> dict:
    """Times tick(system, context) and log(system, context) on a copy of
    `source` (the system's context in the running loop), invalidated before
    each call by re-setting its state and re-fixing its inputs."""
    context = system.CreateDefaultContext()
    context.SetTimeStateAndParametersFrom(source)
    system.FixInputPortsFrom(system, source, context)
    clone = context.Clone()
    fixed = [(system.get_input_port(i), system.get_input_port(i).Eval(clone))
             for i in range(system.num_input_ports())]

    def invalidate():
        context.SetTimeStateAndParametersFrom(clone)
        for port, value in fixed:
            port.FixValue(context, value)

    row = {}
    if tick is not None:
        row["tick_us"] = summary(_per_call_us(lambda: tick(system, context), n, repeats, invalidate))
    if log is not None:
        # a log sample comes after the tick's work in the same context (shared caches)
        setup = invalidate if tick is None else (lambda: (invalidate(), tick(system, context)))
        row["log_sample_us"] = summary(_per_call_us(lambda: log(system, context), n, repeats, setup))
    return row


# ----------------------------------------------------------------------------
# 2. CLIK step vs peers


class _TaskKinematics:
    """Grasp poses, Drake Jacobians and the CLIK right-hand side v_d + K e of
    (3.20), (3.24)-(3.28) at one q, written here independently of
    dualarm_drake.systems.clik (numpy, for the peers that need V)."""

    def __init__(self, model, gains):
        from pydrake.multibody.tree import JacobianWrtVariable

        self.model = model
        self.plant = model.plant
        self.context = self.plant.CreateDefaultContext()
        self.W = self.plant.world_frame()
        self.kV = JacobianWrtVariable.kV
        self.zero = np.zeros(3)
        self.K = np.asarray(gains, dtype=float)
        # J = M [J_W1; J_W2] (Drake rows [w; v]) -> [J_a; J_r] rows [v; w]  (3.17), (3.19)
        M = np.zeros((12, 12))
        for row, r in enumerate((3, 4, 5, 0, 1, 2)):
            M[row, r] = M[row, 6 + r] = 0.5
            M[6 + row, r], M[6 + row, 6 + r] = -1.0, 1.0
        self.M = M

    def jacobians(self, q):
        plant, c, W = self.plant, self.context, self.W
        plant.SetPositions(c, q)
        return (plant.CalcJacobianSpatialVelocity(c, self.kV, self.model.G1, self.zero, W, W),
                plant.CalcJacobianSpatialVelocity(c, self.kV, self.model.G2, self.zero, W, W))

    def task_jacobian(self, q):
        J1, J2 = self.jacobians(q)
        return self.M @ np.concatenate((J1, J2))

    def rhs(self, ref):
        """v_d + K e at the configuration last given to `jacobians`; ref: dict of REFERENCE_PORTS vectors."""
        c = self.context
        X1 = self.model.G1.CalcPoseInWorld(c).GetAsMatrix34()
        X2 = self.model.G2.CalcPoseInWorld(c).GetAsMatrix34()
        R1, p1, R2, p2 = X1[:, :3], X1[:, 3], X2[:, :3], X2[:, 3]
        R_r1 = R1.T @ R2
        v = 0.5 * np.array([R_r1[2, 1] - R_r1[1, 2], R_r1[0, 2] - R_r1[2, 0], R_r1[1, 0] - R_r1[0, 1]])
        s = math.sqrt(v @ v)
        theta = math.atan2(s, 0.5 * (np.trace(R_r1) - 1.0))
        k = v / s if s > 1e-15 else np.array([1.0, 0.0, 0.0])
        Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R_a = R1 @ (np.eye(3) + math.sin(theta / 2) * Kx + (1 - math.cos(theta / 2)) * Kx @ Kx)  # (3.2)
        p_a, p_r = 0.5 * (p1 + p2), p2 - p1

        def e_O(R_d, R):
            M = R_d @ R.T
            return 0.5 * np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])

        R_ad, R_rd1 = ref["R_ad"].reshape(3, 3), ref["R_rd1"].reshape(3, 3)
        Rp = R_a @ ref["p_rd_a"]
        e = np.concatenate([ref["p_ad"] - p_a, e_O(R_ad, R_a), Rp - p_r, R1 @ e_O(R_rd1, R_r1)])
        w = ref["v_ad"][3:]  # omega_a = omega_ad
        w_x_Rp = np.array([w[1] * Rp[2] - w[2] * Rp[1], w[2] * Rp[0] - w[0] * Rp[2], w[0] * Rp[1] - w[1] * Rp[0]])
        v_d = np.concatenate([ref["v_ad"], R_a @ ref["pdot_rd_a"] + w_x_Rp, R1 @ ref["omega_rd1"]])
        return v_d + self.K * e


def _pinocchio_model(model):
    """A Pinocchio model of the control model's two arms (built from the Drake
    plant: each revolute joint's frame is Drake's Jc frame) and the ids of the
    grasp frames."""
    pin = _pinocchio()
    plant = model.plant
    context = plant.CreateDefaultContext()
    pm = pin.Model()
    frame_ids = []
    for instance, G in zip(model.arms.instances, (model.G1, model.G2)):
        parent_id, parent_frame = 0, plant.world_frame()
        for joint_index in plant.GetJointIndices(instance):
            joint = plant.get_joint(joint_index)
            if joint.num_velocities() != 1:
                continue
            X_PJp = plant.CalcRelativeTransform(context, parent_frame, joint.frame_on_parent())  # fixed (same body)
            axis = np.asarray(joint.revolute_axis(), dtype=float)
            parent_id = pm.addJoint(parent_id, pin.JointModelRevoluteUnaligned(axis),
                                    pin.SE3(X_PJp.rotation().matrix(), X_PJp.translation()), joint.name())
            parent_frame = joint.frame_on_child()
        X_JcG = plant.CalcRelativeTransform(context, parent_frame, G)
        frame_ids.append(pm.addFrame(pin.Frame(f"{G.name()}_{len(frame_ids) + 1}", parent_id,
                                               pin.SE3(X_JcG.rotation().matrix(), X_JcG.translation()),
                                               pin.FrameType.OP_FRAME)))
    return pm, pm.createData(), frame_ids


def clik_configurations(count, duration, progress):
    """(q_d, reference vectors) pairs sampled along a transport run."""
    from dualarm_drake.systems.reference_ports import REFERENCE_PORTS

    scenario = transport_scenario(duration)
    _, _, _, result = time_closed_loop(scenario)
    logs = result.logs
    t_end = min(duration, 3.0)
    idx = np.unique(np.searchsorted(logs["t"], np.linspace(0.1 * t_end, t_end, count)).clip(0, len(logs["t"]) - 1))
    configs = [(logs["q_d"][k].copy(), {name: logs[name][k].copy() for name, _ in REFERENCE_PORTS}) for k in idx]
    progress(f"  {len(configs)} configurations from t = {logs['t'][idx[0]]:.2f} to {logs['t'][idx[-1]]:.2f} s")
    return scenario, logs["q_d"][0].copy(), configs


def bench_clik_peers(n, repeats, config_duration, progress) -> dict:
    from pydrake.multibody.inverse_kinematics import (
        DifferentialInverseKinematicsParameters,
        DoDifferentialInverseKinematics,
    )

    from dualarm_drake.station.control_model import ControlModel
    from dualarm_drake.systems.clik import ClikIntegrator
    from dualarm_drake.systems.reference_ports import REFERENCE_PORT, stack_reference

    scenario, q0, configs = clik_configurations(8, config_duration, progress)
    model = ControlModel(scenario.station.scene_file)
    cfg = scenario.clik
    # Our ClikIntegrator as the loop builds it (q_d0 = q0): one context per configuration, reference inputs fixed.
    clik = ClikIntegrator(model, cfg, q0)
    contexts = []
    for q, ref in configs:
        context = clik.CreateDefaultContext()
        clik.GetInputPort(REFERENCE_PORT).FixValue(context, stack_reference(ref))
        context.SetDiscreteState(0, q)
        contexts.append(context)
    q_posture = clik.q_posture  # the posture of the "posture" null space (q_d0 unless configured)
    ours = [clik.EvalStep(c).qdot.copy() for c in contexts]
    kin = _TaskKinematics(model, cfg.gains())
    J, V = [], []
    for q, ref in configs:
        J.append(kin.task_jacobian(q))
        V.append(kin.rhs(ref))
    K = len(configs)
    counter = [0]

    def cycle():
        counter[0] = (counter[0] + 1) % K
        return counter[0]

    # Ours: the update event (what the simulator runs each tick) and the step alone, each after
    # a change of q_d (untimed) so that the caches recompute.
    def ours_setup():
        k = cycle()
        contexts[k].SetDiscreteState(0, configs[k][0])

    def ours_update():
        clik.EvalUniquePeriodicDiscreteUpdate(contexts[counter[0]])

    def ours_step():
        clik.EvalStep(contexts[counter[0]])

    # Floor: two Jacobians from the plant + one damped 12x14 solve (lambda as ours), V given.
    lambda2 = [clik.EvalTaskJacobian(c)[2] for c in contexts]
    eye12 = np.eye(12)

    def floor_solve(Jk, Vk, l2):
        return Jk.T @ np.linalg.solve(Jk @ Jk.T + l2 * eye12, Vk)

    def floor():
        k = cycle()
        floor_solve(kin.task_jacobian(configs[k][0]), V[k], lambda2[k])

    # DoDifferentialInverseKinematics(q, v, V, J, parameters): the same task, posture and gain in its null space.
    params = DifferentialInverseKinematicsParameters(14, 14)
    params.set_time_step(cfg.period)
    params.set_nominal_joint_position(q_posture)
    params.set_joint_centering_gain(cfg.k_null * np.eye(14) if cfg.null_space_criterion == "posture" else np.zeros((14, 14)))
    params.set_joint_position_limits((model.q_lower, model.q_upper))
    params.set_joint_velocity_limits((-model.v_upper, model.v_upper))
    v0 = np.zeros(14)

    def dodiffik_full():
        k = cycle()
        q, ref = configs[k]
        Jk = kin.task_jacobian(q)
        DoDifferentialInverseKinematics(q, v0, kin.rhs(ref), Jk, params)

    def dodiffik_qp():
        k = cycle()
        DoDifferentialInverseKinematics(configs[k][0], v0, V[k], J[k], params)

    peers = {
        "ClikIntegrator update (ours)": (ours_update, ours_setup),
        "ClikIntegrator step, EvalStep (ours)": (ours_step, ours_setup),
        "floor: 2 Jacobians + damped 12x14 solve": (floor, None),
        "DoDifferentialInverseKinematics (J, V from the plant)": (dodiffik_full, None),
        "DoDifferentialInverseKinematics, QP only (J, V given)": (dodiffik_qp, None),
    }
    qdot0 = [_qdot0(cfg, q_posture, q) for q, _ in configs]
    agreement = {
        # the floor with our null-space term added: qdot_0 + J#(V - J qdot_0)
        "floor: 2 Jacobians + damped 12x14 solve": [
            floor_solve(J[k], V[k] - J[k] @ qdot0[k], lambda2[k]) + qdot0[k] for k in range(K)],
        "DoDifferentialInverseKinematics (J, V from the plant)": [
            DoDifferentialInverseKinematics(configs[k][0], v0, V[k], J[k], params).joint_velocities for k in range(K)],
    }
    notes = {}
    diks = _diff_ik_system(model, scenario, q_posture)
    if isinstance(diks, str):
        notes["DifferentialInverseKinematicsSystem"] = diks
    else:
        system, context, make_bus = diks
        position, command = system.get_input_port_position(), system.get_output_port_commanded_velocity()
        bus_port = system.get_input_port_desired_cartesian_velocities()

        def diks_full():
            k = cycle()
            q, ref = configs[k]
            kin.jacobians(q)
            position.FixValue(context, q)
            bus_port.FixValue(context, make_bus(kin.rhs(ref)))
            command.Eval(context)

        peers["DifferentialInverseKinematicsSystem, 2 goal frames"] = (diks_full, None)
        with _quiet_stdout():
            agreement["DifferentialInverseKinematicsSystem, 2 goal frames"] = []
            for q, ref in configs:
                kin.jacobians(q)
                position.FixValue(context, q)
                bus_port.FixValue(context, make_bus(kin.rhs(ref)))
                agreement["DifferentialInverseKinematicsSystem, 2 goal frames"].append(command.Eval(context).copy())
    pin = _pinocchio()
    jacobian_check = None
    if pin is None:
        notes["Pinocchio"] = "not installed (pip install 'dualarm-drake[bench]' or pip install pin): skipped"
        progress("  Pinocchio is not installed: skipped (pip install pin)")
    else:
        pm, pdata, frame_ids = _pinocchio_model(model)
        WORLD = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        M_pin = np.zeros((12, 12))  # pinocchio's [v; w] rows: J = M_pin [J_p1; J_p2]
        for row in range(6):
            M_pin[row, row] = M_pin[row, 6 + row] = 0.5
            M_pin[6 + row, row], M_pin[6 + row, 6 + row] = -1.0, 1.0

        def pin_jacobians(q):
            pin.computeJointJacobians(pm, pdata, q)
            pin.updateFramePlacements(pm, pdata)
            return (pin.getFrameJacobian(pm, pdata, frame_ids[0], WORLD),
                    pin.getFrameJacobian(pm, pdata, frame_ids[1], WORLD))

        def pin_floor():
            k = cycle()
            J1, J2 = pin_jacobians(configs[k][0])
            floor_solve(M_pin @ np.concatenate((J1, J2)), V[k], lambda2[k])

        def drake_jacobians():
            kin.jacobians(configs[cycle()][0])

        def pinocchio_jacobians():
            pin_jacobians(configs[cycle()][0])

        peers["Jacobians only: Drake (SetPositions + 2 CalcJacobianSpatialVelocity)"] = (drake_jacobians, None)
        peers["Jacobians only: Pinocchio (computeJointJacobians + 2 getFrameJacobian)"] = (pinocchio_jacobians, None)
        peers["floor with Pinocchio's Jacobians"] = (pin_floor, None)
        jacobian_check = max(
            float(np.abs(M_pin @ np.concatenate(pin_jacobians(q)) - kin.task_jacobian(q)).max()) for q, _ in configs)
        notes["Pinocchio"] = f"max |J_pinocchio - J_drake| over the configurations: {jacobian_check:.2e}"
    samples = {name: [] for name in peers}
    with _quiet_stdout():
        for r in range(repeats):
            names = list(peers) if r % 2 == 0 else list(reversed(peers))
            for name in names:
                fn, setup = peers[name]
                samples[name] += _per_call_us(fn, n, 1, setup)
    ref_update = "ClikIntegrator update (ours)"
    ref_dodiffik = "DoDifferentialInverseKinematics (J, V from the plant)"
    ref_floor = "floor: 2 Jacobians + damped 12x14 solve"
    ratios_dodiffik = [a / b for a, b in zip(samples[ref_update], samples[ref_dodiffik])]
    ratios_floor = [a / b for a, b in zip(samples[ref_update], samples[ref_floor])]
    scale = max(float(np.abs(o).max()) for o in ours)
    agree = {name: max(float(np.abs(a - o).max()) for a, o in zip(values, ours)) / scale
             for name, values in agreement.items()}
    progress("  " + ", ".join(f"{k.split(' (')[0]} {np.median(v):.1f} us" for k, v in samples.items()))
    return {
        "configurations": len(configs),
        "calls_per_repeat": n,
        "per_call_us": {name: summary(v) for name, v in samples.items()},
        "ratio_dodiffik": summary(ratios_dodiffik),
        "ratio_floor": summary(ratios_floor),
        "agreement_rel": agree,
        "notes": notes,
    }


def _qdot0(cfg, q_posture, q):
    if cfg.null_space_criterion == "posture":
        return cfg.k_null * (q_posture - q)
    return np.zeros(14)  # the floor carries only the posture / no null-space term


def _diff_ik_system(model, scenario, q_posture):
    """Drake's DifferentialInverseKinematicsSystem on the two arms with both
    grasp frames as goals.  The cooperative task [v_a; v_r] = T [v_1; v_2] (T
    constant, invertible) is given as the two hands' twists
    v_1 = v_a - v_r/2, v_2 = v_a + v_r/2: the same constraint J qdot = V, but
    its least-squares cost weighs hand twists, not [v_a; v_r] (the same
    solution while the task is feasible, different when it is not).  Returns
    (system, context, make_bus) or a string saying why it is unavailable."""
    try:
        from pydrake.common.value import Value
        from pydrake.multibody.inverse_kinematics import DifferentialInverseKinematicsSystem as DIKS
        from pydrake.multibody.math import SpatialVelocity
        from pydrake.planning import CollisionCheckerParams, DofMask, RobotDiagramBuilder, SceneGraphCollisionChecker
        from pydrake.systems.framework import BusValue

        from dualarm_drake.station.scene import add_arms

        builder = RobotDiagramBuilder(time_step=0.0)
        arms = add_arms(builder.plant(), scenario.station.scene_file)
        builder.plant().Finalize()
        robot = builder.Build()
        checker = SceneGraphCollisionChecker(CollisionCheckerParams(
            model=robot, robot_model_instances=list(arms.instances), edge_step_size=0.05))
        recipe = DIKS.Recipe()
        recipe.AddIngredient(DIKS.LeastSquaresCost(DIKS.LeastSquaresCost.Config(cartesian_qp_weight=100.0)))
        gain = scenario.clik.k_null if scenario.clik.null_space_criterion == "posture" else 0.0
        recipe.AddIngredient(DIKS.JointCenteringCost(DIKS.JointCenteringCost.Config(posture_gain=gain)))
        big = np.full(3, 1e3)
        system = DIKS(recipe=recipe, task_frame="world", collision_checker=checker, active_dof=DofMask(14, True),
                      time_step=scenario.clik.period, K_VX=1.0, Vd_TG_limit=SpatialVelocity(big, big))
        context = system.CreateDefaultContext()
        system.get_input_port_nominal_posture().FixValue(context, q_posture)
        names = [f"{model.plant.GetModelInstanceName(i)}::{G.name()}" for i, G in zip(arms.instances,
                                                                                   (model.G1, model.G2))]

        def make_bus(V):
            v1, v2 = V[:6] - 0.5 * V[6:], V[:6] + 0.5 * V[6:]  # [v_1; v_2] = T^-1 [v_a; v_r], linear first
            bus = BusValue()
            bus.Set(names[0], Value(SpatialVelocity(v1[3:], v1[:3])))
            bus.Set(names[1], Value(SpatialVelocity(v2[3:], v2[:3])))
            return bus

        return system, context, make_bus
    except Exception as e:  # not in this Drake, or cannot be set up for this plant
        return f"unavailable: {type(e).__name__}: {e}"


# ----------------------------------------------------------------------------
# 3. scaling


def bench_horizon(durations, repeats, progress) -> dict:
    walls = {d: [] for d in durations}
    for r in range(repeats):
        for d in (durations if r % 2 == 0 else list(reversed(durations))):
            walls[d].append(time_closed_loop(transport_scenario(d))[0])
    T = np.array(durations, dtype=float)
    w = np.array([np.median(walls[d]) for d in durations])
    slope, intercept = np.polyfit(T, w, 1)
    fit = slope * T + intercept
    progress("  " + ", ".join(f"{d} s: {np.median(walls[d]):.2f} s" for d in durations))
    return {
        "durations_s": list(map(float, durations)),
        "wall_s": {str(d): summary(walls[d]) for d in durations},
        "wall_per_sim_s": {str(d): float(np.median(walls[d]) / d) for d in durations},
        "fit_slope_s_per_s": float(slope),
        "fit_intercept_s": float(intercept),
        "fit_max_rel_residual": float(np.max(np.abs(fit - w) / w)),
    }


def rss_child(duration, log_period) -> dict:
    """Runs the transport scenario for `duration` and reports memory (in this
    process: call it in a subprocess for a clean figure)."""
    from dualarm_drake.app.simulation import build_closed_loop, run_closed_loop

    def rss_now_kb():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)

    def peak_rss_kb():
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    scenario = transport_scenario(duration, log_period=log_period)
    loop = build_closed_loop(scenario)
    before_peak = peak_rss_kb()  # building the diagram peaks well above what it keeps
    try:  # reset the high-water mark, so that the peak below is the run's own
        Path("/proc/self/clear_refs").write_text("5")
        reset = True
    except OSError:
        reset = False
    before_now = rss_now_kb()
    t0 = time.perf_counter()
    result = run_closed_loop(loop)
    wall = time.perf_counter() - t0
    return {
        "duration_s": duration,
        "log_period_s": log_period,
        "samples": int(len(result.logs["t"])),
        "rss_before_run_kb": before_now,
        "peak_rss_build_kb": before_peak,
        "peak_rss_run_kb": peak_rss_kb() if reset else None,
        "peak_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
        "rss_after_run_kb": rss_now_kb(),
        "wall_s": wall,
    }


def bench_memory(runs, progress) -> dict:
    out = []
    for duration, log_period in runs:
        cmd = [sys.executable, "-m", "dualarm_drake.tools.bench", "--rss-child", str(duration), str(log_period)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
        if proc.returncode != 0:
            out.append({"duration_s": duration, "log_period_s": log_period,
                        "error": proc.stderr.strip().splitlines()[-1:] or ["failed"]})
            continue
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        out.append(row)
        peak = row.get("peak_rss_run_kb") or row["peak_rss_kb"]
        progress(f"  {duration} s, log every {log_period} s: peak RSS during the run {peak / 1024:.0f} MiB "
                 f"(before the run {row['rss_before_run_kb'] / 1024:.0f} MiB)")
    return {"runs": out}


def bench_time_step(steps, duration, progress) -> dict:
    rows = []
    for dt in steps:
        scenario = transport_scenario(duration, time_step=dt)
        row = {"time_step_s": dt}
        try:
            wall, _, _, result = time_closed_loop(scenario)
            m = result.metrics
            row.update(wall_s=wall, real_time_factor=duration / wall, **{k: m[k] for k in (
                "closed_chain_gap_max_m", "absolute_position_error_max_m", "absolute_orientation_error_max_rad",
                "relative_position_error_max_m", "relative_orientation_error_max_rad", "internal_force_max_N")})
        except Exception as e:  # a step too coarse for the gains: say so
            row["failure"] = f"{type(e).__name__}: {str(e).splitlines()[0]}"
        rows.append(row)
        summary_text = row.get("failure") or f"{row['wall_s']:.2f} s wall, gap {row['closed_chain_gap_max_m']:.1e} m"
        progress(f"  dt = {dt * 1e3:g} ms: {summary_text}")
    return {"duration_s": duration, "rows": rows}


# ----------------------------------------------------------------------------
# driver and report


def run_benchmarks(quick=False, progress=print) -> dict:
    if quick:
        p = dict(loop_duration=0.1, loop_repeats=2, build_duration=0.05, build_repeats=1, iso_n=20, iso_repeats=2,
                 pause_at=0.05, clik_n=10, clik_repeats=2, config_duration=0.3, horizons=[0.05, 0.1],
                 horizon_repeats=1, memory=[(0.1, 0.005)], steps=[0.001, 0.005], step_duration=0.05)
    else:
        p = dict(loop_duration=None, loop_repeats=7, build_duration=1.5, build_repeats=7, iso_n=500, iso_repeats=7,
                 pause_at=1.5, clik_n=400, clik_repeats=9, config_duration=3.0, horizons=[0.5, 1.0, 2.0, 4.0],
                 horizon_repeats=5, memory=[(6.0, 0.005), (60.0, 0.005), (6.0, 0.1), (60.0, 0.1)],
                 steps=[0.001, 0.002, 0.005], step_duration=None)
    results = {"quick": quick, "environment": environment(), "parameters": {k: v for k, v in p.items()}}
    t0 = time.perf_counter()
    progress("closed loop vs bare plant ...")
    results["closed_loop"] = bench_closed_loop(p["loop_duration"], p["loop_repeats"], progress)
    progress("per-tick cost in the running loop (built up one system at a time) ...")
    results["build_up"] = bench_build_up(p["build_duration"], p["build_repeats"], progress)
    progress("per-call cost of each LeafSystem in isolation ...")
    results["isolated"] = bench_systems_isolated(p["pause_at"], p["iso_n"], p["iso_repeats"], progress)
    progress("CLIK step vs peers ...")
    results["clik"] = bench_clik_peers(p["clik_n"], p["clik_repeats"], p["config_duration"], progress)
    progress("cost against the simulated horizon ...")
    results["horizon"] = bench_horizon(p["horizons"], p["horizon_repeats"], progress)
    progress("memory of long runs (subprocesses) ...")
    results["memory"] = bench_memory(p["memory"], progress)
    progress("time step ...")
    duration = p["step_duration"] or transport_scenario().duration
    results["time_step"] = bench_time_step(p["steps"], duration, progress)
    results["environment"]["load_average_end"] = list(os.getloadavg())
    results["elapsed_s"] = time.perf_counter() - t0
    return results


def _f(x, digits=2):
    return f"{x:.{digits}f}"


def _spread(s, digits=2, scale=1.0):
    return f"{s['median'] * scale:.{digits}f} ({s['min'] * scale:.{digits}f} .. {s['max'] * scale:.{digits}f})"


def headline_values(results) -> dict:
    return {HEADLINE_LOOP: results["closed_loop"]["ratio"]["median"],
            HEADLINE_CLIK: results["clik"]["ratio_dodiffik"]["median"]}


def render_markdown(results, before=None) -> str:
    env = results["environment"]
    cl, cp = results["closed_loop"], results["clik"]
    heads = headline_values(results)
    L = []
    L.append("# Benchmarks")
    L.append("")
    L.append("Generated by `dualarm bench` (`python benchmarks/run.py`, `dualarm_drake.tools.bench.bench_main`); "
             "do not edit by hand." + (" **Quick mode: smoke-run numbers, not for reading.**" if results["quick"]
                                       else ""))
    L.append("")
    L.append("Headline figures (medians of interleaved repetitions, ratios within one process):")
    L.append("")
    L.append(f"{HEADLINE_LOOP}: {heads[HEADLINE_LOOP]:.2f}")
    L.append("")
    L.append(f"{HEADLINE_CLIK}: {heads[HEADLINE_CLIK]:.2f}")
    L.append("")
    L.append(f"Targets: {HEADLINE_LOOP} <= {TARGET_LOOP}; {HEADLINE_CLIK} <= {TARGET_CLIK}; CLIK update within "
             f"{TARGET_FLOOR} x the floor (now {cp['ratio_floor']['median']:.2f} x).")
    L.append("")
    bu = results["build_up"]
    python_us = cl["loop_us_per_tick"] - cl["bare_us_per_tick"]
    rp = bu.get("ratio_to_plant", {})
    L.append(f"Where the time goes: over the whole run the loop spends {python_us:.0f} us per 1 ms tick beyond the "
             f"plant's {cl['bare_us_per_tick']:.0f} us; in steady state, built up one system at a time in the running "
             "loop, that is "
             + ", ".join(f"{name.lstrip('+ ')} {inc:.0f} us" for name, inc in bu["increment_us"].items())
             + f". The ratio target leaves {(TARGET_LOOP - 1) * cl['bare_us_per_tick']:.0f} us per tick for all "
             "of it.")
    if SKELETON in rp and SKELETON_QUERIES in rp:
        L.append("")
        L.append(f"The floor of this structure: the same loop with the reference, CLIK and controller replaced by "
                 f"Python LeafSystems with the same ports, per-tick events and cache entries that compute nothing "
                 f"(`dualarm_drake/bench_skeleton.py`) runs at {rp[SKELETON]['median']:.2f} x the bare plant, and "
                 f"at {rp[SKELETON_QUERIES]['median']:.2f} x when they also make the Drake queries the real systems "
                 f"make per tick (Jacobians, poses, g, M, C v), against {rp[FULL_NO_LOG]['median']:.2f} x for the "
                 f"real loop without logging and {rp[SHIPPED]['median']:.2f} x with it (same repetitions). So the "
                 f"{TARGET_LOOP} target is out of reach while these systems are Python LeafSystems called every "
                 "tick: the callbacks and port evaluations alone (pybind11, cold caches after each plant step) use "
                 "about the whole budget, before any control law is computed.")
        if MERGED in rp and MERGED_QUERIES in rp:
            L.append(f"Merging the three into one Python LeafSystem (which the design does not do; the fewest "
                     f"callbacks a Python controller at 1 kHz can have) would leave {rp[MERGED]['median']:.2f} x "
                     f"without work and {rp[MERGED_QUERIES]['median']:.2f} x with the same Drake queries: the "
                     "control model's Jacobians, poses, g, M and C v, asked of Drake through its Python bindings "
                     "every tick, alone exceed the target's margin.")
    if SQUEEZE in rp:
        L.append("")
        L.append(f"With F/T feedback every tick (the squeeze scenario's force loop (3.61)), the loop runs at "
                 f"{rp[SQUEEZE]['median']:.2f} x the bare plant: the wrist sensor (GraspWrenchSensor) then runs "
                 "every tick, and most of its cost is converting the plant's list-valued ports (every body's pose, "
                 "velocity and acceleration, every joint's reaction) to Python objects.")
    L.append("")
    if before is not None:
        b_heads = headline_values(before)
        L.append("## Before / after the speed work")
        L.append("")
        L.append(f"Before: commit {before['environment'].get('git')} ({before['environment']['date']}); "
                 f"after: {env.get('git')} ({env['date']}).  Each column is its own run (ratios are within a run).")
        L.append("")
        L.append("| figure | before | after |")
        L.append("| --- | ---: | ---: |")
        L.append(f"| {HEADLINE_LOOP} | {b_heads[HEADLINE_LOOP]:.2f} | {heads[HEADLINE_LOOP]:.2f} |")
        L.append(f"| {HEADLINE_CLIK} | {b_heads[HEADLINE_CLIK]:.2f} | {heads[HEADLINE_CLIK]:.2f} |")
        L.append(f"| CLIK update / floor | {before['clik']['ratio_floor']['median']:.2f} | "
                 f"{cp['ratio_floor']['median']:.2f} |")
        L.append(f"| real-time factor (transport) | {before['closed_loop']['real_time_factor']['median']:.2f} | "
                 f"{cl['real_time_factor']['median']:.2f} |")
        L.append(f"| closed loop, us per 1 ms tick | {before['closed_loop']['loop_us_per_tick']:.0f} | "
                 f"{cl['loop_us_per_tick']:.0f} |")
        L.append(f"| bare plant, us per tick | {before['closed_loop']['bare_us_per_tick']:.0f} | "
                 f"{cl['bare_us_per_tick']:.0f} |")
        bu, bb = results["build_up"]["increment_us"], before["build_up"]["increment_us"]
        for name in bu:
            L.append(f"| in-loop cost of {name.lstrip('+ ')}, us per tick | {bb.get(name, float('nan')):.0f} | "
                     f"{bu[name]:.0f} |")
        bi, ai = before["isolated"]["systems"], results["isolated"]["systems"]
        for name in ai:
            L.append(f"| isolated {name}, us per tick | {bi[name]['per_tick_us']:.1f} | "
                     f"{ai[name]['per_tick_us']:.1f} |")
        bpc, apc = before["clik"]["per_call_us"], cp["per_call_us"]
        for name in apc:
            if name in bpc:
                L.append(f"| {name}, us per call | {bpc[name]['median']:.1f} | {apc[name]['median']:.1f} |")
        L.append("")
    L.append("## Machine")
    L.append("")
    L.append(f"- {env.get('cpu', '?')}, {env['cpus']} CPUs, {env['platform']}; load average at start "
             f"{', '.join(f'{x:.2f}' for x in env['load_average'])}, at end "
             f"{', '.join(f'{x:.2f}' for x in env.get('load_average_end', []))} (shared machine)")
    L.append(f"- Python {env['python']}, Drake {env['drake']}, numpy {env['numpy']}, Pinocchio "
             f"{env['pinocchio'] or 'not installed'}; dualarm_drake {env.get('git')}; run {env['date']}, "
             f"{results['elapsed_s']:.0f} s")
    L.append("")
    L.append("## 1. Closed loop vs bare plant")
    L.append("")
    L.append(f"Transport scenario, {cl['duration_s']} s simulated ({cl['ticks']} ticks of 1 ms), logging every "
             f"{cl['log_period_s']} s, replay off; {cl['ratio']['n']} interleaved repetitions, median (min .. max).")
    L.append("")
    L.append("| quantity | value |")
    L.append("| --- | ---: |")
    L.append(f"| closed loop / bare plant | {_spread(cl['ratio'])} |")
    L.append(f"| closed loop wall (run_closed_loop's simulation), s | {_spread(cl['loop_wall_s'], 3)} |")
    L.append(f"| run_closed_loop incl. logs and metrics, s | {_spread(cl['loop_total_s'], 3)} |")
    L.append(f"| build_closed_loop, s | {_spread(cl['build_s'], 3)} |")
    L.append(f"| bare plant (gravity torques at q0), s | {_spread(cl['bare_wall_s'], 3)} |")
    L.append(f"| bare plant replaying the loop's torques, s | {_spread(cl['bare_replay_wall_s'], 3)} |")
    L.append(f"| real-time factor (simulated / wall) | {_spread(cl['real_time_factor'])} |")
    L.append(f"| closed loop, us per tick | {cl['loop_us_per_tick']:.0f} |")
    L.append(f"| bare plant, us per tick | {cl['bare_us_per_tick']:.0f} |")
    L.append("")
    bu = results["build_up"]
    L.append(f"Per-tick cost in the running loop, steady state ({bu['duration_s']} s timed after "
             f"{bu.get('warmup_s', 0.0)} s untimed, median of interleaved repetitions). The chain plant, + controller "
             "(q_d, qdot_d from C++ sources), + clik (reference from a C++ source), + reference, + logging builds the "
             "loop up one system at a time: the increment is the in-situ cost of what was added. The skeleton rows "
             "are the floor of the structure (see above). Each ratio is to the bare plant of the same repetition.")
    L.append("")
    L.append("| diagram | us per tick | increment, us per tick | / bare plant |")
    L.append("| --- | ---: | ---: | ---: |")
    for name, v in bu["us_per_tick"].items():
        inc = bu["increment_us"].get(name)
        ratio = bu.get("ratio_to_plant", {}).get(name)
        ratio_text = "" if ratio is None else f"{ratio['median']:.2f}"
        L.append(f"| {name} | {v:.0f} | {'' if inc is None else f'{inc:.0f}'} | {ratio_text} |")
    L.append("")
    iso = results["isolated"]
    L.append(f"Per-call cost of each LeafSystem in isolation (context copied from the loop at t = "
             f"{iso['paused_at_s']} s, invalidated before each call, outside the timed region; hot loop, so lower "
             "than in the running loop, where caches are cold). \"tick\" = what each 1 ms step needs of the system "
             "(its outputs that the plant's step pulls, and its update); \"log sample\" = what a log sample adds "
             f"({iso['log_samples_per_tick']:.1f} per tick).")
    L.append("")
    L.append("| system | tick, us | log sample, us | per tick, us |")
    L.append("| --- | ---: | ---: | ---: |")
    for name, row in iso["systems"].items():
        tick = _spread(row["tick_us"], 1) if "tick_us" in row else "-"
        log = _spread(row["log_sample_us"], 1) if "log_sample_us" in row else "-"
        L.append(f"| {name} | {tick} | {log} | {row['per_tick_us']:.1f} |")
    L.append("")
    L.append("## 2. CLIK step vs peers")
    L.append("")
    L.append(f"The cooperative 12x14 task of the transport scenario at {cp['configurations']} configurations "
             f"(q_d and reference sampled along the run), cycled; {cp['calls_per_repeat']} calls per repetition, "
             f"{cp['per_call_us'][next(iter(cp['per_call_us']))]['n']} interleaved repetitions, median (min .. max).")
    L.append("")
    L.append("| step | us per call | / DoDifferentialInverseKinematics |")
    L.append("| --- | ---: | ---: |")
    ref = cp["per_call_us"]["DoDifferentialInverseKinematics (J, V from the plant)"]["median"]
    for name, s in cp["per_call_us"].items():
        L.append(f"| {name} | {_spread(s, 1)} | {s['median'] / ref:.2f} |")
    L.append("")
    L.append(f"- CLIK update / DoDifferentialInverseKinematics: {_spread(cp['ratio_dodiffik'])} (target <= "
             f"{TARGET_CLIK}); CLIK update / floor: {_spread(cp['ratio_floor'])} (target <= {TARGET_FLOOR}).")
    for name, rel in cp["agreement_rel"].items():
        L.append(f"- agreement with our qdot, max |qdot_peer - qdot_ours| / max |qdot_ours|: {name}: {rel:.1e}")
    for name, note in cp["notes"].items():
        L.append(f"- {name}: {note}")
    L.append("- Ours: the update event as the simulator runs it (EvalUniquePeriodicDiscreteUpdate after a change "
             "of q_d): grasp poses, J, the damping decision, e, v_d, qdot_0 and the solve of (3.20). "
             "DoDifferentialInverseKinematics: the same J and V = v_d + K e computed from the plant (a numpy "
             "re-implementation in bench.py), then its QP with the posture as nominal, the same null-space gain, "
             "joint position and velocity limits. DifferentialInverseKinematicsSystem: the two grasp frames as goals "
             "with the hands' twists [v_1; v_2] = T^-1 [v_a; v_r] (the task is a constant invertible map of them), "
             "posture cost with the same gain; it computes its own Jacobians. The floor: SetPositions, two "
             "Jacobians, J J^T + lambda^2 I, one numpy solve, V given.")
    L.append("")
    L.append("## 3. Scaling")
    L.append("")
    h = results["horizon"]
    per_s = list(h["wall_per_sim_s"].values())
    spread = max(per_s) / min(per_s)
    n_h = h["wall_s"][str(h["durations_s"][0])]["n"]
    L.append(f"Wall time against the simulated horizon (transport, median of {n_h}): least-squares fit wall = "
             f"{h['fit_slope_s_per_s']:.3f} s per simulated s x T + {h['fit_intercept_s']:.3f} s, largest relative "
             f"residual {h['fit_max_rel_residual']:.1%}; the wall time per simulated second ranges over a factor "
             f"{spread:.2f} across horizons"
             + (" (constant within the machine's noise: the cost is linear in the horizon)." if spread <= 1.25
                else " (not constant: see the table)."))
    L.append("")
    L.append("| horizon, s | wall, s | wall per simulated s |")
    L.append("| ---: | ---: | ---: |")
    for d in h["durations_s"]:
        L.append(f"| {d:g} | {_spread(h['wall_s'][str(d)], 3)} | {h['wall_per_sim_s'][str(d)]:.3f} |")
    L.append("")
    L.append("Memory (each run in its own subprocess; RSS before the run includes Python, Drake and the built "
             "diagram; the high-water mark is reset after building, so the peak during the run is the run's own; "
             "'growth' is what the run kept: the logs, about 160 doubles per sample, and the metrics computed from "
             "them):")
    L.append("")
    L.append("| horizon, s | log period, s | log samples | RSS before run, MiB | peak RSS during run, MiB | "
             "RSS after run, MiB | growth, MiB | peak RSS while building, MiB | wall, s |")
    L.append("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for row in results["memory"]["runs"]:
        if "error" in row:
            L.append(f"| {row['duration_s']:g} | {row['log_period_s']:g} | failed: {row['error']} | | | | | | |")
            continue
        run_peak = row.get("peak_rss_run_kb")
        L.append(f"| {row['duration_s']:g} | {row['log_period_s']:g} | {row['samples']} | "
                 f"{row['rss_before_run_kb'] / 1024:.1f} | "
                 f"{'n/a' if run_peak is None else f'{run_peak / 1024:.1f}'} | "
                 f"{row['rss_after_run_kb'] / 1024:.1f} | "
                 f"{(row['rss_after_run_kb'] - row['rss_before_run_kb']) / 1024:.1f} | "
                 f"{row.get('peak_rss_build_kb', row['peak_rss_kb']) / 1024:.0f} | {row['wall_s']:.1f} |")
    L.append("")
    ts = results["time_step"]
    L.append(f"Time step (plant, CLIK and controller periods together; transport, {ts['duration_s']} s):")
    L.append("")
    L.append("| time step, ms | wall, s | real-time factor | closed-chain gap, m | abs. position error, m | "
             "abs. orientation error, rad | rel. position error, m | internal force, N |")
    L.append("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for row in ts["rows"]:
        if "failure" in row:
            L.append(f"| {row['time_step_s'] * 1e3:g} | failed: {row['failure']} | | | | | | |")
            continue
        L.append(f"| {row['time_step_s'] * 1e3:g} | {row['wall_s']:.2f} | {row['real_time_factor']:.2f} | "
                 f"{row['closed_chain_gap_max_m']:.1e} | {row['absolute_position_error_max_m']:.1e} | "
                 f"{row['absolute_orientation_error_max_rad']:.1e} | {row['relative_position_error_max_m']:.1e} | "
                 f"{row['internal_force_max_N']:.2f} |")
    L.append("")
    return "\n".join(L)


def read_headlines(text: str) -> dict:
    """The two headline figures from a BENCHMARKS.md text."""
    out = {}
    for line in text.splitlines():
        for key in (HEADLINE_LOOP, HEADLINE_CLIK):
            if line.startswith(key + ": "):
                out[key] = float(line[len(key) + 2:])
    return out


def bench_main(out_path="BENCHMARKS.md", quick=False, *, json_path=None, before_path=None, progress=print) -> int:
    """Runs the benchmarks and writes `out_path` (markdown) and `json_path`
    (raw results; default: benchmarks/latest.json beside out_path if that
    folder exists, else out_path with .json).  `before_path`: raw results of
    an earlier run (default benchmarks/before.json beside out_path, if it
    exists) rendered as the "before" column.  Returns 0."""
    out_path = Path(out_path)
    bench_dir = out_path.resolve().parent / "benchmarks"
    if json_path is None:
        json_path = bench_dir / "latest.json" if bench_dir.is_dir() else out_path.with_suffix(".json")
    json_path = Path(json_path)
    if before_path is None:
        candidate = bench_dir / "before.json"
        before_path = candidate if candidate.is_file() else None
    before = json.loads(Path(before_path).read_text()) if before_path else None
    results = run_benchmarks(quick=quick, progress=progress)
    out_path.write_text(render_markdown(results, before))
    json_path.write_text(json.dumps(results, indent=1))
    heads = headline_values(results)
    progress(f"{HEADLINE_LOOP}: {heads[HEADLINE_LOOP]:.2f}")
    progress(f"{HEADLINE_CLIK}: {heads[HEADLINE_CLIK]:.2f}")
    progress(f"wrote {out_path}, {json_path}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="dualarm bench", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="BENCHMARKS.md", help="markdown report to write")
    parser.add_argument("--quick", action="store_true", help="short smoke run of every benchmark")
    parser.add_argument("--json", help="raw results (default: --out with .json)")
    parser.add_argument("--before", help="raw results of an earlier run, shown as 'before'")
    parser.add_argument("--rss-child", nargs=2, type=float, metavar=("DURATION", "LOG_PERIOD"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.rss_child:
        print(json.dumps(rss_child(*args.rss_child)))
        return 0
    return bench_main(args.out, args.quick, json_path=args.json, before_path=args.before)


if __name__ == "__main__":
    sys.exit(main())
