"""The Lyapunov function of the joint controllers (method.md section 6).

  V = 1/2 qdot^T M qdot + 1/2 v_o^T M_o v_o + 1/2 q~^T Kp q~               (3.44)
  dV/dt = -qdot^T Kd qdot                                                   (3.48)

for a constant q_d, along motions that respect the closed chain, with the
commanded torques applied (no saturation).  q~ = q_d - q.

The station's plant holds the object welded to hand 1 by a WeldJoint, so its
14x14 mass matrix M_full already contains the object's inertia:
1/2 qdot^T M_full qdot = 1/2 qdot^T M qdot + 1/2 v_o^T M_o v_o, the kinetic
energy of arms (with the rotors' reflected inertia, as in the mass matrix) and
object.  V therefore needs no separate object term.

With gravity estimates in the controller (g^_o = object_mass_factor m g at the
estimated centre of mass, g^ = arm_gravity_factor g), (3.48) holds for

  V_o = V + U_o(q) - U^_o(q) + (1 - arm_gravity_factor) U_arms(q)        (3.56)

where U_o = -m g_vec . p_o (the object's potential, true mass and centre of
mass), U^_o = -m^ g_vec . p^_o with p^_o = p_1 + R_1 p_G1Ocm_G1 (the
controller's estimate; along closed-chain motion dU^_o/dt = qdot^T J^T W# g^_o),
and U_arms the arms' gravitational potential (the analogous correction for
g^ = arm_gravity_factor g, dU_arms/dt = qdot^T g).  With exact estimates
V_o = V + const.

LyapunovMonitor ports:
  input  "state"        plant state [q; v] (28)
  input  "q_d"          desired joint positions (14), held constant for (3.48)
  output "V"            (1) V of (3.44)
  output "dissipation"  (1) qdot^T Kd qdot
  output "V_o"          (1) V_o of (3.56); only when an object estimate is given

Offline: `lyapunov_from_log` evaluates the same quantities on logged states,
`power_balance` compares the finite-difference dV/dt with the dissipation.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from dualarm_drake.station.scene import ARM_NAMES, GRASP_FRAME


def _gains(kp, kd):
    kp = np.asarray(kp, dtype=float)
    kd = np.asarray(kd, dtype=float)
    for name, k in (("kp", kp), ("kd", kd)):
        if k.shape != (14,) or not np.all(np.isfinite(k)) or np.any(k < 0):
            raise ValueError(f"{name} must be 14 non-negative numbers, got {k}")
    return kp, kd


class GravityCorrection:
    """U_o - U^_o + (1 - arm_gravity_factor) U_arms of (3.56) on a station plant."""

    def __init__(self, station_plant, object_estimate, object_mass_factor=1.0, arm_gravity_factor=1.0,
                 object_body_name="object"):
        if not station_plant.HasBodyNamed(object_body_name):
            raise ValueError(f"object_body_name: the station plant has no body named '{object_body_name}'")
        p = np.asarray(object_estimate.p_G1Ocm_G1, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"object_estimate.p_G1Ocm_G1 must be 3 finite numbers, got {object_estimate.p_G1Ocm_G1}")
        for name, v in (("object_estimate.mass", object_estimate.mass), ("object_mass_factor", object_mass_factor),
                        ("arm_gravity_factor", arm_gravity_factor)):
            if not np.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
        self._plant = station_plant
        self._body = station_plant.GetBodyByName(object_body_name)
        self._G1 = station_plant.GetFrameByName(GRASP_FRAME, station_plant.GetModelInstanceByName(ARM_NAMES[0]))
        self._p_G1Ocm_G1 = p
        self._m_hat = object_mass_factor * object_estimate.mass
        self._arm_factor = arm_gravity_factor
        self._g_vec = np.asarray(station_plant.gravity_field().gravity_vector(), dtype=float)

    def __call__(self, plant_context) -> float:
        plant = self._plant
        X_WB = plant.EvalBodyPoseInWorld(plant_context, self._body)
        m = self._body.get_mass(plant_context)
        p_Wcm = X_WB @ self._body.CalcCenterOfMassInBodyFrame(plant_context)
        U_o = -m * self._g_vec @ p_Wcm
        X_WG1 = plant.CalcRelativeTransform(plant_context, plant.world_frame(), self._G1)
        U_o_hat = -self._m_hat * self._g_vec @ (X_WG1 @ self._p_G1Ocm_G1)
        # Everything but the object's gravity potential is the arms' (the station has no springs).
        U_arms = plant.CalcPotentialEnergy(plant_context) - U_o
        return U_o - U_o_hat + (1.0 - self._arm_factor) * U_arms


def lyapunov_terms(plant, plant_context, kp, kd, q_d, correction=None):
    """(V, dissipation, V_o or None) at the state held in `plant_context`."""
    q = plant.GetPositions(plant_context)
    v = plant.GetVelocities(plant_context)
    q_tilde = np.asarray(q_d, dtype=float) - q
    M = plant.CalcMassMatrix(plant_context)  # includes the object (weld joint) and the rotors
    V = 0.5 * v @ M @ v + 0.5 * q_tilde @ (kp * q_tilde)  # (3.44)
    D = v @ (kd * v)  # (3.48)
    V_o = None if correction is None else V + correction(plant_context)  # (3.56)
    return V, D, V_o


class _Scratch:
    def __init__(self, plant_context):
        self.plant_context = plant_context
        self.values = np.zeros(3)


class LyapunovMonitor(LeafSystem):
    """V of (3.44), the dissipation qdot^T Kd qdot, and optionally V_o of (3.56)
    (see the module docstring for the ports).

    station_plant: the station's MultibodyPlant (with the object).
    object_estimate: the controller's ObjectEstimate (mass, p_G1Ocm_G1); with
      object_mass_factor and arm_gravity_factor as in the ControllerConfig it
      enables the output "V_o".
    """

    def __init__(self, station_plant, kp, kd, object_estimate=None, object_mass_factor=1.0,
                 arm_gravity_factor=1.0, object_body_name="object"):
        super().__init__()
        if station_plant.num_positions() != 14 or station_plant.num_velocities() != 14:
            raise ValueError("station_plant must have 14 positions and 14 velocities (the two arms)")
        self._plant = station_plant
        self._kp, self._kd = _gains(kp, kd)
        self._correction = None
        if object_estimate is not None:
            self._correction = GravityCorrection(
                station_plant, object_estimate, object_mass_factor, arm_gravity_factor, object_body_name)
        self._state = self.DeclareVectorInputPort("state", 28)
        self._q_d = self.DeclareVectorInputPort("q_d", 14)
        self._values = self.DeclareCacheEntry(
            description="V, dissipation, V_o",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_Scratch(station_plant.CreateDefaultContext())),
                calc=self._calc,
            ),
            prerequisites_of_calc={self._state.ticket(), self._q_d.ticket()},
        )
        self.DeclareVectorOutputPort("V", 1, lambda c, out: out.SetAtIndex(0, self._eval(c)[0]))
        self.DeclareVectorOutputPort("dissipation", 1, lambda c, out: out.SetAtIndex(0, self._eval(c)[1]))
        if self._correction is not None:
            self.DeclareVectorOutputPort("V_o", 1, lambda c, out: out.SetAtIndex(0, self._eval(c)[2]))

    @classmethod
    def ForController(cls, station_plant, config, object_estimate=None):
        """A monitor with the gains and gravity factors of a ControllerConfig."""
        return cls(station_plant, config.kp, config.kd, object_estimate, config.object_mass_factor,
                   config.arm_gravity_factor)

    # Port accessors (Drake's style), so wiring code names no port by string or index.
    def get_state_input_port(self):
        return self.GetInputPort("state")

    def get_q_d_input_port(self):
        return self.GetInputPort("q_d")

    def get_V_output_port(self):
        return self.GetOutputPort("V")

    def get_dissipation_output_port(self):
        return self.GetOutputPort("dissipation")

    def get_V_o_output_port(self):
        """V_o of (3.56); only with an object estimate (see the constructor)."""
        return self.GetOutputPort("V_o")

    def _calc(self, context, value):
        scratch = value.get_mutable_value()
        self._plant.SetPositionsAndVelocities(scratch.plant_context, self._state.Eval(context))
        V, D, V_o = lyapunov_terms(self._plant, scratch.plant_context, self._kp, self._kd,
                                   self._q_d.Eval(context), self._correction)
        scratch.values = np.array([V, D, np.nan if V_o is None else V_o])

    def _eval(self, context):
        return self._values.Eval(context).values


def AddLyapunovMonitor(builder, station_plant, config, object_estimate=None, station=None, q_d_source=None,
                       name="lyapunov_monitor") -> LyapunovMonitor:
    """Adds a LyapunovMonitor built from a ControllerConfig; connects the
    station's "state" and `q_d_source` (an output port) when given."""
    monitor = builder.AddSystem(LyapunovMonitor.ForController(station_plant, config, object_estimate))
    monitor.set_name(name)
    if station is not None:
        builder.Connect(station.GetOutputPort("state"), monitor.GetInputPort("state"))
    if q_d_source is not None:
        builder.Connect(q_d_source, monitor.GetInputPort("q_d"))
    return monitor


@dataclass
class LyapunovLog:
    V: np.ndarray  # (N,)
    dissipation: np.ndarray  # (N,)
    V_o: np.ndarray | None  # (N,) or None


def lyapunov_from_log(station_plant, kp, kd, x, q_d, object_estimate=None, object_mass_factor=1.0,
                      arm_gravity_factor=1.0) -> LyapunovLog:
    """V, dissipation (and V_o) along a log.

    x: (N, 28) plant states [q; v]; q_d: (14,) or (N, 14).  The other
    arguments are those of LyapunovMonitor."""
    kp, kd = _gains(kp, kd)
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] != 28:
        raise ValueError(f"x must have shape (N, 28), got {x.shape}")
    q_d = np.asarray(q_d, dtype=float)
    q_d = np.broadcast_to(q_d, (len(x), 14)) if q_d.shape == (14,) else q_d
    if q_d.shape != (len(x), 14):
        raise ValueError(f"q_d must have shape (14,) or ({len(x)}, 14), got {q_d.shape}")
    correction = None
    if object_estimate is not None:
        correction = GravityCorrection(station_plant, object_estimate, object_mass_factor, arm_gravity_factor)
    ctx = station_plant.CreateDefaultContext()
    out = np.empty((len(x), 3))
    for k, (xk, qdk) in enumerate(zip(x, q_d)):
        station_plant.SetPositionsAndVelocities(ctx, xk)
        V, D, V_o = lyapunov_terms(station_plant, ctx, kp, kd, qdk, correction)
        out[k] = V, D, np.nan if V_o is None else V_o
    return LyapunovLog(out[:, 0], out[:, 1], None if correction is None else out[:, 2])


@dataclass
class PowerBalance:
    dVdt: np.ndarray  # (N-1,) finite differences (V[k+1] - V[k]) / (t[k+1] - t[k])
    dissipation_mid: np.ndarray  # (N-1,) (D[k] + D[k+1]) / 2
    residual: np.ndarray  # dVdt + dissipation_mid (0 when (3.48) holds)
    worst_relative: float  # max |residual| / max D
    max_increase: float  # max(V[k+1] - V[k], 0)
    max_increase_relative: float  # max_increase / (V[0] - V[-1]) (or / V[0] if V did not fall)


def power_balance(t, V, dissipation) -> PowerBalance:
    """Checks dV/dt = -qdot^T Kd qdot (3.48) on logs sampled at times t."""
    t, V, D = (np.asarray(a, dtype=float) for a in (t, V, dissipation))
    if not (t.ndim == V.ndim == D.ndim == 1 and len(t) == len(V) == len(D) >= 2):
        raise ValueError("t, V and dissipation must be 1-d arrays of one length >= 2")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise ValueError("t must be strictly increasing")
    dVdt = np.diff(V) / dt
    D_mid = 0.5 * (D[1:] + D[:-1])
    residual = dVdt + D_mid
    peak = D.max()
    inc = float(max(np.diff(V).max(), 0.0))
    drop = V[0] - V[-1]
    return PowerBalance(
        dVdt, D_mid, residual,
        float(np.abs(residual).max() / peak) if peak > 0 else float(np.abs(residual).max()),
        inc, inc / (drop if drop > 0 else abs(V[0]) or 1.0),
    )
