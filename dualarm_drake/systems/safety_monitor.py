"""Run-time safety monitor: the cheap limit checks of a run, evaluated every
`monitors.check_period` (the scenario's `monitors:` section,
`MonitorConfig`): by default at the scenario's log period, with 0 every control
tick.  app.monitoring puts it in the diagram only when it can do more than the
logs (stop_on_violation, or a check_period of its own); otherwise the same
signals come from `signals_at` on the logged samples after the run.

At every check the monitor computes, from the station's state and wrist reading
and the reference,

  f_int, mu_int     |f_int|, |mu_int| of h_int = V# h (3.60) (N, N m)
  gap               closed-chain gap |p_WG1 + R_WG1 p_G1G2 - p_WG2| (m): hand 2's
                    grasp point against where the rigid object puts it (hand 1
                    holds the object by a weld joint, so its grasp-2 point is
                    X_WG1 X_G1G2 exactly)
  task_position     |p_a - p_ad| (3.1), the absolute position error (m)
  relative_position |p_r - R_ad p_rd^a| (3.3), (3.5), the relative position
                    error in world (m; |R_a^T p_r - p_rd^a| up to the absolute
                    orientation error times |p_r|, without the half-angle
                    rotation R_a per tick)
  joint_margin      min over joints of the distance to the position limits (rad)
  joint_velocity    max over joints of |qdot_i| / qdot_max,i, the share of the
                    arm models' velocity limits (the plant's; 1 = at the limit)

and keeps, per signal, the time and value of the first violation and the worst
value with its time (discrete state, so a run's record is in its context): the
record is per check, so with the default period a violation's time is that of
the first log sample (= check) at which it shows, and its worst value the worst
over the checks; `check_period: 0` makes both tick-exact.  The check is a
periodic unrestricted update at a plant step: it reads the same context as the
plant's step and the controller's force loop at that tick (the state and wrist
reading of tick k, before the step), so it shares their cached evaluations.
With `stop_on_violation` the first violation returns
EventStatus.ReachedTermination: the Simulator stops at that check with
everything logged so far.

The checks that need a history (saturated fraction, force-loop instability) and
the orientation errors are evaluated from the logs after the run
(analysis/monitors.py), which also merges this record into the verdict list.

The wrist reading is the station's (the true one, also with a sensor fault in
the controller's path): the monitor watches the physics, not the sensor.
"""

import math
import typing
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, ValueProducer

from dualarm_drake.framework.leaf_system import WitnessFreeLeafSystem
from dualarm_drake.math.compiled import compiled
from dualarm_drake.math.grasp import V_dual_times
from dualarm_drake.systems.reference_ports import REFERENCE_SIZE, REFERENCE_SLICES


@dataclass
class MonitorConfig:
    """Limits of a run (the scenario's `monitors:` section).  A violation is a
    value above its maximum (below, for the joint-limit margin)."""

    enabled: bool = True
    # End the run at the first violation of a run-time check (everything up to it is kept).
    stop_on_violation: bool = False
    # Period (s) of the run-time checks.  None (the default): the scenario's log period, so
    # the record holds one check per log sample, and without stop_on_violation the monitor is
    # not in the diagram at all (the verdict comes from its signals on the logged samples,
    # the same values); 0: every plant step (tick-exact); a positive number: that period.
    # Each check costs about 60 us, plus the wrist sensor (~70 us) when the controller does
    # not read it already: every tick that is ~30 % of the transport loop.
    check_period: typing.Optional[float] = None
    # Grasp limits on the internal wrench h_int = V# h (3.60).
    max_internal_force: float = 150.0  # N
    max_internal_moment: float = 15.0  # N m
    max_closed_chain_gap: float = 0.002  # m
    # Tracking of the actual arms against the reference (3.1)-(3.5).
    max_task_position_error: float = 0.03  # m, absolute and relative position
    max_task_orientation_error: float = 0.1  # rad, absolute and relative orientation (from the logs)
    # Fraction of logged samples with at least one joint at its effort limit.
    max_saturated_fraction: float = 0.02
    min_joint_limit_margin: float = 0.01  # rad
    # Largest joint speed as a share of its velocity limit (the arm models' limits in the plant).
    max_joint_velocity_share: float = 1.0
    # Force-loop instability: a growing oscillation of the force loop ends in divergence or in a
    # saturated limit cycle; either keeps the envelope (max over a window of `instability_window` s)
    # of the sample-to-sample change of f_int above `instability_floor` N for `instability_windows`
    # consecutive windows without decaying (last window >= `instability_ratio` x first), which a
    # step disturbance, a decaying transient or sensor noise does not.
    instability_window: float = 0.02
    instability_windows: int = 3
    instability_floor: float = 20.0
    instability_ratio: float = 0.8

    def validate(self):
        for name in ("max_internal_force", "max_internal_moment", "max_closed_chain_gap", "max_task_position_error",
                     "max_task_orientation_error", "max_saturated_fraction", "min_joint_limit_margin",
                     "max_joint_velocity_share",
                     "instability_window", "instability_floor", "instability_ratio", "check_period"):
            v = getattr(self, name)
            if v is None and name == "check_period":
                continue
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"monitors.{name} must be a non-negative number, got {v}")
        if not self.instability_window > 0.0:
            raise ValueError(f"monitors.instability_window must be positive, got {self.instability_window}")
        if self.instability_windows < 1:
            raise ValueError(f"monitors.instability_windows must be at least 1, got {self.instability_windows}")
        return self


#: The run-time signals, in the order of the "signals" port: (name, MonitorConfig limit field, unit, sense).
RUNTIME_SIGNALS = (
    ("internal_force", "max_internal_force", "N", "max"),
    ("internal_moment", "max_internal_moment", "N m", "max"),
    ("closed_chain_gap", "max_closed_chain_gap", "m", "max"),
    ("task_position_error", "max_task_position_error", "m", "max"),
    ("relative_position_error", "max_task_position_error", "m", "max"),
    ("joint_limit_margin", "min_joint_limit_margin", "rad", "min"),
    ("joint_velocity_share", "max_joint_velocity_share", "1", "max"),
)
N_SIGNALS = len(RUNTIME_SIGNALS)
# Record layout per signal: [first violation time (NaN: none), value then, worst value, its time].
RECORD_FIELDS = ("first_time", "first_value", "worst", "worst_time")
_SENSE = np.array([-1.0 if sense == "min" else 1.0 for *_, sense in RUNTIME_SIGNALS])


def runtime_limits(config: MonitorConfig) -> np.ndarray:
    return np.array([getattr(config, field) for _, field, _, _ in RUNTIME_SIGNALS])


def violated(values, limits) -> np.ndarray:
    """Which run-time signals violate their limits (the joint margin from below)."""
    return _SENSE * np.asarray(values, dtype=float) > _SENSE * limits


class SafetyMonitor(WitnessFreeLeafSystem):
    """The run-time checks of the module docstring, every `period` (a multiple of the plant's step).

    .. pydrake_system::

        name: SafetyMonitor
        input_ports:
        - state
        - h
        - reference
        output_ports:
        - signals

    ========== ==== ======================================================= ===== ==========
    name       size meaning                                                 frame units
    ========== ==== ======================================================= ===== ==========
    state (in) 28   plant state [q; v]                                      --    rad, rad/s
    h (in)     12   the station's hand wrenches [f1; mu1; f2; mu2]          W     N, N m
    reference  36   the stacked reference (REFERENCE_SLICES)                W     (reference)
    (in)
    signals    7    RUNTIME_SIGNALS: |f_int|, |mu_int|, gap, |p_a - p_ad|,  --    N, N m, m,
    (out)           |p_r^a - p_rd^a|, joint-limit margin, largest                 m, m, rad, 1
                    |qdot_i| / qdot_max,i
    ========== ==== ======================================================= ===== ==========

    control_model: the arms' plant (grasp frames, position and velocity limits); X_G1G2: the
    rigid object's grasp-2 frame in grasp frame 1 (X_OG1^-1 X_OG2)."""

    def __init__(self, control_model, X_G1G2, config: MonitorConfig, period: float):
        super().__init__()
        config.validate()
        self._config = config
        self._limits = runtime_limits(config)
        self._plant = control_model.plant
        self._G1, self._G2 = control_model.G1, control_model.G2
        self._q_lower = np.asarray(control_model.q_lower, dtype=float)
        self._q_upper = np.asarray(control_model.q_upper, dtype=float)
        self._inv_v_upper = inverse_velocity_limits(control_model.v_upper)
        self._p_G1G2 = np.asarray(X_G1G2.translation(), dtype=float)
        nq = self._plant.num_positions()
        self._nq = nq
        self._state = self.DeclareVectorInputPort("state", 2 * nq)
        self._h = self.DeclareVectorInputPort("h", 12)
        self._reference = self.DeclareVectorInputPort("reference", REFERENCE_SIZE)
        x0 = np.full(len(RECORD_FIELDS) * N_SIGNALS, np.nan)
        self._record = self.DeclareDiscreteState(BasicVector(x0))
        self._signals = self.DeclareCacheEntry(
            description="monitor signals",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_Scratch(control_model.CreateDefaultContext())),
                calc=self._calc_signals,
            ),
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )
        self.DeclareVectorOutputPort("signals", N_SIGNALS,
                                     lambda c, out: out.SetFromVector(self._signals.Eval(c).values))
        # Unrestricted, like the plant's step and the controller's force loop: the check reads the
        # context the controller reads at the same tick, so the wrist reading is the controller's cached one.
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    @classmethod
    def ForStation(cls, station, config: MonitorConfig, log_period: float) -> "SafetyMonitor":
        """The monitor of `config` on `station` (a StationParts: its control model and the task
        frames' X_T1T2), named "safety_monitor", checking once per log sample (check_period
        None), every plant step (0) or every check_period seconds."""
        check_period = config.check_period
        period = log_period if check_period is None else check_period or station.plant.time_step()
        monitor = cls(station.control_model, station.X_OT1.inverse() @ station.X_OT2, config, period)
        monitor.set_name("safety_monitor")
        return monitor

    def get_state_input_port(self):
        return self.GetInputPort("state")

    def get_h_input_port(self):
        return self.GetInputPort("h")

    def get_reference_input_port(self):
        return self.GetInputPort("reference")

    def get_signals_output_port(self):
        return self.GetOutputPort("signals")

    @property
    def config(self) -> MonitorConfig:
        return self._config

    def record(self, root_context) -> dict:
        """signal name -> {first_time, first_value, worst, worst_time} (NaN: never
        violated / never evaluated) of the run in `root_context` (the diagram's)."""
        context = self.GetMyContextFromRoot(root_context)
        x = context.get_discrete_state(self._record).get_value().reshape(N_SIGNALS, len(RECORD_FIELDS))
        return {name: dict(zip(RECORD_FIELDS, map(float, row))) for (name, *_), row in zip(RUNTIME_SIGNALS, x)}

    def new_plant_context(self):
        """A context of the control model's plant, for `signals_at`."""
        return self._plant.CreateDefaultContext()

    def signals_at(self, plant_context, x, h, reference, out=None) -> np.ndarray:
        """The RUNTIME_SIGNALS (into `out` (N_SIGNALS) if given) at the station state x,
        the wrist reading h (12) and the stacked reference: this system's
        "signals" at those inputs, in `plant_context` (a control-model plant
        context, `new_plant_context`, set here).  The system and app.derived_logs'
        derivation of the logs both call it."""
        out = np.zeros(N_SIGNALS) if out is None else out
        q = x[:self._nq]
        self._plant.SetPositions(plant_context, q)
        X1 = self._G1.CalcPoseInWorld(plant_context)
        X2 = self._G2.CalcPoseInWorld(plant_context)
        runtime_signals(q, x[self._nq:2 * self._nq], self._q_lower, self._q_upper, self._inv_v_upper,
                        X1.translation(), X1.rotation().matrix(), X2.translation(), h, reference, _P_AD, _R_AD,
                        _P_RD_A, self._p_G1G2, out)
        return out

    def _calc_signals(self, context, value):
        s = value.get_mutable_value()
        self.signals_at(s.plant_context, self._state.Eval(context), self._h.Eval(context),
                        self._reference.Eval(context), s.values)

    def _update(self, context, state):
        t = context.get_time()
        values = self._signals.Eval(context).values
        rec = context.get_discrete_state(self._record).get_value().copy()
        first = update_record(rec, values, self._limits, _SENSE, t)
        state.get_mutable_discrete_state(self._record).SetFromVector(rec)
        if first >= 0 and self._config.stop_on_violation:
            name, field, unit, _ = RUNTIME_SIGNALS[first]
            return EventStatus.ReachedTermination(
                self, f"{name} = {values[first]:.6g} {unit} at t = {t:.4f} s violates monitors.{field} = "
                      f"{self._limits[first]:.6g}")
        return None


def inverse_velocity_limits(v_upper) -> np.ndarray:
    """1 / qdot_max,i of the velocity limits `v_upper` (rad/s), 0 for a joint without
    a (finite, positive) limit, so that |qdot_i| / qdot_max,i is |qdot_i| times it."""
    v = np.asarray(v_upper, dtype=float)
    out = np.zeros(v.shape)
    limited = np.isfinite(v) & (v > 0.0)
    out[limited] = 1.0 / v[limited]
    return out


@compiled
def runtime_signals(q, v, q_lower, q_upper, inv_v_upper, p1, R1, p2, h, ref, i_p_ad, i_R_ad, i_p_rd_a, p_G1G2, out):
    """The RUNTIME_SIGNALS into out (N_SIGNALS), from the joint positions q and
    velocities v, the grasp poses (p1, R1), p2, the wrist reading h (12) and the
    stacked reference, where p_ad, R_ad and p_rd_a start at the indices i_*
    (REFERENCE_SLICES); inv_v_upper: inverse_velocity_limits."""
    h_int = V_dual_times(p1, p2, h)  # (3.60)
    out[0] = math.sqrt(h_int[0] ** 2 + h_int[1] ** 2 + h_int[2] ** 2)
    out[1] = math.sqrt(h_int[3] ** 2 + h_int[4] ** 2 + h_int[5] ** 2)
    gap = p1 + R1 @ p_G1G2 - p2  # hand 2 against the rigid object's grasp-2 point
    out[2] = math.sqrt(gap[0] ** 2 + gap[1] ** 2 + gap[2] ** 2)
    e_a = 0.5 * (p1 + p2) - ref[i_p_ad:i_p_ad + 3]  # p_a (3.1) - p_ad
    out[3] = math.sqrt(e_a[0] ** 2 + e_a[1] ** 2 + e_a[2] ** 2)
    R_ad = np.ascontiguousarray(ref[i_R_ad:i_R_ad + 9]).reshape(3, 3)
    e_r = (p2 - p1) - R_ad @ ref[i_p_rd_a:i_p_rd_a + 3]  # p_r (3.3) - R_ad p_rd^a (3.5)
    out[4] = math.sqrt(e_r[0] ** 2 + e_r[1] ** 2 + e_r[2] ** 2)
    out[5] = min(np.min(q - q_lower), np.min(q_upper - q))
    out[6] = np.max(np.abs(v) * inv_v_upper)


@compiled
def update_record(rec, values, limits, sense, t):
    """Updates the record (N_SIGNALS x RECORD_FIELDS, flat) with the values of time t;
    returns the index of the first signal violated for the first time now, or -1."""
    first = -1
    for i in range(values.shape[0]):
        j = 4 * i
        signed = sense[i] * values[i]
        if signed > sense[i] * limits[i] and np.isnan(rec[j]):
            rec[j], rec[j + 1] = t, values[i]
            if first < 0:
                first = i
        if np.isnan(rec[j + 2]) or signed > sense[i] * rec[j + 2]:
            rec[j + 2], rec[j + 3] = values[i], t
    return first


_P_AD, _R_AD, _P_RD_A = (REFERENCE_SLICES[n].start for n in ("p_ad", "R_ad", "p_rd_a"))


class _Scratch:
    __slots__ = ("plant_context", "values")

    def __init__(self, plant_context):
        self.plant_context = plant_context
        self.values = np.zeros(N_SIGNALS)
