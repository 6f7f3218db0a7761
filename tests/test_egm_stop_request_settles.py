"""A stop request (a signal, Ctrl-C) against the lockstep robot of test_run_end_on_robot:
the PC goes on reading the robot while its command brakes, and answers until the arm's
readings have settled, not only its command (an independent robot side: the PC answered
five cycles at rest and went silent with the arm still moving at 3.3 deg/s behind its
command, its log frozen at the reading of the signal's instant, and said "the arm was
brought to rest and held"). An arm the controller moves on its own is not waited for
longer than SETTLE_WAIT, and is said."""

import numpy as np
import pytest

import test_run_end_on_robot as lockstep
from drake_pathfollow.egm.driven_loop import RunInterrupted
from drake_pathfollow.egm.supervisor import SETTLE_WAIT, SETTLED_READING_SPEED
from test_egm_station import Q0
from test_run_end_on_robot import EgmStationOnARamp, LagRobot

# A servo this far behind its command (s): at the ramp's speed the arm trails it by
# SPEED · LAG, 0.86 deg, still to cover once the command has stopped.
LAG = 0.05
SPEED = 0.3  # rad/s, every joint


def _StopMidRamp(robot, speed):
    """Runs the EGM station on a ramp at ``speed`` against ``robot`` for 0.4 s, then
    requests a stop; (the RunInterrupted, the station's measured position at the end,
    the robot's time of the stop and of the end, s)."""
    handle, simulator = EgmStationOnARamp(np.full(6, speed))
    try:
        robot.Start(handle._transport.local_address())
        stepper, _ = handle.Connect(simulator, connect_timeout=2.0,
                                    stop_requested=lambda: None, say=lambda line: None)
        simulator.Initialize()
        stepper.AdvanceTo(0.4)
        stopped_at = simulator.get_context().get_time()
        stepper.RequestStop()
        with pytest.raises(RunInterrupted) as error:
            stepper.AdvanceTo(0.4 + 3 * SETTLE_WAIT)
        context = simulator.get_context()
        measured = handle.diagram.GetOutputPort("position_measured").Eval(
            handle.diagram.GetMyContextFromRoot(context)).copy()
        return error.value, measured, stopped_at, context.get_time()
    finally:
        robot.Close()
        handle.Close()


def test_a_stop_request_answers_until_the_lagging_arm_is_at_rest(monkeypatch):
    monkeypatch.setattr(lockstep, "TAU", LAG)
    robot = LagRobot(Q0, noise=0.0)
    error, measured, _, _ = _StopMidRamp(robot, SPEED)
    assert "the arm was brought to rest and held" in str(error)
    last_answer = np.asarray(robot.positions[-1])
    # Settled: the reading's speed below SETTLED_READING_SPEED, so the first-order arm
    # is within SETTLED_READING_SPEED · LAG of the command it follows (and one cycle's
    # step of that, its reading being a cycle old).
    assert np.max(np.abs(robot.q - last_answer)) <= SETTLED_READING_SPEED * LAG * 1.2
    # The trail at the stop was SPEED · LAG: the stop waited for it to be covered.
    assert SPEED * LAG > 10 * SETTLED_READING_SPEED * LAG
    # The station's measured position is a settled reading, within what the settled arm
    # had left to go, not the stop's (SPEED · LAG behind).
    assert np.max(np.abs(measured - robot.q)) <= SETTLED_READING_SPEED * LAG * 1.2


def test_an_arm_that_moves_on_its_own_is_waited_for_at_most_settle_wait():
    # The arm drifts at 3 deg/s whatever it is sent (the controller moves it itself).
    drift = np.deg2rad(3.0)
    robot = LagRobot(Q0, noise=0.0, drift=np.full(6, drift))
    error, measured, stopped_at, ended_at = _StopMidRamp(robot, 0.0)
    text = str(error)
    assert "the arm was brought to rest" not in text
    assert "the arm's command was brought to rest and held: its readings still moved" in text
    assert "at 3 deg/s" in text and f"{SETTLE_WAIT:g} s after the command came to rest" in text
    # The command was at rest at once (the ramp at zero speed): the wait is SETTLE_WAIT
    # and the hold's cycles after it.
    assert SETTLE_WAIT <= ended_at - stopped_at <= SETTLE_WAIT + 0.1
    # Read to the end: the reading of the robot's cycle at the end (its time is the
    # robot's cycles counted), not the one at the stop, drift · SETTLE_WAIT before.
    assert np.max(np.abs(measured - (Q0 + drift * ended_at))) <= 3 * drift * lockstep.PERIOD


def test_a_servo_ringing_at_rest_is_settled_over_a_window():
    # A servo ringing ±0.005 deg at 23 Hz moves at up to 0.013 rad/s between two
    # readings, above SETTLED_READING_SPEED: by two readings it never settled, and the
    # stop waited SETTLE_WAIT and said the arm still moved. Over SETTLE_WINDOW it is at
    # rest.
    amplitude = np.deg2rad(0.005)
    assert 2 * np.pi * 23.0 * amplitude > SETTLED_READING_SPEED
    robot = LagRobot(Q0, noise=0.0, ring=(amplitude, 23.0))
    error, _, stopped_at, ended_at = _StopMidRamp(robot, 0.0)
    assert "the arm was brought to rest and held" in str(error), error
    assert ended_at - stopped_at < 0.5 * SETTLE_WAIT
