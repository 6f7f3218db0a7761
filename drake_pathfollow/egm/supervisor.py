"""``EgmSupervisor``: what may leave the PC, and when the arm must stop.

Between the control chain and the robot sits one system that trusts neither:

- **Feedback is data, not truth** (EGM.md). A joint that is not finite, lies beyond its
  limits plus ``feedback_limit_margin``, moved farther between two messages than its
  speed limit allows, or is more than its following bound from the last command
  (``max_following_error`` plus the command's speed times ``following_lag``: a robot
  lags its command by about its speed times its lag) ends the run, with a reason naming
  the joint and the values. Each brakes the last *commanded* motion to rest within the
  acceleration limits (FAULT_REASONS), never towards the reading: a following error may
  as well be a reading that drifted (a resolver's offset) as an arm that lags, and a
  stop that stepped the command to a drifted reading would move the arm by the drift in
  one cycle (an independent robot side: 5.2 deg on joint 3, the tool 43 mm, in 4 ms).
  The chain never sees a rejected reading: ``position_measured`` is the last accepted
  one. A first reading beyond a joint's limit, even inside the margin, is refused
  before anything is commanded (kStartBeyondLimit): clipped into the limits, the first
  command would step there at zero speed within one cycle. A joint whose reading stays
  bit-identical while its command moves on at a speed (by ``FROZEN_FEEDBACK_TRAVEL``,
  then for ``FROZEN_FEEDBACK_TIME``, longer than any robot's lag) is a fault too: its
  feedback is stale, or it is not following.
- **The robot's own state counts.** Once the robot has said it is running (motors on,
  RAPID running, EGM motion running, no collision reported), a message saying otherwise
  ends the run: the
  controller has stopped following (an operator's stop, a guard stop, EGMRunJoint
  ended), or says so for a message while it still follows (a state that flickers). So
  the command brakes to rest within the acceleration limits, never stepping back to
  the reading (an arm lagging far behind its command under a strong ``\\LpFilter``
  was reversed at 20 times its acceleration), and once the readings have settled goes
  to where the arm stands, rest to rest within the limits (``SETTLED_READING_SPEED``,
  ``SETTLE_WAIT``): a controller that follows again then has nowhere to go. Before
  the robot first says it is running (the PC waiting for it), such messages only keep
  the command at rest.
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
- **The arm that ran on.** While the link is down both ways the controller keeps the
  last speed it was sent, and the arm runs on past the held command. A first reading
  after the silence past the held command the way it moved (within what that speed
  could have run it, and not contradicted by the planned joints) is where the command
  brakes to rest from, at the arm's speed: the stop after an outage the run does not
  resume from (kRanOnDuringSilence), or the hold before resuming, the chain following
  the station's command meanwhile (its hold "follow_command"). Never pulled back.
- A silence of ``abort_timeout`` ends the run; so does, without
  ``resume_after_silence``, an outage (a silence of ``OUTAGE_FACTOR`` watchdog
  timeouts) once messages come back, and a stop request (SIGINT, SIGTERM): these brake
  to rest and stay there.

Two events per robot cycle: at the cycle's start (offset 0, after the tick source has
the message) it judges the feedback and the timing and decides the mode, so the chain
computing at half a cycle already knows it; at ``command_offset`` (after the chain) it
makes the command the loop sends.

It takes plain values (:class:`SupervisorSettings`), not the scenario: the station
layer's ``SupervisorSettingsFromScenario`` (``station/egm_settings.py``) reads them from
an ``EgmStation``.
"""

import dataclasses
import enum
import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_pathfollow.control.joint_vectors import (
    NUM_JOINTS, CheckJointVector, ElapsedPeriods)
from drake_pathfollow.control.braking import ApproachStep, BrakeStep
from drake_pathfollow.egm.readiness import RobotNotReadyReasons
from drake_pathfollow.egm.tick_source import (
    TICK_FRESH, TICK_MISSED, TICK_RESTARTED, TICK_SILENCE, TICK_SILENCE_ENDED, TICK_SIZE,
    TICK_STOP)
from drake_pathfollow.models import CapJointSpeeds

__all__ = ["EgmSupervisor", "SupervisorSettings", "SupervisorState", "SupervisorReason",
           "RunAborted", "DescribeSupervisor", "OUTAGE_FACTOR", "FAULT_REASONS",
           "COMMAND_OFFSET"]


# Where in the cycle the supervisor makes the command, as a fraction of T: after the
# control chain (T/2), before the projector's and controller's bookkeeping (3T/4).
COMMAND_OFFSET = 0.6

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
# With two readings accepted before it, a reading may also move no farther than the
# joint's speed over them, changed at this many times its acceleration limit over the
# time since the first (a lagging servo may overshoot the command's acceleration), and
# JUMP_SLACK; or than the speed its commands asked of it lately, if faster: each
# command's step over one robot cycle (a PC that was late steps several cycles' worth at
# once, and a controller that waited at its last position then catches up), that speed
# decaying at the same acceleration since. The speed limit alone let a joint moving at
# 17 deg/s read 1.5 deg more in one 4 ms message (375 deg/s) and the chain chase it: the
# tool 10.9 mm off the path on an independent robot side while the run reported 0.48 mm
# rms. Now about 0.2 deg at path speeds.
JUMP_ACCELERATION_FACTOR = 2.0
# A controller that restarts its EGM session (a new sequence) starts it from where the
# arm stands: a reading farther than this (rad) from the last command, plus the
# command's speed times following_lag (the arm's lag), says the arm was moved while the
# session was down (RAPID, a jog). Resuming the held command would step it back there
# (an independent robot side: 4 deg on joint 2, the tool 27 mm, at the servo's speed
# limit), so the run ends with the command where the arm stands (kMovedInNewSession).
NEW_SESSION_TOLERANCE = math.radians(0.25)
# How far a reading may be from the controller's own planned joints (EgmRobot.planned)
# where the PC would send the arm to it, rad. At rest the planned joints are where the
# servo holds the arm, thousandths of a degree from the reading; a reading further off
# is not where the arm stands (an independent robot side: a first reading of a
# restarted session 10 deg off on joint 1 was gone to, at 108 deg/s).
PLANNED_READING_TOLERANCE = math.radians(1.0)
# ... and for the session's very first reading, which the first answer commands at zero
# speed: the controller then moves its reference from its planned joints to the reading,
# the arm by the difference in a few cycles (an independent robot side: 0.8 deg on joint
# 2, 19.7 deg/s, inside the 1 deg). The bound of a restarted session's first reading
# (NEW_SESSION_TOLERANCE); an arm still settling as the session starts (2 deg/s, a few
# cycles of lag: 0.1 deg) stays inside it.
START_PLANNED_TOLERANCE = NEW_SESSION_TOLERANCE
# A joint's reading that stays bit-identical while its command has moved on by more than
# this (rad), for this long (s), is frozen: a robot following with any lag ABB's
# controllers have (10-20 ms, some 150 ms with a low-pass filter) has moved by then, and
# the encoder of a moving joint never repeats a reading exactly.
FROZEN_FEEDBACK_TRAVEL = 1e-3
FROZEN_FEEDBACK_TIME = 0.25

# A kRobotNotRunning stop brakes the command to rest, then takes it to where the arm
# stands once its readings have settled: every joint's speed between two readings, or
# its mean speed over SETTLE_WINDOW, below this, rad/s (an arm still following a braked command with a 0.1 s lag is left
# 1e-3 rad from it).
SETTLED_READING_SPEED = 1e-2
# The readings' speed is also taken over this much time, s, not only between two of
# them: a servo ringing ±0.005 deg at 23 Hz moves at 0.013 rad/s between two readings, and
# noise of ±2e-5 rad a reading reads 0.01 rad/s at 4 ms; over 50 ms both are a few
# thousandths (an independent robot side's ringing arm was never at rest by two).
SETTLE_WINDOW = 0.05
# ... waiting for that at most this long after the command came to rest, s: readings
# that never settle are of an arm the controller moves itself, not to be chased.
SETTLE_WAIT = 1.0
# The robot-state flags of the ``robot_running`` input, and the bits of a
# kRobotNotRunning stop's value: which of them the message said were off. A collision
# the controller reports (collision_free 0) is such a stop: the command goes to where
# the arm stands instead of pushing on into what stopped it (an independent robot side:
# 0.74 s and 5.6 deg of command past an arm stopped by a collision, before the
# following error stopped it, and then held there).
ROBOT_RUNNING_FLAGS = ("motors_on", "rapid_running", "mci_running", "collision_free")
_COLLISION_BIT = 1 << ROBOT_RUNNING_FLAGS.index("collision_free")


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
    kFeedbackFrozen = 13
    kRobotNotRunning = 14
    # The loop's own stops (the tick's stop code): the robot's cycle is not egm_period
    # (measured from its first messages, or its clock fell behind the cycles counted
    # from its messages); the run stopped the arm for a failure of its own (a time-out,
    # a time limit). The loop's text says the numbers.
    kRobotPeriodMismatch = 15
    kRunStopped = 16
    # The first reading of a joint lies beyond the model's limit (inside the feedback
    # margin): the first command would step to the limit at once.
    kStartBeyondLimit = 17
    # The controller restarted its session with the arm away from the last command
    # (NEW_SESSION_TOLERANCE).
    kMovedInNewSession = 18
    # The arm ran on past the held command while the robot was silent (the controller
    # keeps the last speed it was sent while the link is down both ways), in an outage
    # the run does not resume from: the stop brakes from the arm, not pulling it back.
    kRanOnDuringSilence = 19
    # A reading the PC would send the arm to (a restarted session's first) that the
    # controller's own planned joints contradict: nothing more is sent.
    kReadingContradictsPlanned = 20
    # The loop's stop: the robot's planned joints stood still while the PC's answers
    # moved on (they are not reaching it): the command goes where the arm stands.
    kAnswersNotTakenUp = 21


# The stops for what the feedback or the chain got wrong. Each brakes the last command
# to rest within the acceleration limits, as every other stop does (kRobotNotRunning's
# then goes on to the arm, _ReturnToArm): that command was made from readings accepted
# before the fault, and braking needs nothing more. A step to zero speed instead asked the arm for up to 10 times its
# acceleration (an independent robot side: 13179 deg/s² on joint 6 from 52.7 deg/s).
# kStartBeyondLimit comes before any command (nothing to brake).
FAULT_REASONS = (SupervisorReason.kInvalidReference, SupervisorReason.kFeedbackNotFinite,
                 SupervisorReason.kFeedbackOutOfRange, SupervisorReason.kFeedbackJump,
                 SupervisorReason.kFollowingError, SupervisorReason.kFeedbackFrozen,
                 SupervisorReason.kStartBeyondLimit,
                 SupervisorReason.kReadingContradictsPlanned)

# The stops whose readings are still sound, and are read on while the command brakes
# (the log shows the arm, not its last reading before the stop) and waited for: the
# stop is complete once the command is at rest and the readings have settled
# (SETTLED_READING_SPEED, within SETTLE_WAIT of the rest). A signal's stop answered five
# cycles at rest and went silent with the arm behind its command still moving at 3.3
# deg/s, saying "brought to rest" (an independent robot side). Also a following error:
# its command is braked where it is, never sent to the reading (which may be what
# drifted), but an arm that truly lagged goes on to that command, and the stop went
# silent at once saying "brought to rest" with the arm still 6.6 deg short of it (an
# independent robot side clamping one joint's speed); its readings are only watched
# (sound ones: finite, within the limits) and said. Not the other faults (their readings
# are what went wrong), a silence (no readings), kRobotNotRunning (its own way back,
# _ReturnToArm) nor kMovedInNewSession (its command is the reading at the stop).
_WATCHED_STOPS = (SupervisorReason.kStopRequested, SupervisorReason.kRunStopped,
                  SupervisorReason.kRobotPeriodMismatch, SupervisorReason.kNoResume,
                  SupervisorReason.kWaitingForReference,
                  SupervisorReason.kRanOnDuringSilence, SupervisorReason.kFollowingError)

# The stop codes a tick may carry (TICK_STOP), each the reason the supervisor stops with;
# any other non-zero code (1.0: True) is a stop request (a signal).
_TICK_STOP_REASONS = (SupervisorReason.kStopRequested,
                      SupervisorReason.kRobotPeriodMismatch, SupervisorReason.kRunStopped,
                      SupervisorReason.kAnswersNotTakenUp)


# The phases of a kRobotNotRunning stop (_ReturnToArm), and the slots of its state.
_RETURN_BRAKING, _RETURN_MOVING, _RETURN_DONE = 0.0, 1.0, 2.0
_R_PHASE, _R_REST_SINCE, _R_TARGET, _R_STOP_SPEED = 0, 1, 2, 2 + NUM_JOINTS

# The slots of the settling record (_JudgeSettling).
_S_START, _S_Q = 0, 1
_S_VERDICT_START, _S_SETTLED, _S_JOINT, _S_SPEED = 1 + NUM_JOINTS, 2 + NUM_JOINTS, \
    3 + NUM_JOINTS, 4 + NUM_JOINTS
_S_SIZE = 5 + NUM_JOINTS

# Rows of the frozen-feedback record (one column per joint): since when its reading
# repeats (NaN: it changes), its command then, and since when the command has been more
# than FROZEN_FEEDBACK_TRAVEL away from that at a speed (NaN: not).
_FROZEN_SINCE, _FROZEN_COMMAND, _FROZEN_MOVED_SINCE = 0, 1, 2


class RunAborted(RuntimeError):
    """The EGM supervisor ended the run; the message says why."""


@dataclasses.dataclass(frozen=True)
class SupervisorSettings:
    """What the supervisor needs to know of the session (SI units; the scenario's
    ``EgmStation`` fields of the same names, ``period`` its ``egm_period``)."""

    # The robot's cycle, s.
    period: float
    # Silence after which the arm is held, s; after which the run ends, s.
    watchdog_timeout: float
    abort_timeout: float
    # Unanswered robot cycles in a row after which the arm is held.
    max_missed_cycles: int
    # After an outage: True resumes when messages come back, False ends the run.
    resume_after_silence: bool
    # How far beyond its limits a joint may be reported, rad; how far from the last
    # command, rad.
    feedback_limit_margin: float
    max_following_error: float
    # Largest joint speed ever commanded, rad/s (the model's limits apply too).
    max_joint_speed: float
    # The robot's lag behind its command, s: the following bound grows by the commanded
    # speed times it.
    following_lag: float = 0.1


class _Slot:
    """One named float of a state vector (a descriptor of a view holding ``vector``)."""

    def __init__(self, index: int):
        self.index = index

    def __get__(self, view, owner=None):
        if view is None:
            return self
        return float(view.vector[self.index])

    def __set__(self, view, value):
        view.vector[self.index] = value


class _ModeView:
    """The supervisor's mode, one discrete-state vector, read and written by name."""

    state = _Slot(0)  # SupervisorState
    reason = _Slot(1)  # SupervisorReason
    peak_silence = _Slot(2)  # longest silence of this hold, s
    wait_start = _Slot(3)  # when waiting for the reference began, s (NaN: not waiting)
    # What a fault or an invalid reference was about: joint index, value, bound.
    joint = _Slot(4)
    value = _Slot(5)
    bound = _Slot(6)
    holds = _Slot(7)  # holds entered
    last_accepted_time = _Slot(8)  # of the last accepted reading, s
    last_command_time = _Slot(9)  # of the last command, s
    clamped = _Slot(10)  # cycles whose command was clamped
    missed_max = _Slot(11)  # most unanswered cycles in a row that held
    anchored = _Slot(12)  # 1.0 once the command starts at a first accepted reading
    running_seen = _Slot(13)  # 1.0 once a message said the robot is running
    missed_hold = _Slot(14)  # most unanswered cycles in a row of this hold
    last_hold_reason = _Slot(15)  # SupervisorReason the latest hold began on
    last_hold_time = _Slot(16)  # when it began, s
    # Holds resumed from where the arm had run on to (_RanOn), and the latest's
    # farthest joint and its distance past the held command, rad.
    resumed_from_arm = _Slot(17)
    ran_on_joint = _Slot(18)
    ran_on_value = _Slot(19)
    # Holds entered per cause (_HOLD_CAUSES' order, HOLD_CAUSE_SLOTS): a line said after
    # several holds names every cause, not only the latest's (CI: a silence on the path
    # followed by a hold of a loaded PC was said as the PC's alone).
    # 20 .. 20 + len(_HOLD_CAUSES) - 1.
    # 1.0 while the run waits for the robot to be ready, before anything has moved
    # (SetWaitingForRobot): a silence then is waited out, not a stop.
    waiting_for_robot = _Slot(24)
    SIZE = 25

    def __init__(self, vector):
        self.vector = vector

    @classmethod
    def Initial(cls) -> "_ModeView":
        mode = cls(np.zeros(cls.SIZE))
        mode.state = SupervisorState.kHolding
        mode.reason = SupervisorReason.kNoMessageYet
        for name in ("wait_start", "joint", "value", "bound", "last_accepted_time",
                     "last_command_time", "last_hold_time", "ran_on_joint",
                     "ran_on_value"):
            setattr(mode, name, math.nan)
        return mode

    def State(self) -> SupervisorState:
        return SupervisorState(int(self.state))

    def Reason(self) -> SupervisorReason:
        return SupervisorReason(int(self.reason))


def DescribeSupervisor(mode, robot_not_running: list[str] | None = None) -> str:
    """One line for the supervisor's mode vector (see EgmSupervisor.Describe);
    ``robot_not_running``: for a kRobotNotRunning stop, what the robot's message said
    (readiness.RobotStatusNotReadyReasons: the values received), else the flags'."""
    mode = _ModeView(mode)
    state = mode.State()
    reason = mode.Reason()
    joint = int(mode.joint) + 1 if math.isfinite(mode.joint) else 0
    value, bound = mode.value, mode.bound

    def deg(x):
        return f"{math.degrees(x):.3f} deg" if math.isfinite(x) else str(x)

    text = {
        SupervisorReason.kNone: "ok",
        SupervisorReason.kNoMessageYet: "no EgmRobot message received yet",
        SupervisorReason.kSilence: f"the robot has been silent for "
                                   f"{mode.peak_silence:.3f} s",
        SupervisorReason.kMissedCycles: f"the PC left {int(mode.missed_hold)} robot "
                                        "cycles in a row unanswered (it fell behind)",
        SupervisorReason.kInvalidReference: f"the control chain's reference for joint "
                                            f"{joint} was not finite ({value})",
        SupervisorReason.kSilenceAbort: f"the robot has been silent for "
                                        f"{mode.peak_silence:.3f} s (abort_timeout)",
        SupervisorReason.kNoResume: "the robot's messages came back after an outage of "
                                    f"{mode.peak_silence:.3f} s, but "
                                    "resume_after_silence is false",
        SupervisorReason.kWaitingForReference: "waiting for the upstream reference to "
                                               "start from the held command"
                                               + _WaitingText(joint, value, bound),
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
                                          f"{deg(bound)}: max_following_error plus its "
                                          "speed times following_lag)",
        SupervisorReason.kStopRequested: "stop requested (signal)",
        SupervisorReason.kFeedbackFrozen: f"the robot's joint {joint} reading has not "
                                          f"changed for {value:.3f} s while its command "
                                          f"moved {deg(bound)}: its feedback is frozen, "
                                          "or the joint is not following",
        SupervisorReason.kRobotNotRunning: "the robot stopped following mid-run: "
                                           + ("; ".join(robot_not_running)
                                              if robot_not_running
                                              else _NotRunningText(value)),
        SupervisorReason.kRobotPeriodMismatch: "the robot's cycle is not egm_period",
        SupervisorReason.kRunStopped: "the run stopped the arm",
        SupervisorReason.kMovedInNewSession: f"the controller restarted its EGM session "
                                             f"with joint {joint} {deg(value)} from the "
                                             f"last command (more than {deg(bound)}): "
                                             "the arm was moved while the session was "
                                             "down; the run ends with the command where "
                                             "the arm stands, not stepping it back",
        SupervisorReason.kRanOnDuringSilence: f"joint {joint} had run on {deg(value)} past "
                                              "the held command when the robot's messages "
                                              f"resumed (more than {deg(bound)}): the "
                                              "controller kept the last speed it had been "
                                              "sent while the link was down; the run "
                                              "does not resume from an outage "
                                              "(resume_after_silence false), and its "
                                              "command was braked to rest from where the "
                                              "arm stood, not pulled back to the held "
                                              "command",
        SupervisorReason.kAnswersNotTakenUp: "the robot did not take up the PC's answers "
                                             "(its planned joints stood still while they "
                                             "moved on): the command went where the arm "
                                             "stands",
        SupervisorReason.kReadingContradictsPlanned: f"the robot's reading of joint {joint} "
                                                     f"is {deg(value)} from its own planned "
                                                     "position (EgmRobot.planned; more "
                                                     f"than {deg(bound)}): the reading is "
                                                     "not where the arm stands, and "
                                                     "nothing more is sent to it (the "
                                                     "controller holds where it is)",
        SupervisorReason.kStartBeyondLimit: f"the robot's first reading of joint {joint} "
                                            f"is {deg(value)}, beyond the model's limit "
                                            f"{deg(bound)}: jog it inside, or check the "
                                            "model's limits against the controller's",
    }[reason]
    return f"EGM supervisor {state.name[1:].lower()}: {text}"


# Why a hold began, for the line a run says of it after the hold may be over
# (DescribeLastHold): the reason's own text needs the hold's values, gone by then.
_HOLD_CAUSES = {
    SupervisorReason.kSilence: "the robot went silent for watchdog_timeout",
    SupervisorReason.kMissedCycles: "the PC fell behind: it left max_missed_cycles robot "
                                    "cycles in a row unanswered",
    SupervisorReason.kWaitingForReference: "the upstream reference did not start from "
                                           "the held command",
    SupervisorReason.kInvalidReference: "the control chain's reference was not finite",
}


# The mode's slots counting each cause's holds (after _ModeView's named ones, the last
# of which is slot 19).
HOLD_CAUSE_SLOTS = {reason: 20 + i for i, reason in enumerate(_HOLD_CAUSES)}
assert _ModeView.waiting_for_robot.index == 20 + len(_HOLD_CAUSES), \
    "a cause's slot outside the mode"


def HoldCauseCounts(mode) -> dict[str, int]:
    """Holds entered so far per cause, by the cause's words (_HOLD_CAUSES); holds for
    a reason not listed there, if any, under "other causes"."""
    vector = _ModeView(mode).vector
    counts = {_HOLD_CAUSES[reason]: int(vector[slot])
              for reason, slot in HOLD_CAUSE_SLOTS.items()}
    listed = sum(counts.values())
    if int(vector[_ModeView.holds.index]) > listed:
        counts["other causes"] = int(vector[_ModeView.holds.index]) - listed
    return counts


def FormatHoldCauses(counts: dict[str, int]) -> str:
    """"2 because <cause>; 1 because <cause>" of holds counted per cause
    (HoldCauseCounts' keys)."""
    return "; ".join(f"{n} because {cause}" for cause, n in counts.items())


def DescribeLastHold(mode) -> str | None:
    """"at t = … s: <why>" of the latest hold the supervisor entered (None: none yet)."""
    mode = _ModeView(mode)
    if mode.holds < 1 or not math.isfinite(mode.last_hold_time):
        return None
    reason = SupervisorReason(int(mode.last_hold_reason))
    cause = _HOLD_CAUSES.get(reason, reason.name[1:])
    return f"at t = {mode.last_hold_time:.3f} s: {cause}"


def _WorstExcess(values: list, bounds: list) -> int:
    """The index of the largest values[i] − bounds[i], the first of equals; a NaN
    difference is the largest (np.argmax's rule, on floats)."""
    worst, excess = 0, values[0] - bounds[0]
    for i in range(1, len(values)):
        if math.isnan(excess):
            break
        difference = values[i] - bounds[i]
        if difference > excess or math.isnan(difference):
            worst, excess = i, difference
    return worst


def _WaitingText(joint: int, difference: float, tolerance: float) -> str:
    """What a kWaitingForReference hold waits for: the joint (1-based; 0: none) whose
    reference is farthest from the held command, and by how much (rad)."""
    if not joint:
        return " (the held command is still braking to rest)"
    return (f" (joint {joint}'s reference is {math.degrees(difference):.3f} deg from it, "
            f"more than {math.degrees(tolerance):.3f} deg)")


def _NotRunningText(bits: float) -> str:
    """What a kRobotNotRunning stop's value (ROBOT_RUNNING_FLAGS bits) says was off."""
    bits = int(bits) if math.isfinite(bits) else 0
    flags = {name: not bits & (1 << i) for i, name in enumerate(ROBOT_RUNNING_FLAGS)}
    flags["collision"] = not flags.pop("collision_free")
    return "; ".join(RobotNotReadyReasons(**flags)) or "a state flag was off"


class EgmSupervisor(LeafSystem):
    """Judges the robot's feedback and timing, and makes the command the PC sends.

    .. pydrake_system::

        name: EgmSupervisor
        input_ports:
        - position_reference
        - velocity_reference
        - position_reported
        - tick
        - robot_running
        output_ports:
        - position_command
        - velocity_command
        - position_measured
        - state
        - reason

    ``position_reference``, ``velocity_reference`` (6, rad, rad/s): the control chain's.
    ``position_reported`` (6, rad): what the newest message says, unchecked (the
    receiver's output). ``tick`` (``TICK_SIZE``): the tick source's record of this cycle.
    ``robot_running`` (4: ``ROBOT_RUNNING_FLAGS``, 1.0 or 0.0, the newest message's;
    unconnected: taken as running, for a supervisor tested alone).
    ``position_command``, ``velocity_command``: what is sent (state). ``position_measured``:
    the last accepted reading (state). ``state`` (:class:`SupervisorState`), ``reason``
    (:class:`SupervisorReason`).

    ``settings``: :class:`SupervisorSettings`; ``limits``: the robot's RobotLimits
    (position, velocity, acceleration).
    """

    def __init__(self, settings: SupervisorSettings, limits, initial_positions, *,
                 command_offset: float):
        super().__init__()
        if not (0 < settings.watchdog_timeout < settings.abort_timeout):
            raise ValueError(
                f"watchdog_timeout ({settings.watchdog_timeout} s) must be > 0 and < "
                f"abort_timeout ({settings.abort_timeout} s)")
        period = float(settings.period)
        if not period > 0:
            raise ValueError(f"egm_period must be > 0 s, got {period}")
        if not 0 < command_offset < period:
            raise ValueError(f"command_offset must be in (0, egm_period), got "
                             f"{command_offset}")
        q0 = CheckJointVector("initial_positions", initial_positions)
        self._settings = settings
        self._period = period
        self._lower = np.asarray(limits.position_lower, dtype=float)
        self._upper = np.asarray(limits.position_upper, dtype=float)
        self._model_speed = np.asarray(limits.velocity, dtype=float)
        self._speed_limit = np.asarray(
            CapJointSpeeds(limits, settings.max_joint_speed).velocity, dtype=float)
        self._acceleration = np.asarray(limits.acceleration, dtype=float)
        # The same as floats: the checks run on six joints every tick, where numpy's
        # per-call cost is most of the work (benchmarks/results/egm_tick.md).
        self._lower_list = self._lower.tolist()
        self._upper_list = self._upper.tolist()
        self._jump_speed_list = (JUMP_SPEED_FACTOR * self._model_speed).tolist()
        self._jump_acceleration_list = (
            JUMP_ACCELERATION_FACTOR * self._acceleration).tolist()
        self._speed_limit_list = self._speed_limit.tolist()
        n = NUM_JOINTS
        self._reference = self.DeclareVectorInputPort("position_reference", n)
        self._velocity_reference = self.DeclareVectorInputPort("velocity_reference", n)
        self._reported = self.DeclareVectorInputPort("position_reported", n)
        # Optional: the controller's planned joints, NaN where unknown.
        self._planned = self.DeclareVectorInputPort("planned_reported", n)
        self._tick = self.DeclareVectorInputPort("tick", TICK_SIZE)
        self._robot_running = self.DeclareVectorInputPort(
            "robot_running", len(ROBOT_RUNNING_FLAGS))
        self._mode = self.DeclareDiscreteState(_ModeView.Initial().vector)
        self._q_command = self.DeclareDiscreteState(q0)
        self._v_command = self.DeclareDiscreteState(n)
        self._q_accepted = self.DeclareDiscreteState(q0)
        # The reading accepted before the last one, after its time (NaN: none yet): the
        # joints' speed for the jump bound (JUMP_ACCELERATION_FACTOR); and the speed the
        # commands asked of each joint lately, rad/s (_Command).
        self._accepted_before = self.DeclareDiscreteState(np.full(1 + n, math.nan))
        self._asked_speed = self.DeclareDiscreteState(n)
        self._frozen = self.DeclareDiscreteState(np.full(3 * n, math.nan))
        # A kRobotNotRunning stop's way back to the arm (_ReturnToArm): its phase
        # (_RETURN_*), since when the command is at rest (a _WATCHED_STOPS stop's
        # too), the target, and the command's speed at the stop.
        self._return = self.DeclareDiscreteState(
            np.concatenate([[_RETURN_BRAKING], np.full(1 + 2 * n, math.nan)]))
        # The readings accepted after a stop, judged over SETTLE_WINDOW (_JudgeSettling):
        # the window's start time and reading, the last verdict's window start, whether
        # it was settled, its fastest joint and that joint's speed.
        self._settle = self.DeclareDiscreteState(np.full(_S_SIZE, math.nan))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._Decide)
        self.DeclarePeriodicDiscreteUpdateEvent(period, command_offset, self._Command)
        for name, index in (("position_command", self._q_command),
                            ("velocity_command", self._v_command),
                            ("position_measured", self._q_accepted)):
            self.DeclareStateOutputPort(name, index)
        mode_only = {self.discrete_state_ticket(self._mode)}
        self._state = self.DeclareVectorOutputPort(
            "state", 1, lambda context, output: output.SetAtIndex(
                0, self._Mode(context).state), prerequisites_of_calc=mode_only)
        self.DeclareVectorOutputPort(
            "reason", 1, lambda context, output: output.SetAtIndex(
                0, self._Mode(context).reason), prerequisites_of_calc=mode_only)

    def get_state_output_port(self):
        return self._state

    def speed_limit(self) -> np.ndarray:
        """The joint speeds commands are clamped to, rad/s."""
        return self._speed_limit.copy()

    def _Mode(self, context, *, copy: bool = False) -> "_ModeView":
        """The mode in ``context``, read-only; ``copy``: a copy to change and store."""
        vector = context.get_discrete_state(self._mode).get_value()
        return _ModeView(vector.copy() if copy else vector)

    def Describe(self, context, robot_not_running: list[str] | None = None) -> str:
        """One line on the state and its reason (``robot_not_running``: see
        DescribeSupervisor)."""
        return DescribeSupervisor(self._Mode(context).vector, robot_not_running)

    def State(self, context) -> SupervisorState:
        return self._Mode(context).State()

    def Reason(self, context) -> SupervisorReason:
        return self._Mode(context).Reason()

    def Counts(self, context) -> dict:
        """Holds entered, cycles whose command was clamped, and holds (a silence, the
        PC's unanswered cycles) resumed from where the arm had run on to, so far."""
        mode = self._Mode(context)
        return {"holds": int(mode.holds), "clamped_cycles": int(mode.clamped),
                "resumed_from_arm": int(mode.resumed_from_arm)}

    def DescribeResumedFromArm(self, context) -> str | None:
        """The line for the latest hold resumed from where the arm had run on to (None:
        none yet)."""
        mode = self._Mode(context)
        if mode.resumed_from_arm < 1:
            return None
        return (f"joint {int(mode.ran_on_joint) + 1} had run on "
                f"{math.degrees(mode.ran_on_value):.3f} deg past the last command while "
                "no new one reached the robot (its controller kept the last speed it "
                "was sent): the command brakes to rest from where the arm stands, and "
                "the run resumes from there")

    def DescribeLastHold(self, context) -> str | None:
        """When and why the latest hold began (DescribeLastHold; None: none yet)."""
        return DescribeLastHold(self._Mode(context).vector)

    def HoldCauseCounts(self, context) -> dict[str, int]:
        """Holds entered so far per cause, in words (HoldCauseCounts)."""
        return HoldCauseCounts(self._Mode(context).vector)

    def BrakeLimits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(acceleration, position lower, position upper) its stops brake within, rad/s²
        and rad: for a stop that has to be made without the diagram
        (EgmDrivenLoop.BrakeWithoutDiagram)."""
        return self._acceleration.copy(), self._lower.copy(), self._upper.copy()

    def HasCommand(self, context) -> bool:
        """False until a first message was accepted: before it the command is only a
        default, which must never be sent (the arm could be anywhere)."""
        return bool(self._Mode(context).anchored > 0.5)

    def SetInitialPositions(self, context, q) -> None:
        """Where the command and the accepted reading start (rad): the robot's position
        from its first message, before the simulator is initialised."""
        q = CheckJointVector("q", q)
        context.get_mutable_discrete_state(self._q_command).SetFromVector(q)
        context.get_mutable_discrete_state(self._q_accepted).SetFromVector(q)

    def BacklogFeedbackFault(self, context, q, now: float, *, restarted: bool = False):
        """(reason, joint, value, bound) this system would stop on were ``q`` (rad) the
        reading it judges at ``now``, the time of the coming tick (``context`` its own,
        before that tick's update), or None: a joint not finite, beyond its limit by
        more than feedback_limit_margin, or a jump from the reading accepted before,
        over the time since then. The driving loop asks it of the messages superseded
        in a backlog, each judged as it would have been as the drain's newest (QA8: a
        NaN there was never judged; a one-message jump of a joint followed by a sound
        reading was not either). The following error and a frozen reading are judged
        on the newest alone: both are about where the arm is now, or over a time. A
        reading of another length than the arm's joints cannot be read: a fault too."""
        values = np.asarray(q, dtype=float).ravel().tolist()
        if len(values) != NUM_JOINTS:
            return SupervisorReason.kFeedbackNotFinite, 0, math.nan, math.nan
        absurd = self._AbsurdReading(values)
        if absurd is not None or restarted:
            # A restarted session's readings continue none before it (_FeedbackFault).
            return absurd
        mode = self._Mode(context)
        if (mode.State() == SupervisorState.kStopped
                or mode.Reason() == SupervisorReason.kNoMessageYet):
            return None
        dt_accepted = now - mode.last_accepted_time
        if not math.isfinite(dt_accepted):
            return None
        return self._JumpFault(
            values, context.get_discrete_state(self._q_accepted).get_value().tolist(),
            dt_accepted, self._AcceptedBefore(context, mode),
            self._AskedSpeed(context))

    def JumpBetween(self, q_before, q_after, dt: float):
        """(joint, distance, bound) of the joint that moved farther between two readings
        ``dt`` s apart (two messages of one backlog, rad) than JUMP_SPEED_FACTOR times
        its speed limit allows, plus JUMP_SLACK; or None. The readings of a backlog are
        judged one against the next by it: against the reading accepted before a 300 ms
        stall, a joint that jumped 20 deg for one message of the backlog was within
        what it could move (an independent robot side)."""
        worst, joint, bound = 0.0, -1, 0.0
        for i, (a, b, speed) in enumerate(zip(q_before, q_after, self._jump_speed_list)):
            allowed = speed * dt + JUMP_SLACK
            excess = abs(b - a) - allowed
            if excess > worst:
                worst, joint, bound = excess, i, allowed
        return None if joint < 0 else (joint, worst + bound, bound)

    def _AskedSpeed(self, context) -> list:
        """Per joint, the faster of its commanded speed and the speed its command steps
        asked of it lately (JUMP_ACCELERATION_FACTOR's comment), rad/s."""
        v = context.get_discrete_state(self._v_command).get_value().tolist()
        asked = context.get_discrete_state(self._asked_speed).get_value().tolist()
        return [max(abs(a), b) for a, b in zip(v, asked)]

    def _AcceptedBefore(self, context, mode) -> tuple[float, list] | None:
        """(dt, q): the reading accepted before the last one, dt s before it, or None."""
        before = context.get_discrete_state(self._accepted_before).get_value().tolist()
        dt = mode.last_accepted_time - before[0]
        return (dt, before[1:]) if dt > 0 else None

    def _JumpFault(self, q: list, q_accepted: list, dt_accepted: float, before=None,
                   asked=None):
        """(kFeedbackJump, joint, jump, bound) when a joint's reading moved from the
        accepted one farther than it can over dt_accepted, else None: farther than its
        speed limit allows, or (``before``: (dt, q) of the reading accepted before that
        one, see _AcceptedBefore) than its speed over those two readings or the speed
        its commands asked of it (``asked``, _AskedSpeed), the faster, changed at
        JUMP_ACCELERATION_FACTOR times its acceleration limit, allows."""
        jump = [abs(a - b) for a, b in zip(q, q_accepted)]
        reach = [speed * dt_accepted for speed in self._jump_speed_list]
        if before is not None:
            dt_before, q_before = before
            change = dt_before + dt_accepted
            for i, acceleration in enumerate(self._jump_acceleration_list):
                speed = abs(q_accepted[i] - q_before[i]) / dt_before
                if asked is not None:
                    speed = max(speed, asked[i])
                reach[i] = min(reach[i], (speed + acceleration * change) * dt_accepted)
        reach = [r + JUMP_SLACK for r in reach]
        worst = _WorstExcess(jump, reach)
        if jump[worst] > reach[worst]:
            return SupervisorReason.kFeedbackJump, worst, jump[worst], reach[worst]
        return None

    def _AbsurdReading(self, values: list):
        """(reason, joint, value, bound) of a reading (a list of floats, rad) wrong
        whatever came before it (a joint not finite, or beyond its limit plus
        feedback_limit_margin), or None."""
        for i, value in enumerate(values):
            if not math.isfinite(value):
                return SupervisorReason.kFeedbackNotFinite, i, value, math.nan
        margin = self._settings.feedback_limit_margin
        lower, upper = self._lower_list, self._upper_list
        for i, value in enumerate(values):
            if value < lower[i] - margin:
                return SupervisorReason.kFeedbackOutOfRange, i, value, lower[i]
            if value > upper[i] + margin:
                return SupervisorReason.kFeedbackOutOfRange, i, value, upper[i]
        return None

    # --- the checks ------------------------------------------------------------------

    def _FeedbackFault(self, q, q_accepted, dt_accepted, first: bool, before=None,
                       asked=None, restarted: bool = False):
        """(reason, joint, value, bound) of the first thing wrong with a reading by
        itself, or None (the vectors as lists of floats): not finite, beyond the limits,
        a jump. Its distance from the command is the caller's (_FollowingFault), after
        the run-on check. ``restarted``: the first reading of a session the controller
        restarted, which continues no earlier reading (no jump from them, and
        _MovedInNewSession judges its distance from the command)."""
        absurd = self._AbsurdReading(q)
        if absurd is not None or restarted:
            return absurd
        if first:
            # Inside the margin but beyond the limit: the first command, clipped into the
            # limits, would step there at zero speed within one cycle (QA: 1.5 deg in
            # 4 ms, where 70 deg/s allows 0.28), and the chain, planned from the reading,
            # could never start from it.
            lower, upper = self._lower_list, self._upper_list
            for i in range(NUM_JOINTS):
                if q[i] < lower[i]:
                    return SupervisorReason.kStartBeyondLimit, i, q[i], lower[i]
                if q[i] > upper[i]:
                    return SupervisorReason.kStartBeyondLimit, i, q[i], upper[i]
            return None
        if math.isfinite(dt_accepted):
            return self._JumpFault(q, q_accepted, dt_accepted, before, asked)
        return None

    def _FollowingFault(self, q, q_command, v_command):
        """(kFollowingError, joint, value, bound) of a reading farther from its command
        than max_following_error plus the command's speed times following_lag, or
        None."""
        return self._BeyondLaggingCommand(SupervisorReason.kFollowingError, q, q_command,
                                          v_command, self._settings.max_following_error)

    def _BeyondLaggingCommand(self, reason, q: list, q_command: list, v_command: list,
                              base: float):
        """(reason, joint, distance, bound) of the joint whose reading is farthest beyond
        ``base`` plus its command's speed times following_lag from its command (the arm
        lags its command by about its speed times its lag), or None."""
        lag = self._settings.following_lag
        distance = [abs(a - b) for a, b in zip(q, q_command)]
        bound = [base + abs(v) * lag for v in v_command]
        worst = _WorstExcess(distance, bound)
        if distance[worst] > bound[worst]:
            return reason, worst, distance[worst], bound[worst]
        return None

    def _FrozenFault(self, frozen, q, q_accepted, q_command, v_command, now: float,
                     last_accepted_time: float):
        """(reason, joint, value, bound) when a joint's reading has repeated bit for bit
        while its command moved on at a speed (the module docstring), else None; keeps
        each joint's record of a repeat in ``frozen`` (a list of the _FROZEN_* rows end
        to end, NUM_JOINTS each, changed in place). The vectors as lists of floats.

        Moving means a speed reference too: a command that steps with zero speed is one
        a robot under pure speed control (\\PosCorrGain:=0) rightly does not follow."""
        n = NUM_JOINTS
        since_at, then_at, moved_at = (_FROZEN_SINCE * n, _FROZEN_COMMAND * n,
                                       _FROZEN_MOVED_SINCE * n)
        late = None
        for i in range(n):
            if q[i] != q_accepted[i]:
                # A joint whose reading changed: no record.
                frozen[since_at + i] = frozen[moved_at + i] = math.nan
                continue
            starts = math.isnan(frozen[since_at + i])
            if starts:
                # It starts to repeat: since the previous reading came, with its command
                # then.
                frozen[since_at + i] = last_accepted_time
                frozen[then_at + i] = q_command[i]
            moved = abs(q_command[i] - frozen[then_at + i])
            if starts or not moved > FROZEN_FEEDBACK_TRAVEL or v_command[i] == 0:
                frozen[moved_at + i] = math.nan
                continue
            if math.isnan(frozen[moved_at + i]):
                frozen[moved_at + i] = now
            if late is None and now - frozen[moved_at + i] >= FROZEN_FEEDBACK_TIME:
                late = (SupervisorReason.kFeedbackFrozen, i, now - frozen[since_at + i],
                        moved)
        return late

    def _AcceptWhileStopped(self, context, discrete_state, mode, now: float) -> None:
        """After a kRobotNotRunning or a _WATCHED_STOPS stop, a sound reading (finite,
        within the limits plus the margin) is where the arm stands now; the one before
        it and its time go to ``_accepted_before``, as while running, for its speed
        (_ReturnToArm, ReadingsSettled)."""
        q = self._reported.Eval(context).tolist()
        if self._AbsurdReading(q) is not None:
            return
        discrete_state.set_value(self._accepted_before, [mode.last_accepted_time] + (
            context.get_discrete_state(self._q_accepted).get_value().tolist()))
        discrete_state.set_value(self._q_accepted, q)
        mode.last_accepted_time = now
        discrete_state.set_value(self._mode, mode.vector)
        self._JudgeSettling(context, discrete_state, q, now)

    def _NewSessionWhileStopped(self, context, discrete_state) -> None:
        """A kRobotNotRunning stop's command when the controller starts a new session
        (EGM ended, then EGMRunJoint again): where the arm stands, at rest, at once, the
        new session's first reference. Braking on or stepping back later moved an arm
        its new session followed at once (an independent robot side: on, then
        reversed, J5 +0.8 to -3.5 deg/s). Not to a reading its planned joints
        contradict (the command then stays where the stop has it)."""
        q = self._reported.Eval(context)
        if self._AbsurdReading(q.tolist()) is not None or self._ContradictsPlanned(
                context, q) is not None:
            return
        target = np.clip(q, self._lower, self._upper)
        discrete_state.set_value(self._q_command, target)
        discrete_state.set_value(self._v_command, np.zeros(NUM_JOINTS))
        back = context.get_discrete_state(self._return).get_value().copy()
        back[_R_PHASE] = _RETURN_DONE
        back[_R_TARGET:_R_STOP_SPEED] = target
        discrete_state.set_value(self._return, back)

    def _JudgeSettling(self, context, discrete_state, q: list, now: float) -> None:
        """Judges the readings accepted after a stop over windows of SETTLE_WINDOW: once
        a window is that long, its verdict (every joint's mean speed over it below
        SETTLED_READING_SPEED) replaces the last, and a new window starts at ``q``."""
        settle = context.get_discrete_state(self._settle).get_value().copy()
        start = settle[_S_START]
        if math.isnan(start) or now - start >= SETTLE_WINDOW:
            if not math.isnan(start):
                speed = np.abs(np.asarray(q) - settle[_S_Q:_S_Q + NUM_JOINTS]) / (now - start)
                joint = int(np.argmax(speed))
                settle[_S_VERDICT_START] = start
                settle[_S_SETTLED] = float(speed[joint] <= SETTLED_READING_SPEED)
                settle[_S_JOINT], settle[_S_SPEED] = joint, speed[joint]
            settle[_S_START] = now
            settle[_S_Q:_S_Q + NUM_JOINTS] = q
            discrete_state.set_value(self._settle, settle)

    def _ReturnToArm(self, context, discrete_state, q, v, h: float, now: float):
        """(q, v) of a kRobotNotRunning stop's command. The controller said it stopped
        following, which it may not have (a state that flickers for one message, an
        arm still following under a strong \\LpFilter): so first the last command
        brakes to rest within the acceleration limits, never towards the reading (a
        step to it reversed a following arm at 20 times its acceleration). Then, once
        the readings have settled (SETTLED_READING_SPEED, within SETTLE_WAIT), the
        command goes to the last one, rest to rest within the acceleration and speed
        limits (ApproachStep), so that a controller that follows again has nowhere to
        go; not when that is farther than the following bound at the stop (a reading
        that went wrong is not gone to)."""
        back = context.get_discrete_state(self._return).get_value().copy()
        phase = back[_R_PHASE]
        if phase == _RETURN_BRAKING and np.any(v) and self._CollisionStop(context):
            # A collision: the arm is blocked, or the controller's own stop has it; a
            # command braking on pushes on towards what it hit (an independent robot
            # side: 0.13 deg on past an arm stopped in 8 ms, waiting there if the
            # controller followed again). Zero speed at once, where the command is.
            q_next, v_next = q, np.zeros(NUM_JOINTS)
            back[_R_REST_SINCE] = math.nan
        elif phase == _RETURN_BRAKING and np.any(v):
            q_next, v_next = BrakeStep(q, v, self._acceleration, h, self._lower,
                                       self._upper)
            back[_R_REST_SINCE] = math.nan
        elif phase == _RETURN_BRAKING:
            q_next, v_next = q, np.zeros(NUM_JOINTS)
            if math.isnan(back[_R_REST_SINCE]):
                back[_R_REST_SINCE] = now
            arm = context.get_discrete_state(self._q_accepted).get_value()
            if self.ReadingsSettled(context, since=back[_R_REST_SINCE]):
                target = np.clip(arm, self._lower, self._upper)
                far = self._BeyondLaggingCommand(
                    SupervisorReason.kRobotNotRunning, target.tolist(), q.tolist(),
                    back[_R_STOP_SPEED:].tolist(), self._settings.max_following_error)
                # Nor where the controller's own planned joints say the arm is not
                # (an independent robot side: a reading drifted 3 deg inside the
                # following bound was gone to, and a controller following again drove
                # the arm there at 52 deg/s).
                far = far or self._ContradictsPlanned(context, target)
                back[_R_TARGET:_R_STOP_SPEED] = target
                back[_R_PHASE] = (_RETURN_DONE if far is not None or np.array_equal(
                    target, q) else _RETURN_MOVING)
            elif now - back[_R_REST_SINCE] >= SETTLE_WAIT:
                back[_R_PHASE] = _RETURN_DONE
        elif phase == _RETURN_MOVING:
            target = back[_R_TARGET:_R_STOP_SPEED]
            q_next, v_next = ApproachStep(q, v, target, self._acceleration,
                                          self._speed_limit, h)
            q_next, v_next = np.asarray(q_next), np.asarray(v_next)
            if np.array_equal(q_next, target) and not np.any(v_next):
                back[_R_PHASE] = _RETURN_DONE
        else:
            q_next, v_next = q, np.zeros(NUM_JOINTS)
        discrete_state.set_value(self._return, back)
        return q_next, v_next

    def _CollisionStop(self, context) -> bool:
        # A kRobotNotRunning stop's value holds the flags that were off.
        bits = self._Mode(context).value
        return math.isfinite(bits) and bool(int(bits) & _COLLISION_BIT)

    def StopComplete(self, context) -> bool:
        """Whether a stop has come to where it stays: always but while a
        kRobotNotRunning stop still brakes, waits for the readings to settle or goes
        to the arm (_ReturnToArm), and while a _WATCHED_STOPS stop's command brakes or
        its readings have not settled, for up to SETTLE_WAIT once the command is at
        rest (so the PC answers until the arm is at rest, not only its command)."""
        reason = self._Mode(context).Reason()
        back = context.get_discrete_state(self._return).get_value()
        if reason == SupervisorReason.kRobotNotRunning:
            return back[_R_PHASE] == _RETURN_DONE
        if reason not in _WATCHED_STOPS or not self._Mode(context).anchored > 0.5:
            return True
        rest_since = back[_R_REST_SINCE]
        if math.isnan(rest_since):
            return False
        return (self.ReadingsSettled(context, since=rest_since)
                or context.get_time() - rest_since >= SETTLE_WAIT)

    def ReadingsSettled(self, context, since: float = -math.inf) -> bool:
        """Whether the readings show every joint slower than SETTLED_READING_SPEED:
        the last two accepted, the last at ``since`` or later (a clean arm's, at once),
        or the readings accepted since the stop over the last SETTLE_WINDOW judged,
        beginning at ``since`` or later (a noisy or ringing one's: _JudgeSettling)."""
        settle = context.get_discrete_state(self._settle).get_value()
        if settle[_S_VERDICT_START] >= since and settle[_S_SETTLED] > 0.5:
            return True
        mode = self._Mode(context)
        if not mode.last_accepted_time >= since:
            return False
        arm = context.get_discrete_state(self._q_accepted).get_value()
        before = context.get_discrete_state(self._accepted_before).get_value()
        dt = mode.last_accepted_time - before[0]
        return dt > 0 and bool(np.all(np.abs(arm - before[1:])
                                      <= SETTLED_READING_SPEED * dt))

    def SetWaitingForRobot(self, context, waiting: bool) -> None:
        """Marks in ``context`` (this system's, mutable) whether the run still waits for
        the robot to be ready, before any motion: a silence then holds (at rest, at the
        first reading) for as long as it lasts instead of stopping at abort_timeout,
        and is no hold of the run's."""
        mode = self._Mode(context, copy=True)
        mode.waiting_for_robot = 1.0 if waiting else 0.0
        context.get_mutable_discrete_state(self._mode).SetFromVector(mode.vector)

    def WaitingForRobot(self, context) -> bool:
        """Whether the run still waits for the robot to be ready (SetWaitingForRobot)."""
        return self._Mode(context).waiting_for_robot > 0.5

    def ArmFromCommand(self, context) -> tuple[int, float]:
        """(joint, rad) of the joint whose last accepted reading is farthest from the
        command the supervisor holds."""
        q = context.get_discrete_state(self._q_accepted).get_value()
        q_command = context.get_discrete_state(self._q_command).get_value()
        distance = np.abs(q - q_command)
        joint = int(np.argmax(distance))
        return joint, float(distance[joint])

    def UnsettledJoint(self, context) -> tuple[int, float] | None:
        """(joint, mean speed rad/s) of the fastest joint over the last SETTLE_WINDOW
        of readings judged since the stop, or None when none was."""
        settle = context.get_discrete_state(self._settle).get_value()
        if math.isnan(settle[_S_VERDICT_START]):
            return None
        return int(settle[_S_JOINT]), float(settle[_S_SPEED])

    def _MovedInNewSession(self, q: list, q_command: list, v_command: list):
        """(kMovedInNewSession, joint, distance, bound) when the first reading of a
        restarted session is farther from the last command than NEW_SESSION_TOLERANCE
        plus the command's speed times following_lag, else None."""
        return self._BeyondLaggingCommand(SupervisorReason.kMovedInNewSession, q,
                                          q_command, v_command, NEW_SESSION_TOLERANCE)

    def _ContradictsPlanned(self, context, q):
        """(kReadingContradictsPlanned, joint, distance, bound) when the controller's
        planned joints are known and ``q`` is more than PLANNED_READING_TOLERANCE from
        them on a joint, else None."""
        if not self._planned.HasValue(context):
            return None
        planned = self._planned.Eval(context)
        if not np.all(np.isfinite(planned)):
            return None
        off = np.abs(np.asarray(q, dtype=float) - planned)
        joint = int(np.argmax(off))
        if off[joint] > PLANNED_READING_TOLERANCE:
            return (SupervisorReason.kReadingContradictsPlanned, joint, float(off[joint]),
                    PLANNED_READING_TOLERANCE)
        return None

    def _RanOn(self, q: list, q_command: list, held_speed: list, elapsed: float,
               tolerance: float):
        """((kRanOnDuringSilence, joint, distance, bound), the joints more than
        RESUME_TOLERANCE past) when a reading that ends a
        silence (or a PC's unanswered cycles) lies more than ``tolerance`` past the held
        command on a joint, in the direction ``held_speed``, the command's as the hold
        began (behind it, the arm is only catching up), else None; None too when a
        joint lies farther past than that speed could have run it in ``elapsed`` (since
        the last accepted reading) plus JUMP_SLACK: such a reading is not an arm that
        kept its last speed, and is judged as any other (a drifted one must not be
        braked from)."""
        worst, joint, ran = 0.0, -1, []
        for i, (a, b, v) in enumerate(zip(q, q_command, held_speed)):
            # A joint the command held at rest did not run on.
            past = (a - b) * math.copysign(1.0, v) if v else 0.0
            if past > abs(v) * elapsed + JUMP_SLACK:
                return None
            ran.append(past > RESUME_TOLERANCE)
            if past > worst:
                worst, joint = past, i
        if worst > tolerance:
            return (SupervisorReason.kRanOnDuringSilence, joint, worst, tolerance), ran
        return None

    def _ArmSpeedOver(self, q, q_accepted, held_speed, elapsed: float) -> np.ndarray:
        """The speed the arm ran on at over ``elapsed`` since the last accepted reading
        ``q_accepted``: its mean, within the speed limits and, per joint, the command's
        speed as the hold began, ``held_speed`` (it kept that speed, or braked from it
        when the hold's commands reached it)."""
        if not elapsed > 0:
            return np.zeros(NUM_JOINTS)
        cap = np.minimum(self._speed_limit, np.abs(np.asarray(held_speed, dtype=float)))
        return np.clip((np.asarray(q) - q_accepted) / elapsed, -cap, cap)

    def _StopWith(self, discrete_state, mode, stop) -> None:
        """Stops with ``stop``, (reason, joint, value, bound), into the mode state."""
        mode.state = SupervisorState.kStopped
        mode.reason, mode.joint, mode.value, mode.bound = stop
        discrete_state.set_value(self._mode, mode.vector)

    def _NotRunningBits(self, context) -> int:
        """The ROBOT_RUNNING_FLAGS the newest message says are off, as bits (0: running;
        0 too when the input is not connected)."""
        port = self._robot_running
        if not port.HasValue(context):
            return 0
        flags = port.Eval(context)
        return sum(1 << i for i in range(len(ROBOT_RUNNING_FLAGS)) if not flags[i] > 0.5)

    # --- the events ------------------------------------------------------------------

    def _Decide(self, context, discrete_state):
        settings = self._settings
        mode = self._Mode(context, copy=True)
        tick = self._tick.Eval(context)
        now = context.get_time()
        state = mode.State()
        if state == SupervisorState.kStopped:
            if (mode.Reason() == SupervisorReason.kRobotNotRunning
                    or mode.Reason() in _WATCHED_STOPS) and tick[TICK_FRESH] > 0.5:
                self._AcceptWhileStopped(context, discrete_state, mode, now)
                if (mode.Reason() == SupervisorReason.kRobotNotRunning
                        and tick[TICK_RESTARTED] > 0.5):
                    self._NewSessionWhileStopped(context, discrete_state)
            return
        reason = mode.Reason()
        q_command = context.get_discrete_state(self._q_command).get_value()
        v_command = context.get_discrete_state(self._v_command).get_value()
        first = reason == SupervisorReason.kNoMessageYet
        fresh = tick[TICK_FRESH] > 0.5
        if first and not fresh and tick[TICK_STOP] < 0.5:
            return  # nothing to judge yet: hold where the command is
        if fresh:
            q = np.asarray(self._reported.Eval(context), dtype=float)
            q_accepted = context.get_discrete_state(self._q_accepted).get_value()
            # The checks on floats, each vector converted once.
            readings = (q.tolist(), q_accepted.tolist(), q_command.tolist(),
                        v_command.tolist())
            restarted = tick[TICK_RESTARTED] > 0.5 and not first
            if state == SupervisorState.kHolding and reason == SupervisorReason.kSilence:
                # The silence as it ended (its messages' arrivals), the figure the run
                # says (EgmDrivenLoop._SayResumed), not the last silent tick's.
                mode.peak_silence = max(mode.peak_silence, float(tick[TICK_SILENCE_ENDED]))
            # The first reading after a silence: an arm that ran on past the held
            # command (the controller keeps the last speed it was sent while the link
            # is down both ways) is not a following error of the feedback. After an
            # outage the run will not resume from, the stop brakes from the arm, not
            # from the held command behind it; a silence the run resumes from resumes
            # from the arm too, the command braked to rest from there (the chain copies
            # the held command: StationProfile.hold "follow_command"). Resuming from
            # the held command pulled the arm back by what it ran on, 0.1-0.3 deg after
            # 20-70 ms drops (a fourth independent robot side).
            silence_ended = (state == SupervisorState.kHolding
                             and reason == SupervisorReason.kSilence and not first
                             and not restarted)
            # Before anything has moved, a stream that resumes after a silence waited
            # out is a session the controller started anew (its program restarted, the
            # arm perhaps jogged meanwhile): judged as a restarted one's first reading,
            # never followed from the old first reading (an independent robot side: the
            # arm moved 10 deg in the pause was answered with the old pose and driven
            # back, then a NaN ended the run).
            if silence_ended and mode.waiting_for_robot > 0.5:
                silence_ended, restarted = False, True
            after_silence = (silence_ended and not settings.resume_after_silence
                             and mode.peak_silence
                             >= OUTAGE_FACTOR * settings.watchdog_timeout)
            # A PC that left max_missed_cycles unanswered: the controller kept the last
            # correction meanwhile, its speed too, and the hold this message begins
            # brakes from the arm in the same way.
            missed_hold = (state == SupervisorState.kOk and not first and not restarted
                           and int(tick[TICK_MISSED]) >= settings.max_missed_cycles)
            elapsed = now - mode.last_accepted_time
            fault = self._FeedbackFault(readings[0], readings[1], elapsed, first,
                                        self._AcceptedBefore(context, mode),
                                        self._AskedSpeed(context), restarted)
            ran_on = anchored = None
            if (silence_ended or missed_hold) and fault is None:
                held_speed = (readings[3] if missed_hold else context.get_discrete_state(
                    self._return).get_value()[_R_STOP_SPEED:].tolist())
                judged = self._RanOn(readings[0], readings[2], held_speed, elapsed,
                                     NEW_SESSION_TOLERANCE if after_silence
                                     else RESUME_TOLERANCE)
                # Nor is a reading the controller's own planned joints contradict: the
                # command is not taken there.
                if judged is not None and self._ContradictsPlanned(context, q) is None:
                    ran_on, ran = judged
            if ran_on is not None:
                # Joint by joint: those that ran on past the held command go on from
                # the arm's reading and speed; the others (at rest, or behind it
                # catching up) from the held command, which a step to their readings
                # would only jerk, and their following error is judged as ever.
                anchored = (np.where(ran, np.clip(q, self._lower, self._upper), q_command),
                            np.where(ran, self._ArmSpeedOver(q, q_accepted, held_speed,
                                                             elapsed), v_command))
            if fault is None and not first and not restarted:
                fault = self._FollowingFault(
                    readings[0], *((readings[2], readings[3]) if anchored is None
                                   else (anchored[0].tolist(), anchored[1].tolist())))
            if fault is None and not first:
                frozen = context.get_discrete_state(self._frozen).get_value().tolist()
                fault = self._FrozenFault(frozen, *readings, now,
                                          mode.last_accepted_time)
                discrete_state.set_value(self._frozen, frozen)
            if fault is not None:
                self._StopWith(discrete_state, mode, fault)
                return
            contradicted = self._ContradictsPlanned(context, q) if restarted else None
            if contradicted is not None:
                # A restarted session's first reading is what its first command would
                # go to; the controller says the arm is elsewhere: nothing is sent
                # (HasCommand false), and it holds where it is.
                mode.anchored = 0.0
                self._StopWith(discrete_state, mode, contradicted)
                return
            moved = (self._MovedInNewSession(readings[0], readings[2], readings[3])
                     if restarted else None)
            if moved is not None:
                # A sound reading of where the arm stands: the command goes there
                # (_Command).
                discrete_state.set_value(self._q_accepted, q)
                self._StopWith(discrete_state, mode, moved)
                return
            if ran_on is not None:
                # The command brakes from the arm's own state, its position and its
                # speed over the silence (that of the last correction it kept), not
                # from the held command behind it (an independent robot side: joint 6
                # reversed at 17 deg/s, 0.66 deg, after a 300 ms outage).
                q_command, v_command = anchored
                discrete_state.set_value(self._q_command, q_command)
                discrete_state.set_value(self._v_command, v_command)
                # The command starts anew from the arm's state: its first step is one
                # robot cycle. Braked over the periods since the last command (the
                # diagram's time rejoining the robot's), an arm at 9 deg/s was stopped
                # in one cycle, at 2.6 times its acceleration limit.
                mode.last_command_time = math.nan
                if after_silence:
                    discrete_state.set_value(self._accepted_before,
                                             [mode.last_accepted_time] + readings[1])
                    discrete_state.set_value(self._q_accepted, q)
                    mode.last_accepted_time = now
                    self._StopWith(discrete_state, mode, ran_on)
                    return
                # Resumed: the hold goes on from the arm until the command is at rest
                # and the chain's reference agrees with it (below).
                mode.resumed_from_arm += 1
                mode.ran_on_joint, mode.ran_on_value = ran_on[1], ran_on[2]
            discrete_state.set_value(self._q_accepted, q)
            if not first:
                # A restarted session's first reading continues no earlier one: no
                # speed from them (the speed limit bounds the next reading's jump).
                discrete_state.set_value(
                    self._accepted_before,
                    np.full(1 + NUM_JOINTS, math.nan) if restarted
                    else [mode.last_accepted_time] + readings[1])
            mode.last_accepted_time = now
            if first:
                # The first message: the command starts where the arm stands.
                mode.anchored = 1.0
                discrete_state.set_value(self._q_command, q)
                discrete_state.set_value(self._v_command, np.zeros(NUM_JOINTS))
                q_command, v_command = q, np.zeros(NUM_JOINTS)
            not_running = self._NotRunningBits(context)
            if not not_running:
                mode.running_seen = 1.0
            elif mode.running_seen > 0.5:
                # The controller says it no longer follows: brake, then to where the
                # arm stands (_ReturnToArm).
                mode.state = SupervisorState.kStopped
                mode.reason = SupervisorReason.kRobotNotRunning
                mode.value = float(not_running)
                back = context.get_discrete_state(self._return).get_value().copy()
                back[_R_STOP_SPEED:] = v_command
                discrete_state.set_value(self._return, back)
                discrete_state.set_value(self._mode, mode.vector)
                return

        silence = float(tick[TICK_SILENCE])
        missed = int(tick[TICK_MISSED])
        # Before anything has moved, the controller may restart its session (EGMReset,
        # the program restarted) and fall silent meanwhile: a stop at abort_timeout
        # refused a sound robot (an independent robot side: 3 messages, 2 s of silence,
        # then a steady stream). The command is at rest at the first reading; the run's
        # own wait (--connect-timeout) bounds it, and nothing counts as a hold.
        waiting = mode.waiting_for_robot > 0.5
        q_reference = self._reference.Eval(context)
        v_reference = self._velocity_reference.Eval(context)
        if tick[TICK_STOP] > 0.5:
            code = int(round(tick[TICK_STOP]))
            new = (SupervisorState.kStopped, SupervisorReason(code)
                   if code in _TICK_STOP_REASONS else SupervisorReason.kStopRequested)
        elif silence >= settings.abort_timeout and not waiting:
            mode.peak_silence = max(mode.peak_silence, silence)
            new = (SupervisorState.kStopped, SupervisorReason.kSilenceAbort)
        elif silence > settings.watchdog_timeout:
            mode.peak_silence = max(mode.peak_silence, silence)
            new = (SupervisorState.kHolding, SupervisorReason.kSilence)
        elif fresh and missed >= settings.max_missed_cycles:
            mode.missed_max = max(mode.missed_max, missed)
            # This hold's own count: the run's peak (missed_max) is not this hold's.
            within = (state == SupervisorState.kHolding
                      and reason == SupervisorReason.kMissedCycles)
            mode.missed_hold = max(mode.missed_hold, missed) if within else missed
            new = (SupervisorState.kHolding, SupervisorReason.kMissedCycles)
        elif not (np.all(np.isfinite(q_reference)) and np.all(np.isfinite(v_reference))):
            bad = int(np.flatnonzero(~(np.isfinite(q_reference)
                                       & np.isfinite(v_reference)))[0])
            mode.joint, mode.value = bad, q_reference[bad]
            new = (SupervisorState.kStopped, SupervisorReason.kInvalidReference)
        elif state == SupervisorState.kOk:
            new = (SupervisorState.kOk, SupervisorReason.kNone)
        elif (reason == SupervisorReason.kSilence and not settings.resume_after_silence
              and not waiting
              and mode.peak_silence >= OUTAGE_FACTOR * settings.watchdog_timeout):
            new = (SupervisorState.kStopped, SupervisorReason.kNoResume)
        else:
            # Healthy again: resume once the command is at rest and the upstream
            # reference starts from it (they brake by the same law).
            at_rest = not np.any(v_command)
            difference = np.abs(q_reference - q_command)
            agrees = bool(np.all(difference <= RESUME_TOLERANCE))
            if at_rest and agrees:
                new = (SupervisorState.kOk, SupervisorReason.kNone)
                mode.wait_start = math.nan
            else:
                # What the hold waits for, for its text: the farthest joint, or none
                # (the command still braking).
                worst = int(np.argmax(difference))
                mode.joint = math.nan if agrees else worst
                mode.value = float(difference[worst])
                mode.bound = RESUME_TOLERANCE
                if reason != SupervisorReason.kWaitingForReference or math.isnan(
                        mode.wait_start):
                    mode.wait_start = now
                new = (SupervisorState.kHolding, SupervisorReason.kWaitingForReference)
                if now - mode.wait_start >= settings.abort_timeout:
                    new = (SupervisorState.kStopped, SupervisorReason.kWaitingForReference)
        if new[0] == SupervisorState.kHolding and state == SupervisorState.kOk and not waiting:
            # The command's speed as the hold begins: the way a silent robot runs on
            # (_RanOn).
            back = context.get_discrete_state(self._return).get_value().copy()
            back[_R_STOP_SPEED:] = v_command
            discrete_state.set_value(self._return, back)
            mode.holds += 1
            mode.last_hold_reason, mode.last_hold_time = new[1], now
            slot = HOLD_CAUSE_SLOTS.get(SupervisorReason(new[1]))
            if slot is not None:
                mode.vector[slot] += 1
        if new[0] == SupervisorState.kOk:
            mode.peak_silence = 0.0
        mode.state, mode.reason = new
        discrete_state.set_value(self._mode, mode.vector)

    def _Command(self, context, discrete_state):
        mode = self._Mode(context, copy=True)
        now = context.get_time()
        h = ElapsedPeriods(mode.last_command_time, now, self._period) * self._period
        mode.last_command_time = now
        q = context.get_discrete_state(self._q_command).get_value()
        v = context.get_discrete_state(self._v_command).get_value()
        state = mode.State()
        reason = mode.Reason()
        if state == SupervisorState.kOk:
            q_reference = self._reference.Eval(context).tolist()
            v_reference = self._velocity_reference.Eval(context).tolist()
            q_now = q.tolist()
            lower, upper, limit = self._lower_list, self._upper_list, self._speed_limit_list
            q_next, v_next = [], []
            for i in range(NUM_JOINTS):
                step = limit[i] * h
                # np.clip's order: within the limits, then within a step of the command.
                q_i = min(max(q_reference[i], lower[i]), upper[i])
                q_next.append(min(max(q_i, q_now[i] - step), q_now[i] + step))
                v_next.append(min(max(v_reference[i], -limit[i]), limit[i]))
            if any(a != b for a, b in zip(q_next + v_next, q_reference + v_reference)):
                mode.clamped += 1
        elif (state == SupervisorState.kStopped
              and reason in (SupervisorReason.kMovedInNewSession,
                             SupervisorReason.kAnswersNotTakenUp)):
            # The new session starts from where the arm stands: so does the command, at
            # once and at rest (stepping to it as below would first pull the arm back);
            # as where answers that do not reach the robot are to take it when they do.
            q_next = np.clip(context.get_discrete_state(self._q_accepted).get_value(),
                             self._lower, self._upper)
            v_next = np.zeros(NUM_JOINTS)
        elif (state == SupervisorState.kStopped
              and reason == SupervisorReason.kRobotNotRunning):
            q_next, v_next = self._ReturnToArm(context, discrete_state, q, v, h, now)
        elif reason in (SupervisorReason.kNoMessageYet,
                        SupervisorReason.kStartBeyondLimit):
            # No command yet (the arm's own position, at rest).
            q_next, v_next = q, np.zeros(NUM_JOINTS)
        else:
            # A hold, or a stop (a fault's too): decelerate to rest (FAULT_REASONS).
            q_next, v_next = BrakeStep(q, v, self._acceleration, h, self._lower,
                                       self._upper)
            if (state == SupervisorState.kStopped and reason in _WATCHED_STOPS
                    and not np.any(v_next)):
                back = context.get_discrete_state(self._return).get_value()
                if math.isnan(back[_R_REST_SINCE]):
                    back = back.copy()
                    back[_R_REST_SINCE] = now
                    discrete_state.set_value(self._return, back)
        discrete_state.set_value(self._q_command, q_next)
        discrete_state.set_value(self._v_command, v_next)
        discrete_state.set_value(self._mode, mode.vector)
        # The speed this command's step asks in the one robot cycle that applies it; the
        # earlier ones' decaying at the jump bound's acceleration.
        asked = context.get_discrete_state(self._asked_speed).get_value().tolist()
        q_before = q.tolist()
        q_after = [float(x) for x in q_next]  # a list (kOk) or an array
        period = self._period
        discrete_state.set_value(self._asked_speed, [
            max(abs(after - before) / period, previous - acceleration * h)
            for after, before, previous, acceleration in zip(
                q_after, q_before, asked, self._jump_acceleration_list)])
