"""The vector ports that carry a cooperative reference (docs/method.md section 3)
from a reference source (TaskSpaceReference, FunctionReferenceSource) to the
ClikIntegrator.  The layout is defined here, once: REFERENCE_PORTS.

A reference source has one port "reference" (REFERENCE_SIZE = 36) with all
the quantities stacked in the order of REFERENCE_PORTS (REFERENCE_SLICES),
and one output port per quantity (for users and logs; each a slice of the
stacked one): the ClikIntegrator reads only the stacked port, so a 1 kHz tick
evaluates one port, not seven.

Rotation matrices travel as 9-vectors, row-major (`R.reshape(9)`, back with
`x.reshape(3, 3)`).
"""

import numpy as np

from dualarm_drake.framework.leaf_system import WitnessFreeLeafSystem
from dualarm_drake.math.cooperative import CooperativeReference

# The layout, once: (name, size, meaning, frame, units), in the order of the
# stacked port; the names are the symbols of docs/method.md.
REFERENCE_PORT_SPECS = (
    ("p_ad", 3, "desired absolute position", "world", "m"),
    ("R_ad", 9, "desired absolute orientation, row-major", "world", "-"),
    ("v_ad", 6, "[pdot_ad; omega_ad], dR_ad/dt = S(omega_ad) R_ad (3.27)", "world", "m/s, rad/s"),
    ("p_rd_a", 3, "desired relative position p_rd^a", "absolute a", "m"),
    ("R_rd1", 9, "desired relative orientation R_rd^1, row-major", "frame 1", "-"),
    ("pdot_rd_a", 3, "d p_rd^a / dt (3.28)", "absolute a", "m/s"),
    ("omega_rd1", 3, "angular velocity of R_rd^1, dR/dt = S(omega) R (3.28)", "frame 1", "rad/s"),
)
#: (port name, size) of each quantity, in the order of the stacked port.
REFERENCE_PORTS = tuple((name, size) for name, size, *_ in REFERENCE_PORT_SPECS)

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


def reference_ports_doc(system_name: str) -> str:
    """The port block of a reference source's docstring (Drake's @system
    style, then name, size, meaning, frame, units of each port), made from
    REFERENCE_PORT_SPECS so that it cannot drift from the layout."""
    names = [REFERENCE_PORT] + [name for name, _ in REFERENCE_PORTS]
    rows = [(REFERENCE_PORT, str(REFERENCE_SIZE), "the seven below, stacked in this order (REFERENCE_SLICES)",
             "(below)", "(below)")]
    rows += [(name, str(size), meaning, frame, units) for name, size, meaning, frame, units in REFERENCE_PORT_SPECS]
    header = ("name", "size", "meaning", "frame", "units")
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(5)]
    rule = "    " + " ".join("=" * w for w in widths)
    line = lambda r: ("    " + " ".join(c.ljust(w) for c, w in zip(r, widths))).rstrip()  # noqa: E731
    block = ["    @system", f"    name: {system_name}", "    output_ports:"] + [f"    - {n}" for n in names]
    block += ["    @endsystem", "", "    No input ports; every output is a function of time only.", ""]
    return "\n".join(block + [rule, line(header), rule] + [line(r) for r in rows] + [rule, ""])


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


def DeclareReferenceOutputPorts(system, calc_stacked):
    """Declares on the source `system` the stacked "reference" port, computed
    by `calc_stacked(context, output)` (Drake's calc signature: it writes the
    36 values into the BasicVector `output`, e.g. into
    `output.get_mutable_value()`, the port's own storage); a function of time
    only, so Drake recomputes it when the time changes and caches it
    otherwise.  Then the REFERENCE_PORTS, each a slice of it.  Returns the
    stacked port."""
    stacked = system.DeclareVectorOutputPort(
        REFERENCE_PORT, REFERENCE_SIZE, calc_stacked, prerequisites_of_calc={system.time_ticket()},
    )
    for name, _ in REFERENCE_PORTS:
        s = REFERENCE_SLICES[name]
        system.DeclareVectorOutputPort(
            name, s.stop - s.start,
            lambda context, out, s=s: out.SetFromVector(stacked.Eval(context)[s]),
            prerequisites_of_calc={system.time_ticket()},
        )
    return stacked


class ReferenceSource(WitnessFreeLeafSystem):
    """Base of the LeafSystems that output a cooperative reference: the port
    accessors of REFERENCE_PORTS and of the stacked "reference" port.  A
    subclass calls `DeclareReferenceOutputPorts(self, calc_stacked)` once."""

    def get_reference_output_port(self):
        """reference (36): the stacked REFERENCE_PORTS (REFERENCE_SLICES)."""
        return self.GetOutputPort(REFERENCE_PORT)

    def get_p_ad_output_port(self):
        """p_ad (3): desired absolute position, world, m."""
        return self.GetOutputPort("p_ad")

    def get_R_ad_output_port(self):
        """R_ad (9): desired absolute orientation, row-major, world."""
        return self.GetOutputPort("R_ad")

    def get_v_ad_output_port(self):
        """v_ad (6): [pdot_ad; omega_ad], world, m/s and rad/s (3.27)."""
        return self.GetOutputPort("v_ad")

    def get_p_rd_a_output_port(self):
        """p_rd_a (3): desired relative position, absolute frame, m."""
        return self.GetOutputPort("p_rd_a")

    def get_R_rd1_output_port(self):
        """R_rd1 (9): desired relative orientation, row-major, frame 1."""
        return self.GetOutputPort("R_rd1")

    def get_pdot_rd_a_output_port(self):
        """pdot_rd_a (3): rate of p_rd_a, absolute-frame components, m/s (3.28)."""
        return self.GetOutputPort("pdot_rd_a")

    def get_omega_rd1_output_port(self):
        """omega_rd1 (3): angular velocity of R_rd1, frame 1, rad/s (3.28)."""
        return self.GetOutputPort("omega_rd1")


def ConnectReference(builder, source, sink) -> None:
    """Connects the stacked "reference" output of `source` to the "reference" input of `sink`."""
    builder.Connect(source.get_reference_output_port(), sink.get_reference_input_port())


class FunctionReferenceSource(ReferenceSource):
    """The reference ports of a CooperativeReference given as a function of
    time, `ref_of_t(t) -> CooperativeReference` (for driving a ClikIntegrator
    with an analytic reference in tests and studies).  The port block below
    is made from REFERENCE_PORT_SPECS."""

    __doc__ += "\n\n" + reference_ports_doc("FunctionReferenceSource")

    def __init__(self, ref_of_t):
        super().__init__()
        self._ref_of_t = ref_of_t
        DeclareReferenceOutputPorts(self, self._calc)

    def _calc(self, context, output):
        output.SetFromVector(stack_reference(self._ref_of_t(context.get_time())))
