"""``EgmSupervisor``: what may leave the PC, and when the arm must stop.

Between the control chain and the robot sits one system that trusts neither:

- **Feedback is data, not truth** (EGM.md). A joint that is not finite, lies beyond its
  limits plus ``feedback_limit_margin``, moved farther between two messages than its
  speed limit allows, or is more than ``max_following_error`` from the last command
  ends the run: zero speed at the last *commanded* position (never the bad reading),
  with a reason naming the joint and the values. The chain never sees a rejected
  reading: ``position_measured`` is the last accepted one.
- **Nothing unsafe is sent.** Every reference is clamped into the joint limits, to at
  most ``max_joint_speed`` (and the model's speed limit) and to a position step of at
  most that speed times the robot time since the last command; clamps are counted. A
  non-finite reference ends the run like a feedback fault.
- **Late is not silent.** A tick that comes a few robot cycles late (the PC fell behind,
  a datagram was lost) is counted; the controller keeps the last correction meanwhile.
  Only a robot silent beyond ``watchdog_timeout``, or ``max_missed_cycles`` unanswered
  cycles in a row, holds. A hold decelerates the last command within the acceleration
  limits (:func:`~drake_pathfollow.control.braking.BrakeStep`) to rest and keeps it
  there; it never steps to the measurement. The upstream systems are told (``state``)
  and brake their own commands by the same law, so when the hold ends they continue
  from where the command stands.
- A silence of ``abort_timeout`` ends the run; so does, without
  ``resume_after_silence``, an outage (a silence of ``OUTAGE_FACTOR`` watchdog
  timeouts) once messages come back, and a stop request (SIGINT, SIGTERM): these brake
  to rest and stay there.

Two events per robot cycle: at the cycle's start (offset 0, after the tick source has
the message) it judges the feedback and the timing and decides the mode, so the chain
computing at half a cycle already knows it; at ``command_offset`` (after the chain) it
makes the command the loop sends.
"""

import enum
import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_pathfollow.control.braking import BrakeStep
from drake_pathfollow.egm.tick_source import (
    TICK_FRESH, TICK_MISSED, TICK_SILENCE, TICK_SIZE, TICK_STOP)
from drake_pathfollow.scenario import EgmStation

__all__ = ["EgmSupervisor", "SupervisorState", "SupervisorReason", "RunAborted",
           "DescribeSupervisor", "OUTAGE_FACTOR", "FAULT_REASONS"]

NUM_JOINTS = 6

# A silence counts as an outage of the robot's messages, which ends the run unless
# resume_after_silence, when it lasted this many watchdog timeouts (60 ms at the default
# 12 ms); shorter ones (a few lost datagrams) hold the arm and resume.
OUTAGE_FACTOR = 5.0
# How far (rad, every joint) the upstream reference may be from the held command for the
# hold to end: what the chain and the supervisor brake to differs only by round-off, or
# by the joint move's re-plan; anything more would be a step.
RESUME_TOLERANCE = 1e-3
# A reading may move this much faster than the joint's speed limit between two
# messages, and this far (rad) beyond it, before it counts as a jump: the robot's own
# speed can exceed the model's nominal limit slightly, and encoders are quantised.
JUMP_SPEED_FACTOR = 1.5
JUMP_SLACK = 2e-3


class SupervisorState(enum.IntEnum):
    """Codes on the ``state`` output (> 0.5: the arm is held)."""

    kOk = 0
    # Decelerating to rest from the last command, or at rest; may resume.
    kHolding = 1
    # Final: at rest (or braking to it) and the run must end (the reason says why).
    kStopped = 2


class SupervisorReason(enum.IntEnum):
    """Codes on the ``reason`` output: why the supervisor is not ok."""

    kNone = 0
    kNoMessageYet = 1
    kSilence = 2
    kMissedCycles = 3
    kInvalidReference = 4
    kSilenceAbort = 5
    kNoResume = 6
    kWaitingForReference = 7
    kFeedbackNotFinite = 8
    kFeedbackOutOfRange = 9
    kFeedbackJump = 10
    kFollowingError = 11
    kStopRequested = 12


# Faults stop at once: zero speed at the last command (braking would move on a plan
# made from bad data). Other stops brake to rest.
FAULT_REASONS = (SupervisorReason.kInvalidReference, SupervisorReason.kFeedbackNotFinite,
                 SupervisorReason.kFeedbackOutOfRange, SupervisorReason.kFeedbackJump,
                 SupervisorReason.kFollowingError)


class RunAborted(RuntimeError):
    """The EGM supervisor ended the run; the message says why."""


# The mode vector's fields.
(_STATE, _REASON, _PEAK_SILENCE, _WAIT_START, _JOINT, _VALUE, _BOUND, _HOLDS,
 _LAST_ACCEPTED_TIME, _LAST_COMMAND_TIME, _CLAMPED, _MISSED_MAX, _ANCHORED) = range(13)
_MODE_SIZE = 13


def DescribeSupervisor(mode) -> str:
    """One line for the supervisor's mode vector (see EgmSupervisor.Describe)."""
    state = SupervisorState(int(mode[_STATE]))
    reason = SupervisorReason(int(mode[_REASON]))
    joint = int(mode[_JOINT]) + 1 if math.isfinite(mode[_JOINT]) else 0
    value, bound = mode[_VALUE], mode[_BOUND]

    def deg(x):
        return f"{math.degrees(x):.3f} deg" if math.isfinite(x) else str(x)

    text = {
        SupervisorReason.kNone: "ok",
        SupervisorReason.kNoMessageYet: "no EgmRobot message received yet",
        SupervisorReason.kSilence: f"the robot has been silent for "
                                   f"{mode[_PEAK_SILENCE]:.3f} s",
        SupervisorReason.kMissedCycles: f"the PC left {int(mode[_MISSED_MAX])} robot "
                                        "cycles in a row unanswered (it fell behind)",
        SupervisorReason.kInvalidReference: f"the control chain's reference for joint "
                                            f"{joint} was not finite ({value})",
        SupervisorReason.kSilenceAbort: f"the robot has been silent for "
                                        f"{mode[_PEAK_SILENCE]:.3f} s (abort_timeout)",
        SupervisorReason.kNoResume: "the robot's messages came back after an outage of "
                                    f"{mode[_PEAK_SILENCE]:.3f} s, but "
                                    "resume_after_silence is false",
        SupervisorReason.kWaitingForReference: "waiting for the upstream reference to "
                                               "start from the held command",
        SupervisorReason.kFeedbackNotFinite: f"the robot reported joint {joint} as "
                                             f"{value} (not finite)",
        SupervisorReason.kFeedbackOutOfRange: f"the robot reported joint {joint} at "
                                              f"{deg(value)}, beyond its limit "
                                              f"{deg(bound)} plus the margin",
        SupervisorReason.kFeedbackJump: f"the robot's joint {joint} reading jumped by "
                                        f"{deg(value)} in one message, more than the "
                                        f"{deg(bound)} it can move",
        SupervisorReason.kFollowingError: f"the robot's joint {joint} is {deg(value)} "
                                          f"from the commanded position (bound "
                                          f"{deg(bound)}: max_following_error)",
        SupervisorReason.kStopRequested: "stop requested (signal)",
    }[reason]
    return f"EGM supervisor {state.name[1:].lower()}: {text}"


class EgmSupervisor(LeafSystem):
    """Judges the robot's feedback and timing, and makes the command the PC sends.

    .. pydrake_system::

        name: EgmSupervisor
        input_ports:
        - position_reference
        - velocity_reference
        - position_reported
        - tick
        output_ports:
        - position_command
        - velocity_command
        - position_measured
        - state
        - reason

    ``position_reference``, ``velocity_reference`` (6, rad, rad/s): the control chain's.
    ``position_reported`` (6, rad): what the newest message says, unchecked (the
    receiver's output). ``tick`` (``TICK_SIZE``): the tick source's record of this cycle.
    ``position_command``, ``velocity_command``: what is sent (state). ``position_measured``:
    the last accepted reading (state). ``state`` (:class:`SupervisorState`), ``reason``
    (:class:`SupervisorReason`).

    ``limits``: the robot's RobotLimits (position, velocity, acceleration).
    """

    def __init__(self, config: EgmStation, limits, initial_positions, *,
                 command_offset: float):
        super().__init__()
        if not (0 < config.watchdog_timeout < config.abort_timeout):
            raise ValueError(
                f"watchdog_timeout ({config.watchdog_timeout} s) must be > 0 and < "
                f"abort_timeout ({config.abort_timeout} s)")
        period = float(config.egm_period)
        if not period > 0:
            raise ValueError(f"egm_period must be > 0 s, got {period}")
        if not 0 < command_offset < period:
            raise ValueError(f"command_offset must be in (0, egm_period), got "
                             f"{command_offset}")
        q0 = self._CheckJoints("initial_positions", initial_positions)
        self._config = config
        self._period = period
        self._lower = np.asarray(limits.position_lower, dtype=float)
        self._upper = np.asarray(limits.position_upper, dtype=float)
        self._model_speed = np.asarray(limits.velocity, dtype=float)
        self._speed_limit = np.minimum(self._model_speed, config.max_joint_speed)
        self._acceleration = np.asarray(limits.acceleration, dtype=float)
        n = NUM_JOINTS
        self._reference = self.DeclareVectorInputPort("position_reference", n)
        self._velocity_reference = self.DeclareVectorInputPort("velocity_reference", n)
        self._reported = self.DeclareVectorInputPort("position_reported", n)
        self._tick = self.DeclareVectorInputPort("tick", TICK_SIZE)
        mode = np.zeros(_MODE_SIZE)
        mode[_STATE] = SupervisorState.kHolding
        mode[_REASON] = SupervisorReason.kNoMessageYet
        mode[[_WAIT_START, _JOINT, _VALUE, _BOUND, _LAST_ACCEPTED_TIME,
              _LAST_COMMAND_TIME]] = math.nan
        self._mode = self.DeclareDiscreteState(mode)
        self._q_command = self.DeclareDiscreteState(q0)
        self._v_command = self.DeclareDiscreteState(n)
        self._q_accepted = self.DeclareDiscreteState(q0)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._Decide)
        self.DeclarePeriodicDiscreteUpdateEvent(period, command_offset, self._Command)
        for name, index in (("position_command", self._q_command),
                            ("velocity_command", self._v_command),
                            ("position_measured", self._q_accepted)):
            self.DeclareStateOutputPort(name, index)
        mode_only = {self.discrete_state_ticket(self._mode)}
        self._state = self.DeclareVectorOutputPort(
            "state", 1, lambda context, output: output.SetAtIndex(
                0, self._Mode(context)[_STATE]), prerequisites_of_calc=mode_only)
        self.DeclareVectorOutputPort(
            "reason", 1, lambda context, output: output.SetAtIndex(
                0, self._Mode(context)[_REASON]), prerequisites_of_calc=mode_only)

    @staticmethod
    def _CheckJoints(name, q) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (NUM_JOINTS,) or not np.all(np.isfinite(q)):
            raise ValueError(f"{name} must be {NUM_JOINTS} finite values (rad), got {q}")
        return q

    def get_state_output_port(self):
        return self._state

    def speed_limit(self) -> np.ndarray:
        """The joint speeds commands are clamped to, rad/s."""
        return self._speed_limit.copy()

    def _Mode(self, context) -> np.ndarray:
        return context.get_discrete_state(self._mode).get_value()

    def Describe(self, context) -> str:
        return DescribeSupervisor(self._Mode(context))

    def State(self, context) -> SupervisorState:
        return SupervisorState(int(self._Mode(context)[_STATE]))

    def Reason(self, context) -> SupervisorReason:
        return SupervisorReason(int(self._Mode(context)[_REASON]))

    def Counts(self, context) -> dict:
        """Holds entered and cycles whose command was clamped, so far."""
        mode = self._Mode(context)
        return {"holds": int(mode[_HOLDS]), "clamped_cycles": int(mode[_CLAMPED])}

    def HasCommand(self, context) -> bool:
        """False until a first message was accepted: before it the command is only a
        default, which must never be sent (the arm could be anywhere)."""
        return bool(self._Mode(context)[_ANCHORED] > 0.5)

    def SetInitialPositions(self, context, q) -> None:
        """Where the command and the accepted reading start (rad): the robot's position
        from its first message, before the simulator is initialised."""
        q = self._CheckJoints("q", q)
        context.get_mutable_discrete_state(self._q_command).SetFromVector(q)
        context.get_mutable_discrete_state(self._q_accepted).SetFromVector(q)

    # --- the checks ------------------------------------------------------------------

    def _FeedbackFault(self, q, q_accepted, dt_accepted, q_command, first: bool):
        """(reason, joint, value, bound) of the first thing wrong with a reading, or
        None."""
        bad = np.flatnonzero(~np.isfinite(q))
        if bad.size:
            return SupervisorReason.kFeedbackNotFinite, bad[0], q[bad[0]], math.nan
        margin = self._config.feedback_limit_margin
        for i in range(NUM_JOINTS):
            if q[i] < self._lower[i] - margin:
                return SupervisorReason.kFeedbackOutOfRange, i, q[i], self._lower[i]
            if q[i] > self._upper[i] + margin:
                return SupervisorReason.kFeedbackOutOfRange, i, q[i], self._upper[i]
        if first:
            return None
        if math.isfinite(dt_accepted):
            reach = JUMP_SPEED_FACTOR * self._model_speed * dt_accepted + JUMP_SLACK
            jump = np.abs(q - q_accepted)
            worst = int(np.argmax(jump - reach))
            if jump[worst] > reach[worst]:
                return SupervisorReason.kFeedbackJump, worst, jump[worst], reach[worst]
        error = np.abs(q - q_command)
        worst = int(np.argmax(error))
        if error[worst] > self._config.max_following_error:
            return (SupervisorReason.kFollowingError, worst, error[worst],
                    self._config.max_following_error)
        return None

    # --- the events ------------------------------------------------------------------

    def _Decide(self, context, discrete_state):
        config = self._config
        mode = self._Mode(context).copy()
        tick = self._tick.Eval(context)
        now = context.get_time()
        state = SupervisorState(int(mode[_STATE]))
        if state == SupervisorState.kStopped:
            return
        reason = SupervisorReason(int(mode[_REASON]))
        q_command = context.get_discrete_state(self._q_command).get_value()
        v_command = context.get_discrete_state(self._v_command).get_value()
        first = reason == SupervisorReason.kNoMessageYet
        fresh = tick[TICK_FRESH] > 0.5
        if first and not fresh and tick[TICK_STOP] < 0.5:
            return  # nothing to judge yet: hold where the command is
        if fresh:
            q = np.asarray(self._reported.Eval(context), dtype=float)
            q_accepted = context.get_discrete_state(self._q_accepted).get_value()
            fault = self._FeedbackFault(q, q_accepted, now - mode[_LAST_ACCEPTED_TIME],
                                        q_command, first)
            if fault is not None:
                mode[[_STATE, _REASON, _JOINT, _VALUE, _BOUND]] = [
                    SupervisorState.kStopped, fault[0], fault[1], fault[2], fault[3]]
                discrete_state.set_value(self._mode, mode)
                return
            discrete_state.set_value(self._q_accepted, q)
            mode[_LAST_ACCEPTED_TIME] = now
            if first:
                # The first message: the command starts where the arm stands.
                mode[_ANCHORED] = 1.0
                discrete_state.set_value(self._q_command, q)
                discrete_state.set_value(self._v_command, np.zeros(NUM_JOINTS))
                q_command, v_command = q, np.zeros(NUM_JOINTS)

        silence = float(tick[TICK_SILENCE])
        missed = int(tick[TICK_MISSED])
        q_reference = self._reference.Eval(context)
        v_reference = self._velocity_reference.Eval(context)
        if tick[TICK_STOP] > 0.5:
            new = (SupervisorState.kStopped, SupervisorReason.kStopRequested)
        elif silence >= config.abort_timeout:
            mode[_PEAK_SILENCE] = max(mode[_PEAK_SILENCE], silence)
            new = (SupervisorState.kStopped, SupervisorReason.kSilenceAbort)
        elif silence > config.watchdog_timeout:
            mode[_PEAK_SILENCE] = max(mode[_PEAK_SILENCE], silence)
            new = (SupervisorState.kHolding, SupervisorReason.kSilence)
        elif fresh and missed >= config.max_missed_cycles:
            mode[_MISSED_MAX] = max(mode[_MISSED_MAX], missed)
            new = (SupervisorState.kHolding, SupervisorReason.kMissedCycles)
        elif not (np.all(np.isfinite(q_reference)) and np.all(np.isfinite(v_reference))):
            bad = int(np.flatnonzero(~(np.isfinite(q_reference)
                                       & np.isfinite(v_reference)))[0])
            mode[[_JOINT, _VALUE]] = [bad, q_reference[bad]]
            new = (SupervisorState.kStopped, SupervisorReason.kInvalidReference)
        elif state == SupervisorState.kOk:
            new = (SupervisorState.kOk, SupervisorReason.kNone)
        elif (reason == SupervisorReason.kSilence and not config.resume_after_silence
              and mode[_PEAK_SILENCE] >= OUTAGE_FACTOR * config.watchdog_timeout):
            new = (SupervisorState.kStopped, SupervisorReason.kNoResume)
        else:
            # Healthy again: resume once the command is at rest and the upstream
            # reference starts from it (they brake by the same law).
            at_rest = not np.any(v_command)
            agrees = bool(np.all(np.abs(q_reference - q_command) <= RESUME_TOLERANCE))
            if at_rest and agrees:
                new = (SupervisorState.kOk, SupervisorReason.kNone)
                mode[_WAIT_START] = math.nan
            else:
                if reason != SupervisorReason.kWaitingForReference or math.isnan(
                        mode[_WAIT_START]):
                    mode[_WAIT_START] = now
                new = (SupervisorState.kHolding, SupervisorReason.kWaitingForReference)
                if now - mode[_WAIT_START] >= config.abort_timeout:
                    new = (SupervisorState.kStopped, SupervisorReason.kWaitingForReference)
        if new[0] == SupervisorState.kHolding and state == SupervisorState.kOk:
            mode[_HOLDS] += 1
        if new[0] == SupervisorState.kOk:
            mode[_PEAK_SILENCE] = 0.0
        mode[_STATE], mode[_REASON] = new
        discrete_state.set_value(self._mode, mode)

    def _Command(self, context, discrete_state):
        mode = self._Mode(context).copy()
        now = context.get_time()
        last = mode[_LAST_COMMAND_TIME]
        cycles = 1 if not math.isfinite(last) else max(
            1, int(round((now - last) / self._period)))
        h = cycles * self._period
        mode[_LAST_COMMAND_TIME] = now
        q = context.get_discrete_state(self._q_command).get_value()
        v = context.get_discrete_state(self._v_command).get_value()
        state = SupervisorState(int(mode[_STATE]))
        reason = SupervisorReason(int(mode[_REASON]))
        if state == SupervisorState.kOk:
            q_reference = self._reference.Eval(context)
            v_reference = self._velocity_reference.Eval(context)
            step = self._speed_limit * h
            q_next = np.clip(np.clip(q_reference, self._lower, self._upper),
                             q - step, q + step)
            v_next = np.clip(v_reference, -self._speed_limit, self._speed_limit)
            if np.any(q_next != q_reference) or np.any(v_next != v_reference):
                mode[_CLAMPED] += 1
        elif state == SupervisorState.kStopped and reason in FAULT_REASONS:
            q_next, v_next = q, np.zeros(NUM_JOINTS)
        elif reason == SupervisorReason.kNoMessageYet:
            q_next, v_next = q, np.zeros(NUM_JOINTS)
        else:
            q_next, v_next = BrakeStep(q, v, self._acceleration, h, self._lower,
                                       self._upper)
        discrete_state.set_value(self._q_command, q_next)
        discrete_state.set_value(self._v_command, v_next)
        discrete_state.set_value(self._mode, mode)
