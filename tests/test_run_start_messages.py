"""What `run` says as it starts: a hold during the move to the start pose is named by
what held it when it began (not by the state at the end of a step of the loop, "ok" for
a hold already over), and a listen port already in use fails at once, before any
planning (exit 2, one line)."""

import dataclasses
import socket
import subprocess
import types

import pytest

from drake_pathfollow.egm.messages import EgmRobot
from drake_pathfollow.egm.supervisor import SupervisorState
from drake_pathfollow.models import HomePositions
from drake_pathfollow.runs.run_on_robot import MoveToStart

from test_cli_run import CLI, SCENARIO
from test_run_end_on_robot import RUN_NOISE, LagRobot, Run, ShortScenario

# Cycles the robot's seqno and clock jump by: the PC missed JUMP − 1 of them, the
# station's max_missed_cycles (set to that here), which holds the arm; at rest (the
# settle after the move) for a cycle: within the 5 cycles (20 ms) the loop used to
# advance between looks (unless the jump came last in them). JUMPS jumps, SPACING
# cycles apart, each once the PC has answered REST cycles in a row at zero speed.
JUMP = 2
JUMPS = 8
SPACING = 18
REST = 10


class _JumpingSocket:
    """The robot's socket; before each send ``jump_now`` picks, its seqno and tm jump
    on by JUMP cycles (datagrams lost on the way), for good."""

    def __init__(self, sock, jump_now):
        self._socket = sock
        self._jump_now = jump_now
        self._offset = 0

    def sendto(self, data, address):
        if self._jump_now():
            self._offset += JUMP
        if self._offset:
            message = EgmRobot()
            message.ParseFromString(data)
            message.header.seqno += self._offset
            message.header.tm += 4 * self._offset
            data = message.SerializeToString()
        return self._socket.sendto(data, address)

    def __getattr__(self, name):
        return getattr(self._socket, name)


def test_a_short_hold_in_the_move_is_named_by_what_held_it(tmp_path):
    # JUMPS jumps while the arm settles at the start pose (after the move, at rest): each
    # holds for a cycle or so, over within the loop's old 20 ms steps. The robot judges
    # "at rest" by the answers it gets, not by the cycles the move was planned to take:
    # a PC that falls behind in the move (a loaded machine: it holds too, at
    # max_missed_cycles 1) ends the move later than planned, and jumps timed from the
    # plan then fell in the move's braking and were taken into its holds. Each jump's
    # hold begins the settle (0.3 s, 75 cycles) again, so every jump comes before the
    # path starts. Holds of a PC that fell behind are lines of the same kind (a short
    # hold named by what began it): on a machine loaded enough that the move never
    # settles they are all there is.
    robot = LagRobot(HomePositions("irb120"), noise=RUN_NOISE)
    lines = []
    sends = {"n": 0, "jumps": 0, "last": -SPACING}

    def JumpAtRest():
        sends["n"] += 1
        if (sends["jumps"] >= JUMPS or sends["n"] - sends["last"] < SPACING
                or "following the path" in lines
                or robot.ZeroAnswersInARow() < REST):
            return False
        sends["jumps"] += 1
        sends["last"] = sends["n"]
        return True

    robot.socket = _JumpingSocket(robot.socket, JumpAtRest)
    scenario = ShortScenario()
    scenario.station = dataclasses.replace(scenario.station, max_missed_cycles=JUMP - 1)
    try:
        Run(tmp_path, robot, lines, scenario)
    finally:
        robot.Close()
    held = [line for line in lines if line.startswith("held during the move")]
    assert len(held) >= JUMPS, lines
    # What began the hold (the cycles missed; on a loaded machine perhaps a silence),
    # never what came after it: "ok", or waiting for the reference once at rest.
    for line in held:
        assert "EGM supervisor holding" in line and "waiting for" not in line, held


class _FakeMove:
    """MoveToStart's view of the loop, at 4 ms cycles: the move ends at ``end``; the
    station holds the arm for the one cycle ``held_cycle`` (then ok again at once)."""

    period = 0.004

    def __init__(self, end, held_cycle):
        self.time = 0.0
        self.end = end
        self.held_cycle = held_cycle
        self.holds = 0
        self.plan = types.SimpleNamespace(period=self.period)
        self.joint_move = self
        self.station_handle = self
        self.station = self

    # The simulator.
    def get_mutable_context(self):
        return self

    def get_time(self):
        return self.time

    def AdvanceTo(self, t):
        # Cycle by cycle, as the robot's loop (each stops after its cycle's answer).
        while self.time < t - 1e-12:
            self.time = round(self.time / self.period + 1) * self.period
            if self.Cycle() == self.held_cycle:
                self.holds += 1

    def Cycle(self):
        return round(self.time / self.period)

    # The joint move, the station handle, the station.
    def GetMyContextFromRoot(self, context):
        return context

    def EndTime(self, context):
        return self.end

    def IsHeld(self, context):
        return self.Cycle() == self.held_cycle

    def HoldCount(self, context):
        return self.holds

    def DescribeHold(self, context):
        return ("EGM supervisor holding: the PC left 2 robot cycles in a row unanswered"
                if self.Cycle() == self.held_cycle else "EGM supervisor ok: ok")

    def GetOutputPort(self, name):
        assert name == "supervisor_state"
        return types.SimpleNamespace(Eval=lambda context: [float(
            SupervisorState.kHolding if self.Cycle() == self.held_cycle
            else SupervisorState.kOk)])


@pytest.mark.parametrize("held_cycle", [1, 2, 3, 4, 7])
def test_a_hold_of_one_cycle_is_said_with_what_began_it(held_cycle):
    # Within what the loop used to advance between looks (20 ms, 5 cycles), the hold is
    # over by the end of the step: it was said as "ok".
    loop = _FakeMove(end=0.05, held_cycle=held_cycle)
    lines = []
    MoveToStart(loop, loop, planned=0.05, say=lines.append)
    held = [line for line in lines if line.startswith("held during the move")]
    assert len(held) == 1, lines
    assert f"t = {held_cycle * 0.004:.3f} s" in held[0]
    assert "EGM supervisor holding: the PC left" in held[0], held


def test_a_listen_port_in_use_fails_before_any_planning(tmp_path):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(SCENARIO)
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    try:
        result = subprocess.run(
            [*CLI, "run", str(scenario), "--listen", f"127.0.0.1:{port}", "--controller",
             "127.0.0.1", "--out", str(tmp_path / "out")],
            capture_output=True, text=True, timeout=60)
    finally:
        taken.close()
    assert result.returncode == 2, result.stderr
    err = result.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in result.stderr, result.stderr
    assert f"cannot listen on 127.0.0.1:{port}" in err[0]
    # Nothing was planned (the path is described once it is), and it never said it
    # listens (new-user audit: "listening for EGM on ..." came before the refusal).
    assert "path:" not in result.stdout, result.stdout
    assert "listening for EGM" not in result.stdout, result.stdout
