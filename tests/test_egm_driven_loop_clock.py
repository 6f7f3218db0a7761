"""EgmDrivenLoop's robot clock and its counts, against a scripted robot on a clock the
test sets (every datagram's arrival time is what the test says): a tm advance is taken
only as far as the seqnos and the arrival interval bear it out; the robot's own long
cycles are not lost cycles nor cycles the PC left unanswered; refused datagrams are
named, never taken for silence; utilizationRate is tracked and reported."""

import select
import time

import math

import numpy as np
import pytest

from drake_pathfollow.cli import PrintSummary
from drake_pathfollow.egm.driven_loop import RunAborted
from drake_pathfollow.egm.messages import EgmSensor, MakeEgmRobot, ParseEgmSensor
from drake_pathfollow.egm.supervisor import SupervisorReason, SupervisorState
from drake_pathfollow.station.egm_station import SetEgmStationInitialPositions
from drake_pathfollow.station.egm_station_handle import LoopMetrics

from test_egm_station import Q0, T, DrivenStation

# Where the test's clock starts (s): any value; arrivals are offsets from it.
T0 = 100.0
UNDECODABLE = "undecodable: not an EgmRobot with six feedback joints"


class Clock:
    """Wall time as the test sets it."""

    def __init__(self):
        self.now = T0

    def __call__(self):
        return self.now


class Cell(DrivenStation):
    """DrivenStation on a clock the test sets: each datagram arrives at the time the test
    says (``clock`` None: the real clock)."""

    def __init__(self, v, *, clock="fake", **config):
        self.clock = Clock() if clock == "fake" else time.monotonic
        super().__init__(v, clock=self.clock, **config)
        self.source = self.station.GetSubsystemByName("egm_tick_source")
        self.supervisor = self.station.GetSubsystemByName("egm_supervisor")

    def Send(self, seqno, tm_ms, *, joints=6, utilization=0.0):
        q = np.concatenate([Q0, np.zeros(max(0, joints - 6))])[:joints]
        self.robot.socket.sendto(MakeEgmRobot(
            seqno=seqno, tm_ms=tm_ms, position=q,
            utilization=utilization).SerializeToString(), self.robot.address)
        # Until it is there: the loop's wait is on the test's clock, not the socket's.
        select.select([self.transport.fileno()], [], [], 1.0)

    def Answer(self):
        message = EgmSensor()
        message.ParseFromString(self.robot.socket.recvfrom(4096)[0])
        return ParseEgmSensor(message)

    def Start(self, **message):
        self.Send(0, 0, **message)
        status = self.loop.WaitForFirstMessage(2.0)
        SetEgmStationInitialPositions(self.station, self.simulator.get_mutable_context(),
                                      status.position)
        self.simulator.Initialize()
        self.loop.Step()
        return self.Answer()

    def At(self, t, seqno, tm_ms, **message):
        """The robot's datagram arriving at T0 + t; the loop's tick on it; its answer."""
        self.clock.now = T0 + t
        self.Send(seqno, tm_ms, **message)
        self.loop.Step()
        return self.Answer()

    def Tick(self):
        return self.source.Record(self.source.GetMyContextFromRoot(
            self.simulator.get_context()))

    def Supervisor(self):
        context = self.supervisor.GetMyContextFromRoot(self.simulator.get_context())
        return self.supervisor.State(context), self.supervisor.Reason(context)


def _Steady(cell, n, *, period_ms=4, **message):
    """n messages after the first, one every period_ms, tm and seqno in step; the
    newest (t s, seqno, tm ms)."""
    for k in range(1, n + 1):
        cell.At(k * period_ms * 1e-3, k, k * period_ms, **message)
    return n * period_ms * 1e-3, n, n * period_ms


@pytest.mark.parametrize("jump_ms", [36, 900])
def test_a_forward_jump_of_tm_is_taken_only_as_far_as_seqno_and_interval_say(jump_ms):
    v = np.full(6, 0.1)
    cell = Cell(v)
    try:
        cell.Start()
        t, seqno, tm = _Steady(cell, 5)
        previous = cell.At(t + 0.004, seqno + 1, tm + 4)
        # tm says jump_ms/4 cycles; the seqno one and the interval (3.9 ms)
        # max(1, round(3.9 / 4)) = 1.
        answer = cell.At(t + 0.0079, seqno + 2, tm + 4 + jump_ms)
        tick = cell.Tick()
        bound = 1
        assert tick.cycles == bound
        assert tick.missed == 0
        assert cell.loop.counts["tm_disagreements"] == 1
        # The position step is the ramp over the cycles taken (the supervisor's step
        # clamp is its speed limit times them): at most the bound's (plus the round-off
        # of degrees on the wire).
        step = np.abs(answer.position - previous.position)
        assert np.all(step <= bound * T * np.abs(v) + 1e-12)
        # Nobody is blamed: the PC did not fall behind.
        assert cell.Supervisor() == (SupervisorState.kOk, SupervisorReason.kNone)
        assert cell.loop.counts["missed_in_a_row_max"] == 0
        assert cell.loop.counts["lost_cycles"] == 0
        # From the new tm on, the robot's clock is followed again, one cycle a message.
        cell.At(t + 0.0119, seqno + 3, tm + 8 + jump_ms)
        assert cell.Tick().cycles == 1
        assert cell.loop.counts["tm_disagreements"] == 1
    finally:
        cell.Close()


def test_a_robot_clock_that_runs_fast_does_not_speed_the_arm_up():
    # tm +8 ms on every message 4 ms apart, seqno +1: a clock running at twice the rate.
    # Each message is one cycle (seqno and arrival), so each answer steps speedRef × T
    # (an arm twice as fast as its speed references before: a +1 cycle of slack for the
    # arrivals' jitter let every message count two).
    v = np.full(6, 0.1)
    cell = Cell(v)
    try:
        cell.Start()
        t, seqno, tm = _Steady(cell, 3)
        previous = None
        for k in range(1, 11):
            answer = cell.At(t + 0.004 * k, seqno + k, tm + 8 * k)
            assert cell.Tick().cycles == 1
            if previous is not None:
                np.testing.assert_allclose(answer.position - previous.position,
                                           answer.velocity * T, rtol=1e-9, atol=1e-12)
            previous = answer
        assert cell.loop.counts["tm_disagreements"] == 10
    finally:
        cell.Close()


def test_the_robots_own_long_cycles_are_neither_lost_nor_unanswered():
    v = np.full(6, 0.01)
    # Two unanswered cycles in a row would hold: a robot cycle of 12 ms must not.
    cell = Cell(v, max_missed_cycles=2)
    try:
        cell.Start()
        t, seqno, tm = _Steady(cell, 3)
        for k in range(1, 11):
            # The robot's cycle took 12 ms (tm and the arrival agree), seqno in step.
            cell.At(t + 0.012 * k, seqno + k, tm + 12 * k)
            tick = cell.Tick()
            assert (tick.cycles, tick.missed) == (3, 0)
        counts = cell.loop.counts
        assert counts["lost_cycles"] == 0
        assert counts["robot_late_cycles"] == 10 * 2
        assert counts["missed_in_a_row_max"] == 0
        assert cell.Supervisor() == (SupervisorState.kOk, SupervisorReason.kNone)
        t, seqno, tm = t + 0.12, seqno + 10, tm + 120
        # One datagram lost (seqno + 2 over two cycles): one lost, one unanswered.
        cell.At(t + 0.008, seqno + 2, tm + 8)
        tick = cell.Tick()
        assert (tick.cycles, tick.missed) == (2, 1)
        assert (counts["lost_cycles"], counts["robot_late_cycles"]) == (1, 20)
        # A seqno that skips ahead while tm and the arrival say one cycle: nothing was
        # lost, nothing left unanswered.
        cell.At(t + 0.012, seqno + 2 + 40, tm + 12)
        tick = cell.Tick()
        assert (tick.cycles, tick.missed) == (1, 0)
        assert counts["lost_cycles"] == 1
        assert cell.Supervisor() == (SupervisorState.kOk, SupervisorReason.kNone)
    finally:
        cell.Close()


def test_no_first_message_names_why_the_datagrams_were_refused():
    cell = Cell(np.zeros(6), clock=None)
    try:
        for seqno in range(3):
            cell.Send(seqno, 4 * seqno, joints=7)
        with pytest.raises(TimeoutError, match=(
                r"3 datagrams received, 3 refused: 3 " + UNDECODABLE)):
            cell.loop.WaitForFirstMessage(0.2)
    finally:
        cell.Close()


@pytest.mark.parametrize("resume_after_silence, refusing, reason", [
    # Longer than abort_timeout (1 s): the run ends on the silence.
    (True, 1.2, SupervisorReason.kSilenceAbort),
    # An outage (60 ms and more), then messages again, which may not resume.
    (False, 0.2, SupervisorReason.kNoResume)])
def test_a_stop_on_silence_says_the_datagrams_that_came_and_were_refused(
        resume_after_silence, refusing, reason):
    cell = Cell(np.full(6, 0.01), resume_after_silence=resume_after_silence)
    try:
        cell.Start()
        t, seqno, tm = _Steady(cell, 3)
        refused = 0
        with pytest.raises(RunAborted) as aborted:
            for k in range(1, 400):
                # Seven joints for a while, then six again.
                good = k * 0.004 > refusing
                cell.clock.now = T0 + t + k * 0.004
                cell.Send(seqno + k, tm + 4 * k, joints=6 if good else 7)
                refused += not good
                cell.loop.Step()
        assert cell.Supervisor() == (SupervisorState.kStopped, reason)
        assert (f"; meanwhile {refused} datagrams arrived and were refused: {refused} "
                f"{UNDECODABLE}") in str(aborted.value)
    finally:
        cell.Close()


def test_utilization_is_tracked_and_reported(capsys):
    cell = Cell(np.full(6, 0.01))
    try:
        cell.Start(utilization=40.0)
        # Two NaNs (an independent robot side sent 250 of them, silently ignored).
        for k, utilization in enumerate([50.0, 150.0, 150.0, 120.0, 80.0, 100.0,
                                         math.nan, math.nan], 1):
            cell.At(0.004 * k, k, 4 * k, utilization=utilization)
        stats = cell.loop.Stats()
        assert stats["utilization_max_percent"] == 150.0
        # Above 100 %: 150, 150, 120 (100 % itself is the robot at its limit).
        assert stats["utilization_over_100_cycles"] == 3
        assert stats["utilization_not_finite_cycles"] == 2
        metrics = LoopMetrics(cell.loop)
        assert metrics["egm_utilization_max_percent"] == 150.0
        assert metrics["egm_utilization_over_100_cycles"] == 3
    finally:
        cell.Close()
    metrics.update(path_completed=True, realtime_factor=1.0)
    PrintSummary(metrics, [])
    out = capsys.readouterr().out
    egm_line = next(line for line in out.splitlines() if line.startswith("  EGM:"))
    assert "utilization max 150 %" in egm_line
    assert ("the references asked more than the robot can do for 3 cycles"
            in out)
    assert "utilizationRate was not a finite number in 2 messages" in out
