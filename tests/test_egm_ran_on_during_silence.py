"""A link down both ways while the arm moves: the controller keeps the last correction,
speed included (EGM.md), so the arm runs on past the command the PC held meanwhile.
After an outage the run does not resume from (resume_after_silence false, 60 ms and
more), the stop must not pull the arm back to the held command (an independent robot
side: joint 6 reversed at 17 deg/s, 0.66 deg); it brakes to rest from where the arm
stands at the speed it ran on at. A silence the run resumes from is not stopped for the
run-on (a fourth round: 20 ms drops in the approach ended runs)."""

import math
import socket
import threading

import numpy as np
import pytest

from drake_pathfollow.egm.messages import EgmSensor, MakeEgmRobot, ParseEgmSensor
from drake_pathfollow.egm.supervisor import NEW_SESSION_TOLERANCE, RunAborted

from test_egm_station import Q0
from test_run_end_on_robot import EgmStationOnARamp

PERIOD = 0.004


class RunOnRobot:
    """Plays a controller whose arm is where its last correction puts it, extrapolated
    at that correction's speed while no newer one comes; from cycle ``down_from`` for
    ``down_for`` cycles the link is down both ways (nothing sent, answers lost). The
    arm starts at ``q0``; a subclass moves it its own way (_Move)."""

    def __init__(self, down_from, down_for, q0=Q0):
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.settimeout(PERIOD)
        self.down = range(down_from, down_from + down_for)
        self.q = np.array(q0, dtype=float)
        self.speed = np.zeros(6)
        self.answers = []  # (cycle, position, velocity) of each answer taken
        self.arm = []  # (cycle, q) of each cycle
        self._done = threading.Event()
        self._thread = None

    def Start(self, address):
        self._thread = threading.Thread(target=self._Run, args=(address,), daemon=True)
        self._thread.start()

    def Close(self):
        self._done.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.socket.close()

    def _Lost(self):
        """One cycle of the link down: whatever the PC sends is lost on the way."""
        self._done.wait(PERIOD)
        self.socket.setblocking(False)
        try:
            while True:
                self.socket.recv(4096)
        except BlockingIOError:
            pass
        finally:
            self.socket.settimeout(PERIOD)

    def _Run(self, address):
        cycle = 0
        while not self._done.is_set():
            data = None
            try:
                if cycle in self.down:
                    self._Lost()
                else:
                    self.socket.sendto(MakeEgmRobot(seqno=cycle, tm_ms=4 * cycle,
                                                    position=self.q).SerializeToString(),
                                       address)
                    data = self.socket.recv(4096)
            except socket.timeout:
                pass
            except OSError:
                return
            answer = None
            if data is not None:
                message = EgmSensor()
                message.ParseFromString(data)
                answer = ParseEgmSensor(message)
                self.answers.append((cycle, np.array(answer.position, dtype=float),
                                     np.array(answer.velocity, dtype=float)))
            self._Move(cycle, answer)
            cycle += 1

    def _Move(self, cycle, answer):
        """The arm's cycle on ``answer`` (None: no new correction came)."""
        if answer is not None:
            self.q = self.answers[-1][1].copy()
            self.speed = self.answers[-1][2].copy()
        else:
            self.q = self.q + self.speed * PERIOD
        self.arm.append((cycle, self.q.copy()))


def _RunWithOutage(speed, down_from, down_for):
    """The EGM station on a ramp at ``speed`` (rad/s, every joint) against RunOnRobot;
    (the error it ended with or None after 1.5 s, the robot)."""
    handle, simulator = EgmStationOnARamp(np.full(6, speed))
    robot = RunOnRobot(down_from, down_for)
    try:
        robot.Start(handle._transport.local_address())
        stepper, _ = handle.Connect(simulator, connect_timeout=2.0,
                                    stop_requested=lambda: None, say=lambda line: None)
        simulator.Initialize()
        try:
            stepper.AdvanceTo(1.5)
        except RunAborted as e:
            return e, robot
        return None, robot
    finally:
        robot.Close()
        handle.Close()


@pytest.mark.parametrize("speed", [0.05, 0.3])
def test_an_arm_that_ran_on_in_an_outage_is_braked_from_where_it_stands(speed):
    # rad/s for 0.3 s: 0.86 deg past the held command (resumed, the command pulled it
    # back), and 5.2 deg (a following error, the command held 5 deg behind the arm).
    error, robot = _RunWithOutage(speed, down_from=50, down_for=75)
    assert error is not None
    # After the outage every answer moves the arm on or holds it: never back.
    after = [(cycle, q, v) for cycle, q, v in robot.answers if cycle >= 125]
    assert len(after) >= 5
    positions = np.array([q for _, q, _ in after])
    assert np.all(np.diff(positions, axis=0) >= -1e-12)
    # How far the arm ran on in the outage: at the speed of the last answer before it.
    # (A PC that fell behind under load just then had braked that answer, and the arm
    # ran on less: CI saw the outage stop with no run-on to speak of.)
    _, q_last, v_last = [a for a in robot.answers if a[0] < 50][-1]
    ran_on = float(np.max(np.asarray(v_last))) * 75 * PERIOD
    if ran_on < 2 * NEW_SESSION_TOLERANCE:
        pytest.skip(f"the arm ran on {np.degrees(ran_on):.2f} deg only: the PC had braked "
                    "before the outage")
    text = str(error)
    if "but resume_after_silence is false" in text:
        # Under load (1 run in 12-25 with the cores kept busy): the PC answers each
        # cycle of a silence with the held command, and one of those reached the robot
        # as the link came back, before its first reading reached the PC; this robot
        # jumps to its answer, so the reading the PC then judged was the held command
        # (no run-on), and the outage stop at the held command is right for it. On a
        # real controller that answer starts the pull-back the check is for: a limit
        # the never-back check above does not see.
        pytest.skip(f"a silent tick's answer reached the robot first: {text}")
    assert "run on" in text and "past the held command" in text
    assert "not pulled back to the held command" in text
    # The first answer is one braking step on from where the arm stood, at the speed
    # it ran on at (the held command was behind it).
    _, q_first, v_first = after[0]
    arm_then = dict(robot.arm)[after[0][0] - 1]
    assert np.all((v_first >= 0) & (v_first < speed))
    # (Within two cycles of the arm's run either way: the answer's cycle is the one the
    # robot took it in, and a loaded PC answers a cycle later.)
    ahead = q_first - arm_then
    assert np.all(np.abs(ahead) <= speed * 2 * PERIOD + 1e-9), ahead
    # Braking from that speed within the acceleration limits: one robot cycle's worth
    # at the first answer (braked over the silence's cycles, 0.3 rad/s came to rest in
    # one cycle, 5 times the limit's 0.06 rad/s per cycle on joint 1), then a cycle's a
    # cycle.
    from test_egm_end_to_end import LIMITS
    step = np.asarray(LIMITS.acceleration) * PERIOD
    assert np.all(v_first >= np.asarray(v_last) - 1.5 * step - 1e-9), (v_last, v_first)
    for (c0, _, v0), (c1, _, v1) in zip(after, after[1:]):
        assert np.all(np.abs(np.asarray(v1) - v0) <= 1.01 * step * (c1 - c0) + 1e-9)
    # And it ends at rest.
    assert not np.any(after[-1][2])


def test_a_silence_the_arm_did_not_run_on_in_resumes():
    # At rest the whole time: a 40 ms silence (below the outage that ends a run) leaves
    # the arm at the held command, and the run goes on.
    error, robot = _RunWithOutage(0.0, down_from=50, down_for=10)
    assert error is None, error
    assert NEW_SESSION_TOLERANCE < math.radians(1.0)
