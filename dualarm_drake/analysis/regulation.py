"""The regulation loop: station + KinetostaticFilterController + a constant
set point q_d (qdot_d = 0), the setting of the chapter's equilibrium and
stability results (docs/method.md sections 5, 6).

Built with `dualarm_drake.diagram.loop.AddDualArmLoop` (constant q_d, an
offset in the measurement path for the linearisation, no estimator or
monitor: V and the internal force are evaluated from the logs).  A constant
wrench on the object is the disturbance of claim 9.

A scenario's CLIK does not read the plant's state, so the scenario's closed
loop is block-triangular: its plant/controller block is this loop with q_d
frozen at the CLIK's last value, and the CLIK block (eigenvalues 1 - k T along
the task, the null-space criterion's along the self-motions) does not change
its eigenvalues.  `dualarm_drake.app.analyze` uses that.
"""

import copy
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from dualarm_drake.analysis.energy import LyapunovSeries, lyapunov_series
from dualarm_drake.analysis.rest import RestReport, rest_conditions
from dualarm_drake.diagram.loop import AddDualArmLoop, JointSetPoint
from dualarm_drake.math.grasp import internal_force_basis_dual
from dualarm_drake.station.station import (
    MakeDualArmStation,
    ObjectEstimate,
    StationConfig,
    object_estimate_from_station,
)
from dualarm_drake.systems.controller import ControllerConfig


class RegulationLoop:
    """Station + KinetostaticFilterController + constant q_d (qdot_d = 0) in a
    Simulator, the setting of the chapter's equilibrium and stability results.

    The controller's "h" is the station's "h" plus a constant offset (zero in a
    run; the linearisation perturbs the wrist reading through it).  A constant
    wrench can be applied to the object (`apply_object_wrench`).  Logged at
    `log_period` (default: every step): t, x (2n, n = n1 + n2), h (12),
    tau_commanded (n), saturated (n). The controller runs at the plant's time step.
    """

    def __init__(self, config: ControllerConfig, q_d=None, station_config: StationConfig | None = None,
                 object_estimate: ObjectEstimate | None = None, log_period: float | None = None):
        self.parts = MakeDualArmStation(station_config or StationConfig())
        self.time_step = self.parts.plant.time_step()
        self.nq = self.parts.nq
        self.config = copy.deepcopy(config).validate(self.nq)
        self.estimate = object_estimate or object_estimate_from_station(self.parts)
        self.q_d0 = self.parts.q0.copy() if q_d is None else self._vec("q_d", q_d)
        builder = DiagramBuilder()
        self.systems = AddDualArmLoop(builder, self.parts, self.config, JointSetPoint(self.q_d0),
                                      object_estimate=self.estimate, estimator=False, monitor=False,
                                      measurement_offset=True)
        self.station = self.systems.station.diagram
        self.controller = self.systems.controller
        self.q_d_source = self.systems.q_d_source
        self.h_offset = self.systems.h_offset
        self.log_period = self.time_step if log_period is None else float(log_period)
        self._sinks = {}
        for name, port in (("x", self.parts.get_state_output_port()), ("h", self.parts.get_h_output_port()),
                           ("tau_commanded", self.systems.output("controller.tau_commanded")),
                           ("saturated", self.systems.output("controller.saturated"))):
            sink = builder.AddSystem(VectorLogSink(port.size(), self.log_period))
            sink.set_name(f"log_{name}")
            builder.Connect(port, sink.get_input_port())
            self._sinks[name] = sink
        self.diagram = builder.Build()
        self.diagram.set_name("regulation_loop")
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.plant = self.parts.plant
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        self.wall_time = 0.0

    # -- setup ------------------------------------------------------------
    def set_state(self, q=None, v=None):
        """Sets the plant's state (default q0, v = 0); call before the first advance."""
        self.plant.SetPositions(self.plant_context, self.parts.q0 if q is None else self._vec("q", q))
        self.plant.SetVelocities(self.plant_context, np.zeros(self.nq) if v is None else self._vec("v", v))

    def set_q_d(self, q_d):
        """Changes the constant set point (from the current time on)."""
        ctx = self.q_d_source.GetMyMutableContextFromRoot(self.context)
        self.q_d_source.get_mutable_source_value(ctx).SetFromVector(self._vec("q_d", q_d))

    @property
    def q_d(self) -> np.ndarray:
        ctx = self.q_d_source.GetMyContextFromRoot(self.context)
        return self.q_d_source.get_source_value(ctx).CopyToVector()

    def apply_object_wrench(self, w_ext):
        """A constant wrench w_ext = [f; mu] (world) on the object, at its centre of mass."""
        w_ext = np.asarray(w_ext, dtype=float)
        if w_ext.shape != (6,) or not np.all(np.isfinite(w_ext)):
            raise ValueError(f"w_ext must be 6 finite numbers [f; mu], got {w_ext}")
        force = ExternallyAppliedSpatialForce()
        force.body_index = self.parts.object_body.index()
        force.p_BoBq_B = np.asarray(self.parts.config.object.p_OoOcm_O, dtype=float)
        force.F_Bq_W = SpatialForce(tau=w_ext[3:], f=w_ext[:3])
        self.plant.get_applied_spatial_force_input_port().FixValue(
            self.plant_context, AbstractValue.Make([force]))

    def _vec(self, name, value) -> np.ndarray:
        return vec_n(name, value, self.nq)

    # -- running ----------------------------------------------------------
    def advance_to(self, t):
        start = time.perf_counter()
        self.simulator.AdvanceTo(t)
        self.wall_time += time.perf_counter() - start
        x = self.plant.GetPositionsAndVelocities(self.plant_context)
        if not np.all(np.isfinite(x)):
            raise RuntimeError(f"regulation loop diverged before t = {self.context.get_time():.4f} s")

    def logs(self) -> dict:
        """The logs so far (t, x, h, tau_commanded, saturated; measured_from: the
        first time h is a measurement, one step in: sampled ports read zero before)."""
        out = {}
        for name, sink in self._sinks.items():
            log = sink.FindLog(self.context)
            out["t"] = log.sample_times().copy()
            out[name] = log.data().T.copy()
        out["measured_from"] = self.time_step
        return out

    def state(self) -> np.ndarray:
        return self.plant.GetPositionsAndVelocities(self.plant_context).copy()

    def measured_h(self) -> np.ndarray:
        """The station's current "h" (the sample of the last step)."""
        return self.parts.get_h_output_port().Eval(self.station.GetMyContextFromRoot(self.context)).copy()

    def rest_conditions(self, w_ext=None) -> RestReport:
        """`rest_conditions` at the current state and wrist reading."""
        return rest_conditions(self.parts.control_model, self.config, self.estimate, self.state(),
                               self.measured_h(), self.q_d, self.parts.config.object.mass, w_ext)

    def lyapunov(self, logs=None) -> LyapunovSeries:
        """V, V_o and the power balances along the logs (q_d as it is now)."""
        logs = logs or self.logs()
        return lyapunov_series(self.plant, self.config, self.estimate, logs["t"], logs["x"], self.q_d)

    def h_int_log(self, logs=None, every=1) -> tuple:
        """(t, h_int) of the measured samples, h_int = V# h at each logged q."""
        logs = logs or self.logs()
        keep = np.flatnonzero(logs["t"] >= logs["measured_from"] - 1e-12)[::every]
        model = self.parts.control_model
        context = model.CreateDefaultContext()
        out = np.empty((len(keep), 6))
        for i, k in enumerate(keep):
            model.plant.SetPositions(context, logs["x"][k, :model.nq])
            kin = model.calc(context, with_dynamics=False)
            p1, p2 = kin.X_WG1.translation(), kin.X_WG2.translation()
            out[i] = internal_force_basis_dual(p1, p2, p1) @ logs["h"][k]  # V# does not depend on p_o
        return logs["t"][keep], out


def vec_n(name, value, n) -> np.ndarray:
    """A copy of `value` as n finite floats; ValueError naming `name` otherwise."""
    a = np.asarray(value, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers, got shape {a.shape}")
    return a.copy()


def vec14(name, value) -> np.ndarray:
    """`vec_n` for two 7-joint arms (kept for older callers)."""
    return vec_n(name, value, 14)
