"""The vector ports that carry a cooperative reference (method.md section 3)
from the TaskSpaceReference to the ClikIntegrator.

Rotation matrices travel as 9-vectors, row-major (`R.reshape(9)`, back with
`x.reshape(3, 3)`).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from dualarm_drake.cooperative import CooperativeReference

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


def DeclareReferenceInputPorts(system) -> dict:
    """Declares the REFERENCE_PORTS as vector inputs of `system`; returns them by name."""
    return {name: system.DeclareVectorInputPort(name, size) for name, size in REFERENCE_PORTS}


def ConnectReference(builder, source, sink) -> None:
    """Connects every reference port of `source` to the same-named input of `sink`."""
    for name, _ in REFERENCE_PORTS:
        builder.Connect(source.GetOutputPort(name), sink.GetInputPort(name))



class FunctionReferenceSource(LeafSystem):
    """The REFERENCE_PORTS of a CooperativeReference given as a function of
    time, `ref_of_t(t) -> CooperativeReference` (for driving a ClikIntegrator
    with an analytic reference in tests and studies).  The vectors are
    computed once per time, in a cache entry.

    Ports: output p_ad, R_ad, v_ad, p_rd_a, R_rd1, pdot_rd_a, omega_rd1."""

    def __init__(self, ref_of_t):
        super().__init__()
        self._ref_of_t = ref_of_t
        self._vectors = self.DeclareCacheEntry(
            description="reference vectors",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(None),
                calc=lambda c, v: v.set_value(reference_to_vectors(self._ref_of_t(c.get_time()))),
            ),
            prerequisites_of_calc={self.time_ticket()},
        )
        for name, size in REFERENCE_PORTS:
            self.DeclareVectorOutputPort(
                name, size, lambda c, out, name=name: out.SetFromVector(self._vectors.Eval(c)[name]),
                prerequisites_of_calc={self.time_ticket()},
            )
