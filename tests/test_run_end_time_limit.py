"""How a run on the robot ends at its time limit, against the lockstep robot of
test_run_end_on_robot: a hold is not progress (the limit is extended by the time the
station held the arm, so a run that recovers from its holds completes); a path not done
at the limit is an error that names time_margin, and the arm is brought to rest (the
robot's last answers at zero speed); the station brings the arm to rest at the end
whenever the last command still moves, not only after an error."""

import time

import numpy as np

from drake_pathfollow.egm.driven_loop import STOP_HOLD_CYCLES
from drake_pathfollow.models import HomePositions
from drake_pathfollow.runs import run_on_robot
from drake_pathfollow.runs.simulate import SimulationError

from test_egm_station import Q0
from test_run_end_on_robot import (
    RUN_NOISE, EgmStationOnARamp, LagRobot, Run, ShortScenario)

# Each silence of the robot: longer than the outage the supervisor holds for (5 × the
# 12 ms watchdog), shorter than abort_timeout (1 s), which would end the run.
GAP = 0.6


class _GappySocket:
    """The robot's socket, silent for GAP s (wall) before the sends ``gap_before`` picks
    (then the answers the PC sent to the silence are dropped: the controller acts on
    the newest)."""

    def __init__(self, sock, gap_before):
        self._socket = sock
        self._gap_before = gap_before

    def sendto(self, data, address):
        if self._gap_before():
            time.sleep(GAP)
            self._socket.setblocking(False)
            try:
                while True:
                    self._socket.recv(4096)
            except BlockingIOError:
                pass
            finally:
                self._socket.settimeout(0.004)
        return self._socket.sendto(data, address)

    def __getattr__(self, name):
        return getattr(self._socket, name)


def _OnThePath(lines):
    return any(line == "following the path" for line in lines)


def test_a_run_that_recovers_from_its_holds_is_not_cut_off(tmp_path):
    # About 1.5 s of path (plus its ramps) and 0.3 s of margin; two silences of GAP s
    # each hold the arm for more than the margin. Counted as holding, not as progress,
    # they extend the limit and the path completes (cut off before it, it did not).
    scenario = ShortScenario(time_margin=0.3)
    robot = LagRobot(HomePositions("irb120"), noise=RUN_NOISE)
    lines = []
    sends = {"path": 0}

    def GapBefore():
        if _OnThePath(lines):
            sends["path"] += 1
        # 0.3 s and 0.9 s into the path (at the robot's 4 ms cycles).
        return sends["path"] in (75, 225)

    robot.socket = _GappySocket(robot.socket, GapBefore)
    result = Run(tmp_path, robot, lines, scenario)
    assert not isinstance(result, Exception), result
    m = result.metrics
    # (The premise: held for longer than the margin.)
    assert m["egm_holds"] >= 2 and m["station_hold_ticks"] * 0.004 > scenario.time_margin
    assert m["path_completed"], m["reasons"]
    # The holds by cause: the two gaps are silences of the robot; any other hold is one
    # the run itself measured (a loaded machine), and they add up.
    causes = m["egm_hold_causes"]
    assert causes.get("the robot went silent for watchdog_timeout", 0) >= 2, causes
    assert sum(causes.values()) == m["egm_holds"], causes


def test_a_path_not_done_at_its_time_limit_is_an_error_and_the_arm_brought_to_rest(
        tmp_path, monkeypatch):
    # The limit 0.5 s after the path's start, in the middle of the path (about 1.5 s):
    # the arm is moving when it comes.
    monkeypatch.setattr(run_on_robot, "TimeLimit",
                        lambda built, scenario, start_time, held=0.0, planned=None:
                        start_time + 0.5)
    robot = LagRobot(HomePositions("irb120"), noise=RUN_NOISE)
    lines = []
    result = Run(tmp_path, robot, lines, ShortScenario(time_margin=0.3))
    assert isinstance(result, SimulationError), result
    assert "time limit" in str(result) and "time_margin 0.3 s" in str(result)
    assert "held the arm" in str(result)
    assert "time_margin" in result.metrics["error"]
    assert not result.metrics["path_completed"]
    assert (tmp_path / "run" / "metrics.json").is_file()
    assert (tmp_path / "run" / "log.npz").is_file()
    # It was moving: the path's speed commanded until the limit, then braked.
    speeds = [np.abs(v).max() for _, v in robot.answers]
    assert max(speeds) > 0
    # The robot's last corrections are at zero speed (the loop's stop holds
    # STOP_HOLD_CYCLES of them).
    assert robot.ZeroAnswersInARow() >= STOP_HOLD_CYCLES


def test_finish_brings_a_moving_command_to_rest_also_without_an_error():
    # The EGM station alone, its reference moving at 0.05 rad/s on every joint; the
    # run "ends" (Finish without an error) while it moves.
    handle, simulator = EgmStationOnARamp(np.full(6, 0.05))
    robot = LagRobot(Q0, noise=0.0)
    try:
        robot.Start(handle._transport.local_address())
        stepper, _ = handle.Connect(simulator, connect_timeout=2.0,
                                    stop_requested=lambda: None, say=lambda line: None)
        simulator.Initialize()
        stepper.AdvanceTo(0.3)
        assert np.any(robot.answers[-1][1]), "the reference should be moving"
        lines = []
        handle.Finish(None, lines.append)
        # (The robot's thread reads the last answers a moment later.)
        deadline = time.monotonic() + 1.0
        while (robot.ZeroAnswersInARow() < STOP_HOLD_CYCLES
               and time.monotonic() < deadline):
            time.sleep(0.01)
        assert robot.ZeroAnswersInARow() >= STOP_HOLD_CYCLES, lines
    finally:
        robot.Close()
        handle.Close()
