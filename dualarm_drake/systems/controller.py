"""Joint-space control of the closed chain: PD (3.38), kinetostatic filtering (3.40) with the
redundant-arm null-space term, the internal-force loop (3.61) and an optional inertia feed-forward
(docs/method.md section 5; J = blockdiag(J_WG1, J_WG2), q~ = q_d - q).

  pd:        tau = Kp q~ + Kd (qdot_d - qdot) + g^(q) + J^T W# g^_o                       (3.38)
  filtered:  tau = J^T W# W (J^T)# Kp q~ + N Kp q~ + Kd (qdot_d - qdot) + g^ + J^T W# g^_o  (3.40)
             (N Kp q~ only on an arm with more than 6 joints; with filter_damping the damping
             passes through the same filter [extension])
  force loop (optional):  tau += J^T V (h_int,d + K_F (h_int,d - h_f) + K_I z)               (3.61)
  feed-forward (optional): tau += M(q) qddot_d + C(q, qdot_d) qdot_d,
             qddot_d = (qdot_d - qdot_d[k-1]) / T, qdot_d[k-1] from the input "qdot_d_previous"

(J^T)# is Euclidean or dynamically consistent, damped per arm below `sigma_threshold` like the
CLIK's J# (docs/method.md section 5, "Transpose inverses and null-space projectors"); g^ and g^_o are
the controller's gravity estimates (3.52), (3.59).  The torque is limited to the actuators' effort
limits ("actuation"; the law's own torque is "tau_commanded").

h_f = a h_f[k-1] + (1 - a) V# h (3.60) and the force-error integral z are discrete state, advanced by a
periodic unrestricted update at the plant's time step so that they sample the wrist reading at the same
instant as the plant's step (docs/method.md sections 5 "The internal-force loop", 7).  Until the first
update the reading is not a measurement: h_f holds `initial_h_int` (docs/method.md "First sample").

Object model.  With `object_model: identified` the controller reads the ObjectIdentifier's estimate
(input "object_estimate", systems.object_identification) and, at the ticks where the identifier knows
the mass and at least two components of m c (`identified_object`: at rest, the two across gravity,
all that J^T W# g^_o needs there: the third moves g^_o along its line of action, which changes no W#
solution), puts m^ = m and p_G1Ocm_G1 = c of the estimate into its law's g^_o and W# (3.38), (3.52);
at the other ticks the given ones.  The law's record is then the tick's own copy (per context).

The law itself is written once, in systems/controller_law.py; this system makes the Drake queries at
the measured q once per context change (one cache entry) and hands them to it.  The config classes
live in systems/controller_config.py and are importable from here.
"""

import copy
import typing

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.tree import JacobianWrtVariable, JointIndex, MultibodyForces
from pydrake.systems.framework import BasicVector, ValueProducer
from pydrake.systems.primitives import ConstantVectorSource, Multiplexer, ZeroOrderHold

from dualarm_drake.framework.leaf_system import WitnessFreeLeafSystem
from dualarm_drake.math.grasp import object_gravity_wrench
from dualarm_drake.station.control_model import ControlModel
from dualarm_drake.station.station import ObjectEstimate
from dualarm_drake.systems import controller_law
from dualarm_drake.systems.controller_config import MODES, NULL_SPACE, ControllerConfig, ForceLoopConfig
from dualarm_drake.systems.controller_law import (
    ControllerLaw,
    arm_sigma_mins,
    desired_acceleration,
    filtered_internal_force,
    internal_force_command,
)
from dualarm_drake.systems.object_identification import ESTIMATE_SIZE, identified_object

__all__ = ["MODES", "NULL_SPACE", "FORCE_LOOP_STATE_SIZE", "ControllerConfig", "ForceLoopConfig",
           "KinetostaticFilterController",
           "ObjectEstimate", "QdotDHistory", "AddQdotDHistory", "AddKinetostaticFilterController"]

# Layout of the force-loop discrete state.
_H_F_ROWS = slice(0, 6)
_Z_ROWS = slice(6, 12)
_PRIMED_ROW = 12
FORCE_LOOP_STATE_SIZE = 13


class KinetostaticFilterController(WitnessFreeLeafSystem):
    """PD / kinetostatic-filtering joint controller with an optional
    internal-force loop (the laws: see the module docstring).

    .. pydrake_system::

        name: KinetostaticFilterController
        input_ports:
        - state
        - q_d
        - qdot_d
        - h
        - qdot_d_previous
        - object_estimate
        output_ports:
        - actuation
        - tau_commanded
        - saturated
        - sigma_min
        - damped

    Ports (W = world frame; joints in the plant's order, arm 1 then arm 2):

    ============== ==== ==================================================== ===== ============
    name           size meaning                                              frame units
    ============== ==== ==================================================== ===== ============
    state (in)     2n   plant state [q; v]: joint positions, velocities       --    rad, rad/s
    q_d (in)       n    desired joint positions                              --    rad
    qdot_d (in)    n    desired joint velocities                             --    rad/s
    h (in)         12   measured hand wrenches [f1; mu1; f2; mu2] the hands  W     N, N m
                        exert on the object, at the grasp points; read only
                        by the force loop
    qdot_d_        n+1  [qdot_d at the previous tick (n); 1.0 once there is  --    rad/s, 1
    previous (in)       one, 0.0 before]: only with inertia_feedforward; the
                        CLIK's "qdot_d_previous", or a ZeroOrderHold of
                        [qdot_d; 1] at `period` (`AddQdotDHistory`)
    object_       43   the ObjectIdentifier's "estimate": only with         G1    kg, kg m
    estimate (in)       object_model "identified" (module docstring)
    actuation      n    joint torque applied: tau_commanded limited to the   --    N m
    (out)               effort limits
    tau_commanded  n    joint torque of the law, before limiting             --    N m
    (out)
    saturated      n    1.0 where |tau_commanded| > effort limit, else 0.0   --    1
    (out)
    sigma_min      2    sigma_min(J_WGi) of each arm's grasp Jacobian        --    -
    (out)               (smallest singular value, as sqrt(lambda_min(J_i
                        J_i^T)): rounding ~ sqrt(eps) sigma_max near 0)
    damped (out)   2    1.0 where the filtered law damps arm i's (J_i^T)#    --    -
                        (lambda_i > 0: sigma_min < sigma_threshold), else 0.0
    ============== ==== ==================================================== ===== ============
    """

    def __init__(self, control_model: ControlModel, config: ControllerConfig, object_estimate: ObjectEstimate,
                 time_step: float):
        super().__init__()
        if not (np.isfinite(time_step) and time_step > 0):
            raise ValueError(f"time_step: the plant's time step must be positive (a discrete plant), got {time_step}")
        self._dt = float(time_step)
        self._model = control_model
        n = self._n = control_model.nq  # n1 + n2
        # later edits of the caller's config do not leak in
        config = copy.deepcopy(config).validate(n)
        self._config = config
        mass, p_G1Ocm = object_estimate.checked()
        # g^_o (3.30), (3.52): up for a resting object.
        g_vec = np.asarray(control_model.plant.gravity_field().gravity_vector(), dtype=float)
        with np.errstate(over="ignore"):
            g_o_hat = object_gravity_wrench(config.object_mass_factor * mass, g_vec)
        if not np.all(np.isfinite(g_o_hat)):
            raise ValueError(f"controller.object_mass_factor: the object weight estimate factor * mass * g = "
                             f"{config.object_mass_factor:g} * {mass:g} kg * g overflows")
        loop = config.force_loop
        self._h_int_d = None if loop is None else np.asarray(loop.h_int_d, dtype=float)
        self._limits = np.asarray(control_model.effort_limits, dtype=float)
        self._law = ControllerLaw(
            kp=config.kp, kd=config.kd, p_G1Ocm_G1=p_G1Ocm, g_o_hat=g_o_hat,
            arm_gravity_factor=config.arm_gravity_factor, effort_limits=self._limits,
            filtered=config.mode == "filtered", projector=config.null_space_projector,
            filter_damping=config.filter_damping, feedforward=config.inertia_feedforward, period=self._dt,
            nq_arms=control_model.nq_arms, sigma_threshold=config.sigma_threshold, lambda_max=config.lambda_max,
        )
        self._dynamic = self._law.dynamically_consistent
        self._law_record = self._law.record  # joint_torque's constants
        self._g_vec = g_vec
        self._object_estimate = (self.DeclareVectorInputPort("object_estimate", ESTIMATE_SIZE)
                                 if config.object_model == "identified" else None)
        if self._dynamic:
            # The per-arm (J_i^T)# (controller_law.transpose_pinv_per_arm) needs M block-diagonal:
            # the arms share no body (structural, so one configuration tells).
            M = control_model.plant.CalcMassMatrix(control_model.CreateDefaultContext())
            n1 = control_model.nq_arms[0]
            if np.any(M[:n1, n1:]) or np.any(M[n1:, :n1]):
                raise ValueError("control_model: the arms' mass matrix is not block-diagonal (the arms share a body)")
        self._state = self.DeclareVectorInputPort("state", 2 * n)
        self._q_d = self.DeclareVectorInputPort("q_d", n)
        self._qdot_d = self.DeclareVectorInputPort("qdot_d", n)
        self._h = self.DeclareVectorInputPort("h", 12)
        plant = control_model.plant
        self._W = plant.world_frame()
        self._G1, self._G2 = control_model.G1, control_model.G2
        self._feedforward = config.inertia_feedforward
        self._need_M = self._dynamic  # the feed-forward alone takes M qddot_d from its inverse dynamics
        self._qdot_d_previous = self.DeclareVectorInputPort("qdot_d_previous", n + 1) if self._feedforward else None
        # The tick's queries and reads, bound once (the hot path looks no method up).
        self._jacobian, self._mass_matrix = plant.CalcJacobianSpatialVelocity, plant.CalcMassMatrix
        self._X_WG1, self._X_WG2 = self._G1.CalcPoseInWorld, self._G2.CalcPoseInWorld
        self._set_q, self._set_q_v = plant.SetPositions, plant.SetPositionsAndVelocities
        self._gravity, self._bias_term = plant.CalcGravityGeneralizedForces, plant.CalcBiasTerm
        self._force_elements, self._inverse_dynamics = plant.CalcForceElementsContribution, plant.CalcInverseDynamics
        self._eval_state, self._eval_q_d = self._state.Eval, self._q_d.Eval
        self._eval_qdot_d, self._eval_h = self._qdot_d.Eval, self._h.Eval
        self._eval_previous = None if self._qdot_d_previous is None else self._qdot_d_previous.Eval
        # C(q, qdot_d) qdot_d - tau_g as one inverse dynamics at qdot_d with gravity applied (the same torque as
        # CalcBiasTerm + CalcGravityGeneralizedForces when gravity is the only force: docs/method.md section 7)
        self._bias_with_gravity = (config.inertia_feedforward and config.arm_gravity_factor == 1.0
                                   and _gravity_is_the_only_force(plant))
        self._force_state = None
        if loop is not None:
            h0 = self._h_int_d if loop.initial_h_int is None else np.asarray(loop.initial_h_int, dtype=float)
            x0 = np.zeros(FORCE_LOOP_STATE_SIZE)
            x0[_H_F_ROWS] = h0
            self._force_state = self.DeclareDiscreteState(BasicVector(x0))
            # Unrestricted, like the plant's own step with sampled output ports (docs/method.md section 7).
            self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._update_force_state)
        # as plain ints for the hot path (a DiscreteStateIndex argument costs a conversion)
        self._force_i = None if self._force_state is None else int(self._force_state)
        # One tick (`_ControllerScratch`), computed once per context change and shared by the
        # outputs and the updates; a plant context per system context.
        self._tick = self.DeclareCacheEntry(
            description="controller tick",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_ControllerScratch(control_model.CreateDefaultContext(), plant, n)),
                calc=self._calc_tick,
            ),
            prerequisites_of_calc={self.all_input_ports_ticket(), self.xd_ticket()},
        )
        # The outputs read the tick alone (its ticket, not all sources).
        tick, on_tick = self._tick.Eval, {self._tick.ticket()}
        for name, size, calc in (
            ("actuation", n, lambda c, out: out.set_value(tick(c).out[1])),
            ("tau_commanded", n, lambda c, out: out.set_value(tick(c).out[0])),
            ("saturated", n, lambda c, out: out.set_value((np.abs(tick(c).out[0]) > self._limits).astype(float))),
            ("sigma_min", 2, self._output_sigma_min),
            ("damped", 2, lambda c, out: out.set_value((tick(c).lambda2 > 0.0).astype(float))),
        ):
            self.DeclareVectorOutputPort(name, size, calc, prerequisites_of_calc=on_tick)

    # Port accessors (Drake's style), so wiring code names no port by string or index.
    def get_state_input_port(self):
        return self.GetInputPort("state")

    def get_q_d_input_port(self):
        return self.GetInputPort("q_d")

    def get_qdot_d_input_port(self):
        return self.GetInputPort("qdot_d")

    def get_h_input_port(self):
        return self.GetInputPort("h")

    def get_qdot_d_previous_input_port(self):
        """[qdot_d at the previous tick; valid] (n + 1); only with inertia_feedforward (`AddQdotDHistory`)."""
        if self._qdot_d_previous is None:
            raise ValueError("get_qdot_d_previous_input_port: the controller has no inertia feed-forward "
                             "(config.inertia_feedforward is false)")
        return self._qdot_d_previous

    def get_object_estimate_input_port(self):
        """The ObjectIdentifier's estimate (43); only with object_model "identified"."""
        if self._object_estimate is None:
            raise ValueError("get_object_estimate_input_port: the controller's object model is given "
                             "(controller.object_model is not 'identified')")
        return self._object_estimate

    def get_actuation_output_port(self):
        return self.GetOutputPort("actuation")

    def get_tau_commanded_output_port(self):
        return self.GetOutputPort("tau_commanded")

    def get_saturated_output_port(self):
        return self.GetOutputPort("saturated")

    def get_sigma_min_output_port(self):
        return self.GetOutputPort("sigma_min")

    def get_damped_output_port(self):
        return self.GetOutputPort("damped")

    @property
    def config(self) -> ControllerConfig:
        return self._config

    @property
    def time_step(self) -> float:
        """The control period: the plant's time step, given at construction."""
        return self._dt

    def force_loop_state_index(self):
        """The DiscreteStateIndex of [h_f (6); z (6); primed (1)], or None (no force loop)."""
        return self._force_state

    def SetForceLoopState(self, context, h_f, z=None, primed=True):
        """Sets the force-loop state in `context`: the filter value h_f (6), the
        integral z (6, default 0) and whether the first update has run."""
        if self._force_state is None:
            raise ValueError("SetForceLoopState: the controller has no force loop (config.force_loop is None)")
        x = np.zeros(FORCE_LOOP_STATE_SIZE)
        x[_H_F_ROWS] = np.asarray(h_f, dtype=float)
        x[_Z_ROWS] = np.zeros(6) if z is None else np.asarray(z, dtype=float)
        x[_PRIMED_ROW] = 1.0 if primed else 0.0
        context.SetDiscreteState(self._force_state, x)

    def _update_force_state(self, context, state):
        z, h_f = context.get_discrete_state(self._force_i).get_value()[_Z_ROWS], self._tick.Eval(context).h_f
        x = state.get_mutable_discrete_state(self._force_i).get_mutable_value()  # written in place
        x[_H_F_ROWS], x[_Z_ROWS], x[_PRIMED_ROW] = h_f, z + self._dt * (self._h_int_d - h_f), 1.0

    def _output_sigma_min(self, context, out):
        tick = self._tick.Eval(context)  # its Jacobians at the measured q
        out.set_value(arm_sigma_mins(tick.Jd1, tick.Jd2, self._model.nq_arms[0]))

    def _calc_tick(self, context, value):
        """The control model's quantities at q (`_ControllerScratch`), h_f and
        [tau_commanded; actuation] (controller_law.joint_torque) in this context's tick."""
        tick = value.get_mutable_value()
        pc, W, n = tick.plant_context, self._W, self._n
        x, qdot_d = self._eval_state(context), self._eval_qdot_d(context)
        previous = None  # [qdot_d[k-1]; valid] for M qddot_d in the law, or None: M qddot_d is in tick.bias
        if not self._feedforward:
            self._set_q(pc, x[:n])
            tick.tau_g = self._gravity(pc)
        else:
            qv = tick.q_qdot_d
            qv[:n], qv[n:] = x[:n], qdot_d
            self._set_q_v(pc, qv)  # velocities qdot_d: C(q, qdot_d) qdot_d
            previous = self._eval_previous(context)
            # With the dynamic projector M is there: the bias at vdot = 0 and M qddot_d in the law.  Without
            # it nothing else needs M: M qddot_d + C qdot_d is one inverse dynamics at vdot = qddot_d.
            if self._need_M:
                vdot = tick.zero_vdot
            else:
                vdot = desired_acceleration(qdot_d, previous[:n], previous[n] != 0.0, self._dt)
                previous = None
            if self._bias_with_gravity:
                self._force_elements(pc, tick.forces)  # gravity at q
                tick.bias = self._inverse_dynamics(pc, vdot, tick.forces)  # [M qddot_d +] C(q, qdot_d) qdot_d - tau_g
                tick.tau_g = tick.zero_vdot  # already in the bias: the law's -1 * tau_g adds nothing
            else:
                # [M qddot_d +] C(q, qdot_d) qdot_d: CalcBiasTerm, or the inverse dynamics without force elements
                tick.bias = self._bias_term(pc) if self._need_M else self._inverse_dynamics(pc, vdot, tick.no_forces)
                tick.tau_g = self._gravity(pc)
        tick.Jd1 = self._jacobian(pc, _KV, self._G1, _ORIGIN, W, W)
        tick.Jd2 = self._jacobian(pc, _KV, self._G2, _ORIGIN, W, W)
        tick.X_WG1, tick.X_WG2 = self._X_WG1(pc).GetAsMatrix34(), self._X_WG2(pc).GetAsMatrix34()
        if self._need_M:
            # C order like the scratch's M and the analysis path's: one compiled law, not one per layout
            tick.M = np.ascontiguousarray(self._mass_matrix(pc))
        h_int_command = None
        if self._force_i is not None:
            loop = self._config.force_loop
            xd = context.get_discrete_state(self._force_i).get_value()
            if xd[_PRIMED_ROW] == 0.0:
                tick.h_f = xd[_H_F_ROWS].copy()  # no measurement yet: the stored initial value
            else:
                tick.h_f = filtered_internal_force(xd[_H_F_ROWS], self._eval_h(context), tick.X_WG1, tick.X_WG2,
                                                   loop.filter_a)  # a h_f[k-1] + (1 - a) V# h  (3.60)
            h_int_command = internal_force_command(self._h_int_d, tick.h_f, xd[_Z_ROWS], loop.k_f,
                                                   loop.integral_gain)  # (3.61)
        record = self._law_record if self._object_estimate is None else self._object_record(context, tick)
        try:
            controller_law.joint_torque(x, self._eval_q_d(context), qdot_d, tick.Jd1, tick.Jd2, tick.X_WG1, tick.X_WG2,
                                        tick.tau_g, tick.M, h_int_command, tick.bias, previous, record,
                                        tick.lambda2, tick.out)
        except np.linalg.LinAlgError as e:
            raise RuntimeError(
                f"controller at t = {context.get_time():.6g} s: "
                + ("J_i M_i^-1 J_i^T" if self._dynamic else "J_i J_i^T")
                + " is singular at the measured q (a grasp Jacobian lost rank); the undamped (J^T)# of (3.40) "
                "(controller.lambda_max = 0) is undefined there"
            ) from e

    def _object_record(self, context, tick):
        """The law's record with the identified g^_o and p_G1Ocm_G1 where the estimate knows them,
        else the given ones (module docstring): the tick's own copy, read-only outside this call."""
        if not self._object_estimate.HasValue(context):
            raise RuntimeError("controller.object_model is 'identified' but the controller's input "
                               "'object_estimate' is not connected: the loop needs an ObjectIdentifier "
                               "(diagram.loop.AddDualArmLoop adds one)")
        if tick.record is None:
            tick.record = self._law_record.copy()
        record = tick.record
        found = identified_object(self._object_estimate.Eval(context))
        record.flags.writeable = True
        if found is None:
            record["g_o_hat"], record["p_G1Ocm_G1"] = self._law_record["g_o_hat"], self._law_record["p_G1Ocm_G1"]
        else:
            mass, c = found
            record["g_o_hat"] = object_gravity_wrench(mass, self._g_vec)  # (3.52)
            record["p_G1Ocm_G1"] = c
        record.flags.writeable = False
        return record


class _ControllerScratch:
    """The value of the "controller tick" cache entry, per context: a control-model plant context and
    what one tick computes at q: J_WG1, J_WG2 as Drake returns them, the grasp poses, tau_g, M, bias =
    C(q, qdot_d) qdot_d (with the one inverse dynamics: C qdot_d - tau_g, and tau_g zeros), h_f, the
    torques, lambda_i^2, the law's record with the identified object (object_model "identified"); and
    the buffers it fills in place ([q; qdot_d], the force elements' forces)."""

    __slots__ = ("plant_context", "Jd1", "Jd2", "X_WG1", "X_WG2", "tau_g", "M", "bias", "h_f", "out", "lambda2",
                 "q_qdot_d", "forces", "no_forces", "zero_vdot", "record")

    def __init__(self, plant_context, plant, n):
        self.plant_context, self.forces, self.no_forces = plant_context, MultibodyForces(plant), MultibodyForces(plant)
        self.Jd1 = self.Jd2 = self.X_WG1 = self.X_WG2 = self.tau_g = self.record = None
        # Writable C arrays like the ones Drake returns each tick (never written): numba compiles a law
        # per array layout and flag, so one kind of array keeps it one law.
        self.M, self.bias, self.zero_vdot = np.zeros((n, n)), np.zeros(n), np.zeros(n)
        self.h_f, self.lambda2, self.q_qdot_d = np.zeros(6), np.zeros(2), np.zeros(2 * n)
        self.out = np.zeros((2, n))  # [tau_commanded; actuation], written by controller_law.joint_torque


def _gravity_is_the_only_force(plant) -> bool:
    """The plant's one force element is gravity and no joint is damped: then its force elements give tau_g alone."""
    return plant.num_force_elements() == 1 and not any(
        np.any(plant.get_joint(JointIndex(i)).default_damping_vector()) for i in range(plant.num_joints()))


def _frozen(a):
    a.flags.writeable = False
    return a


_ORIGIN = _frozen(np.zeros(3))
_KV = JacobianWrtVariable.kV


class QdotDHistory(typing.NamedTuple):
    """The C++ systems `AddQdotDHistory` added: [qdot_d; 1] (mux of qdot_d and `valid`) held by `hold`."""

    mux: Multiplexer
    valid: ConstantVectorSource
    hold: ZeroOrderHold


def AddQdotDHistory(builder, controller, qdot_d_port, period: float | None = None) -> QdotDHistory:
    """Feeds `controller`'s "qdot_d_previous" (n + 1) from Drake C++ systems added to `builder`:
    Multiplexer([n, 1]) of `qdot_d_port` (what the controller's "qdot_d" reads) and
    ConstantVectorSource([1.0]), into ZeroOrderHold(period, n + 1) (period: default the controller's time step).

    The hold samples [qdot_d; 1] at t = 0, period, 2 period, ... and outputs the last sample,
    zeros before the first (valid = 0 at t = 0): the controller reads qdot_d[k-1] at tick k.
    (A DiscreteTimeDelay of one step would hand over qdot_d[k-2]: its output is the sample
    before the last.)  `controller` is a KinetostaticFilterController
    with inertia_feedforward, or a system with the same ports."""
    previous = controller.get_qdot_d_previous_input_port()
    n = previous.size() - 1
    if qdot_d_port.size() != n:
        raise ValueError(f"AddQdotDHistory: qdot_d_port has size {qdot_d_port.size()}, the controller's qdot_d {n}")
    period = controller.time_step if period is None else period
    name = controller.get_name()
    mux = builder.AddSystem(Multiplexer([n, 1]))
    mux.set_name(f"{name}_qdot_d_mux")
    valid = builder.AddSystem(ConstantVectorSource([1.0]))
    valid.set_name(f"{name}_qdot_d_valid")
    hold = builder.AddSystem(ZeroOrderHold(period, n + 1))
    hold.set_name(f"{name}_qdot_d_history")
    builder.Connect(qdot_d_port, mux.get_input_port(0))
    builder.Connect(valid.get_output_port(), mux.get_input_port(1))
    builder.Connect(mux.get_output_port(0), hold.get_input_port())
    builder.Connect(hold.get_output_port(), previous)
    return QdotDHistory(mux, valid, hold)


def AddKinetostaticFilterController(
    builder, control_model: ControlModel, config: ControllerConfig, object_estimate: ObjectEstimate,
    time_step: float, station=None, name: str = "controller", q_d=None, qdot_d=None,
) -> KinetostaticFilterController:
    """Adds a KinetostaticFilterController to `builder`.  If `station` (a system already in `builder` with
    the station's ports "state", "h", "actuation") is given, connects station "state" and "h" to the
    controller and the controller's "actuation" to the station.  `q_d`, `qdot_d`: output ports the
    controller's "q_d" and "qdot_d" read (else left to the caller); with inertia_feedforward and `qdot_d`
    given, its "qdot_d_previous" is fed from it (`AddQdotDHistory`); without `qdot_d` the caller calls
    AddQdotDHistory (or fixes the port).  time_step: the plant's (plant.time_step())."""
    controller = builder.AddSystem(KinetostaticFilterController(control_model, config, object_estimate, time_step))
    controller.set_name(name)
    if station is not None:
        builder.Connect(station.GetOutputPort("state"), controller.get_state_input_port())
        builder.Connect(station.GetOutputPort("h"), controller.get_h_input_port())
        builder.Connect(controller.get_actuation_output_port(), station.GetInputPort("actuation"))
    if q_d is not None:
        builder.Connect(q_d, controller.get_q_d_input_port())
    if qdot_d is not None:
        builder.Connect(qdot_d, controller.get_qdot_d_input_port())
        if controller.config.inertia_feedforward:
            AddQdotDHistory(builder, controller, qdot_d)
    return controller
