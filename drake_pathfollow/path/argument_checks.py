"""Checks of the path generators' arguments: each returns the value as the type the
generator computes with, and every bad value raises ValueError naming the argument.

Scenario YAML hands generator arguments over as floats, so :func:`integer` accepts an
integral float such as 3.0 for 3.
"""

import math

from drake_pathfollow.path.points_io import MAX_POINTS

# The most control points a generator may make: as many as a points file may hold
# (MAX_POINTS), so that no generated path is larger than one a user may give. Before
# it, helix turns 1e9 ended in numpy's MemoryError and turns 1e4 (840 000 points, 2.5 km
# of path) built for over ten minutes in 4.4 GB.
MAX_GENERATED_POINTS = MAX_POINTS


def positive(name: str, value) -> float:
    """``value`` as a finite float > 0."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0, got {value}")
    return value


def finite(name: str, value) -> float:
    """``value`` as a finite float."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


def integer(name: str, value, minimum: int) -> int:
    """``value`` as an int >= ``minimum``; an integral float (3.0) counts."""
    # Scenario YAML hands generator arguments over as floats: accept 3.0 for 3.
    try:
        as_float = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if not (math.isfinite(as_float) and as_float == round(as_float)):
        raise ValueError(f"{name} must be an integer, got {value}")
    if as_float < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {int(as_float)}")
    return round(as_float)


def fraction_range(start_name: str, start, end_name: str, end) -> tuple[float, float]:
    """(start, end) as fractions with 0 <= start < end <= 1."""
    lo, hi = finite(start_name, start), finite(end_name, end)
    if not 0.0 <= lo <= 1.0:
        raise ValueError(f"{start_name} must be a fraction in [0, 1], got {lo}")
    if not lo < hi <= 1.0:
        raise ValueError(f"{end_name} must be in ({start_name}={lo}, 1], got {hi}")
    return lo, hi


def point_count(count: float, arguments: str) -> int:
    """The number of control points ``count`` (a float: it may be huge or inf), at least
    4, or ValueError saying that ``arguments`` (the generator's arguments it comes from,
    with their values) make more than MAX_GENERATED_POINTS. Called before anything of
    that size is made."""
    if not count <= MAX_GENERATED_POINTS:
        raise ValueError(
            f"{arguments} make {count:.3g} control points, more than the "
            f"{MAX_GENERATED_POINTS:,} a points file may hold: a path that long is no "
            "workpiece's (fewer passes or turns, a smaller part or a larger "
            "point_spacing)")
    return max(4, math.ceil(count))
