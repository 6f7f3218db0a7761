"""The fake controller against a scripted PC (plain UDP sockets), hand-computed lag
samples and binomial bounds for the network faults."""

import argparse
import math
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from drake_pathfollow.egm.fake_controller import (
    AddFakeControllerArguments,
    ConfigFromArguments,
    FakeController,
    FakeControllerConfig,
    main,
)
from drake_pathfollow.egm.messages import (
    EgmRobot,
    MakeEgmRobot,
    MakeEgmSensor,
    ParseEgmRobot,
    egm_pb2,
)
from drake_pathfollow.models import GetRobotLimits, MakeRobotPlant, TcpFrame
from drake_pathfollow.station.egm_lag import EgmLagModel

PERIOD = 0.004
# Within the irb120's limits, away from J5 = 0, distinct per joint.
Q0_DEG = np.array([10.0, -20.0, 30.0, -40.0, 50.0, -60.0])
Q0 = np.deg2rad(Q0_DEG)
# rad -> deg -> rad through the wire's doubles: a few ulps of 3 rad.
WIRE_ATOL = 1e-12
# Six standard deviations of a binomial count: a seeded run either passes or not, but
# this bound is what any seed is expected to meet (P(fail) < 2e-9).
BINOMIAL_SIGMAS = 6


@pytest.fixture
def pc():
    """The PC's socket: the address the controller sends to."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    yield sock
    sock.close()


def _Controller(pc, **overrides) -> FakeController:
    settings = dict(target_port=pc.getsockname()[1], initial_positions=list(Q0))
    settings.update(overrides)
    return FakeController(FakeControllerConfig(**settings))


def _Drain(sock, timeout=0.0) -> list[tuple[bytes, tuple]]:
    """Every datagram waiting on ``sock``; waits up to ``timeout`` for the first one."""
    datagrams = []
    while select.select([sock], [], [], timeout if not datagrams else 0.0)[0]:
        datagrams.append(sock.recvfrom(65536))
    return datagrams


def _Parse(data: bytes) -> EgmRobot:
    message = EgmRobot()
    message.ParseFromString(data)
    return message


def _StepAndCollect(controller, pc, cycles) -> list[EgmRobot]:
    """Steps at t_k = k T (a synthetic clock) and collects what the PC receives, draining
    after every cycle so the socket's buffer never overflows."""
    received = []
    for k in range(cycles):
        controller.step(k * PERIOD)
        received += [_Parse(data) for data, _ in _Drain(pc)]
    received += [_Parse(data) for data, _ in _Drain(pc, timeout=0.05)]
    return received


def _WaitReadable(controller, timeout=1.0) -> None:
    # The PC's answer is on the way through loopback; the next cycle must see it.
    assert select.select([controller.udp_socket], [], [], timeout)[0], "no answer arrived"


def _Tcp(q) -> tuple[np.ndarray, np.ndarray]:
    """p_WE (mm) and quaternion (w, x, y, z) of the irb120 + sanding tool at q."""
    plant = MakeRobotPlant("irb120")
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    X_WE = TcpFrame(plant).CalcPoseInWorld(context)
    quaternion = X_WE.rotation().ToQuaternion()
    return 1000.0 * X_WE.translation(), np.array(
        [quaternion.w(), quaternion.x(), quaternion.y(), quaternion.z()])


def _RunInThread(controller):
    stop = threading.Event()
    result = {}
    thread = threading.Thread(target=lambda: result.update(summary=controller.run(stop)))
    thread.start()
    return thread, stop, result


def _RealTimeSession(controller, pc, answer=None):
    """Runs ``controller`` in real time in a thread and receives until 2 s of quiet;
    ``answer(message, sender)`` may reply to each datagram. Returns the arrivals
    [(monotonic time, EgmRobot, sender)], the session's summary and its thread."""
    thread, stop, result = _RunInThread(controller)
    arrivals = []
    try:
        pc.settimeout(2.0)
        while True:
            try:
                data, sender = pc.recvfrom(65536)
            except socket.timeout:
                break
            message = _Parse(data)
            arrivals.append((time.monotonic(), message, sender))
            if answer is not None:
                answer(message, sender)
    finally:
        stop.set()
        thread.join(timeout=5.0)
        controller.close()
    return arrivals, result["summary"], thread


def test_sends_valid_egm_robot_at_250_hz(pc):
    controller = _Controller(pc, duration=1.6, comm_timeout=5.0)
    arrivals, summary, thread = _RealTimeSession(controller, pc)
    assert not thread.is_alive()
    times = np.array([t for t, _, _ in arrivals])
    # One second well inside the run (away from start-up and the end): 250 ± 10 %.
    in_window = np.count_nonzero((times >= times[0] + 0.2) & (times < times[0] + 1.2))
    assert 225 <= in_window <= 275, in_window
    seqnos = [message.header.seqno for _, message, _ in arrivals]
    assert seqnos == list(range(len(seqnos)))
    assert summary.sent == len(arrivals)
    assert summary.last_seqno == seqnos[-1]
    assert arrivals[0][2] == controller.address
    p_expected, quaternion_expected = _Tcp(Q0)
    for _, message, _ in arrivals:
        assert message.header.mtype == egm_pb2.EgmHeader.MSGTYPE_DATA
        # Never commanded, the arm holds: the lag's rest is exact.
        np.testing.assert_allclose(message.feedBack.joints.joints, Q0_DEG, rtol=0,
                                   atol=1e-12)
        cartesian = message.feedBack.cartesian
        np.testing.assert_allclose([cartesian.pos.x, cartesian.pos.y, cartesian.pos.z],
                                   p_expected, rtol=0, atol=1e-9)
        np.testing.assert_allclose(
            [cartesian.orient.u0, cartesian.orient.u1, cartesian.orient.u2,
             cartesian.orient.u3], quaternion_expected, rtol=0, atol=1e-12)
        status = ParseEgmRobot(message)
        assert status.motors_on and status.mci_running and status.rapid_running
        assert status.utilization == 0.0
    tm = np.array([message.header.tm for _, message, _ in arrivals])
    assert np.all(np.diff(tm) >= 0)


def _ScriptedSession(controller, pc, cycles, command):
    """A PC answering each EgmRobot before the next cycle; ``command(seqno)`` gives
    (q_ref, v_ref). Returns the measured joints (rad) of each received message."""
    measured = []
    for k in range(cycles):
        controller.step(k * PERIOD)
        (data, sender), = _Drain(pc, timeout=1.0)
        message = _Parse(data)
        measured.append(ParseEgmRobot(message).position)
        q_ref, v_ref = command(message.header.seqno)
        pc.sendto(MakeEgmSensor(seqno=k, tm_ms=k * 4, position=q_ref,
                                velocity=v_ref).SerializeToString(), sender)
        _WaitReadable(controller)
    return np.array(measured)


def test_measured_joints_follow_the_lag_model(pc):
    controller = _Controller(pc, delay=0.008, time_constant=0.006)
    delta = np.array([0.01, -0.008, 0.006, -0.004, 0.003, 0.012])  # < v_max T each
    target = Q0 + delta
    measured = _ScriptedSession(controller, pc, 30,
                                lambda seqno: (target, np.zeros(6)))
    controller.close()
    # The answer to message 0 is sampled at cycle 1 (t_1); with D = 2 T it moves the
    # command from t_3 on: y(t_k) = q0 + Δ (1 − exp(−(k − 3) T / τ)), k >= 3.
    for k in (0, 1, 2, 3):
        np.testing.assert_allclose(measured[k], Q0, rtol=0, atol=WIRE_ATOL)
    for k in (4, 5, 10, 29):
        expected = Q0 + delta * (1 - math.exp(-(k - 3) * PERIOD / 0.006))
        np.testing.assert_allclose(measured[k], expected, rtol=0, atol=WIRE_ATOL)
    # The same as the shared lag model stepped with the references each cycle sampled.
    model = EgmLagModel(6, PERIOD, 0.008, 0.006)
    model.reset(Q0)
    expected = [model.step(Q0, np.zeros(6))[0]] + [
        model.step(target, np.zeros(6))[0] for _ in range(29)]
    np.testing.assert_allclose(measured, expected, rtol=0, atol=WIRE_ATOL)
    # The answer to the last message waits for a next cycle.
    assert controller.summary.applied == 29
    assert controller.summary.clamped_cycles == 0


def test_reference_beyond_a_joint_limit_is_clamped(pc):
    plant = MakeRobotPlant("irb120")
    limits = GetRobotLimits(plant, plant.GetJointByName("joint_1").model_instance())
    upper = limits.position_upper[0]
    q0 = Q0.copy()
    q0[0] = upper - 0.005  # within one cycle's step limit (v_max T = 0.017 rad)
    controller = _Controller(pc, initial_positions=list(q0))
    beyond = q0.copy()
    beyond[0] = upper + 0.5
    speed = np.zeros(6)
    speed[0] = 1.0  # also pushing outward
    measured = _ScriptedSession(controller, pc, 60, lambda seqno: (beyond, speed))
    controller.close()
    # Clamped to (upper, 0): y(t_k) = upper − 0.005 exp(−(k − 3) T / τ), never above.
    assert np.all(measured[:, 0] <= upper + WIRE_ATOL)
    for k in (4, 10, 59):
        expected = upper - 0.005 * math.exp(-(k - 3) * PERIOD / 0.006)
        assert measured[k, 0] == pytest.approx(expected, abs=WIRE_ATOL)
    np.testing.assert_allclose(measured[:, 1:], np.tile(q0[1:], (60, 1)), rtol=0,
                               atol=WIRE_ATOL)
    # Every cycle from the first answer on clamped joint 1.
    assert controller.summary.clamped_cycles == 59


def test_real_time_session_follows_the_lag_model_of_the_references_it_sampled(
        pc, tmp_path):
    # In real time which cycle samples an answer depends on the scheduler; the log says
    # which reference each cycle sampled, and the lag of those must be what was measured.
    log = tmp_path / "session.csv"
    controller = _Controller(pc, duration=0.4, log_csv=str(log))
    ramp_speed = np.array([0.5, -0.4, 0.3, -0.2, 0.1, 0.6])  # rad/s, < v_max

    def AnswerWithRamp(message, sender):
        seqno = message.header.seqno
        # A ramp from Q0 with its speed as the speed reference.
        pc.sendto(MakeEgmSensor(seqno=seqno, tm_ms=0,
                                position=Q0 + ramp_speed * PERIOD * (seqno + 1),
                                velocity=ramp_speed).SerializeToString(), sender)

    arrivals, summary, _ = _RealTimeSession(controller, pc, AnswerWithRamp)
    received = [ParseEgmRobot(message).position for _, message, _ in arrivals]
    rows = np.loadtxt(log, delimiter=",", skiprows=1)
    q_logged, q_ref_logged = rows[:, 1:7], rows[:, 7:13]
    assert summary.applied > 50
    np.testing.assert_allclose(np.array(received), q_logged, rtol=0, atol=WIRE_ATOL)
    model = EgmLagModel(6, PERIOD, 0.008, 0.006)
    model.reset(Q0)
    expected = []
    for q_ref in q_ref_logged:
        # Before the first answer the controller holds at Q0 with speed 0; every answer
        # is off Q0 (the ramp starts one step in) with the ramp's speed.
        v_ref = np.zeros(6) if np.array_equal(q_ref, Q0) else ramp_speed
        expected.append(model.step(q_ref, v_ref)[0])
    # The speed crosses the wire in deg/s: a few ulps, times a few cycles of lag.
    np.testing.assert_allclose(q_logged, expected, rtol=0, atol=1e-9)


def test_loss_drops_about_the_fraction(pc):
    cycles = 2000
    controller = _Controller(pc, loss=0.5, seed=3, comm_timeout=100.0)
    received = _StepAndCollect(controller, pc, cycles)
    controller.close()
    summary = controller.summary
    assert abs(summary.dropped_by_loss - cycles * 0.5) <= BINOMIAL_SIGMAS * math.sqrt(
        cycles * 0.25)
    assert len(received) == summary.sent == cycles - summary.dropped_by_loss
    seqnos = [message.header.seqno for message in received]
    # The survivors arrive in order, with gaps where datagrams were lost.
    assert all(b > a for a, b in zip(seqnos, seqnos[1:]))
    assert summary.last_seqno == cycles - 1


def test_duplicate_sends_repeats_with_the_same_seqno(pc):
    cycles = 1000
    controller = _Controller(pc, duplicate=0.25, seed=5, comm_timeout=100.0)
    received = _StepAndCollect(controller, pc, cycles)
    controller.close()
    summary = controller.summary
    seqnos = [message.header.seqno for message in received]
    counts = np.bincount(seqnos, minlength=cycles)
    assert set(counts) == {1, 2}
    assert np.count_nonzero(counts == 2) == summary.duplicated
    assert abs(summary.duplicated - cycles * 0.25) <= BINOMIAL_SIGMAS * math.sqrt(
        cycles * 0.25 * 0.75)
    # A repeat follows its original directly and is the same datagram.
    for i in np.flatnonzero(np.diff(seqnos) == 0):
        assert received[i] == received[i + 1]
    assert len(received) == summary.sent == cycles + summary.duplicated


def test_reorder_swaps_with_the_next_datagram(pc):
    cycles = 1000
    controller = _Controller(pc, reorder=0.2, seed=7, comm_timeout=100.0)
    received = _StepAndCollect(controller, pc, cycles)
    summary = controller.Finish("stopped")
    controller.close()
    seqnos = [message.header.seqno for message in received]
    swaps = [i for i in range(len(seqnos) - 1) if seqnos[i] > seqnos[i + 1]]
    assert all(seqnos[i] == seqnos[i + 1] + 1 for i in swaps)
    # One held back at the very end is never sent.
    assert len(swaps) + summary.in_flight_at_end == summary.reordered
    assert sorted(seqnos) == list(range(cycles - summary.in_flight_at_end))
    assert abs(summary.reordered - cycles * 0.2) <= BINOMIAL_SIGMAS * math.sqrt(
        cycles * 0.2 * 0.8)


def test_network_delay_and_jitter_hold_each_datagram(pc):
    delay, jitter = 0.020, 0.010
    controller = _Controller(pc, network_delay=delay, jitter=jitter, seed=11,
                             comm_timeout=100.0)
    ages = []
    seqnos = []
    cycles = 500
    for k in range(cycles):
        now = k * PERIOD
        controller.step(now)
        for data, _ in _Drain(pc):
            message = _Parse(data)
            seqnos.append(message.header.seqno)
            ages.append(now - message.header.tm / 1000.0)
    summary = controller.Finish("stopped")
    controller.close()
    # Sent at the first cycle at or after release (cycles are the only sending times
    # when stepping by hand): age in [N, N + J + T].
    ages = np.array(ages)
    assert ages.min() >= delay - 1e-9
    assert ages.max() <= delay + jitter + PERIOD + 1e-9
    # Jitter longer than a cycle reorders some datagrams; none is lost.
    assert any(b < a for a, b in zip(seqnos, seqnos[1:]))
    assert sorted(seqnos) == list(range(len(seqnos)))
    assert len(seqnos) + summary.in_flight_at_end == cycles


def test_silence_leaves_a_gap_in_receive_times(pc):
    silence_at, silence = 0.3, 0.2
    controller = _Controller(pc, duration=0.8, comm_timeout=5.0, silence_at=silence_at,
                             silence_duration=silence)
    arrivals, summary, _ = _RealTimeSession(controller, pc)
    arrivals = [(t, message.header) for t, message, _ in arrivals]
    times = np.array([t for t, _ in arrivals])
    gaps = np.diff(times)
    largest = int(np.argmax(gaps))
    # Cycles fall every T, so the silence loses the cycles in [S, S + N): the gap between
    # the neighbours is N ± T; 30 ms more covers a loaded machine waking late once.
    assert silence - PERIOD - 0.002 <= gaps[largest] <= silence + PERIOD + 0.030
    # On the sender's clock too: the last message before and the first after.
    before, after = arrivals[largest][1], arrivals[largest + 1][1]
    assert before.tm < 1000 * silence_at <= after.tm - 1000 * silence + 1
    # The other gaps are cycles.
    assert np.sort(gaps)[-2] < 0.05
    assert summary.silenced == after.seqno - before.seqno - 1
    assert 45 <= summary.silenced <= 55  # N / T = 50 cycles


def test_silence_can_count_from_the_first_correction(pc):
    # The PC first answers before cycle 5 (t = 20 ms): the 12 ms silence from 8 ms after
    # that loses cycles 7, 8 and 9 (t = 28, 32, 36 ms); counted from the start it would
    # have lost cycles 2, 3 and 4 instead.
    controller = _Controller(pc, silence_at=0.008, silence_duration=0.012,
                             silence_from="first_correction")
    received = []
    for k in range(12):
        if k == 5:
            pc.sendto(MakeEgmSensor(seqno=0, tm_ms=0, position=Q0,
                                    velocity=np.zeros(6)).SerializeToString(),
                      controller.address)
            _WaitReadable(controller)
        controller.step(k * PERIOD)
        received += [_Parse(data).header.seqno for data, _ in _Drain(pc, timeout=1.0)]
    controller.close()
    assert received == [0, 1, 2, 3, 4, 5, 6, 10, 11]
    assert controller.summary.silenced == 3


def test_utilization_is_the_asked_speed_over_the_limit(pc):
    plant = MakeRobotPlant("irb120")
    limits = GetRobotLimits(plant, plant.GetJointByName("joint_1").model_instance())
    controller = _Controller(pc)
    # Joint 2 asked for 60 % of its speed limit, joint 6 for 150 % (clamped, reported).
    speed = np.zeros(6)
    speed[1] = 0.6 * limits.velocity[1]
    speed[5] = -1.5 * limits.velocity[5]
    utilization = []
    for k in range(3):
        controller.step(k * PERIOD)
        (data, sender), = _Drain(pc, timeout=1.0)
        utilization.append(ParseEgmRobot(_Parse(data)).utilization)
        # The position reference stays put: only the speed asks.
        pc.sendto(MakeEgmSensor(seqno=k, tm_ms=0, position=Q0,
                                velocity=speed).SerializeToString(), sender)
        _WaitReadable(controller)
    controller.close()
    # Nothing asked before the first answer; then the largest share, 150 %.
    assert utilization[0] == 0.0
    assert utilization[1] == pytest.approx(150.0, rel=1e-12)
    assert utilization[2] == pytest.approx(150.0, rel=1e-12)


def test_motors_off_sets_motor_state_off(pc):
    controller = _Controller(pc, motors_off=True)
    (message,) = _StepAndCollect(controller, pc, 1)
    controller.close()
    assert message.motorState.state == egm_pb2.EgmMotorState.MOTORS_OFF
    assert not ParseEgmRobot(message).motors_on


def test_garbage_is_counted_and_ignored(pc):
    controller = _Controller(pc, max_datagram_bytes=4096)
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.1", 0))
    try:
        garbage = [
            b"\x00" * 5000,  # oversized
            b"\xff\xff\xff",  # not protobuf
            b"",  # an empty message: no mtype
            MakeEgmRobot(seqno=1, tm_ms=0, position=Q0).SerializeToString(),  # wrong way
            MakeEgmSensor(seqno=2, tm_ms=0, position=Q0[:5],
                          velocity=np.zeros(5)).SerializeToString(),  # 5 joints
            MakeEgmSensor(seqno=3, tm_ms=0, position=[math.nan] * 6,
                          velocity=np.zeros(6)).SerializeToString(),  # not finite
        ]
        for data in garbage:
            intruder.sendto(data, controller.address)
        _WaitReadable(controller)
        time.sleep(0.05)  # all six queued, not only the first
        (message,) = _StepAndCollect(controller, pc, 1)
        rejected = controller.summary.rejected
        assert rejected == {"oversized": 1, "undecodable": 1, "wrong_type": 2,
                            "invalid": 2, "out_of_order": 0}
        assert controller.summary.received == 6
        assert controller.summary.applied == 0
        np.testing.assert_allclose(ParseEgmRobot(message).position, Q0, atol=WIRE_ATOL)
        # A valid correction, then an older one (lower seqno) in a later cycle.
        target = Q0 + 0.01
        intruder.sendto(MakeEgmSensor(seqno=10, tm_ms=0, position=target,
                                      velocity=np.zeros(6)).SerializeToString(),
                        controller.address)
        _WaitReadable(controller)
        controller.step(PERIOD)
        intruder.sendto(MakeEgmSensor(seqno=9, tm_ms=0, position=Q0 - 0.01,
                                      velocity=np.zeros(6)).SerializeToString(),
                        controller.address)
        _WaitReadable(controller)
        controller.step(2 * PERIOD)
        assert controller.summary.rejected["out_of_order"] == 1
        assert controller.summary.applied == 1
        np.testing.assert_array_equal(controller.reference[0], np.deg2rad(
            np.rad2deg(target)))
    finally:
        intruder.close()
        controller.close()


def test_newest_of_a_drain_wins(pc):
    controller = _Controller(pc)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for seqno, offset in ((4, 0.001), (6, 0.003), (5, 0.002)):
            sender.sendto(MakeEgmSensor(seqno=seqno, tm_ms=0, position=Q0 + offset,
                                        velocity=np.zeros(6)).SerializeToString(),
                          controller.address)
        time.sleep(0.05)
        controller.step(0.0)
    finally:
        sender.close()
        controller.close()
    # 4 then 6 accepted (6 supersedes 4), 5 is older than 6.
    assert controller.summary.applied == 1
    assert controller.summary.superseded == 1
    assert controller.summary.rejected["out_of_order"] == 1
    np.testing.assert_allclose(controller.reference[0], Q0 + 0.003, atol=WIRE_ATOL)


def test_session_ends_after_the_comm_timeout(pc):
    controller = _Controller(pc, comm_timeout=0.1)
    # Never answered: cycles at t < 0.1 s run (k = 0..24, 25 of them), the one at
    # 0.1 s ends the session and sends nothing more.
    running = [controller.step(k * PERIOD) for k in range(40)]
    received = [_Parse(data) for data, _ in _Drain(pc, timeout=0.05)]
    controller.close()
    assert running == [True] * 25 + [False] * 15
    assert len(received) == 25
    assert controller.summary.end_reason == "comm_timeout"


def test_comm_timeout_counts_from_the_last_correction(pc):
    controller = _Controller(pc, comm_timeout=0.1)
    measured = _ScriptedSession(controller, pc, 10, lambda seqno: (Q0, np.zeros(6)))
    assert len(measured) == 10
    # The answer to message 9 is read at t_10 = 40 ms: running until 140 ms.
    assert controller.step(0.040)
    assert controller.step(0.1399)
    assert not controller.step(0.1401)
    controller.close()


def test_run_returns_after_the_comm_timeout_in_real_time(pc):
    controller = _Controller(pc, comm_timeout=0.2)
    thread, stop, result = _RunInThread(controller)
    thread.join(timeout=10.0)
    stop.set()
    thread.join(timeout=5.0)
    controller.close()
    assert not thread.is_alive()
    assert result["summary"].end_reason == "comm_timeout"
    # About 50 cycles in 0.2 s: not a timing bound, only "it ran, then it stopped".
    assert result["summary"].sent > 0


def test_log_csv_has_time_q_and_q_ref(pc, tmp_path):
    log = tmp_path / "log.csv"
    controller = _Controller(pc, log_csv=str(log))
    _StepAndCollect(controller, pc, 3)
    controller.close()
    rows = log.read_text().splitlines()
    assert rows[0].split(",") == (["time"] + [f"q_{i}" for i in range(1, 7)]
                                  + [f"q_ref_{i}" for i in range(1, 7)])
    values = np.array([[float(x) for x in row.split(",")] for row in rows[1:]])
    np.testing.assert_allclose(values[:, 0], [0.0, 0.004, 0.008], atol=1e-9)
    np.testing.assert_allclose(values[:, 1:7], np.tile(Q0, (3, 1)), atol=1e-12)
    np.testing.assert_allclose(values[:, 7:], np.tile(Q0, (3, 1)), atol=1e-12)


@pytest.mark.parametrize("field, value, message", [
    ("loss", 1.5, "loss must be a fraction"),
    ("duplicate", -0.1, "duplicate must be a fraction"),
    ("period", 0.0, "period must be > 0"),
    ("robot", "irb9999", "robot 'irb9999'"),
    ("initial_positions", [0.0] * 5, "initial_positions must have 6"),
    ("jitter", -1.0, "jitter must be >= 0"),
    ("silence_from", "boot", "silence_from must be one of"),
])
def test_bad_configuration_names_the_field(field, value, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        FakeControllerConfig(**{field: value})


def test_initial_positions_outside_the_limits_name_the_joint():
    q = list(Q0)
    q[2] = 3.0  # joint 3 of the irb120 stops at 70 deg
    with pytest.raises(ValueError, match=r"initial_positions\[2\]"):
        FakeController(FakeControllerConfig(initial_positions=q))


def test_main_rejects_a_bad_fraction(capsys):
    assert main(["--loss", "2", "--duration", "0.1"]) == 2
    assert "loss must be a fraction" in capsys.readouterr().err


def test_options_are_converted_to_si_units():
    parser = argparse.ArgumentParser()
    AddFakeControllerArguments(parser)
    config = ConfigFromArguments(parser.parse_args([
        "--target", "10.0.0.2:6511", "--bind", "0.0.0.0:6600", "--robot", "irb1200",
        "--initial-joints", "0", "90", "-45", "0", "30", "180", "--period-ms", "8",
        "--delay-ms", "16", "--time-constant-ms", "5", "--comm-timeout-ms", "250",
        "--network-delay-ms", "3", "--jitter-ms", "2", "--silence-ms", "100",
        "--silence-at", "1.5", "--silence-from", "first-correction"]))
    assert (config.target_host, config.target_port) == ("10.0.0.2", 6511)
    assert (config.bind_host, config.bind_port) == ("0.0.0.0", 6600)
    assert config.robot == "irb1200"
    np.testing.assert_allclose(config.initial_positions,
                               [0, math.pi / 2, -math.pi / 4, 0, math.pi / 6, math.pi])
    assert (config.period, config.delay, config.time_constant, config.comm_timeout) == (
        pytest.approx(0.008), pytest.approx(0.016), pytest.approx(0.005),
        pytest.approx(0.25))
    assert (config.network_delay, config.jitter, config.silence_duration) == (
        pytest.approx(0.003), pytest.approx(0.002), pytest.approx(0.1))
    assert config.silence_at == 1.5
    assert config.silence_from == "first_correction"
    with pytest.raises(SystemExit):
        parser.parse_args(["--target", "6510"])


def _Command(pc, *extra):
    return [sys.executable, "-m", "drake_pathfollow.egm.fake_controller",
            "--target", f"127.0.0.1:{pc.getsockname()[1]}", *extra]


def _ReceiveWhileRunning(process, pc) -> int:
    count = 0
    while process.poll() is None:
        count += len(_Drain(pc, timeout=0.1))
    return count + len(_Drain(pc, timeout=0.1))


def test_separate_process_runs_for_the_duration(pc):
    process = subprocess.Popen(
        _Command(pc, "--duration", "1", "--comm-timeout-ms", "5000",
                 "--initial-joints", *map(str, Q0_DEG)),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    received = _ReceiveWhileRunning(process, pc)
    stdout, stderr = process.communicate(timeout=20)
    assert process.returncode == 0, stderr
    summary = stdout.strip().splitlines()[-1]
    match = re.fullmatch(r"fake-controller summary: sent=(\d+) .* last_seqno=(\d+) "
                         r"end=duration", summary)
    assert match, summary
    sent, last_seqno = int(match.group(1)), int(match.group(2))
    assert sent == received
    assert last_seqno == sent - 1  # no faults: one message per seqno


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_separate_process_stops_on_a_signal(pc, signum):
    process = subprocess.Popen(_Command(pc), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        # Importing pydrake takes a few seconds; the first datagram says it is running.
        assert _Drain(pc, timeout=20.0), "the fake controller never sent"
        process.send_signal(signum)
        stdout, stderr = process.communicate(timeout=10)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, stderr
    assert stdout.strip().splitlines()[-1].endswith("end=stopped")
