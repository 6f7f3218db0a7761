"""The unit a metric is shown in, decided once from its key.

metrics.json keeps SI values, the unit in the key's suffix: ``_m`` metres, ``_mps``
metres per second, ``_rad`` radians, ``_rad_s`` radians per second, ``_s`` seconds,
``_percent`` percent (and ``_deg``,
derived in a table for joint travel, degrees). A table shows
lengths in mm, speeds in mm/s, angles in mrad, and durations in s, except the
per-tick timings (a key with the word ``tick``, ``cycle``, ``response`` or ``gap``:
``tick_compute_p99_s``, ``egm_cycle_max_s``, ``egm_response_p50_s``, ``robot_gap_max_s``),
which are milliseconds long and shown in ms. Any other key (``ik_alpha_min``, counts,
``path_completed``, ``realtime_factor``) has no unit: scale 1.

Each table keeps its own choice of keys, column names and number formats, and takes the
scale and unit from here: ``DisplayUnit(key)`` and ``Header(key, name)``.
"""

from typing import NamedTuple


class Unit(NamedTuple):
    """A metric's display: ``value * scale`` in ``unit`` ("" for none)."""
    scale: float
    unit: str


NO_UNIT = Unit(1, "")

# SI suffix of a metrics key -> its display.
_BY_SUFFIX = {
    "m": Unit(1e3, "mm"),
    "mps": Unit(1e3, "mm/s"),
    "rad": Unit(1e3, "mrad"),
    "s": Unit(1, "s"),
    "percent": Unit(1, "%"),
    "deg": Unit(1, "°"),
}
# The words of a ``_s`` key that make it a per-tick timing, shown in ms.
_TIMING_WORDS = frozenset({"tick", "cycle", "response", "gap"})
_MILLISECONDS = Unit(1e3, "ms")
_RADIANS_PER_SECOND = Unit(1, "rad/s")


def DisplayUnit(key: str) -> Unit:
    """(scale, unit) a metric ``key`` of metrics.json is shown in: see the module's
    docstring for the rule."""
    words = key.split("_")
    if len(words) < 2:
        return NO_UNIT
    if words[-2:] == ["rad", "s"] and len(words) > 2:
        # A joint speed (joint_speed_max_rad_s), not a time: shown as it is.
        return _RADIANS_PER_SECOND
    unit = _BY_SUFFIX.get(words[-1], NO_UNIT)
    if words[-1] == "s" and _TIMING_WORDS.intersection(words[:-1]):
        return _MILLISECONDS
    return unit


def Header(key: str, name: str) -> str:
    """A column's header: "name (unit)", or just ``name`` for a key without a unit."""
    unit = DisplayUnit(key).unit
    return f"{name} ({unit})" if unit else name
