"""The fake controller against abb-robot-client's ``EGM`` class as the PC: the client a
user would reach for first, which sends position-only corrections (planned joints, no
speedRef) and answers whichever address its last datagram came from."""

import math
import select
import threading

import numpy as np
import pytest

from drake_pathfollow.egm.fake_controller.config import FakeControllerConfig
from drake_pathfollow.egm.fake_controller.controller import FakeController
from drake_pathfollow.egm.egm_lag import EgmLagModel

egm_module = pytest.importorskip("abb_robot_client.egm")

PERIOD = 0.004
Q0_DEG = np.array([10.0, -20.0, 30.0, -40.0, 50.0, -60.0])
# A small joint-6 move: within one cycle's step limit, so the enforcer never clamps.
MOVE_DEG = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


@pytest.fixture
def egm():
    # EGM binds ('', port); port 0 lets the system pick a free one, read back once
    # bound: no probe socket to close and re-bind (and lose to another process).
    client = egm_module.EGM(0)
    yield client
    client.socket.close()


def _Controller(egm, **overrides) -> FakeController:
    settings = dict(target_port=egm.socket.getsockname()[1],
                    initial_positions=np.deg2rad(Q0_DEG).tolist())
    settings.update(overrides)
    return FakeController(FakeControllerConfig(**settings))


def test_abb_robot_client_moves_joint_6_cycle_by_cycle(egm):
    controller = _Controller(egm, delay=0.008, time_constant=0.006)
    target_deg = Q0_DEG + MOVE_DEG
    feedback = []
    try:
        for k in range(40):
            controller.step(k * PERIOD)
            ok, state = egm.receive_from_robot(timeout=1.0)
            assert ok, f"no EgmRobot at cycle {k}"
            assert state.motors_on and state.rapid_running
            assert egm.egm_addr == controller.address
            feedback.append(state.joint_angles)
            assert egm.send_to_robot(target_deg)
            # The answer is on its way through loopback; the next cycle must see it.
            assert select.select([controller.udp_socket], [], [], 1.0)[0]
    finally:
        controller.close()
    summary = controller.summary
    # Every answer but the last (it waits for a cycle that never comes) was applied, as
    # a position-only correction; none was rejected.
    assert summary.applied == summary.position_only == 39
    assert summary.rejected == {reason: 0 for reason in summary.rejected}
    assert summary.clamped_cycles == 0
    np.testing.assert_array_equal(controller.reference[1], np.zeros(6))
    # The lag model of (target, 0) from cycle 1 on: the arm follows the command.
    model = EgmLagModel(6, PERIOD, 0.008, 0.006)
    model.reset(np.deg2rad(Q0_DEG))
    expected = [model.step(np.deg2rad(Q0_DEG), np.zeros(6))[0]] + [
        model.step(np.deg2rad(target_deg), np.zeros(6))[0] for _ in range(39)]
    np.testing.assert_allclose(np.deg2rad(feedback), expected, rtol=0, atol=1e-12)
    # 36 cycles after it began to move (k = 3), 36 T / τ = 24 time constants: there.
    np.testing.assert_allclose(feedback[-1], target_deg, rtol=0, atol=1e-6)
    np.testing.assert_allclose(feedback[0], Q0_DEG, rtol=0, atol=1e-12)


def test_abb_robot_client_moves_joint_6_in_real_time(egm):
    # The controller at 250 Hz in a thread, the client answering every datagram with a
    # 5 degree joint-6 ramp over 0.2 s of the controller's clock (header.tm).
    controller = _Controller(egm, duration=1.0, comm_timeout=5.0)
    stop = threading.Event()
    result = {}
    thread = threading.Thread(target=lambda: result.update(summary=controller.run(stop)))
    ramp_deg, ramp_s = 5.0, 0.2

    def Command(tm_ms):
        command = Q0_DEG.copy()
        command[5] += ramp_deg * min(1.0, 1e-3 * tm_ms / ramp_s)
        return command

    feedback = []
    thread.start()
    try:
        while thread.is_alive():
            ok, state = egm.receive_from_robot(timeout=0.1)
            if ok:
                feedback.append(state.joint_angles)
                egm.send_to_robot(Command(state.robot_message.header.tm))
    finally:
        stop.set()
        thread.join(timeout=5.0)
        controller.close()
    assert not thread.is_alive()
    summary = result["summary"]
    assert summary.end_reason == "duration"
    assert summary.applied > 0 and summary.applied == summary.position_only
    assert summary.rejected["invalid"] == 0
    assert summary.rejected == {reason: 0 for reason in summary.rejected}
    # Joint 6 went from 5 deg below the final command to it, the others stayed. The
    # ramp ended at 0.2 s of a 1 s run: the last feedback has long settled.
    feedback = np.array(feedback)
    target_deg = Command(math.inf)
    np.testing.assert_allclose(feedback[0], Q0_DEG, rtol=0, atol=1e-9)
    np.testing.assert_allclose(feedback[-1], target_deg, rtol=0, atol=1e-6)
    np.testing.assert_allclose(feedback[:, :5], np.tile(Q0_DEG[:5], (len(feedback), 1)),
                               rtol=0, atol=1e-9)
    assert np.all(np.diff(feedback[:, 5]) >= -1e-9)  # a ramp does not go back
