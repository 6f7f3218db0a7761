"""The check every tool-frame axis given to a controller goes through."""

import numpy as np


def UnitVector(v, name: str, owner: str = "") -> np.ndarray:
    """``v`` as a float (3,) array; ValueError naming ``owner`` and ``name`` unless it is
    three finite numbers of length 1 (to 1e-6)."""
    v = np.asarray(v, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or abs(np.linalg.norm(v) - 1) > 1e-6:
        prefix = f"{owner}: " if owner else ""
        raise ValueError(f"{prefix}{name} must be a unit 3-vector, got {v}")
    return v


def ToolAxes(travel_axis_E, approach_axis_E, owner: str) -> tuple[np.ndarray, np.ndarray]:
    """The travel and approach axes (in E) a controller was given, checked: unit
    3-vectors and orthogonal (to 1e-6), else ValueError naming ``owner``."""
    a_E = UnitVector(travel_axis_E, "travel_axis_E", owner)
    b_E = UnitVector(approach_axis_E, "approach_axis_E", owner)
    if abs(a_E @ b_E) > 1e-6:
        raise ValueError(f"{owner}: travel_axis_E and approach_axis_E must be orthogonal")
    return a_E, b_E
