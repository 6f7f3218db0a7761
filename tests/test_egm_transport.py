"""EgmUdpTransport against plain UDP sockets playing the robot (127.0.0.1, port 0)."""

import select
import socket
import time

import numpy as np
import pytest

from drake_pathfollow.egm.addresses import CheckListenHost, ParseHostPort
from drake_pathfollow.egm.messages import EgmRobot, MakeEgmRobot, MakeEgmSensor, egm_pb2
from drake_pathfollow.egm.udp_transport import EgmUdpTransport, SeqnoDifference

MAX_BYTES = 1024


class Harness:
    """A robot socket and a transport on 127.0.0.1 (port 0, bound once) that trusts
    exactly it (controller_port given) unless ``pin=False``."""

    def __init__(self, pin=True, **options):
        self.sockets = []
        self.robot = self.Socket()
        arguments = dict(listen_host="127.0.0.1", listen_port=0,
                         controller_host="127.0.0.1", max_datagram_bytes=MAX_BYTES,
                         controller_port=self.robot.getsockname()[1] if pin else 0)
        arguments.update(options)
        self.transport = EgmUdpTransport(**arguments)
        self.address = self.transport.local_address()

    def Socket(self, host="127.0.0.1"):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((host, 0))
        s.settimeout(1.0)
        self.sockets.append(s)
        return s

    def Send(self, data, from_socket=None):
        if not isinstance(data, bytes):
            data = data.SerializeToString()
        (from_socket or self.robot).sendto(data, self.address)
        # Loopback delivers on sendto; the wait only guards against a slow kernel.
        select.select([self.transport.fileno()], [], [], 1.0)

    def Counters(self):
        return self.transport.counters()

    def Close(self):
        for s in self.sockets:
            s.close()
        self.transport.Close()


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.Close()


def _Robot(seqno, value=0.0):
    return MakeEgmRobot(seqno=seqno % 2 ** 32, tm_ms=(4 * seqno) % 2 ** 32,
                        position=np.full(6, value))


def _Only(counters, **expected):
    """Every counter zero but those named."""
    assert {k: v for k, v in counters.items() if v} == expected


def test_returns_the_newest_and_answers_its_sender(harness):
    harness.Send(_Robot(7, 0.5))
    received = harness.transport.Receive(1.0)
    assert received.seqno == 7 and received.seqno_advance == 1
    assert received.superseded == 0
    assert received.sender == harness.robot.getsockname()
    sensor = MakeEgmSensor(seqno=1, tm_ms=4, position=np.zeros(6),
                           velocity=np.zeros(6))
    assert harness.transport.Send(sensor)
    data, sender = harness.robot.recvfrom(4096)
    assert data == sensor.SerializeToString()
    assert sender == harness.address
    _Only(harness.Counters(), received=1, accepted=1, sent=1)


def test_nothing_to_answer_before_a_session():
    h = Harness()
    try:
        assert not h.transport.Send(MakeEgmSensor(seqno=0, tm_ms=0, position=np.zeros(6),
                                                  velocity=np.zeros(6)))
        assert h.transport.Receive(0.01) is None
    finally:
        h.Close()


def test_a_backlog_is_drained_and_only_the_newest_used(harness):
    harness.Send(_Robot(1))
    assert harness.transport.Receive(1.0).seqno == 1
    for seqno in (2, 3, 4):
        harness.Send(_Robot(seqno, 0.1 * seqno))
    received = harness.transport.Receive(1.0)
    assert received.seqno == 4
    # Three robot cycles since the last one acted on; two of them were read and not
    # acted on (the PC was late).
    assert received.seqno_advance == 3 and received.superseded == 2
    assert harness.Counters()["superseded"] == 2


def test_a_drain_says_whether_its_datagrams_came_while_the_pc_waited(harness,
                                                                     monkeypatch):
    harness.Send(_Robot(1))
    first = harness.transport.Receive(1.0)
    # Queued before Receive (while the PC computed): not waited.
    assert first.waited is False
    # Three arriving together once the PC waits in select: one drain, two superseded,
    # waited.
    real_select = select.select

    def ArriveWhileWaiting(*args):
        monkeypatch.setattr(select, "select", real_select)
        for seqno in (2, 3, 4):
            harness.Send(_Robot(seqno))
        return real_select(*args)

    monkeypatch.setattr(select, "select", ArriveWhileWaiting)
    bunch = harness.transport.Receive(1.0)
    assert (bunch.seqno, bunch.superseded, bunch.waited) == (4, 2, True)
    # The same three queued before the PC asks: a backlog of the PC's lateness.
    for seqno in (5, 6, 7):
        harness.Send(_Robot(seqno))
    real_select([harness.transport.fileno()], [], [], 1.0)
    backlog = harness.transport.Receive(1.0)
    assert (backlog.seqno, backlog.superseded, backlog.waited) == (7, 2, False)


def test_a_gap_in_seqnos_counts_the_lost_cycles(harness):
    harness.Send(_Robot(10))
    harness.transport.Receive(1.0)
    harness.Send(_Robot(14))
    received = harness.transport.Receive(1.0)
    assert received.seqno_advance == 4 and received.superseded == 0


def test_other_hosts_are_dropped_before_any_session():
    h = Harness(controller_host="127.0.0.2")
    try:
        h.Send(_Robot(1))
        assert h.transport.Receive(0.05) is None
        _Only(h.Counters(), received=1, dropped_sender=1)
    finally:
        h.Close()


def test_another_port_of_the_controller_is_dropped_and_reported(harness):
    harness.Send(_Robot(1))
    harness.transport.Receive(1.0)
    intruder = harness.Socket()
    harness.Send(_Robot(2), from_socket=intruder)
    assert harness.transport.Receive(0.05) is None
    harness.Send(_Robot(2))
    assert harness.transport.Receive(1.0).seqno == 2
    counters = harness.Counters()
    assert counters["dropped_other_port"] == 1 and counters["accepted"] == 2
    assert str(intruder.getsockname()[1]) in harness.transport.DescribeOtherPorts()


def test_another_host_is_dropped_and_reported(harness):
    # Independent robot side: 125 datagrams from 127.0.0.2 were only in the counters;
    # another port of the controller's host was said at the end of the run.
    harness.Send(_Robot(1))
    harness.transport.Receive(1.0)
    assert harness.transport.DescribeOtherHosts() == ""
    stranger = harness.Socket("127.0.0.2")
    for seqno in range(2, 5):
        harness.Send(_Robot(seqno), from_socket=stranger)
    assert harness.transport.Receive(0.05) is None
    assert harness.Counters()["dropped_sender"] == 3
    port = stranger.getsockname()[1]
    assert harness.transport.DescribeOtherHosts() == (
        f"dropped 3 datagrams from hosts other than the controller's (127.0.0.1): "
        f"127.0.0.2:{port} (3)")


def test_a_given_controller_port_cannot_be_taken_by_another_port_first():
    h = Harness()
    try:
        intruder = h.Socket()
        for seqno in (1000, 1001, 1002):  # first, well-formed, in sequence
            h.Send(_Robot(seqno), from_socket=intruder)
        h.Send(_Robot(1))
        received = h.transport.Receive(1.0)
        assert received.seqno == 1 and received.sender == h.robot.getsockname()
        assert h.Counters()["dropped_other_port"] == 3
    finally:
        h.Close()


def test_without_a_port_a_stray_datagram_cannot_take_the_session():
    # The controller's host, another port, a well-formed EgmRobot first: it does not
    # start the session; the controller's run of messages in sequence does, and the
    # stray port is dropped from then on.
    h = Harness(pin=False)
    try:
        intruder = h.Socket()
        h.Send(_Robot(5000), from_socket=intruder)
        assert h.transport.Receive(0.02) is None
        for seqno in range(3):
            h.Send(_Robot(seqno))
        received = h.transport.Receive(1.0)
        assert received.seqno == 2 and received.sender == h.robot.getsockname()
        for seqno in (5001, 5002, 5003):
            h.Send(_Robot(seqno), from_socket=intruder)
        assert h.transport.Receive(0.02) is None
        h.Send(_Robot(3))
        assert h.transport.Receive(1.0).seqno == 3
        counters = h.Counters()
        assert counters["session_pending"] == 3  # the stray one and the first two
        assert counters["dropped_other_port"] == 3
        assert "--controller HOST:PORT" in h.transport.DescribeOtherPorts()
    finally:
        h.Close()


def test_garbage_oversized_wrong_type_duplicate_and_older_are_dropped(harness):
    harness.Send(_Robot(5))
    assert harness.transport.Receive(1.0).seqno == 5
    wrong_type = _Robot(9)
    wrong_type.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    five_joints = EgmRobot()
    five_joints.header.seqno = 9
    five_joints.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
    five_joints.feedBack.joints.joints.extend([0.0] * 5)
    oversized = _Robot(9)
    oversized.feedBack.externalJoints.joints.extend([1.0] * 200)
    assert len(oversized.SerializeToString()) > MAX_BYTES
    for data in (b"\xff\xfe garbage", wrong_type, five_joints, oversized, _Robot(5),
                 _Robot(4)):
        harness.Send(data)
    assert harness.transport.Receive(0.05) is None
    _Only(harness.Counters(), received=7, accepted=1, dropped_undecodable=2,
          dropped_type_correction=1, dropped_oversized=1, dropped_duplicate=1,
          dropped_out_of_order=1)


def test_a_robot_message_that_leaves_its_type_and_states_unset_is_taken(harness):
    # Only what ABB's controllers always send matters: header, seqno, six joints.
    message = EgmRobot()
    message.header.seqno = 1
    message.feedBack.joints.joints.extend([10.0] * 6)
    harness.Send(message)
    received = harness.transport.Receive(1.0)
    assert received is not None
    from drake_pathfollow.egm.messages import ParseEgmRobot
    from drake_pathfollow.egm.readiness import CheckRobotReady

    CheckRobotReady(ParseEgmRobot(received.message))  # unreported states do not block


def test_non_finite_feedback_is_passed_on_for_the_supervisor_to_name(harness):
    harness.Send(_Robot(1, value=float("nan")))
    assert harness.transport.Receive(1.0).seqno == 1


def test_seqno_wraps_around_uint32(harness):
    harness.Send(_Robot(2 ** 32 - 1))
    harness.transport.Receive(1.0)
    harness.Send(_Robot(2 ** 32))  # 0 on the wire
    received = harness.transport.Receive(1.0)
    assert received.seqno == 0 and received.seqno_advance == 1
    assert SeqnoDifference(0, 2 ** 32 - 1) == 1


def test_a_single_far_ahead_seqno_cannot_end_the_session(harness):
    harness.Send(_Robot(100))
    harness.transport.Receive(1.0)
    harness.Send(_Robot(100 + 2 ** 31))
    assert harness.transport.Receive(0.05) is None
    # The genuine sequence goes on as if nothing happened.
    for seqno in (101, 102):
        harness.Send(_Robot(seqno))
        received = harness.transport.Receive(1.0)
        assert received.seqno == seqno and received.seqno_advance == 1
    counters = harness.Counters()
    assert counters["dropped_seqno_jump"] == 1 and counters["dropped_out_of_order"] == 0


def test_a_sequence_that_continues_from_far_away_is_taken_up(harness):
    # A controller that restarted its counter: the first far datagram is held back, the
    # one that continues it resynchronises the session (one cycle on).
    harness.Send(_Robot(50000))
    harness.transport.Receive(1.0)
    harness.Send(_Robot(0))
    assert harness.transport.Receive(0.05) is None
    harness.Send(_Robot(1))
    received = harness.transport.Receive(1.0)
    assert received.seqno == 1 and received.seqno_advance == 1
    assert harness.Counters()["resynchronised"] == 1


def test_stale_datagrams_in_a_burst_do_not_restart_a_live_session(harness):
    # An independent robot side: three datagrams the robot sent 2 s earlier (seqno
    # 2313-2315, in sequence) replayed in one burst just before the current one (2808),
    # while the session goes on every 4 ms. Taken up as a restarted session, they sent
    # the arm to their 2-s-old reading (14 deg in one cycle). The session's own sequence
    # has not been quiet for RESYNC_QUIET: none is taken up, the live one goes on.
    from drake_pathfollow.egm.udp_transport import RESYNC_QUIET

    for seqno in range(2800, 2808):
        harness.Send(_Robot(seqno))
        assert harness.transport.Receive(1.0).seqno == seqno
        time.sleep(0.004)
    for seqno in (2313, 2314, 2315, 2808):
        harness.Send(_Robot(seqno))
    time.sleep(0.002)
    received = harness.transport.Receive(1.0)
    assert received.seqno == 2808 and received.seqno_advance == 1
    assert received.superseded == 0
    harness.Send(_Robot(2809))
    assert harness.transport.Receive(1.0).seqno == 2809
    counters = harness.Counters()
    assert counters["resynchronised"] == 0 and counters["dropped_seqno_jump"] == 3
    assert RESYNC_QUIET >= 3 * 0.004


def test_a_restarted_sequence_is_taken_up_once_the_old_one_is_quiet(harness):
    # A controller that ends its session and starts a new one: its new sequence (0, 1,
    # ...) is taken up on the datagram that continues it once the old one has been
    # quiet for RESYNC_QUIET; right after the old one, it waits for that.
    from drake_pathfollow.egm.udp_transport import RESYNC_QUIET

    harness.Send(_Robot(700))
    assert harness.transport.Receive(1.0).seqno == 700
    for seqno in (0, 1):
        harness.Send(_Robot(seqno))
    time.sleep(0.001)
    assert harness.transport.Receive(0.0) is None  # 1 continues 0, but too soon
    time.sleep(RESYNC_QUIET)
    harness.Send(_Robot(2))
    received = harness.transport.Receive(1.0)
    assert received.seqno == 2
    assert harness.Counters()["resynchronised"] == 1


def test_a_burst_of_stale_datagrams_after_a_silence_is_no_new_session(harness):
    # The same burst replayed after the session fell quiet (a switch flushing its queue
    # as a link comes back): in sequence, but all at once, it has not gone on for
    # RESYNC_QUIET; the live sequence that follows it continues the session.
    from drake_pathfollow.egm.udp_transport import RESYNC_QUIET

    harness.Send(_Robot(2807))
    assert harness.transport.Receive(1.0).seqno == 2807
    time.sleep(2 * RESYNC_QUIET)
    for seqno in (2313, 2314, 2315, 2316):
        harness.Send(_Robot(seqno))
    time.sleep(0.002)
    assert harness.transport.Receive(0.0) is None
    harness.Send(_Robot(2820))
    received = harness.transport.Receive(1.0)
    assert received.seqno == 2820 and received.seqno_advance == 13
    assert harness.Counters()["resynchronised"] == 0


def test_a_flood_is_drained_in_bounded_slices(harness, monkeypatch):
    # A small bound, so that the flood stays inside the socket's receive buffer (the
    # kernel drops what overflows it, genuine datagrams too: no PC can help that).
    import drake_pathfollow.egm.udp_transport as udp_transport

    monkeypatch.setattr(udp_transport, "MAX_DATAGRAMS_PER_DRAIN", 16)
    flooder = harness.Socket("127.0.0.2")
    n = 100
    for _ in range(n):
        flooder.sendto(b"x" * 64, harness.address)
    harness.Send(_Robot(1))
    received = harness.transport.Receive(2.0)
    assert received is not None and received.seqno == 1
    counters = harness.Counters()
    # Every flood datagram read and dropped, in slices of at most the bound.
    assert counters["dropped_sender"] == n
    assert counters["drain_budget_exhausted"] >= n // 16


def test_a_backlog_longer_than_a_drain_is_read_to_its_newest(harness, monkeypatch):
    # A PC waking from a stall finds the robot's datagrams queued beyond one drain's
    # bound: Receive goes on for DRAINS_AFTER_CUT drains more and returns the newest of
    # them all, the rest superseded (an independent robot side: after a 300 ms stall
    # the first tick acted on a message 129 ms old). Beyond that bound it stops, cut.
    import drake_pathfollow.egm.udp_transport as udp_transport

    monkeypatch.setattr(udp_transport, "MAX_DATAGRAMS_PER_DRAIN", 8)
    harness.Send(_Robot(0))
    harness.transport.Receive(1.0)
    # Each drain takes at most 8 datagrams.
    for seqno in range(1, 31):
        harness.Send(_Robot(seqno))
    time.sleep(0.01)
    received = harness.transport.Receive(1.0)
    assert received.seqno == 30 and not received.cut
    assert received.superseded == 29 and received.seqno_advance == 30
    assert [m.header.seqno for m in received.older] == list(range(1, 30))
    limit = 8 * (1 + udp_transport.DRAINS_AFTER_CUT)
    for seqno in range(31, 31 + limit + 5):
        harness.Send(_Robot(seqno))
    time.sleep(0.01)
    received = harness.transport.Receive(1.0)
    assert received.seqno == 30 + limit and received.cut


@pytest.mark.parametrize("host", ["", "0.0.0.0", "0", "0.0", "0x0", "::", "::0",
                                  "0:0:0:0:0:0:0:0", "::ffff:0.0.0.0"])
def test_every_spelling_of_all_interfaces_is_refused(host):
    with pytest.raises(ValueError, match="every interface"):
        CheckListenHost(host)
    with pytest.raises(ValueError, match="every interface"):
        EgmUdpTransport(listen_host=host, listen_port=0)


def test_a_name_that_does_not_resolve_is_refused():
    with pytest.raises(ValueError, match="does not resolve"):
        EgmUdpTransport(listen_host="no-such-host.invalid", listen_port=0)


def test_without_a_port_another_port_streaming_is_a_competing_sender():
    # An independent robot side: with --controller HOST a second sender on the host
    # streaming beside the robot took the session and was driven; the robot's port was
    # named only after the run. A stray datagram or two is no competitor; a run in
    # sequence is, whether it began before the session was taken or after.
    for before in (0, 2):
        h = Harness(pin=False)
        try:
            second = h.Socket()
            for seqno in range(before):
                h.Send(_Robot(7000 + seqno), from_socket=second)
            for seqno in range(3):
                h.Send(_Robot(seqno))
            assert h.transport.Receive(1.0).sender == h.robot.getsockname()
            assert h.transport.CompetingSender() is None
            for seqno in range(before, 3):
                h.Send(_Robot(7000 + seqno), from_socket=second)
            h.Send(_Robot(3))
            assert h.transport.Receive(1.0).seqno == 3
            assert h.transport.CompetingSender() == second.getsockname()
        finally:
            h.Close()
    # Copies of the session's own datagrams from another port (a duplicating switch,
    # a tap; the fake controller's --second-sender), just before or after each
    # original: no second arm.
    h = Harness(pin=False)
    try:
        second = h.Socket()
        for seqno in range(3):
            h.Send(_Robot(seqno))
        h.transport.Receive(1.0)
        for seqno in range(3, 9):
            h.Send(_Robot(seqno), from_socket=second)
            h.Send(_Robot(seqno))
            h.transport.Receive(1.0)
        for seqno in range(9, 12):
            h.Send(_Robot(seqno))
            h.Send(_Robot(seqno), from_socket=second)
            h.transport.Receive(1.0)
        assert h.transport.CompetingSender() is None
        assert h.Counters()["dropped_other_port"] == 9
    finally:
        h.Close()
    # With the port given, other ports are dropped only.
    h = Harness()
    try:
        second = h.Socket()
        h.Send(_Robot(1))
        h.transport.Receive(1.0)
        for seqno in range(3):
            h.Send(_Robot(7000 + seqno), from_socket=second)
        h.Send(_Robot(2))
        assert h.transport.Receive(1.0).seqno == 2
        assert h.transport.CompetingSender() is None
    finally:
        h.Close()


def test_a_datagram_says_how_long_it_waited_in_the_socket(harness):
    # An independent robot side counted 1-4 points more late answers than the PC, whose
    # answer times began when it read the datagram, not when the datagram arrived.
    # Each datagram sent, then left in the socket for 50 ms: the time it waited there
    # is at most the time from the send to the read. At least the sleep, unless the
    # loopback's delivery itself was deferred (a loaded machine runs it late, in
    # ksoftirqd: a CI run measured 0.1 ms once); of three tries, one is not deferred.
    waited = []
    for seqno in (1, 2, 3):
        sent = time.monotonic()
        harness.Send(_Robot(seqno))
        time.sleep(0.05)
        received = harness.transport.Receive(1.0)
        if not harness.transport._stamped:
            pytest.skip("this socket gives no kernel receive timestamps")
        assert 0.0 <= received.queued <= time.monotonic() - sent + 1e-3, received.queued
        waited.append(received.queued)
    assert max(waited) >= 0.05, waited
    harness.Send(_Robot(4))
    assert harness.transport.Receive(1.0).queued < 0.5


def test_host_port_parsing():
    assert ParseHostPort("10.0.0.5:6511", port_required=True) == ("10.0.0.5", 6511)
    assert ParseHostPort("[fe80::1]:6510", port_required=True) == ("fe80::1", 6510)
    assert ParseHostPort("10.0.0.5", port_required=False) == ("10.0.0.5", 0)
    assert ParseHostPort("fe80::1", port_required=False) == ("fe80::1", 0)
    assert ParseHostPort("127.0.0.1:0", port_required=True) == ("127.0.0.1", 0)
    for text in ("10.0.0.5", ":6510", "host:99999", "host:x", "[::1"):
        with pytest.raises(ValueError):
            ParseHostPort(text, port_required=True)


def test_close_releases_the_port():
    transport = EgmUdpTransport(listen_host="127.0.0.1", listen_port=0)
    port = transport.local_address()[1]
    transport.Close()
    again = EgmUdpTransport(listen_host="127.0.0.1", listen_port=port)
    again.Close()
