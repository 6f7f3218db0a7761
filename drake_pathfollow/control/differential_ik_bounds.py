"""The joint velocity box one differential IK step may use (DESIGN.md §5).

Every back-end of the differential IK works inside the same bounds, built here in two
layers: :func:`JointVelocityBounds`, the velocity limits tightened by the braking bound
(they depend on the position command and the step only, and are what Drake's
``DoDifferentialInverseKinematics`` is given as its velocity limits), and
:func:`StepBounds` (:func:`StepLimits`), which adds the position and acceleration
limits over one step for the back-ends that build their own program.
:class:`StepLimitsInFloats` is both layers at once, joint by joint on Python floats, for
the control tick. :func:`BrakingVelocity` is the command when no velocity is found.
"""

# ruff: noqa: FURB136, PLR1730 — the control tick's float code compares instead of
# calling max() and min(): the same values, a third of the cost.

import math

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


class StepLimitsInFloats:
    """``StepLimits(parameters, q, v, *JointVelocityBounds(parameters, q, h), h)`` on
    lists of floats, for the closed-form route of the control tick.

    On six joints numpy's per-call overhead is most of the cost of the two functions
    (~20 ops of ~0.5 µs each); here every joint takes the same IEEE operations in the
    same order (math.sqrt and numpy's sqrt are both correctly rounded), so the bounds
    are the same to the bit (tests/test_differential_ik_fast_route.py).
    """

    def __init__(self, parameters):
        self._lower = parameters.position_lower.tolist()
        self._upper = parameters.position_upper.tolist()
        self._velocity = parameters.velocity_limit.tolist()
        self._acceleration = parameters.acceleration_limit.tolist()
        self._brake = parameters.brake_before_position_limits
        self._step, self._constants = None, None

    def _Constants(self, h):
        # Per joint (a·h/2, 2a, a·h, far), kept while the step stays the same: the
        # products StepLimits and BrakingVelocityBounds form, each as they form it, and
        # the distance from a limit at and beyond which the braking bound, as computed,
        # is at least the velocity limit (so that it cannot tighten it). Every operation
        # of the bound (×, sqrt, −) rounds monotonically, so checking the computed bound
        # at ``far`` itself proves it for every larger distance.
        if self._step != h:
            constants = []
            for a, v_max in zip(self._acceleration, self._velocity):
                half_ah, two_a = 0.5 * a * h, 2.0 * a
                far = (v_max + half_ah) ** 2 / two_a * (1.0 + 1e-9)
                while math.sqrt(two_a * far) - half_ah < v_max:
                    far = math.nextafter(far, math.inf)
                constants.append((half_ah, two_a, a * h, far))
            self._step, self._constants = h, constants
        return self._constants

    def __call__(self, q_command, v_previous, time_step):
        """(lower, upper) lists for the step ``time_step`` s from the position command
        ``q_command`` and the previous velocity command ``v_previous`` (lists); lower
        may exceed upper (as StepLimits)."""
        h = time_step
        lower, upper = [], []
        sqrt = math.sqrt
        brake_before_limits = self._brake
        constants = self._constants if h == self._step else self._Constants(h)
        for q, v, q_min, q_max, v_max, (half_ah, two_a, ah, far) in zip(
                q_command, v_previous, self._lower, self._upper, self._velocity,
                constants):
            # JointVelocityBounds: the velocity limit, tightened by BrakingVelocityBounds
            # (only nearer a limit than ``far`` can it tighten it).
            v_low, v_high = -v_max, v_max
            if brake_before_limits:
                d_low, d_high = q - q_min, q_max - q
                if d_high < far:
                    brake = sqrt(two_a * (d_high if d_high > 0.0 else 0.0)) - half_ah
                    brake = brake if brake > 0.0 else 0.0
                    if brake < v_high:
                        v_high = brake
                if d_low < far:
                    brake = sqrt(two_a * (d_low if d_low > 0.0 else 0.0)) - half_ah
                    brake = -(brake if brake > 0.0 else 0.0)
                    if brake > v_low:
                        v_low = brake
            # StepLimits: the position limits over the step, then the acceleration limit.
            bound = (q_min - q) / h
            low = v_low if v_low > bound else bound
            bound = (q_max - q) / h
            high = v_high if v_high < bound else bound
            bound = v - ah
            lower.append(bound if bound > low else low)
            bound = v + ah
            upper.append(bound if bound < high else high)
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
