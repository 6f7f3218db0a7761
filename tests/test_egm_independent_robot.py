"""The PC against a robot side that is not fake-controller: a minimal EGM controller
written in this file from egm.proto alone (abb_robot_client's compiled messages), in its
own process over loopback UDP.

fake-controller and the PC were written by the same hands, so a habit they share (a
field always set, a counter that starts at zero) would pass every other test. This robot
keeps its own 4 ms clock, starts its seqno and header.tm a little before they wrap
(uint32), follows planned.joints through two cycles of delay and a 6 ms first-order
lag, ignores speedRef, and ends its session after 1 s without an answer. Variants: one
that reports every state and a Cartesian pose that is not the PC's TCP (a real
controller's is the active tool's, in its work object: never to be steered on), and a
minimal one that sends only header.seqno and feedBack.joints (every other field of
EgmRobot is optional). Each must run the path to the end and leave the arm at rest."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from drake_pathfollow.models import GetRobotLimits, MakeRobotPlant
from drake_pathfollow.runs.run_on_robot import RunScenario
from drake_pathfollow.station.egm_settings import OpenEgmTransport
from test_egm_end_to_end import CheckOnThePath, ShortBladeScenario, StartJoints

PERIOD = 0.004
PLANT = MakeRobotPlant("irb120")
LIMITS = GetRobotLimits(PLANT, PLANT.GetJointByName("joint_1").model_instance())

# argv: PC port, variant ("full" or "minimal"), log CSV, then the six initial joints
# (deg). Writes one row per cycle: its time, seqno, whether an answer came since the
# last cycle, the joints it reports and the last reference and speed reference taken.
ROBOT = r"""
import math, socket, sys, time
from abb_robot_client._egm_protobuf import egm_pb2

port, variant, log_name = int(sys.argv[1]), sys.argv[2], sys.argv[3]
q = [float(x) for x in sys.argv[4:10]]
# Its cycle, lag, comm timeout, the longest it waits for a first answer, and its end.
T, TAU, COMM_TIMEOUT, FIRST_ANSWER, LIMIT = 0.004, 0.006, 1.0, 10.0, 120.0
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
sock.setblocking(False)
reference, speed = list(q), [0.0] * 6
delayed = [list(q), list(q)]
seqno, tm = 2**32 - 50, 2**32 - 300
start = time.monotonic()
last_answer = None
log = open(log_name, "w", newline="")
log.write("t,seqno,answered," + ",".join(f"q{i}" for i in range(6)) + ","
          + ",".join(f"r{i}" for i in range(6)) + ","
          + ",".join(f"v{i}" for i in range(6)) + "\n")
k = 0
while True:
    now = time.monotonic()
    if now - start > LIMIT or (last_answer is None and now - start > FIRST_ANSWER) or (
            last_answer is not None and now - last_answer > COMM_TIMEOUT):
        break
    answered = 0
    while True:
        try:
            data, _ = sock.recvfrom(65536)
        except BlockingIOError:
            break
        sensor = egm_pb2.EgmSensor()
        sensor.ParseFromString(data)
        if len(sensor.planned.joints.joints) == 6:
            reference = list(sensor.planned.joints.joints)
            speed = (list(sensor.speedRef.joints.joints)
                     if len(sensor.speedRef.joints.joints) == 6 else [0.0] * 6)
            answered = 1
    if answered:
        last_answer = now
    delayed.append(list(reference))
    target = delayed.pop(0)
    gain = 1.0 - math.exp(-T / TAU)
    q = [a + (b - a) * gain for a, b in zip(q, target)]
    robot = egm_pb2.EgmRobot()
    robot.header.seqno = seqno % 2**32
    robot.feedBack.joints.joints.extend(q)
    if variant == "full":
        robot.header.tm = tm % 2**32
        robot.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
        robot.planned.joints.joints.extend(reference)
        pose = robot.feedBack.cartesian
        pose.pos.x, pose.pos.y, pose.pos.z = 812.0, -40.0, 933.0
        pose.orient.u0, pose.orient.u1, pose.orient.u2, pose.orient.u3 = 1.0, 0.0, 0.0, 0.0
        robot.motorState.state = egm_pb2.EgmMotorState.MOTORS_ON
        robot.mciState.state = egm_pb2.EgmMCIState.MCI_RUNNING
        robot.rapidExecState.state = egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
        robot.mciConvergenceMet = False
        robot.utilizationRate = 12.5
    sock.sendto(robot.SerializeToString(), ("127.0.0.1", port))
    log.write(f"{now - start:.6f},{seqno % 2**32},{answered},"
              + ",".join(f"{x:.9f}" for x in q + reference) + ","
              + ",".join(f"{x:.6f}" for x in speed) + "\n")
    seqno, tm, k = seqno + 1, tm + 4, k + 1
    pause = start + k * T - time.monotonic()
    if pause > 0:
        time.sleep(pause)
log.close()
"""


def RunAgainstTheRobot(tmp_path, variant):
    scenario = ShortBladeScenario()
    # 2 mm beside the path, not 5: on the tool sooner (ln(4)/|beta_s| = 0.7 s against
    # 1.2 s), so the 60 mm path leaves a tracking window after the approach settles.
    scenario.start_offset = [0.0, -0.002, 0.0]
    transport = OpenEgmTransport(scenario.station)
    port = transport.local_address()[1]
    joints = StartJoints(scenario)[1:]
    log_csv = tmp_path / "robot.csv"
    robot, lines = [], []

    def Progress(line):
        lines.append(line)
        if not robot and line.startswith("waiting for the robot's EGM messages"):
            robot.append(subprocess.Popen(
                [sys.executable, "-c", ROBOT, str(port), variant, str(log_csv), *joints],
                stderr=subprocess.PIPE, text=True))

    try:
        result = RunScenario(scenario, out_dir=tmp_path / "run", transport=transport,
                             save_figures=False, progress=Progress)
    finally:
        if robot:
            # Its session ends by itself, 1 s after the last answer (10 s without one).
            try:
                _, err = robot[0].communicate(timeout=30)
            except subprocess.TimeoutExpired:
                robot[0].kill()
                _, err = robot[0].communicate()
            assert robot[0].returncode == 0, err
    with open(log_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    log = {key: np.array([float(row[key]) for row in rows]) for key in rows[0]}
    return result, log, lines


def Columns(log, prefix):
    return np.column_stack([log[f"{prefix}{i}"] for i in range(6)])


@pytest.mark.parametrize("variant", ["full", "minimal"])
def test_a_robot_written_from_the_protocol_alone_runs_the_path_to_rest(tmp_path, variant):
    result, log, lines = RunAgainstTheRobot(tmp_path, variant)
    m = result.metrics
    assert m["path_completed"], (m["reasons"], lines)
    assert m["egm_supervisor"].endswith(": ok"), m["egm_supervisor"]
    # Measured on this robot's feedback (the metrics are on the robot's joints: the
    # Cartesian pose it reports is not looked at).
    CheckOnThePath(m)
    # Its seqno wrapped 50 messages in; the run counted nothing lost or refused for it.
    assert np.any(np.diff(log["seqno"]) < 0)
    assert m["egm_counters"]["dropped_seqno_jump"] == 0
    assert m["egm_counters"]["dropped_out_of_order"] == 0
    assert m["egm_tm_absent"] is (variant == "minimal")
    # The full robot reports planned = the newest reference it took: within the PC's
    # own answers, never said to be off them.
    assert m["egm_planned_off_cycles"] == 0
    assert not any("the robot's planned joints" in line for line in lines)
    if variant == "full":
        # header.tm wrapped 75 messages in: the robot's time ran on, not back 49 days.
        assert m["egm_robot_period_tm_s"] == pytest.approx(PERIOD, rel=1e-6)
        assert m["egm_utilization_max_percent"] == pytest.approx(12.5)
    else:
        assert any("carry no header.tm" in line for line in lines), lines
        assert any("not reported" in line for line in lines), lines
    answered = log["answered"] == 1
    reference = Columns(log, "r")[answered]
    speed = Columns(log, "v")[answered]
    # No reference ever steps farther in a cycle than the joint can move (deg): a cycle
    # the PC missed leaves the previous reference in place, it is never caught up on.
    steps = np.abs(np.diff(reference, axis=0))
    reach = np.rad2deg(LIMITS.velocity) * PERIOD * 1.05
    assert np.all(steps <= reach), steps.max(axis=0)
    # At rest at the end: the last answers ask for no speed and keep one position, and
    # the arm settles on it (the robot's lag: 2 cycles and 6 ms).
    assert np.all(speed[-5:] == 0.0), speed[-5:]
    assert np.all(reference[-5:] == reference[-1]), reference[-5:]
    q_end = Columns(log, "q")[-1]
    assert np.all(np.abs(q_end - reference[-1]) <= 1e-6), q_end - reference[-1]
