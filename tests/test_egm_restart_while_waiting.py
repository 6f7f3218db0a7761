"""A controller that restarts its EGM session while the run waits for it to be ready
(before anything has moved): the silence is waited out, unanswered, within the run's
--connect-timeout, not a stop at abort_timeout. An independent robot side sent 3
messages, was silent 2 s (its session restarting), then streamed steadily: the PC
answered 215 times on its own clock and ended the run after 1 s, "the robot has been
silent for 1.001 s (abort_timeout)"."""

import types

import numpy as np
import pytest

from drake_pathfollow.egm.supervisor import RunAborted, SupervisorState
from drake_pathfollow.runs.run_on_robot import WaitForRobot
from drake_pathfollow.station.station_handle import RobotNotReady
from test_egm_station import Q0
from test_run_end_on_robot import EgmStationOnARamp, LagRobot

# Longer than the default abort_timeout (1 s).
PAUSE = 1.6


def _Wait(robot, handle, simulator, timeout):
    """Connects the EGM station ``handle`` (references at rest) to ``robot`` and runs
    the run's WaitForRobot; (the lines said, the loop) or raises."""
    lines = []
    robot.Start(handle._transport.local_address())
    stepper, _ = handle.Connect(simulator, connect_timeout=2.0,
                                stop_requested=lambda: None, say=lines.append)
    simulator.Initialize()
    built = types.SimpleNamespace(station=simulator.get_system().GetSubsystemByName(
        "station"), station_handle=handle)
    WaitForRobot(built, stepper, timeout=timeout, say=lines.append)
    return lines, stepper


@pytest.mark.parametrize("restart", [False, True])
def test_a_session_restarted_before_any_motion_is_waited_for(restart):
    assert PAUSE > 1.0
    robot = LagRobot(Q0, noise=0.0, pause=(2, PAUSE, restart))
    handle, simulator = EgmStationOnARamp(np.zeros(6))
    try:
        lines, stepper = _Wait(robot, handle, simulator, timeout=5.0)
        assert any(line.startswith("robot ready") for line in lines), lines
        # Nothing answered on the PC's own clock while the controller was silent, and
        # the line on the silence says so.
        assert robot.answers_in_pause == 0
        resumed = [line for line in lines if "then its valid messages resumed" in line]
        assert len(resumed) == 1 and "none answered: the run was waiting for the robot" in (
            resumed[0]), lines
        # The wait is over: a silence now is the run's hold, and abort_timeout's stop.
        supervisor = handle.diagram.GetSubsystemByName("egm_supervisor")
        context = supervisor.GetMyContextFromRoot(simulator.get_context())
        assert supervisor.State(context) == SupervisorState.kOk
        assert supervisor.Counts(context)["holds"] == 0
        robot.Close()
        with pytest.raises(RunAborted, match="abort_timeout"):
            stepper.AdvanceTo(simulator.get_context().get_time() + 2.0)
    finally:
        robot.Close()
        handle.Close()


def test_a_robot_silent_past_the_connect_timeout_is_not_ready_saying_it_went_silent():
    robot = LagRobot(Q0, noise=0.0, pause=(2, 3.0, False))
    handle, simulator = EgmStationOnARamp(np.zeros(6))
    try:
        with pytest.raises(RobotNotReady, match="its messages stopped: .*silent for"):
            _Wait(robot, handle, simulator, timeout=1.5)
    finally:
        robot.Close()
        handle.Close()


@pytest.mark.parametrize("restart", [False, True])
def test_a_session_resumed_with_the_arm_moved_meanwhile_is_not_driven_back(restart):
    # The arm jogged 10 deg on joint 1 during the pause: the resumed stream was answered
    # with the old first reading, the arm driven back 10 deg at 48 deg/s, then a NaN
    # ended the run (an independent robot side). Now the resumed stream's first reading
    # is judged as a restarted session's: the command goes to where the arm stands, at
    # rest, and the run ends saying so.
    moved = np.zeros(6)
    moved[0] = np.radians(10.0)
    robot = LagRobot(Q0, noise=0.0, pause=(2, PAUSE, restart, moved))
    handle, simulator = EgmStationOnARamp(np.zeros(6))
    try:
        with pytest.raises(RunAborted, match="restarted its EGM session"):
            _Wait(robot, handle, simulator, timeout=5.0)
    finally:
        robot.Close()
        handle.Close()
    after = np.asarray(robot.positions[robot.answers_after_pause:])
    assert len(after) >= 1
    # Every answer after the pause is where the arm now stands (none at the old pose).
    np.testing.assert_allclose(after, np.tile(Q0 + moved, (len(after), 1)), atol=1e-9)
