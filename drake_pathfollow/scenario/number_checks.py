"""Checks of one value of a scenario (a number within bounds, a vector, a position in
metres), each raising ScenarioError that names the key and says what to write."""

import math

from drake_pathfollow.scenario.config import ScenarioError


def IsFinite(value) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer too large for a float
        return False


def Clipped(text: str, size: int = 80) -> str:
    # A message stays one readable line, whatever the document holds.
    return text if len(text) <= size else text[:size] + "..."


def CheckUnitVector(name: str, v: list[float], where: str) -> None:
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise ScenarioError(f"{where}: {name} must be 3 finite numbers, got {v}")
    if abs(math.sqrt(sum(x * x for x in v)) - 1.0) > 1e-6:
        raise ScenarioError(f"{where}: {name} must be a unit vector, got {v}")


def RadiansText(degrees: float) -> str:
    """``degrees`` in radians, to four places (1e300° in %g, not 300 digits)."""
    value = math.radians(degrees)
    return f"{value:.4f}" if abs(value) < 1e6 else f"{value:.4g}"


def CheckNumber(where: str, name: str, value, *, above=None, at_least=None, below=None,
                at_most=None, unit: str = "") -> None:
    """Raises ScenarioError naming ``name`` unless ``value`` is a finite number within
    the bounds given (``above``/``below`` exclusive, ``at_least``/``at_most`` not)."""
    ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
          and IsFinite(value)
          and (above is None or value > above) and (at_least is None or value >= at_least)
          and (below is None or value < below) and (at_most is None or value <= at_most))
    if ok:
        return
    low = (f"({above:g}" if above is not None else
           f"[{at_least:g}" if at_least is not None else None)
    high = (f"{below:g})" if below is not None else
            f"{at_most:g}]" if at_most is not None else None)
    if low and high:
        bounds = f"in {low}, {high}"
    elif low:
        bounds = f"> {above:g}" if above is not None else f">= {at_least:g}"
    elif high:
        bounds = f"< {below:g}" if below is not None else f"<= {at_most:g}"
    else:
        bounds = "finite"
    # "> 0 m/s", but "> 0 (1/s)": a unit that starts with a digit reads as a number.
    unit = (f" ({unit})" if unit[:1].isdigit() else f" {unit}") if unit else ""
    # inf is > 0: "must be > 0, got inf" would read as a contradiction.
    finite = ("a finite number " if bounds != "finite"
              and isinstance(value, (int, float)) and not IsFinite(value) else "")
    # A string (set from code, or quoted in YAML) is said as one: "got 0.02" read as
    # a contradiction.
    got = (Clipped(str(value)) if isinstance(value, (int, float))
           else f"{Clipped(repr(value))} (a {type(value).__name__}, not a number)")
    raise ScenarioError(f"{where}: {name} must be {finite}{bounds}{unit}, got {got}")


def CheckVector(where: str, name: str, v, size: int) -> None:
    if (len(v) != size
            or not all(isinstance(x, (int, float)) and IsFinite(x) for x in v)):
        raise ScenarioError(
            f"{where}: {name} must be {size} finite numbers, got {Clipped(repr(v))}")


def CheckMetres(where: str, name: str, v) -> None:
    """A position (X_WP.translation, start_offset) within the cell: the arms here reach
    under 1 m and a cell is a few metres across, so a coordinate beyond
    points_io.MAXIMUM_COORDINATE (10 m, the bound of a points file's too) is a slip of
    units. Unrefused, 1e300 m swallowed the path's own coordinates in round-off, and the
    run blamed the path ("reverses at control point 5")."""
    from drake_pathfollow.path.points_io import MAXIMUM_COORDINATE

    largest = max(abs(float(x)) for x in v)
    if largest > MAXIMUM_COORDINATE:
        in_mm = (f": is it in mm? ({largest:g} mm is {largest / 1000:g} m)"
                 if largest / 1000 <= MAXIMUM_COORDINATE else "")
        raise ScenarioError(
            f"{where}: {name} is in metres, and {largest:g} m is more than the "
            f"{MAXIMUM_COORDINATE:g} m a cell spans (the robots here reach under 1 m)"
            f"{in_mm}")
