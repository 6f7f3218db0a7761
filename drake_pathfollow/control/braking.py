"""One step of a joint-space stop: the law every part of a hold shares.

The differential IK, the joint move and the EGM station's supervisor each decelerate
their last command with it, so that what they hold agrees to the last bit and a hold
never steps a reference (to the measurement or anywhere else).
"""

import math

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


def ApproachStep(q, v, target, acceleration_limit, speed_limit, step):
    """(q, v) one ``step`` (s) later on the fastest rest-to-rest way to ``target``
    within ``acceleration_limit`` and ``speed_limit``, each joint on its own: positions
    step by s = h·v, and a step differs from the last by at most a·h² (so do the
    speeds, by a·h), the speed taken from how far the joint can still brake in whole
    steps; within one such change of the target it lands there, and then rests (v 0).
    At the target at rest it stays. Lists or arrays of floats; returns lists."""
    h = float(step)
    q_next, v_next = [], []
    for q_i, v_i, goal, a, top in zip(np.asarray(q, dtype=float).tolist(),
                                      np.asarray(v, dtype=float).tolist(),
                                      np.asarray(target, dtype=float).tolist(),
                                      np.asarray(acceleration_limit, dtype=float).tolist(),
                                      np.asarray(speed_limit, dtype=float).tolist()):
        d = goal - q_i
        s = v_i * h
        change = a * h * h
        if abs(d) <= change and abs(d - s) <= change:
            # The last step (0 once there): the next one, to rest, is within a·h² too.
            q_next.append(goal)
            v_next.append(d / h)
            continue
        # Steps m·a·h², (m − 1)·a·h², ... down to 0 cover a·h²·m(m + 1)/2: the largest
        # m that stops within |d|.
        m = math.sqrt(0.25 + 2.0 * abs(d) / change) - 0.5
        wanted = math.copysign(min(top * h, m * change), d)
        s_next = s + min(max(wanted - s, -change), change)
        q_next.append(q_i + s_next)
        v_next.append(s_next / h)
    return q_next, v_next
