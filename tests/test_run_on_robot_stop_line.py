"""What MoveToStart says when the station holds the arm during the move to the start
(the move goes on) and when it stops it (the move has ended): on fakes of the loop, the
joint move and the station, which is all MoveToStart looks at."""

import types

import pytest

from drake_pathfollow.egm.driven_loop import RunInterrupted
from drake_pathfollow.egm.supervisor import SupervisorState
from drake_pathfollow.runs.run_on_robot import MoveToStart


class FakeMove:
    """A joint move ending at 1 s, held while the station holds."""

    def __init__(self):
        self.held = False
        self.holds = 0

    def GetMyContextFromRoot(self, context):
        return None

    def EndTime(self, context):
        return 1.0

    def IsHeld(self, context):
        return self.held

    def HoldCount(self, context):
        return self.holds


class FakeLoop:
    """The loop: at t = 0.1 s the supervisor enters ``state`` (the move is held); a
    stopped one ends the run a few cycles later, as EgmDrivenLoop does; a holding one
    resumes at 0.3 s."""

    def __init__(self, move, state):
        self.move, self.state, self.supervisor_state = move, state, SupervisorState.kOk
        self.time = 0.0
        self.context = types.SimpleNamespace(get_time=lambda: self.time)

    def get_mutable_context(self):
        return self.context

    def AdvanceTo(self, t):
        if self.supervisor_state == SupervisorState.kStopped and t > 0.15:
            raise RunInterrupted("EGM supervisor stopped: stop requested (signal); the "
                                 "arm was brought to rest and held", 15)
        self.time = t
        if t >= 0.1 and self.move.holds == 0:
            self.supervisor_state = self.state
            self.move.held, self.move.holds = True, 1
        if self.state == SupervisorState.kHolding and t >= 0.3:
            self.supervisor_state = SupervisorState.kOk
            self.move.held = False


def _Built(move, loop):
    reasons = {
        SupervisorState.kHolding: "EGM supervisor holding: the robot has been silent for "
                                  "0.013 s",
        SupervisorState.kStopped: "EGM supervisor stopped: stop requested (signal)"}
    port = types.SimpleNamespace(Eval=lambda context: [float(loop.supervisor_state)])
    station = types.SimpleNamespace(GetOutputPort=lambda name: port,
                                    GetMyContextFromRoot=lambda context: None)
    handle = types.SimpleNamespace(
        DescribeHold=lambda context: reasons.get(loop.supervisor_state, "ok"))
    return types.SimpleNamespace(joint_move=move, station=station, station_handle=handle)


def test_the_move_goes_on_after_a_hold_and_ends_with_its_reason_on_a_stop():
    move = FakeMove()
    loop = FakeLoop(move, SupervisorState.kStopped)
    said = []
    with pytest.raises(RunInterrupted):
        MoveToStart(_Built(move, loop), loop, planned=1.0, say=said.append)
    assert len(said) == 1
    assert "goes on" not in said[0]
    assert said[0].startswith("the move to the start pose ended at t = 0.100 s")
    assert "stop requested (signal)" in said[0]
    # A hold (which resumes) is said as before.
    move = FakeMove()
    loop = FakeLoop(move, SupervisorState.kHolding)
    said = []
    MoveToStart(_Built(move, loop), loop, planned=1.0, say=said.append)
    assert len(said) == 1
    assert said[0].startswith("held during the move at t = 0.100 s (EGM supervisor "
                              "holding: the robot has been silent")
    assert said[0].endswith("the move goes on from where its command stopped")
