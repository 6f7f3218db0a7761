"""A fake-controller session's counters (:class:`FakeControllerSummary`) and the one
summary line printed at its end, which scripts and tests parse."""

from dataclasses import dataclass, field

# Reasons a received datagram is rejected, in the order the checks run.
REJECT_REASONS = ("oversized", "undecodable", "wrong_type", "invalid", "out_of_order")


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
    # Why the session ended: "duration", "stopped", "comm_timeout" (no correction for
    # comm_timeout since the last one) or "no_pc" (none within wait_for_pc of the
    # start). None: running.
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
