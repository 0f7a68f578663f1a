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

Cost.  The first run after an install compiles every law: about 35 s on the
project's 2-core machine for a force-loop scenario (the old hand-unrolled
kernels took 13-15 s); the machine code is then cached on disk next to the
sources (`cache=True`, numba's `__pycache__`), and a later run of the same
scenario starts in about 1.5 s.  Any change of the package's sources drops the
cache (below), so the next run compiles again.
"""

import hashlib
from pathlib import Path

from numba import njit

_PACKAGE = Path(__file__).resolve().parents[1]


def drop_stale_machine_code(package: Path = _PACKAGE) -> None:
    """Deletes numba's cached machine code when any source of the package changed.

    numba keys a cached function on its own file's time stamp only, so a law that
    calls a compiled function of another module (clik_law -> math.cooperative)
    would keep running the old machine code after that module is edited or
    updated by a checkout.  The cache is therefore kept for one digest of all the
    package's sources (a stamp in the package's __pycache__); a read-only
    install, whose sources do not change, just keeps numba's own behaviour."""
    digest = hashlib.sha256()
    for source in sorted(package.rglob("*.py")):
        digest.update(str(source.relative_to(package)).encode())
        digest.update(source.read_bytes())
    stamp = package / "__pycache__" / "compiled-sources.sha256"
    try:
        if stamp.is_file() and stamp.read_text() == digest.hexdigest():
            return
        for cached in package.rglob("__pycache__/*.nb[ci]"):
            cached.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(digest.hexdigest())
    except OSError:
        pass  # not writable: numba then caches elsewhere, and these sources are fixed


drop_stale_machine_code()


def compiled(fn):
    """The compiled law (numba, cached on disk); `fn` itself stays at `.py_func`."""
    return njit(cache=True)(fn)
