"""QA8's independent robot side, in lockstep against a scripted robot on a clock the
test sets (no test here runs against the wall clock): datagrams in bunches start a run;
a bad reading or a stop of the robot superseded inside a drain ends the run as it does
as the newest; a header without tm is counted by seqno and said; silences resumed from
and restarted sequences are said when they happen; texts and counters."""

import select

import numpy as np
import pytest

from drake_pathfollow.egm.driven_loop import RunAborted
from drake_pathfollow.egm.messages import MakeEgmRobot
from drake_pathfollow.egm.supervisor import SupervisorReason, SupervisorState

from test_egm_driven_loop_clock import T0, Cell
from test_egm_station import Q0


def _Datagram(seqno, tm_ms, q=Q0, **flags):
    message = MakeEgmRobot(seqno=seqno, tm_ms=tm_ms or 0, position=q, **flags)
    if tm_ms is None:
        message.header.ClearField("tm")
    return message.SerializeToString()


def _Put(cell, *datagrams):
    """Queues datagrams at the PC's socket, all there before the loop reads any."""
    for data in datagrams:
        cell.robot.socket.sendto(data, cell.robot.address)
    select.select([cell.transport.fileno()], [], [], 1.0)


def _Bunches(cell, first_seqno=0, first_tm=0, *, size=3, every=0.012):
    """Makes the robot send a bunch of ``size`` datagrams (seqno and tm in step, 4 ms
    apart) each time the loop asks its transport for one, ``every`` s of the test's
    clock apart: what a robot whose datagrams come in bunches looks like, in
    lockstep."""
    receive = cell.transport.Receive
    bunches = [0]

    def Receive(timeout):
        k = bunches[0]
        bunches[0] += 1
        cell.clock.now = T0 + every * k
        seqno = first_seqno + size * k
        _Put(cell, *(_Datagram(seqno + j, first_tm + 4 * (size * k + j))
                     for j in range(size)))
        return receive(timeout)

    cell.transport.Receive = Receive
    return bunches


# --- 1. bunched datagrams start a run ------------------------------------------------


def test_datagrams_in_bunches_start_a_run():
    # QA8 s_burst3: three datagrams every 12 ms (250 Hz on average, tm and seqno
    # right): every drain skipped two, and the wait discarded them all as a backlog
    # that never emptied until its time-out.
    cell = Cell(np.zeros(6))
    try:
        _Bunches(cell)
        status = cell.loop.WaitForFirstMessage(0.1)
        assert status is not None
        # The first bunch looks like a backlog (three queued) and is dropped; the next
        # continues it as the clock says: it is current.
        assert cell.loop.counts["stale_discarded"] == 3
        assert cell.loop._pending.seqno == 5
    finally:
        cell.Close()


def test_bunches_after_a_stale_backlog_start_on_the_first_bunch_that_continues():
    # e_early_burst2's kind: the robot streamed while the PC planned (the queue's
    # newest seconds old), then bunches. The first bunch is far ahead of the backlog's
    # newest by seqno and tm in no time: the backlog was stale, the bunch not yet known
    # current; the next bunch continues it.
    cell = Cell(np.zeros(6))
    try:
        _Put(cell, *(_Datagram(k, 4 * k) for k in range(40)))
        receive = cell.transport.Receive
        calls = [0]

        def Receive(timeout):
            # The backlog is read first, alone.
            calls[0] += 1
            return (receive if calls[0] == 1 else bunched)(timeout)

        _Bunches(cell, first_seqno=1000, first_tm=4000)
        bunched = cell.transport.Receive
        cell.transport.Receive = Receive
        status = cell.loop.WaitForFirstMessage(0.2)
        assert status is not None
        # The backlog (40) and the first bunch (1000-1002: the sequence starts afresh
        # after a discarded backlog, no jump) dropped, the second bunch taken.
        assert cell.transport.counters()["dropped_seqno_jump"] == 0
        assert cell.transport.counters()["resynchronised"] == 0
        assert cell.loop.counts["stale_discarded"] == 43
        assert cell.loop._pending.seqno == 1005
    finally:
        cell.Close()


def test_a_backlog_is_still_dropped_when_its_next_drain_is_far_ahead():
    # Two drains that skip some and do not continue one another as the clock says (the
    # second's tm 4 s ahead in 8 ms): neither is taken; a single one after is.
    cell = Cell(np.zeros(6))
    try:
        script = [[_Datagram(k, 4 * k) for k in range(10)],
                  [_Datagram(10 + k, 4000 + 4 * k) for k in range(2)],
                  [_Datagram(12, 4008)]]
        receive = cell.transport.Receive

        def Receive(timeout):
            if script:
                cell.clock.now += 0.008
                _Put(cell, *script.pop(0))
            return receive(timeout)

        cell.transport.Receive = Receive
        cell.loop.WaitForFirstMessage(0.5)
        # The second drain continues by seqno (10 after 9) but its tm is 4 s on.
        assert cell.loop.counts["stale_discarded"] == 12
        assert cell.loop._pending.seqno == 12
    finally:
        cell.Close()


# --- 2. a bad reading superseded in a drain is judged --------------------------------


def _Running(cell, n=30):
    cell.Start()
    for k in range(1, n + 1):
        cell.At(k * 4e-3, k, 4 * k)
    assert cell.Supervisor()[0] == SupervisorState.kOk
    return n


def _StepOnADrainOfTwo(cell, **superseded):
    """After _Running, one tick on a drain of two: a message made of ``superseded``
    (_Datagram's arguments), then a sound newest. Returns _Running's n."""
    n = _Running(cell)
    cell.clock.now = T0 + (n + 2) * 4e-3
    _Put(cell, _Datagram(n + 1, 4 * (n + 1), **superseded), _Datagram(n + 2, 4 * (n + 2)))
    cell.loop.Step()
    return n


# A joint that jumped 20 deg for one message, the newest back where it was: the newest
# alone shows nothing, the superseded one is a jump (QA, 2026-12-17).
_JUMPED = dict(q=np.where(np.arange(6) == 1, Q0 + np.deg2rad(20.0), Q0))


@pytest.mark.parametrize("bad, reason", [
    (dict(q=np.where(np.arange(6) == 2, np.nan, Q0)), SupervisorReason.kFeedbackNotFinite),
    (dict(q=np.where(np.arange(6) == 0, np.deg2rad(500.0), Q0)),
     SupervisorReason.kFeedbackOutOfRange),
    (_JUMPED, SupervisorReason.kFeedbackJump),
    (dict(motors_on=False), SupervisorReason.kRobotNotRunning),
    (dict(mci_running=False), SupervisorReason.kRobotNotRunning),
    (dict(rapid_running=False), SupervisorReason.kRobotNotRunning),
])
def test_a_bad_message_superseded_in_a_drain_stops_as_the_newest_would(bad, reason):
    # QA8 h_nan, h_far_outside: one message with a NaN (a joint at 500 deg) read in a
    # drain with a newer one after it was never judged: the run completed "ok".
    cell = Cell(np.zeros(6))
    try:
        n = _StepOnADrainOfTwo(cell, **bad)
        assert cell.Supervisor() == (SupervisorState.kStopped, reason)
        # Counted once: two seqnos, one of them superseded.
        assert cell.loop.counts["late_cycles"] == 1
        assert cell.transport.counters()["accepted"] == n + 3
        with pytest.raises(RunAborted):
            for k in range(n + 3, n + 20):
                cell.At(k * 4e-3, k, 4 * k)
    finally:
        cell.Close()


def test_a_superseded_jump_is_said_with_its_joint_and_bound():
    cell = Cell(np.zeros(6))
    try:
        _StepOnADrainOfTwo(cell, **_JUMPED)
        context = cell.supervisor.GetMyContextFromRoot(cell.simulator.get_context())
        text = cell.supervisor.Describe(context)
        # Joint 2 (1-based), 20 deg from the reading accepted two cycles before.
        assert "joint 2" in text and "jumped by 20" in text, text
    finally:
        cell.Close()


def test_a_superseded_reading_within_its_joints_reach_does_not_stop():
    # 0.1 deg in a cycle, and back, is within every joint's reach at rest: its speed
    # changed at twice its acceleration limit (15 rad/s² for joints 1-3) over two cycles
    # moves it (2 × 15 × 0.008) × 0.004 rad + JUMP_SLACK (2 mrad) = 0.17 deg in one. A
    # backlog of readings within that is no jump (1 deg, 0.017 rad, is: the speed limit
    # alone allowed it until an independent robot side showed the chain chasing it).
    cell = Cell(np.zeros(6))
    try:
        _StepOnADrainOfTwo(cell, q=Q0 + np.deg2rad(0.1))
        assert cell.Supervisor()[0] != SupervisorState.kStopped
    finally:
        cell.Close()


def test_a_superseded_reading_beyond_its_joints_reach_from_rest_stops():
    cell = Cell(np.zeros(6))
    try:
        _StepOnADrainOfTwo(cell, q=Q0 + np.deg2rad(1.0))
        assert cell.Supervisor() == (SupervisorState.kStopped,
                                     SupervisorReason.kFeedbackJump)
    finally:
        cell.Close()


def test_good_messages_superseded_in_a_drain_do_not_stop():
    cell = Cell(np.zeros(6))
    try:
        n = _Running(cell)
        cell.clock.now = T0 + (n + 3) * 4e-3
        _Put(cell, *(_Datagram(n + k, 4 * (n + k)) for k in (1, 2, 3)))
        cell.loop.Step()
        assert cell.Supervisor()[0] != SupervisorState.kStopped
    finally:
        cell.Close()


# --- 3. header.tm absent --------------------------------------------------------------


def _StartWith(cell, data):
    """The run's first message ``data``; its answer."""
    _Put(cell, data)
    status = cell.loop.WaitForFirstMessage(2.0)
    from drake_pathfollow.station.egm_station import SetEgmStationInitialPositions

    SetEgmStationInitialPositions(cell.station, cell.simulator.get_mutable_context(),
                                  status.position)
    cell.simulator.Initialize()
    cell.loop.Step()
    return cell.Answer()


def _At(cell, t, *datagrams):
    """Datagrams arriving at T0 + t (none: a silent cycle), one tick, its answer."""
    cell.clock.now = T0 + t
    if not datagrams:
        # A silent cycle no earlier than it is due (its wake-up is a sum of periods,
        # which rounding may put a hair after T0 + t).
        cell.clock.now = max(cell.clock.now, cell.loop._next_silent_tick or 0.0)
    if datagrams:
        _Put(cell, *datagrams)
    cell.loop.Step()
    return cell.Answer()


def test_a_header_without_tm_is_counted_by_seqno_and_said_once():
    # QA8 f_no_header_tm: every EgmHeader field is optional; such a robot was refused
    # as one whose "header.tm does not advance ... check \SampleRate".
    cell = Cell(np.zeros(6))
    said = []
    cell.loop._say = said.append
    try:
        _StartWith(cell, _Datagram(0, None))
        for k in range(1, 31):
            _At(cell, 4e-3 * k, _Datagram(k, None))
        # A gap of three seqnos: three cycles.
        _At(cell, 4e-3 * 34, _Datagram(34, None))
        assert cell.Tick().cycles == 4
        assert cell.loop.CheckRobotPeriod() == ""
        assert cell.Supervisor()[0] != SupervisorState.kStopped
        assert cell.loop.counts["tm_absent"] is True
        lines = [line for line in said if "no header.tm" in line]
        assert len(lines) == 1 and "counted from header.seqno" in lines[0]
        assert not any("does not advance" in line for line in said)
    finally:
        cell.Close()


def test_a_header_tm_present_and_stuck_still_says_it_does_not_advance():
    cell = Cell(np.zeros(6))
    try:
        _StartWith(cell, _Datagram(0, 7))
        with pytest.raises(RunAborted, match="header.tm does not advance"):
            for k in range(1, 40):
                _At(cell, 4e-3 * k, _Datagram(k, 7))
        assert cell.loop.counts["tm_absent"] is False
    finally:
        cell.Close()


# --- 4. a silence resumed from, a restarted sequence: said when they happen -----------


def test_a_silence_resumed_from_and_a_restarted_sequence_are_said_when_they_happen():
    # QA8 m_new_session: silent 1 s mid-path, then seqno and tm from 0 (a new session),
    # followed with resume_after_silence and not a word said.
    cell = Cell(np.zeros(6), resume_after_silence=True, abort_timeout=2.0)
    said = []
    cell.loop._say = said.append
    first = 10 ** 6
    try:
        _StartWith(cell, _Datagram(first, 40000))
        for k in range(1, 31):
            _At(cell, 4e-3 * k, _Datagram(first + k, 40000 + 4 * k))
        assert not said
        t = 4e-3 * 30
        for k in range(1, 6):  # silent ticks (after watchdog_timeout, 12 ms)
            _At(cell, t + 0.012 + 4e-3 * k)
        # The new session at a controller's pace (4.032 ms): seqno 0 refused as a far
        # jump, and the ones that continue it until it has gone on for RESYNC_QUIET
        # (the third after it).
        for k in range(3):  # (a new sequence's first datagrams are not answered)
            cell.clock.now = T0 + t + 0.2 + 4.032e-3 * k
            _Put(cell, _Datagram(k, 4 * k))
            cell.loop.Step()
        _At(cell, t + 0.2 + 3 * 4.032e-3, _Datagram(3, 12))
        silent = [line for line in said if "was silent" in line]
        restarted = [line for line in said if "restarted its sequence" in line]
        # The silence ends with the datagram taken up; the new sequence's first ones,
        # refused until then, are said among it.
        silent = [line for line in said if "no valid message" in line]
        assert len(silent) == 1 and "0.212 s" in silent[0] and "resumed" in silent[0]
        assert "3 datagrams arrived and were refused" in silent[0]
        assert len(restarted) == 1 and f"seqno 3 after {first + 30}" in restarted[0]
        # Said once each, not on the messages after.
        for k in range(4, 8):
            _At(cell, t + 0.2 + 4e-3 * k, _Datagram(k, 4 * k))
        assert len(said) == 2, said
    finally:
        cell.Close()


def _SessionThenSilence(cell, first):
    """A session long under way (seqnos from ``first``) for 30 cycles, then silent past
    watchdog_timeout for 5 ticks; the time of its last message, s."""
    _StartWith(cell, _Datagram(first, 40000))
    for k in range(1, 31):
        _At(cell, 4e-3 * k, _Datagram(first + k, 40000 + 4 * k))
    t = 4e-3 * 30
    for k in range(1, 6):
        _At(cell, t + 0.012 + 4e-3 * k)
    return t


def _NewSessionGoesOn(cell, t, datagram) -> int:
    """A new session's datagrams 1, 2, ... (``datagram(k)``) arriving every 4.032 ms (a
    controller's cycle) from T0 + t, the loop stepping, until one is taken up (a fresh
    tick); its k."""
    for k in range(1, 20):
        cell.clock.now = T0 + t + 4.032e-3 * k
        _Put(cell, datagram(k))
        for _ in range(100):
            cell.loop.Step()
            if cell.Tick().fresh:
                return k
            if not cell.Tick().silence and not cell.Tick().fresh:
                break
    raise AssertionError("the new session was never taken up")


@pytest.mark.parametrize("moved_deg, stops", [(4.0, True), (0.1, False)])
def test_a_new_session_with_the_arm_moved_ends_with_the_command_where_it_stands(
        moved_deg, stops):
    # Independent robot side: silent 0.3 s, then a new session (seqno and tm from 0)
    # with joint 2 4 deg from where it was (RAPID moved it meanwhile). The PC resumed its
    # held command and pulled the arm back 4 deg (27 mm) at the servo's speed limit.
    # Now the run ends there, the command at the arm's reading at rest; an arm where it
    # was (0.1 deg: within NEW_SESSION_TOLERANCE) is followed on.
    cell = Cell(np.zeros(6), resume_after_silence=True, abort_timeout=2.0)
    first = 10 ** 6  # a session long under way: seqno 0 is then a far jump, not stale
    try:
        t = _SessionThenSilence(cell, first)
        moved = Q0 + np.where(np.arange(6) == 1, np.deg2rad(moved_deg), 0.0)
        # The new session's first datagram, refused until the next continues it: no
        # answer from then on (the held command would be the session's first reference,
        # and pulled the arm back 1 deg on the independent robot side).
        cell.clock.now = T0 + t + 0.3
        _Put(cell, _Datagram(0, 0, q=moved))
        sent = cell.transport.counters()["sent"]
        for k in range(3):
            cell.clock.now = T0 + t + 0.3 + 4e-3 * k
            cell.loop.Step()
        assert cell.transport.counters()["sent"] == sent
        assert cell.loop.counts["answers_withheld"] >= 1
        # The session goes on at its pace; the silent ticks still due come first, one a
        # step; then the new session's, once it has gone on for RESYNC_QUIET.
        _NewSessionGoesOn(cell, t + 0.3, lambda k: _Datagram(k, 4 * k, q=moved))
        assert cell.Tick().fresh and cell.Tick().restarted
        state, reason = cell.Supervisor()
        context = cell.supervisor.GetMyContextFromRoot(cell.simulator.get_context())
        command = cell.supervisor.GetOutputPort("position_command").Eval(context)
        speed = cell.supervisor.GetOutputPort("velocity_command").Eval(context)
        if stops:
            assert (state, reason) == (SupervisorState.kStopped,
                                       SupervisorReason.kMovedInNewSession), (
                cell.supervisor.Describe(context))
            np.testing.assert_allclose(command, moved, atol=1e-12)
            assert not np.any(speed)
            text = cell.supervisor.Describe(context)
            assert ("restarted its EGM session with joint 2 4.000 deg from the last "
                    "command") in text
        else:
            assert state != SupervisorState.kStopped, cell.supervisor.Describe(context)
    finally:
        cell.Close()


def _WithPlanned(seqno, tm_ms, q, planned):
    return MakeEgmRobot(seqno=seqno, tm_ms=tm_ms, position=q,
                        planned=planned).SerializeToString()


def test_a_new_sessions_first_reading_its_planned_joints_contradict_is_not_gone_to():
    # Third independent robot side: a restarted session's first reading 10 deg off on
    # joint 1 (the controller's own planned joints where the arm was) was taken as where
    # the arm stands (kMovedInNewSession), and the command sent it there at 108 deg/s.
    cell = Cell(np.zeros(6), resume_after_silence=True, abort_timeout=2.0)
    first = 10 ** 6
    try:
        t = _SessionThenSilence(cell, first)
        glitch = Q0 + np.where(np.arange(6) == 0, np.deg2rad(10.0), 0.0)
        cell.clock.now = T0 + t + 0.3
        _Put(cell, _WithPlanned(0, 0, glitch, Q0))
        for k in range(3):
            cell.clock.now = T0 + t + 0.3 + 4e-3 * k
            cell.loop.Step()
        k = _NewSessionGoesOn(cell, t + 0.3, lambda k: _WithPlanned(k, 4 * k, glitch, Q0))
        assert cell.Tick().fresh and cell.Tick().restarted
        sent = cell.transport.counters()["sent"]
        state, reason = cell.Supervisor()
        context = cell.supervisor.GetMyContextFromRoot(cell.simulator.get_context())
        assert (state, reason) == (SupervisorState.kStopped,
                                   SupervisorReason.kReadingContradictsPlanned), (
            cell.supervisor.Describe(context))
        text = cell.supervisor.Describe(context)
        assert "reading of joint 1 is 10.000 deg from its own planned position" in text
        # Nothing goes to the robot from then on: the controller holds where it is.
        for k in range(k + 1, k + 7):
            _Put(cell, _WithPlanned(k, 4 * k, glitch, Q0))
            try:
                cell.loop.Step()
            except RuntimeError:
                break
        assert cell.transport.counters()["sent"] == sent
    finally:
        cell.Close()


def test_a_silence_of_refused_datagrams_is_said_as_no_valid_message():
    # Independent robot side: seven-joint datagrams for 0.5 s were said as "the robot
    # was silent ... then its messages resumed", while they kept coming.
    cell = Cell(np.zeros(6), resume_after_silence=True, abort_timeout=2.0)
    said = []
    cell.loop._say = said.append
    try:
        _StartWith(cell, _Datagram(0, 0))
        for k in range(1, 31):
            _At(cell, 4e-3 * k, _Datagram(k, 4 * k))
        t = 4e-3 * 30
        for k in range(1, 40):  # silent ticks, a seven-joint datagram before each
            _Put(cell, _Datagram(30 + k, 4 * (30 + k), q=np.zeros(7)))
            _At(cell, t + 0.012 + 4e-3 * k)
        _At(cell, t + 0.2, _Datagram(70, 280))
        resumed = [line for line in said if "resumed" in line]
        assert len(resumed) == 1, said
        assert resumed[0].startswith("the robot sent no valid message for 0.200 s"), said
        assert "meanwhile 39 datagrams arrived and were refused: 39 undecodable" in (
            resumed[0]), said
    finally:
        cell.Close()


# --- 6. counters: a seqno gap over a silence is lost cycles ---------------------------


def test_datagrams_lost_over_a_silence_are_lost_cycles():
    # QA8: 8 datagrams not sent (a seqno gap of 8, 36 ms) counted no lost cycle, only
    # the 6 silent ticks made meanwhile.
    cell = Cell(np.zeros(6), resume_after_silence=True)
    try:
        cell.Start()
        for k in range(1, 11):
            cell.At(4e-3 * k, k, 4 * k)
        t = 4e-3 * 10
        for k in range(4, 9):
            _At(cell, t + 4e-3 * k)
        assert cell.loop.counts["silent_ticks"] > 0
        _At(cell, t + 0.036, _Datagram(19, 76))
        assert cell.loop.counts["lost_cycles"] == 8
    finally:
        cell.Close()


# --- 5. texts --------------------------------------------------------------------------


# A message without a header, an empty datagram and bytes that are no protobuf were
# all said as "not an EgmRobot with six feedback joints" (an independent robot side).
@pytest.mark.parametrize("shape, named", [
    ("seven", "7 feedback joints (3)"),
    ("cartesian", "no joint feedback, cartesian only: EGMRunPose? (3)"),
    ("headerless", "no header (no seqno to order it by) (3)"),
    ("no_feedback", "no feedBack (3)"),
    ("empty", "empty datagrams (3)"),
    ("garbage", "not an EgmRobot protobuf (3)")])
def test_refused_feedback_says_how_many_joints_it_had(shape, named):
    cell = Cell(np.zeros(6), clock=None)
    try:
        for seqno in range(3):
            message = MakeEgmRobot(seqno=seqno, tm_ms=4 * seqno,
                                   position=np.zeros(7) if shape == "seven" else Q0,
                                   p_WE=np.zeros(3), quaternion_WE=np.array([1.0, 0, 0, 0]))
            if shape == "cartesian":
                message.feedBack.joints.ClearField("joints")
            if shape == "headerless":
                message.ClearField("header")
            if shape == "no_feedback":
                message.ClearField("feedBack")
            data = message.SerializeToString()
            if shape == "empty":
                data = b""
            if shape == "garbage":
                data = b"\xff\xff\xff\xff"
            _Put(cell, data)
        with pytest.raises(TimeoutError) as error:
            cell.loop.WaitForFirstMessage(0.2)
        assert named in str(error.value)
    finally:
        cell.Close()


def test_the_pin_hint_only_when_the_controller_port_was_not_given():
    import socket

    from drake_pathfollow.egm.udp_transport import EgmUdpTransport

    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    try:
        for port_given in (True, False):
            robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            robot.bind(("127.0.0.1", 0))
            transport = EgmUdpTransport(
                listen_port=0,
                controller_port=robot.getsockname()[1] if port_given else 0)
            try:
                for seqno in range(4):
                    robot.sendto(_Datagram(seqno, 4 * seqno), transport.local_address())
                assert transport.Receive(1.0) is not None
                other.sendto(_Datagram(9, 36), transport.local_address())
                select.select([transport.fileno()], [], [], 1.0)
                transport.Receive(0.05)
                text = transport.DescribeOtherPorts()
                assert "dropped datagrams from other ports" in text
                assert ("give --controller" in text) is (not port_given)
            finally:
                transport.Close()
                robot.close()
    finally:
        other.close()


def test_malformed_drops_are_said_in_one_line_with_counts():
    from drake_pathfollow.egm.driven_loop import DescribeMalformedDrops
    from drake_pathfollow.egm.messages import egm_pb2

    cell = Cell(np.zeros(6))
    try:
        assert DescribeMalformedDrops(cell.transport) == ""
        big = MakeEgmRobot(seqno=1, tm_ms=4, position=Q0)
        big.feedBack.externalJoints.joints.extend([1.0] * 2000)
        wrong = MakeEgmRobot(seqno=2, tm_ms=8, position=Q0)
        wrong.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
        _Put(cell, big.SerializeToString(), b"\xff\xfe garbage", b"\xff\xfe more",
             wrong.SerializeToString())
        cell.transport.Receive(0.05)
        line = DescribeMalformedDrops(cell.transport)
        assert line.startswith("dropped 4 datagrams")
        assert "1 larger than max_datagram_bytes" in line
        assert "2 undecodable" in line
        assert "1 of message type MSGTYPE_CORRECTION" in line
    finally:
        cell.Close()


def test_a_4032_us_cycle_is_learned_when_the_pc_reads_in_backlogs():
    # QA8 b_4032_default: ABB's 4.032 ms against egm_period 4 ms, a loaded PC reading
    # 6-10 datagrams a drain: egm_robot_cycle_s null after 543 ticks, and the count's
    # cycles ahead blamed on "the controller's own cycles ran long".
    cell = Cell(np.zeros(6), max_missed_cycles=1000)
    cycle_ms = 4.032
    try:
        cell.Start()
        seqno = 0
        rng = np.random.default_rng(8)
        while seqno < 2500:
            n = int(rng.integers(5, 11))
            batch = [_Datagram(s, int(cycle_ms * s)) for s in range(seqno + 1, seqno + n + 1)]
            seqno += n
            _At(cell, 1e-3 * cycle_ms * seqno, *batch)
        assert cell.loop.RobotCycle() == pytest.approx(cycle_ms * 1e-3, abs=2e-6)
        assert "set egm_period: 0.004032" in cell.loop.DescribeRobotCycle()
    finally:
        cell.Close()


# --- 5(d). a robot ending EGM after the path: not "mid-run" in the metrics -----------


def test_the_robot_ending_egm_after_the_path_is_not_mid_run_in_the_metrics():
    # QA8: the run said the right thing and exited 0, but metrics.json's egm_supervisor
    # said "EGM supervisor stopped: the robot stopped following mid-run: ...".
    from drake_pathfollow.runs.run_on_robot import MarkEndedByRobot

    line = ("the robot ended EGM at t = 9.000 s, after the path was done (the RAPID "
            "program is not running): the run ends there")
    metrics = {"egm_supervisor": "EGM supervisor stopped: the robot stopped following "
               "mid-run: the RAPID program is not running"}
    MarkEndedByRobot(metrics, line)
    assert metrics["egm_ended_by_robot"] == line
    assert "mid-run" not in metrics["egm_supervisor"]
    assert "after the path was done" in metrics["egm_supervisor"]
    # A stop mid-run keeps the supervisor's line.
    metrics = {"egm_supervisor": "EGM supervisor stopped: the robot stopped following "
               "mid-run: motors are off"}
    MarkEndedByRobot(metrics, None)
    assert metrics["egm_ended_by_robot"] is None and "mid-run" in metrics["egm_supervisor"]
    MarkEndedByRobot(None, line)  # no station metrics: nothing to mark


# --- 7. an approach held again and again because the PC fell behind -------------------


class _Context:
    def __init__(self):
        self.t = 0.0

    def get_time(self):
        return self.t


class _Simulator:
    def __init__(self):
        self.context = _Context()

    def get_mutable_context(self):
        return self.context

    def AdvanceTo(self, t):
        self.context.t = t


class _Move:
    """A joint move that a hold of the station pauses every 0.1 s and that never ends."""

    def GetMyContextFromRoot(self, context):
        return context

    def EndTime(self, context):
        return 1e9

    def IsHeld(self, context):
        return True

    def HoldCount(self, context):
        return int(context.t / 0.1)


class _Port:
    def Eval(self, context):
        return [float(SupervisorState.kHolding)]


class _Station:
    def GetOutputPort(self, name):
        return _Port()

    def GetMyContextFromRoot(self, context):
        return context


class _Handle:
    def __init__(self, behind):
        self.behind = behind

    def DescribeHold(self, context):
        return ("EGM supervisor holding: the PC left 14 robot cycles in a row unanswered "
                "(it fell behind)")

    def HeldBecausePcFellBehind(self, context):
        return self.behind


@pytest.mark.parametrize("behind", [True, False])
def test_an_approach_that_the_pc_falling_behind_kept_holding_says_so_and_what_to_do(
        behind):
    # QA8 item 3: "the move to the start pose did not end within 14.4 s (planned
    # 3.14 s; the station held the arm 44-111 times)", the cause only in the per-hold
    # lines.
    import types

    from drake_pathfollow.runs.run_on_robot import MoveToStart

    built = types.SimpleNamespace(joint_move=_Move(), station=_Station(),
                                  station_handle=_Handle(behind))
    said = []
    with pytest.raises(RuntimeError) as error:
        MoveToStart(built, _Simulator(), planned=0.1, say=said.append)
    text = str(error.value)
    assert "did not end within" in text
    if behind:
        assert "of them because the PC fell behind" in text
        assert "max_missed_cycles" in text and "less loaded PC" in text
    else:
        assert "fell behind" not in text


def test_robot_late_cycles_of_a_4032_us_cycle_are_not_blamed_on_the_controller():
    # QA8 b_4032_default: "6 robot cycles passed without a message ... the
    # controller's own cycles ran long", where the period was simply 4.032 ms.
    from drake_pathfollow.station.egm_station_handle import RobotLateWarning

    metrics = {"egm_robot_late_cycles": 6, "egm_ticks": 543,
               "egm_robot_cycle_note": "the robot's cycle is 4.032 ms ...; set "
               "egm_period: 0.004032 (and watchdog_timeout: 0.012096) in the scenario"}
    text = RobotLateWarning(metrics)
    assert text and "ran long" not in text and "differs" in text
    metrics["egm_robot_cycle_note"] = ""
    assert "the controller's own cycles ran long" in RobotLateWarning(metrics)
    metrics["egm_robot_late_cycles"] = 0
    assert RobotLateWarning(metrics) == ""
