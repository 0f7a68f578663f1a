"""Small spatial-algebra helpers shared by every module, compiled (math/compiled.py).

Convention (docs/method.md): twists and wrenches are stacked linear part first,
v = [pdot; omega], h = [f; mu].  Drake's spatial vectors are angular first;
`LINEAR_FIRST_ROWS` (the row permutation) and `drake_to_linear_first` are the
only places where that order is swapped.

The functions are `compiled`: callable from Python with float arrays and from
other compiled laws; `f.py_func` is the plain numpy version.  `rotate` and
`compose` are the 3x3 products written out: numba's `@` calls BLAS, whose
call costs about 0.15 us on a 3x3 product, four times these (the 1 kHz laws
make about twenty such products per tick).
"""

import numpy as np

from dualarm_drake.math.compiled import compiled

# Row permutation taking Drake's [w; v] to the method's [v; w].
LINEAR_FIRST_ROWS = np.array([3, 4, 5, 0, 1, 2])
LINEAR_FIRST_ROWS.flags.writeable = False


@compiled
def skew(x):
    """S(x): the 3x3 matrix with S(x) @ y == np.cross(x, y) (x a float 3-vector)."""
    return np.array([0.0, -x[2], x[1], x[2], 0.0, -x[0], -x[1], x[0], 0.0]).reshape(3, 3)


@compiled
def vee(M):
    """The 3-vector x with S(x) = (M - M^T)/2 for a 3x3 M (x = vee(M) if M is skew)."""
    return np.array([0.5 * (M[2, 1] - M[1, 2]), 0.5 * (M[0, 2] - M[2, 0]), 0.5 * (M[1, 0] - M[0, 1])])


@compiled
def drake_to_linear_first(J_or_V):
    """Reorders the 6 rows of a Drake spatial Jacobian/velocity ([w; v]) to [v; w] (a copy)."""
    return J_or_V[LINEAR_FIRST_ROWS]


@compiled
def rotate(R, x):
    """R x for a 3x3 R and a 3-vector x (R @ x)."""
    return np.array([
        R[0, 0] * x[0] + R[0, 1] * x[1] + R[0, 2] * x[2],
        R[1, 0] * x[0] + R[1, 1] * x[1] + R[1, 2] * x[2],
        R[2, 0] * x[0] + R[2, 1] * x[1] + R[2, 2] * x[2],
    ])


@compiled
def compose(A, B):
    """A B for 3x3 A and B (A @ B)."""
    C = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
    return C
