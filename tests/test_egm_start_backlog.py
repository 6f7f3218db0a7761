"""WaitForFirstMessage drops a stale backlog that takes more than one drain (QA's
backlog.py: the drain stopped at its budget, and the second drain's newest, seqno 255
with 112 older skipped, was taken: live runs then began with a 40-512 ms jump and a
hold of "109 unanswered cycles"). The fresh message is the first drain that skips
nothing."""

import threading

import numpy as np

from drake_pathfollow.egm import udp_transport
from drake_pathfollow.egm.messages import MakeEgmRobot

from test_egm_driven_loop_clock import Cell
from test_egm_station import Q0

# Datagrams the robot queued while the PC planned: several drains' worth.
QUEUED = 100
# Datagrams one drain may read, for the test: a backlog of QUEUED then takes seven.
DRAIN = 16


def test_a_backlog_longer_than_one_drain_is_dropped_whole(monkeypatch):
    monkeypatch.setattr(udp_transport, "MAX_DATAGRAMS_PER_DRAIN", DRAIN)
    # One or two queued (8 ms of the robot's messages) are not a backlog: the newest is
    # taken.
    cell = Cell(np.zeros(6), clock=None)
    try:
        cell.Send(0, 0)
        cell.Send(1, 4)
        cell.loop.WaitForFirstMessage(2.0)
        assert cell.loop.counts["stale_discarded"] == 0
        assert cell.loop._pending.message.header.tm == 4
    finally:
        cell.Close()
    cell = Cell(np.zeros(6), clock=None)
    try:
        for k in range(QUEUED):
            cell.Send(k, 4 * k)
        # The fresh one comes 0.3 s after the wait began (the wait is real-time).
        fresh = threading.Timer(0.3, lambda: cell.robot.socket.sendto(
            MakeEgmRobot(seqno=QUEUED, tm_ms=4 * QUEUED + 4000,
                         position=Q0).SerializeToString(), cell.robot.address))
        fresh.start()
        status = cell.loop.WaitForFirstMessage(5.0)
        fresh.join()
        assert status is not None
        counters = cell.transport.counters()
        # Every queued datagram was read (none lost on loopback) and dropped; the one
        # taken is the fresh one.
        assert counters["accepted"] == QUEUED + 1
        assert cell.loop.counts["stale_discarded"] == QUEUED
        assert cell.loop._pending.message.header.tm == 4 * QUEUED + 4000
    finally:
        cell.Close()

