"""``EgmDrivenLoop``: the robot's messages are the clock of the diagram.

After Drake's ``LcmDrivenLoop``: the loop waits for the robot's next EgmRobot, puts it in
the EGM station's tick source, advances the diagram to that message's time and sends the
station's answer at once. One message, one control tick, one answer, computed on that
measurement:

- **Time.** The diagram's time is the robot's cycle count times ``egm_period``: every
  accepted message advances it by the robot cycles since the previous one, from the
  robot's ``header.tm``, the cycles whose datagrams were lost or that the PC was too
  late for included. The count is round((tm - tm_anchor) / T_robot) over the
  accumulated tm, not a sum of rounded steps, so a tm with send jitter neither drifts
  nor runs fast. T_robot is the robot's own cycle, the slope of its tm against its
  seqnos, learned from egm_period on (_RobotCycleFit): a real controller's is
  4.032 ms at \\SampleRate 4, its tm stepping 4, 4, ..., 5 ms, and counted in cycles
  of 4 ms every 125th message was two cycles, the references stepping twice. A robot
  cycle off egm_period by more than CYCLE_SAY_TOLERANCE is said once known (the path
  then runs that much slow or fast: the diagram steps egm_period a cycle) and is the
  metrics' ``robot_cycle_s``.
  It is taken only as far as the seqnos or the arrival times corroborate it (a clock that jumps must not make the diagram, and the
  position step that the speed limit allows, jump with it); beyond that it is counted
  (``tm_disagreements``). Logs and metrics are therefore on the robot's time. The PC's
  wall clock decides only what the robot cannot tell: how long it has been silent, and
  how far a tm advance can be believed.
- **The robot's cycle.** The first ``PERIOD_SAMPLES`` message pairs measure it (the
  medians of the header.tm steps and of the arrival intervals, each over its seqno
  advance: RobotPeriod); a run waits for that, answering at rest, and refuses to move
  when by header.tm it is not ``egm_period`` (CheckRobotPeriod: a robot sending every
  4 ms against egm_period 8 ms ran the arm at twice its commanded speed; one sending
  every 12 ms against 4 ms held it nearly every cycle). The loop stops the run on such
  a mismatch even when nobody asks, and from then on when the cycles counted run more
  than ``_TM_LEAD_CYCLES`` ahead of the robot's clock (kRobotPeriodMismatch).
- **Counts.** ``lost_cycles``: datagrams the seqnos show missing (over a silence
  too); ``late_cycles``:
  messages superseded in a backlog that queued while the PC computed, or over a stall
  of the PC inside its wait (the PC was late); ``bunched_cycles``: messages superseded
  in a drain that came while the PC waited, together by the kernel's receive stamps
  (the robot or the network delivered them in a bunch: the PC could answer only the
  newest); ``robot_late_cycles``: cycles the tm shows passed without a
  message (the robot's own long cycles). Only the first three are cycles the PC left
  unanswered (the tick's ``missed``, which holds after ``max_missed_cycles``).
- **Late.** A PC that falls behind finds several datagrams queued; it acts on the
  newest, skips the stale ones without computing them (the diagram's time jumps to the
  newest, and the chain integrates over the whole step), and counts them. It never runs
  ticks back to back, so the position references advance at the rate the speed
  references say, whatever the PC's load.
- **Silent.** When no message comes for ``watchdog_timeout``, the loop makes a tick
  without one every ``egm_period`` of wall time (the supervisor holds: it decelerates
  the command) and sends it to the session's sender, in case only the robot's datagrams
  are lost. When messages return, the diagram's time rejoins the robot's count (never
  going back).
- **Answers.** Every answer sent (a silent tick's too) carries the next header.seqno,
  one more than the previous answer's, as ABB asks of a sensor (EGM manual RW7,
  p. 36), whatever the cycles counted in between.
- **Stop.** When the supervisor stops (a fault, an abort, a stop request), the loop goes
  on answering until the command has been at rest for ``STOP_HOLD_CYCLES`` cycles, so
  the robot's last correction commands zero speed, then raises :class:`RunAborted` (or
  :class:`RunInterrupted` for a signal's stop request) naming the cause; a stop the
  run asks for itself (``RequestStop(why)``: a time-out, a time limit) is named by it.
- **Start.** WaitForFirstMessage drops a backlog queued before the wait (the PC
  planning): the first drain when it skipped ``_STALE_BACKLOG`` - 1 or more or stopped
  at its budget, and every drain after it that still skips anything, unless it shows
  the drain before it (one that emptied the queue) current: its seqno and header.tm
  advanced no more than the wall time between them allows (_ContinuesDrain; datagrams
  that come in bunches). The first fresh message is the first drain that skips nothing
  or continues so.
- **Judged, all of them.** A message superseded in a drain is not acted on, but its
  feedback is judged: the first whose reading the supervisor would stop on whatever
  came before (not finite, beyond its limits) or whose states say the robot stopped
  following is the one the tick's supervisor sees (_Judged).
- **No header.tm.** Every EgmHeader field is optional: a robot that leaves tm out is
  counted by seqno (one egm_period a seqno), said once.
- **Said when it happens.** A silence the messages resume from, and a sequence the
  controller restarted (a new session), one line each (_SayResumed).

The loop quacks like a ``Simulator`` where :mod:`drake_pathfollow.runs.run_on_robot` needs
one (``AdvanceTo``, ``get_context``, ``get_mutable_context``). It takes plain values
(:class:`DrivenLoopSettings`), not the scenario: the station layer's
``DrivenLoopSettingsFromScenario`` (``station/egm_settings.py``) reads them from an
``EgmStation``.
"""

import dataclasses
import gc
import math
import os
import time

import numpy as np
from pydrake.systems.analysis import InitializeParams

from drake_pathfollow.control.braking import BrakeStep
from drake_pathfollow.control.joint_vectors import NUM_JOINTS
from drake_pathfollow.egm.messages import (
    CollisionTriggered, MakeEgmSensor, ParseEgmRobot, PlannedJoints, egm_pb2)
from drake_pathfollow.egm.readiness import (
    NO_MESSAGE_YET, DescribeRobotReady, RobotStatusNotReadyReasons)
from drake_pathfollow.egm.supervisor import (
    COMMAND_OFFSET, OUTAGE_FACTOR, SETTLE_WAIT, RunAborted, SupervisorReason,
    SupervisorState)
from drake_pathfollow.egm.tick_source import EgmTick
from drake_pathfollow.egm.udp_transport import (
    COUNTER_NAMES, CountersByName, EgmUdpTransport, Received, SeqnoDifference)

__all__ = ["EgmDrivenLoop", "DrivenLoopSettings", "RunInterrupted", "RunAborted",
           "STOP_HOLD_CYCLES", "SetRealtimePriority", "DescribeRefusals",
           "DescribeMalformedDrops"]

# An ABB controller's EGM cycle per ms of \SampleRate (4.032 ms at 4: EGM manual RW7,
# p. 17).
ABB_CYCLE_PER_SAMPLE_MS = 1.008
# Cycles the command stays at rest (and is sent) after a stop before the loop ends it.
STOP_HOLD_CYCLES = 5
# A silence that follows this long without an answer from the PC (s) is said to be
# likely its own (DescribeUnansweredBeforeSilence): a controller's \CommTimeout is
# longer than that, a lost datagram or two far shorter.
UNANSWERED_BEFORE_SILENCE = 0.1
# An arm whose readings move faster than this (deg/s) over the first START_MOTION_SPAN
# (s) of a session is said to be moving as it started: well above encoder noise (2e-4
# rad over 16 ms is 0.7 deg/s), well below an arm in motion.
START_MOTION_SPEED_DEG = 2.0
START_MOTION_SPAN = 0.016
# The robot's planned joints (what it executes) are compared with the answers sent over
# this long (s: a robot's delay and a \LpFilter's lag within it), and a joint farther than
# this outside all of them (deg) for as long is said (_CheckPlanned).
PLANNED_WINDOW = 0.2
# Planned joints that move by no more than this between two messages stand still, deg;
# the answers must have moved more than ANSWERS_MOVED_DEG meanwhile for that to say the
# robot does not take them up (_CheckTakenUp).
PLANNED_STILL_DEG = 1e-6
ANSWERS_MOVED_DEG = 0.05
PLANNED_TOLERANCE_DEG = 0.25
# Where within a cycle the loop lets the diagram stop: after the supervisor's command
# (COMMAND_OFFSET), before the bookkeeping at 3/4 of the cycle (which the next advance
# runs first).
_SEND_POINT = COMMAND_OFFSET + 0.05
# Where the bookkeeping of a cycle is surely done, before skipping ahead.
_CYCLE_DONE = 0.8
# The transport's refusal counters, and what each means to the operator (udp_transport's
# COUNTER_NAMES): refused = received − accepted is their sum.
_REFUSALS = (
    ("dropped_sender", "from a host other than controller_host"),
    ("dropped_other_port", "from another port of the controller's host"),
    ("dropped_oversized", "larger than max_datagram_bytes"),
    ("dropped_type_command", "of message type MSGTYPE_COMMAND, not data"),
    ("dropped_type_correction", "of message type MSGTYPE_CORRECTION, not data"),
    ("dropped_type_path_correction", "of message type MSGTYPE_PATH_CORRECTION, not data"),
    ("dropped_undecodable", "undecodable: not an EgmRobot with six feedback joints"),
    ("dropped_duplicate", "duplicates of the newest seqno"),
    ("dropped_out_of_order", "out of order (an older seqno)"),
    ("dropped_seqno_jump", "a seqno jump beyond max_seqno_gap, not (yet) a new sequence taken up"),
    ("session_pending", "before the session (a port's run in sequence too short)"),
)
# Supervisor reasons that blame the robot's silence: a text for them says when datagrams
# did come meanwhile and were refused.
_SILENCE_REASONS = (SupervisorReason.kSilence, SupervisorReason.kSilenceAbort,
                    SupervisorReason.kNoResume)
# Datagrams queued when the wait for the robot begins from which on they are a backlog
# (12 ms of the robot's messages and more), dropped: WaitForFirstMessage.
_STALE_BACKLOG = 3
# The transport's counter of sequences taken up anew (a restarted session).
_RESYNCHRONISED = COUNTER_NAMES.index("resynchronised")
# Refusals that may be a restarted session's first datagram (its seqno from 0, taken up
# once the next continues it): a far seqno, or one behind the newest.
_NEW_SEQUENCE_REFUSALS = (COUNTER_NAMES.index("dropped_seqno_jump"),
                          COUNTER_NAMES.index("dropped_out_of_order"))
# How far (cycles) a drain's newest may run ahead of the wall time since the previous
# drain's and still show that one current (WaitForFirstMessage: datagrams in bunches):
# a bunch of three at 4 ms read a cycle late is 5 cycles; a backlog is hundreds.
_BUNCH_SLACK_CYCLES = 5
# Datagrams of one drain that arrived within this many cycles of each other (the
# kernel's receive timestamps) came together: a bunch (_CountSuperseded).
_BUNCH_SPREAD_CYCLES = 0.5
# Senders a text names at most (the busiest first).
_SENDERS_NAMED = 3
# header.tm is a uint32 of milliseconds: it wraps.
_UINT32 = 2 ** 32
# How far (cycles) the robot's cycles counted may run ahead of its tm: a message
# advances at least one cycle, so a count of round((tm - tm_anchor) / T) runs ahead by
# the rounded spread of the tm's send jitter (one cycle for a spread up to 1.5 T); more
# than this is a clock that stands still.
_TM_LEAD_CYCLES = 2
# utilizationRate (percent) above which the references ask more than the robot can do.
_UTILIZATION_FULL = 100.0
# Consecutive message pairs whose header.tm steps and arrival intervals (each over its
# seqno advance) measure the robot's cycle before anything moves (RobotPeriod): 96 ms
# at 4 ms, 0.58 s at 24 ms. Their median is untouched by a few late or lost ones.
PERIOD_SAMPLES = 24
# How far the cycle by header.tm may be from egm_period. \SampleRate is a multiple of
# 4 ms, so a wrong one is 14 % off at the least (28 against 24 ms, in whole ms of tm).
# The arrivals are said with it, not judged: they carry the PC's and the network's
# jitter (a loaded PC reads a few in a burst), and a robot played in lockstep sends
# its next message as soon as it is answered.
PERIOD_TOLERANCE = 0.10
# The percentile of the tm steps a robot slower than egm_period shows at every one
# (CheckRobotPeriod): a robot at egm_period whose own cycles run late on up to 90 % of
# its first messages still passes.
PERIOD_SHORTEST_PERCENTILE = 10
# How far the robot's cycle learned from header.tm may be from egm_period (relative): a
# real controller's is a few per mille off its \SampleRate (4.032 ms for 4: ABB's EGM
# manual RW7, p. 17), a wrong \SampleRate is refused (CheckRobotPeriod), and a clock
# that stands still or runs fast must not take the count with it.
CYCLE_LEARN_BOUND = 0.03
# The weight of egm_period in the learned cycle, as the fit's sum of (x - x̄)² (cycles²)
# it counts for: a run of n consecutive cycles weighs n³/12, so the robot's own tm
# outweighs it from 23 cycles on, and a few ms of tm jitter on the first messages
# cannot swing the slope (which the bound clips anyway).
_CYCLE_PRIOR_WEIGHT = 1000.0
# The learned cycle is known (said, and in the metrics) once the fit weighs as much as
# this many consecutive cycles (0.4 s at 4 ms): its error from whole-ms tm (0.29 ms
# rms) is then 1e-3 ms, egm_period's pull 4e-4 ms of a 4.032 ms cycle, each a tenth of
# CYCLE_SAY_TOLERANCE and less.
CYCLE_KNOWN_CYCLES = 100
# A learned cycle further than this from egm_period (relative) is said: at 4.032 ms
# against 4 ms (0.8 %) the path runs 0.8 % slow; 0.25 % is 10 µs of a 4 ms cycle.
CYCLE_SAY_TOLERANCE = 0.0025
# How far (ms) a clean clock's whole-ms tm steps from its cycles at most (floor or
# ceil of them: 4 or 5 ms at 4.032), strictly; the cycle learned so far may be off the
# robot's by CYCLE_LEARN_BOUND more (egm_period 4 ms before a 4.032 ms robot's first
# 5 ms step). A step further is tm jitter.
_CYCLE_TM_STEP_MS = 1.0
# The longest tm step (robot cycles, and seqnos) the fit takes: its cycles are rounded
# right with the cycle CYCLE_LEARN_BOUND off (4 x 3 % is far from half a cycle).
_CYCLE_STEP_MAX_CYCLES = 4
# A longer step (seqnos) is taken when its tm is its seqnos' cycles within 1 ms and this
# share of a cycle, up to this many seqnos: at 4.032 ms against 4 (0.8 %) 12 cycles are
# 0.4 ms off, a cycle skipped by a robot 3 % fast 2.4 ms (the slack, 1 ms, 1 of 4).
_CYCLE_LONG_STEP_CYCLES = 12
_CYCLE_LONG_STEP_SLACK = 0.25
# The tm steps with jitter (not a clean clock's, nor a skipped cycle) past which the
# robot's cycle is not learned: more than this share of the steps, and this many.
_CYCLE_IRREGULAR_SHARE = 0.01
_CYCLE_IRREGULAR_MIN = 3


def DescribeRefusals(counters: dict, since: dict | None = None, *,
                     feedback_joints: str = "", names=None) -> tuple[int, str]:
    """(datagrams refused, "N undecodable: ..., M from ...") between the transport's
    ``counters`` and an earlier snapshot ``since`` of them (default: since the start);
    the text names each non-zero reason (of ``names`` only, when given), the
    undecodable ones with ``feedback_joints`` (the transport's
    DescribeFeedbackJoints: what the messages had instead of six joints)."""
    since = since or {}
    refused = ((counters["received"] - since.get("received", 0))
               - (counters["accepted"] - since.get("accepted", 0)))
    parts = []
    for name, meaning in _REFUSALS:
        if names is not None and name not in names:
            continue
        n = counters.get(name, 0) - since.get(name, 0)
        if n:
            if name == "dropped_undecodable" and feedback_joints:
                meaning += f" (in the run so far: {feedback_joints})"
            parts.append(f"{n} {meaning}")
    return refused, ", ".join(parts)


# Drops for what a datagram is (its size, protobuf, type), not where it came from or its
# seqno: said in a run's summary (DescribeMalformedDrops).
_MALFORMED = ("dropped_oversized", "dropped_type_command", "dropped_type_correction",
              "dropped_type_path_correction", "dropped_undecodable")


def DescribeMalformedDrops(transport) -> str:
    """One line on the datagrams the transport dropped for their size, protobuf or
    message type, with counts ("" if none): the run's summary says them as it says
    drops from other ports (QA8: 98 oversized and 196 undecodable were in the metrics
    only)."""
    counters = transport.counters()
    dropped = sum(counters.get(name, 0) for name in _MALFORMED)
    if not dropped:
        return ""
    describe = getattr(transport, "DescribeFeedbackJoints", None)
    _, text = DescribeRefusals(counters, feedback_joints=describe() if describe else "",
                               names=_MALFORMED)
    return f"dropped {dropped} datagrams from the robot's address: {text}"


class _RobotCycleFit:
    """The robot's cycle T_robot (ms): the slope of header.tm against its messages'
    cycles (by seqno, and the whole ones it skipped), in segments over which those are
    known (a new one after a long step, or where its tm jittered or could not be
    believed), pooled over
    every segment (least squares, each segment its own intercept), pulled towards
    ``period_ms`` by _CYCLE_PRIOR_WEIGHT and within CYCLE_LEARN_BOUND of it.

    Not against the cycles counted: those come from this slope, and a count that tm
    jitter pushed a cycle on (where it stays) pulled the slope down and the counts
    further on (two cycles ahead within 50 messages). Sums are Welford's (centred),
    exact enough for days of 4 ms cycles."""

    def __init__(self, period_ms: float):
        self._prior_ms = float(period_ms)
        self._low = (1 - CYCLE_LEARN_BOUND) * self._prior_ms
        self._high = (1 + CYCLE_LEARN_BOUND) * self._prior_ms
        self._closed_sxx = 0.0
        self._closed_sxy = 0.0
        self._n = 0
        self._mean_x = self._mean_y = self._sxx = self._sxy = 0.0
        self.samples = 0
        self.period_ms = self._prior_ms
        # tm steps with jitter; off: too many of them, the cycle is egm_period.
        self.irregular = 0
        self.off = False

    def Restart(self) -> None:
        """Begins a segment: its samples count from another origin."""
        self._closed_sxx += self._sxx
        self._closed_sxy += self._sxy
        self._n = 0
        self._mean_x = self._mean_y = self._sxx = self._sxy = 0.0

    def Add(self, x: float, y: float) -> None:
        """A message ``x`` cycles by seqno, ``y`` ms of tm, from the segment's
        origin."""
        self._n += 1
        self.samples += 1
        dx = x - self._mean_x
        self._mean_x += dx / self._n
        self._mean_y += (y - self._mean_y) / self._n
        self._sxx += dx * (x - self._mean_x)
        self._sxy += dx * (y - self._mean_y)
        slope = ((self._closed_sxy + self._sxy + _CYCLE_PRIOR_WEIGHT * self._prior_ms)
                 / (self._closed_sxx + self._sxx + _CYCLE_PRIOR_WEIGHT))
        self.period_ms = min(self._high, max(self._low, slope))

    def Irregular(self) -> None:
        """A tm step with jitter: it ends the segment, and past _CYCLE_IRREGULAR_SHARE
        of the steps (_CYCLE_IRREGULAR_MIN at least) the fit is off, its cycle
        ``period_ms`` again."""
        self.irregular += 1
        self.Restart()
        if (self.irregular >= _CYCLE_IRREGULAR_MIN
                and self.irregular
                > _CYCLE_IRREGULAR_SHARE * (self.samples + self.irregular)):
            self.off = True
            self.period_ms = self._prior_ms

    def Cycles(self, y: float) -> float:
        """The robot's cycles in ``y`` ms of its tm."""
        return y / self.period_ms

    def Known(self) -> bool:
        """Whether the fit weighs CYCLE_KNOWN_CYCLES consecutive cycles' worth (and is
        not off)."""
        return not self.off and (self._closed_sxx + self._sxx
                                 >= CYCLE_KNOWN_CYCLES ** 3 / 12.0)


@dataclasses.dataclass(frozen=True)
class DrivenLoopSettings:
    """What the loop needs to know of the session (s; the scenario's ``EgmStation``
    fields of the same names, ``period`` its ``egm_period``)."""

    # The robot's cycle.
    period: float
    # Silence after which the loop makes ticks without a message, one per period.
    watchdog_timeout: float
    # The largest step of the robot's clock (header.tm) taken as cycles passed.
    abort_timeout: float
    # Messages in a row whose planned joints stand still while the answers move on
    # before the loop takes it that they do not reach the robot (_CheckTakenUp): the
    # unanswered cycles a hold waits for.
    max_missed_cycles: int = 10


class RunInterrupted(RuntimeError):
    """A stop was requested (SIGINT, SIGTERM); the arm was brought to rest first."""

    interrupted = True

    def __init__(self, message: str, signal_number: int | None = None):
        super().__init__(message)
        self.signal_number = signal_number


def SetRealtimePriority(priority: int = 50) -> str:
    """Asks for SCHED_FIFO at ``priority`` for this process; returns what happened (one
    line: granted, or why not)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"real-time priority: SCHED_FIFO {priority}"
    except (AttributeError, PermissionError, OSError) as e:
        return (f"real-time priority not granted ({e}); run with CAP_SYS_NICE "
                "(docs/real_cell.md, section 2.5)")


class EgmDrivenLoop:
    """Drives ``simulator`` (a diagram holding the EGM station ``station``) by the
    robot's messages on ``transport``, with ``settings`` (:class:`DrivenLoopSettings`).

    ``stop_requested`` is a callable returning a signal number (or True) once a stop has
    been requested, else None/False; ``clock`` gives wall time (s); ``say`` (a callable
    taking a line, or None) hears the robot's cycle once it is known, when it is not
    egm_period (DescribeRobotCycle).
    """

    def __init__(self, simulator, station, transport: EgmUdpTransport,
                 settings: DrivenLoopSettings, *, stop_requested=lambda: None,
                 clock=time.monotonic, say=None):
        self._simulator = simulator
        self._station = station
        self._transport = transport
        # Another port of the controller's host streaming beside the session's (a
        # transport without the check: none).
        self._competing_sender = getattr(transport, "CompetingSender", None)
        self._settings = settings
        self._period = float(settings.period)
        self._stop_requested = stop_requested
        self._clock = clock
        self._say = say
        context = simulator.get_mutable_context()
        self._source = station.GetSubsystemByName("egm_tick_source")
        self._source_context = self._source.GetMyMutableContextFromRoot(context)
        self._supervisor = station.GetSubsystemByName("egm_supervisor")
        self._sensor_port = station.GetOutputPort("egm_sensor")
        self._station_context = station.GetMyContextFromRoot(context)
        self._pending: Received | None = None
        self._last_tm = None
        self._period_ms = 1e3 * self._period
        # The robot's cycles counted since the first message, and the message (tm ms,
        # arrival s, cycles then) they are counted from (_RobotCycles).
        self._robot_cycles = 0
        self._anchor_tm = None
        self._anchor_arrival = None
        self._anchor_cycles = 0
        # The robot's own cycle, learned from its tm against its seqnos (_LearnCycle),
        # and the cycles those count (the whole ones it skipped included).
        self._cycle_fit = _RobotCycleFit(self._period_ms)
        self._seqno_cycles = 0
        self._tm_total = 0
        # The cycles counted at the arrival anchor (the tm anchor moves on a clean
        # clock's steps: _RobotCycles).
        self._arrival_anchor_cycles = 0
        self._cycle_said = False
        # (time s, joints deg) of the first message, and whether the arm's motion as
        # the session started has been judged (_JudgeStartMotion).
        self._first_reading = None
        self._start_judged = False
        # A message counted yet (_RobotCycles), and the line on a header without tm.
        self._counted_any = False
        self._tm_absent_said = False
        # The state fields (motorState, rapidExecState, mciState) the robot's messages
        # have carried, until one of them is missing (said once, then not watched).
        self._states_reported = None
        # Answers sent: the next one's header.seqno (ABB: one more per message sent).
        self._replies = 0
        # The last answer sent (BrakeWithoutDiagram brakes from it).
        self._last_reply = None
        # The positions of the last answers sent, deg (a ring of PLANNED_WINDOW s of
        # them, PlannedOff), and how far the robot's own planned joints have come from
        # all of them: the run's largest (deg, joint) and the messages in a row beyond
        # PLANNED_TOLERANCE_DEG.
        self._sent = None
        self._sent_index = 0
        self._planned_off_max = (0.0, None)
        self._planned_off_run = 0
        self._planned_off_said = False
        # The planned joints standing still while the answers move on (_CheckTakenUp):
        # the previous message's (deg), whether they have ever moved, messages in a row
        # they did not, and the newest answer sent when they stopped (deg).
        self._planned_last = None
        self._planned_moved = False
        self._planned_still = 0
        self._answer_at_still = None
        self._message = None
        # The robot cycles the PC left unanswered just before the newest message.
        self._missed_before_message = 0
        self._unanswered_before_message = 0.0
        # Since when (robot time, s) the robot's messages have said mciConvergenceMet
        # without a break; None: the newest did not.
        self._convergence_since = None
        # The first message that said the robot was not running (its states), for the
        # text of the supervisor's stop on it.
        self._not_running_message = None
        self._last_arrival = None
        self._last_seqno = None
        self._cycle = None  # the diagram's cycle index
        self._cycle_at_message = None
        self._silent_ticks = 0
        self._next_silent_tick = None
        self._silence_ending = False
        self._resumed_from_arm = 0
        self._stop_signal = None
        # The stop the ticks carry (a SupervisorReason code, 0: none), and what the run
        # or the loop said of its own stop (None: a signal's).
        self._stop_code = 0
        self._stop_why = None
        self._at_rest_after_stop = 0
        # The command of the previous tick after a stop: rest is zero speed and a position
        # that no longer changes (a robot-not-running stop walks the command to the arm
        # at zero speed: independent robot side, the run ended 0.7 deg short of it).
        self._stop_position = None
        # (header.tm step s, arrival interval s) of consecutive messages, each over its
        # seqno advance, until PERIOD_SAMPLES (RobotPeriod); from then on a count that
        # runs ahead of the robot's clock stops the run (_RobotCycles).
        self._period_samples: list[tuple[float, float]] = []
        self._clock_behind_stops = False
        # The transport's counters at the newest message, and at the last message
        # before the newest silence began: what was refused since then.
        self._counters_at_message = None
        self._counters_at_silence = None
        self._counters_at_silent_tick = None
        self._new_sequence_refused = 0
        self._withholding = False
        self.response_times: list[float] = []
        self.arrival_times: list[float] = []
        self.counts = {"ticks": 0, "silent_ticks": 0, "late_cycles": 0,
                       "bunched_cycles": 0,
                       "lost_cycles": 0, "robot_late_cycles": 0,
                       "missed_in_a_row_max": 0, "skipped_ticks": 0,
                       # Silent cycles not answered: a datagram that may begin a new
                       # session came (_NewSequenceRefused).
                       "answers_withheld": 0,
                       # tm advances that seqnos and arrival interval did not bear out.
                       "tm_disagreements": 0,
                       # Datagrams queued before the wait for the robot began, dropped.
                       "stale_discarded": 0,
                       # Of the messages' utilizationRate (percent; None: never sent).
                       "utilization_max_percent": None,
                       "utilization_over_100_cycles": 0,
                       # Messages with mciConvergenceMet true.
                       "convergence_met_cycles": 0,
                       # Messages whose planned joints were beyond PLANNED_TOLERANCE_DEG
                       # of every recent answer (_CheckPlanned).
                       "planned_off_cycles": 0,
                       # Messages whose utilizationRate was not a finite number.
                       "utilization_not_finite_cycles": 0,
                       # header.tm of the message the diagram's time 0 is: the robot's
                       # logs and the PC's line up by it.
                       "first_tm_ms": None,
                       # The robot's messages carry no header.tm: counted by seqno.
                       "tm_absent": False}

    # --- what run_on_robot needs of a simulator --------------------------------------

    def get_context(self):
        return self._simulator.get_context()

    def get_mutable_context(self):
        return self._simulator.get_mutable_context()

    def AdvanceTo(self, time_target: float) -> None:
        """Runs ticks until the diagram's (the robot's) time reaches ``time_target``."""
        while self._cycle is None or self._cycle * self._period < time_target:
            self.Step()

    def RequestStop(self, why: str | None = None) -> None:
        """Stops as a signal would: the arm brought to rest, then RunInterrupted; with
        ``why`` (the run's own failure: a time-out, a time limit), RunAborted naming it,
        and the supervisor's reason is kRunStopped, not a stop request (signal)."""
        if why is None:
            self._Stop(SupervisorReason.kStopRequested, None, signal_number=True)
        else:
            self._Stop(SupervisorReason.kRunStopped, why)

    def _Stop(self, reason: SupervisorReason, why: str | None, *, signal_number=None):
        """The first stop of the run is the one the ticks carry from now on."""
        if self._stop_code:
            return
        self._stop_code = int(reason)
        self._stop_why = why
        if signal_number is not None:
            self._stop_signal = signal_number

    # --- the robot's cycle -----------------------------------------------------------

    def RobotPeriod(self) -> tuple[float, float] | None:
        """(by header.tm, by arrivals) the robot's cycle, s: the medians over the first
        PERIOD_SAMPLES message pairs of each step over its seqno advance; None until
        that many have come."""
        if len(self._period_samples) < PERIOD_SAMPLES:
            return None
        by_tm, by_arrival = np.median(np.asarray(self._period_samples), axis=0)
        return float(by_tm), float(by_arrival)

    def CheckRobotPeriod(self) -> str | None:
        """None while the robot's cycle is being measured (RobotPeriod), "" when it is
        ``egm_period`` by header.tm (within PERIOD_TOLERANCE), else the one line that
        says both, the arrivals, and what to set.

        A robot cycle shorter than egm_period ran the arm at the ratio of the two times
        its commanded speed (each message counted one egm_period: QA, robot 4 ms against
        8 ms: 498 mm/s in a 250 mm/s approach); a longer one held it nearly every cycle
        (12 ms against 4 ms: 170 holds)."""
        measured = self.RobotPeriod()
        if measured is None:
            return None
        by_tm, by_arrival = measured
        T = self._period
        # Slower is judged on the shortest steps, and on each step per whole cycle of
        # egm_period it spans: a robot whose own cycles run late (a loaded controller,
        # the fake one on a busy CI machine: its tm steps 8 ms with one seqno when it
        # skips a deadline) still steps its \SampleRate on some of them, and its steps
        # are whole cycles, while a robot at 12 ms never steps 4, and one at 4.5 ms
        # steps 4 and 5 (11.6 % slow, run as 2.9 % by an independent robot side).
        # Faster on the median: a tm with send jitter has short steps too, around
        # egm_period.
        steps = np.asarray(self._period_samples)[:, 0]
        shortest = float(np.percentile(steps, PERIOD_SHORTEST_PERCENTILE))
        per_cycle = float(np.median(steps / np.maximum(1.0, np.round(steps / T))))
        slowest = max(shortest, per_cycle)
        if by_tm >= (1 - PERIOD_TOLERANCE) * T and slowest <= (1 + PERIOD_TOLERANCE) * T:
            return ""
        if by_tm >= (1 - PERIOD_TOLERANCE) * T:
            by_tm = slowest
        heard = (f"header.tm steps {1e3 * by_tm:.1f} ms, arrivals every "
                 f"{1e3 * by_arrival:.1f} ms: medians of {len(self._period_samples)} "
                 "messages")
        if by_tm <= 0:
            return (f"the robot's header.tm does not advance ({heard}); station.egm_period "
                    f"is {1e3 * T:g} ms: check the controller's clock and \\SampleRate")
        if by_tm < T:
            effect = f"the arm would run at {T / by_tm:.2g} times its commanded speed"
        elif by_tm < 1.5 * T:
            effect = (f"the path would run at {T / by_tm:.2g} times its speed, every "
                      "cycle counted late")
        else:
            effect = "the arm would be held nearly every cycle"
        # The cycle to set: the arrivals' where they bear the tm out (a controller's
        # 4.032 ms at \SampleRate 4 steps its tm 4 ms nearly always), else the tm's.
        cycle = round(by_arrival if abs(by_arrival - by_tm) < 0.5e-3 else by_tm, 6)
        # An ABB controller's cycle is 1.008 times its whole-ms \SampleRate.
        sample_rate = max(1, round(1e3 * T / ABB_CYCLE_PER_SAMPLE_MS))
        return (f"the robot sends every {1e3 * by_tm:.3g} ms ({heard}), but "
                f"station.egm_period is {1e3 * T:g} ms: {effect}; set egm_period: "
                f"{cycle:g} in the scenario (and watchdog_timeout: {3 * cycle:g}), or "
                f"\\SampleRate:={sample_rate} in the RAPID program's EGMActJoint")

    def RobotCycle(self) -> float | None:
        """The robot's own cycle (s), learned from its header.tm (_RobotCycleFit), once
        known (CYCLE_KNOWN_CYCLES); else None (also when its tm jitters: egm_period
        counts then)."""
        return 1e-3 * self._cycle_fit.period_ms if self._cycle_fit.Known() else None

    def DescribeRobotCycle(self) -> str:
        """The line that says the robot's cycle when it is known and further than
        CYCLE_SAY_TOLERANCE from egm_period: how much slow or fast the path then runs
        (the diagram steps egm_period a cycle) and what to set; else ""."""
        cycle = self.RobotCycle()
        T = self._period
        if cycle is None or abs(cycle / T - 1.0) <= CYCLE_SAY_TOLERANCE:
            return ""
        # The path's speed in the robot's time over the commanded one.
        pace = T / cycle
        bound = ("" if (1 - CYCLE_LEARN_BOUND) * T < cycle < (1 + CYCLE_LEARN_BOUND) * T
                 else (" or more" if cycle > T else " or less"))
        value = round(cycle, 6)
        return (f"the robot's cycle is {1e3 * cycle:.3f} ms{bound} by its header.tm over "
                f"{self._cycle_fit.samples} messages, not station.egm_period {1e3 * T:g} "
                f"ms: the path runs {100 * abs(1 - pace):.2g} % "
                f"{'slow' if pace < 1 else 'fast'} (the diagram steps egm_period a "
                f"cycle); set egm_period: {value:g} (and watchdog_timeout: "
                f"{3 * value:g}) in the scenario")

    # --- the session -----------------------------------------------------------------

    def SetWaitingForRobot(self, waiting: bool) -> None:
        """Whether the run still waits for the robot to be ready, before anything has
        moved: a silence then is waited out (EgmSupervisor.SetWaitingForRobot), and its
        silent ticks are not answered. With the command at rest at the first reading
        there is nothing to brake, and answers on the PC's own clock to a controller
        restarting its session are what EGM.md warns of (an independent robot side got
        215 answers to its 3 messages before a 2 s restart)."""
        self._supervisor.SetWaitingForRobot(
            self._supervisor.GetMyMutableContextFromRoot(self._simulator.get_mutable_context()),
            waiting)

    def WaitForFirstMessage(self, timeout: float):
        """Blocks until the robot's first valid EgmRobot (RobotStatus of it, SI units);
        TimeoutError naming the address after ``timeout`` s; RunInterrupted when a stop
        is requested meanwhile (nothing has moved)."""
        deadline = self._clock() + timeout
        backlog_checked = False
        # Once a backlog is found, every drain that still skips something (or stops at
        # its budget) is of it too, unless it continues the previous drain in time
        # (_ContinuesDrain): the fresh message is the first drain that skips nothing or
        # continues so.
        discarding = False
        previous_drain = None
        while True:
            signal_number = self._stop_requested()
            if signal_number:
                raise RunInterrupted("stopped while waiting for the robot: nothing moved",
                                     signal_number if signal_number is not True else None)
            remaining = deadline - self._clock()
            if remaining <= 0:
                host, port = self._transport.local_address()
                counters = self._transport.counters()
                refused, reasons = DescribeRefusals(
                    counters, feedback_joints=self._FeedbackJoints())
                heard = (f"{counters['received']} datagrams received, {refused} refused"
                         + (f": {reasons}" if reasons else ""))
                if discarding:
                    heard += (f"; {self.counts['stale_discarded']} discarded as a backlog "
                              "that never emptied (a sender faster than egm_period?)")
                raise TimeoutError(
                    f"no valid EgmRobot on {host}:{port} from "
                    f"{self._transport.controller_host()}"
                    f" within {timeout:g} s ({heard}): {self._NoMessageHint(counters)}")
            received = self._transport.Receive(min(0.1, remaining))
            if received is None:
                continue
            if not backlog_checked:
                backlog_checked = True
                stale = received.superseded + 1 >= _STALE_BACKLOG or received.cut
            else:
                # A backlog longer than one drain (its budget, 1 ms, or 256 datagrams):
                # the second drain's newest was still stale (QA: seqno 255 with 112
                # older skipped), and live runs then began with a jump of 40-512 ms.
                # A drain that skips some is fresh all the same when it continues the
                # previous drain, which emptied the queue, as the wall clock says it
                # should (_ContinuesDrain): a robot whose datagrams come in bunches
                # (a RobotStudio VC, a busy NIC: QA8, three every 12 ms) skips some in
                # every drain, and a run never started.
                stale = discarding and (received.cut or (
                    received.superseded > 0
                    and not self._ContinuesDrain(previous_drain, received)))
            previous_drain = None if received.cut else received
            if stale:
                # Queued while the PC planned: stale (seconds old, and the newest
                # dropped while the socket's buffer was full). Its message made the
                # first move tick a hold of 110-170 "unanswered" cycles and anchored
                # the robot's clock in the past. The time-out bounds the discarding.
                discarding = True
                self.counts["stale_discarded"] += received.superseded + 1
                # What follows continues nothing kept: no seqno jump from it.
                self._transport.ForgetSequence()
                continue
            self._pending = received
            self._states_reported = [name for name in _STATE_FIELDS
                                     if received.message.HasField(name)]
            self._counters_at_message = self._transport.CounterSnapshot()
            return ParseEgmRobot(received.message, check_finite=False)

    def FirstPlanned(self) -> np.ndarray | None:
        """The planned joints (EgmRobot.planned, rad) of the message WaitForFirstMessage
        returned; None when it carries no planned joints for every joint, any not
        finite, or all exactly zero (a sender that leaves them at their default)."""
        if self._pending is None:
            return None
        return PlannedJoints(self._pending.message, NUM_JOINTS)

    def _ContinuesDrain(self, previous: Received | None, received: Received) -> bool:
        """Whether ``received`` (the newest of a drain) shows that the newest of the
        ``previous`` drain (one that emptied the queue) was current, so that everything
        in this drain came after it: its seqno, and its header.tm when both carry one,
        advanced no more than the wall time between the two drains allows, within
        _BUNCH_SLACK_CYCLES. A stale backlog's newest is seconds old (or the newest
        kept while the socket's buffer was full, the robot's later ones dropped): the
        next datagram's seqno and tm are then far ahead of the time that passed."""
        if previous is None:
            return False
        elapsed = received.arrival - previous.arrival
        slack = _BUNCH_SLACK_CYCLES * self._period
        advance = SeqnoDifference(received.seqno, previous.seqno)
        if advance < 1 or advance * self._period > elapsed + slack:
            return False
        header, before = received.message.header, previous.message.header
        if header.HasField("tm") and before.HasField("tm"):
            step_ms = (int(header.tm) - int(before.tm)) % _UINT32
            if step_ms >= _UINT32 // 2 or 1e-3 * step_ms > elapsed + slack:
                return False
        return True

    def _NoMessageHint(self, counters: dict) -> str:
        """What to check when no valid EgmRobot came: the PC's --controller when
        datagrams came from another sender (the robot does send here: QA, a wrong
        host or port was told to check the RAPID program), naming the senders heard;
        else the robot's side."""
        if not (counters.get("dropped_sender") or counters.get("dropped_other_port")):
            return "is the RAPID program running EGMRunJoint towards this address?"
        heard = dict(self._transport.other_ports)
        # Senders on other hosts, where the transport records them (other_hosts).
        heard.update(getattr(self._transport, "other_hosts", None) or {})
        named = sorted(heard.items(), key=lambda item: -item[1])
        listed = ", ".join(f"{host}:{port} ({count})"
                           for (host, port), count in named[:_SENDERS_NAMED])
        if len(named) > _SENDERS_NAMED:
            listed += f" and {len(named) - _SENDERS_NAMED} more"
        if counters.get("dropped_sender") and not getattr(
                self._transport, "other_hosts", None):
            listed = ", ".join(filter(None, [
                listed, f"a host other than {self._transport.controller_host()}"]))
        return (f"datagrams came from {listed}: check --controller "
                "(station.controller_host, station.controller_port) against that sender")

    def Step(self) -> None:
        """One tick: on the next message, or on a silence; then the answer."""
        if not self._stop_code:
            requested = self._stop_requested()
            if requested:
                self._Stop(SupervisorReason.kStopRequested, None,
                           signal_number=requested)
        if self._pending is not None:
            received, self._pending = self._pending, None
        else:
            if self._last_arrival is None:
                raise RuntimeError("EgmDrivenLoop: WaitForFirstMessage first")
            now = self._clock()
            wake = (self._last_arrival + self._settings.watchdog_timeout
                    if self._next_silent_tick is None else self._next_silent_tick)
            received = self._transport.Receive(max(0.0, wake - now))
            if received is None and self._clock() < wake:
                return  # interrupted (a signal): look at the stop request first
        if received is not None:
            cycle, tick = self._FreshTick(received)
        else:
            cycle, tick = self._SilentTick()
        self._Tick(cycle, tick, received)

    def _RobotCycles(self, received: Received) -> int:
        """Robot cycles since the previous message, from header.tm (the robot's own
        clock: right even when the robot itself skipped a cycle) as far as the seqnos
        (lost datagrams) or the arrival times (a long cycle of the robot's) bear it out.

        The count is the robot's since an anchor message, round((tm - tm_anchor) /
        T_robot), never a sum of rounded steps: a tm with send jitter (a step of 6 ms,
        then one of 2 ms) is then counted as the cycles it spans, the rounding error
        staying within a cycle instead of adding up (each step rounded, the larger ones
        counted two and the smaller ones still one, ran the diagram 7-20 % fast). On a
        clean clock (whole-ms tm steps within 1 ms of whole cycles, and none yet that
        was not: _LearnCycle) the anchor moves on to each message whose step it counted
        so: the count then does not carry T_robot's error over a long span, and its
        steps are exact. A message advances at least one cycle (a tm that fell behind
        by the jitter does not take one back). The count may run no further than the
        seqnos (the cycles counted up to the previous message plus this one's seqno
        advance) or the arrival times since the arrival anchor (round((arrival -
        arrival_anchor) / T_arrival), _ArrivalCycle) allow: a tm beyond that (a jump)
        is taken as that bound; a tm step that goes back or is more than abort_timeout
        (a restarted or jumping clock) as the seqno count. Both count in
        ``tm_disagreements`` and move both anchors to that message, so that the robot's
        clock is followed again from there. A count more than ``_TM_LEAD_CYCLES`` ahead
        of the tm's (a clock that stands still while the seqnos go on) counts there
        too."""
        by_seqno = max(1, received.seqno_advance)
        first = not self._counted_any
        self._counted_any = True
        if not received.message.header.HasField("tm"):
            # No robot clock (every EgmHeader field is optional): the seqnos count the
            # cycles, bounded as everywhere by max_seqno_gap (QA8: such a robot was
            # refused as one whose "header.tm does not advance"). Said once.
            self._last_tm = None
            if not self._tm_absent_said:
                self._tm_absent_said = True
                self.counts["tm_absent"] = True
                if self._say is not None:
                    self._say(
                        f"the robot's messages carry no header.tm (seqno "
                        f"{received.seqno}): its cycles are counted from header.seqno, "
                        f"one egm_period ({self._period_ms:g} ms) a seqno; its "
                        "\\SampleRate cannot be checked against egm_period by its clock")
            if not first:
                self._robot_cycles += by_seqno
            return by_seqno
        tm = int(received.message.header.tm)
        previous, self._last_tm = self._last_tm, tm
        if previous is None:
            # The first message with a tm (the first of all, or after messages
            # without one): the count goes on from there.
            if first:
                self.counts["first_tm_ms"] = tm
                self._robot_cycles = 0
            else:
                self._robot_cycles += by_seqno
            self._Anchor(tm, received.arrival)
            self._cycle_fit.Restart()
            return by_seqno
        step_ms = (tm - previous) % _UINT32
        limit = max(by_seqno, int(round(self._settings.abort_timeout / self._period)))
        if step_ms >= _UINT32 // 2 or step_ms > (limit + 0.5) * self._period_ms:
            # Back, or far ahead: the robot's clock restarted or jumped.
            self.counts["tm_disagreements"] += 1
            self._robot_cycles += by_seqno
            self._Anchor(tm, received.arrival)
            return by_seqno
        taken = self._robot_cycles - self._anchor_cycles
        by_tm = int(round(((tm - self._anchor_tm) % _UINT32)
                          / self._cycle_fit.period_ms))
        by_arrival = (self._arrival_anchor_cycles - self._anchor_cycles + int(round(
            (received.arrival - self._anchor_arrival) / self._ArrivalCycle())))
        # No slack for the arrivals' jitter: one cycle more on every message would let a
        # robot clock that runs fast (tm +8 ms a 4 ms message) double every step.
        bound = max(taken + by_seqno, by_arrival)
        if by_tm > bound:
            self.counts["tm_disagreements"] += 1
            advance = max(1, bound - taken)
            self._robot_cycles += advance
            self._Anchor(tm, received.arrival)
            return advance
        advance = max(1, by_tm - taken)
        if taken + advance - by_tm > _TM_LEAD_CYCLES:
            # The robot's clock stands still (or crawls) while its seqnos go on: each
            # message counted one egm_period is then more robot time than passed (QA:
            # a robot sending every 4 ms against egm_period 8 ms moved the arm at twice
            # its speed references). Once the period is measured, that stops the run.
            self.counts["tm_disagreements"] += 1
            if self._clock_behind_stops:
                tm_span = (tm - self._anchor_tm) % _UINT32
                self._Stop(SupervisorReason.kRobotPeriodMismatch, (
                    f"its header.tm fell behind the cycles counted from its messages: "
                    f"{taken + advance} cycles of egm_period {self._period_ms:g} ms in "
                    f"{tm_span} ms of header.tm (it sends more often than egm_period): "
                    "check the RAPID \\SampleRate against station.egm_period"))
        clean = self._LearnCycle(step_ms, by_seqno)
        self._robot_cycles += advance
        if clean == advance and not self._cycle_fit.irregular:
            self._anchor_tm = tm
            self._anchor_cycles = self._robot_cycles
        return advance

    def _ArrivalCycle(self) -> float:
        """The robot's cycle (s) the arrival bound counts in: the one learned, less
        what it may still be off (CYCLE_LEARN_BOUND until it is known, then a tenth of
        CYCLE_SAY_TOLERANCE), and no more than egm_period: over a long span a bound
        counted in too long a cycle would refuse the robot's own skipped cycles (a tm
        step of two cycles over one seqno)."""
        fit = self._cycle_fit
        if fit.off:
            return self._period
        slack = 0.1 * CYCLE_SAY_TOLERANCE if fit.Known() else CYCLE_LEARN_BOUND
        return 1e-3 * min(fit.period_ms, self._period_ms) * (1.0 - slack)

    def _LearnCycle(self, step_ms: int, messages: int) -> int | None:
        """Adds a message whose tm stepped ``step_ms`` over ``messages`` cycles by seqno
        to the fit of the robot's cycle when its tm is a clean clock's, and returns the
        cycles it stepped then (else None): over c of its cycles a whole-ms tm steps
        c T_robot within 1 ms (4 or 5 ms at 4.032), c at least the seqnos' (lost
        datagrams and the cycles the robot skipped are more). c is the step in cycles
        learned so far, which may be CYCLE_LEARN_BOUND off: rounded right up to
        _CYCLE_STEP_MAX_CYCLES (a longer step begins a segment: 24 seqnos over 25
        cycles, taken as 24, made a 4.032 ms cycle 4.078). Any other step is a tm with
        jitter (irregular): past _CYCLE_IRREGULAR_SHARE of them the cycle is no longer
        learned and egm_period counts (the count from an anchor, not the fit, then
        averages the jitter out)."""
        fit = self._cycle_fit
        if fit.off:
            return None
        self._tm_total += step_ms
        cycles = int(round(step_ms / fit.period_ms))
        if messages > _CYCLE_STEP_MAX_CYCLES or cycles > _CYCLE_STEP_MAX_CYCLES:
            # A long step (a PC that reads in backlogs: QA8, 543 ticks over 3700 cycles
            # left the cycle unknown) is taken when its seqnos are its cycles within
            # half a cycle, up to _CYCLE_LONG_STEP_CYCLES: a cycle the robot skipped in
            # it is then off by more than that.
            if (messages <= _CYCLE_LONG_STEP_CYCLES and cycles == messages
                    and abs(step_ms - messages * fit.period_ms)
                    < _CYCLE_TM_STEP_MS + _CYCLE_LONG_STEP_SLACK * fit.period_ms):
                self._seqno_cycles += messages
                fit.Add(self._seqno_cycles, self._tm_total)
                return messages
            fit.Restart()
            return None
        if cycles >= messages and abs(step_ms - cycles * fit.period_ms) < (
                _CYCLE_TM_STEP_MS + CYCLE_LEARN_BOUND * cycles * fit.period_ms):
            self._seqno_cycles += cycles
            fit.Add(self._seqno_cycles, self._tm_total)
            return cycles
        fit.Irregular()
        return None

    def _Anchor(self, tm: int, arrival: float) -> None:
        """Counts the robot's cycles from this message (tm ms, arrival s) on."""
        self._anchor_tm = tm
        self._anchor_arrival = arrival
        self._anchor_cycles = self._arrival_anchor_cycles = self._robot_cycles
        self._cycle_fit.Restart()

    def _CheckStatesStillReported(self, received: Received) -> None:
        """Says once when a state field the robot's messages carried (motorState,
        rapidExecState, mciState) is missing from one: the PC then no longer sees the
        motors going off or the program stopping by it, mid-run, where a robot that
        never sent it is said at the start (an independent robot side: nothing said)."""
        message = received.message
        missing = [name for name in self._states_reported if not message.HasField(name)]
        if not missing:
            return
        self._states_reported = None
        if self._say is not None:
            listed = " and ".join(missing) if len(missing) < 3 else (
                ", ".join(missing[:-1]) + f" and {missing[-1]}")
            self._say(f"warning: the robot's messages no longer carry {listed} (from seqno "
                      f"{received.seqno}): the PC cannot see the motors going off or "
                      "the program or EGM motion stopping by them any more; only the "
                      "following-error and frozen-feedback checks stop the run then")

    def _FreshTick(self, received: Received) -> tuple[int, EgmTick]:
        """The diagram's cycle a message is for, and its tick."""
        counts = self.counts
        if self._competing_sender is not None and not self._stop_code:
            competing = self._competing_sender()
            if competing is not None:
                host, port = received.sender[:2]
                self._Stop(SupervisorReason.kRunStopped, (
                    f"{competing[0]}:{competing[1]} sends EgmRobot messages in sequence "
                    f"too, beside the session's {host}:{port}: two senders on the "
                    "controller's host (a second robot or MultiMove unit, a simulator "
                    "left running?), and which is the arm to drive is in doubt; give "
                    "--controller HOST:PORT (station.controller_port) to pin it"))
        if len(self._period_samples) < PERIOD_SAMPLES and (
                self._last_tm is not None
                or (self._last_arrival is not None
                    and not received.message.header.HasField("tm"))):
            self._SamplePeriod(received)
        if not self._start_judged:
            self._JudgeStartMotion(received)
        if self._states_reported:
            self._CheckStatesStillReported(received)
        advance = self._RobotCycles(received)
        if not self._cycle_said and self._cycle_fit.Known():
            self._cycle_said = True
            text = self.DescribeRobotCycle()
            if text and self._say is not None:
                self._say(text)
        if not self._clock_behind_stops and self.RobotPeriod() is not None:
            # Measured (before anything moves, when the run waits for it: WaitForRobot).
            # A wrong egm_period stops the loop even if nobody asks; a right one lets
            # the count run ahead of the robot's clock by the tm's jitter only, and
            # more than _TM_LEAD_CYCLES stops the run from here on (_RobotCycles).
            self._clock_behind_stops = True
            problem = self.CheckRobotPeriod()
            if problem:
                self._Stop(SupervisorReason.kRobotPeriodMismatch, problem)
        unanswered = 0.0
        if self._cycle is None:
            cycle, missed = 0, 0
        elif self._silent_ticks:
            # The silent ticks covered the gap (and were answered): rejoin the robot's
            # count, never going back.
            cycle = max(self._cycle + 1, self._cycle_at_message + advance)
            missed = 0
            # The datagrams the seqnos show missing are lost cycles all the same, the
            # silent ticks answered in their place counted apart (QA8: a gap of 8 seqnos
            # counted 6 silent ticks and no lost cycle).
            self._CountSuperseded(received)
            counts["lost_cycles"] += max(
                0, max(1, received.seqno_advance) - 1 - received.superseded)
        else:
            cycle = self._cycle + advance
            # Unanswered: the robot's messages in between, superseded in a backlog or
            # lost (the seqnos), never more than the cycles that passed (a seqno that
            # skips ahead while tm and the interval say one cycle lost nothing). Cycles
            # the robot itself sent nothing for are the robot's, not the PC's.
            by_seqno = min(max(1, received.seqno_advance), advance)
            missed = by_seqno - 1
            unanswered = missed * self._period
            self._CountSuperseded(received)
            counts["lost_cycles"] += max(0, missed - received.superseded)
            counts["robot_late_cycles"] += advance - by_seqno
            counts["missed_in_a_row_max"] = max(counts["missed_in_a_row_max"], missed)
            if missed and not received.waited:
                # How long the PC answered nothing: a socket holds only the oldest of
                # a long stall's messages (a 1.5 s freeze read 26 of them and was said
                # as 0.105 s), the arrivals bracket all of it.
                unanswered = max(unanswered,
                                 received.arrival - self._last_arrival - self._period)
        cycles = 1 if self._cycle is None else cycle - self._cycle
        if received.message.HasField("utilizationRate"):
            utilization = received.message.utilizationRate
            if not math.isfinite(utilization):
                # Neither a maximum nor over 100 % (a NaN compares false with both):
                # counted apart, and said.
                counts["utilization_not_finite_cycles"] += 1
            elif (counts["utilization_max_percent"] is None
                    or utilization > counts["utilization_max_percent"]):
                counts["utilization_max_percent"] = utilization
            if utilization > _UTILIZATION_FULL:
                counts["utilization_over_100_cycles"] += 1
        before = self._counters_at_message
        snapshot = self._transport.CounterSnapshot()
        restarted = (before is not None
                     and snapshot[_RESYNCHRONISED] > before[_RESYNCHRONISED])
        self._SayResumed(received, cycle, restarted)
        # The supervisor judges this message in the coming tick: whether the arm ran on
        # over the silence, and the run resumes from it (_SayResumedFromArm; so after
        # cycles the PC left unanswered).
        self._silence_ending = bool(self._silent_ticks)
        # What a silence's text compares with (refusals since): an array copy, named
        # only if a silence is described.
        self._counters_at_message = snapshot
        self._last_seqno = received.seqno
        self._message = received.message
        self._missed_before_message = missed
        self._unanswered_before_message = unanswered
        # What the supervisor judges: the newest, or the first message superseded in
        # this drain that it would stop on had it been the newest (_Judged).
        judged = self._Judged(received, cycle, restarted)
        if self._not_running_message is None and not _StatesRunning(judged):
            self._not_running_message = judged
        self._CheckPlanned(received.message, cycle)
        if received.message.mciConvergenceMet:
            counts["convergence_met_cycles"] += 1
            if self._convergence_since is None:
                self._convergence_since = cycle * self._period
        else:
            self._convergence_since = None
        silence_ended = (received.arrival - self._last_arrival
                         if self._silent_ticks else 0.0)
        self._last_arrival = received.arrival
        self._cycle_at_message = cycle
        self._silent_ticks = 0
        self._next_silent_tick = None
        return cycle, EgmTick(message=judged, fresh=True, cycles=cycles,
                              missed=missed, silence=0.0, stop=self._stop_code,
                              restarted=restarted, silence_ended=silence_ended)

    def _CountSuperseded(self, received: Received) -> None:
        # Messages read and not acted on: the PC's lateness when they had queued while
        # it computed; when they came while it waited, together, the robot's or the
        # network's bunching (an independent robot side sending three every 12 ms read
        # as 1041 late cycles of an idle PC). Together by the kernel's receive stamps:
        # a PC stopped or starved inside its wait finds a backlog that arrived over its
        # stall (a second independent robot side: a 150 ms SIGSTOP counted 37 bunched).
        together = received.spread <= _BUNCH_SPREAD_CYCLES * self._period
        name = "bunched_cycles" if received.waited and together else "late_cycles"
        self.counts[name] += received.superseded

    def _SayResumed(self, received: Received, cycle: int, restarted: bool) -> None:
        """Says, when it happens, a silence the robot's messages resumed from (an outage:
        OUTAGE_FACTOR times watchdog_timeout and longer) and a sequence the
        controller restarted (a new EGM session: the transport took up a far seqno),
        each in one line: what, when (the run's time), how long (QA8: a 1 s outage
        and a restarted session were followed without a word)."""
        if self._say is None or self._last_arrival is None:
            return
        silence = received.arrival - self._last_arrival
        if (self._silent_ticks
                and silence >= OUTAGE_FACTOR * self._settings.watchdog_timeout):
            # An outage (the supervisor's measure: shorter ones, a loaded PC's stalls
            # among them, are in the metrics only, egm_silent_ticks).
            began = self._cycle_at_message * self._period
            ticks = self._silent_ticks
            # A robot that sent what was refused (seven joints, ...) was not silent: the
            # line says so (independent robot side: a 0.5 s "silence" of 7-joint
            # datagrams read as a quiet robot).
            refused = self.DescribeRefusedDuringSilence(
                until=self._counters_at_silent_tick)
            what = ("the robot sent no valid message" if refused
                    else "the robot was silent")
            self._say(
                f"{what} for {silence:.3f} s from t = {began:.3f} s, then its valid "
                f"messages resumed ({ticks} cycle{'s' if ticks != 1 else ''} "
                + ("without a message, none answered: the run was waiting for the "
                   "robot, nothing had moved" if self._supervisor.WaitingForRobot(
                       self._supervisor.GetMyContextFromRoot(self._simulator.get_context()))
                   else "answered without a message meanwhile")
                + f"{refused})")
        if restarted:
            self._say(
                f"the controller restarted its sequence at t = {cycle * self._period:.3f}"
                f" s: seqno {received.seqno} after {self._last_seqno} (a new EGM "
                "session?); the run follows it on")

    def _SayResumedFromArm(self, supervisor_context) -> None:
        """Says, when it happens, that the supervisor re-anchored its command where an
        arm that ran on through a silence stands (EgmSupervisor.DescribeResumedFromArm),
        once per such silence."""
        count = self._supervisor.Counts(supervisor_context)["resumed_from_arm"]
        if count > self._resumed_from_arm:
            self._resumed_from_arm = count
            if self._say is not None:
                self._say(self._supervisor.DescribeResumedFromArm(supervisor_context))

    def _Judged(self, received: Received, cycle: int, restarted: bool = False):
        """The message a tick's supervisor judges: the first of those superseded in the
        drain (received.older) that it would stop on had it been the newest — a joint
        not finite, beyond its limits, or jumped from the reading accepted before the
        drain (EgmSupervisor.BacklogFeedbackFault, at the coming tick's time) — or
        whose states say the robot stopped following (motors off, EGM or RAPID
        stopped), else the newest. A bad reading read in a backlog ends the run as it
        would have as the newest (QA8: a NaN and a joint at 500 deg, superseded, ran to
        the end; so did a joint that jumped for one message); its seqnos and tm are
        counted once, from the newest, as before."""
        if not received.older:
            return received.message
        supervisor_context = self._supervisor.GetMyContextFromRoot(
            self._simulator.get_context())
        now = cycle * self._period
        readings = []  # (seqno, q) of the drain's messages, for _JudgeBacklogSteps
        for message in received.older:
            q = np.deg2rad(np.array(message.feedBack.joints.joints, dtype=float))
            if (self._supervisor.BacklogFeedbackFault(supervisor_context, q, now,
                                                      restarted=restarted)
                    is not None or not _StatesRunning(message)):
                return message
            readings.append((int(message.header.seqno), q.tolist()))
        newest = received.message
        readings.append((int(newest.header.seqno), np.deg2rad(np.array(
            newest.feedBack.joints.joints, dtype=float)).tolist()))
        self._JudgeBacklogSteps(readings, cycle, restarted)
        return received.message

    def _JudgeBacklogSteps(self, readings: list, cycle: int, restarted: bool) -> None:
        """Stops the run (kRunStopped, the command braked to rest) when a joint moved
        farther between two consecutive messages of the backlog, the newest included
        (``readings``: their (seqno, q rad), oldest first), than it can in the cycles
        between them (EgmSupervisor.JumpBetween): a reading that jumped for one message
        and came back. Not across a restarted sequence."""
        if restarted or self._stop_code or any(len(q) != NUM_JOINTS for _, q in readings):
            return
        for (seqno_a, q_a), (seqno_b, q_b) in zip(readings, readings[1:]):
            cycles = SeqnoDifference(seqno_b, seqno_a)
            if cycles < 1:
                continue
            jump = self._supervisor.JumpBetween(q_a, q_b, cycles * self._period)
            if jump is not None:
                joint, distance, bound = jump
                self._Stop(SupervisorReason.kRunStopped, (
                    f"the robot's joint {joint + 1} reading jumped by "
                    f"{math.degrees(distance):.3f} deg between two of its messages "
                    f"(seqno {seqno_a} and {seqno_b}, read together in a backlog at t = "
                    f"{cycle * self._period:.3f} s), more than the "
                    f"{math.degrees(bound):.3f} deg it can move in {cycles} cycle"
                    f"{'s' if cycles != 1 else ''}: its feedback cannot be trusted"))
                return

    def _JudgeStartMotion(self, received: Received) -> None:
        """Says, once, an arm that moves as the session starts: faster than
        START_MOTION_SPEED_DEG between its first reading and one START_MOTION_SPAN
        later (the robot's clock, else the arrivals). EGMRunJoint starts from a
        standstill; the command starts where the first reading stood, at rest, and an
        arm still moving (an independent robot side: J3 at 4 deg/s) is brought back to
        it by the controller in a step of speed nothing said."""
        joints = received.message.feedBack.joints.joints
        if len(joints) != NUM_JOINTS:
            return
        header = received.message.header
        t = 1e-3 * int(header.tm) if header.HasField("tm") else received.arrival
        if self._first_reading is None:
            self._first_reading = (t, tuple(joints))
            return
        t0, q0 = self._first_reading
        elapsed = (t - t0) % (_UINT32 * 1e-3) if header.HasField("tm") else t - t0
        if elapsed < START_MOTION_SPAN:
            return
        self._start_judged = True
        if elapsed > 4 * START_MOTION_SPAN:
            # A pause among the first messages (a session restarted): two readings that
            # far apart say nothing of a speed (10 deg jogged in a 2 s pause read as
            # "moving at 5 deg/s"); the restarted session's reading is judged as one.
            return
        speeds = [abs(a - b) / elapsed for a, b in zip(joints, q0)]
        joint = max(range(NUM_JOINTS), key=speeds.__getitem__)
        if speeds[joint] > START_MOTION_SPEED_DEG and self._say is not None:
            self._say(
                f"warning: the arm was moving as the EGM session started (joint "
                f"{joint + 1} at {speeds[joint]:.1f} deg/s over its first "
                f"{1e3 * elapsed:.0f} ms of readings): EGMRunJoint starts from a "
                "standstill (a fine point before it); the command started where the "
                "first reading stood, at rest, and the controller brings the arm back "
                "to it")

    def _SamplePeriod(self, received: Received) -> None:
        """Records this message's header.tm step and arrival interval over its seqno
        advance (a tm that went back is no sample)."""
        n = max(1, received.seqno_advance)
        if not received.message.header.HasField("tm") or self._last_tm is None:
            # No robot clock: the seqnos count egm_period each (_RobotCycles).
            self._period_samples.append(
                (self._period, (received.arrival - self._last_arrival) / n))
            return
        step_ms = (int(received.message.header.tm) - self._last_tm) % _UINT32
        if step_ms >= _UINT32 // 2:
            return
        self._period_samples.append((1e-3 * step_ms / n,
                                     (received.arrival - self._last_arrival) / n))

    def _SilentTick(self) -> tuple[int, EgmTick]:
        """The next cycle and its tick during a silence of the robot."""
        now = self._clock()
        if not self._silent_ticks:
            self._counters_at_silence = self._counters_at_message
        # Where the silence's refusals end: not in the drain that ends it (whose
        # refusals, a far seqno of a new session, are the resumption's).
        self._counters_at_silent_tick = self._transport.CounterSnapshot()
        self._silent_ticks += 1
        self.counts["silent_ticks"] += 1
        self._next_silent_tick = now + self._period
        return self._cycle + 1, EgmTick(
            message=self._message, fresh=False, cycles=1, missed=0,
            silence=now - self._last_arrival, stop=self._stop_code)

    def _Tick(self, cycle: int, tick: EgmTick, received: Received | None) -> None:
        simulator = self._simulator
        context = simulator.get_mutable_context()
        if self._cycle is not None and cycle > self._cycle + 1:
            # Skip the stale cycles without computing them: finish the last one's
            # bookkeeping, then jump.
            simulator.AdvanceTo((self._cycle + _CYCLE_DONE) * self._period)
            context.SetTime((cycle - 0.1) * self._period)
            simulator.Initialize(InitializeParams(suppress_initialization_events=True))
            self.counts["skipped_ticks"] += cycle - self._cycle - 1
        self._source.Push(self._source_context, tick)
        simulator.AdvanceTo((cycle + _SEND_POINT) * self._period)
        self._cycle = cycle
        supervisor_context = self._supervisor.GetMyContextFromRoot(context)
        if self._silence_ending or (tick.fresh and tick.missed):
            self._silence_ending = False
            self._SayResumedFromArm(supervisor_context)
        # A fresh tick's counters were taken as its message was read (_counters_at_message).
        new_sequence = self._NewSequenceRefused(
            self._counters_at_message if tick.fresh else self._transport.CounterSnapshot())
        if tick.fresh:
            self._withholding = False
        elif new_sequence and not np.any(self._supervisor.GetOutputPort(
                "velocity_command").Eval(supervisor_context)):
            # The robot may be starting a new session from wherever its arm now is: the
            # held command (at rest) must not be its first reference (an independent
            # robot side: the arm jogged 4 deg was pulled 1 deg back by such an answer
            # before the session's next datagram was taken up). Until a message is
            # taken up the controller holds where it is. A command still braking is
            # sent on: a controller keeps the last speed it was sent.
            self._withholding = True
        if self._withholding:
            self.counts["answers_withheld"] += 1
        elif received is None and self._supervisor.WaitingForRobot(supervisor_context):
            pass  # Nothing to brake before motion: a silent tick is not answered.
        elif self._supervisor.HasCommand(supervisor_context):
            self._Send(self._sensor_port.Eval(self._station_context))
        # else: the first message was refused, nothing is known of where the arm is:
        # no answer at all (the controller's CommTimeout ends the session, holding).
        self.counts["ticks"] += 1
        if received is not None:
            # From the datagram's arrival in the socket, not from when it was read.
            self.response_times.append(self._clock() - received.arrival + received.queued)
            self.arrival_times.append(received.arrival)
        self._CheckStopped()

    def _NewSequenceRefused(self, snapshot) -> bool:
        """Whether a datagram was refused as a far or an older seqno
        (_NEW_SEQUENCE_REFUSALS) since the last tick, by the transport's counters
        ``snapshot`` (CounterSnapshot) at this one."""
        refused = sum(int(snapshot[i]) for i in _NEW_SEQUENCE_REFUSALS)
        new = refused > self._new_sequence_refused
        self._new_sequence_refused = refused
        return new

    def _Send(self, sensor) -> None:
        """Sends a copy of ``sensor`` (the station's output, left as it is) with the
        next seqno, one more per answer sent (ABB): the station's counts the diagram's
        cycles, and skips with every message counted two cycles or more."""
        reply = egm_pb2.EgmSensor()
        reply.CopyFrom(sensor)
        reply.header.seqno = self._replies % _UINT32
        self._replies += 1
        self._transport.Send(reply)
        self._last_reply = reply
        sent = reply.planned.joints.joints
        if len(sent) == NUM_JOINTS:
            if self._sent is None:
                rows = max(2, int(round(PLANNED_WINDOW / self._period)))
                self._sent = np.tile(np.asarray(sent, dtype=float), (rows, 1))
            self._sent[self._sent_index] = sent
            self._sent_index = (self._sent_index + 1) % len(self._sent)

    def BrakeWithoutDiagram(self, max_cycles: int) -> bool:
        """Brings the robot's command to rest when the diagram cannot be stepped any more
        (a system raised inside a tick, and Drake's simulator then refuses to advance:
        QA6, a log write's OSError left the arm on its last moving command): from the
        last answer sent, the command decelerates within the joints' acceleration limits
        (BrakeStep, as the supervisor's stops do) and position limits, one answer per
        robot message (or per cycle while the robot is silent, as a hold answers),
        then STOP_HOLD_CYCLES more at rest. Nothing of the diagram is used.

        Returns:
            True once the command was held at rest; False when nothing had been sent
            (the robot never got a command to stop), or after ``max_cycles``.
        """
        last = self._last_reply
        if last is None:
            return False
        q = np.deg2rad(np.array(last.planned.joints.joints, dtype=float))
        speeds = list(last.speedRef.joints.joints)
        v = np.deg2rad(np.array(speeds, dtype=float)) if speeds else np.zeros(len(q))
        acceleration, lower, upper = self._supervisor.BrakeLimits()
        tm_ms = int(last.header.tm)
        at_rest = 0
        for _ in range(max_cycles):
            # The robot's message, or one cycle of its silence: either way one answer.
            self._transport.Receive(self._period)
            q, v = BrakeStep(q, v, acceleration, self._period, lower, upper)
            tm_ms = (tm_ms + int(round(self._period_ms))) % _UINT32
            self._Send(MakeEgmSensor(seqno=0, tm_ms=tm_ms, position=q, velocity=v))
            if not np.any(v):
                at_rest += 1
                if at_rest >= STOP_HOLD_CYCLES:
                    return True
        return False

    def _CheckStopped(self) -> None:
        supervisor_context = self._supervisor.GetMyContextFromRoot(
            self._simulator.get_context())
        if self._supervisor.State(supervisor_context) != SupervisorState.kStopped:
            return
        velocity = self._supervisor.GetOutputPort("velocity_command").Eval(
            supervisor_context)
        position = self._supervisor.GetOutputPort("position_command").Eval(
            supervisor_context)
        moved = self._stop_position is not None and np.any(position != self._stop_position)
        self._stop_position = position.copy()
        if np.any(velocity) or moved or not self._supervisor.StopComplete(
                supervisor_context):
            self._at_rest_after_stop = 0
            return
        self._at_rest_after_stop += 1
        if self._at_rest_after_stop < STOP_HOLD_CYCLES:
            return
        reason = self._supervisor.Reason(supervisor_context)
        not_running = None
        if (reason == SupervisorReason.kRobotNotRunning
                and self._not_running_message is not None):
            not_running = RobotStatusNotReadyReasons(ParseEgmRobot(
                self._not_running_message, check_finite=False))
        text = self._Describe(supervisor_context, not_running)
        if reason == SupervisorReason.kRobotNotRunning:
            text += self.DescribeConvergence()
        if reason in _SILENCE_REASONS:
            text += self.DescribeRefusedDuringSilence() + self.DescribeUnansweredBeforeSilence()
        if reason == SupervisorReason.kFollowingError:
            text += "; " + self._DescribeArmAtFollowingStop(supervisor_context)
        if reason == SupervisorReason.kStopRequested:
            signal_number = self._stop_signal if self._stop_signal is not True else None
            raise RunInterrupted(f"{text}; {self._DescribeArmAtStop(supervisor_context)}",
                                 signal_number)
        raise RunAborted(text)

    def _DescribeArmAtStop(self, supervisor_context) -> str:
        """What a stop request left the arm as: at rest by its readings, or its command
        at rest while the readings still moved SETTLE_WAIT after it."""
        if self._supervisor.ReadingsSettled(supervisor_context):
            return "the arm was brought to rest and held"
        unsettled = self._supervisor.UnsettledJoint(supervisor_context)
        moving = "" if unsettled is None else (
            f": its readings still moved, joint {unsettled[0] + 1} at "
            f"{math.degrees(unsettled[1]):.3g} deg/s, {SETTLE_WAIT:g} s after the "
            "command came to rest (is the controller moving the arm itself?)")
        return f"the arm's command was brought to rest and held{moving}"

    def _DescribeArmAtFollowingStop(self, supervisor_context) -> str:
        """Where a following error's stop left the arm: its command braked where it was
        (not sent to the reading, which may be what drifted), and the arm's readings
        settled by then or still moving SETTLE_WAIT after the command came to rest, how
        far from that command."""
        joint, distance = self._supervisor.ArmFromCommand(supervisor_context)
        text = ("the command was braked to rest where it was, not sent to the reading (it "
                "may be the reading that drifted)")
        far = f"joint {joint + 1} {math.degrees(distance):.3g} deg from the command"
        if self._supervisor.ReadingsSettled(supervisor_context):
            return f"{text}; the arm's readings settled, {far}"
        unsettled = self._supervisor.UnsettledJoint(supervisor_context)
        moving = "" if unsettled is None else (
            f", joint {unsettled[0] + 1} at {math.degrees(unsettled[1]):.3g} deg/s")
        return (f"{text}; the arm's readings still moved{moving}, {SETTLE_WAIT:g} s after "
                f"the command came to rest, {far}: the controller drives the arm on to it "
                "until its \\CommTimeout ends the session")

    def _Describe(self, supervisor_context, not_running=None) -> str:
        """The supervisor's line, with what the run or the loop said of its own stop."""
        text = self._supervisor.Describe(supervisor_context, not_running)
        reason = self._supervisor.Reason(supervisor_context)
        if self._stop_why and reason in (SupervisorReason.kRunStopped,
                                         SupervisorReason.kRobotPeriodMismatch,
                                         SupervisorReason.kAnswersNotTakenUp):
            text += (": " if reason == SupervisorReason.kRunStopped else "; ") + \
                self._stop_why
        return text

    def DescribeReady(self) -> str:
        """The line that says the robot is ready, from its newest message: which states
        it reported running, and which it did not report (then a stop by them cannot be
        seen: readiness.DescribeRobotReady)."""
        message = self._NewestMessage()
        if message is None:
            raise RuntimeError("EgmDrivenLoop: WaitForFirstMessage first")
        return DescribeRobotReady(ParseEgmRobot(message, check_finite=False))

    def DescribeNotReady(self) -> str:
        """What keeps the robot from moving by its newest message, naming the values
        received ("motors are not on (motorState MOTORS_UNDEFINED)"); "" when ready."""
        message = self._NewestMessage()
        if message is None:
            return NO_MESSAGE_YET
        return "; ".join(RobotStatusNotReadyReasons(
            ParseEgmRobot(message, check_finite=False)))

    def _NewestMessage(self):
        """The newest EgmRobot: one waiting for its tick, else the last ticked."""
        return self._pending.message if self._pending is not None else self._message

    def DescribeRefusedDuringSilence(self, until=None) -> str:
        """The clause "; meanwhile N datagrams arrived and were refused: ..." when
        datagrams came since the newest silence began (the last message before it),
        up to now or the counter snapshot ``until``, and the transport refused them,
        else "": a robot that is not silent but sends what cannot be accepted (seven
        joints, another port, ...) must not pass for a silent one."""
        since = (self._counters_at_silence if self._counters_at_silence is not None
                 else self._counters_at_message)
        if since is None:
            return ""
        counters = (self._transport.counters() if until is None
                    else CountersByName(until))
        refused, reasons = DescribeRefusals(counters, CountersByName(since),
                                            feedback_joints=self._FeedbackJoints())
        if refused <= 0:
            return ""
        return (f"; meanwhile {refused} datagrams arrived and were refused"
                + (f": {reasons}" if reasons else ""))

    def _CheckTakenUp(self, planned: np.ndarray, cycle: int) -> None:
        """Stops the run (kAnswersNotTakenUp) when the robot's planned joints, which
        have followed the PC's answers before, stand still for max_missed_cycles
        messages in a row while the answers sent meanwhile moved on by more than
        ANSWERS_MOVED_DEG: the controller holds a correction the PC sent that long
        ago, and the PC's answers are not reaching it (the link is down that way
        only). Its command then goes where the arm stands, at rest: when the answers
        reach the robot again, they take it nowhere. (An independent robot side lost
        the PC's answers for 100 ms, unnoticed; the command was then 0.9 deg ahead of
        the arm, which lunged there at 30 deg/s on a path at 10.9.)"""
        last, self._planned_last = self._planned_last, planned
        if last is None or self._last_reply is None:
            return
        if np.max(np.abs(planned - last)) > PLANNED_STILL_DEG:
            self._planned_moved = True
            self._planned_still = 0
            self._answer_at_still = None
            return
        answer = np.asarray(self._last_reply.planned.joints.joints, dtype=float)
        if self._answer_at_still is None or len(answer) != len(self._answer_at_still):
            self._answer_at_still = answer
        self._planned_still += 1
        if not (self._planned_moved
                and self._planned_still >= self._settings.max_missed_cycles):
            return
        moved = np.abs(answer - self._answer_at_still)
        joint = int(np.argmax(moved))
        if moved[joint] > ANSWERS_MOVED_DEG:
            self._Stop(SupervisorReason.kAnswersNotTakenUp, (
                f"the robot's planned joints (EgmRobot.planned) stood still for "
                f"{self._planned_still} of its messages up to t = "
                f"{cycle * self._period:.3f} s while the PC's answers moved joint "
                f"{joint + 1} on by {moved[joint]:.3f} deg: the controller is holding a "
                "correction sent that long ago, and the PC's answers are not reaching "
                "it (the network, the PC's route or firewall to the controller); the "
                "run ended with the command where the arm stands, so that answers that "
                "reach it again take it nowhere"))

    def _CheckPlanned(self, message, cycle: int) -> None:
        """Compares the robot's own planned joints (EgmRobot.planned, what it is
        executing) with the answers the PC sent over the last PLANNED_WINDOW s: a joint
        farther than PLANNED_TOLERANCE_DEG outside all of them, for PLANNED_WINDOW in a
        row, is said once (an independent robot side: planned 5 deg off the PC's
        command for a whole run, unnoticed). The run goes on: the supervisor judges
        the feedback, which is what moves."""
        planned = message.planned.joints.joints
        if self._sent is None or len(planned) != NUM_JOINTS:
            return
        planned = np.asarray(planned, dtype=float)
        self._CheckTakenUp(planned, cycle)
        off = np.maximum(self._sent.min(axis=0) - planned, planned - self._sent.max(axis=0))
        joint = int(np.argmax(off))
        worst = float(off[joint])
        if worst > self._planned_off_max[0]:
            self._planned_off_max = (worst, joint)
        if not worst > PLANNED_TOLERANCE_DEG:
            self._planned_off_run = 0
            return
        self.counts["planned_off_cycles"] += 1
        self._planned_off_run += 1
        if (self._say is not None and not self._planned_off_said
                and self._planned_off_run * self._period >= PLANNED_WINDOW):
            self._planned_off_said = True
            self._say(
                f"warning: at t = {cycle * self._period:.3f} s the robot's planned joints "
                f"(EgmRobot.planned) have been {worst:.2f} deg on joint {joint + 1} from "
                f"every reference the PC sent in the last {PLANNED_WINDOW:g} s, for "
                f"{PLANNED_WINDOW:g} s: the controller is not executing them as sent "
                "(\\MaxSpeedDeviation holding it back, another EGM mode, frame or "
                "tool?); the run goes on, judged by the feedback")

    def DescribeConvergence(self) -> str:
        """The clause "; mciConvergenceMet had held since t = ... s ..." when the robot's
        messages said so up to the newest, else "": EGMRunJoint ends once its
        convergence condition (its egm_minmax bounds for \\CondTime) holds,
        the first cause of a session that ends by itself (EGM.md), and without the
        clause the stop said only "EGM motion is not running"."""
        if self._convergence_since is None:
            return ""
        return (f"; mciConvergenceMet had held since t = {self._convergence_since:.3f} s "
                "(robot time): EGMRunJoint ends once its convergence condition has held "
                "for \\CondTime; make it unreachable while the PC steers: egm_minmax "
                "bounds of zero width and a long \\CondTime (docs/real_cell.md, 1.4)")

    def DescribeUnansweredBeforeSilence(self) -> str:
        """The clause "; just before it fell silent the PC had answered none of the
        robot's messages for ... s ..." when the robot's last message came after at least
        UNANSWERED_BEFORE_SILENCE of cycles the PC did not answer, else "". A controller
        ends its EGM session after \\CommTimeout without an answer and then sends
        nothing: a PC starved of its CPU for 0.5 s said only "the robot has been silent",
        and the operator looks for a fault in the controller or the network."""
        missed, unanswered = self._missed_before_message, self._unanswered_before_message
        if unanswered < UNANSWERED_BEFORE_SILENCE:
            return ""
        return (f"; just before it fell silent the PC had answered none of the robot's "
                f"messages for {unanswered:.3f} s ({missed} of them read late: the PC fell "
                "behind), and "
                "a controller ends its EGM session after its \\CommTimeout without an "
                "answer: the silence is likely the PC's own doing (a CPU starved by other "
                "work; real-time priority, an idle core)")

    def _FeedbackJoints(self) -> str:
        """The transport's DescribeFeedbackJoints ("" for one without it)."""
        describe = getattr(self._transport, "DescribeFeedbackJoints", None)
        return describe() if describe is not None else ""

    def Stats(self) -> dict:
        """What the loop counted, for the metrics (SI units)."""
        stats = dict(self.counts)
        stats["planned_off_max_deg"] = self._planned_off_max[0]
        if self.response_times:
            response = np.asarray(self.response_times)
            for name, q in (("p50", 50), ("p99", 99), ("p999", 99.9)):
                stats[f"response_{name}_s"] = float(np.percentile(response, q))
            stats["response_max_s"] = float(response.max())
            # Answers sent a robot cycle or more after their message arrived: the
            # controller's next cycle had begun on the correction before (an
            # independent robot side counted 8-19 % of them under load, and nothing
            # here did).
            cycle = self.RobotCycle() or self._period
            stats["answers_after_cycle"] = int(np.count_nonzero(response >= cycle))
        if len(self.arrival_times) > 1:
            interval = np.diff(self.arrival_times)
            for name, q in (("p50", 50), ("p99", 99), ("p999", 99.9)):
                stats[f"cycle_{name}_s"] = float(np.percentile(interval, q))
            stats["cycle_max_s"] = float(interval.max())
        stats["transport"] = self._transport.counters()
        context = self._supervisor.GetMyContextFromRoot(self._simulator.get_context())
        stats.update(self._supervisor.Counts(context))
        # Each cause's holds (those it had), so that a run's holds are read by cause.
        stats["hold_causes"] = {cause: n for cause, n in
                                self._supervisor.HoldCauseCounts(context).items() if n}
        stats["supervisor"] = self._Describe(context)
        measured = self.RobotPeriod()
        stats["robot_period_tm_s"], stats["robot_period_arrival_s"] = (
            measured if measured is not None else (None, None))
        # The robot's own cycle over the run (None: too short to know it), and the line
        # that says it when it is not egm_period ("" when it is).
        stats["robot_cycle_s"] = self.RobotCycle()
        stats["robot_cycle_note"] = self.DescribeRobotCycle()
        return {key: (value if not isinstance(value, float) or math.isfinite(value)
                      else None) for key, value in stats.items()}


# The EgmRobot state fields a run watches (readiness._STATES' fields).
_STATE_FIELDS = ("motorState", "rapidExecState", "mciState")
_MOTORS_ON = egm_pb2.EgmMotorState.MOTORS_ON
_MCI_RUNNING = egm_pb2.EgmMCIState.MCI_RUNNING
_RAPID_RUNNING = egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING


def _StatesRunning(message) -> bool:
    """Whether ``message`` reports each state it carries as running (ParseEgmRobot's
    flags, without parsing the joints: it runs on every message)."""
    return ((not message.HasField("motorState")
             or message.motorState.state == _MOTORS_ON)
            and (not message.HasField("mciState")
                 or message.mciState.state == _MCI_RUNNING)
            and (not message.HasField("rapidExecState")
                 or message.rapidExecState.state == _RAPID_RUNNING)
            and not CollisionTriggered(message))


class GarbageCollectorPaused:
    """A ``with`` block in which Python's cyclic garbage collector does not run: its
    pauses (milliseconds with a Drake diagram in memory) are late cycles otherwise.
    Reference counting still frees everything that is not in a cycle."""

    def __enter__(self):
        self._was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        return self

    def __exit__(self, *exc_info):
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()
