"""``fake-controller``: a separate process that plays the ABB controller over EGM (UDP).

Every EGM cycle (``period``, 4 ms) the controller

1. drains every EgmSensor datagram waiting on its socket (non-blocking) and keeps the
   newest valid one by ``header.seqno``; each rejected datagram is counted by reason
   (oversized, undecodable, wrong message type, invalid content, out of order);
2. samples the joint references: the newest correction, kept (speed reference too)
   until a newer one arrives, as a controller keeps the last speed until its comm
   timeout; before the first one, its own position at zero speed (the robot holds).
   Corrections are accepted from any sender (the PC answers from its EGM port). A
   correction with planned joints and no speed reference is accepted as position only
   (zero speed feed-forward), as ABB's controller does and abb-robot-client sends;
3. clamps them with :class:`~drake_pathfollow.station.egm_lag.JointLimitEnforcer` and
   delays and lags them with :class:`~drake_pathfollow.station.egm_lag.EgmLagModel`,
   exactly as the simulated station does (the same code, called the same way). The arm
   is kinematic: the measured joints are the lagged command;
4. sends one EgmRobot (feedback joints and the TCP pose from FK of the robot and tool
   model) through a simulated network that can lose, duplicate, reorder, delay and
   silence datagrams.

Faults a PC must survive can be injected, each from a time counted from
``silence_from``'s origin (the session's start, or the first accepted correction): a
silence, a feedback offset on one joint (a resolver glitch), an absurd or NaN feedback
value, a second sender (another port of the controller's host) sending copies of the
EgmRobot, and one datagram whose seqno jumps. Feedback faults change only what is
reported; the arm itself, and the log, stay true.

When no correction has been accepted for ``comm_timeout`` (counted from the start
before the first one), the controller ends the session as ABB's ``\\CommTimeout`` does:
it stops sending and :meth:`FakeController.step` returns False.

Cycles run on absolute deadlines t_k = t_0 + k T of ``time.monotonic()``, so the rate
does not drift; a cycle that is late by more than a period skips the missed deadlines
(a controller does not send a burst to catch up) and counts them. Each cycle runs at its
deadline's time, as a controller's cycle counter is its clock: ``header.tm`` is
round(1000 k T) ms, so it advances by T per cycle, by a multiple of T across skipped
deadlines, and the seqno by one per message. A session ended by ``duration`` has
``generated + missed_deadlines`` equal to its number of deadlines.
"""

import argparse
import csv
import heapq
import math
import random
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from google.protobuf.message import DecodeError

from drake_pathfollow.egm.messages import EgmSensor, MakeEgmRobot, ParseEgmSensor, egm_pb2
from drake_pathfollow.models import (
    GetRobotLimits,
    HomePositions,
    MakeRobotPlant,
    ROBOT_JOINT_NAMES,
    ROBOT_MODELS,
    TcpFrame,
)
from drake_pathfollow.station.egm_lag import EgmLagModel, JointLimitEnforcer

NUM_JOINTS = 6
# The per-cycle log's columns: time (s), the measured joints q (rad), the references in
# force this cycle before the joint-limit clamp (q_ref rad, v_ref rad/s), the seqno of
# the cycle's EgmRobot, whether a new correction was applied this cycle (1/0), and the
# TCP position p_WE (m) of the arm (the true one, whatever feedback faults report).
LOG_COLUMNS = (["time"] + [f"q_{i + 1}" for i in range(NUM_JOINTS)]
               + [f"q_ref_{i + 1}" for i in range(NUM_JOINTS)] + ["seqno", "applied"]
               + [f"v_ref_{i + 1}" for i in range(NUM_JOINTS)]
               + ["p_WE_x", "p_WE_y", "p_WE_z"])
# Reasons a received datagram is rejected, in the order the checks run.
REJECT_REASONS = ("oversized", "undecodable", "wrong_type", "invalid", "out_of_order")
# A flood must not keep one cycle draining for ever; the rest waits for the next cycle.
MAX_DATAGRAMS_PER_CYCLE = 1000
# What FakeControllerConfig.silence_at, and every other timed fault, can count from.
SILENCE_ORIGINS = ("start", "first_correction")
# header.seqno is a uint32 on the wire.
SEQNO_MODULUS = 2**32
# The per-cycle log is flushed at least this often (s of the controller's clock), so a
# killed process leaves what it logged.
CSV_FLUSH_INTERVAL = 0.5
# Cycle times are k T in floating point (75 x 0.004 s is a hair under 0.3 s): times are
# compared with this tolerance, so a fault at S starts at the cycle due at S.
TIME_TOLERANCE = 1e-9


def _CheckFraction(name: str, value: float) -> None:
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{name} must be a fraction in [0, 1], got {value}")


def _CheckNonNegative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be >= 0, got {value}")


def _CheckJoint(name: str, value) -> None:
    if not (isinstance(value, int) and 1 <= value <= NUM_JOINTS):
        raise ValueError(f"{name} must be a joint number in [1, {NUM_JOINTS}], got {value}")


@dataclass
class FakeControllerConfig:
    """Everything the fake controller does, in SI units (s, rad)."""

    # Robot model name: "irb120" or "irb1200" (limits and FK from models.py).
    robot: str = "irb120"
    # Where EgmRobot datagrams go: the PC's EGM address.
    target_host: str = "127.0.0.1"
    target_port: int = 6510
    # The controller's own socket; port 0 picks a free one (see FakeController.address).
    bind_host: str = "127.0.0.1"
    bind_port: int = 0
    # Joint positions at the start, rad; None: the robot's HomePositions.
    initial_positions: list[float] | None = None
    # EGM cycle, s.
    period: float = 0.004
    # The controller's lag model (EgmLagModel): pure delay (whole cycles) and time
    # constant, s.
    delay: float = 0.008
    time_constant: float = 0.006
    # No accepted correction for this long ends the session (ABB \CommTimeout), s.
    comm_timeout: float = 1.0
    # Largest EgmSensor datagram accepted, bytes (EgmStation.max_datagram_bytes).
    max_datagram_bytes: int = 4096
    # Simulated network on the way out: fraction of datagrams lost, sent twice, swapped
    # with the next one; each datagram held network_delay plus uniform 0..jitter, s.
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    network_delay: float = 0.0
    jitter: float = 0.0
    # Nothing is sent for silence_duration from silence_at on (s since silence_from); the
    # controller keeps cycling and receiving. None: no silence.
    silence_at: float | None = None
    silence_duration: float = 0.0
    # What silence_at and every other *_at fault time below count from: "start" (the
    # session's first cycle) or "first_correction" (the first EgmSensor accepted: the
    # PC's loop is running, so a test can place a fault in its run whatever the PC took
    # to start).
    silence_from: str = "start"
    # A resolver glitch: from feedback_offset_at on (s), joint feedback_offset_joint
    # (1-based, as ABB numbers axes) is reported feedback_offset (rad) away from where
    # the arm is. None: no offset.
    feedback_offset_at: float | None = None
    feedback_offset_joint: int = 1
    feedback_offset: float = 0.0
    # From absurd_feedback_at on (s), joint absurd_feedback_joint (1-based) is reported
    # as absurd_feedback (rad; any value, NaN too). None: never.
    absurd_feedback_at: float | None = None
    absurd_feedback_joint: int = 1
    absurd_feedback: float = math.radians(1e9)
    # A second sender: from second_sender_at on (s), for second_sender_count datagrams
    # (None: until the end), a copy of each cycle's EgmRobot also goes to the PC from a
    # second socket on bind_host (another port), just before the controller's own. With
    # second_sender_first, that socket also sends a copy of the first EgmRobot before
    # the controller sends it (a PC that locks on the first sender locks on the wrong
    # port). The copies bypass the simulated network: it is another sender, not the
    # controller's link.
    second_sender_at: float | None = None
    second_sender_count: int | None = None
    second_sender_first: bool = False
    # At seqno_jump_at (s) one EgmRobot carries seqno + seqno_jump (mod 2**32) instead
    # of its seqno; the next ones go on from seqno + 1. None: no jump.
    seqno_jump_at: float | None = None
    seqno_jump: int = 2**31
    # Seed of the network faults' random numbers.
    seed: int = 0
    # Report motorState MOTORS_OFF instead of MOTORS_ON.
    motors_off: bool = False
    # Run for this long, s; None: until stopped.
    duration: float | None = None
    # CSV file, one row per cycle: time, q, q_ref, seqno, applied, v_ref, p_WE (see
    # LOG_COLUMNS); None: no log.
    log_csv: str | None = None

    def __post_init__(self):
        if self.robot not in ROBOT_MODELS:
            raise ValueError(f"robot '{self.robot}' is not one of {tuple(ROBOT_MODELS)}")
        for name in ("target_port", "bind_port"):
            port = getattr(self, name)
            if not (isinstance(port, int) and 0 <= port <= 65535):
                raise ValueError(f"{name} must be an integer in [0, 65535], got {port}")
        if self.target_port == 0:
            raise ValueError("target_port must not be 0")
        for name in ("period", "time_constant", "comm_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0 s, got {value}")
        for name in ("delay", "network_delay", "jitter", "silence_duration"):
            _CheckNonNegative(name, getattr(self, name))
        for name in ("silence_at", "feedback_offset_at", "absurd_feedback_at",
                     "second_sender_at", "seqno_jump_at"):
            if getattr(self, name) is not None:
                _CheckNonNegative(name, getattr(self, name))
        _CheckJoint("feedback_offset_joint", self.feedback_offset_joint)
        _CheckJoint("absurd_feedback_joint", self.absurd_feedback_joint)
        if not math.isfinite(self.feedback_offset):
            raise ValueError(f"feedback_offset must be finite, got {self.feedback_offset}")
        count = self.second_sender_count
        if count is not None and not (isinstance(count, int) and count >= 1):
            raise ValueError(f"second_sender_count must be an integer >= 1, got "
                             f"{self.second_sender_count}")
        if not (isinstance(self.seqno_jump, int)
                and 1 <= self.seqno_jump < SEQNO_MODULUS):
            raise ValueError(f"seqno_jump must be an integer in [1, 2**32 - 1], got "
                             f"{self.seqno_jump}")
        if self.silence_from not in SILENCE_ORIGINS:
            raise ValueError(f"silence_from must be one of {SILENCE_ORIGINS}, "
                             f"got '{self.silence_from}'")
        if self.duration is not None and not (math.isfinite(self.duration)
                                              and self.duration > 0):
            raise ValueError(f"duration must be > 0 s, got {self.duration}")
        for name in ("loss", "duplicate", "reorder"):
            _CheckFraction(name, getattr(self, name))
        if self.max_datagram_bytes < 1:
            raise ValueError(
                f"max_datagram_bytes must be >= 1, got {self.max_datagram_bytes}")
        if self.initial_positions is not None:
            q = np.asarray(self.initial_positions, dtype=float).reshape(-1)
            if q.size != NUM_JOINTS:
                raise ValueError(f"initial_positions must have {NUM_JOINTS} joint "
                                 f"positions, got {q.size}")
            bad = np.flatnonzero(~np.isfinite(q))
            if bad.size:
                raise ValueError(f"initial_positions[{bad[0]}] is not finite")


@dataclass
class FakeControllerSummary:
    """Counters of one session."""

    # EgmRobot messages built (one per cycle while the session runs; seqno 0..n-1 but
    # for the one a seqno jump replaces).
    generated: int = 0
    # Datagrams put on the wire (duplicates included).
    sent: int = 0
    dropped_by_loss: int = 0
    duplicated: int = 0
    reordered: int = 0
    # Built during a silence and never sent.
    silenced: int = 0
    # Still held by the simulated network delay when the session ended.
    in_flight_at_end: int = 0
    # Datagrams read from the socket, and those rejected, by reason.
    received: int = 0
    rejected: dict = field(default_factory=lambda: {r: 0 for r in REJECT_REASONS})
    # Corrections that became the reference (the newest valid one of a cycle), and valid
    # ones that a newer one in the same drain replaced.
    applied: int = 0
    superseded: int = 0
    # Applied corrections without a speed reference (position only, zero feed-forward).
    position_only: int = 0
    # Cycles in which the enforcer clamped some joint's reference.
    clamped_cycles: int = 0
    # Deadlines skipped because a cycle ran more than a period late.
    missed_deadlines: int = 0
    last_seqno: int | None = None
    # Why the session ended: "duration", "stopped" or "comm_timeout" (None: running).
    end_reason: str | None = None
    # Injected faults. EgmRobot messages built with the feedback offset, with the absurd
    # feedback value, and with a jumped seqno (each is then subject to the simulated
    # network like any other); copies the second sender put on the wire, and datagrams
    # that came back to it (a PC answering the wrong port).
    offset_feedback: int = 0
    absurd_feedback: int = 0
    seqno_jumps: int = 0
    second_sender_sent: int = 0
    second_sender_received: int = 0

    def FormatLine(self) -> str:
        """The one summary line printed at the end."""
        rejected = " ".join(f"{reason}={count}" for reason, count in self.rejected.items())
        last = "none" if self.last_seqno is None else str(self.last_seqno)
        return (f"fake-controller summary: sent={self.sent} generated={self.generated} "
                f"dropped_by_loss={self.dropped_by_loss} duplicated={self.duplicated} "
                f"reordered={self.reordered} silenced={self.silenced} "
                f"in_flight_at_end={self.in_flight_at_end} received={self.received} "
                f"rejected=[{rejected}] applied={self.applied} "
                f"superseded={self.superseded} clamped_cycles={self.clamped_cycles} "
                f"missed_deadlines={self.missed_deadlines} last_seqno={last} "
                f"end={self.end_reason} "
                # Later additions go after the original tokens, which parsers rely on.
                f"position_only={self.position_only} "
                f"offset_feedback={self.offset_feedback} "
                f"absurd_feedback={self.absurd_feedback} seqno_jumps={self.seqno_jumps} "
                f"second_sender_sent={self.second_sender_sent} "
                f"second_sender_received={self.second_sender_received}")


class FakeController:
    """The ABB controller side of an EGM joint session, one :meth:`step` per cycle.

    Use :meth:`run` for real time, or call :meth:`step` with increasing ``now`` values
    (s, on any clock whose origin is the first call) to drive it cycle by cycle.
    """

    def __init__(self, config: FakeControllerConfig):
        self.config = config
        self.plant = MakeRobotPlant(config.robot)
        # The robot is the model instance that owns the joints (the tool has none).
        robot_instance = self.plant.GetJointByName(ROBOT_JOINT_NAMES[0]).model_instance()
        self.limits = GetRobotLimits(self.plant, robot_instance)
        self._plant_context = self.plant.CreateDefaultContext()
        self._frame_E = TcpFrame(self.plant)
        q0 = (HomePositions(config.robot) if config.initial_positions is None
              else np.asarray(config.initial_positions, dtype=float).reshape(-1))
        for i, value in enumerate(q0):
            lower, upper = self.limits.position_lower[i], self.limits.position_upper[i]
            if not lower <= value <= upper:
                raise ValueError(
                    f"initial_positions[{i}] = {value} rad is outside the joint limits "
                    f"[{lower}, {upper}] of {config.robot}")
        self.initial_positions = q0.copy()
        self.enforcer = JointLimitEnforcer(self.limits.position_lower,
                                           self.limits.position_upper,
                                           self.limits.velocity)
        self.lag = EgmLagModel(NUM_JOINTS, config.period, config.delay,
                               config.time_constant)
        self.lag.reset(q0)
        # Joints measured at the last cycle (kinematic arm: the lagged command).
        self.position = q0.copy()
        self.velocity = np.zeros(NUM_JOINTS)
        # The last clamped position reference, for the enforcer's step limit.
        self._previous_reference = q0.copy()
        # The newest accepted correction (q_ref, v_ref), its seqno and arrival time.
        self.reference = None
        self._last_sensor_seqno = None
        self._last_correction_time = None
        self._first_correction_time = None
        self._start_time = None
        self._next_seqno = 0
        self._seqno_jumped = False
        self._second_stream_sent = 0
        self.active = True
        self.summary = FakeControllerSummary()
        self._random = random.Random(config.seed)
        # Simulated network: (release time, order, datagram) and a datagram held back to
        # be sent after the next one (reorder).
        self._in_flight = []
        self._order = 0
        self._held_for_reorder = None
        self.udp_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp_socket.bind((config.bind_host, config.bind_port))
        self.udp_socket.setblocking(False)
        self._address = self.udp_socket.getsockname()
        # The second sender's socket: same host, a port of its own.
        self.second_socket = None
        self._second_address = None
        if config.second_sender_at is not None or config.second_sender_first:
            self.second_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.second_socket.bind((config.bind_host, 0))
            self.second_socket.setblocking(False)
            self._second_address = self.second_socket.getsockname()
        # Resolved once: a name lookup per datagram would cost more than the cycle.
        self._target = (socket.gethostbyname(config.target_host), config.target_port)
        self._csv_file = None
        self._csv = None
        self._csv_flushed_at = None
        if config.log_csv is not None:
            self._csv_file = open(config.log_csv, "w", newline="")
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(LOG_COLUMNS)

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the controller sends from and receives on."""
        return self._address

    @property
    def second_address(self) -> tuple[str, int] | None:
        """(host, port) the second sender sends from (None: no second sender)."""
        return self._second_address

    def close(self) -> None:
        self.udp_socket.close()
        if self.second_socket is not None:
            self.second_socket.close()
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- one cycle ----------------------------------------------------------------

    def step(self, now: float) -> bool:
        """One EGM cycle at ``now`` (s): drain, apply, send. Returns False once the
        session has ended (comm timeout); then it neither moves nor sends."""
        if not self.active:
            return False
        if self._start_time is None:
            self._start_time = now
        elapsed = now - self._start_time
        applied = self._Drain(now)
        self._DrainSecondSocket()
        last_heard = (self._start_time if self._last_correction_time is None
                      else self._last_correction_time)
        if now - last_heard >= self.config.comm_timeout:
            self.active = False
            self.summary.end_reason = "comm_timeout"
            return False
        if self.reference is None:
            # Nothing commanded yet: hold where the arm is.
            q_ref, v_ref = self.position.copy(), np.zeros(NUM_JOINTS)
        else:
            q_ref, v_ref = self.reference
        clamped = self.enforcer.clamp(q_ref, v_ref, q_previous=self._previous_reference,
                                      period=self.config.period)
        if clamped.any_clamped:
            self.summary.clamped_cycles += 1
        utilization = self._Utilization(q_ref, v_ref)
        self._previous_reference = clamped.position
        self.position, self.velocity = self.lag.step(clamped.position, clamped.velocity)
        first_message = self.summary.generated == 0
        message, p_WE = self._BuildEgmRobot(elapsed, utilization, now)
        if self._csv is not None:
            self._csv.writerow([f"{elapsed:.6f}", *self.position, *q_ref,
                                message.header.seqno, int(applied), *v_ref, *p_WE])
            if (self._csv_flushed_at is None
                    or now - self._csv_flushed_at >= CSV_FLUSH_INTERVAL - TIME_TOLERANCE):
                self._csv_file.flush()
                self._csv_flushed_at = now
        datagram = message.SerializeToString()
        # The impostor's copy goes first: a PC that trusts seqnos alone then takes it and
        # drops the controller's own as a duplicate; only the source port tells them apart.
        if self.config.second_sender_first and first_message:
            self._SendFromSecond(datagram)
        if self._SecondSenderDue(now):
            self._second_stream_sent += 1
            self._SendFromSecond(datagram)
        self._Emit(datagram, now)
        self.Flush(now)
        return True

    # --- injected faults ----------------------------------------------------------

    def _FaultActive(self, at: float | None, now: float) -> bool:
        """Whether a fault that starts ``at`` (s from silence_from's origin) is on."""
        origin = (self._start_time if self.config.silence_from == "start"
                  else self._first_correction_time)
        return (at is not None and origin is not None
                and now - origin >= at - TIME_TOLERANCE)

    def _ReportedPositions(self, now: float) -> np.ndarray:
        # Feedback faults are in the measurement, not the arm: the lag model and the log
        # keep the true joints.
        config = self.config
        reported = self.position.copy()
        if self._FaultActive(config.feedback_offset_at, now):
            reported[config.feedback_offset_joint - 1] += config.feedback_offset
            self.summary.offset_feedback += 1
        if self._FaultActive(config.absurd_feedback_at, now):
            reported[config.absurd_feedback_joint - 1] = config.absurd_feedback
            self.summary.absurd_feedback += 1
        return reported

    def _NextSeqno(self, now: float) -> int:
        seqno = self._next_seqno % SEQNO_MODULUS
        self._next_seqno += 1
        if not self._seqno_jumped and self._FaultActive(self.config.seqno_jump_at, now):
            # One datagram only; the sequence goes on from where it was.
            self._seqno_jumped = True
            self.summary.seqno_jumps += 1
            seqno = (seqno + self.config.seqno_jump) % SEQNO_MODULUS
        return seqno

    def _SecondSenderDue(self, now: float) -> bool:
        config = self.config
        if not self._FaultActive(config.second_sender_at, now):
            return False
        return (config.second_sender_count is None
                or self._second_stream_sent < config.second_sender_count)

    def _SendFromSecond(self, datagram: bytes) -> None:
        try:
            self.second_socket.sendto(datagram, self._target)
            self.summary.second_sender_sent += 1
        except OSError:
            pass  # as in Flush: nobody listening, or a full buffer

    def _Utilization(self, q_ref, v_ref) -> float:
        # What the PC asks for, before clamping, as a share of the joint speed limit: the
        # speed reference, or the speed the position step implies. Above 100 % the
        # references ask more than the robot can do (ABB's utilizationRate).
        step_speed = np.abs(q_ref - self._previous_reference) / self.config.period
        asked = np.maximum(np.abs(v_ref), step_speed)
        return float(100.0 * np.max(asked / self.limits.velocity))

    def _Drain(self, now: float) -> bool:
        """Reads every waiting datagram; True when a new correction was applied."""
        newest = None
        for _ in range(MAX_DATAGRAMS_PER_CYCLE):
            try:
                data, _sender = self.udp_socket.recvfrom(self.config.max_datagram_bytes + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # ICMP port unreachable from an earlier send surfaces here on Linux; the
                # PC not listening yet is not an error of this cycle.
                continue
            self.summary.received += 1
            command = self._Decode(data)
            if command is None:
                continue
            if newest is not None:
                self.summary.superseded += 1
            newest = command
            self._last_sensor_seqno = command.seqno
        if newest is None:
            return False
        # A position-only correction parses with zero velocity: no feed-forward.
        self.reference = (newest.position, newest.velocity)
        self._last_correction_time = now
        if self._first_correction_time is None:
            self._first_correction_time = now
        self.summary.applied += 1
        if not newest.has_speed_reference:
            self.summary.position_only += 1
        return True

    def _DrainSecondSocket(self) -> None:
        # Whatever reaches the second sender's port is a PC answering the wrong sender:
        # counted, never applied.
        if self.second_socket is None:
            return
        for _ in range(MAX_DATAGRAMS_PER_CYCLE):
            try:
                self.second_socket.recvfrom(self.config.max_datagram_bytes + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            self.summary.second_sender_received += 1

    def _Decode(self, data: bytes):
        reject = self.summary.rejected
        if len(data) > self.config.max_datagram_bytes:
            reject["oversized"] += 1
            return None
        message = EgmSensor()
        try:
            message.ParseFromString(data)
        except DecodeError:
            reject["undecodable"] += 1
            return None
        if message.header.mtype != egm_pb2.EgmHeader.MSGTYPE_CORRECTION:
            reject["wrong_type"] += 1
            return None
        try:
            command = ParseEgmSensor(message, NUM_JOINTS)
        except ValueError:
            reject["invalid"] += 1
            return None
        if self._last_sensor_seqno is not None and command.seqno <= self._last_sensor_seqno:
            reject["out_of_order"] += 1
            return None
        return command

    def _BuildEgmRobot(self, elapsed: float, utilization: float, now: float):
        """The cycle's EgmRobot and the arm's TCP position p_WE (m)."""
        # The pose is the true arm's: feedback faults are on one joint's value, and FK
        # of a NaN or 1e9 deg joint would be no pose at all.
        self.plant.SetPositions(self._plant_context, self.position)
        X_WE = self._frame_E.CalcPoseInWorld(self._plant_context)
        quaternion = X_WE.rotation().ToQuaternion()
        seqno = self._NextSeqno(now)
        message = MakeEgmRobot(
            seqno=seqno, tm_ms=int(round(1000.0 * elapsed)),
            position=self._ReportedPositions(now), p_WE=X_WE.translation(),
            quaternion_WE=[quaternion.w(), quaternion.x(), quaternion.y(), quaternion.z()],
            motors_on=not self.config.motors_off, mci_running=True, rapid_running=True,
            utilization=utilization)
        self.summary.last_seqno = seqno
        self.summary.generated += 1
        return message, X_WE.translation()

    # --- the simulated network ----------------------------------------------------

    def _InSilence(self, now: float) -> bool:
        start = self.config.silence_at
        return (self._FaultActive(start, now)
                and not self._FaultActive(start + self.config.silence_duration, now))

    def _Emit(self, datagram: bytes, now: float) -> None:
        config, summary = self.config, self.summary
        if self._InSilence(now):
            summary.silenced += 1
            return
        if self._random.random() < config.loss:
            summary.dropped_by_loss += 1
            return
        copies = [datagram]
        if self._random.random() < config.duplicate:
            copies.append(datagram)
            summary.duplicated += 1
        if self._held_for_reorder is not None:
            copies += self._held_for_reorder
            self._held_for_reorder = None
        elif self._random.random() < config.reorder:
            self._held_for_reorder = copies
            summary.reordered += 1
            return
        for copy in copies:
            release = now + config.network_delay + self._random.uniform(0.0, config.jitter)
            heapq.heappush(self._in_flight, (release, self._order, copy))
            self._order += 1

    def Flush(self, now: float) -> None:
        """Sends every datagram whose network delay has passed at ``now``."""
        while self._in_flight and self._in_flight[0][0] <= now:
            _, _, datagram = heapq.heappop(self._in_flight)
            try:
                self.udp_socket.sendto(datagram, self._target)
                self.summary.sent += 1
            except OSError:
                # Nobody listening (ICMP unreachable) or a full buffer: lost on the way.
                pass

    def NextRelease(self) -> float | None:
        """When the next delayed datagram is due (None: none is held)."""
        return self._in_flight[0][0] if self._in_flight else None

    def Finish(self, reason: str) -> FakeControllerSummary:
        """Ends the session (the reason is kept unless a comm timeout ended it first)."""
        self.active = False
        if self.summary.end_reason is None:
            self.summary.end_reason = reason
        self.summary.in_flight_at_end = (len(self._in_flight)
                                         + len(self._held_for_reorder or []))
        if self._csv_file is not None:
            self._csv_file.flush()
        return self.summary

    # --- real time ----------------------------------------------------------------

    def run(self, stop_event: threading.Event | None = None) -> FakeControllerSummary:
        """Cycles on absolute deadlines until ``stop_event`` is set, ``duration`` has
        passed or the comm timeout ends the session; returns the summary."""
        period = self.config.period
        start = time.monotonic()
        cycle = 0
        reason = "stopped"

        def AfterDuration(cycle: int) -> bool:
            return self.config.duration is not None and (
                cycle * period >= self.config.duration - TIME_TOLERANCE)

        while True:
            deadline = start + cycle * period
            if AfterDuration(cycle):
                reason = "duration"
                break
            # Sleep (is_set never takes a lock, so a signal handler may set the event)
            # until the deadline, sending delayed datagrams when they fall due.
            while True:
                if stop_event is not None and stop_event.is_set():
                    break
                now = time.monotonic()
                self.Flush(now)
                if now >= deadline:
                    break
                release = self.NextRelease()
                wake = deadline if release is None else min(deadline, release)
                time.sleep(max(0.0, wake - now))
            if stop_event is not None and stop_event.is_set():
                break
            # The cycle runs at its deadline's time however late it woke: the cycle
            # counter is the controller's clock (header.tm = k T exactly).
            if not self.step(deadline):
                break
            cycle += 1
            late = int((time.monotonic() - start) / period) + 1 - cycle
            # Only deadlines inside the duration were missed; the ones after it were
            # never due, so generated + missed_deadlines counts the duration's deadlines.
            while late > 0 and not AfterDuration(cycle):
                self.summary.missed_deadlines += 1
                cycle += 1
                late -= 1
        return self.Finish(reason)


# --- command line --------------------------------------------------------------------


def _HostPort(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"'{text}' is not HOST:PORT")
    return host, int(port)


def AddFakeControllerArguments(parser: argparse.ArgumentParser) -> None:
    """Adds the fake controller's options to ``parser`` (times in ms, angles in deg)."""
    parser.add_argument("--target", type=_HostPort, default=("127.0.0.1", 6510),
                        metavar="HOST:PORT",
                        help="the PC's EGM address (default 127.0.0.1:6510)")
    parser.add_argument("--bind", type=_HostPort, default=("127.0.0.1", 0),
                        metavar="HOST:PORT",
                        help="the controller's own address (default 127.0.0.1:0)")
    parser.add_argument("--robot", choices=tuple(ROBOT_MODELS), default="irb120")
    parser.add_argument("--initial-joints", type=float, nargs=NUM_JOINTS,
                        metavar="DEG", help="start joints, degrees (default: home)")
    parser.add_argument("--period-ms", type=float, default=4.0, help="EGM cycle, ms")
    parser.add_argument("--delay-ms", type=float, default=8.0,
                        help="the controller's lag model: pure delay, ms (whole cycles)")
    parser.add_argument("--time-constant-ms", type=float, default=6.0,
                        help="the controller's lag model: time constant, ms")
    parser.add_argument("--comm-timeout-ms", type=float, default=1000.0,
                        help="end the session after this long without a correction, ms")
    parser.add_argument("--loss", type=float, default=0.0,
                        help="fraction of outgoing datagrams lost")
    parser.add_argument("--duplicate", type=float, default=0.0,
                        help="fraction of outgoing datagrams sent twice")
    parser.add_argument("--reorder", type=float, default=0.0,
                        help="fraction of outgoing datagrams swapped with the next one")
    parser.add_argument("--network-delay-ms", type=float, default=0.0,
                        help="hold each outgoing datagram this long, ms")
    parser.add_argument("--jitter-ms", type=float, default=0.0,
                        help="extra uniform 0..J ms of network delay (can reorder)")
    parser.add_argument("--silence-at", type=float, default=None, metavar="S",
                        help="stop sending S seconds in (still receiving)")
    parser.add_argument("--silence-ms", type=float, default=0.0,
                        help="length of that silence, ms")
    parser.add_argument("--faults-from", "--silence-from", dest="silence_from",
                        choices=("start", "first-correction"), default="start",
                        help="what --silence-at and every other --*-at fault time counts "
                             "from: the session's start (default) or the first correction "
                             "accepted from the PC (--silence-from: the older name)")
    parser.add_argument("--feedback-offset-at", type=float, default=None, metavar="S",
                        help="from S seconds on, report one joint offset (a resolver "
                             "glitch; the arm itself is not moved)")
    parser.add_argument("--feedback-offset-joint", type=int, default=1, metavar="J",
                        help="the joint offset, 1-6 (default 1)")
    parser.add_argument("--feedback-offset-deg", type=float, default=0.0, metavar="D",
                        help="the offset, degrees")
    parser.add_argument("--absurd-feedback-at", type=float, default=None, metavar="S",
                        help="from S seconds on, report one joint as an absurd value")
    parser.add_argument("--absurd-feedback-joint", type=int, default=1, metavar="J",
                        help="the joint reported absurd, 1-6 (default 1)")
    parser.add_argument("--absurd-feedback-deg", type=float, default=1e9, metavar="V",
                        help="the value reported, degrees (default 1e9; nan accepted)")
    parser.add_argument("--second-sender-at", type=float, default=None, metavar="S",
                        help="from S seconds on, also send a copy of each EgmRobot from a "
                             "second port of the same host")
    parser.add_argument("--second-sender-count", type=int, default=None, metavar="N",
                        help="stop the second sender after N datagrams (default: never)")
    parser.add_argument("--second-sender-first", action="store_true",
                        help="the second port sends a copy of the first EgmRobot before "
                             "the controller sends it")
    parser.add_argument("--seqno-jump-at", type=float, default=None, metavar="S",
                        help="at S seconds, one EgmRobot's seqno jumps by --seqno-jump")
    parser.add_argument("--seqno-jump", type=int, default=2**31, metavar="N",
                        help="that jump (mod 2**32; default 2**31)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the network faults")
    parser.add_argument("--motors-off", action="store_true",
                        help="report motorState MOTORS_OFF")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="run this many seconds (default: until SIGINT/SIGTERM)")
    parser.add_argument("--log-csv", default=None, metavar="FILE",
                        help="write time, q, q_ref, seqno, applied, v_ref, p_WE (s, rad, "
                             "rad/s, m) per cycle to FILE")


def ConfigFromArguments(args) -> FakeControllerConfig:
    """The configuration the parsed options describe, in SI units."""
    return FakeControllerConfig(
        robot=args.robot, target_host=args.target[0], target_port=args.target[1],
        bind_host=args.bind[0], bind_port=args.bind[1],
        initial_positions=(None if args.initial_joints is None
                           else np.deg2rad(args.initial_joints).tolist()),
        period=args.period_ms / 1000.0, delay=args.delay_ms / 1000.0,
        time_constant=args.time_constant_ms / 1000.0,
        comm_timeout=args.comm_timeout_ms / 1000.0, loss=args.loss,
        duplicate=args.duplicate, reorder=args.reorder,
        network_delay=args.network_delay_ms / 1000.0, jitter=args.jitter_ms / 1000.0,
        silence_at=args.silence_at, silence_duration=args.silence_ms / 1000.0,
        silence_from=args.silence_from.replace("-", "_"),
        feedback_offset_at=args.feedback_offset_at,
        feedback_offset_joint=args.feedback_offset_joint,
        feedback_offset=math.radians(args.feedback_offset_deg),
        absurd_feedback_at=args.absurd_feedback_at,
        absurd_feedback_joint=args.absurd_feedback_joint,
        absurd_feedback=math.radians(args.absurd_feedback_deg),
        second_sender_at=args.second_sender_at,
        second_sender_count=args.second_sender_count,
        second_sender_first=args.second_sender_first,
        seqno_jump_at=args.seqno_jump_at, seqno_jump=args.seqno_jump,
        seed=args.seed, motors_off=args.motors_off, duration=args.duration,
        log_csv=args.log_csv)


def RunFromArguments(args, restore_signal_handlers: bool = True) -> int:
    """Runs a session from parsed options until SIGINT/SIGTERM, ``--duration`` or the
    comm timeout; prints the summary line. 2 for a bad configuration, else 0.

    A program that ends after this passes ``restore_signal_handlers=False``: SIGINT and
    SIGTERM are then ignored once the session is over, so one that arrives as the session
    ends by itself cannot kill the process while it exits (the interpreter resets a Python
    handler, not an ignored signal, to the default as it shuts down)."""
    try:
        config = ConfigFromArguments(args)
        controller = FakeController(config)
    except (ValueError, OSError) as e:
        print(f"fake-controller: error: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {}

    def Stop(signum, frame):
        stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        previous[signum] = signal.signal(signum, Stop)
    try:
        host, port = controller.address
        print(f"fake-controller: {config.robot} sending EGM from {host}:{port} to "
              f"{config.target_host}:{config.target_port} every "
              f"{1000 * config.period:g} ms", flush=True)
        if controller.second_address is not None:
            print(f"fake-controller: second sender on "
                  f"{controller.second_address[0]}:{controller.second_address[1]}",
                  flush=True)
        summary = controller.run(stop)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler if restore_signal_handlers else signal.SIG_IGN)
        controller.close()
    if summary.end_reason == "comm_timeout":
        print(f"fake-controller: no correction for {1000 * config.comm_timeout:g} ms "
              f"(comm timeout): session ended", flush=True)
    print(summary.FormatLine(), flush=True)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="fake-controller",
        description="Plays the ABB controller over EGM: sends EgmRobot, applies "
                    "EgmSensor corrections with the simulated station's lag model.")
    AddFakeControllerArguments(parser)
    # argv None: this process is the program (argparse reads sys.argv).
    return RunFromArguments(parser.parse_args(argv), restore_signal_handlers=argv is not None)


if __name__ == "__main__":
    sys.exit(main())
