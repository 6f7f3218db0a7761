"""End to end over loopback UDP: fake-controller in its own process playing the ABB
controller, the path-following diagram driven by its messages in this one.

Real time, so the tests judge what the protocol and the code guarantee, not what one
machine measured: every path completes, the robot-side log (the fake controller's CSV)
shows what the arm was told and did, faults end the run naming their cause, and the
PC's socket is bound once (port 0) and handed to the run (no probe-then-bind race)."""

import csv
import dataclasses
import math
import re
import signal
import subprocess
import sys
import time

import numpy as np

from drake_pathfollow.models import GetRobotLimits, MakeRobotPlant
from drake_pathfollow.planning.plan_run import PlanRun
from drake_pathfollow.runs.run_on_robot import RobotNotReady, RunScenario
from drake_pathfollow.scenario import EgmStation, LoadScenario
from drake_pathfollow.runs.simulate import SimulationError
from drake_pathfollow.station.egm_settings import OpenEgmTransport
from conftest import TRACKING_BOUND

# The path speed of the runs that measure the arm's speed on the path: at 10 mm/s the
# ramps from rest and to the stop (0.3 s each at max_acceleration) leave most of the
# 60 mm steady. The runs about faults and the protocol go at FAULT_SPEED: half the time.
SPEED = 0.01
FAULT_SPEED = 0.02
PLANT = MakeRobotPlant("irb120")
LIMITS = GetRobotLimits(PLANT, PLANT.GetJointByName("joint_1").model_instance())


def ShortBladeScenario(passes: int = 1, resume_after_silence: bool = True, *,
                       speed: float = FAULT_SPEED, **station):
    # One pass over the blade (60 mm) at ``speed``, starting 5 mm beside the path.
    # The fake controller's lag is 8 ms + 6 ms, plus one EGM cycle: the latency the
    # controller compensates (the EGM station cannot know it, as on a real cell).
    # Resuming after a silence unless a test is about not resuming: on a loaded machine
    # the fake controller's own process stalls now and then for 60 ms or more (an
    # outage by the supervisor's measure, which would end a run that does not resume).
    scenario = LoadScenario(data="""
path: {source: blade_raster, generator_args: {passes: PASSES}, speed: SPEED}
controller: {latency_compensation: 0.018}
start_offset: [0.0, -0.005, 0.0]
""".replace("PASSES", str(passes)).replace("SPEED", str(speed)))
    scenario.station = EgmStation(listen_host="127.0.0.1", listen_port=0,
                                  controller_host="127.0.0.1",
                                  resume_after_silence=resume_after_silence, **station)
    return scenario


class FakeControllerProcess:
    """`python -m drake_pathfollow.egm.fake_controller` in a subprocess, logging every
    cycle to a CSV, stopped with SIGINT."""

    def __init__(self, port: int, log_csv, *options: str):
        self.log_csv = log_csv
        self.process = subprocess.Popen(
            [sys.executable, "-m", "drake_pathfollow.egm.fake_controller", "--target",
             f"127.0.0.1:{port}", "--duration", "60", "--log-csv", str(log_csv),
             *options],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def Stop(self) -> str:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        out, err = self.process.communicate(timeout=20)
        assert self.process.returncode == 0, err
        return out

    def Log(self) -> dict:
        with open(self.log_csv, newline="") as f:
            rows = list(csv.DictReader(f))
        return {key: np.array([float(row[key]) for row in rows]) for key in rows[0]}


_START_JOINTS_DEG = {}


def StartJoints(scenario) -> tuple[str, ...]:
    """``--initial-joints`` of a fake controller whose arm stands at ``scenario``'s
    planned start pose: the move to the start then takes its shortest (0.5 s and the
    0.3 s settling, against ~3.7 s from the home pose), which the tests that are not
    about the move need not wait for. Planned once per scenario."""
    key = repr(dataclasses.replace(scenario, station=None))
    if key not in _START_JOINTS_DEG:
        _START_JOINTS_DEG[key] = tuple(
            f"{q:.9f}" for q in np.rad2deg(PlanRun(scenario).q_start))
    return ("--initial-joints", *_START_JOINTS_DEG[key])


def Run(tmp_path, scenario, *options, progress=None, from_home=False, robot_progress=None,
        **run_options):
    """Runs ``scenario`` against a fake controller with ``options``; returns (result or
    the exception, fake controller's summary line, the fake controller). The fake arm
    stands at the scenario's start pose (StartJoints) unless ``from_home`` or
    ``options`` give its joints.

    The fake controller starts when the run says it waits for the robot, as RAPID starts
    EGM once the PC listens: started earlier, its datagrams would queue while the
    diagram is built (it waits for the PC's first answer, --wait-for-pc-s, but the
    fault times counted from its start would then fall elsewhere)."""
    if not from_home and "--initial-joints" not in options:
        options = (*options, *StartJoints(scenario))
    transport = OpenEgmTransport(scenario.station)
    port = transport.local_address()[1]
    fake = []

    def Progress(line):
        if not fake and line.startswith("waiting for the robot's EGM messages"):
            fake.append(FakeControllerProcess(port, tmp_path / "robot.csv", *options))
        if progress is not None:
            progress(line)
        if robot_progress is not None and fake:
            robot_progress(line, fake[0])

    outcome = None
    try:
        outcome = RunScenario(scenario, out_dir=tmp_path / "run", transport=transport,
                              save_figures=False, progress=Progress, **run_options)
    except (SimulationError, RobotNotReady) as e:
        outcome = e
    finally:
        summary = fake[0].Stop() if fake else ""
    assert fake, f"the run never waited for the robot: {outcome}"
    return outcome, summary, fake[0]


def RobotMeanSpeed(log, window):
    """The robot's own mean TCP speed over ``window`` (m/s): the distance its true TCP
    travelled over the time it took (per-cycle speeds jitter with the answers' timing,
    and the mean of their norms is biased upwards)."""
    p = np.column_stack([log["p_WE_x"], log["p_WE_y"], log["p_WE_z"]])
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)[window]
    return steps.sum() / np.diff(log["time"])[window].sum()


# How long the controller's speed command must have been at the path speed before a
# robot row counts as steady: more than the command's way to the arm (one cycle of
# transport, the controller's 8 ms delay and 3 of its 6 ms time constants).
STEADY_AFTER = 0.05


def RobotWindow(log, result, fraction=(0.2, 0.8)):
    """Robot log rows within the middle of the path (by the PC's log, on the robot's
    time: the PC's t = 0 is the message with header.tm = egm_first_tm_ms) during which
    the PC commanded the path speed: a hold (after a stall of the PC or of the fake
    controller's process, each counted) and the ramp back to speed are left out."""
    t_pc = result.log.t
    t0 = result.metrics["egm_first_tm_ms"] * 1e-3
    start, end = t_pc[0] + fraction[0] * np.ptp(t_pc), t_pc[0] + fraction[1] * np.ptp(t_pc)
    t_robot = log["time"][1:] - t0
    middle = (t_robot >= start) & (t_robot <= end)
    at_speed = (result.log.speed_command >= (1 - 1e-9) * SPEED).astype(float)
    # Steady: the command at speed at every PC tick of the STEADY_AFTER before the row.
    steady = np.ones_like(middle)
    for delay in np.arange(0.0, STEADY_AFTER + 1e-9, 0.004):
        steady &= np.interp(t_robot - delay, t_pc, at_speed) >= 1.0
    window = middle & steady
    # Holds are rare: the window still covers most of the middle of the path.
    assert window.sum() >= 0.5 * middle.sum(), (window.sum(), middle.sum())
    return window




def CheckOnThePath(m):
    """The tool, once converged, stayed within the converging threshold (no excursion)
    and, once the approach had settled, within the contract's tracking bound.

    Not a bound on ``cross_track_rms_m``: over a short steady window that is the
    approach's tail, from the 0.5 mm threshold down at |beta_s| (0.197 mm over this
    path's 1.6 s at 20 mm/s by the exponential alone), and a few ms of the robot's lag
    or a loaded machine's late ticks move it by 5 %: it measures the window, not the
    following."""
    assert m["excursions"] == 0, (m["excursions"], m["excursion_max_m"])
    assert m["tracking_cross_track_max_m"] is not None, m["reasons"]
    assert m["tracking_cross_track_max_m"] <= TRACKING_BOUND, m["tracking_cross_track_max_m"]


def CheckHoldsAreStalls(m, max_missed_cycles=EgmStation().max_missed_cycles):
    """A hold only after max_missed_cycles unanswered in a row or a silence of the robot
    (the supervisor's rules): a run that held measured such a stall."""
    assert (m["egm_holds"] == 0 or m["egm_missed_in_a_row_max"] >= max_missed_cycles
            or m["egm_silent_ticks"] > 0), m


def test_short_blade_path_over_loopback(tmp_path):
    result, summary, fake = Run(tmp_path, ShortBladeScenario(speed=SPEED))
    assert not isinstance(result, Exception), result
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    CheckOnThePath(m)
    assert m["egm_clamped_cycles"] == 0
    # What the arm did, by its own log: the TCP at the path speed (the metrics are on
    # the robot's time and feedback, so they say the same).
    log = fake.Log()
    CheckHoldsAreStalls(m)
    assert abs(RobotMeanSpeed(log, RobotWindow(log, result)) - SPEED) <= 0.02 * SPEED
    # (Not the metrics' speed_mean_mps: a mean of per-sample speeds, which the feedback's
    # timing jitter under load biases upwards, 5 % with two busy cores beside the run.)
    assert "applied=0 " not in summary
    assert (tmp_path / "run" / "metrics.json").is_file()


def test_loss_and_jitter(tmp_path):
    # 5 % loss: lost datagrams are late cycles, counted, not held (three in a row, the
    # 12 ms watchdog timeout, happen about once in 8000 cycles).
    result, summary, _ = Run(tmp_path, ShortBladeScenario(resume_after_silence=True),
                             "--loss", "0.05", "--jitter-ms", "2", "--seed", "3")
    assert not isinstance(result, Exception), result
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["cross_track_max_overall_m"] <= 0.5e-3
    assert m["egm_lost_cycles"] > 0
    assert "dropped_by_loss=0 " not in summary


# The faults are timed from the PC's first correction (its loop is running): the arm,
# standing at the start pose (StartJoints), moves to it in 0.8 s with the settling, then
# follows the path (3 s a pass at FAULT_SPEED).
SILENCE_AT = 3.0
SILENCE = ("--silence-at", str(SILENCE_AT), "--silence-ms", "200", "--faults-from",
           "first-correction")


def test_silence_holds_decelerating_then_resumes(tmp_path):
    lines = []
    result, _, fake = Run(tmp_path, ShortBladeScenario(resume_after_silence=True),
                          *SILENCE, progress=lines.append)
    assert not isinstance(result, Exception), result
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["egm_holds"] >= 1 and m["egm_silent_ticks"] > 0
    log = fake.Log()
    v = np.column_stack([log[f"v_ref_{i}"] for i in range(1, 7)])
    applied = log["applied"] > 0.5
    t_first = log["time"][np.argmax(applied)]
    # Said when it happens, with its cause (new-user QA8: holds on the path said
    # nothing). SILENCE_AT after the first correction is on the path when the move to
    # the start pose takes its 0.8 s; a move held by a loaded PC (CI) ends later, and the
    # silence may then fall in the move: its line says it. On the robot's clock, the
    # PC's t = 0 is the message with header.tm = egm_first_tm_ms; the path's log starts
    # at its start.
    silence_pc = t_first + SILENCE_AT - m["egm_first_tm_ms"] * 1e-3
    if silence_pc >= result.log.t[0]:
        said = [line for line in lines
                if line.startswith("the station held the arm on the path")]
        assert any("the robot went silent for watchdog_timeout" in line
                   for line in said), lines
    else:
        said = [line for line in lines if line.startswith("held during the move")]
        assert any("the robot has been silent" in line for line in said), lines
    # While the robot was silent the PC went on answering its last address, each
    # correction slowing down by at most what the joints' acceleration allows in a
    # cycle, to rest: a hold decelerates, it never steps.
    silent = (applied & (log["time"] >= t_first + SILENCE_AT + 0.012)
              & (log["time"] < t_first + SILENCE_AT + 0.2))
    rows = np.flatnonzero(silent)
    assert rows.size > 10, "the PC did not answer during the silence"
    speeds = np.abs(v[rows])
    assert np.all(np.diff(speeds, axis=0) <= 1e-12)  # never faster
    assert not np.any(v[rows[-1]])  # at rest
    # Two corrections may fall into one robot cycle (the PC paces itself while the
    # robot is silent): a cycle more of deceleration between two applied rows.
    dt = np.diff(log["time"][rows])[:, None] + 0.004
    assert np.all(np.abs(np.diff(v[rows], axis=0)) <= LIMITS.acceleration * dt * 1.001)


def test_a_robot_that_stops_sending_once_the_path_is_done_ends_the_run_completed(
        tmp_path):
    # An independent robot side: EGMRunJoint returning (its \CondTime, \MaxTime) ends
    # the session without a word; the robot just stops sending. In the settling at the
    # path's end that was an abort (exit 1), in the hold after it nothing was said, by
    # 0.1 s of timing. Here the robot stops once the foot point is at the end, wherever
    # the run is then: the same verdict, said.
    lines = []

    def StopAtTheEnd(line, fake):
        lines.append(line)
        if "path 100.0 %" in line and fake.process.poll() is None:
            fake.process.send_signal(signal.SIGINT)

    result, _, _ = Run(tmp_path, ShortBladeScenario(), robot_progress=StopAtTheEnd)
    assert not isinstance(result, Exception), result
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    said = [line for line in lines if line.startswith("the robot ended EGM")]
    assert len(said) == 1, lines[-8:]
    assert "after the path was done (the robot has been silent for" in said[0], said
    assert m["egm_ended_by_robot"] == said[0]


def test_silence_ends_the_run_when_not_resuming(tmp_path):
    result, _, _ = Run(tmp_path, ShortBladeScenario(resume_after_silence=False), *SILENCE)
    assert isinstance(result, SimulationError)
    assert "resume_after_silence is false" in str(result)
    assert result.metrics is not None, "the silence came before the path started"
    assert not result.metrics["path_completed"]
    assert (tmp_path / "run" / "log.npz").is_file()


def test_a_hold_during_the_move_to_the_start_resumes_from_where_the_command_stopped(
        tmp_path):
    # 40 ms of silence (longer than the 12 ms watchdog timeout, shorter than an outage)
    # 0.8 s after the PC's first correction: the arm is in its move to the start.
    said = []
    result, summary, _ = Run(tmp_path, ShortBladeScenario(),
                             "--silence-at", "0.8", "--silence-ms", "40",
                             "--faults-from", "first-correction", progress=said.append,
                             from_home=True)
    assert "silenced=0 " not in summary
    assert not isinstance(result, Exception), result
    assert any("held" in line and "move" in line for line in said), said
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["cross_track_max_overall_m"] <= 0.5e-3


def test_run_refuses_to_start_with_motors_off(tmp_path):
    # (connect_timeout: the fake controller's own start, under load, comes within it.)
    said = []
    result, summary, _ = Run(tmp_path, ShortBladeScenario(), "--motors-off",
                             connect_timeout=6.0, progress=said.append)
    assert isinstance(result, RobotNotReady) and "motors are off" in str(result)
    # Its messages came: not the checklist for none (new-user audit).
    assert "no EGM messages" not in str(result), str(result)
    # Said as soon as its messages show it, once (not only at the timeout).
    not_ready = [line for line in said if line.startswith(
        "the robot's messages arrive but it is not ready to move: motors are off")]
    assert len(not_ready) == 1, said
    # The PC only answered with the arm's own position; nothing was logged.
    assert "applied=" in summary
    assert not (tmp_path / "run" / "log.npz").exists()


def _CheckRefusedAtTheLastCommand(result, fake, match):
    assert isinstance(result, SimulationError), result
    assert re.search(match, str(result)), str(result)
    metrics = result.metrics
    assert metrics is not None and not metrics["path_completed"]
    assert re.search(match, metrics["error"])
    # The robot's last corrections: zero speed at one position, the last commanded
    # braked to rest: from the speed it had when its last deceleration began, over at
    # least the time the joints' acceleration needs, never by a step to zero speed.
    # (Over that stretch, not per correction: a loaded PC's answers may fall several
    # into one robot cycle, each a braking step.)
    log = fake.Log()
    applied = np.flatnonzero(log["applied"] > 0.5)
    q_ref = np.column_stack([log[f"q_ref_{i}"] for i in range(1, 7)])[applied]
    v_ref = np.column_stack([log[f"v_ref_{i}"] for i in range(1, 7)])[applied]
    t = log["time"][applied]
    assert not np.any(v_ref[-3:])
    assert np.all(q_ref[-3:] == q_ref[-3])
    speed = np.abs(v_ref).max(axis=1)
    rest = int(np.flatnonzero(speed > 0)[-1]) + 1 if np.any(speed > 0) else 0
    start = rest
    while start > 0 and speed[start - 1] >= speed[start]:
        start -= 1
    needed = np.abs(v_ref[start]) / LIMITS.acceleration
    assert np.all(needed <= (t[rest] - t[start] + 0.004) * 1.001), (
        needed, t[rest] - t[start])


def test_a_feedback_jump_is_refused_not_chased(tmp_path):
    # A resolver glitch: joint 6 reads 30 deg more from 3 s into the PC's run on.
    result, summary, fake = Run(
        tmp_path, ShortBladeScenario(), "--feedback-offset-at", "3.0",
        "--feedback-offset-joint", "6", "--feedback-offset-deg", "30",
        "--faults-from", "first-correction")
    _CheckRefusedAtTheLastCommand(
        result, fake, r"joint 6 (reading jumped by|is [\d.]+ deg from the commanded)")
    assert "offset_feedback=0 " not in summary
    # The jump is measured against the last reading accepted. On a loaded machine that
    # may be several cycles old: the joint moved meanwhile, by no more than the bound the
    # message states (what it can move in that time). After a stall long enough for 30 deg
    # to be a possible move, the reading is accepted and the following error refuses it
    # at the next check instead: 30 deg off the command, within the following-error bound.
    error = str(result)
    jump = re.search(r"jumped by ([\d.]+) deg in one message, more than the ([\d.]+) deg",
                     error)
    following = re.search(r"is ([\d.]+) deg from the commanded position \(bound ([\d.]+) deg",
                          error)
    offset, bound = map(float, (jump or following).groups())
    assert abs(offset - 30.0) <= bound, error


def test_absurd_feedback_is_refused(tmp_path):
    result, _, fake = Run(
        tmp_path, ShortBladeScenario(), "--absurd-feedback-at", "3.0",
        "--absurd-feedback-joint", "6", "--faults-from", "first-correction")
    _CheckRefusedAtTheLastCommand(result, fake, "joint 6 at")
    assert "beyond its limit" in str(result)


def test_a_robot_that_reports_nonsense_from_the_start_is_never_answered(tmp_path):
    result, summary, fake = Run(
        tmp_path, ShortBladeScenario(), "--absurd-feedback-at", "0",
        "--absurd-feedback-joint", "2")
    assert isinstance(result, SimulationError), result
    assert "joint 2 at" in str(result) and "beyond its limit" in str(result)
    assert "joint 2 at" in result.metrics["error"]
    assert (tmp_path / "run" / "metrics.json").is_file()
    # Nothing was commanded: no position to hold is known.
    assert "applied=0 " in summary


def test_a_second_sender_port_cannot_take_the_session(tmp_path):
    # A well-formed EgmRobot from another port of the controller's host before the
    # controller's first, and copies of every datagram from it during the path.
    result, summary, _ = Run(tmp_path, ShortBladeScenario(), "--second-sender-first",
                             "--second-sender-at", "3.0", "--faults-from",
                             "first-correction")
    assert not isinstance(result, Exception), result
    assert result.metrics["path_completed"]
    assert result.metrics["egm_counters"]["dropped_other_port"] > 0
    assert "second_sender_received=0" in summary  # never answered


def test_a_far_ahead_seqno_does_not_end_the_session(tmp_path):
    result, summary, _ = Run(tmp_path, ShortBladeScenario(), "--seqno-jump-at", "3.0",
                             "--faults-from", "first-correction")
    assert not isinstance(result, Exception), result
    assert result.metrics["path_completed"]
    assert result.metrics["egm_counters"]["dropped_seqno_jump"] == 1
    assert "seqno_jumps=1" in summary


FLOOD = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.2", 0))
end = time.monotonic() + float(sys.argv[2])
junk = bytes(200)
while time.monotonic() < end:
    for _ in range(20):
        s.sendto(junk, ("127.0.0.1", int(sys.argv[1])))
    time.sleep(0.001)
"""


def test_a_flood_from_another_host_does_not_stall_the_loop(tmp_path):
    # Up to 20 000 datagrams a second from another address, the whole run long: each is
    # read and dropped, within a bounded drain, and the path completes as usual.
    scenario = ShortBladeScenario()
    transport = OpenEgmTransport(scenario.station)
    port = transport.local_address()[1]
    flood = subprocess.Popen([sys.executable, "-c", FLOOD, str(port), "30"])
    fake = FakeControllerProcess(port, tmp_path / "robot.csv", *StartJoints(scenario))
    try:
        result = RunScenario(scenario, out_dir=tmp_path / "run", transport=transport,
                             save_figures=False)
    finally:
        fake.Stop()
        flood.kill()
        flood.wait()
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["egm_counters"]["dropped_sender"] > 10000


def test_the_path_keeps_its_speed_with_a_core_kept_busy(tmp_path):
    # Another process keeps one of the cores busy (bounded: it ends itself after 60 s,
    # and is killed when the test ends). The loop computes on the newest message when
    # it falls behind, so the path completes at its speed.
    busy = subprocess.Popen([sys.executable, "-c", (
        "import time\nend = time.monotonic() + 60\n"
        "while time.monotonic() < end:\n    pass\n")])
    try:
        time.sleep(0.2)
        result, _, fake = Run(tmp_path, ShortBladeScenario(speed=SPEED))
    finally:
        busy.kill()
        busy.wait()
    assert not isinstance(result, Exception), result
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    # The arm's own mean speed: the distance its TCP travelled over the time. (The
    # metrics' speed_mean_mps averages per-sample speeds, which the answers' timing
    # jitter under load biases upwards by a few per cent.)
    log = fake.Log()
    CheckHoldsAreStalls(m)
    assert abs(RobotMeanSpeed(log, RobotWindow(log, result)) - SPEED) <= 0.02 * SPEED
    assert math.isfinite(m["egm_response_p99_s"])
    # Each reference sent is the previous one plus speedRef times the robot time between
    # them, late ticks included (the PC never ran ticks back to back). A log row at t
    # holds what the tick before it computed (Drake publishes a time's row before its
    # updates), so a step pairs with the interval before it.
    pc = result.log
    dq = np.diff(pc.q_command, axis=0)[1:]
    expected = pc.v_command[2:] * np.diff(pc.t)[:-1, None]
    moving = np.abs(expected) > 1e-7
    assert np.all(np.abs(dq - expected)[moving] <= 0.01 * np.abs(expected)[moving])
