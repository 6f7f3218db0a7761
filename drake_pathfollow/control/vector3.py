"""3-vectors as tuples of three floats, for the maths of one control tick.

A numpy operation on a (3,) array costs about a microsecond of call overhead, ten times
the arithmetic it does; a control tick does a few hundred of them, and on the real cell
that time competes with everything else on the PC (issue #13: the chain on one
measurement must fit in a fraction of the station's own time). These helpers do the
same arithmetic on plain floats, in the same order as the numpy code they replace
(a·b = a₀b₀ + a₁b₁ + a₂b₂), so results agree with it to the last bits.
"""

import math

ZERO = (0.0, 0.0, 0.0)


def Floats(v) -> tuple:
    """Any 3-vector (array, list, tuple) as a tuple of three floats."""
    return (float(v[0]), float(v[1]), float(v[2]))


def Dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def Cross(a, b) -> tuple:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def Norm(a) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def Add(a, b) -> tuple:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def Sub(a, b) -> tuple:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def Scale(k: float, a) -> tuple:
    return (k * a[0], k * a[1], k * a[2])


def Divide(a, k: float) -> tuple:
    """a / k (divided, not multiplied by 1/k: the numpy code's rounding)."""
    return (a[0] / k, a[1] / k, a[2] / k)


def AddScaled(a, k: float, b) -> tuple:
    """a + k·b."""
    return (a[0] + k * b[0], a[1] + k * b[1], a[2] + k * b[2])


def Unit(a) -> tuple:
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    return (a[0] / n, a[1] / n, a[2] / n)


def Rotate(R, a) -> tuple:
    """R·a for R a 3×3 nested sequence of floats (rows)."""
    r0, r1, r2 = R
    return (r0[0] * a[0] + r0[1] * a[1] + r0[2] * a[2],
            r1[0] * a[0] + r1[1] * a[1] + r1[2] * a[2],
            r2[0] * a[0] + r2[1] * a[1] + r2[2] * a[2])
