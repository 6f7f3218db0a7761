"""The joint velocity box one differential IK step may use (DESIGN.md §5).

Every back-end of the differential IK works inside the same bounds, built here in two
layers: :func:`JointVelocityBounds`, the velocity limits tightened by the braking bound
(they depend on the position command and the step only, and are what Drake's
``DoDifferentialInverseKinematics`` is given as its velocity limits), and
:func:`StepBounds` (:func:`StepLimits`), which adds the position and acceleration
limits over one step for the back-ends that build their own program.
:func:`BrakingVelocity` is the command when no velocity is found.
"""

import numpy as np


def BrakingVelocityBounds(distance_to_lower, distance_to_upper, acceleration, period):
    """Largest joint speeds from which the joint can still stop before its limits.

    The command changes by at most a·h per period h and moves the joint by h·q̇ each
    period. Braking from q̇ = x·a·h (q̇, q̇ − a·h, ..., then the remainder) covers
    a·h²·((j+1)·x − j(j+1)/2), j = floor(x), which is at most
    g(q̇) = a·h²·((x² + x)/2 + 1/8) = (q̇ + a·h/2)² / (2a). Requiring g(q̇) ≤ d gives

        q̇ ≤ sqrt(2·a·d) − a·h/2.

    The bound is invariant: g(q̇ − a·h) = g(q̇) − h·q̇ exactly, so after a step taken at
    the bound, braking by a·h meets the bound at the new distance again, and the QP stays
    feasible all the way to rest at the limit. It also implies q + h·q̇ ≤ q_max. (A plain
    position bound lets the joint arrive too fast to stop within one period, and the QP
    then has no solution.)

    Returns (lower, upper) velocity bounds, lower ≤ 0 ≤ upper.
    """
    half_ah = 0.5 * acceleration * period
    d_lower = np.maximum(np.asarray(distance_to_lower, dtype=float), 0.0)
    d_upper = np.maximum(np.asarray(distance_to_upper, dtype=float), 0.0)
    upper = np.maximum(np.sqrt(2.0 * acceleration * d_upper) - half_ah, 0.0)
    lower = -np.maximum(np.sqrt(2.0 * acceleration * d_lower) - half_ah, 0.0)
    return lower, upper


def JointVelocityBounds(parameters, q_command, time_step):
    """(v_lower, v_upper): the velocity limits of ``parameters`` (DifferentialIKParameters),
    tightened by :func:`BrakingVelocityBounds` at the position command ``q_command`` when
    ``brake_before_position_limits``, for a step of ``time_step`` s."""
    v_lower = -parameters.velocity_limit
    v_upper = parameters.velocity_limit.copy()
    if parameters.brake_before_position_limits:
        # On the position command, not the measurement: it is what the robot is sent.
        brake_lower, brake_upper = BrakingVelocityBounds(
            q_command - parameters.position_lower, parameters.position_upper - q_command,
            parameters.acceleration_limit, time_step)
        v_lower = np.maximum(v_lower, brake_lower)
        v_upper = np.minimum(v_upper, brake_upper)
    return v_lower, v_upper


def StepLimits(parameters, q_command, v_previous, v_lower, v_upper, time_step):
    """(lower, upper): the joint velocity bounds for one step, position limits,
    velocity (and braking) bounds and acceleration from the previous command, even
    where lower > upper (see StepBounds)."""
    h = time_step
    lower = np.maximum(np.maximum(
        (parameters.position_lower - q_command) / h, v_lower),
        v_previous - parameters.acceleration_limit * h)
    upper = np.minimum(np.minimum(
        (parameters.position_upper - q_command) / h, v_upper),
        v_previous + parameters.acceleration_limit * h)
    return lower, upper


def StepBounds(parameters, q_command, v_previous, v_lower, v_upper, time_step):
    """Joint velocity bounds for one step (StepLimits); None when they are empty."""
    lower, upper = StepLimits(parameters, q_command, v_previous, v_lower, v_upper,
                              time_step)
    return None if np.any(lower > upper) else (lower, upper)


def BrakingVelocity(v_previous, acceleration_limit, time_step):
    """The command when no velocity is found: each joint's previous command moved towards
    zero by at most a·h. Stopping dead would step the velocity by more than the
    acceleration limit allows (a single failed tick on a tool turning at 4 rad/s was
    such a step); braking never speeds a joint up, and the braking bound the previous
    command met keeps the joint able to stop before its position limit. Zero when the
    previous command is not finite."""
    step = acceleration_limit * time_step
    if not np.all(np.isfinite(v_previous)):
        return np.zeros(len(v_previous))
    return v_previous - np.clip(v_previous, -step, step)
