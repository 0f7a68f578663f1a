"""The static hold: both arms hold the object still under joint PD, gravity
compensation and the load-sharing feed-forward J^T W# g_o of (3.38).

This is the station's acceptance run: the measured hand wrenches must carry
the object's weight, share it as W# g_o asks, and build no internal force.
"""

import time
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from dualarm_drake.diagram.loop import AddDualArmLoop, JointSetPoint
from dualarm_drake.math.grasp import GraspGeometry
from dualarm_drake.station.station import MakeDualArmStation, StationConfig, closed_chain_gap
from dualarm_drake.systems.controller import ControllerConfig


@dataclass
class HoldResult:
    t: np.ndarray  # (N,)
    h: np.ndarray  # (N, 12) measured hand wrenches
    x: np.ndarray  # (N, 2 (n1 + n2)) plant state
    q0: np.ndarray
    g_o: np.ndarray
    h_expected: np.ndarray  # W# g_o at the final configuration
    h_int: np.ndarray  # (N, 6)
    closed_chain_gap: float  # max over the run, m
    wall_time: float
    p1: np.ndarray  # final grasp points and centre of mass, world
    p2: np.ndarray
    p_o: np.ndarray

    def summary(self) -> dict:
        h = self.h[-1]
        return {
            "force_sum_N": (h[0:3] + h[6:9]).tolist(),
            "weight_N": float(self.g_o[2]),
            "h_final": h.tolist(),
            "h_expected_W_pinv_g_o": self.h_expected.tolist(),
            "h_int_max_force_N": float(np.abs(self.h_int[:, :3]).max()),
            "h_int_max_moment_Nm": float(np.abs(self.h_int[:, 3:]).max()),
            "closed_chain_gap_max_m": self.closed_chain_gap,
            "joint_drift_max_rad": float(np.abs(self.x[:, :self.q0.size] - self.q0).max()),
            "wall_time_s": self.wall_time,
        }


def run_static_hold(
    config: StationConfig | None = None,
    duration: float = 2.0,
    controller: ControllerConfig | None = None,
    log_period: float = 0.01,
) -> HoldResult:
    """Holds the object at the station's q0 (constant q_d = q0, qdot_d = 0) for
    `duration` s.  controller: default PD (at the plant's time step, as every controller)."""
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not (np.isfinite(duration)
                                                                                   and duration > 0):
        raise ValueError(f"duration must be a positive, finite number of seconds, got {duration!r}")
    parts = MakeDualArmStation(config or StationConfig())
    controller = controller or ControllerConfig(mode="pd")
    builder = DiagramBuilder()
    AddDualArmLoop(builder, parts, controller, JointSetPoint(parts.q0), estimator=False, monitor=False)
    h_log = builder.AddSystem(VectorLogSink(12, log_period))
    x_log = builder.AddSystem(VectorLogSink(2 * parts.nq, log_period))
    builder.Connect(parts.get_h_output_port(), h_log.get_input_port())
    builder.Connect(parts.get_state_output_port(), x_log.get_input_port())
    diagram = builder.Build()

    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant_context = parts.plant.GetMyContextFromRoot(context)
    gap = 0.0
    start = time.perf_counter()
    steps = max(1, int(round(duration / log_period)))
    for k in range(1, steps + 1):
        simulator.AdvanceTo(k * duration / steps)
        gap = max(gap, closed_chain_gap(parts, plant_context))
    wall = time.perf_counter() - start

    h = h_log.FindLog(context).data().T
    x = x_log.FindLog(context).data().T
    t = h_log.FindLog(context).sample_times()
    plant = parts.plant
    W = plant.world_frame()
    p1 = plant.CalcRelativeTransform(plant_context, W, parts.arms.task_frames[0]).translation()
    p2 = plant.CalcRelativeTransform(plant_context, W, parts.arms.task_frames[1]).translation()
    p_o = plant.EvalBodyPoseInWorld(plant_context, parts.object_body) @ np.asarray(
        parts.config.object.p_OoOcm_O, dtype=float
    )
    grasp = GraspGeometry.from_points(p1, p2, p_o)
    # The plant's sampled output ports read zero before its first step, so the
    # sample at t = 0 is no measurement: the logs start at the first period.
    keep = t > 0
    t, h, x = t[keep], h[keep], x[keep]
    h_int = h @ grasp.V_dual.T
    return HoldResult(t, h, x, parts.q0, parts.g_o(), grasp.W_pinv @ parts.g_o(), h_int, gap, wall, p1, p2, p_o)
