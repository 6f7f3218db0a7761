"""A number written with its unit ("5 mm", "8mm/s", "30 deg"), read as what to write.

Scenarios and options take SI numbers without units (DESIGN.md: SI inside). A user who
writes ``smoothing: 5 mm`` or ``--speed 10mm/s`` has said what they mean in a form the
loader cannot take; :func:`SpelledWithUnit` reads it so that the refusal can say what to
write instead (0.005, 0.01), never so that it is accepted: a unit in one field and not
in the next is how a 1000× error reaches a robot.
"""

import math
import re
from typing import NamedTuple


class SpelledNumber(NamedTuple):
    """A number written with its unit, as the same quantity in SI."""

    si_value: float
    si_unit: str


# unit as written (lower case, spaces removed) -> (SI unit, scale to SI).
_UNITS = {
    "m": ("m", 1.0), "cm": ("m", 1e-2), "mm": ("m", 1e-3), "um": ("m", 1e-6),
    "µm": ("m", 1e-6), "μm": ("m", 1e-6), "in": ("m", 0.0254),
    "m/s": ("m/s", 1.0), "mm/s": ("m/s", 1e-3), "cm/s": ("m/s", 1e-2),
    "m/min": ("m/s", 1.0 / 60.0), "mm/min": ("m/s", 1e-3 / 60.0),
    "m/s^2": ("m/s²", 1.0), "m/s2": ("m/s²", 1.0), "m/s²": ("m/s²", 1.0),
    "mm/s^2": ("m/s²", 1e-3), "mm/s2": ("m/s²", 1e-3), "mm/s²": ("m/s²", 1e-3),
    "rad": ("rad", 1.0), "mrad": ("rad", 1e-3), "deg": ("rad", math.pi / 180.0),
    "°": ("rad", math.pi / 180.0), "degrees": ("rad", math.pi / 180.0),
    "rad/s": ("rad/s", 1.0), "deg/s": ("rad/s", math.pi / 180.0),
    "°/s": ("rad/s", math.pi / 180.0),
    "s": ("s", 1.0), "ms": ("s", 1e-3), "us": ("s", 1e-6), "µs": ("s", 1e-6),
    "min": ("s", 60.0),
    "hz": ("Hz", 1.0), "khz": ("Hz", 1e3),
    # "Nm" is left out: "nm" would also read as nanometres.
    "n": ("N", 1.0), "kn": ("N", 1e3), "n·m": ("N·m", 1.0), "n*m": ("N·m", 1.0),
    "kg": ("kg", 1.0), "g": ("kg", 1e-3),
}

_NUMBER_AND_UNIT = re.compile(
    r"^([-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:e[-+]?[0-9]+)?)(.+)$")


def SpelledWithUnit(text: str, *, si_units: tuple[str, ...] | None = None
                    ) -> SpelledNumber | None:
    """``text`` read as a number with a unit, or None if it is not one.

    Args:
        text: what the user wrote ("5 mm", "8mm/s", "-30 deg").
        si_units: the SI units the value may be in (("m/s",) for a speed); None for any.
    """
    if not isinstance(text, str):
        return None
    match = _NUMBER_AND_UNIT.match(text.strip().replace(" ", "").lower())
    if match is None:
        return None
    number, unit = match.groups()
    si = _UNITS.get(unit)
    if si is None or (si_units is not None and si[0] not in si_units):
        return None
    value = float(number)
    if not math.isfinite(value):
        return None
    return SpelledNumber(value * si[1], si[0])


def WithoutUnitHint(text) -> str:
    """A clause for a refusal of ``text`` written with a unit (": write 0.005 (m) for
    5 mm; values are SI numbers without units"), or "" if it has none."""
    spelled = SpelledWithUnit(text)
    if spelled is None:
        return ""
    return (f": write {spelled.si_value:g} ({spelled.si_unit}) for {text.strip()}; "
            "values are SI numbers without units")
