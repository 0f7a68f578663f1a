"""Fault injection: the scenario's `faults:` section as Drake systems
between the station and the loop, so the block diagram shows each one.

  station "h"     --> wrist_fault    (SignalFault: noise, bias, drift, delay, dropout) --> controller "h"
  station "state" --> joint_fault    (SignalFault: position and velocity noise)         --> controller "state"
  controller "actuation" --> actuation_delay (SignalFault) --> torque_limit (Saturation) --> station "actuation"
  external_wrench (ExternalWrenchSource) --> station "applied_spatial_force"

The estimator, the Lyapunov monitor and the safety monitor keep reading the
station's own outputs: they watch the physics, the faults act on the
controller's view of it.  The estimate errors (object centre of mass; the
object's inertia, which no law of the controller uses) change the loop's
ObjectEstimate (`faulty_object_estimate`); the mass and arm-gravity errors stay
where they were, `controller.object_mass_factor` and
`controller.arm_gravity_factor`.

Randomness.  Each noisy signal draws its samples as a pure function of
(faults.seed, the signal's stream, the tick index k = round(t / period)): a
block of 256 ticks comes from numpy's default generator seeded with
(seed, stream, k // 256).  A run is therefore bit-identical when repeated, in
any context and at any chunking of Simulator.AdvanceTo, and another seed gives
other samples.

Timing.  A SignalFault reads its input with direct feedthrough: without delay
or dropout it adds nothing to the loop's timing (the station's "h" is already
a sampled, one-step-old reading).  A delay of d steps and the dropout hold keep
a ring buffer / the last output as discrete state, advanced by a periodic
*unrestricted* update at the plant's step, like the plant's own step and the
controller's force loop (docs/method.md section 7): all three read the same
context, so the controller at tick k sees the input of tick k - d.  The buffer
starts at zero (like the station's reading before the first step).

Wiring: `AddFaults(builder, station, config, period)` adds the systems (none
for a fault-free config) and returns a `Faults` whose `state_source`,
`h_source` and `actuation_sink` go to `AddDualArmLoop`; `Faults.connect`
then connects the station to them (the station is in the builder only after
AddDualArmLoop).  `AddDualArmLoopWithFaults` does the three steps.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import BasicVector, InputPort, OutputPort
from pydrake.systems.primitives import Saturation

from dualarm_drake.diagram.loop import AddDualArmLoop, SetPoint
from dualarm_drake.framework.leaf_system import WitnessFreeLeafSystem
from dualarm_drake.station.station import ObjectEstimate, object_estimate_from_station

_BLOCK = 256  # ticks of noise drawn at once


@dataclass
class FaultConfig:
    """The scenario's `faults:` section (every default is "no fault").  Wrist
    vectors have 12 entries [f1; mu1; f2; mu2] (world, N and N m), as the
    station's "h"."""

    seed: int = 0
    # Wrist F/T: white noise (sigma per axis), a constant bias, a drift (per second), a delay of
    # whole plant steps, and dropout: with this probability per tick the reading is held.
    wrist_noise_sigma: list[float] = field(default_factory=lambda: [0.0] * 12)
    wrist_bias: list[float] = field(default_factory=lambda: [0.0] * 12)
    wrist_drift: list[float] = field(default_factory=lambda: [0.0] * 12)
    wrist_delay_steps: int = 0
    wrist_dropout_probability: float = 0.0
    # Encoders: white noise on every joint position (rad) and velocity (rad/s) the controller reads.
    joint_position_noise_sigma: float = 0.0
    joint_velocity_noise_sigma: float = 0.0
    # Actuation: a delay of whole plant steps; the actuators deliver at most scale x their effort limit.
    actuation_delay_steps: int = 0
    torque_limit_scale: float = 1.0
    # Estimate errors: the controller's object centre of mass is off by this (m, object frame O);
    # its object inertia is scaled (no law of the controller uses the object's inertia).
    object_com_error: list[float] = field(default_factory=lambda: [0.0] * 3)
    object_inertia_factor: float = 1.0
    # External wrench [f; mu] (N, N m, world) on the object at its centre of mass over [start, end) s.
    external_wrench: list[float] = field(default_factory=lambda: [0.0] * 6)
    external_wrench_start: float = 0.0
    external_wrench_end: float = 0.0

    def validate(self):
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"faults.seed must be a non-negative integer, got {self.seed!r}")
        for name, size in (("wrist_noise_sigma", 12), ("wrist_bias", 12), ("wrist_drift", 12),
                           ("object_com_error", 3), ("external_wrench", 6)):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (size,) or not np.all(np.isfinite(v)):
                raise ValueError(f"faults.{name} must be {size} finite numbers, got {getattr(self, name)}")
        for name in ("wrist_noise_sigma",):
            if np.any(np.asarray(getattr(self, name)) < 0):
                raise ValueError(f"faults.{name} must be non-negative, got {getattr(self, name)}")
        for name in ("wrist_delay_steps", "actuation_delay_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 1000:
                raise ValueError(f"faults.{name} must be an integer in [0, 1000], got {v!r}")
        for name in ("joint_position_noise_sigma", "joint_velocity_noise_sigma", "external_wrench_start",
                     "external_wrench_end"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"faults.{name} must be a non-negative number, got {v}")
        if not (math.isfinite(self.wrist_dropout_probability) and 0 <= self.wrist_dropout_probability < 1):
            raise ValueError(f"faults.wrist_dropout_probability must lie in [0, 1), got "
                             f"{self.wrist_dropout_probability}")
        for name in ("torque_limit_scale", "object_inertia_factor"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"faults.{name} must be a positive number, got {v}")
        if self.external_wrench_end < self.external_wrench_start:
            raise ValueError(f"faults.external_wrench_end ({self.external_wrench_end}) precedes "
                             f"external_wrench_start ({self.external_wrench_start})")
        return self

    def wrist_active(self) -> bool:
        return bool(np.any(self.wrist_noise_sigma) or np.any(self.wrist_bias) or np.any(self.wrist_drift)
                    or self.wrist_delay_steps or self.wrist_dropout_probability)

    def joints_active(self) -> bool:
        return bool(self.joint_position_noise_sigma or self.joint_velocity_noise_sigma)

    def external_wrench_active(self) -> bool:
        return bool(np.any(self.external_wrench)) and self.external_wrench_end > self.external_wrench_start


def tick_noise(seed: int, stream: int, k: int, n: int) -> tuple[np.ndarray, float]:
    """(n standard normal samples, one uniform sample in [0, 1)) of tick k: a pure
    function of (seed, stream, k) (module docstring)."""
    block = _noise_block(seed, stream, k // _BLOCK, n)
    return block[0][k % _BLOCK], float(block[1][k % _BLOCK])


_CACHE: dict = {}


def _noise_block(seed, stream, b, n):
    key = (seed, stream, b, n)
    block = _CACHE.get(key)
    if block is None:
        rng = np.random.default_rng((seed, stream, b))
        block = (rng.standard_normal((_BLOCK, n)), rng.random(_BLOCK))
        if len(_CACHE) > 64:
            _CACHE.clear()
        _CACHE[key] = block
    return block


class SignalFault(WitnessFreeLeafSystem):
    """y = u[k - d] + bias + drift t + sigma * n[k], or, on a dropped tick, the
    previous tick's y (the reading held).  n[k] is standard normal from
    `tick_noise(seed, stream, k)`, k = round(t / period).

    .. pydrake_system::

        name: SignalFault
        input_ports:
        - u
        output_ports:
        - y

    u (in), y (out): `size` numbers, in the units of the signal faulted.  With
    delay_steps > 0 or dropout_probability > 0 the system keeps [buffer of the
    last d inputs; last output] as discrete state, advanced by a periodic
    unrestricted update at `period` (module docstring, timing)."""

    def __init__(self, size, period, *, sigma=None, bias=None, drift=None, delay_steps=0, dropout_probability=0.0,
                 seed=0, stream=0):
        super().__init__()
        self._n = int(size)
        vec = lambda v: np.zeros(self._n) if v is None else np.asarray(v, dtype=float).reshape(self._n)  # noqa: E731
        self._sigma, self._bias, self._drift = vec(sigma), vec(bias), vec(drift)
        self._d = int(delay_steps)
        self._p = float(dropout_probability)
        self._period = float(period)
        self._seed, self._stream = int(seed), int(stream)
        self._noisy = bool(np.any(self._sigma)) or self._p > 0
        self._u = self.DeclareVectorInputPort("u", self._n)
        self._xd = None
        if self._d > 0 or self._p > 0:
            self._xd = self.DeclareDiscreteState(BasicVector(np.zeros((self._d + 1) * self._n)))
            self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._advance)
        self.DeclareVectorOutputPort("y", self._n, self._calc_y)

    def get_u_input_port(self):
        return self.GetInputPort("u")

    def get_y_output_port(self):
        return self.GetOutputPort("y")

    def _tick(self, t):
        return int(round(t / self._period))

    def _calc(self, context):
        t = context.get_time()
        x = None if self._xd is None else context.get_discrete_state(self._xd).get_value()
        n, u_k = (None, 1.0)
        if self._noisy:
            n, u_k = tick_noise(self._seed, self._stream, self._tick(t), self._n)
        if self._p > 0 and u_k < self._p and t > 0:
            return x[self._d * self._n:].copy()  # dropped: the previous output held
        u = self._u.Eval(context) if self._d == 0 else x[(self._d - 1) * self._n:self._d * self._n]
        y = u + self._bias + self._drift * t
        if n is not None:
            y = y + self._sigma * n
        return y

    def _calc_y(self, context, output):
        output.SetFromVector(self._calc(context))

    def _advance(self, context, state):
        x = context.get_discrete_state(self._xd).get_value()
        new = np.empty_like(x)
        nd = self._d * self._n
        if self._d > 0:
            new[:self._n] = self._u.Eval(context)
            new[self._n:nd] = x[:nd - self._n]
        new[nd:] = self._calc(context)
        state.get_mutable_discrete_state(self._xd).SetFromVector(new)


class ExternalWrenchSource(WitnessFreeLeafSystem):
    """An external wrench [f; mu] (world) on one body at a point of it, over [start, end).

    .. pydrake_system::

        name: ExternalWrenchSource
        output_ports:
        - spatial_forces

    spatial_forces (out): list[ExternallyAppliedSpatialForce] for the plant's
    "applied_spatial_force" input (empty outside the window)."""

    def __init__(self, body_index, p_BoBq_B, wrench, start, end):
        super().__init__()
        w = np.asarray(wrench, dtype=float)
        force = ExternallyAppliedSpatialForce()
        force.body_index = body_index
        force.p_BoBq_B = np.asarray(p_BoBq_B, dtype=float)
        force.F_Bq_W = SpatialForce(tau=w[3:], f=w[:3])
        self._force, self._start, self._end = force, float(start), float(end)
        self.DeclareAbstractOutputPort("spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
                                       self._calc)

    def get_spatial_forces_output_port(self):
        return self.GetOutputPort("spatial_forces")

    def _calc(self, context, output):
        t = context.get_time()
        output.set_value([self._force] if self._start <= t < self._end else [])


def faulty_object_estimate(station, config: FaultConfig) -> ObjectEstimate:
    """The controller's object estimate with the centre-of-mass error (O is
    aligned with grasp frame 1, so the error adds to p_G1Ocm_G1 as it is).  The
    inertia factor has no field to act on: ObjectEstimate holds no inertia."""
    exact = object_estimate_from_station(station)
    R_G1O = station.X_OT1.rotation().inverse().matrix()  # the controller's frame 1: task frame T1
    return ObjectEstimate(exact.mass, exact.p_G1Ocm_G1 + R_G1O @ np.asarray(config.object_com_error, dtype=float))


@dataclass
class Faults:
    """The fault systems added (None where absent) and the ports the loop uses instead of the station's."""

    config: FaultConfig
    station: object  # StationParts
    wrist: SignalFault | None = None
    joints: SignalFault | None = None
    actuation_delay: SignalFault | None = None
    torque_limit: Saturation | None = None
    external_wrench: ExternalWrenchSource | None = None
    state_source: OutputPort | None = None  # what the controller's "state" reads
    h_source: OutputPort | None = None  # what the controller's "h" reads
    actuation_sink: InputPort | None = None  # what the controller's "actuation" feeds

    def systems(self) -> dict:
        names = ("wrist", "joints", "actuation_delay", "torque_limit", "external_wrench")
        return {n: getattr(self, n) for n in names if getattr(self, n) is not None}

    def connect(self, builder) -> None:
        """Connects the station (now in `builder`) to the fault systems."""
        st = self.station
        if self.wrist is not None:
            builder.Connect(st.get_h_output_port(), self.wrist.get_u_input_port())
        if self.joints is not None:
            builder.Connect(st.get_state_output_port(), self.joints.get_u_input_port())
        last = self.torque_limit if self.torque_limit is not None else self.actuation_delay
        if self.torque_limit is not None and self.actuation_delay is not None:
            builder.Connect(self.actuation_delay.get_y_output_port(), self.torque_limit.get_input_port())
        if last is not None:
            builder.Connect(last.get_output_port(0), st.get_actuation_input_port())
        if self.external_wrench is not None:
            builder.Connect(self.external_wrench.get_spatial_forces_output_port(),
                            st.get_applied_spatial_force_input_port())


def AddFaults(builder, station, config: FaultConfig, period: float) -> Faults:
    """Adds the fault systems of `config` (none for a fault-free config) to `builder`
    (module docstring); the sizes come from the station's ports."""
    config.validate()
    faults = Faults(config=config, station=station)
    n_h, n_x = station.get_h_output_port().size(), station.get_state_output_port().size()
    n_u = station.get_actuation_input_port().size()
    seed = config.seed

    def add(name, system):
        builder.AddSystem(system)
        system.set_name(name)
        return system

    if config.wrist_active():
        faults.wrist = add("wrist_fault", SignalFault(
            n_h, period, sigma=config.wrist_noise_sigma, bias=config.wrist_bias, drift=config.wrist_drift,
            delay_steps=config.wrist_delay_steps, dropout_probability=config.wrist_dropout_probability,
            seed=seed, stream=1))
        faults.h_source = faults.wrist.get_y_output_port()
    if config.joints_active():
        nq = n_x // 2
        sigma = np.r_[np.full(nq, config.joint_position_noise_sigma),
                      np.full(n_x - nq, config.joint_velocity_noise_sigma)]
        faults.joints = add("joint_fault", SignalFault(n_x, period, sigma=sigma, seed=seed, stream=2))
        faults.state_source = faults.joints.get_y_output_port()
    if config.actuation_delay_steps:
        faults.actuation_delay = add("actuation_delay", SignalFault(
            n_u, period, delay_steps=config.actuation_delay_steps, seed=seed, stream=3))
        faults.actuation_sink = faults.actuation_delay.get_u_input_port()
    if config.torque_limit_scale != 1.0:
        limits = config.torque_limit_scale * np.asarray(station.control_model.effort_limits, dtype=float)
        faults.torque_limit = add("torque_limit", Saturation(-limits, limits))
        if faults.actuation_sink is None:
            faults.actuation_sink = faults.torque_limit.get_input_port()
    if config.external_wrench_active():
        obj = station.config.object
        faults.external_wrench = add("external_wrench", ExternalWrenchSource(
            station.object_body.index(), obj.p_OoOcm_O, config.external_wrench,
            config.external_wrench_start, config.external_wrench_end))
    return faults


def AddDualArmLoopWithFaults(builder, station, controller_config, set_point: SetPoint, faults_config: FaultConfig,
                             **loop_kwargs):
    """AddFaults, then AddDualArmLoop reading through them, then the station's
    connections: (DualArmLoop, Faults).  The object estimate carries the
    centre-of-mass error unless `object_estimate` is given."""
    faults = AddFaults(builder, station, faults_config, station.plant.time_step())
    if np.any(faults_config.object_com_error) and loop_kwargs.get("object_estimate") is None:
        loop_kwargs["object_estimate"] = faulty_object_estimate(station, faults_config)
    loop = AddDualArmLoop(builder, station, controller_config, set_point, state_source=faults.state_source,
                          h_source=faults.h_source, actuation_sink=faults.actuation_sink, **loop_kwargs)
    faults.connect(builder)
    return loop, faults
