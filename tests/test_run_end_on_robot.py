"""How a run on the robot ends, against a robot played in this process over loopback
UDP (one EgmRobot, then the PC's answer, in lockstep: no real-time pacing to miss on a
loaded machine): readings with encoder noise at rest count as rest (the one-cycle
difference of such readings is far above any speed bound), a slowly moving arm does
not; the robot ending EGM (RAPID stopped, motors off, EGM motion ended) once the path
is done ends the run as completed, with one line saying so; mid-path it stays an
error."""

import dataclasses
import math
import socket
import threading

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_pathfollow.egm.messages import EgmSensor, MakeEgmRobot, ParseEgmSensor
from drake_pathfollow.models import HomePositions
from drake_pathfollow.runs.run_on_robot import HOLD_TIME, RunScenario
from drake_pathfollow.runs.simulate import _CHUNK, SimulationError
from drake_pathfollow.scenario import EgmStation, LoadScenario, ScenarioReplace
from drake_pathfollow.station.egm_settings import OpenEgmTransport
from drake_pathfollow.station.egm_station_handle import (
    REST_RINGING, REST_SPREAD, REST_WINDOW)
from drake_pathfollow.station.make_station import MakeStation

from test_egm_station import Q0, RampReference

PERIOD = 0.004
# Encoder noise the rest test must see through: up to 1e-3 deg a reading.
NOISE = np.deg2rad(1e-3)
# The whole runs' noise, a tenth of that: already eight times the simulated station's
# speed bound (1e-4 rad/s) as a one-cycle difference. (At NOISE the metrics' last-sample
# TCP speed, one difference of the noisy pose, can read above their 1 mm/s "stopped".)
RUN_NOISE = np.deg2rad(1e-4)
# The robot's position loop: first order, time constant (s).
TAU = 0.006


class LagRobot:
    """Plays the ABB controller: sends its reading (a first-order lag on the last
    answer's position, plus uniform noise of ±``noise`` rad), waits for the answer (at
    most a cycle), and so on. ``drift`` (rad/s) moves the arm on its own instead (no answer followed);
    ``Stop(flag)`` from the given cycle on reports ``flag`` (``rapid_running``,
    ``motors_on`` or ``mci_running``) off, from the first cycle once ``when`` (a callable
    taking the robot and the last answer) says so. ``quantum`` (rad): the readings
    rounded to multiples of it, as a controller reporting few digits does.
    ``speed_cap`` (rad/s per joint, or a callable taking the robot and giving that or
    None): the fastest the arm moves, as an arm that cannot keep up with its command.
    ``pause`` (seqno, seconds, restart[, moved]): after that message's answer the
    controller sends nothing for that long (its session restarting), then goes on, from
    seqno 0 and tm 0 again if ``restart``, its arm ``moved`` (rad per joint) meanwhile
    (jogged) and held there; the answers that came meanwhile are counted in
    ``answers_in_pause``, and the answers from then on are the ones after it
    (``answers_after_pause`` is where they start in ``positions``)."""

    def __init__(self, q0, *, noise=NOISE, drift=None, seed=0, quantum=None, bias=0.0,
                 ring=(0.0, 23.0), speed_cap=None, pause=None):
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        # A PC that has not answered within a cycle finds the next message waiting, as
        # with the real controller (which never waits): a stall of this process or of
        # the run is a late cycle, not a silence.
        self.socket.settimeout(PERIOD)
        self.q = np.array(q0, dtype=float)
        self.noise = noise
        self.drift = drift
        self.quantum = quantum
        # The reading's difference from the arm's own position (rad), e.g. a calibration
        # offset between what the controller reports and what its servo holds.
        self.bias = bias
        # (amplitude rad, frequency Hz) of a servo hunting about where the arm stands,
        # on every joint's reading.
        self.ring = ring
        self.speed_cap = speed_cap
        self.pause = pause
        self.answers_in_pause = None
        self.answers_after_pause = None
        self.positions = []  # the position of each answer
        self.rng = np.random.default_rng(seed)
        self.address = None
        self.answers = []  # (seqno, velocity) of each answer
        self.stop_flag = None
        self.stop_when = None
        self.stopped_at = None  # the seqno of the first message with the flag off
        self._done = threading.Event()
        self._thread = None

    def Start(self, address):
        self.address = address
        self._thread = threading.Thread(target=self._Run, daemon=True)
        self._thread.start()

    def Stop(self, flag, when):
        self.stop_flag, self.stop_when = flag, when

    def Close(self):
        self._done.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.socket.close()

    def _Run(self):
        seqno = 0
        planned = self.q.copy()
        blend = 1.0 - np.exp(-PERIOD / TAU)
        while not self._done.is_set():
            flags = {}
            if (self.stop_flag is not None and self.stopped_at is None
                    and self.stop_when(self)):
                self.stopped_at = seqno
            if self.stopped_at is not None:
                flags[self.stop_flag] = False
            reading = (self.q + self.bias
                       + self.ring[0] * math.sin(2 * math.pi * self.ring[1] * seqno * PERIOD)
                       + self.rng.uniform(-self.noise, self.noise, self.q.size))
            if self.quantum is not None:
                reading = self.quantum * np.round(reading / self.quantum)
            try:
                self.socket.sendto(MakeEgmRobot(
                    seqno=seqno, tm_ms=4 * seqno, position=reading,
                    **flags).SerializeToString(), self.address)
                data = self.socket.recv(4096)
            except socket.timeout:
                data = None  # the PC did not answer: the controller goes on
            except OSError:
                return
            if data is not None:
                message = EgmSensor()
                message.ParseFromString(data)
                answer = ParseEgmSensor(message)
                self.answers.append((seqno, answer.velocity))
                self.positions.append(answer.position)
                if self.stopped_at is None:
                    planned = answer.position
            if self.drift is not None:
                self.q = self.q + self.drift * PERIOD
            else:
                step = blend * (planned - self.q)
                cap = self.speed_cap(self) if callable(self.speed_cap) else self.speed_cap
                if cap is not None:
                    step = np.clip(step, -np.asarray(cap) * PERIOD, np.asarray(cap) * PERIOD)
                self.q = self.q + step
            if self.pause is not None and seqno == self.pause[0]:
                self._Pause()
                if len(self.pause) > 3:
                    self.q = self.q + np.asarray(self.pause[3])
                    planned = self.q.copy()
                if self.pause[2]:
                    seqno = -1
                self.pause = None
                self.answers_after_pause = len(self.positions)
            seqno += 1

    def _Pause(self):
        self._done.wait(self.pause[1])
        self.socket.setblocking(False)
        count = 0
        try:
            while True:
                self.socket.recv(4096)
                count += 1
        except (BlockingIOError, OSError):
            pass
        self.socket.settimeout(PERIOD)
        self.answers_in_pause = count

    def ZeroAnswersInARow(self) -> int:
        """Answers at zero speed since the last one that moved (0 before any moved)."""
        count = 0
        for _, velocity in reversed(self.answers):
            if np.any(velocity):
                return count
            count += 1
        return 0


# --- the rest test, on the EGM station alone -------------------------------------------

def EgmStationOnARamp(v):
    """(EgmStationHandle, Simulator) of the EGM station alone on loopback, its references
    a ramp from Q0 at ``v`` (rad/s), prepared to wait for a robot."""
    scenario = ScenarioReplace(LoadScenario(data="{}"), station=dataclasses.replace(
        EgmStation(), listen_host="127.0.0.1", listen_port=0,
        controller_host="127.0.0.1"))
    handle = MakeStation(scenario)
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", handle.diagram)
    chain = builder.AddSystem(RampReference(Q0, v))
    builder.Connect(chain.GetOutputPort("position"),
                    station.GetInputPort("position_reference"))
    builder.Connect(chain.GetOutputPort("velocity"),
                    station.GetInputPort("velocity_reference"))
    simulator = Simulator(builder.Build())
    handle.Prepare(simulator, initial_positions=Q0, realtime=False, transport=None,
                   say=lambda line: None)
    return handle, simulator


def _StationAtRest(robot) -> tuple[bool, float]:
    """The EGM station handle's rest test on ``robot``'s readings (the station holding
    Q0 at zero speed), after 0.2 s of them; and the largest |velocity_measured| (rad/s)
    then, the speed the loop reads off the same readings."""
    handle, simulator = EgmStationOnARamp(np.zeros(6))
    try:
        robot.Start(handle._transport.local_address())
        stepper, _ = handle.Connect(simulator, connect_timeout=2.0,
                                    stop_requested=lambda: None, say=lambda line: None)
        simulator.Initialize()
        stepper.AdvanceTo(0.2)
        context = simulator.get_context()
        at_rest = handle.AtRest(context)
        speed = np.abs(handle.diagram.GetOutputPort("velocity_measured").Eval(
            handle.diagram.GetMyContextFromRoot(context))).max()
        return at_rest, speed
    finally:
        robot.Close()
        handle.Close()


def test_a_resting_arm_with_encoder_noise_is_at_rest():
    at_rest, speed = _StationAtRest(LagRobot(Q0, noise=NOISE))
    # What the one-cycle difference reads: noise of ±NOISE, up to 2·NOISE/PERIOD; far
    # above the simulated station's speed bound (1e-4 rad/s), so rest cannot be a speed.
    assert speed > 1e-4
    assert at_rest


def test_a_servo_ringing_at_rest_is_at_rest_and_ringing_more_is_not():
    # An independent robot side's ±0.005 deg at 23 Hz (8.7e-5 rad): its readings
    # spread 1.7e-4 rad, more than REST_SPREAD, and a completed path sat 11 s at its
    # end, then "NOT completed". It drifts nowhere: at rest. Ringing by 3·REST_RINGING
    # is not an arm at rest.
    at_rest, _ = _StationAtRest(LagRobot(Q0, ring=(np.deg2rad(0.005), 23.0)))
    assert at_rest
    at_rest, _ = _StationAtRest(LagRobot(Q0, ring=(3 * REST_RINGING, 23.0)))
    assert not at_rest


@pytest.mark.parametrize("speed", [2 * REST_SPREAD / REST_WINDOW,
                                   10 * REST_SPREAD / REST_WINDOW])
def test_a_slowly_moving_arm_is_not_at_rest(speed):
    # Over the window the arm moves twice (ten times) REST_SPREAD, more than the noise
    # (at most 2·NOISE) can take back.
    drift = np.zeros(6)
    drift[2] = speed
    at_rest, _ = _StationAtRest(LagRobot(Q0, noise=NOISE, drift=drift))
    assert not at_rest


# A controller reporting joints to 0.01 deg: one step of its readings is 1.7 REST_SPREAD.
QUANTUM = np.deg2rad(0.01)


def _OnAStepBoundary(q):
    # Halfway between two of the reported values: noise of ±NOISE flips the last digit.
    return QUANTUM * (np.floor(q / QUANTUM) + 0.5)


def test_a_resting_arm_reported_in_coarse_steps_is_at_rest():
    # Its last digit flips from message to message: the spread is one step, more than
    # REST_SPREAD, within REST_SPREAD plus the step the readings show.
    assert QUANTUM > REST_SPREAD
    # (Standing still there: drift 0 follows no answer.)
    robot = LagRobot(_OnAStepBoundary(Q0), noise=NOISE, quantum=QUANTUM,
                     drift=np.zeros(6))
    at_rest, _ = _StationAtRest(robot)
    assert at_rest


@pytest.mark.parametrize("steps", [2, 5])
def test_a_slowly_moving_arm_reported_in_coarse_steps_is_not_at_rest(steps):
    # Over the window the reading moves by ``steps`` of its steps; the allowance is one.
    drift = np.zeros(6)
    drift[2] = (steps * QUANTUM + REST_SPREAD) / REST_WINDOW
    at_rest, _ = _StationAtRest(LagRobot(Q0, noise=NOISE, drift=drift, quantum=QUANTUM))
    assert not at_rest


# --- whole runs ------------------------------------------------------------------------

def ShortScenario(time_margin=3.0):
    # A short stretch of a helix (about 15 mm at 10 mm/s), the tool pointing down.
    scenario = LoadScenario(data=f"""
robot: irb120
workpiece: none
X_WP: {{translation: [0.35, -0.06, 0.12]}}
path:
  source: helix
  generator_args: {{radius: 0.04, pitch: 0.02, turns: 0.06}}
  use_normals: false
  speed: 0.01
time_margin: {time_margin}
""")
    # Resuming after a silence: on a loaded machine this process stalls now and then for
    # 60 ms or more (an outage by the supervisor's measure; see test_egm_end_to_end).
    scenario.station = EgmStation(listen_host="127.0.0.1", listen_port=0,
                                  controller_host="127.0.0.1", resume_after_silence=True)
    return scenario


def Run(tmp_path, robot, lines, scenario=None, **options):
    """RunScenario of ``scenario`` (default ShortScenario()) against ``robot`` (started
    once the run listens), its progress lines appended to ``lines`` as they come (a
    robot's stop trigger may read them); the result, or the SimulationError."""
    scenario = ShortScenario() if scenario is None else scenario
    transport = OpenEgmTransport(scenario.station)

    def Progress(line):
        lines.append(line)
        if line.startswith("waiting for the robot's EGM messages"):
            robot.Start(transport.local_address())

    try:
        return RunScenario(scenario, out_dir=tmp_path / "run", transport=transport,
                           save_figures=False, progress=Progress, **options)
    except SimulationError as e:
        return e
    finally:
        robot.Close()
        transport.Close()


def AnswersOnThePath(robot, lines, _start={}):
    """The robot's answers since the run said it follows the path (None before)."""
    if "following the path" not in lines:
        return None
    return len(robot.answers) - _start.setdefault(id(robot), len(robot.answers))


def EndNotes(lines):
    return [line for line in lines if line.startswith("the robot ended EGM")]


def test_a_run_with_noisy_feedback_ends_soon_after_the_path(tmp_path):
    robot = LagRobot(HomePositions("irb120"), noise=RUN_NOISE)
    result = Run(tmp_path, robot, [])
    assert not isinstance(result, Exception), result
    assert result.metrics["path_completed"], result.metrics["reasons"]
    log = result.log
    finished = log.t[np.argmax(log.finished > 0.5)]
    # After the controller finished: the next chunk's check (at most _CHUNK later), if
    # the arm still settled then one more chunk, each with its rest window; then the
    # hold; plus a cycle. (The arm's lag, TAU, settles it to noise well within a chunk.)
    # Judged by the readings' speed the run waits for its time limit, 3 s later.
    assert log.t[-1] - finished <= 2 * (_CHUNK + REST_WINDOW) + HOLD_TIME + PERIOD
    assert result.metrics["egm_ended_by_robot"] is None


def test_the_wait_for_the_robot_holds_the_first_reading_not_each_reading(tmp_path):
    # Independent robot side: while the run waited (the robot's cycle measured, its
    # readiness), every answer echoed the newest reading. A reading that differs from
    # the servo's own position by a bias b then walks the arm b a cycle: here 1e-4 rad,
    # 2.4e-3 rad over the 24 messages that measure the cycle.
    q0 = HomePositions("irb120")
    robot = LagRobot(q0, noise=RUN_NOISE, bias=np.full(6, 1e-4))
    lines = []
    result = Run(tmp_path, robot, lines)
    assert not isinstance(result, Exception), result
    moving = next(k for k, (_, velocity) in enumerate(robot.answers) if np.any(velocity))
    assert moving >= 24, moving
    waited = np.array(robot.positions[:moving])
    np.testing.assert_array_equal(waited, np.broadcast_to(waited[0], waited.shape))
    # That command is the first reading: where the arm stood, with its bias.
    np.testing.assert_allclose(waited[0], q0 + 1e-4, atol=2 * RUN_NOISE)


def test_an_arm_never_at_rest_after_the_path_ends_the_run_at_its_limit_saying_why(
        tmp_path):
    # Readings noisier than any arm at rest (±3 REST_SPREAD): done, the run can only
    # end at its time limit, and says so instead of passing for the path's own time.
    robot = LagRobot(HomePositions("irb120"), noise=3 * REST_SPREAD)
    lines = []
    result = Run(tmp_path, robot, lines, scenario=ShortScenario(time_margin=1.0))
    # (The metrics judge such readings as motion too: not "stopped", so not completed.)
    assert not isinstance(result, Exception), result
    log = result.log
    assert np.any(log.finished > 0.5)
    said = [line for line in lines if line.startswith("the path was done at t = ")]
    assert len(said) == 1, lines
    assert "not judged at rest by the time limit" in said[0]
    assert "readings spread" in said[0] and "more than an arm at rest rings" in said[0]


@pytest.mark.parametrize("flag, named", [
    ("rapid_running", "the RAPID program is not running"),
    ("motors_on", "motors are off"),
    ("mci_running", "EGM motion is not running")])
def test_the_robot_ending_egm_in_the_final_hold_ends_a_completed_run(tmp_path, flag,
                                                                     named):
    # Noise-free readings: the run reaches rest and holds by any rest test.
    robot = LagRobot(HomePositions("irb120"), noise=0.0)
    lines = []
    # After the path the answers are at zero speed; the rest check ends within
    # _CHUNK + REST_WINDOW of that (twice that if the arm still settled at the first),
    # the hold then lasts hold_time: a stop 0.2 s later than the checks is in the hold.
    hold_time = 3.0
    in_hold = 2 * (_CHUNK + REST_WINDOW) + 0.2
    robot.Stop(flag, lambda r: AnswersOnThePath(r, lines) is not None
               and r.ZeroAnswersInARow() * PERIOD > in_hold)
    result = Run(tmp_path, robot, lines, hold_time=hold_time)
    assert robot.stopped_at is not None, "the robot never stopped"
    assert not isinstance(result, Exception), result
    assert result.metrics["path_completed"], result.metrics["reasons"]
    assert "error" not in result.metrics
    notes = EndNotes(lines)
    assert len(notes) == 1, lines
    assert "after the path was done" in notes[0] and named in notes[0]
    assert named in result.metrics["egm_ended_by_robot"]
    # It ended on the stop, well before the hold's end.
    log = result.log
    assert log.t[-1] - log.t[np.argmax(log.finished > 0.5)] < hold_time


def test_the_robot_ending_egm_mid_path_is_still_an_error(tmp_path):
    robot = LagRobot(HomePositions("irb120"), noise=RUN_NOISE)
    lines = []
    # 0.6 s into the path (about 1.5 s long with its ramps): the arm is moving.
    robot.Stop("rapid_running",
               lambda r: (AnswersOnThePath(r, lines) or 0) * PERIOD > 0.6)
    result = Run(tmp_path, robot, lines)
    assert robot.stopped_at is not None, "the robot never stopped"
    assert isinstance(result, SimulationError), result
    assert "the RAPID program is not running" in str(result)
    assert not result.metrics["path_completed"]
    assert not EndNotes(lines)
