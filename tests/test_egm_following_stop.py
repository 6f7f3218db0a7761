"""A following error's stop against the lockstep robot of test_run_end_on_robot: the
command is braked where it is (never sent to the reading, which may be what drifted),
and the PC goes on reading and answering until the arm's readings have settled, for up
to SETTLE_WAIT, and says where the arm was. An independent robot side that clamped one
joint's speed got a stop that went silent at once, saying "the arm is brought to rest",
with the arm 6.6 deg short of the held command and still moving there at 3 deg/s."""

import math
import re

import numpy as np
import pytest

from drake_pathfollow.egm.supervisor import SETTLE_WAIT, RunAborted
from test_egm_station import Q0
from test_run_end_on_robot import PERIOD, EgmStationOnARamp, LagRobot

SPEED = 0.3  # rad/s, the ramp on every joint
CAP = 0.05  # rad/s, the fastest joint 3 of the arm moves
JOINT = 2


def _CappedArm(robot):
    cap = np.full(6, 10.0)
    cap[JOINT] = CAP
    return cap


def _RunToTheStop(robot):
    """Runs the EGM station on the ramp against ``robot`` until it stops; (the
    RunAborted, the robot's time of the first answer at rest, and of its last answer,
    s: its cycles counted)."""
    handle, simulator = EgmStationOnARamp(np.full(6, SPEED))
    try:
        robot.Start(handle._transport.local_address())
        stepper, _ = handle.Connect(simulator, connect_timeout=2.0,
                                    stop_requested=lambda: None, say=lambda line: None)
        simulator.Initialize()
        with pytest.raises(RunAborted) as error:
            stepper.AdvanceTo(6.0)
    finally:
        robot.Close()
        handle.Close()
    moving = [seqno for seqno, velocity in robot.answers if np.any(velocity)]
    return error.value, (moving[-1] + 1) * PERIOD, robot.answers[-1][0] * PERIOD


def test_a_following_stop_answers_and_says_an_arm_still_moving_to_its_command():
    robot = LagRobot(Q0, noise=0.0, speed_cap=_CappedArm)
    error, at_rest, last = _RunToTheStop(robot)
    text = str(error)
    assert f"joint {JOINT + 1} is" in text and "from the commanded position" in text
    assert "the arm's readings still moved" in text, text
    # The capped joint has the following bound (5 deg plus its speed times 0.1 s) and
    # more to go at CAP: more than SETTLE_WAIT of motion, so it is still moving.
    bound = math.radians(5.0) + SPEED * 0.1
    assert bound / CAP > 2 * SETTLE_WAIT
    assert f"joint {JOINT + 1} at {math.degrees(CAP):.3g} deg/s" in text, text
    # Answered for SETTLE_WAIT once the command was at rest, not silent at once.
    assert SETTLE_WAIT <= last - at_rest <= SETTLE_WAIT + 0.1
    # The command stayed where it was braked: the last answer is the first at rest's,
    # the capped arm short of it by the bound less what it covered meanwhile.
    answers = np.asarray(robot.positions)
    first_at_rest = len(robot.answers) - sum(
        1 for _, velocity in robot.answers if not np.any(velocity))
    assert np.array_equal(answers[-1], answers[first_at_rest])
    short = answers[-1][JOINT] - robot.q[JOINT]
    assert short > bound - CAP * (last - at_rest + 0.2)
    # ... and said, from the last reading (a cycle or two before the robot's last q).
    said = float(re.search(rf"joint {JOINT + 1} ([0-9.]+) deg from the command",
                           text).group(1))
    assert said == pytest.approx(math.degrees(short), abs=math.degrees(3 * CAP * PERIOD))


def test_a_following_stop_waits_for_an_arm_that_catches_up_and_says_it_settled():
    # The arm lags at CAP until the command comes to rest, then follows it freely.
    def cap_until_rest(robot):
        if robot.answers and not np.any(robot.answers[-1][1]):
            return None
        return _CappedArm(robot)

    robot = LagRobot(Q0, noise=0.0, speed_cap=cap_until_rest)
    error, at_rest, last = _RunToTheStop(robot)
    text = str(error)
    assert "the arm's readings settled" in text, text
    assert last - at_rest < 0.5 * SETTLE_WAIT
    # The arm is at the held command: the PC answered until it was there.
    assert np.max(np.abs(robot.q - np.asarray(robot.positions[-1]))) < 1e-3
