"""The EGM texts and counts QA6_doc found wrong, against ABB's EGM manual (RW7, rev. K):

- a real controller's cycle is 4.032 ms, not 4 ms (p. 17), with header.tm in whole ms:
  with egm_period 0.004 the loop counted two cycles for one message once in 125 (the
  references stepping twice) and called 0.8 % of the cycles the robot's own late ones.
  It now learns the robot's cycle from its tm, counts one cycle a message, and says the
  cycle, how much slow the path runs and what to set (metrics ``egm_robot_cycle_s``);
- a wrong --controller host or port was told to check the RAPID program: it names the
  sender heard and says to check --controller;
- the end-of-run robot-late warning named \\SampleRate, which start-up refuses already;
- the answers' header.seqno skipped with the cycles counted; ABB: one more per message
  sent (p. 36);
- Ctrl-C in the hold at the path's end did not say the path was completed, and Ctrl-C
  while waiting named figures that were not written.
"""

import argparse
import select
import signal
import socket

import numpy as np
import pytest

from drake_pathfollow.egm.fake_controller.cli import (
    AddFakeControllerArguments, ConfigFromArguments)
from drake_pathfollow.egm.driven_loop import RunInterrupted, STOP_HOLD_CYCLES
from drake_pathfollow.egm.fake_controller.controller import FakeController
from drake_pathfollow.egm.messages import EgmRobot, MakeEgmRobot
from drake_pathfollow.models import HomePositions
from drake_pathfollow.runs.run_on_robot import DescribeProgress, RunScenario
from drake_pathfollow.runs.simulate import _CHUNK, SimulationError
from drake_pathfollow.scenario import EgmStation
from drake_pathfollow.station.egm_settings import OpenEgmTransport
from drake_pathfollow.station.egm_station_handle import EgmStationHandle
from drake_pathfollow.station.station_handle import RobotNotReady

from test_egm_driven_loop_clock import Cell
from test_egm_end_to_end import Run as RunWithFakeController
from test_egm_end_to_end import ShortBladeScenario
from test_egm_station import LIMITS
from test_run_end_on_robot import PERIOD, REST_WINDOW, AnswersOnThePath, LagRobot
from test_run_end_on_robot import Run as RunWithLagRobot
from test_run_end_on_robot import ShortScenario

# ABB's real cycle at \SampleRate 4 (EGM manual RW7, p. 17), ms.
REAL_CYCLE_MS = 4.032
# How far the robot's cycle is off egm_period when it is said (the brief's contract:
# ~0.25 %, driven_loop.CYCLE_SAY_TOLERANCE).
CYCLE_SAY_TOLERANCE = 0.0025
# Messages of the scripted robot: 2.4 s of its cycles (the learned cycle is known after
# 1 s, CYCLE_KNOWN_CYCLES).
N = 600


def RealControllerTicks(cell, n, *, skip_at=None, lose_at=None):
    """Plays n messages after the first of a robot at REAL_CYCLE_MS, tm in whole ms
    (ABB's), arriving when sent; at cycle ``skip_at`` it sends nothing (its own late
    cycle: the next message one seqno on, tm two cycles on), at ``lose_at`` the datagram
    is lost (seqno and tm two on). Returns (cycles counted per message, answers)."""
    cycles, answers = [], []
    seqno = 0
    for k in range(1, n + 1):
        if k == skip_at:
            continue
        seqno += 1
        if k == lose_at:
            continue
        answers.append(cell.At(1e-3 * REAL_CYCLE_MS * k, seqno, round(REAL_CYCLE_MS * k)))
        cycles.append(cell.Tick().cycles)
    return cycles, answers


def test_a_real_controllers_cycle_is_counted_one_a_message_and_said():
    # The command at rest: the scripted robot reports one reading throughout.
    cell = Cell(np.zeros(6))
    try:
        cell.Start()
        cycles, answers = RealControllerTicks(cell, N, skip_at=300, lose_at=450)
        counts = dict(cell.loop.counts)
        stats = cell.loop.Stats()
    finally:
        cell.Close()
    # One cycle a message but for the robot's own skipped cycle and the lost datagram,
    # two each (today's count: 2 every 125 messages, 0.8 % robot-late).
    expected = [1] * len(cycles)
    expected[300 - 1] = 2           # the message after the skipped cycle
    expected[450 - 1 - 1] = 2       # after the lost one (the skipped one not sent)
    assert cycles == expected
    assert counts["robot_late_cycles"] == 1
    assert counts["lost_cycles"] == 1
    assert counts["tm_disagreements"] == 0
    # The slope of whole-ms tm over n cycles is within 1.5 / n ms of the cycle (the
    # rounding, at most 0.5 ms, weighted by the least squares' x - x̄ over Sxx).
    assert stats["robot_cycle_s"] == pytest.approx(1e-3 * REAL_CYCLE_MS,
                                                   abs=1e-3 * 1.5 / 290)
    note = stats["robot_cycle_note"]
    assert "the robot's cycle is 4.032 ms" in note, note
    # The diagram steps egm_period a cycle: the path runs 1 - 4 / 4.032 = 0.79 % slow.
    assert "the path runs 0.79 % slow" in note, note
    assert "set egm_period: 0.004032 (and watchdog_timeout: 0.012096)" in note, note
    # ABB: a sensor's seqno one more per message sent, whatever the cycles counted.
    seqnos = [answer.seqno for answer in answers]
    assert seqnos == list(range(seqnos[0], seqnos[0] + len(seqnos)))


def test_a_real_controllers_cycle_as_egm_period_is_not_said():
    cell = Cell(np.zeros(6), egm_period=1e-3 * REAL_CYCLE_MS,
                watchdog_timeout=3e-3 * REAL_CYCLE_MS)
    try:
        cell.Start()
        cycles, _ = RealControllerTicks(cell, N)
        stats = cell.loop.Stats()
    finally:
        cell.Close()
    assert cycles == [1] * N
    assert stats["robot_late_cycles"] == 0
    assert stats["robot_cycle_s"] == pytest.approx(1e-3 * REAL_CYCLE_MS,
                                                   abs=1e-3 * 1.5 / 300)
    assert stats["robot_cycle_note"] == ""


def test_the_robot_late_warning_names_no_sample_rate():
    # Every message 8 ms after the previous, one seqno on: a robot cycle of each two
    # passed without a message (the robot's own: a \SampleRate of 8 is refused at the
    # start, before anything moves, so it cannot be the cause here).
    cell = Cell(np.zeros(6))
    try:
        cell.Start()
        for k in range(1, 21):
            cell.At(0.008 * k, k, 8 * k)
        handle = EgmStationHandle(cell.station, EgmStation(), LIMITS)
        handle._loop, handle._transport = cell.loop, cell.transport
        lines = []
        handle.Finish(None, lines.append)
    finally:
        cell.Close()
    said = [line for line in lines if "robot cycles passed without a message" in line]
    assert len(said) == 1, lines
    assert "SampleRate" not in said[0]
    assert "the controller's own cycles ran long" in said[0]


def _NoFirstMessage(cell, sender_host):
    """The wait's TimeoutError text after three EgmRobot from another port of
    ``sender_host`` (the robot's port is the one the cell's transport is pinned to)."""
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind((sender_host, 0))
    try:
        for seqno in range(3):
            other.sendto(MakeEgmRobot(seqno=seqno, tm_ms=4 * seqno,
                                      position=np.zeros(6)).SerializeToString(),
                         cell.robot.address)
        with pytest.raises(TimeoutError) as timeout:
            cell.loop.WaitForFirstMessage(0.2)
        return str(timeout.value), other.getsockname()
    finally:
        other.close()


def test_datagrams_from_another_port_name_the_sender_and_blame_controller():
    cell = Cell(np.zeros(6), clock=None)
    try:
        # Nothing at all: the robot's side is what to check.
        with pytest.raises(TimeoutError, match="is the RAPID program running EGMRunJoint"):
            cell.loop.WaitForFirstMessage(0.1)
        text, (host, port) = _NoFirstMessage(cell, "127.0.0.1")
    finally:
        cell.Close()
    assert f"datagrams came from {host}:{port} (3): check --controller" in text, text
    assert "RAPID" not in text


def test_datagrams_from_another_host_blame_controller():
    cell = Cell(np.zeros(6), clock=None)
    try:
        text, _ = _NoFirstMessage(cell, "127.0.0.2")
    finally:
        cell.Close()
    assert "3 from a host other than controller_host" in text, text
    assert "check --controller" in text and "RAPID" not in text


def test_a_stop_while_waiting_writes_nothing_and_keeps_the_earlier_outputs(tmp_path):
    # Nothing moved and nothing was logged: the earlier run's outputs stay as they were,
    # as after the connect timeout (new-user audit: they were removed for an empty run's
    # log.csv, log.npz and metrics.json).
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text('{"earlier": true}')
    scenario = ShortScenario()
    transport = OpenEgmTransport(scenario.station)
    with pytest.raises(RunInterrupted) as stopped:
        RunScenario(scenario, out_dir=out, transport=transport,
                    save_figures=False, connect_timeout=5.0,
                    stop_requested=lambda: signal.SIGINT)
    assert "nothing moved" in str(stopped.value)
    assert [p.name for p in out.iterdir()] == ["metrics.json"]
    assert (out / "metrics.json").read_text() == '{"earlier": true}'


def test_a_stop_in_the_final_hold_says_the_path_was_completed(tmp_path):
    robot = LagRobot(HomePositions("irb120"), noise=0.0)
    lines = []
    # As test_run_end_on_robot's stop in the final hold: after the path the answers are
    # at zero speed, the rest check ends within 2 (_CHUNK + REST_WINDOW), 0.2 s later
    # the run holds.
    in_hold = 2 * (_CHUNK + REST_WINDOW) + 0.2

    def StopRequested():
        in_the_hold = (AnswersOnThePath(robot, lines) is not None
                       and robot.ZeroAnswersInARow() * PERIOD > in_hold)
        return signal.SIGINT if in_the_hold else None

    result = RunWithLagRobot(tmp_path, robot, lines, hold_time=3.0,
                             stop_requested=StopRequested)
    assert isinstance(result, SimulationError), result
    assert result.metrics["path_completed"] and result.metrics["interrupted"]
    assert str(result).startswith(
        "the path was completed; the run stopped in the hold at its end at t = "), result
    assert "path completed; interrupted during the hold at its end" in lines, lines
    assert not any(line.startswith("the path got to") for line in lines), lines


def test_progress_of_a_run_stopped_after_its_path():
    assert DescribeProgress({"path_completed": True, "interrupted": True,
                             "final_remaining_m": 0.0, "path_length_m": 0.2}) == (
        "path completed; interrupted during the hold at its end")


# --- against the real-time fake controller at a real controller's cycle -----------------

def _Summary(summary: str, key: str) -> int:
    return int(summary.split(f" {key}=")[1].split()[0])


def _TwoCycleSteps(log, egm_period):
    """Rows of the fake's log whose position reference stepped two of the PC's cycles
    in one of the robot's (a new correction applied on it and on the row before): the
    reference steps v_ref egm_period a cycle the PC counts."""
    q_ref = np.column_stack([log[f"q_ref_{i}"] for i in range(1, 7)])
    v_ref = np.column_stack([log[f"v_ref_{i}"] for i in range(1, 7)])
    applied = log["applied"] > 0.5
    both = applied[1:] & applied[:-1]
    # The fastest joint of each row, where the step is far above the wire's rounding.
    joint = np.argmax(np.abs(v_ref[1:]), axis=1)
    rows = np.arange(len(joint))
    speed = np.abs(v_ref[1:][rows, joint])
    step = np.abs(np.diff(q_ref, axis=0)[rows, joint])
    moving = both & (speed > 0.01)
    return int(np.count_nonzero(moving & (step > 1.5 * speed * egm_period)))


@pytest.mark.parametrize("egm_period, said", [(0.004, True), (0.004032, False)])
def test_a_fake_controller_at_a_real_controllers_cycle(tmp_path, egm_period, said):
    scenario = ShortBladeScenario(egm_period=egm_period, watchdog_timeout=3 * 0.004032)
    lines = []
    result, summary, fake = RunWithFakeController(
        tmp_path, scenario, "--cycle-ms", str(REAL_CYCLE_MS), progress=lines.append)
    assert not isinstance(result, (Exception, RobotNotReady)), result
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    # Each robot-late cycle is a deadline the fake controller itself missed (its tm
    # then steps two cycles over one seqno; a loaded machine makes some): none is the
    # loop's count running ahead of the robot's 4.032 ms (today: 0.8 % of the ticks).
    missed = _Summary(summary, "missed_deadlines")
    assert m["egm_robot_late_cycles"] <= missed, (m["egm_robot_late_cycles"], summary)
    # A reference step of two cycles on the robot's side: each is a cycle the PC
    # answered late (superseded by a newer answer in the fake's drain, or counted late
    # by the PC) or one the fake controller missed; none from a double count.
    two_steps = _TwoCycleSteps(fake.Log(), egm_period)
    assert two_steps <= (_Summary(summary, "superseded") + missed
                         + m["egm_late_cycles"] + m["egm_bunched_cycles"]
                         + m["egm_lost_cycles"]), two_steps
    # Learned from the tm within a quarter of the tolerance it is said at.
    assert m["egm_robot_cycle_s"] == pytest.approx(
        1e-3 * REAL_CYCLE_MS, abs=0.25 * CYCLE_SAY_TOLERANCE * 1e-3 * REAL_CYCLE_MS)
    cycle_lines = [line for line in lines if "the robot's cycle is" in line]
    if said:
        assert "the robot's cycle is 4.032 ms" in m["egm_robot_cycle_note"]
        assert "set egm_period: 0.004032" in m["egm_robot_cycle_note"]
        # Once when it is known, and at the end.
        assert len(cycle_lines) == 2, lines
    else:
        assert m["egm_robot_cycle_note"] == "" and cycle_lines == [], lines


def test_fake_controller_sends_at_a_real_controllers_cycle():
    parser = argparse.ArgumentParser()
    AddFakeControllerArguments(parser)
    pc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pc.bind(("127.0.0.1", 0))
    config = ConfigFromArguments(parser.parse_args([
        "--target", f"127.0.0.1:{pc.getsockname()[1]}", "--cycle-ms", "4.032"]))
    assert (config.period, config.cycle) == (pytest.approx(0.004), pytest.approx(0.004032))
    tm = []
    try:
        # The default 8 ms delay is two cycles of the \SampleRate (4 ms), each 4.032 ms.
        with FakeController(config) as controller:
            assert controller.lag.delay_cycles == 2
            for k in range(250):
                controller.step(k * config.cycle)
                while select.select([pc], [], [], 0.0)[0]:
                    message = EgmRobot()
                    message.ParseFromString(pc.recvfrom(65536)[0])
                    tm.append(message.header.tm)
    finally:
        pc.close()
    # ABB's: header.tm in whole ms of the real cycle, stepping 4, 4, ..., 5.
    assert tm == [round(REAL_CYCLE_MS * k) for k in range(250)]
    assert set(np.diff(tm)) == {4, 5}


# The diagram failing inside a tick (QA6 scale: an OSError out of a system broke the
# tick before the robot was answered; Drake's simulator then refuses to advance, and
# the stop that steps the loop could not run: the arm kept its last moving command).

def test_a_tick_that_raises_leaves_the_command_braked_to_rest_without_the_diagram(
        monkeypatch):
    import test_egm_station
    from test_egm_station import Q0, T, DrivenStation, RampReference

    class FailingRamp(RampReference):
        fail = False

        def _Update(self, context, discrete_state):
            if self.fail:
                raise OSError(28, "No space left on device")
            super()._Update(context, discrete_state)

    monkeypatch.setattr(test_egm_station, "RampReference", FailingRamp)
    v = np.array([0.05, -0.1, 0.2, 0.0, 0.3, -0.4])
    d = DrivenStation(v)
    try:
        answers = [d.Start(Q0)]
        for k in range(1, 40):
            d.robot.Send(k, Q0 + v * k * T)
            d.loop.Step()
            answers.append(d.robot.Answer())
        assert np.allclose(answers[-1].velocity, v)  # moving when it fails
        d.chain.fail = True
        d.robot.Send(40, Q0 + v * 40 * T)
        with pytest.raises(OSError):
            d.loop.Step()
        handle = EgmStationHandle(d.station, EgmStation(), LIMITS)
        handle._loop, handle._transport = d.loop, d.transport
        lines = []
        handle.Finish(OSError(28, "No space left on device"), lines.append)
        # What the robot was told after the failure, to the last answer.
        while True:
            try:
                answers.append(d.robot.Answer())
            except OSError:  # socket.timeout: nothing more
                break
    finally:
        d.robot.socket.close()
    assert any("braked to rest without it" in line for line in lines), lines
    assert not any("could not bring the arm to rest" in line for line in lines), lines
    after = answers[40:]
    # At rest at the end, held there for the loop's hold cycles.
    assert len(after) >= STOP_HOLD_CYCLES + 1
    for answer in after[-STOP_HOLD_CYCLES:]:
        assert not np.any(answer.velocity)
    # Braked from the last command, within the joints' acceleration limits, the
    # position the integral of the speeds sent (never a step).
    previous = answers[39]
    for answer in after:
        dv = np.abs(answer.velocity - previous.velocity)
        assert np.all(dv <= LIMITS.acceleration * T * (1 + 1e-9) + 1e-12), dv
        np.testing.assert_allclose(answer.position,
                                   previous.position + T * answer.velocity, atol=1e-9)
        previous = answer
