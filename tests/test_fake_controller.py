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

from drake_pathfollow.egm.fake_controller.cli import (
    AddFakeControllerArguments,
    ConfigFromArguments,
    main,
)
from drake_pathfollow.egm.fake_controller.config import FakeControllerConfig
from drake_pathfollow.egm.fake_controller.controller import FakeController
from drake_pathfollow.egm.messages import (
    EgmRobot,
    MakeEgmRobot,
    MakeEgmSensor,
    ParseEgmRobot,
    ParseEgmSensor,
    egm_pb2,
)
from drake_pathfollow.models import GetRobotLimits, MakeRobotPlant, TcpFrame
from drake_pathfollow.egm.egm_lag import EgmLagModel

PERIOD = 0.004
PERIOD_MS = 4
# Within the irb120's limits, away from J5 = 0, distinct per joint.
Q0_DEG = np.array([10.0, -20.0, 30.0, -40.0, 50.0, -60.0])
Q0 = np.deg2rad(Q0_DEG)
# rad -> deg -> rad through the wire's doubles: a few ulps of 3 rad.
WIRE_ATOL = 1e-12
# Six standard deviations of a binomial count: a seeded run either passes or not, but
# this bound is what any seed is expected to meet (P(fail) < 2e-9).
BINOMIAL_SIGMAS = 6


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
    duration = 1.6
    controller = _Controller(pc, duration=duration, comm_timeout=5.0)
    arrivals, summary, thread = _RealTimeSession(controller, pc)
    assert not thread.is_alive()
    # The rate is the controller's clock, not the receiver's: a loaded machine may wake
    # either side late, but every deadline of the run is either a message or a counted
    # miss, and header.tm is the deadline's time, k T.
    assert summary.generated + summary.missed_deadlines == round(duration / PERIOD)
    seqnos = np.array([message.header.seqno for _, message, _ in arrivals])
    np.testing.assert_array_equal(seqnos, np.arange(len(seqnos)))
    assert summary.sent == summary.generated == len(arrivals)
    tm = np.array([message.header.tm for _, message, _ in arrivals])
    assert tm[0] == 0
    steps = np.diff(tm)
    assert np.all(steps > 0) and np.all(steps % PERIOD_MS == 0), steps
    # tm / T - seqno: the deadlines skipped before each message; never more than the
    # summary counts (it also counts those after the last message).
    skipped = tm // PERIOD_MS - seqnos
    assert skipped[-1] <= summary.missed_deadlines
    assert np.count_nonzero(steps > PERIOD_MS) <= summary.missed_deadlines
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
    q_logged, q_ref_logged, v_ref_logged = rows[:, 1:7], rows[:, 7:13], rows[:, 15:21]
    assert summary.applied > 0
    assert summary.applied == np.count_nonzero(rows[:, 14])
    np.testing.assert_allclose(np.array(received), q_logged, rtol=0, atol=WIRE_ATOL)
    # Before the first answer the controller holds at Q0 with speed 0; then every
    # reference carries the ramp's speed (through deg/s on the wire).
    holding = np.all(q_ref_logged == Q0, axis=1)
    np.testing.assert_array_equal(v_ref_logged[holding], 0.0)
    np.testing.assert_allclose(v_ref_logged[~holding], np.tile(
        ramp_speed, (np.count_nonzero(~holding), 1)), rtol=0, atol=1e-12)
    model = EgmLagModel(6, PERIOD, 0.008, 0.006)
    model.reset(Q0)
    expected = [model.step(q_ref, v_ref)[0]
                for q_ref, v_ref in zip(q_ref_logged, v_ref_logged)]
    np.testing.assert_allclose(q_logged, expected, rtol=0, atol=1e-12)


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
    # On the controller's clock (header.tm: cycles every T, whatever the receiver's
    # wake-ups): the silence loses exactly the cycles in [S, S + N), 300 to 496 ms.
    tm = np.array([message.header.tm for _, message, _ in arrivals])
    seqnos = np.array([message.header.seqno for _, message, _ in arrivals])
    assert not np.any((tm >= 1000 * silence_at) & (tm < 1000 * (silence_at + silence)))
    before = int(np.flatnonzero(tm < 1000 * silence_at)[-1])
    after = before + 1
    assert tm[after] >= 1000 * (silence_at + silence)
    # The seqno only gaps across the silence: one per message built and not sent.
    gaps = np.flatnonzero(np.diff(seqnos) != 1)
    np.testing.assert_array_equal(gaps, [before])
    assert summary.silenced == seqnos[after] - seqnos[before] - 1
    # N / T = 50 deadlines, each one a silenced message unless it was missed.
    assert summary.silenced <= 50 <= summary.silenced + summary.missed_deadlines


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


# --- position-only corrections -------------------------------------------------------


def test_parse_accepts_a_position_only_correction():
    message = MakeEgmSensor(seqno=3, tm_ms=12, position=Q0, velocity=None)
    assert not message.HasField("speedRef")
    command = ParseEgmSensor(message)
    np.testing.assert_allclose(command.position, Q0, rtol=0, atol=WIRE_ATOL)
    np.testing.assert_array_equal(command.velocity, np.zeros(6))
    assert not command.has_speed_reference
    # A speedRef present but with no joints is position only too.
    message.speedRef.SetInParent()
    assert message.HasField("speedRef")
    assert not ParseEgmSensor(message).has_speed_reference
    with_speed = ParseEgmSensor(MakeEgmSensor(seqno=4, tm_ms=16, position=Q0,
                                              velocity=np.full(6, 0.1)))
    assert with_speed.has_speed_reference
    np.testing.assert_allclose(with_speed.velocity, 0.1, rtol=1e-15)


@pytest.mark.parametrize("position, velocity, message", [
    (Q0, np.zeros(5), "speedRef.joints 5 values"),
    (Q0, [0.0, 0.0, math.nan, 0.0, 0.0, 0.0], "non-finite"),
    (Q0, [math.inf] + [0.0] * 5, "non-finite"),
    (Q0[:5], None, "planned.joints has 5"),
    (Q0[:5], np.zeros(6), "planned.joints has 5"),
    ([math.nan] * 6, None, "non-finite"),
])
def test_parse_still_rejects_malformed_corrections(position, velocity, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        ParseEgmSensor(MakeEgmSensor(seqno=1, tm_ms=0, position=position,
                                     velocity=velocity))


def test_position_only_corrections_are_applied_with_zero_speed(pc):
    controller = _Controller(pc, delay=0.008, time_constant=0.006)
    delta = np.array([0.01, -0.008, 0.006, -0.004, 0.003, 0.012])
    target = Q0 + delta
    measured = _ScriptedSession(controller, pc, 30, lambda seqno: (target, None))
    controller.close()
    summary = controller.summary
    assert summary.applied == summary.position_only == 29
    assert summary.rejected["invalid"] == 0
    np.testing.assert_array_equal(controller.reference[1], np.zeros(6))
    # The lag of (target, 0): the same as with an explicit zero speed reference.
    model = EgmLagModel(6, PERIOD, 0.008, 0.006)
    model.reset(Q0)
    expected = [model.step(Q0, np.zeros(6))[0]] + [
        model.step(target, np.zeros(6))[0] for _ in range(29)]
    np.testing.assert_allclose(measured, expected, rtol=0, atol=WIRE_ATOL)


# --- injected faults -----------------------------------------------------------------


def _StepAndCollectFrom(controller, pc, cycles) -> list[tuple[int, tuple, EgmRobot]]:
    """As _StepAndCollect, with the cycle and the sender of each datagram."""
    received = []
    for k in range(cycles):
        controller.step(k * PERIOD)
        received += [(k, sender, _Parse(data)) for data, sender in _Drain(pc)]
    return received


def _Joints(message) -> np.ndarray:
    return np.array(message.feedBack.joints.joints)


def test_feedback_offset_is_reported_not_applied(pc):
    # From 20 ms (cycle 5) on, joint 3 reads 2 degrees high; the arm does not move.
    controller = _Controller(pc, feedback_offset_at=0.020, feedback_offset_joint=3,
                             feedback_offset=math.radians(2.0))
    received = _StepAndCollect(controller, pc, 10)
    controller.close()
    assert [message.header.seqno for message in received] == list(range(10))
    offset = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    for k, message in enumerate(received):
        expected = Q0_DEG + (offset if k >= 5 else 0.0)
        np.testing.assert_allclose(_Joints(message), expected, rtol=0, atol=1e-12)
        # The pose is the true arm's.
        p_expected, _ = _Tcp(Q0)
        pos = message.feedBack.cartesian.pos
        np.testing.assert_allclose([pos.x, pos.y, pos.z], p_expected, atol=1e-9)
    np.testing.assert_allclose(controller.position, Q0, rtol=0, atol=1e-15)
    assert controller.summary.offset_feedback == 5


def test_fault_times_can_count_from_the_first_correction(pc):
    # The PC first answers before cycle 4 (t = 16 ms); 8 ms later is cycle 6. Counted
    # from the start the offset would have begun at cycle 2.
    controller = _Controller(pc, feedback_offset_at=0.008, feedback_offset_joint=1,
                             feedback_offset=math.radians(-1.0),
                             silence_from="first_correction")
    offset_from = []
    for k in range(9):
        if k == 4:
            pc.sendto(MakeEgmSensor(seqno=0, tm_ms=0, position=Q0,
                                    velocity=None).SerializeToString(),
                      controller.address)
            _WaitReadable(controller)
        controller.step(k * PERIOD)
        (data, _), = _Drain(pc, timeout=1.0)
        if _Joints(_Parse(data))[0] != pytest.approx(Q0_DEG[0], abs=1e-9):
            offset_from.append(k)
    controller.close()
    assert offset_from == [6, 7, 8]
    assert controller.summary.offset_feedback == 3


@pytest.mark.parametrize("value_deg", [1e9, math.nan])
def test_absurd_feedback_reports_the_value(pc, value_deg):
    controller = _Controller(pc, absurd_feedback_at=0.008, absurd_feedback_joint=5,
                             absurd_feedback=math.radians(value_deg))
    received = _StepAndCollect(controller, pc, 6)
    controller.close()
    assert [message.header.seqno for message in received] == list(range(6))
    for k, message in enumerate(received):
        joints = _Joints(message)
        others = [0, 1, 2, 3, 5]
        np.testing.assert_allclose(joints[others], Q0_DEG[others], rtol=0, atol=1e-12)
        if k < 2:
            assert joints[4] == pytest.approx(Q0_DEG[4], abs=1e-12)
        elif math.isnan(value_deg):
            assert math.isnan(joints[4])
        else:
            assert joints[4] == pytest.approx(value_deg, rel=1e-12)
    np.testing.assert_allclose(controller.position, Q0, rtol=0, atol=1e-15)
    assert controller.summary.absurd_feedback == 4


def test_default_absurd_feedback_is_1e9_degrees():
    assert math.degrees(FakeControllerConfig().absurd_feedback) == pytest.approx(1e9)


def test_second_sender_sends_copies_from_another_port(pc):
    # From 12 ms (cycle 3) on, for 4 datagrams.
    controller = _Controller(pc, second_sender_at=0.012, second_sender_count=4)
    try:
        second = controller.second_address
        assert second[0] == controller.address[0] and second[1] != controller.address[1]
        received = _StepAndCollectFrom(controller, pc, 10)
        own = [(k, message) for k, sender, message in received
               if sender == controller.address]
        copies = [(k, message) for k, sender, message in received if sender == second]
        assert len(own) + len(copies) == len(received)
        assert [message.header.seqno for _, message in own] == list(range(10))
        assert [k for k, _ in copies] == [3, 4, 5, 6]
        for k, message in copies:
            # Well formed, and the cycle's own message (so only the port tells them
            # apart), arriving first.
            assert message.header.mtype == egm_pb2.EgmHeader.MSGTYPE_DATA
            ParseEgmRobot(message)
            assert message == own[k][1]
            cycle = [sender for j, sender, _ in received if j == k]
            assert cycle == [second, controller.address]
        assert controller.summary.second_sender_sent == 4
        assert controller.summary.sent == 10
        # A PC answering the second port is counted there and never applied.
        pc.sendto(MakeEgmSensor(seqno=1, tm_ms=0, position=Q0 + 0.01,
                                velocity=None).SerializeToString(), second)
        assert select.select([controller.second_socket], [], [], 1.0)[0]
        controller.step(10 * PERIOD)
        assert controller.summary.second_sender_received == 1
        assert controller.summary.applied == 0
        assert controller.summary.received == 0
    finally:
        controller.close()


def test_second_sender_without_count_sends_until_the_end(pc):
    controller = _Controller(pc, second_sender_at=0.0)
    received = _StepAndCollectFrom(controller, pc, 5)
    controller.close()
    senders = [sender for _, sender, _ in received]
    assert senders == [controller.second_address, controller.address] * 5
    assert controller.summary.second_sender_sent == 5


def test_second_sender_first_sends_before_the_controller(pc):
    controller = _Controller(pc, second_sender_first=True)
    received = _StepAndCollectFrom(controller, pc, 3)
    controller.close()
    assert [(sender, message.header.seqno) for _, sender, message in received] == [
        (controller.second_address, 0), (controller.address, 0),
        (controller.address, 1), (controller.address, 2)]
    assert received[0][2] == received[1][2]
    ParseEgmRobot(received[0][2])
    assert controller.summary.second_sender_sent == 1


@pytest.mark.parametrize("jump, jumped", [(2**31, 5 + 2**31), (2**32 - 2, 3), (7, 12)])
def test_seqno_jump_is_one_datagram(pc, jump, jumped):
    # At 20 ms (cycle 5) one datagram carries seqno 5 + jump (mod 2**32); the sequence
    # then goes on from 6.
    controller = _Controller(pc, seqno_jump_at=0.020, seqno_jump=jump)
    received = _StepAndCollect(controller, pc, 9)
    controller.close()
    assert [message.header.seqno for message in received] == [
        0, 1, 2, 3, 4, jumped, 6, 7, 8]
    # Well formed otherwise: tm stays the cycle's time.
    assert [message.header.tm for message in received] == [4 * k for k in range(9)]
    for message in received:
        ParseEgmRobot(message)
    assert controller.summary.seqno_jumps == 1
    assert controller.summary.last_seqno == 8
    assert controller.summary.generated == 9


def test_default_seqno_jump_is_2_to_the_31():
    assert FakeControllerConfig().seqno_jump == 2**31


def test_summary_line_keeps_its_tokens_and_appends_the_faults(pc):
    controller = _Controller(pc, second_sender_first=True, seqno_jump_at=0.004,
                             absurd_feedback_at=0.0, feedback_offset_at=0.004,
                             feedback_offset=0.01)
    _StepAndCollect(controller, pc, 3)
    line = controller.Finish("stopped").FormatLine()
    controller.close()
    assert re.fullmatch(
        r"fake-controller summary: sent=3 generated=3 dropped_by_loss=0 duplicated=0 "
        r"reordered=0 silenced=0 in_flight_at_end=0 received=0 rejected=\[oversized=0 "
        r"undecodable=0 wrong_type=0 invalid=0 out_of_order=0\] applied=0 superseded=0 "
        r"clamped_cycles=0 missed_deadlines=0 last_seqno=2 end=stopped "
        r"position_only=0 offset_feedback=2 absurd_feedback=3 seqno_jumps=1 "
        r"second_sender_sent=1 second_sender_received=0", line), line
    counts = dict(re.findall(r"(\w+)=(\d+)", line))
    assert counts["second_sender_sent"] == "1" and counts["sent"] == "3"


LOG_HEADER = (["time"] + [f"q_{i}" for i in range(1, 7)]
              + [f"q_ref_{i}" for i in range(1, 7)] + ["seqno", "applied"]
              + [f"v_ref_{i}" for i in range(1, 7)] + ["p_WE_x", "p_WE_y", "p_WE_z"])


def test_log_csv_has_time_q_q_ref_seqno_applied_v_ref_and_tcp(pc, tmp_path):
    log = tmp_path / "log.csv"
    # The arm holds two cycles, then a correction with a speed reference arrives before
    # cycle 2; a feedback offset from cycle 1 on changes what is reported, not the log.
    controller = _Controller(pc, log_csv=str(log), feedback_offset_at=0.004,
                             feedback_offset_joint=2, feedback_offset=0.1)
    target, speed = Q0 + 0.001, np.full(6, 0.05)
    for k in range(4):
        if k == 2:
            pc.sendto(MakeEgmSensor(seqno=1, tm_ms=0, position=target,
                                    velocity=speed).SerializeToString(),
                      controller.address)
            _WaitReadable(controller)
        controller.step(k * PERIOD)
    controller.close()
    rows = log.read_text().splitlines()
    # The original columns first, in their order; the additions after.
    assert rows[0].split(",") == LOG_HEADER
    values = np.array([[float(x) for x in row.split(",")] for row in rows[1:]])
    np.testing.assert_allclose(values[:, 0], [0.0, 0.004, 0.008, 0.012], atol=1e-9)
    # The true arm: still at Q0 (the lag's delay is two cycles), whatever was reported.
    np.testing.assert_allclose(values[:, 1:7], np.tile(Q0, (4, 1)), atol=1e-12)
    np.testing.assert_allclose(values[:2, 7:13], np.tile(Q0, (2, 1)), atol=1e-12)
    np.testing.assert_allclose(values[2:, 7:13], np.tile(target, (2, 1)), atol=1e-12)
    np.testing.assert_array_equal(values[:, 13], [0, 1, 2, 3])
    np.testing.assert_array_equal(values[:, 14], [0, 0, 1, 0])
    np.testing.assert_array_equal(values[:2, 15:21], 0.0)
    np.testing.assert_allclose(values[2:, 15:21], np.tile(speed, (2, 1)), atol=1e-12)
    p_expected, _ = _Tcp(Q0)
    np.testing.assert_allclose(values[:, 21:24], np.tile(p_expected / 1000.0, (4, 1)),
                               rtol=0, atol=1e-12)


def test_log_csv_is_flushed_while_running(pc, tmp_path):
    # A killed process loses at most the last half second: read the file from disk
    # while the controller still holds it open.
    log = tmp_path / "log.csv"
    controller = _Controller(pc, log_csv=str(log), comm_timeout=100.0)
    try:
        controller.step(0.0)
        lines = log.read_text().splitlines()
        assert len(lines) == 2 and lines[0] == ",".join(LOG_HEADER)  # header, cycle 0
        # Flushed again at 0.5 s (cycle 125): everything up to it, whole rows (the
        # file's buffer alone would have written some 8 kB blocks, cut mid-row).
        for k in range(1, 126):
            controller.step(k * PERIOD)
            _Drain(pc)
        text = log.read_text()
        assert text.endswith("\n")
        lines = text.splitlines()
        assert len(lines) == 1 + 126
        assert float(lines[-1].split(",")[0]) == pytest.approx(0.5)
    finally:
        controller.close()


@pytest.mark.parametrize("field, value, message", [
    ("loss", 1.5, "loss must be a fraction"),
    ("duplicate", -0.1, "duplicate must be a fraction"),
    ("period", 0.0, "period must be > 0"),
    ("robot", "irb9999", "robot 'irb9999'"),
    ("initial_positions", [0.0] * 5, "initial_positions must have 6"),
    ("jitter", -1.0, "jitter must be >= 0"),
    ("silence_from", "boot", "silence_from must be one of"),
    ("feedback_offset_joint", 0, "feedback_offset_joint must be a joint number"),
    ("absurd_feedback_joint", 7, "absurd_feedback_joint must be a joint number"),
    ("feedback_offset", math.nan, "feedback_offset must be finite"),
    ("feedback_offset_at", -0.1, "feedback_offset_at must be >= 0"),
    ("absurd_feedback_at", math.inf, "absurd_feedback_at must be >= 0"),
    ("second_sender_at", -1.0, "second_sender_at must be >= 0"),
    ("second_sender_count", 0, "second_sender_count must be an integer >= 1"),
    ("seqno_jump_at", math.nan, "seqno_jump_at must be >= 0"),
    ("seqno_jump", 0, "seqno_jump must be an integer in [1, 2**32 - 1]"),
    ("seqno_jump", 2**32, "seqno_jump must be an integer in [1, 2**32 - 1]"),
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


def test_fault_options_are_converted_to_si_units():
    parser = argparse.ArgumentParser()
    AddFakeControllerArguments(parser)
    config = ConfigFromArguments(parser.parse_args([
        "--faults-from", "first-correction",
        "--feedback-offset-at", "0.5", "--feedback-offset-joint", "3",
        "--feedback-offset-deg", "90",
        "--absurd-feedback-at", "1.25", "--absurd-feedback-joint", "6",
        "--absurd-feedback-deg", "nan",
        "--second-sender-at", "2", "--second-sender-count", "10", "--second-sender-first",
        "--seqno-jump-at", "3", "--seqno-jump", "1000"]))
    assert config.silence_from == "first_correction"
    assert (config.feedback_offset_at, config.feedback_offset_joint) == (0.5, 3)
    assert config.feedback_offset == pytest.approx(math.pi / 2)
    assert (config.absurd_feedback_at, config.absurd_feedback_joint) == (1.25, 6)
    assert math.isnan(config.absurd_feedback)
    assert (config.second_sender_at, config.second_sender_count,
            config.second_sender_first) == (2.0, 10, True)
    assert (config.seqno_jump_at, config.seqno_jump) == (3.0, 1000)
    # The defaults: no fault; 1e9 degrees, a 2**31 jump; --silence-from still works.
    defaults = ConfigFromArguments(parser.parse_args(["--silence-from",
                                                      "first-correction"]))
    assert defaults.silence_from == "first_correction"
    for name in ("feedback_offset_at", "absurd_feedback_at", "second_sender_at",
                 "second_sender_count", "seqno_jump_at"):
        assert getattr(defaults, name) is None
    assert not defaults.second_sender_first
    assert defaults.feedback_offset == 0.0
    assert (defaults.feedback_offset_joint, defaults.absurd_feedback_joint) == (1, 1)
    assert math.degrees(defaults.absurd_feedback) == pytest.approx(1e9)
    assert defaults.seqno_jump == 2**31
    assert ConfigFromArguments(parser.parse_args([])).silence_from == "start"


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
                         r"end=duration( \w+=\d+)*", summary)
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
    assert " end=stopped " in stdout.strip().splitlines()[-1]


def test_a_stall_of_its_own_process_is_said_as_it_happens(pc):
    # A new user's README example failed 4 of 5 tries on a loaded machine: the fake
    # controller's 100-150 ms stalls read as outages on the PC, and were only in its
    # summary's counters. A 60 ms stall (15 deadlines) is said; the cycles before are
    # not.
    from drake_pathfollow.egm.fake_controller.controller import STALL_SAID_CYCLES

    controller = _Controller(pc, duration=0.4, wait_for_pc=math.inf)
    step, calls = controller.step, []

    def SlowOnce(deadline):
        calls.append(deadline)
        if len(calls) == 20:
            time.sleep(0.06)
        return step(deadline)

    controller.step = SlowOnce
    said = []
    try:
        summary = controller.run(threading.Event(), on_stall=said.append)
    finally:
        controller.close()
    assert summary.missed_deadlines >= STALL_SAID_CYCLES
    assert len(said) >= 1, said
    assert said[0].startswith("this process stalled ") and "deadlines missed" in said[0]
    assert "the PC sees a silence of the robot" in said[0]
