"""One step of a joint-space stop: the law every part of a hold shares.

The differential IK, the joint move and the EGM station's supervisor each decelerate
their last command with it, so that what they hold agrees to the last bit and a hold
never steps a reference (to the measurement or anywhere else).
"""

import numpy as np


def BrakeStep(q, v, acceleration_limit, step, lower=None, upper=None):
    """(q, v) one ``step`` (s) later when each joint's speed moves towards zero by at
    most ``acceleration_limit`` * step: v' = v - clip(v, ±a·h), q' = q + h·v' (clipped
    to [lower, upper] when given). At rest it stays where it is."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    dv = np.asarray(acceleration_limit, dtype=float) * step
    v_next = v - np.clip(v, -dv, dv)
    q_next = q + step * v_next
    if lower is not None:
        q_next = np.clip(q_next, lower, upper)
    return q_next, v_next
