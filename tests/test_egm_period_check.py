"""The robot's cycle against egm_period: EgmDrivenLoop measures it from the first
messages' header.tm (RobotPeriod) and stops the run when it is not egm_period; a run
waits for that measurement before anything moves and refuses to move on a mismatch,
naming both periods and what to set; mid-run, a count of cycles that runs ahead of the
robot's clock is a stop, not a counter (QA: a robot sending every 4 ms against
egm_period 8 ms moved the arm at twice its commanded speed while the run said "path
completed"). Against a robot on a clock the test sets, or one played in lockstep: no
real-time pacing to miss on a loaded machine."""

import select

import numpy as np
import pytest

from drake_pathfollow.egm.messages import MakeEgmRobot
from drake_pathfollow.egm.driven_loop import (
    PERIOD_SAMPLES, STOP_HOLD_CYCLES, _TM_LEAD_CYCLES, RunAborted)
from drake_pathfollow.egm.supervisor import SupervisorReason, SupervisorState
from drake_pathfollow.models import HomePositions
from drake_pathfollow.station.station_handle import RobotNotReady

from test_egm_driven_loop_clock import T0, Cell, _Steady
from test_egm_station import LIMITS
from test_run_end_on_robot import PERIOD, RUN_NOISE, LagRobot, Run, ShortScenario

# The ramp chain's joint speed, rad/s: the answers move.
V = 0.05


def _BrakeCycles(period: float) -> int:
    """Robot cycles the supervisor takes to brake V to rest within the acceleration
    limits (the slowest joint), plus the cycle of the stop's own decision."""
    return int(np.ceil(V / (np.min(LIMITS.acceleration) * period))) + 1


def _Stopped(cell, messages, q):
    """Feeds ``messages`` ((t s, seqno, tm ms) each), each reading the previous answer's
    position (a robot that follows: no feedback fault can stop the run), from ``q``
    (rad), until the loop ends the run: (the RunAborted, the answers, how many messages
    it took)."""
    answers = []
    with pytest.raises(RunAborted) as aborted:
        for count, (t, seqno, tm) in enumerate(messages, 1):
            cell.clock.now = T0 + t
            cell.robot.socket.sendto(MakeEgmRobot(
                seqno=seqno, tm_ms=tm, position=q).SerializeToString(),
                cell.robot.address)
            select.select([cell.transport.fileno()], [], [], 1.0)
            cell.loop.Step()
            answers.append(cell.Answer())
            q = answers[-1].position
    return aborted.value, answers, count


def test_a_robot_faster_than_egm_period_is_stopped_once_measured():
    # The robot sends every 4 ms (tm and arrivals agree), the scenario says 8 ms: each
    # message counted one 8 ms cycle ran the arm at twice its speed references.
    cell = Cell(np.full(6, V), egm_period=0.008, watchdog_timeout=0.024)
    try:
        first = cell.Start()
        error, answers, count = _Stopped(
            cell, ((0.004 * k, k, 4 * k) for k in range(1, 400)), first.position)
        assert cell.Supervisor() == (SupervisorState.kStopped,
                                     SupervisorReason.kRobotPeriodMismatch)
    finally:
        cell.Close()
    text = str(error)
    assert "the robot sends every 4 ms" in text, text
    assert "station.egm_period is 8 ms" in text, text
    assert "twice" in text or "2 times" in text, text
    assert "egm_period: 0.004" in text and "\\SampleRate:=8" in text, text
    # Measured over PERIOD_SAMPLES message pairs, then braked to rest and held.
    assert count <= PERIOD_SAMPLES + _BrakeCycles(0.008) + STOP_HOLD_CYCLES
    velocities = np.array([np.abs(a.velocity).max() for a in answers])
    assert not velocities[-STOP_HOLD_CYCLES + 1:].any()
    assert np.all(np.diff(velocities[PERIOD_SAMPLES:]) <= 0)


def test_a_robot_slower_than_egm_period_is_named_with_what_to_set():
    # \SampleRate 12 ms against egm_period 4 ms: the run held nearly every cycle.
    cell = Cell(np.zeros(6))
    try:
        cell.Start()
        assert cell.loop.CheckRobotPeriod() is None
        _Steady(cell, PERIOD_SAMPLES - 1, period_ms=12)
        assert cell.loop.CheckRobotPeriod() is None  # not measured yet
        cell.At(0.012 * PERIOD_SAMPLES, PERIOD_SAMPLES, 12 * PERIOD_SAMPLES)
        text = cell.loop.CheckRobotPeriod()
        assert cell.loop.RobotPeriod() == pytest.approx((0.012, 0.012))
    finally:
        cell.Close()
    assert text.startswith("the robot sends every 12 ms"), text
    assert "station.egm_period is 4 ms" in text, text
    assert "held nearly every cycle" in text, text
    assert "egm_period: 0.012" in text and "watchdog_timeout: 0.036" in text, text
    assert "\\SampleRate:=4" in text, text


def test_a_robot_a_tenth_slower_than_egm_period_is_refused_with_its_cycle():
    # An independent robot side: a controller sending every 4.5 ms (header.tm
    # round(4.5 k): steps of 4 and 5 ms) against egm_period 4.032 ms, 11.6 % slow, was
    # run (judged on its shortest steps, 4 ms), and told to set 0.004153 (the cycle
    # fit's bound). Per whole cycle its steps are 4 and 5 ms, median 4.5: refused, and
    # the cycle to set is the measured one.
    cell = Cell(np.zeros(6), egm_period=0.004032, watchdog_timeout=0.012096)
    try:
        cell.Start()
        for k in range(1, PERIOD_SAMPLES + 1):
            cell.At(4.5e-3 * k, k, int(round(4.5 * k)))
        text = cell.loop.CheckRobotPeriod()
    finally:
        cell.Close()
    assert text.startswith("the robot sends every 4.5 ms"), text
    assert "station.egm_period is 4.032 ms" in text, text
    assert "set egm_period: 0.0045 in the scenario (and watchdog_timeout: 0.0135)" in text
    assert "\\SampleRate:=4 " in text, text


def test_a_matching_robot_with_jitter_and_lost_datagrams_passes():
    # tm in whole ms with send jitter, arrivals jittered by the network, two datagrams
    # lost: the medians over each step's seqno advance are the robot's 4 ms.
    rng = np.random.default_rng(5)
    cell = Cell(np.zeros(6))
    try:
        cell.Start()
        for k in range(1, 4 * PERIOD_SAMPLES):
            if k in (7, 30):
                continue  # lost
            send = 4 * k + rng.uniform(-1.0, 1.0)
            cell.At(1e-3 * (send + rng.uniform(0.0, 1.5)), k, int(round(send)))
        assert cell.loop.CheckRobotPeriod() == ""
        by_tm, by_arrival = cell.loop.RobotPeriod()
        assert by_tm == pytest.approx(0.004, abs=0.5e-3)
        assert cell.Supervisor() == (SupervisorState.kOk, SupervisorReason.kNone)
    finally:
        cell.Close()


def test_a_matching_robot_whose_own_cycles_run_late_passes():
    # A 4 ms controller that misses its deadline on 3 messages in 4 (the fake controller
    # on a loaded CI machine: it skips the missed deadline, tm steps 8 ms with one
    # seqno): the median step is 8 ms, but it still steps 4 ms on the others, which a
    # robot at \SampleRate 8 never does. Not refused (a robot-late cycle is counted).
    cell = Cell(np.zeros(6))
    try:
        cell.Start()
        tm = 0
        for k in range(1, 2 * PERIOD_SAMPLES):
            tm += 4 if k % 4 == 0 else 8
            cell.At(1e-3 * tm, k, tm)
        assert cell.loop.RobotPeriod()[0] == pytest.approx(0.008)
        assert cell.loop.CheckRobotPeriod() == ""
        assert cell.Supervisor() == (SupervisorState.kOk, SupervisorReason.kNone)
    finally:
        cell.Close()


def test_a_count_running_ahead_of_the_robots_clock_mid_run_stops_the_run():
    # The period measured right, then the robot's tm advances 2 ms a message while its
    # messages come every 4 ms: counted one cycle each, the diagram (and the arm) would
    # run at twice the robot's time. A stop once more than _TM_LEAD_CYCLES ahead.
    cell = Cell(np.full(6, V))
    try:
        first = cell.Start()
        q = first.position
        messages = [(0.004 * k, k, 4 * k) for k in range(1, PERIOD_SAMPLES + 6)]
        t, seqno, tm = messages[-1]
        messages += [(t + 0.004 * k, seqno + k, tm + 2 * k) for k in range(1, 400)]
        error, _, count = _Stopped(cell, messages, q)
        count -= PERIOD_SAMPLES + 5
        assert cell.Supervisor() == (SupervisorState.kStopped,
                                     SupervisorReason.kRobotPeriodMismatch)
        assert cell.loop.CheckRobotPeriod() == ""  # measured right before
    finally:
        cell.Close()
    assert "header.tm fell behind the cycles counted" in str(error), error
    # Half a cycle of lead a message: beyond _TM_LEAD_CYCLES within 2 (bound + 1)
    # messages, then the brake and the hold.
    assert count <= 2 * (_TM_LEAD_CYCLES + 1) + _BrakeCycles(0.004) + STOP_HOLD_CYCLES


def test_a_run_refuses_to_move_on_a_robot_whose_cycle_is_not_egm_period(tmp_path):
    # The lockstep robot's header.tm steps 4 ms; the scenario says 8 ms.
    scenario = ShortScenario()
    scenario.station.egm_period = 0.008
    scenario.station.watchdog_timeout = 0.024
    robot = LagRobot(HomePositions("irb120"), noise=RUN_NOISE)
    lines = []
    with pytest.raises(RobotNotReady, match=(
            r"the robot sends every 4 ms \(header.tm steps 4.0 ms.*\), but "
            r"station.egm_period is 8 ms: .*set egm_period: 0.004")):
        Run(tmp_path, robot, lines, scenario)
    assert PERIOD == 0.004
    # Answered (at rest) while measured, and nothing moved.
    assert len(robot.answers) >= PERIOD_SAMPLES
    assert not any(np.any(velocity) for _, velocity in robot.answers)
    assert not any(line.startswith("moving to the start pose") for line in lines), lines
