"""dualarm_drake: cooperative kinematic control of two arms holding one object, on Drake."""

__version__ = "0.1.0"
