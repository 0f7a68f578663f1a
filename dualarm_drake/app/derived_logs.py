"""The logs' columns derived after a run from the logged raw signals (app.simulation).

The closed loop logs only signals that are cheap to read (app.simulation.logged_ports);
the columns that would cost a system's work at every log sample are computed here,
sample by sample, with the systems' own functions, so that each column equals its
system's output port in the running diagram at that sample (tests/test_log_derivation.py).
"""

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable

from dualarm_drake.station.wrench_sensor import has_stepped, sensed_wrenches
from dualarm_drake.systems.controller_law import arm_signals
from dualarm_drake.systems.safety_monitor import N_SIGNALS

#: Logged only to derive the columns of `LogDerivation` (not in the run's logs).
RAW_ONLY = ("generalized_acceleration", "net_actuation", "x_reading")

#: The logs' channels in their order (before the reference's slices and the traces of
#: compute_metrics); the derived ones among them come from `LogDerivation`.
CHANNEL_ORDER = ("x", "h", "q_d", "qdot_d", "e", "sigma_min", "tau", "tau_commanded", "arm_sigma_min", "damped",
                 "h_ext", "h_int", "V", "dissipation", "h_reading", "tau_sent", "tau_applied", "monitor_signals")


class LogDerivation:
    """The logs' columns that are functions of the logged raw signals, computed
    after the run (or per flushed chunk) sample by sample with the systems' own
    functions, so that the loop pays nothing for them:

      h               GraspWrenchSensor's "h": wrench_sensor.sensed_wrenches(x, vdot, tau_net)
      h_ext, h_int    InternalForceEstimator's: its split_at(q, h)
      V, dissipation  LyapunovMonitor's: its values_at(x, q_d)
      monitor_signals SafetyMonitor's "signals": its signals_at(x, h, reference) (with a monitor)
      sigma_min       ClikIntegrator's: its sigma_min_at(q_d) (with a CLIK)
      arm_sigma_min,  KinetostaticFilterController's "sigma_min" and "damped" at the q it
      damped          reads (x, or the faulted reading "x_reading"): controller_law.arm_signals
                      of the grasp Jacobians there, as its tick forms them

The three singular-value signals cost a Jacobian and an eigenvalue solve per sample
in the running loop (about 4 % of the transport loop's time at the 5 ms log period);
here they cost the same work without the diagram around it.

    Each sample's value is what the system's output port gives in the running
    diagram's context at that sample (tests/test_log_derivation.py).  Each
    derivation holds scratch contexts of its own: one thread at a time."""

    def __init__(self, loop, estimator, lyapunov, monitor=None):
        """`loop`: the DualArmLoop (diagram.loop); `estimator`, `lyapunov`: the
        InternalForceEstimator and the LyapunovMonitor of the loop (in its diagram
        or not: only their functions are used); `monitor`: its SafetyMonitor, if any."""
        sensor = loop.station.diagram.GetSubsystemByName("grasp_wrench_sensor")
        self._sensor = sensor.new_model()
        self._estimator, self._lyapunov, self._monitor = estimator, lyapunov, monitor
        self._n = loop.station.control_model.nq
        self._estimator_context = self._estimator.new_plant_context()
        self._lyapunov_context = self._lyapunov.new_plant_context()
        self._monitor_context = None if monitor is None else monitor.new_plant_context()
        self._clik = loop.clik
        self._clik_context = None if loop.clik is None else loop.clik.new_plant_context()
        # The controller's grasp Jacobians at q, queried as its tick queries them.
        model, cfg = loop.station.control_model, loop.controller.config
        self._plant, self._controller_context = model.plant, model.CreateDefaultContext()
        self._G1, self._G2, self._n1 = model.G1, model.G2, model.nq_arms[0]
        self._arm_law = (cfg.mode == "filtered", float(cfg.sigma_threshold), float(cfg.lambda_max))

    @property
    def estimator(self):
        """The InternalForceEstimator whose split_at derives "h_ext" and "h_int"."""
        return self._estimator

    @property
    def lyapunov(self):
        """The LyapunovMonitor whose values_at derives "V" and "dissipation"."""
        return self._lyapunov

    @property
    def monitor(self):
        """The SafetyMonitor whose signals_at derives "monitor_signals" (None: no monitor)."""
        return self._monitor

    def __call__(self, raw: dict, first=None) -> dict:
        """The derived columns (rows = samples) of the raw samples `raw` (log name -> rows).

        A sample taken before the plant's first step holds no sensor reading: its h is
        the reading `first` (the sensor's inputs x, vdot, tau_net right after that step:
        the wrench of the first step, at the initial state), else NaN (not measured)."""
        x, vdot, tau_net, q_d = raw["x"], raw["generalized_acceleration"], raw["net_actuation"], raw["q_d"]
        m = len(x)
        h, split, lyapunov = np.zeros((m, 12)), np.zeros((m, 12)), np.zeros((m, 3))
        n = self._n
        for k in range(m):
            if self._sensor.sampled and not has_stepped(vdot[k], tau_net[k]):
                h[k] = np.nan if first is None else sensed_wrenches(self._sensor, *first)
            else:
                h[k] = sensed_wrenches(self._sensor, x[k], vdot[k], tau_net[k])
            split[k] = self._estimator.split_at(self._estimator_context, x[k, :n], h[k])
            lyapunov[k] = self._lyapunov.values_at(self._lyapunov_context, x[k], q_d[k])
        out = {"h": h, "h_ext": split[:, :6].copy(), "h_int": split[:, 6:].copy(), "V": lyapunov[:, :1].copy(),
               "dissipation": lyapunov[:, 1:2].copy()}
        if self._clik is not None:
            sigma = np.zeros((m, 1))
            for k in range(m):
                sigma[k, 0] = self._clik.sigma_min_at(self._clik_context, q_d[k])
            out["sigma_min"] = sigma
        out["arm_sigma_min"], out["damped"] = self.arm_signals_at(raw.get("x_reading", x))
        if self._monitor is not None:
            signals = np.zeros((m, N_SIGNALS))
            reference = raw["reference"]
            for k in range(m):
                self._monitor.signals_at(self._monitor_context, x[k], h[k], reference[k], signals[k])
            out["monitor_signals"] = signals
        return out

    def arm_signals_at(self, x):
        """The controller's (arm_sigma_min, damped) (rows = samples) at the q of each row of
        x (states [q; v] as the controller reads them)."""
        plant, pc, n = self._plant, self._controller_context, self._n
        W, kV, origin = plant.world_frame(), JacobianWrtVariable.kV, np.zeros(3)
        values = np.zeros((len(x), 2, 2))
        for k in range(len(x)):
            plant.SetPositions(pc, x[k, :n])
            arm_signals(plant.CalcJacobianSpatialVelocity(pc, kV, self._G1, origin, W, W),
                        plant.CalcJacobianSpatialVelocity(pc, kV, self._G2, origin, W, W), self._n1,
                        *self._arm_law, values[k])
        return values[:, 0].copy(), values[:, 1].copy()


def first_step_reading(loop, context):
    """The wrist sensor's inputs (x, vdot, tau_net) in `context` right after the plant's
    first step: its reading there is the wrench of that step at the initial state, which
    the logs give as h at t = 0 (`LogDerivation`).  None when the plant has not stepped."""
    station = loop.station  # loop: an app.simulation.ClosedLoop
    sub = station.diagram.GetMyContextFromRoot(context)
    x = np.array(station.get_state_output_port().Eval(sub), copy=True)
    vdot = np.array(station.get_generalized_acceleration_output_port().Eval(sub), copy=True)
    tau = np.array(station.get_net_actuation_output_port().Eval(sub), copy=True)
    return (x, vdot, tau) if has_stepped(vdot, tau) else None
