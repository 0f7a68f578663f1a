"""The vector ports that carry a cooperative reference (method.md section 3)
from the TaskSpaceReference to the ClikIntegrator.

A reference source has one port "reference" (REFERENCE_SIZE = 36) with all
the quantities stacked in the order of REFERENCE_PORTS (REFERENCE_SLICES),
and one output port per quantity (for users; each a slice of the stacked
one): the ClikIntegrator reads only the stacked port, so a 1 kHz tick
evaluates one port, not seven.

Rotation matrices travel as 9-vectors, row-major (`R.reshape(9)`, back with
`x.reshape(3, 3)`).
"""

import numpy as np
from pydrake.systems.framework import LeafSystem

from dualarm_drake.math.cooperative import CooperativeReference

# (port name, size); the names are the symbols of method.md.
REFERENCE_PORTS = (
    ("p_ad", 3),  # desired absolute position, world
    ("R_ad", 9),  # desired absolute orientation, world
    ("v_ad", 6),  # [pdot_ad; omega_ad], world                  (3.27)
    ("p_rd_a", 3),  # desired relative position, absolute frame
    ("R_rd1", 9),  # desired relative orientation, frame 1
    ("pdot_rd_a", 3),  # its rate, absolute-frame components
    ("omega_rd1", 3),  # angular velocity of R_rd1, frame 1
)

#: Name and size of the stacked port.
REFERENCE_PORT = "reference"
REFERENCE_SIZE = sum(size for _, size in REFERENCE_PORTS)
#: Where each REFERENCE_PORTS quantity sits in the stacked vector.
REFERENCE_SLICES = {}
_start = 0
for _name, _size in REFERENCE_PORTS:
    REFERENCE_SLICES[_name] = slice(_start, _start + _size)
    _start += _size
del _start, _name, _size


def reference_to_vectors(ref: CooperativeReference) -> dict:
    return {
        "p_ad": np.asarray(ref.p_ad),
        "R_ad": np.asarray(ref.R_ad).reshape(9),
        "v_ad": np.asarray(ref.v_ad),
        "p_rd_a": np.asarray(ref.p_rd_a),
        "R_rd1": np.asarray(ref.R_rd1).reshape(9),
        "pdot_rd_a": np.asarray(ref.pdot_rd_a),
        "omega_rd1": np.asarray(ref.omega_rd1),
    }


def stack_reference(ref) -> np.ndarray:
    """The stacked "reference" vector (36) of a CooperativeReference or of a
    dict of REFERENCE_PORTS vectors."""
    vectors = reference_to_vectors(ref) if isinstance(ref, CooperativeReference) else ref
    out = np.empty(REFERENCE_SIZE)
    for name, size in REFERENCE_PORTS:
        value = np.asarray(vectors[name], dtype=float).reshape(-1)
        if value.shape != (size,):
            raise ValueError(f"reference.{name} must have {size} entries, got shape {value.shape}")
        out[REFERENCE_SLICES[name]] = value
    return out


def unstack_reference(x) -> dict:
    """The dict of REFERENCE_PORTS vectors of a stacked "reference" vector (36)."""
    x = np.asarray(x, dtype=float)
    if x.shape != (REFERENCE_SIZE,):
        raise ValueError(f"a stacked reference has {REFERENCE_SIZE} entries, got shape {x.shape}")
    return {name: x[REFERENCE_SLICES[name]].copy() for name, _ in REFERENCE_PORTS}


def DeclareReferenceOutputPorts(system, calc_stacked):
    """Declares on the source `system` the stacked "reference" port, computed
    by `calc_stacked(context) -> (36)` (a function of time only; Drake caches
    the port's value), and the REFERENCE_PORTS, each a slice of it."""
    stacked = system.DeclareVectorOutputPort(
        REFERENCE_PORT, REFERENCE_SIZE, lambda context, out: out.SetFromVector(calc_stacked(context)),
        prerequisites_of_calc={system.time_ticket()},
    )
    for name, _ in REFERENCE_PORTS:
        s = REFERENCE_SLICES[name]
        system.DeclareVectorOutputPort(
            name, s.stop - s.start,
            lambda context, out, s=s: out.SetFromVector(stacked.Eval(context)[s]),
            prerequisites_of_calc={system.time_ticket()},
        )
    return stacked


def reference_from_vectors(v: dict) -> CooperativeReference:
    return CooperativeReference(
        p_ad=v["p_ad"],
        R_ad=np.asarray(v["R_ad"]).reshape(3, 3),
        v_ad=v["v_ad"],
        p_rd_a=v["p_rd_a"],
        R_rd1=np.asarray(v["R_rd1"]).reshape(3, 3),
        pdot_rd_a=v["pdot_rd_a"],
        omega_rd1=v["omega_rd1"],
    )


def ConnectReference(builder, source, sink) -> None:
    """Connects the stacked "reference" output of `source` to the "reference" input of `sink`."""
    builder.Connect(source.GetOutputPort(REFERENCE_PORT), sink.GetInputPort(REFERENCE_PORT))


class FunctionReferenceSource(LeafSystem):
    """The reference ports (REFERENCE_PORTS and the stacked "reference") of a
    CooperativeReference given as a function of time,
    `ref_of_t(t) -> CooperativeReference` (for driving a ClikIntegrator with
    an analytic reference in tests and studies).

    Ports: output reference (36), p_ad, R_ad, v_ad, p_rd_a, R_rd1, pdot_rd_a, omega_rd1."""

    def __init__(self, ref_of_t):
        super().__init__()
        self._ref_of_t = ref_of_t
        DeclareReferenceOutputPorts(self, lambda context: stack_reference(self._ref_of_t(context.get_time())))

    # Port accessors (Drake's style).
    def get_reference_output_port(self):
        """The stacked reference (36, REFERENCE_SLICES)."""
        return self.GetOutputPort(REFERENCE_PORT)
