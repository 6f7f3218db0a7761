"""The arm's joint count, the check every joint vector passes, and the robot cycles one
tick covers: facts every layer shares, written once (plain numpy: the controller
emulator's process imports it without Drake)."""

import math

import numpy as np

# Joints of the arms this package drives (ABB's 6-axis robots; EGM joint mode).
NUM_JOINTS = 6


def CheckJointVector(name: str, value, size: int = NUM_JOINTS) -> np.ndarray:
    """``value`` as a float vector of ``size`` finite entries; ValueError naming
    ``name`` and what is wrong (its size, or its first entry that is not finite)."""
    vector = np.asarray(value, dtype=float).reshape(-1)
    if vector.shape != (size,):
        raise ValueError(f"{name} must have {size} entries, got {vector.shape[0]}")
    # A sum is finite only if every entry is (a third of the cost of np.isfinite on six;
    # the station checks several vectors a tick); a sum that overflows is looked into.
    if not math.isfinite(sum(vector.tolist())):
        finite = np.isfinite(vector)
        if not finite.all():
            bad = int(np.flatnonzero(~finite)[0])
            raise ValueError(f"{name}[{bad}] is not finite ({vector[bad]})")
    return vector


def ElapsedPeriods(last: float, now: float, period: float,
                   max_periods: int | None = None) -> int:
    """Whole periods from the update at ``last`` to the one at ``now`` (at least 1; 1 on
    the first update, ``last`` not finite), at most ``max_periods``: a loop driven by the
    robot's messages skips the cycles it was too late for, and a command must still
    advance at the rate it says."""
    if not math.isfinite(last):
        return 1
    periods = max(1, int(round((now - last) / period)))
    return periods if max_periods is None else min(periods, max_periods)
