"""What the robot's state fields (motorState, mciState, rapidExecState) say is named as
received: a robot that leaves them out is not announced as running them (the PC cannot
see a stop by them), and a state received as *_UNDEFINED is named so, not as off."""

import select

import numpy as np
import pytest

from drake_pathfollow.egm.driven_loop import RunAborted
from drake_pathfollow.egm.messages import MakeEgmRobot, ParseEgmRobot
from drake_pathfollow.egm.readiness import (
    ROBOT_READY, CheckRobotReady, DescribeRobotReady, RobotNotReadyReasons)

from test_egm_driven_loop_clock import T0, Cell
from test_egm_station import Q0, T

STATES = ("motorState", "mciState", "rapidExecState")
# Part of the ready line for a state left out: the stop by it the PC cannot see.
UNSEEN = {"motorState": "the motors going off", "mciState": "EGM motion stopping",
          "rapidExecState": "the RAPID program stopping"}


def Message(seqno, *, cleared=(), undefined=(), position=Q0):
    message = MakeEgmRobot(seqno=seqno, tm_ms=4 * seqno, position=position)
    for field in cleared:
        message.ClearField(field)
    for field in undefined:
        getattr(message, field).state = 0  # *_UNDEFINED
    return message


def SendRaw(cell, message):
    cell.robot.socket.sendto(message.SerializeToString(), cell.robot.address)
    select.select([cell.transport.fileno()], [], [], 1.0)


@pytest.mark.parametrize("cleared", [("rapidExecState",), ("mciState", "motorState"),
                                     STATES])
def test_a_robot_that_does_not_report_its_states_is_not_announced_as_running_them(
        cleared):
    status = ParseEgmRobot(Message(3, cleared=cleared))
    CheckRobotReady(status)  # ready: nothing it reports keeps it from moving
    line = DescribeRobotReady(status)
    assert line != ROBOT_READY
    for field in STATES:
        assert (field in line) == (field in cleared), line
    assert "not reported" in line
    for field in cleared:
        assert UNSEEN[field] in line
    assert "only the following-error and frozen-feedback checks" in line
    assert DescribeRobotReady(ParseEgmRobot(Message(3))) == ROBOT_READY


def test_the_loop_says_which_states_the_robot_did_not_report():
    cell = Cell(np.zeros(6))
    try:
        SendRaw(cell, Message(0, cleared=STATES))
        cell.loop.WaitForFirstMessage(2.0)
        line = cell.loop.DescribeReady()
    finally:
        cell.Close()
    assert line.startswith("robot ready by its feedback alone: motorState, "
                           "rapidExecState and mciState not reported"), line


@pytest.mark.parametrize("field, named, not_named", [
    ("motorState", "motors are not on (motorState MOTORS_UNDEFINED)", "MOTORS_OFF"),
    ("rapidExecState", "the RAPID program is not running (rapidExecState "
     "RAPID_UNDEFINED)", "RAPID_STOPPED"),
    ("mciState", "EGM motion is not running (mciState MCI_UNDEFINED", "MCI_STOPPED")])
def test_an_undefined_state_is_named_as_received(field, named, not_named):
    with pytest.raises(RuntimeError) as raised:
        CheckRobotReady(ParseEgmRobot(Message(3, undefined=(field,))))
    assert named in str(raised.value)
    assert not_named not in str(raised.value)
    cell = Cell(np.zeros(6))
    try:
        SendRaw(cell, Message(0, undefined=(field,)))
        cell.loop.WaitForFirstMessage(2.0)
        text = cell.loop.DescribeNotReady()
    finally:
        cell.Close()
    assert named in text and not_named not in text


def test_flags_alone_do_not_claim_a_value():
    # The flag says not running, not which value came.
    text = "; ".join(RobotNotReadyReasons(motors_on=False, rapid_running=False,
                                          mci_running=False))
    for value in ("MOTORS_OFF", "RAPID_STOPPED", "MCI_STOPPED"):
        assert value not in text
    assert "motorState not MOTORS_ON" in text


def _MidRunStopText(make_message) -> str:
    """The RunAborted text of a run given three sound cycles, then ``make_message(k)``
    (an EgmRobot) each cycle k until it stops."""
    cell = Cell(np.zeros(6))
    try:
        cell.Start()
        for k in range(1, 4):
            cell.At(k * T, k, 4 * k)
        with pytest.raises(RunAborted) as aborted:
            for k in range(4, 40):
                cell.clock.now = T0 + k * T
                SendRaw(cell, make_message(k))
                cell.loop.Step()
    finally:
        cell.Close()
    return str(aborted.value)


def test_a_stop_on_an_undefined_state_mid_run_names_the_value_received():
    text = _MidRunStopText(lambda k: Message(k, undefined=("mciState",)))
    assert "the robot stopped following mid-run" in text
    assert "mciState MCI_UNDEFINED" in text and "MCI_STOPPED" not in text


# --- CollisionInfo ---------------------------------------------------------------------


def test_a_collision_is_read_and_keeps_the_robot_from_starting():
    assert not ParseEgmRobot(Message(3)).collision  # CollisionInfo left out
    clear = MakeEgmRobot(seqno=3, tm_ms=12, position=Q0, collision=False)
    assert clear.HasField("CollisionInfo") and not ParseEgmRobot(clear).collision
    hit = MakeEgmRobot(seqno=3, tm_ms=12, position=Q0, collision=True)
    status = ParseEgmRobot(hit)
    assert status.collision
    with pytest.raises(RuntimeError, match=r"robot not ready .*the controller reports a "
                                           r"collision \(CollisionInfo\.collsionTriggered"):
        CheckRobotReady(status)


def test_a_collision_mid_run_stops_the_run_saying_so():
    # An independent robot side reported collsionTriggered for the rest of the path: the
    # PC followed the whole path and said nothing (and with the arm stopped, ran its
    # command 5.6 deg ahead for 0.74 s before the following error stopped it).
    text = _MidRunStopText(lambda k: MakeEgmRobot(seqno=k, tm_ms=4 * k, position=Q0,
                                                  collision=True))
    assert "the robot stopped following mid-run" in text
    assert "the controller reports a collision (CollisionInfo.collsionTriggered)" in text


def test_a_state_value_egm_proto_does_not_know_is_not_named_undefined():
    # An independent robot side sent mciState 7 (a newer controller's value): proto2
    # keeps it among the unknown fields and reads the enum's first, MCI_UNDEFINED, and
    # the stop named that, a value that was not received.
    from drake_pathfollow.egm.messages import EgmRobot

    message = EgmRobot()
    # Message(3) without its mciState, then field 5 (mciState) holding {state: 7}.
    message.ParseFromString(Message(3, cleared=("mciState",)).SerializeToString()
                            + bytes.fromhex("2a020807"))
    assert message.HasField("mciState") and not message.mciState.HasField("state")
    with pytest.raises(RuntimeError) as raised:
        CheckRobotReady(ParseEgmRobot(message))
    text = str(raised.value)
    assert ("EGM motion is not running (mciState a value this PC's egm.proto does not "
            "know, or none") in text, text
    assert "MCI_UNDEFINED" not in text
