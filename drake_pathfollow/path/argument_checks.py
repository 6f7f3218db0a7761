"""Checks of the path generators' arguments: each returns the value as the type the
generator computes with, and every bad value raises ValueError naming the argument.

Scenario YAML hands generator arguments over as floats, so :func:`integer` accepts an
integral float such as 3.0 for 3.
"""

import math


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
