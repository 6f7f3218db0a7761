"""The faults the fake controller injects for a PC to survive, each from a time counted
from ``silence_from``'s origin (the session's start, or the first accepted correction):
a silence, a feedback offset on one joint (a resolver glitch), an absurd or NaN feedback
value, a second sender (another port of the controller's host) sending copies of the
EgmRobot, and one datagram whose seqno jumps. Feedback faults change only what is
reported; the arm itself, and the log, stay true."""

import socket

import numpy as np

from drake_pathfollow.egm.fake_controller.config import (
    SEQNO_MODULUS,
    TIME_TOLERANCE,
    FakeControllerConfig,
)
from drake_pathfollow.egm.fake_controller.network import ReceiveWaiting
from drake_pathfollow.egm.fake_controller.summary import FakeControllerSummary


class InjectedFaults:
    """The configured faults of one session: whether each is on at a time, and what it
    does to the cycle's EgmRobot. Each fault injected is counted in ``summary``."""

    def __init__(self, config: FakeControllerConfig, summary: FakeControllerSummary):
        self.config = config
        self.summary = summary
        # The time the faults count from (None: its event has not happened yet).
        self._origin = None
        self._seqno_jumped = False
        self._second_stream_sent = 0
        # The second sender's socket: same host, a port of its own.
        self.second_socket = None
        self.second_address = None
        if config.second_sender_at is not None or config.second_sender_first:
            self.second_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.second_socket.bind((config.bind_host, 0))
            self.second_socket.setblocking(False)
            self.second_address = self.second_socket.getsockname()

    def close(self) -> None:
        if self.second_socket is not None:
            self.second_socket.close()

    def Started(self, now: float) -> None:
        """The session's first cycle runs at ``now``."""
        if self.config.silence_from == "start" and self._origin is None:
            self._origin = now

    def CorrectionAccepted(self, now: float) -> None:
        """A correction from the PC was accepted at ``now``."""
        if self.config.silence_from == "first_correction" and self._origin is None:
            self._origin = now

    def _Active(self, at: float | None, now: float) -> bool:
        """Whether a fault that starts ``at`` (s from silence_from's origin) is on."""
        return (at is not None and self._origin is not None
                and now - self._origin >= at - TIME_TOLERANCE)

    def Silenced(self, now: float) -> bool:
        """Whether ``now`` falls in the silence, when the cycle's EgmRobot is built but
        not sent (counted)."""
        start = self.config.silence_at
        if (self._Active(start, now)
                and not self._Active(start + self.config.silence_duration, now)):
            self.summary.silenced += 1
            return True
        return False

    def ReportedPositions(self, position: np.ndarray, now: float) -> np.ndarray:
        """The joint feedback reported for the arm at ``position`` at ``now``."""
        # Feedback faults are in the measurement, not the arm: the lag model and the log
        # keep the true joints.
        config = self.config
        reported = position.copy()
        if self._Active(config.feedback_offset_at, now):
            reported[config.feedback_offset_joint - 1] += config.feedback_offset
            self.summary.offset_feedback += 1
        if self._Active(config.absurd_feedback_at, now):
            reported[config.absurd_feedback_joint - 1] = config.absurd_feedback
            self.summary.absurd_feedback += 1
        return reported

    def ReportedSeqno(self, seqno: int, now: float) -> int:
        """The seqno sent for the EgmRobot whose seqno is ``seqno``."""
        if not self._seqno_jumped and self._Active(self.config.seqno_jump_at, now):
            # One datagram only; the sequence goes on from where it was.
            self._seqno_jumped = True
            self.summary.seqno_jumps += 1
            seqno = (seqno + self.config.seqno_jump) % SEQNO_MODULUS
        return seqno

    def SendSecondCopies(self, datagram: bytes, target: tuple[str, int],
                         first_message: bool, now: float) -> None:
        """Sends the second sender's copies of the cycle's EgmRobot ``datagram`` to
        ``target``, before the controller's own goes out."""
        # The impostor's copy goes first: a PC that trusts seqnos alone then takes it and
        # drops the controller's own as a duplicate; only the source port tells them apart.
        if self.config.second_sender_first and first_message:
            self._SendFromSecond(datagram, target)
        if self._SecondSenderDue(now):
            self._second_stream_sent += 1
            self._SendFromSecond(datagram, target)

    def _SecondSenderDue(self, now: float) -> bool:
        config = self.config
        if not self._Active(config.second_sender_at, now):
            return False
        return (config.second_sender_count is None
                or self._second_stream_sent < config.second_sender_count)

    def _SendFromSecond(self, datagram: bytes, target: tuple[str, int]) -> None:
        try:
            self.second_socket.sendto(datagram, target)
            self.summary.second_sender_sent += 1
        except OSError:
            pass  # as in SimulatedNetwork.Flush: nobody listening, or a full buffer

    def DrainSecondSocket(self) -> None:
        """Counts and drops what is waiting on the second sender's port."""
        # Whatever reaches the second sender's port is a PC answering the wrong sender:
        # counted, never applied.
        if self.second_socket is None:
            return
        for _ in ReceiveWaiting(self.second_socket, self.config.max_datagram_bytes + 1):
            self.summary.second_sender_received += 1
