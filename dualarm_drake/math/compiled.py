"""`compiled`: how the 1 kHz laws are compiled, in one place.

Why numba.  The laws run every 1 ms tick on 3-, 6-, 12- and 14-vectors; each
small numpy operation costs about a microsecond of call overhead, and a tick
needs dozens of them, which dominated the loop (BENCHMARKS.md).  So each law is
written once, as plain numpy array expressions (`@`, `np.linalg.solve`,
`np.cross`, slicing), and decorated with `compiled`: numba compiles that same
source, and the undecorated function stays available as `f.py_func` for code
that is not hot.  Numba compiles `@`, `np.dot` and `np.linalg` only when SciPy
is installed (it calls SciPy's BLAS/LAPACK bindings); SciPy is therefore a
dependency of the project.

Cost.  The first run after an install compiles every law (see README.md for the
measured time); the machine code is cached on disk next to the sources
(`cache=True`, numba's `__pycache__`), so later runs load it in well under a
second.
"""

from numba import njit


def compiled(fn):
    """The compiled law (numba, cached on disk); `fn` itself stays at `.py_func`."""
    return njit(cache=True)(fn)
