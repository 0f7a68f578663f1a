"""Small spatial-algebra helpers shared by every module.

Convention (method.md): twists and wrenches are stacked linear part first,
v = [pdot; omega], h = [f; mu].  Drake's spatial vectors are angular first;
`LINEAR_FIRST_ROWS` (the row permutation) and `drake_to_linear_first` are the
only places where that order is swapped.
"""

import numpy as np


def skew(x):
    """S(x): the 3x3 matrix with S(x) @ y == np.cross(x, y)."""
    x = np.asarray(x, dtype=float)
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


# Row permutation taking Drake's [w; v] to the method's [v; w].
LINEAR_FIRST_ROWS = np.r_[3:6, 0:3]


def drake_to_linear_first(J_or_V):
    """Reorders the 6 rows of a Drake spatial Jacobian/velocity ([w; v]) to [v; w]."""
    return np.asarray(J_or_V)[LINEAR_FIRST_ROWS]
