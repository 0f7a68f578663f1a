"""`WitnessFreeLeafSystem`: the base of the package's Python LeafSystems.

Why.  After every unrestricted update (the plant's own step is one, every
tick) the Simulator asks the whole diagram for its witness functions again
(Simulator::RedetermineActiveWitnessFunctionsIfNecessary).  pydrake's
LeafSystem trampoline answers that for a Python system through pybind11's
override lookup of "DoGetWitnessFunctions".  pydrake binds no Python method
of that name, so for a class that does not define one the lookup is a failed
getattr that formats an AttributeError, at every tick, for every Python
system; pybind11 caches "not overridden" only when the name resolves to a
C++ (pybind11) function.  Measured on a discrete plant at 1 kHz with idle
Python systems (one output port each, nothing connected): 8 of them cost
~34 us per tick beyond the plant without this class, ~9 us with it (the
first one alone ~13 us against ~3 us); in the transport loop the lookup was
~2.8 % of the simulation's time.

How.  The class attribute below is a pybind11 function (Drake's own
System.GetWitnessFunctions), so pybind11 records the method as not
overridden in Python and the trampoline goes straight to Drake's C++
default, which declares no witness function.  The attribute is never called.
A subclass that needs witness functions defines DoGetWitnessFunctions
itself (the pydrake signature: context -> list of WitnessFunction); that
override is found and used as usual.
"""

from pydrake.systems.framework import LeafSystem, System


class WitnessFreeLeafSystem(LeafSystem):
    """A LeafSystem that declares no witness functions (see the module
    docstring): Drake's default answer, without a Python lookup per tick."""

    # A pybind11 function: pybind11 then caches the method as not overridden in Python.
    DoGetWitnessFunctions = System.GetWitnessFunctions
