"""The configuration of the joint controller (systems.controller), in its own
module so that the controller's module stays a readable size; every name here
is importable from `dualarm_drake.systems.controller` as before.

`ControllerConfig` holds the gains, the projector, the estimates, the force
loop's and the damping's settings; `validate(nq)` checks them (ValueError
naming the field), and the controller validates its copy against its control
model.
"""

import typing
from dataclasses import dataclass, field

import numpy as np

from dualarm_drake.systems.controller_law import PROJECTORS

MODES = ("pd", "filtered")
NULL_SPACE = PROJECTORS  # which (J^T)# and null-space projector (controller_law)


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
    # difference of qdot_d over `period`).  It vanishes for a constant set point,
    # so the equilibria and (3.48) are unchanged; during motion it keeps the arms'
    # inertia from being carried through the object (which the kinetostatic
    # filter, a static result, does not prevent).
    inertia_feedforward: bool = False
    # Estimates: g^_o = object_mass_factor * m g;  g^ = arm_gravity_factor * g.
    object_mass_factor: float = 1.0
    arm_gravity_factor: float = 1.0
    # Internal-force loop (3.61): enabled when force_loop is true.
    force_loop: bool = False
    k_f: float = 0.0
    h_int_d: list[float] = field(default_factory=lambda: [0.0] * 6)
    # Low-pass on the measured internal force, h_f <- a h_f + (1 - a) V# h (0 <= a < 1; 0 = none).
    force_filter_a: float = 0.0
    # Integral gain K_I (1/s) on the force error h_int,d - h_f [extension].
    integral_gain: float = 0.0
    # Period (s) of the force loop's state update: the plant's time step.
    period: float = 0.001
    # h_f at the first tick (the wrist reading is no measurement then); None: h_int_d.
    initial_h_int: typing.Optional[list[float]] = None
    # Damped (J^T)# of the filtered law, per arm, as the CLIK's J# (clik.sigma_threshold, clik.lambda_max):
    # lambda_i^2 = (1 - (sigma_min(J_i)/sigma_threshold)^2) lambda_max^2 below the threshold, 0 above it
    # (lambda_max = 0: undamped, and a singular J_i raises).
    sigma_threshold: float = 0.05
    lambda_max: float = 0.1

    def validate(self, nq: int | None = None):
        """Raises ValueError naming the offending field; returns self.  With
        `nq` (n1 + n2), kp and kd must have nq entries."""
        if self.mode not in MODES:
            raise ValueError(f"controller.mode must be one of {MODES}, got '{self.mode}'")
        if self.null_space_projector not in NULL_SPACE:
            raise ValueError(f"controller.null_space_projector must be one of {NULL_SPACE}, "
                             f"got '{self.null_space_projector}'")
        for name in ("kp", "kd"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.ndim != 1 or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"controller.{name} must be non-negative numbers (one per joint), "
                                 f"got {getattr(self, name)}")
            if nq is not None and v.shape != (nq,):
                raise ValueError(f"controller.{name} must have {nq} entries (one per joint of the scene's arms), "
                                 f"got {v.size}")
        for name in ("object_mass_factor", "arm_gravity_factor", "k_f"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise ValueError(f"controller.{name} must be finite, got {v}")
            if v < 0:  # a negative estimate or gain reverses the term it scales
                raise ValueError(f"controller.{name} must be non-negative, got {v}")
        h = np.asarray(self.h_int_d, dtype=float)
        if h.shape != (6,) or not np.all(np.isfinite(h)):
            raise ValueError(f"controller.h_int_d must be 6 finite numbers, got {self.h_int_d}")
        a = self.force_filter_a
        if not (np.isfinite(a) and 0.0 <= a < 1.0):
            raise ValueError(f"controller.force_filter_a must lie in [0, 1), got {a}")
        if not (np.isfinite(self.integral_gain) and self.integral_gain >= 0.0):
            raise ValueError(f"controller.integral_gain must be a non-negative number, got {self.integral_gain}")
        if not (np.isfinite(self.period) and self.period > 0.0):
            raise ValueError(f"controller.period must be a positive number of seconds, got {self.period}")
        for name in ("sigma_threshold", "lambda_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"controller.{name} must be a non-negative number, got {v!r}")
        if self.initial_h_int is not None:
            h0 = np.asarray(self.initial_h_int, dtype=float)
            if h0.shape != (6,) or not np.all(np.isfinite(h0)):
                raise ValueError(f"controller.initial_h_int must be 6 finite numbers or None, got {self.initial_h_int}")
        return self
