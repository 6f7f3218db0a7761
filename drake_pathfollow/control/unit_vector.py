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
