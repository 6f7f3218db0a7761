"""The ABB controller's response to EGM joint references, as plain numpy (no Drake).

Shared by the simulated station (:mod:`drake_pathfollow.station.sim_egm_robot`) and the
controller emulator that speaks EGM over UDP, so both lag the same way.

Model (one EGM cycle of period T, cycle k at t_k = k T, per joint):

1. :class:`JointLimitEnforcer` clamps the sampled references as a controller does:
   positions into [lower, upper], speeds to the max joint speed, the position step per
   cycle to ``velocity_max * T``, and a speed that would carry the reference out of the
   limits within the cycle. It returns which joints it clamped; it never lets a
   reference through beyond a limit, and never clamps without saying so.
2. :class:`EgmLagModel`: the controller carries each position reference along its speed
   reference until the next one (first-order hold), delays by D = n T, and lags by τ:

       u(t_k + s) = c_k + d_k s  on 0 <= s < T,   (c_k, d_k) = (q_ref, v_ref)_{k-n}
       τ dy/dt = u(t) - y(t)

   solved exactly inside each cycle (:func:`LagBetweenCycles`):

       y(s) = c + d (s - τ) + (y_0 - c + d τ) exp(-s/τ).

   A ramp whose speed reference is its slope is then followed exactly D + τ behind in
   steady state; position references alone (v_ref = 0) give a staircase, followed
   D + T / (1 - exp(-T/τ)) ≈ D + τ + T/2 behind. The commanded speed is dy/dt, so the
   commanded position and speed always agree.

   The delay must be a whole number of cycles: n = round(D / T), and a D farther than
   1e-6 T from n T raises ``ValueError`` (a controller that samples every T cannot delay
   by a fraction of it; refusing is clearer than rounding silently).

   :meth:`EgmLagModel.reset` sets the state at t_0; :meth:`EgmLagModel.step`, called at
   t_k for k = 1, 2, ..., takes the references sampled at t_k and returns the arm
   state the command reached at t_k, [y(t_k); dy/dt(t_k⁻)]: it depends only on
   references sampled before t_k. A reference sampled at t_k starts to move the
   command at t_k + D and shows first in the sample returned one cycle later.
"""

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from drake_pathfollow.control.joint_vectors import CheckJointVector

# How far from a whole number of cycles a delay may be, as a fraction of the period;
# covers floating-point noise in D / T (0.012 / 0.004 = 3.0000000000000004).
DELAY_CYCLE_TOLERANCE = 1e-6


def DelayCycles(delay: float, period: float) -> int:
    """The delay as a whole number of cycles; ValueError if it is not one."""
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f"period must be > 0 s, got {period}")
    if not (np.isfinite(delay) and delay >= 0):
        raise ValueError(f"delay must be >= 0 s, got {delay}")
    cycles = int(round(delay / period))
    if abs(delay / period - cycles) > DELAY_CYCLE_TOLERANCE:
        raise ValueError(
            f"delay {delay} s is not a whole number of EGM cycles of {period} s "
            f"(nearest: {cycles} cycles = {cycles * period} s)")
    return cycles


def StepsPerCycle(period: float, step: float) -> int:
    """How many plant steps of ``step`` s make one cycle of ``period`` s, a whole number
    to within 1e-6 of a step (as the scenario's check); ValueError if it is not one."""
    if not step > 0:
        raise ValueError(f"step must be > 0 s, got {step}")
    steps = int(round(period / step))
    if steps < 1 or abs(period / step - steps) > 1e-6:
        raise ValueError(f"period ({period} s) must be a whole number of steps ({step} s)")
    return steps


class EgmLagModel:
    """Pure delay of whole EGM cycles, then a first-order lag solved exactly for the
    speed-interpolated references.

    State: the command [y; dy/dt] at the last cycle, the held reference (c, d) of the
    current cycle and the delay line of the last n references. Call :meth:`reset`
    once, then :meth:`step` once per cycle.
    """

    def __init__(self, num_joints: int, period: float, delay: float,
                 time_constant: float):
        if int(num_joints) != num_joints or num_joints < 1:
            raise ValueError(f"num_joints must be a positive integer, got {num_joints}")
        if not (np.isfinite(time_constant) and time_constant > 0):
            raise ValueError(f"time_constant must be > 0 s, got {time_constant}")
        self.num_joints = int(num_joints)
        self.delay_cycles = DelayCycles(delay, period)
        self.period = float(period)
        self.delay = self.delay_cycles * self.period
        self.time_constant = float(time_constant)
        self.reset(np.zeros(self.num_joints))

    def reset(self, q, v=None) -> None:
        """Puts the command at ``q``, at rest, or, with ``v``, moving at speed ``v`` as
        if it had followed the ramp of slope ``v`` for ever (references D + τ ahead)."""
        q = CheckJointVector("q", q, self.num_joints)
        v = np.zeros(self.num_joints) if v is None else CheckJointVector(
            "v", v, self.num_joints)
        self._command = np.concatenate([q, v])
        lead = q + v * self.time_constant
        self._held = np.concatenate([lead, v])
        self._line = deque(np.concatenate([lead + v * self.period * (j + 1), v])
                           for j in range(self.delay_cycles))

    def step(self, q_ref, v_ref) -> tuple[np.ndarray, np.ndarray]:
        """Advances one EGM cycle with the references sampled now; returns the command
        (q_cmd, v_cmd) = (y(t_k), dy/dt(t_k⁻)) reached at this cycle."""
        reference = np.concatenate([CheckJointVector("q_ref", q_ref, self.num_joints),
                                    CheckJointVector("v_ref", v_ref, self.num_joints)])
        self._command = LagBetweenCycles(self._command, self._held, self.period,
                                         self.time_constant)
        self._line.append(reference)
        self._held = self._line.popleft()
        n = self.num_joints
        return self._command[:n].copy(), self._command[n:].copy()

    def evaluate(self, elapsed: float) -> tuple[np.ndarray, np.ndarray]:
        """(y, dy/dt⁻) at t_k + elapsed, 0 <= elapsed <= period, t_k the last
        :meth:`step`: the continuous command a servo follows inside a cycle. The speed is
        the left limit, so at elapsed 0 it is the one :meth:`step` returned."""
        self._check_elapsed(elapsed)
        n = self.num_joints
        if elapsed == 0.0:
            return self._command[:n].copy(), self._command[n:].copy()
        value = LagBetweenCycles(self._command, self._held, elapsed, self.time_constant)
        return value[:n], value[n:]

    def servo_reference(self, elapsed: float, step: float
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The command at t = t_k + elapsed as a servo with time step ``step`` h needs it:
        (y(t), (y(t) − y(t − h)) / h, (y(t + h) − 2 y(t) + y(t − h)) / h²).

        A plant integrated by semi-implicit Euler (v⁺ = v + h a, q⁺ = q + h v⁺) that
        tracks this speed and takes this acceleration lands exactly on y(t + h); with
        dy/dt and d²y/dt² instead it would fall behind by h/2 after each speed jump.

        Past the end of the cycle the next held reference is the oldest one in the delay
        line (known a cycle ahead when n >= 1); with no delay it is not sampled yet, and
        the current one is continued (exact for a ramp whose speed is its slope). Before
        the start of the cycle (elapsed < h, which a plant whose step divides the cycle
        never asks for) the command is extended back along its speed at t_k.
        """
        self._check_elapsed(elapsed)
        return ServoReferenceFromState(self.get_state(), elapsed, step,
                                       num_joints=self.num_joints, period=self.period,
                                       time_constant=self.time_constant)

    def _check_elapsed(self, elapsed: float) -> None:
        if not (0.0 <= elapsed <= self.period * (1 + 1e-9)):
            raise ValueError(f"elapsed must be in [0, {self.period}] s, got {elapsed}")

    @property
    def state_size(self) -> int:
        """Length of :meth:`get_state`: command, held reference and delay line, each
        [q; v]."""
        return 2 * self.num_joints * (2 + self.delay_cycles)

    def get_state(self) -> np.ndarray:
        """The whole model state as one vector [command; held; r_{k-n+1}; ...; r_k], so a
        Drake system can keep it as discrete state and step a scratch model through it."""
        return np.concatenate([self._command, self._held, *self._line])

    def set_state(self, state) -> None:
        """Restores a vector from :meth:`get_state`."""
        state = np.asarray(state, dtype=float).reshape(-1)
        if state.size != self.state_size:
            raise ValueError(
                f"state must have {self.state_size} entries, got {state.size}")
        blocks = state.reshape(2 + self.delay_cycles, 2 * self.num_joints)
        self._command = blocks[0].copy()
        self._held = blocks[1].copy()
        self._line = deque(block.copy() for block in blocks[2:])

    @property
    def held_reference(self) -> np.ndarray:
        """(c, d) = [q; v], the delayed reference the lag follows in this cycle."""
        return self._held.copy()


def _Split(vector):
    vector = np.asarray(vector, dtype=float)
    half = vector.size // 2
    return vector[:half], vector[half:]


def _ServoStateParts(state, step: float, n: int, period: float):
    """(command [y; ẏ], held reference [c; d], the next cycle's [c; d]) of a
    get_state vector; without a delay line the next is the held ramp continued."""
    if not step > 0:
        raise ValueError(f"step must be > 0 s, got {step}")
    command, held = state[:2 * n], state[2 * n:4 * n]
    if state.size > 4 * n:
        return command, held, state[4 * n:6 * n]
    return command, held, np.concatenate([held[:n] + held[n:] * period, held[n:]])


def ServoReferenceFromState(state, elapsed: float, step: float, *, num_joints: int,
                            period: float, time_constant: float):
    """:meth:`EgmLagModel.servo_reference` computed from a :meth:`EgmLagModel.get_state`
    vector directly (a Drake system keeps that vector as its discrete state and calls
    this once per plant step; no model is rebuilt)."""
    n = num_joints
    command, held, next_held = _ServoStateParts(state, step, n, period)

    def PositionAt(offset):
        if offset < 0:
            return command[:n] + offset * command[n:]
        if offset <= period:
            return _LagPosition(command[:n], held, offset, time_constant)
        at_end = _LagPosition(command[:n], held, period, time_constant)
        return _LagPosition(at_end, next_held, offset - period, time_constant)

    before, now, after = (PositionAt(elapsed - step), PositionAt(elapsed),
                          PositionAt(elapsed + step))
    return now, (now - before) / step, (after - 2 * now + before) / step ** 2


def ServoReferencesOverCycle(state, step: float, *, num_joints: int, period: float,
                             time_constant: float) -> np.ndarray:
    """ServoReferenceFromState at each plant step of the cycle the ``state`` holds,
    elapsed = k·``step`` for k = 0 … N (N = period/step; the plant's step at the next
    cycle's time reads this cycle's state, elapsed = period), as rows [q; v; a]
    ((N + 1, 3n)), computed together: the lag's position at the N + 3 offsets
    −step … period + step once, each row's differences from those. A servo that steps
    every ``step`` asks the rows one by one; this costs about one of those asks."""
    n = num_joints
    command, held, next_held = _ServoStateParts(state, step, n, period)
    count = StepsPerCycle(period, step)
    y0 = command[:n]
    # PositionAt of ServoReferenceFromState at k·step, k = -1 … count + 1: before the
    # cycle the command extrapolated, within it (up to its end) this cycle's lag, after
    # it the next cycle's from the end's position.
    inside = step * np.arange(0, count + 1, dtype=float)[:, None]
    positions = np.empty((count + 3, n))
    positions[0] = y0 - step * command[n:]
    positions[1:-1] = _LagPositions(y0, held, inside, time_constant)
    positions[-1] = _LagPosition(_LagPosition(y0, held, period, time_constant),
                                 next_held, (count + 1) * step - period, time_constant)
    before, now, after = positions[:-2], positions[1:-1], positions[2:]
    return np.hstack((now, (now - before) / step, (after - 2 * now + before) / step ** 2))


def _LagPositions(y0, held, elapsed, time_constant: float) -> np.ndarray:
    # _LagPosition at a column of elapsed times at once (rows).
    n = y0.size
    c, d = held[:n], held[n:]
    return c + d * (elapsed - time_constant) + (y0 - c + d * time_constant) * np.exp(
        -elapsed / time_constant)


def _LagPosition(y0, held, elapsed: float, time_constant: float) -> np.ndarray:
    # The position part of LagBetweenCycles, without building the speed.
    n = y0.size
    c, d = held[:n], held[n:]
    return c + d * (elapsed - time_constant) + (y0 - c + d * time_constant) * math.exp(
        -elapsed / time_constant)


def LagBetweenCycles(command, held, elapsed: float, time_constant: float) -> np.ndarray:
    """[y; dy/dt] at ``elapsed`` into a cycle that started at ``command`` = [y_0; ·]
    with held reference ``held`` = [c; d]: the exact solution of τ ẏ = c + d s − y."""
    y0, _ = _Split(command)
    c, d = _Split(held)
    offset = (y0 - c + d * time_constant) * np.exp(-elapsed / time_constant)
    position = c + d * (elapsed - time_constant) + offset
    velocity = d - offset / time_constant
    return np.concatenate([position, velocity])


@dataclass
class JointLimitResult:
    """References after :meth:`JointLimitEnforcer.clamp` and which joints were clamped."""

    position: np.ndarray
    velocity: np.ndarray
    # The position reference was outside [lower, upper], or its speed would have carried
    # it out within the cycle.
    position_clamped: np.ndarray
    # |speed reference| exceeded velocity_max.
    velocity_clamped: np.ndarray
    # The position reference moved more than velocity_max * period since the last cycle.
    step_clamped: np.ndarray

    @property
    def any_clamped(self) -> bool:
        return bool(self.position_clamped.any() or self.velocity_clamped.any()
                    or self.step_clamped.any())


class JointLimitEnforcer:
    """Clamps joint references to position limits and to the max joint speed, as a
    controller does before it moves, and flags every joint it clamped."""

    def __init__(self, lower, upper, velocity_max):
        lower = np.asarray(lower, dtype=float).reshape(-1)
        upper = np.asarray(upper, dtype=float).reshape(-1)
        velocity_max = np.asarray(velocity_max, dtype=float).reshape(-1)
        if not (lower.shape == upper.shape == velocity_max.shape):
            raise ValueError(
                f"lower, upper and velocity_max must have the same size, got "
                f"{lower.size}, {upper.size}, {velocity_max.size}")
        for i in range(lower.size):
            if np.isnan(lower[i]) or np.isnan(upper[i]) or not lower[i] <= upper[i]:
                raise ValueError(
                    f"joint {i}: lower limit {lower[i]} must be <= upper limit {upper[i]}")
            if not velocity_max[i] > 0:
                raise ValueError(
                    f"joint {i}: velocity_max must be > 0 rad/s, got {velocity_max[i]}")
        self.lower, self.upper, self.velocity_max = lower, upper, velocity_max
        self.num_joints = lower.size

    def clamp(self, q_ref, v_ref, q_previous=None, period=None) -> JointLimitResult:
        """Clamps ``q_ref`` into the limits and ``v_ref`` to ±velocity_max.

        With ``period`` T, also cuts a speed that would carry the interpolated reference
        q + v s (0 <= s <= T) out of the limits (flagged as ``position_clamped``: the
        joint is held at its limit). With ``q_previous`` (the last clamped position
        reference) and T, also limits the step |q − q_previous| to velocity_max·T, so a
        position jump is spread over cycles at the max joint speed, not passed on.
        """
        n = self.num_joints
        q_ref = CheckJointVector("q_ref", q_ref, n)
        v_ref = CheckJointVector("v_ref", v_ref, n)
        if period is not None and not period > 0:
            raise ValueError(f"period must be > 0 s, got {period}")
        if q_previous is not None and period is None:
            raise ValueError("q_previous needs the period to limit the step")
        # np.minimum(np.maximum(·)) is np.clip's result at a fraction of its cost (this
        # runs every EGM cycle).
        position = np.minimum(np.maximum(q_ref, self.lower), self.upper)
        velocity = np.minimum(np.maximum(v_ref, -self.velocity_max), self.velocity_max)
        position_clamped = position != q_ref
        velocity_clamped = velocity != v_ref
        step_clamped = np.zeros(n, dtype=bool)
        if q_previous is not None:
            q_previous = CheckJointVector("q_previous", q_previous, n)
            max_step = self.velocity_max * period
            # q_previous and position both lie in the limits, so does anything between.
            stepped = np.minimum(np.maximum(position, q_previous - max_step),
                                 q_previous + max_step)
            step_clamped = stepped != position
            position = stepped
        if period is not None:
            # position is inside the limits, so the bounds bracket 0.
            inward = np.minimum(np.maximum(velocity, (self.lower - position) / period),
                                (self.upper - position) / period)
            position_clamped = position_clamped | (inward != velocity)
            velocity = inward
        return JointLimitResult(position, velocity, position_clamped, velocity_clamped,
                                step_clamped)
