"""A joint whose first reading lies just beyond the model's limit (inside
feedback_limit_margin) is refused before anything is answered, naming the joint, its
reading and the limit (QA: j5 read 121.5 deg against a 120 deg limit; the first answer
commanded the limit at zero speed, a 1.5 deg step in 4 ms where 70 deg/s allows 0.28,
and the run then stopped "waiting for the upstream reference" 1.6 s later); and a hold
that waits for the upstream reference names the joint and how far it is."""

import math
import socket

import numpy as np
import pytest

from drake_pathfollow.egm.messages import MakeEgmRobot
from drake_pathfollow.egm.supervisor import (
    RESUME_TOLERANCE, SupervisorReason, SupervisorState)
from drake_pathfollow.egm.udp_transport import SESSION_START_RUN
from drake_pathfollow.models import HomePositions
from drake_pathfollow.scenario import EgmStation
from drake_pathfollow.station.station_handle import RobotNotReady

from test_egm_station import LIMITS, Q0, Ticked, _Running
from test_run_end_on_robot import EgmStationOnARamp, LagRobot, Run

# Joint 5 (index 4) 1.5 deg beyond its upper limit: inside the default margin (2.9 deg).
JOINT = 4
BEYOND = math.radians(1.5)
assert BEYOND < EgmStation().feedback_limit_margin


def _BeyondTheLimit(q0):
    q = np.array(q0, dtype=float)
    q[JOINT] = LIMITS.position_upper[JOINT] + BEYOND
    return q


def _Named(text):
    reading = math.degrees(LIMITS.position_upper[JOINT] + BEYOND)
    limit = math.degrees(LIMITS.position_upper[JOINT])
    return (f"joint {JOINT + 1}" in text and f"{reading:.3f} deg" in text
            and f"limit {limit:.3f} deg" in text)


def test_the_supervisor_refuses_a_first_reading_beyond_the_limit_and_commands_nothing():
    h = Ticked()
    q = _BeyondTheLimit(Q0)
    h.Tick(reported=q, reference=q)
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kStartBeyondLimit)
    # Nothing is known to be a safe command: none is ever sent.
    assert not h.supervisor.HasCommand(h.context)
    assert not np.any(h.Out("velocity_command"))
    text = h.supervisor.Describe(h.context)
    assert _Named(text), text
    assert "jog it inside" in text


def test_the_station_refuses_it_before_answering(tmp_path):
    handle, simulator = EgmStationOnARamp(np.zeros(6))
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    robot.settimeout(0.2)
    try:
        address = handle._transport.local_address()
        # A session starts with a short run in sequence (controller_port 0).
        for seqno in range(SESSION_START_RUN):
            robot.sendto(MakeEgmRobot(seqno=seqno, tm_ms=4 * seqno,
                                      position=_BeyondTheLimit(Q0)).SerializeToString(),
                         address)
        simulator.Initialize()
        with pytest.raises(RobotNotReady) as refused:
            handle.Connect(simulator, connect_timeout=2.0, stop_requested=lambda: None,
                           say=lambda line: None)
        with pytest.raises(socket.timeout):
            robot.recvfrom(4096)  # no answer
    finally:
        robot.close()
        handle.Close()
    assert _Named(str(refused.value)), refused.value


def test_a_run_on_a_robot_beyond_the_limit_refuses_before_moving(tmp_path):
    robot = LagRobot(_BeyondTheLimit(HomePositions("irb120")), noise=0.0)
    lines = []
    with pytest.raises(RobotNotReady) as refused:
        Run(tmp_path, robot, lines)
    assert _Named(str(refused.value)), refused.value
    assert robot.answers == []


def test_a_hold_waiting_for_the_reference_names_the_joint_and_the_difference():
    h = _Running()
    # A silence holds (the command at rest already), then the robot is back while the
    # upstream reference of joint 3 is 1 deg from the held command.
    h.Tick(fresh=False, silence=0.02)
    assert h.State() == (SupervisorState.kHolding, SupervisorReason.kSilence)
    off = Q0.copy()
    off[2] += math.radians(1.0)
    h.Tick(reference=off)
    assert h.State() == (SupervisorState.kHolding, SupervisorReason.kWaitingForReference)
    text = h.supervisor.Describe(h.context)
    assert ("waiting for the upstream reference to start from the held command (joint "
            "3's reference is 1.000 deg from it, more than "
            f"{math.degrees(RESUME_TOLERANCE):.3f} deg)") in text, text
    # In tolerance again: it resumes.
    h.Tick(reference=Q0)
    assert h.State() == (SupervisorState.kOk, SupervisorReason.kNone)


def _RefusedOrAnswered(handle, simulator, messages):
    """Sends ``messages`` (EgmRobot) as a session's start and connects: (the
    RobotNotReady or None, whether anything was answered)."""
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    robot.settimeout(0.2)
    try:
        address = handle._transport.local_address()
        for message in messages:
            robot.sendto(message.SerializeToString(), address)
        simulator.Initialize()
        try:
            handle.Connect(simulator, connect_timeout=2.0, stop_requested=lambda: None,
                           say=lambda line: None)
        except RobotNotReady as e:
            refused = e
        else:
            refused = None
        try:
            robot.recvfrom(4096)
            answered = True
        except socket.timeout:
            answered = False
        return refused, answered
    finally:
        robot.close()
        handle.Close()


def _WithPlanned(seqno, reading_deg, planned_deg):
    message = MakeEgmRobot(seqno=seqno, tm_ms=4 * seqno,
                           position=np.deg2rad(reading_deg))
    if planned_deg is not None:
        message.planned.joints.joints.extend(list(planned_deg))
    return message


@pytest.mark.parametrize("units", ["radians", "order"])
def test_a_first_reading_its_own_planned_position_disagrees_with_is_refused(units):
    # An independent robot side: feedBack.joints in radians, planned.joints in degrees;
    # the arm at 30 deg on joint 5 was sent to 0.52 deg (the reading) and slewed there.
    arm = np.array([0.0, 10.0, 20.0, 0.0, 30.0, 45.0])
    reading = np.deg2rad(arm) if units == "radians" else arm[[1, 0, 2, 3, 4, 5]]
    handle, simulator = EgmStationOnARamp(np.zeros(6))
    refused, answered = _RefusedOrAnswered(handle, simulator, [
        _WithPlanned(seqno, reading, arm) for seqno in range(SESSION_START_RUN)])
    assert not answered
    assert refused is not None
    text = str(refused)
    assert "disagrees with itself on joint" in text and "nothing was sent" in text
    if units == "radians":
        assert "joint 6" in text and "feedBack.joints are in radians" in text, text
        assert "(0.7854 is 45 deg in radians)" in text, text
    else:
        assert "joint 1" in text and "10 deg apart" in text and "radians" not in text, text


def test_a_first_reading_a_fraction_of_a_degree_off_its_planned_position_is_refused():
    # 0.8 deg on joint 2, inside the 1 deg once allowed: the first answer sent the arm
    # to the reading, 0.8 deg in a few cycles at up to 19.7 deg/s (an independent robot
    # side). Beyond START_PLANNED_TOLERANCE (0.25 deg) it is refused before any answer.
    arm = np.rad2deg(Q0)
    reading = arm + np.array([0.0, -0.8, 0.0, 0.0, 0.0, 0.0])
    handle, simulator = EgmStationOnARamp(np.zeros(6))
    refused, answered = _RefusedOrAnswered(handle, simulator, [
        _WithPlanned(seqno, reading, arm) for seqno in range(SESSION_START_RUN)])
    assert not answered and refused is not None
    text = str(refused)
    assert "joint 2" in text and "0.8 deg apart, more than the 0.25 deg" in text, text
    # 0.2 deg (an arm still settling at the start) is answered.
    handle, simulator = EgmStationOnARamp(np.zeros(6))
    refused, answered = _RefusedOrAnswered(handle, simulator, [
        _WithPlanned(seqno, arm + [0.0, 0.2, 0.0, 0.0, 0.0, 0.0], arm)
        for seqno in range(SESSION_START_RUN)])
    assert refused is None


@pytest.mark.parametrize("planned", ["agrees", "absent", "zeros"])
def test_a_first_reading_its_planned_position_does_not_contradict_is_answered(planned):
    # At rest the planned joints are the reading within the servo's error; a sender that
    # leaves them out, or at zero, says nothing of where the arm is.
    arm = np.rad2deg(Q0)
    planned_deg = {"agrees": arm + 0.01, "absent": None, "zeros": np.zeros(6)}[planned]
    handle, simulator = EgmStationOnARamp(np.zeros(6))
    refused, _ = _RefusedOrAnswered(handle, simulator, [
        _WithPlanned(seqno, arm, planned_deg) for seqno in range(SESSION_START_RUN)])
    assert refused is None
