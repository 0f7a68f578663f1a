"""The configuration of the joint controller (systems.controller), in its own
module so that the controller's module stays a readable size; every name here
is importable from `dualarm_drake.systems.controller` as before.

`ControllerConfig` holds the gains, the projector, the estimates, the force
loop's (`ForceLoopConfig`, None: off) and the damping's settings; `validate(nq)`
checks them (ValueError naming the field), with nq from the controller's
control model.  The control period is the plant's time step, passed to the
controller: no config holds it.
"""

import typing
from dataclasses import dataclass, field

from dualarm_drake.framework.fields import choice, number, vector
from dualarm_drake.systems.controller_law import PROJECTORS

MODES = ("pd", "filtered")
NULL_SPACE = PROJECTORS  # which (J^T)# and null-space projector (controller_law)
#: Where g^_o comes from: the scenario's values ("given"), or the object identifier's estimate
#: once it is excited enough ("identified": systems.controller, systems.object_identification).
OBJECT_MODELS = ("given", "identified")


@dataclass
class ForceLoopConfig:
    """The internal-force loop (3.61): tau += J^T V (h_int,d + K_F (h_int,d - h_f) + K_I z)."""

    k_f: float = 0.0
    h_int_d: list[float] = field(default_factory=lambda: [0.0] * 6)
    # Low-pass on the measured internal force, h_f <- a h_f + (1 - a) V# h (0 <= a < 1; 0 = none).
    filter_a: float = 0.0
    # Integral gain K_I (1/s) on the force error h_int,d - h_f [extension].
    integral_gain: float = 0.0
    # h_f at the first tick (the wrist reading is no measurement then); None: h_int_d.
    initial_h_int: typing.Optional[list[float]] = None

    def validate(self, prefix: str = "controller.force_loop"):
        """Raises ValueError naming the offending field; returns self."""
        number(self.k_f, f"{prefix}.k_f", non_negative=True)  # a negative gain reverses the loop
        vector(self.h_int_d, 6, f"{prefix}.h_int_d")
        a = number(self.filter_a, f"{prefix}.filter_a")
        if not 0.0 <= a < 1.0:
            raise ValueError(f"{prefix}.filter_a: must lie in [0, 1), got {a}")
        number(self.integral_gain, f"{prefix}.integral_gain", non_negative=True)
        if self.initial_h_int is not None:
            vector(self.initial_h_int, 6, f"{prefix}.initial_h_int")
        return self


@dataclass
class ControllerConfig:
    mode: str = "filtered"
    kp: list[float] = field(default_factory=lambda: [800.0, 800.0, 600.0, 600.0, 300.0, 200.0, 100.0] * 2)
    kd: list[float] = field(default_factory=lambda: [100.0, 100.0, 60.0, 60.0, 30.0, 20.0, 10.0] * 2)
    # Which (J^T)# and null-space projector the filtered law uses.
    null_space_projector: str = "dynamic"
    # [extension] Filter the damping torque Kd (qdot_d - qdot) like Kp q~ (filtered mode).
    # Along closed-chain motions qdot^T P = qdot^T for the filter P, so the
    # dissipation qdot^T Kd qdot of (3.48) is unchanged; the damping then builds
    # no internal force during motion.  False is the chapter's (3.40).
    filter_damping: bool = False
    # [extension] Feed forward the arms' own dynamics along the desired motion,
    # M(q) qddot_d + C(q, qdot_d) qdot_d (control model, qddot_d the backward
    # difference of qdot_d over the plant's time step).  It vanishes for a constant set point,
    # so the equilibria and (3.48) are unchanged; during motion it keeps the arms'
    # inertia from being carried through the object (which the kinetostatic
    # filter, a static result, does not prevent).
    inertia_feedforward: bool = False
    # Estimates: g^_o = object_mass_factor * m g;  g^ = arm_gravity_factor * g.
    object_mass_factor: float = 1.0
    arm_gravity_factor: float = 1.0
    # The object model of g^_o (3.52): "given" (object_mass_factor times the scenario's mass, at its
    # centre of mass), or "identified": the loop's ObjectIdentifier's mass and centre of mass once it
    # knows them, the given values before that.
    object_model: str = "given"
    # Internal-force loop (3.61); None: off.
    force_loop: typing.Optional[ForceLoopConfig] = None
    # Damped (J^T)# of the filtered law, per arm, as the CLIK's J# (clik.sigma_threshold, clik.lambda_max):
    # lambda_i^2 = (1 - (sigma_min(J_i)/sigma_threshold)^2) lambda_max^2 below the threshold, 0 above it
    # (lambda_max = 0: undamped, and a singular J_i raises).
    sigma_threshold: float = 0.05
    lambda_max: float = 0.1

    def validate(self, nq: int | None = None):
        """Raises ValueError naming the offending field; returns self.  With
        `nq` (n1 + n2), kp and kd must have nq entries."""
        choice(self.mode, MODES, "controller.mode")
        choice(self.null_space_projector, NULL_SPACE, "controller.null_space_projector")
        choice(self.object_model, OBJECT_MODELS, "controller.object_model")
        for name in ("kp", "kd"):
            v = vector(getattr(self, name), None, f"controller.{name}", non_negative=True)
            if nq is not None and v.shape != (nq,):
                raise ValueError(f"controller.{name}: must have {nq} entries (one per joint of the scene's arms), "
                                 f"got {v.size}")
        for name in ("object_mass_factor", "arm_gravity_factor"):
            number(getattr(self, name), f"controller.{name}", non_negative=True)  # < 0 reverses the term
        if self.object_model == "identified" and not self.object_mass_factor > 0:
            raise ValueError("controller.object_model: 'identified' starts the identifier from the given mass, "
                             "so controller.object_mass_factor must be positive, got "
                             f"{self.object_mass_factor!r}")
        for name in ("sigma_threshold", "lambda_max"):
            number(getattr(self, name), f"controller.{name}", non_negative=True)
        if self.force_loop is not None:
            if not isinstance(self.force_loop, ForceLoopConfig):
                raise ValueError(f"controller.force_loop: expected a ForceLoopConfig or None, got {self.force_loop!r}")
            self.force_loop.validate()
        return self
