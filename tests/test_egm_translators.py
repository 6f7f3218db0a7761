"""EgmStatusReceiver and EgmCommandSender by hand: no network, messages built here."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_pathfollow.egm.messages import MakeEgmRobot, ParseEgmSensor
from drake_pathfollow.egm.translators import EgmCommandSender, EgmStatusReceiver

Q_INITIAL = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])


def _Robot(seqno, tm_ms, joints_deg, **kwargs):
    # MakeEgmRobot takes radians; the test states the wire's degrees and converts once.
    return MakeEgmRobot(seqno=seqno, tm_ms=tm_ms, position=np.deg2rad(joints_deg),
                        **kwargs)


def _Tick(system, context, at_time):
    """Runs the periodic updates up to and including ``at_time``."""
    simulator = Simulator(system, context)
    simulator.AdvanceTo(at_time)


def test_receiver_defaults_before_the_first_message():
    receiver = EgmStatusReceiver(Q_INITIAL)
    context = receiver.CreateDefaultContext()
    receiver.get_egm_robot_input_port().FixValue(context, None)
    np.testing.assert_array_equal(
        receiver.GetOutputPort("position_measured").Eval(context), Q_INITIAL)
    np.testing.assert_array_equal(
        receiver.GetOutputPort("velocity_measured").Eval(context), np.zeros(6))
    for name in ("motors_on", "mci_running", "rapid_running", "utilization", "seqno",
                 "robot_time"):
        assert receiver.GetOutputPort(name).Eval(context)[0] == 0.0, name
    X = receiver.GetOutputPort("X_WE_reported").Eval(context)
    np.testing.assert_array_equal(X.GetAsMatrix4(), np.eye(4))


def test_receiver_converts_degrees_and_millimetres():
    receiver = EgmStatusReceiver(Q_INITIAL)
    context = receiver.CreateDefaultContext()
    joints_deg = [10.0, -20.0, 30.0, 45.0, 90.0, -180.0]
    # Quaternion (w, x, y, z) of a 90° turn about z: (cos 45°, 0, 0, sin 45°).
    half = np.sqrt(0.5)
    message = _Robot(7, 12345, joints_deg, p_WE=[0.3, -0.1, 0.45],
                     quaternion_WE=[half, 0.0, 0.0, half], motors_on=True,
                     mci_running=False, rapid_running=True, utilization=104.5)
    # The wire holds mm: 300, -100, 450.
    assert message.feedBack.cartesian.pos.x == pytest.approx(300.0)
    receiver.get_egm_robot_input_port().FixValue(context, message)
    # Degrees to radians by hand: 10° = π/18, 45° = π/4, 90° = π/2, -180° = -π.
    expected = np.array([np.pi / 18, -np.pi / 9, np.pi / 6, np.pi / 4, np.pi / 2, -np.pi])
    np.testing.assert_allclose(receiver.GetOutputPort("position_measured").Eval(context),
                               expected, rtol=0, atol=1e-15)  # one rounding per value
    X_WE = receiver.GetOutputPort("X_WE_reported").Eval(context)
    np.testing.assert_allclose(X_WE.translation(), [0.3, -0.1, 0.45], atol=1e-15)
    R_expected = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(X_WE.rotation().matrix(), R_expected, atol=1e-15)
    values = {name: receiver.GetOutputPort(name).Eval(context)[0] for name in (
        "motors_on", "mci_running", "rapid_running", "utilization", "seqno", "robot_time")}
    assert values == {"motors_on": 1.0, "mci_running": 0.0, "rapid_running": 1.0,
                      "utilization": 104.5, "seqno": 7.0, "robot_time": 12.345}
    # One message only: no speed can be formed yet.
    np.testing.assert_array_equal(
        receiver.GetOutputPort("velocity_measured").Eval(context), np.zeros(6))


def test_receiver_velocity_from_two_messages_4_ms_apart():
    receiver = EgmStatusReceiver(Q_INITIAL, period=0.004)
    context = receiver.CreateDefaultContext()
    first_deg = np.array([10.0, 20.0, 30.0, 40.0, 50.0, 60.0])
    step_deg = np.array([0.4, -0.2, 0.0, 0.04, 1.0, -0.8])
    port = receiver.get_egm_robot_input_port()
    port.FixValue(context, _Robot(100, 5000, first_deg))
    _Tick(receiver, context, 0.0)  # the tick at t = 0 records message 100
    port.FixValue(context, _Robot(101, 5004, first_deg + step_deg))
    # By hand: step (deg) / 4 ms -> deg/s, then to rad/s.
    expected = np.deg2rad(step_deg / 0.004)
    velocity = receiver.GetOutputPort("velocity_measured")
    # Relative rounding of a 1e-3-size difference of ~1 rad values, over 4 ms: 1e-12.
    np.testing.assert_allclose(velocity.Eval(context), expected, rtol=0, atol=1e-11)
    # The next tick records message 101; the speed stays that of the same pair.
    _Tick(receiver, context, 0.004)
    np.testing.assert_allclose(velocity.Eval(context), expected, rtol=0, atol=1e-11)
    # The same message again (no new seqno) at later ticks changes nothing.
    _Tick(receiver, context, 0.012)
    np.testing.assert_allclose(velocity.Eval(context), expected, rtol=0, atol=1e-11)
    # A message 8 ms later (one lost in between): the rate uses the tm difference.
    port.FixValue(context, _Robot(103, 5012, first_deg + 3 * step_deg))
    np.testing.assert_allclose(velocity.Eval(context), expected, rtol=0, atol=1e-11)


def test_receiver_velocity_is_zero_when_tm_does_not_increase():
    receiver = EgmStatusReceiver(Q_INITIAL)
    context = receiver.CreateDefaultContext()
    port = receiver.get_egm_robot_input_port()
    port.FixValue(context, _Robot(1, 800, np.zeros(6)))
    _Tick(receiver, context, 0.0)
    port.FixValue(context, _Robot(2, 800, np.ones(6)))
    np.testing.assert_array_equal(
        receiver.GetOutputPort("velocity_measured").Eval(context), np.zeros(6))


def test_receiver_refuses_bad_initial_positions():
    with pytest.raises(ValueError, match="initial_positions"):
        EgmStatusReceiver([0.0] * 5)


def test_sender_fields_units_and_seqno():
    sender = EgmCommandSender(period=0.004)
    context = sender.CreateDefaultContext()
    q = np.array([np.pi / 2, -np.pi / 4, np.pi / 6, 0.0, np.pi, -np.pi / 3])
    v = np.array([np.pi, 0.0, -np.pi / 2, 0.1, 0.0, 0.0])
    sender.get_position_reference_input_port().FixValue(context, q)
    sender.get_velocity_reference_input_port().FixValue(context, v)
    message = sender.get_egm_sensor_output_port().Eval(context)
    # On the wire, by hand: 90, -45, 30, 0, 180, -60 degrees; 180, 0, -90 deg/s ...
    np.testing.assert_allclose(list(message.planned.joints.joints),
                               [90.0, -45.0, 30.0, 0.0, 180.0, -60.0], atol=1e-12)
    np.testing.assert_allclose(list(message.speedRef.joints.joints),
                               [180.0, 0.0, -90.0, np.rad2deg(0.1), 0.0, 0.0], atol=1e-12)
    assert message.header.mtype == message.header.MSGTYPE_CORRECTION
    assert (message.header.seqno, message.header.tm) == (0, 0)
    # Back to SI through the shared parser: the round trip is exact to rounding.
    command = ParseEgmSensor(message)
    np.testing.assert_allclose(command.position, q, atol=1e-15)
    np.testing.assert_allclose(command.velocity, v, atol=1e-15)
    # Ticks at 0, 4, 8 ms: three increments; tm is the start of the cycle the time is
    # in (the robot cycle the answer belongs to): 8 ms at 10 ms.
    simulator = Simulator(sender, context)
    simulator.AdvanceTo(0.010)
    message = sender.get_egm_sensor_output_port().Eval(context)
    assert (message.header.seqno, message.header.tm) == (3, 8)


def test_sender_refuses_non_finite_references():
    sender = EgmCommandSender()
    context = sender.CreateDefaultContext()
    sender.get_position_reference_input_port().FixValue(context, np.zeros(6))
    sender.get_velocity_reference_input_port().FixValue(
        context, [0.0, 0.0, np.nan, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"velocity_reference\[2\]"):
        sender.get_egm_sensor_output_port().Eval(context)
