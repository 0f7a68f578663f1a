"""Identifying the held object's ten inertial parameters from the wrist wrenches.

What a real controller has: the hand wrenches h and the measured joints
[q; v].  From the control model (the arms only) the controller's frame 1,
task frame T1 (the model's G1: the grasp frame unless the scenario gives or
the station chooses task frames), which is fixed to the object, gives the
object's pose X_WG1 and twist V_WG1; the resultant of the hands on the object
about T1's origin p_1 is W h (3.31, `math.grasp.W_times` with p_o = p_1).
Newton-Euler about p_1 in T1 (math/inertial.py) makes it linear in
theta = [m, m c, I_T1] (c = p_T1Ocm_T1).  Every theta here, the prior and the
estimate, is in T1 about p_1; `theta_in_T1` and `values_in_object_frame` map
between it and the object frame O (through X_OT1).

  y_k = [R^T f; R^T n] = Y(omega, alpha, a - g) theta

Which step.  The station's h of tick k is the wrench of the plant's step from
x_{k-1} to x_k (station/wrench_sensor.py), so it is paired with the
kinematics at x_{k-1} and the accelerations of that step, differenced from
the measured twists: a = (v_k - v_{k-1}) / dt, alpha likewise (no
accelerometer).  Both sides then pass the same first-order low-pass filter
(cutoff `cutoff_hz`), which keeps y = Y theta exact for a constant theta and
takes the noise of differencing and of the sensor out.

Estimator: weighted recursive least squares in information form (the
information matrix A = sum Y^T Y, the vector b = sum Y^T y, rows weighted by
1/force_sigma and 1/torque_sigma, optional exponential forgetting with time
constant `memory`), started from the scenario's values theta_0 as a prior of
information A_0 = diag(1/sigma_0^2) (sigma_0 from the object's given mass and
size).  Estimate theta = (A_0 + A)^-1 (A_0 theta_0 + b), covariance
P = s^2 kappa (A_0 + A)^-1 with kappa = (2 - beta)/beta the variance
inflation of the filter's correlated samples (beta its gain per tick) and
s^2 the residual's chi^2 per degree of freedom, at least 1/kappa: white
noise of the stated sigmas leaves the filtered residual a variance of
beta/(2 - beta) per weighted row, so the floor is P = (A_0 + A)^-1, the
stated noise, and more noise scales P by its variance.
Kubus, Kroger and Wahl's RTLS also models the regressor's noise; here the
regressor comes from the measured joints, whose noise the filter averages.

Excitation per parameter: sigma_0_i / sqrt(P_ii), how many times the data
shrank the prior's uncertainty (under the stated noise, or the residual's
when that is larger: noisier data tell less); a parameter is known when that ratio
reaches `known_ratio` (at rest: m and the two components of m c across
gravity).  The estimate is made physically consistent by
`math.inertial.project_consistent` (Wensing, Kim and Slotine's pseudo-inertia
J > 0), and "projected" says when it was.
"""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, ValueProducer

from dualarm_drake.framework.leaf_system import WitnessFreeLeafSystem
from dualarm_drake.math.compiled import compiled
from dualarm_drake.math.grasp import W_times
from dualarm_drake.math.inertial import N_PARAMETERS, body_from_theta, inertia_entries, project_consistent, regressor
from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.station import object_spatial_inertia


@dataclass
class IdentificationConfig:
    """The object identifier's settings (module docstring)."""

    cutoff_hz: float = 20.0  # low-pass of both sides of y = Y theta (Hz)
    memory: float | None = None  # forgetting time constant (s); None: never forget
    force_sigma: float = 0.5  # the wrist's force noise (N), the weight of the force rows
    torque_sigma: float = 0.05  # its torque noise (N m), the weight of the moment rows
    known_ratio: float = 100.0  # a parameter is known once its prior sigma / posterior sigma reaches this
    start: float = 0.002  # samples before this time (s) are ignored (the sensor reads zero before a step)

    def validate(self, period: float):
        for name in ("cutoff_hz", "force_sigma", "torque_sigma", "known_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"identification.{name} must be a positive number, got {v!r}")
        if self.cutoff_hz >= 0.5 / period:
            raise ValueError(f"identification.cutoff_hz ({self.cutoff_hz}) must lie below the Nyquist "
                             f"frequency of the control rate ({0.5 / period} Hz)")
        if self.memory is not None and not (math.isfinite(self.memory) and self.memory > 10 * period):
            raise ValueError(f"identification.memory must be None or more than ten periods, got {self.memory!r}")
        if not (math.isfinite(self.start) and self.start >= 0):
            raise ValueError(f"identification.start must be a non-negative number, got {self.start!r}")
        return self


# Discrete state layout: A (10x10), b, [sum w y.y, rows, samples], filtered Y (6x10) and y,
# the previous tick's R_WG1 (9), p_1, p_2, V_WG1 ([v; w], 6).
# (integer bounds: the compiled step indexes with them)
_A0, _A1, _B0, _B1 = 0, 100, 100, 110
_YY, _ROWS, _SAMPLES = 110, 111, 112
_YF0, _YF1, _Y0, _Y1 = 113, 173, 173, 179
_R0, _R1, _P10, _P11, _P20, _P21, _V0, _V1 = 179, 188, 188, 191, 191, 194, 194, 200
STATE_SIZE = 200


@compiled
def identification_step(x, R, p1, p2, V, h, g_W, dt, beta, lam, w_force, w_torque, accumulate):
    """One tick of the estimator on its state x (in place; module docstring): the
    sample of the step from the stored previous kinematics to R, p1, p2, V
    (= R_WG1, p_1, p_2, [v; w] of G1 in W) with the wrench h (12) of that step."""
    if accumulate and x[_SAMPLES] > 0:
        R0 = x[_R0:_R1].copy().reshape(3, 3)
        V0 = x[_V0:_V1].copy()
        h_P = W_times(x[_P10:_P11].copy(), x[_P20:_P21].copy(), x[_P10:_P11].copy(), h)  # about p_1 (3.31)
        Rt = R0.T.copy()
        omega = Rt @ V0[3:6]
        alpha = Rt @ ((V[3:6] - V0[3:6]) / dt)
        a_minus_g = Rt @ ((V[0:3] - V0[0:3]) / dt - g_W)
        Y = regressor(omega, alpha, a_minus_g)
        y = np.concatenate((Rt @ h_P[0:3], Rt @ h_P[3:6]))
        Y[0:3] *= w_force
        Y[3:6] *= w_torque
        y[0:3] *= w_force
        y[3:6] *= w_torque
        Yf = x[_YF0:_YF1].copy().reshape(6, 10)
        yf = x[_Y0:_Y1].copy()
        if x[_SAMPLES] == 1:  # the filter starts at the first sample
            Yf, yf = Y, y
        else:
            Yf = Yf + beta * (Y - Yf)
            yf = yf + beta * (y - yf)
        x[_A0:_A1] = lam * x[_A0:_A1] + (Yf.T @ Yf).ravel()
        x[_B0:_B1] = lam * x[_B0:_B1] + Yf.T @ yf
        x[_YY] = lam * x[_YY] + yf @ yf
        x[_ROWS] = lam * x[_ROWS] + 6.0
        x[_YF0:_YF1] = Yf.ravel()
        x[_Y0:_Y1] = yf
    x[_R0:_R1] = R.ravel()
    x[_P10:_P11] = p1
    x[_P20:_P21] = p2
    x[_V0:_V1] = V
    if accumulate:
        x[_SAMPLES] += 1.0


@dataclass
class ObjectIdentification:
    """The estimate in a state of the identifier (frame T1, about p_1; module docstring).

    theta: the physically consistent estimate (10, math.inertial's order);
    theta_raw: the least-squares one before the projection; std: standard
    deviations (10) and the covariance (10x10); excitation: prior sigma / posterior sigma per parameter;
    known: excitation >= known_ratio; condition: the condition number of the
    information matrix scaled by the prior's sigmas; projected: the projection
    changed theta_raw; samples: ticks used."""

    theta: np.ndarray
    theta_raw: np.ndarray
    std: np.ndarray
    covariance: np.ndarray
    excitation: np.ndarray
    known: np.ndarray
    condition: float
    projected: bool
    samples: int

    def vector(self) -> np.ndarray:
        """[theta; std; excitation; known; condition, projected, samples] (43), the "estimate" output."""
        return np.concatenate((self.theta, self.std, self.excitation, self.known.astype(float),
                               [self.condition, float(self.projected), float(self.samples)]))


ESTIMATE_SIZE = 4 * N_PARAMETERS + 3
_KNOWN = slice(3 * N_PARAMETERS, 4 * N_PARAMETERS)  # the known flags in the estimate vector


def identified_object(estimate) -> tuple[float, np.ndarray] | None:
    """(m, c = p_G1Ocm_G1) of an "estimate" vector (`ObjectIdentification.vector`) when its
    known flags say the mass and at least two components of m c are known (at rest: the
    two across gravity, all that the object's weight about the grasp points depends on),
    else None."""
    known = np.asarray(estimate[_KNOWN]) != 0.0
    mass = float(estimate[0])
    if not (known[0] and np.count_nonzero(known[1:4]) >= 2 and mass > 0.0):
        return None
    return mass, np.asarray(estimate[1:4], dtype=float) / mass


class _Scratch:
    __slots__ = ("plant_context",)

    def __init__(self, plant_context):
        self.plant_context = plant_context


class ObjectIdentifier(WitnessFreeLeafSystem):
    """The object's inertial parameters from h and [q; v] (module docstring).

    .. pydrake_system::

        name: ObjectIdentifier
        input_ports:
        - h
        - state
        output_ports:
        - estimate

    h (12, W, N and N m): the hand wrenches on the object at the grasp points;
    state (2n): the measured [q; v]; estimate (43): `ObjectIdentification.vector`.
    theta_0 (10): the prior (the scenario's values, frame T1 about p_1);
    sigma_0 (10): its standard deviations."""

    def __init__(self, control_model: ControlModel, config: IdentificationConfig, period: float, theta_0, sigma_0):
        super().__init__()
        self._config = config.validate(period)
        self._theta_0 = np.asarray(theta_0, dtype=float)
        self._sigma_0 = np.asarray(sigma_0, dtype=float)
        if self._theta_0.shape != (N_PARAMETERS,) or not np.all(np.isfinite(self._theta_0)):
            raise ValueError(f"theta_0 must be {N_PARAMETERS} finite numbers, got {theta_0!r}")
        if self._sigma_0.shape != (N_PARAMETERS,) or not np.all(self._sigma_0 > 0):
            raise ValueError(f"sigma_0 must be {N_PARAMETERS} positive numbers, got {sigma_0!r}")
        self._period = period
        self._beta = 1.0 - math.exp(-2.0 * math.pi * config.cutoff_hz * period)
        self._lam = 1.0 if config.memory is None else math.exp(-period / config.memory)
        self._model = control_model
        self._plant = control_model.plant
        self._G1, self._G2 = control_model.G1, control_model.G2
        self._n = control_model.nq
        self._g_W = np.array(self._plant.gravity_field().gravity_vector(), dtype=float)
        self._h = self.DeclareVectorInputPort("h", 12)
        self._state = self.DeclareVectorInputPort("state", 2 * self._n)
        self._xd = self.DeclareDiscreteState(BasicVector(np.zeros(STATE_SIZE)))
        self._xd_i = int(self._xd)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self._scratch = self.DeclareCacheEntry(  # storage only: a plant context per system context
            description="identifier scratch",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_Scratch(self._plant.CreateDefaultContext())),
                calc=lambda context, value: None),
            prerequisites_of_calc={self.nothing_ticket()},
        )
        self._estimate = self.DeclareCacheEntry(
            description="identified object",
            value_producer=ValueProducer(allocate=lambda: AbstractValue.Make(None), calc=self._calc_estimate),
            prerequisites_of_calc={self.xd_ticket()},
        )
        self.DeclareVectorOutputPort("estimate", ESTIMATE_SIZE,
                                     lambda c, out: out.SetFromVector(self._estimate.Eval(c).vector()),
                                     prerequisites_of_calc={self._estimate.ticket()})

    def get_h_input_port(self):
        return self.GetInputPort("h")

    def get_state_input_port(self):
        return self.GetInputPort("state")

    def get_estimate_output_port(self):
        return self.GetOutputPort("estimate")

    @property
    def config(self) -> IdentificationConfig:
        return self._config

    def identification(self, context) -> ObjectIdentification:
        """The estimate of this system's state in `context`."""
        return self._estimate.Eval(context)

    def _update(self, context, state):
        x = state.get_mutable_discrete_state(self._xd_i).get_mutable_value()
        plant_context = self._scratch.Eval(context).plant_context
        self._plant.SetPositionsAndVelocities(plant_context, self._state.Eval(context))
        X_WG1 = self._G1.CalcPoseInWorld(plant_context)
        V_WG1 = self._G1.CalcSpatialVelocityInWorld(plant_context)
        V = np.concatenate((V_WG1.translational(), V_WG1.rotational()))
        identification_step(x, X_WG1.rotation().matrix(), X_WG1.translation(),
                            self._G2.CalcPoseInWorld(plant_context).translation(), V, self._h.Eval(context),
                            self._g_W, self._period, self._beta, self._lam, 1.0 / self._config.force_sigma,
                            1.0 / self._config.torque_sigma, context.get_time() >= self._config.start - 1e-12)

    def _calc_estimate(self, context, value):
        x = context.get_discrete_state(self._xd_i).get_value()
        value.set_value(estimate_from_information(
            x[_A0:_A1].reshape(10, 10), x[_B0:_B1], x[_YY], x[_ROWS], int(x[_SAMPLES]), self._theta_0,
            self._sigma_0, self._beta, self._config.known_ratio))


def estimate_from_information(A, b, yy, rows, samples, theta_0, sigma_0, beta, known_ratio) -> ObjectIdentification:
    """The estimate, its covariance and excitation from the accumulated information (module docstring)."""
    A0 = np.diag(1.0 / sigma_0**2)
    Lam = A0 + A
    Lam_inv = np.linalg.inv(Lam)
    theta_raw = Lam_inv @ (A0 @ theta_0 + b)
    dof = rows - N_PARAMETERS
    chi2 = max(yy - 2.0 * theta_raw @ b + theta_raw @ A @ theta_raw, 0.0)
    kappa = (2.0 - beta) / beta
    s2 = max(1.0 / kappa, chi2 / dof) if dof > 0 else 1.0 / kappa
    covariance = s2 * kappa * Lam_inv
    std = np.sqrt(np.diag(covariance))
    excitation = sigma_0 / std
    scaled = sigma_0[:, None] * A * sigma_0[None, :]
    eigenvalues = np.linalg.eigvalsh(0.5 * (scaled + scaled.T))
    condition = float(eigenvalues[-1] / eigenvalues[0]) if eigenvalues[0] > 0 else math.inf
    theta, projected = project_consistent(theta_raw)
    return ObjectIdentification(theta, theta_raw, std, covariance, excitation, excitation >= known_ratio, condition,
                                projected, samples)


def theta_in_T1(M_OOo_O, X_OT1) -> np.ndarray:
    """theta (frame T1, about its origin p_1) of a Drake SpatialInertia M_OOo_O (about the
    object origin Oo, in O), with task frame 1 at X_OT1 on the object."""
    M_OT1_T1 = M_OOo_O.Shift(X_OT1.translation()).ReExpress(X_OT1.rotation().inverse())
    I_T1 = M_OT1_T1.CalcRotationalInertia().CopyToFullMatrix3()
    mass, c = M_OT1_T1.get_mass(), M_OT1_T1.get_com()
    return np.concatenate(([mass], mass * c, inertia_entries(I_T1)))


def values_in_object_frame(theta, X_OT1) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, p_OoOcm_O, I_OcmOcm_O 3x3) of theta (T1, about p_1; task frame 1 at X_OT1 on
    the object): the scenario's fields.  The inverse of `theta_in_T1`."""
    mass, c_T1, I_cm_T1 = body_from_theta(theta)
    R_OT1 = X_OT1.rotation().matrix()
    return mass, X_OT1 @ c_T1, R_OT1 @ I_cm_T1 @ R_OT1.T


def _prior_sigma(obj, mass) -> np.ndarray:
    L = float(max(obj.size))
    return np.array([mass] + [mass * L] * 3 + [mass * L * L] * 6)


def controller_prior(parts, object_estimate, object_mass_factor: float) -> tuple[np.ndarray, np.ndarray]:
    """(theta_0, sigma_0) in the controller's frame 1 (task frame T1, about its origin): what the
    controller believes before identifying, m^ = object_mass_factor * object_estimate.mass at
    object_estimate.p_G1Ocm_G1 (the scenario's inertia about the COM), with the spreads of
    `station_prior` about m^."""
    mass, p_T1Ocm_T1 = object_estimate.checked()
    mass *= object_mass_factor
    if not (math.isfinite(mass) and mass > 0):
        raise ValueError(f"controller.object_model 'identified': the identifier's prior needs a positive object "
                         f"mass estimate (controller.object_mass_factor * mass = {mass!r})")
    X_OT1 = parts.X_OT1
    obj = dataclasses.replace(parts.config.object, mass=mass, p_OoOcm_O=list(X_OT1 @ p_T1Ocm_T1))
    return theta_in_T1(object_spatial_inertia(obj), X_OT1), _prior_sigma(obj, mass)


def station_prior(parts) -> tuple[np.ndarray, np.ndarray]:
    """(theta_0, sigma_0): the scenario's object (T1, about p_1: the identifier's frame) as
    the prior, with standard deviations m, m L, m L^2 (L the object's largest side): broad
    enough that the data, not the prior, decide every parameter they excite."""
    obj = parts.config.object
    return theta_in_T1(object_spatial_inertia(obj), parts.X_OT1), _prior_sigma(obj, float(obj.mass))
