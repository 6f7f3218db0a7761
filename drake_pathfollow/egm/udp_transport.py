"""The PC end of the EGM UDP session: ``EgmUdpTransport``.

One UDP socket bound to ``listen_host:listen_port`` (never every interface; a
scenario's ``EgmStation`` opens it with the station layer's ``OpenEgmTransport``, in
``station/egm_settings.py``).
:meth:`EgmUdpTransport.Receive` waits for the robot's next datagram, drains what is
queued (bounded in time, so a flood cannot stall a cycle) and returns the newest valid
EgmRobot only (EGM.md: acting on buffered datagrams made other clients' robots lag and
overshoot); :meth:`EgmUdpTransport.Send` answers it. Everything dropped is counted
by reason. It is not a Drake system: the loop that drives the diagram
(:mod:`drake_pathfollow.egm.driven_loop`) owns it, since the robot's messages are the
diagram's clock.

Trust, in order: the sender's host must be ``controller_host``, and its port
``controller_port`` when given; the datagram no larger than ``max_datagram_bytes``; an
EgmRobot of type MSGTYPE_DATA (or with none set, MSGTYPE_UNDEFINED: ``mtype`` is
optional in egm.proto, and a sender that leaves it unset sends data, so it is taken as
data; a command or correction is refused) with six feedback joints; its
``header.seqno`` newer than
the last accepted by at most ``max_seqno_gap``. Without ``controller_port`` the session
starts with the first port of the controller's host that sends ``SESSION_START_RUN``
well-formed EgmRobot in sequence (a stray datagram from another port cannot take it)
and stays pinned to it. A seqno far off either way (a forged datagram, a
robot that restarted its counter) is accepted only when the next datagram continues
it, once the sequence accepted so far has been quiet and the new one has gone on for
``RESYNC_QUIET`` s each: a single far-ahead datagram cannot end a session, nor can a
burst of stale ones, replayed while it goes on or after a silence.
"""

import dataclasses
import select
import socket
import struct
import sys
import time

import numpy as np
from google.protobuf.message import DecodeError

from drake_pathfollow.control.joint_vectors import NUM_JOINTS
from drake_pathfollow.egm.addresses import ResolveHost, ResolveListenAddress
from drake_pathfollow.egm.messages import EgmRobot, EgmSensor, egm_pb2

__all__ = ["EgmUdpTransport", "Received", "COUNTER_NAMES", "NUM_COUNTERS",
           "SeqnoDifference", "IsWellFormedEgmRobot", "MAX_DATAGRAMS_PER_DRAIN",
           "MESSAGE_TYPE_COUNTERS"]

# Counters, totals since the transport was built. Every datagram read is counted once as
# received, then once as accepted or under one dropped_* reason.
COUNTER_NAMES = (
    "received",
    # Valid and newer than every message before it (superseded ones included).
    "accepted",
    # From a host other than the controller.
    "dropped_sender",
    # From the controller's host but not the session's port.
    "dropped_other_port",
    # Larger than max_datagram_bytes.
    "dropped_oversized",
    # An EgmRobot of another message type than data (or unset), one counter a type
    # (MESSAGE_TYPE_COUNTERS): a correction or command sent the wrong way, a sender
    # that is not a controller.
    "dropped_type_command",
    "dropped_type_correction",
    "dropped_type_path_correction",
    # Not an EgmRobot protobuf, or not six feedback joints (how many instead:
    # EgmUdpTransport.feedback_joints).
    "dropped_undecodable",
    # header.seqno equal to the newest accepted one.
    "dropped_duplicate",
    # header.seqno older than the newest accepted one.
    "dropped_out_of_order",
    # header.seqno more than max_seqno_gap away, not (yet) continued.
    "dropped_seqno_jump",
    # Times the session took up a new sequence (a far seqno that the next continued).
    "resynchronised",
    # Well-formed, before the session: the sender's run in sequence was still too short.
    "session_pending",
    # Accepted but replaced by a newer one read in the same drain (the PC was late).
    "superseded",
    # EgmSensor datagrams sent, and sends the OS refused (counted, not raised).
    "sent",
    "send_failed",
    # Drains cut short by the time budget (a flood); the rest waits for the next.
    "drain_budget_exhausted",
)
NUM_COUNTERS = len(COUNTER_NAMES)
_INDEX = {name: i for i, name in enumerate(COUNTER_NAMES)}

_UINT32 = 2 ** 32
# The most a datagram's wait in the socket is taken to be, s: a wall clock stepped
# (NTP) between the kernel's stamp and the read must not make an answer seconds late.
_MAX_QUEUED = 1.0
# How far (deg) the joints of another port's EgmRobot, within two seqnos of the
# session's, may be from the session's newest and be a copy of its stream: two cycles
# of an arm at the IRB 120's fastest joint (420 deg/s), 3.4 deg.
COPY_JOINT_TOLERANCE_DEG = 3.4
# Well-formed EgmRobot in sequence from one port that start a session (12 ms at 4 ms).
SESSION_START_RUN = 3
# A new sequence (a far seqno, continued) is taken up only this long (s, three robot
# cycles) after the last datagram accepted of the sequence before it, and once it has
# gone on for as long itself: a controller that restarts its EGM session ends the old
# one first and then sends at its pace, while stale datagrams replayed in a burst (a
# switch flushing a queue, a second path) come together, while the session goes on or
# after a silence. Two or three of them 2 s old, taken as a restarted session, sent the
# arm to their 2-s-old reading, 14 deg in one cycle (an independent robot side).
RESYNC_QUIET = 0.012
# What one drain may take: a flood from anywhere must leave the cycle its time. At
# most this many datagrams (the robot sends one per cycle, so this is a backlog of a
# second) and this much wall time, s (checked every 16 datagrams).
MAX_DATAGRAMS_PER_DRAIN = 256
DRAIN_BUDGET = 0.001
# A drain of the session's own datagrams cut at its budget goes on for at most this
# many drains more in the same Receive: a PC that wakes from a 300 ms stall finds 75
# datagrams queued, and its first tick acted on one 129 ms old, the newest of the first
# drain (an independent robot side: the hold then braked from that reading, behind the
# arm). Bounded, so that the cycle keeps its time whatever comes.
DRAINS_AFTER_CUT = 7


def CountersByName(counters) -> dict[str, int]:
    """A counter array (COUNTER_NAMES order) as {name: count}."""
    return dict(zip(COUNTER_NAMES, (int(n) for n in counters)))


def _Merged(first: "Received", then: "Received") -> "Received":
    """What the drain ``first`` and the next, ``then``, read, as one drain's: the newest
    is ``then``'s, ``first``'s newest and its older superseded by it."""
    return dataclasses.replace(
        then, seqno_advance=first.seqno_advance + then.seqno_advance,
        superseded=first.superseded + 1 + then.superseded,
        older=first.older + (first.message,) + then.older, waited=first.waited,
        spread=first.spread + then.spread)


def SeqnoDifference(newer: int, older: int) -> int:
    """newer - older on the uint32 circle (seqno wraps), in [-2^31, 2^31)."""
    return (int(newer) - int(older) + _UINT32 // 2) % _UINT32 - _UINT32 // 2


# Message types a robot's datagram may carry: DATA (ABB's controllers), or none set (a
# sender that leaves the field at its default); never a correction or a command.
_ROBOT_MESSAGE_TYPES = (egm_pb2.EgmHeader.MSGTYPE_DATA, egm_pb2.EgmHeader.MSGTYPE_UNDEFINED)


# The counter of each message type that is not a robot's.
MESSAGE_TYPE_COUNTERS = {
    egm_pb2.EgmHeader.MSGTYPE_COMMAND: "dropped_type_command",
    egm_pb2.EgmHeader.MSGTYPE_CORRECTION: "dropped_type_correction",
    egm_pb2.EgmHeader.MSGTYPE_PATH_CORRECTION: "dropped_type_path_correction",
}


def IsWellFormedEgmRobot(message: EgmRobot) -> bool:
    """A robot's data message with six feedback joints (their values are the
    supervisor's to judge: a NaN there is a fault to name, not a datagram to drop)."""
    return (message.HasField("header")
            and message.header.mtype in _ROBOT_MESSAGE_TYPES
            and message.HasField("feedBack")
            and len(message.feedBack.joints.joints) == NUM_JOINTS)


def _Refusal(message: EgmRobot) -> str | None:
    """The counter that refuses a decoded datagram (its message type, or undecodable:
    no header, not six feedback joints), None for a well-formed EgmRobot."""
    if message.HasField("header") and message.header.mtype in MESSAGE_TYPE_COUNTERS:
        return MESSAGE_TYPE_COUNTERS[message.header.mtype]
    return None if IsWellFormedEgmRobot(message) else "dropped_undecodable"


# The keys of EgmUdpTransport.feedback_joints below zero: datagrams refused as
# undecodable for what they lack, not for their number of feedback joints.
_CARTESIAN_ONLY, _NO_HEADER, _NO_FEEDBACK, _NOT_PROTOBUF, _EMPTY = -1, -2, -3, -4, -5
_UNDECODABLE_KINDS = {
    _CARTESIAN_ONLY: "no joint feedback, cartesian only: EGMRunPose?",
    _NO_HEADER: "no header (no seqno to order it by)",
    _NO_FEEDBACK: "no feedBack",
    _NOT_PROTOBUF: "not an EgmRobot protobuf",
    _EMPTY: "empty datagrams",
}


# How many senders on other hosts the transport keeps count of (other_hosts).
_MAX_OTHER_HOSTS = 16


# Linux's SO_TIMESTAMPNS (Python's socket module leaves it out): each datagram carries
# the kernel's CLOCK_REALTIME at its arrival as a struct timespec.
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("qq")
_TIMESPEC_SPACE = socket.CMSG_SPACE(_TIMESPEC.size)


def _EnableReceiveTimestamps(sock) -> bool:
    """Asks the kernel to stamp each datagram's arrival (SO_TIMESTAMPNS, Linux); whether
    it does."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


def _KernelStamp(ancillary) -> float | None:
    """The arrival time (s, CLOCK_REALTIME) in a datagram's ancillary data, or None."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
            seconds, nanoseconds = _TIMESPEC.unpack(data[:16])
            return seconds + 1e-9 * nanoseconds
    return None


@dataclasses.dataclass(frozen=True)
class Received:
    """The newest valid EgmRobot of one drain (or of the drains one Receive made after a
    cut one: _Merged)."""

    message: EgmRobot
    seqno: int
    # Where it came from (the session's sender).
    sender: tuple
    # clock() when it was read.
    arrival: float
    # Seqnos it advanced over the previously accepted message (1: the next; more:
    # datagrams lost or superseded in between; 1 also after a resynchronisation).
    seqno_advance: int
    # Older valid messages read in the same drain and not acted on (the PC was late).
    superseded: int
    # The drain stopped at its budget (DRAIN_BUDGET, MAX_DATAGRAMS_PER_DRAIN): more may
    # be queued, newer than this one.
    cut: bool = False
    # The superseded messages themselves, oldest first: their feedback is judged too (a
    # NaN or a stop of the robot in a backlog must end the run as in the newest: QA8).
    older: tuple = ()
    # Nothing was queued when Receive began: the PC waited, and this drain's datagrams
    # (superseded ones too) arrived while it did, together (the robot or the network
    # bunched them), not while the PC computed its previous tick.
    waited: bool = False
    # How long apart the oldest and the newest valid message of the drain arrived, by
    # the kernel's receive timestamps, s (0.0 when the socket gives none): a bunch
    # arrives together, a backlog queued over a PC's stall (inside its wait too: a
    # process stopped or starved in select) over the stall.
    spread: float = 0.0
    # How long the newest waited in the socket before it was read, s, by its kernel
    # receive timestamp (0.0 when the socket gives none): the PC's wake-up latency,
    # which an answer's time counts from the datagram's arrival (an independent robot
    # side counted 1-4 points more late answers than the PC did from its reads).
    queued: float = 0.0


class EgmUdpTransport:
    """The EGM UDP socket: newest EgmRobot in, EgmSensor answers out.

    ``max_seqno_gap`` (default: 1 s of cycles at 4 ms) is the largest seqno advance
    taken as lost datagrams; ``clock`` (default ``time.monotonic``) stamps arrivals.
    The socket is opened at construction and closed by :meth:`Close` (or leaving a
    ``with`` block).
    """

    def __init__(self, *, listen_host: str = "127.0.0.1", listen_port: int = 6510,
                 controller_host: str = "127.0.0.1", controller_port: int = 0,
                 max_datagram_bytes: int = 4096, allow_all_interfaces: bool = False,
                 max_seqno_gap: int = 250, clock=time.monotonic):
        if not 0 <= int(controller_port) < 65536:
            raise ValueError(f"controller_port must be in 0..65535, got {controller_port}")
        if not int(max_datagram_bytes) > 0:
            raise ValueError(f"max_datagram_bytes must be > 0, got {max_datagram_bytes}")
        if not int(max_seqno_gap) >= 1:
            raise ValueError(f"max_seqno_gap must be >= 1, got {max_seqno_gap}")
        family, address = ResolveListenAddress(listen_host, listen_port,
                                               allow_all_interfaces=allow_all_interfaces)
        self._controller_addresses = {
            sockaddr[0] for _, sockaddr in ResolveHost(controller_host,
                                                       what="controller_host")}
        self._controller_host = controller_host
        self._controller_port = int(controller_port)
        self._max_datagram_bytes = int(max_datagram_bytes)
        self._max_seqno_gap = int(max_seqno_gap)
        self._clock = clock
        self._socket = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._socket.bind(address)
        except OSError as e:
            self._socket.close()
            raise ValueError(f"cannot listen on {listen_host}:{listen_port}: {e}") from e
        self._socket.setblocking(False)
        self._stamped = _EnableReceiveTimestamps(self._socket)
        self._local_address = tuple(self._socket.getsockname()[:2])
        self._counters = np.zeros(NUM_COUNTERS, dtype=np.int64)
        self.sender = None  # (ip, port) of the session, once pinned
        self._seqno = None  # newest accepted seqno
        # A far seqno waiting to be continued: (its newest seqno, clock when first seen).
        self._candidate = None
        self._accepted_at = None  # clock time of the last datagram accepted
        # Before the session: per sender, (last seqno, well-formed ones in sequence).
        self._starting: dict[tuple, tuple[int, int]] = {}
        # (sender, count) of datagrams from the controller's other ports, for a report.
        self.other_ports: dict[tuple, int] = {}
        # With no port given: per other port of the controller's host, (last seqno,
        # well-formed ones in sequence), as _starting (CompetingSender).
        self._other_runs: dict[tuple, tuple[int, int]] = {}
        # The first of them whose run reached SESSION_START_RUN (CompetingSender).
        self._competing = None
        # The session's newest feedback joints (deg), with no port given.
        self._session_joints = None
        # (sender, count) of datagrams from other hosts, for a report: the first
        # _MAX_OTHER_HOSTS senders (a flood of spoofed addresses keeps the dict small).
        self.other_hosts: dict[tuple, int] = {}
        # (feedback joints, count) of EgmRobot refused as undecodable for not having six
        # (-1: none, cartesian feedback only), for a report.
        self.feedback_joints: dict[int, int] = {}

    def local_address(self) -> tuple[str, int]:
        """(ip, port) the socket is bound to (the port chosen when listen_port was 0)."""
        return self._local_address

    def controller_host(self) -> str:
        """The only sender trusted, as given (``controller_host``)."""
        return self._controller_host

    def counters(self) -> dict[str, int]:
        return CountersByName(self._counters)

    def CounterSnapshot(self) -> np.ndarray:
        """The counters now, in COUNTER_NAMES order (a copy; CountersByName names them):
        cheap enough to take on every message."""
        return self._counters.copy()

    def fileno(self) -> int:
        return self._socket.fileno()

    def Close(self) -> None:
        """Closes the socket (again is harmless)."""
        self._socket.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.Close()

    def _Count(self, name: str, n: int = 1) -> None:
        self._counters[_INDEX[name]] += n

    def Receive(self, timeout: float) -> Received | None:
        """Waits up to ``timeout`` s for a valid EgmRobot, drains the queue and returns
        the newest valid one (None when none came in time). Interrupted waits (a
        signal) return None early; the caller checks why."""
        deadline = time.monotonic() + max(0.0, timeout)
        waited = False
        while True:
            newest = self._Drain(waited)
            if newest is not None:
                for _ in range(DRAINS_AFTER_CUT):
                    if not newest.cut:
                        break
                    more = self._Drain(waited)
                    if more is None:
                        newest = dataclasses.replace(newest, cut=False)
                        break
                    self._Count("superseded")
                    newest = _Merged(newest, more)
                return newest
            waited = True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:
                readable = select.select([self._socket], [], [], remaining)[0]
            except InterruptedError:
                return None
            if not readable:
                return None

    def _Drain(self, waited: bool = False) -> Received | None:
        newest = None
        superseded = 0
        older = []
        advance = 0
        start = time.monotonic()
        read = 0
        cut = False
        first_stamp = None
        while True:
            read += 1
            if read > MAX_DATAGRAMS_PER_DRAIN or (
                    read % 16 == 0 and time.monotonic() - start > DRAIN_BUDGET):
                self._Count("drain_budget_exhausted")
                cut = True
                break
            try:
                # One byte more than allowed, so an oversized datagram shows its size
                # (the OS silently truncates to the buffer).
                if self._stamped:
                    data, ancillary, _, sender = self._socket.recvmsg(
                        self._max_datagram_bytes + 1, _TIMESPEC_SPACE)
                    stamp = _KernelStamp(ancillary)
                else:
                    data, sender = self._socket.recvfrom(self._max_datagram_bytes + 1)
                    stamp = None
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                # Linux reports an ICMP port-unreachable for an earlier send here.
                self._Count("send_failed")
                continue
            self._Count("received")
            accepted = self._Accept(data, tuple(sender[:2]))
            if accepted is None:
                continue
            message, seqno, step = accepted
            if newest is not None:
                superseded += 1
                self._Count("superseded")
                older.append(newest[0])
            else:
                first_stamp = stamp
            advance += step
            newest = (message, seqno, tuple(sender[:2]), self._clock(), stamp,
                      time.time())
        if newest is None:
            return None
        message, seqno, sender, arrival, newest_stamp, read_at = newest
        spread = (newest_stamp - first_stamp
                  if newest_stamp is not None and first_stamp is not None else 0.0)
        # (The stamps are the wall clock's, CLOCK_REALTIME, as time.time() is.)
        queued = read_at - newest_stamp if newest_stamp is not None else 0.0
        return Received(message=message, seqno=seqno, sender=sender, arrival=arrival,
                        seqno_advance=advance, superseded=superseded, cut=cut,
                        older=tuple(older), waited=waited, spread=max(spread, 0.0),
                        queued=min(max(queued, 0.0), _MAX_QUEUED))

    def _Accept(self, data: bytes, sender: tuple):
        """(message, seqno, seqno advance) of a datagram that passes, else None (and
        the reason counted)."""
        if sender[0] not in self._controller_addresses:
            self._Count("dropped_sender")
            if len(self.other_hosts) < _MAX_OTHER_HOSTS or sender in self.other_hosts:
                self.other_hosts[sender] = self.other_hosts.get(sender, 0) + 1
            return None
        pinned = self.sender if self.sender is not None else (
            (sender[0], self._controller_port) if self._controller_port else None)
        if pinned is not None and sender[1] != pinned[1]:
            self._Count("dropped_other_port")
            self.other_ports[sender] = self.other_ports.get(sender, 0) + 1
            if not self._controller_port:
                self._RunOfOtherPort(data, sender)
            return None
        if len(data) > self._max_datagram_bytes:
            self._Count("dropped_oversized")
            return None
        message = EgmRobot()
        try:
            message.ParseFromString(data)
        except DecodeError:
            self._Count("dropped_undecodable")
            self._CountUndecodable(_NOT_PROTOBUF)
            return None
        refusal = _Refusal(message)
        if refusal is not None:
            self._Count(refusal)
            if refusal == "dropped_undecodable":
                # What it had instead, for the text (DescribeFeedbackJoints): a message
                # without a header was said as one without six joints (an independent
                # robot side), and so was an empty datagram.
                if not data:
                    self._CountUndecodable(_EMPTY)
                elif not message.HasField("header"):
                    self._CountUndecodable(_NO_HEADER)
                elif not message.HasField("feedBack"):
                    self._CountUndecodable(_NO_FEEDBACK)
                else:
                    n = len(message.feedBack.joints.joints)
                    self._CountUndecodable(
                        _CARTESIAN_ONLY if n == 0 and message.feedBack.HasField("cartesian")
                        else n)
            return None
        seqno = int(message.header.seqno)
        step = 1
        if pinned is None:
            # No session yet: a port earns it with a short run of messages in sequence.
            last, run = self._starting.get(sender, (None, 0))
            continues = last is not None and 1 <= SeqnoDifference(
                seqno, last) <= self._max_seqno_gap
            run = run + 1 if continues else 1
            self._starting[sender] = (seqno, run)
            if run < SESSION_START_RUN:
                self._Count("session_pending")
                return None
            # The other ports that were streaming too go on being watched.
            self._other_runs = {other: state for other, state in self._starting.items()
                                if other != sender}
            self._starting.clear()
        elif self._seqno is not None:
            ahead = SeqnoDifference(seqno, self._seqno)
            if ahead == 0:
                self._Count("dropped_duplicate")
                return None
            if -self._max_seqno_gap <= ahead < 0:
                self._Count("dropped_out_of_order")
                return None
            if ahead > self._max_seqno_gap or ahead < -self._max_seqno_gap:
                now = self._clock()
                continues = (self._candidate is not None
                             and 1 <= SeqnoDifference(seqno, self._candidate[0]) <= 3)
                since = self._candidate[1] if continues else now
                quiet = (self._accepted_at is None
                         or now - self._accepted_at >= RESYNC_QUIET)
                if not (continues and quiet and now - since >= RESYNC_QUIET):
                    self._candidate = (seqno, since)
                    self._Count("dropped_seqno_jump")
                    return None
                self._Count("resynchronised")
            else:
                step = ahead
        self._candidate = None
        self._seqno = seqno
        self._accepted_at = self._clock()
        self.sender = sender
        if not self._controller_port:
            # What a copy of the session's stream from another port is told apart by.
            self._session_joints = message.feedBack.joints.joints
        self._Count("accepted")
        return message, seqno, step

    def _RunOfOtherPort(self, data: bytes, sender: tuple) -> None:
        # Only well-formed EgmRobot in sequence count: stray datagrams from another
        # process on the host are no second robot.
        if len(data) > self._max_datagram_bytes:
            return
        message = EgmRobot()
        try:
            message.ParseFromString(data)
        except DecodeError:
            return
        if _Refusal(message) is not None:
            return
        seqno = int(message.header.seqno)
        if self._IsCopyOfSession(message, seqno):
            # The session's own datagrams again, from another port (a duplicating
            # switch or tap, a mirror): no second arm, and dropping them is all.
            self._other_runs.pop(sender, None)
            return
        last, run = self._other_runs.get(sender, (None, 0))
        continues = last is not None and 1 <= SeqnoDifference(
            seqno, last) <= self._max_seqno_gap
        run = run + 1 if continues else 1
        self._other_runs[sender] = (seqno, run)
        if run >= SESSION_START_RUN and self._competing is None:
            self._competing = sender

    def _IsCopyOfSession(self, message, seqno: int) -> bool:
        # Within two seqnos of the session's newest (a copy sent just before its
        # original, or after it), with the joints of an arm COPY_JOINT_TOLERANCE from the
        # session's: an arm elsewhere, or a sequence of its own, is another sender.
        if self._seqno is None or self._session_joints is None:
            return False
        if abs(SeqnoDifference(seqno, self._seqno)) > 2:
            return False
        joints = message.feedBack.joints.joints
        return len(joints) == len(self._session_joints) and all(
            abs(a - b) <= COPY_JOINT_TOLERANCE_DEG
            for a, b in zip(joints, self._session_joints))

    def CompetingSender(self) -> tuple | None:
        """With no controller port given (--controller HOST): another port of the
        controller's host that sends well-formed EgmRobot in sequence, as the session's
        does (SESSION_START_RUN of them), else None. Which of two streaming ports is
        the arm meant is then in doubt: an independent robot side's second sender on the
        host took the session and was driven along the path, the robot's port named
        only after the run. With the port given, other ports are only dropped."""
        return self._competing

    def ForgetSequence(self) -> None:
        """The next datagram from the session's sender starts the sequence afresh: the
        driving loop threw away what was accepted so far (a backlog queued before the
        run listened), and the first datagram after it is no jump."""
        self._seqno = None
        self._candidate = None
        self._accepted_at = None

    def Send(self, sensor: EgmSensor) -> bool:
        """Sends ``sensor`` to the session's sender; False (counted) when there is none
        yet or the OS refused."""
        if self.sender is None:
            return False
        try:
            self._socket.sendto(sensor.SerializeToString(), self.sender)
            self._Count("sent")
            return True
        except OSError:
            self._Count("send_failed")
            return False

    def _CountUndecodable(self, key: int) -> None:
        self.feedback_joints[key] = self.feedback_joints.get(key, 0) + 1

    def DescribeFeedbackJoints(self) -> str:
        """What the datagrams refused as undecodable had instead ("7 feedback joints
        (98)", "no joint feedback, cartesian only: EGMRunPose? (3)", "no header (252)"),
        "" if none."""
        parts = []
        for n, count in sorted(self.feedback_joints.items()):
            what = (_UNDECODABLE_KINDS[n] if n < 0
                    else "no feedback joints" if n == 0
                    else f"{n} feedback joint{'s' if n != 1 else ''}")
            parts.append(f"{what} ({count})")
        return ", ".join(parts)

    def DescribeOtherHosts(self) -> str:
        """One line on datagrams dropped from hosts other than the controller's ("" if
        none): another machine sending EGM to this port (a second robot, a simulator
        left running) is said like another port of the controller's."""
        if not self.other_hosts:
            return ""
        dropped = int(self._counters[COUNTER_NAMES.index("dropped_sender")])
        listed = ", ".join(f"{host}:{port} ({count})"
                           for (host, port), count in sorted(self.other_hosts.items()))
        more = ("" if len(self.other_hosts) < _MAX_OTHER_HOSTS
                else f", and others (the first {_MAX_OTHER_HOSTS} senders listed)")
        return (f"dropped {dropped} datagrams from hosts other than the controller's "
                f"({self._controller_host}): {listed}{more}")

    def DescribeOtherPorts(self) -> str:
        """One line on datagrams dropped from the controller's other ports ("" if none)."""
        if not self.other_ports:
            return ""
        listed = ", ".join(f"{host}:{port} ({count})"
                           for (host, port), count in sorted(self.other_ports.items()))
        session = (f"{self.sender[0]}:{self.sender[1]}" if self.sender is not None
                   else f"{self._controller_host}:{self._controller_port}")
        # The hint only where the port was not given (QA8: printed with --controller
        # HOST:PORT given).
        hint = "" if self._controller_port else " (give --controller HOST:PORT to pin it)"
        return (f"dropped datagrams from other ports of the controller's host: {listed}; "
                f"the session is with {session}{hint}")
