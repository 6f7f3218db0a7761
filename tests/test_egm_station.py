"""EgmWatchdog, CheckRobotReady and MakeEgmStation (with a scripted robot socket)."""

import dataclasses
import math
import select
import socket
import threading
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_pathfollow.egm.egm_station import (
    CheckEgmStationReady,
    EgmStationStatus,
    CloseEgmStation,
    LIMIT_STATUS_MOTORS_OFF,
    LIMIT_STATUS_SIZE,
    LIMIT_STATUS_UTILIZATION,
    LIMIT_STATUS_WATCHDOG,
    MakeEgmAbortMonitor,
    MakeEgmStation,
    RaiseIfStationAborted,
    SetEgmStationInitialPositions,
    WaitForRobot,
)
from drake_pathfollow.egm.messages import (
    EgmSensor,
    MakeEgmRobot,
    ParseEgmRobot,
    ParseEgmSensor,
)
from drake_pathfollow.egm.udp_transport import (
    COUNTER_ACCEPTED,
    COUNTER_SENT,
    EgmUdpTransport,
)
from drake_pathfollow.egm.watchdog import (
    CheckRobotReady,
    EgmWatchdog,
    RaiseIfAborted,
    RunAborted,
    WatchdogReason,
    WatchdogState,
)
from drake_pathfollow.models import HomePositions
from drake_pathfollow.scenario import EgmStation, LoadScenario, ScenarioReplace
from drake_pathfollow.station.make_station import (
    MakeStation,
    STATION_INPUT_PORTS,
    STATION_OUTPUT_PORTS,
)

PERIOD = 0.004
Q_INITIAL = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])


class FakeClock:
    def __init__(self):
        self.now = 50.0

    def __call__(self):
        return self.now


class WatchdogHarness:
    """A watchdog ticked one EGM cycle at a time, the clock advancing a cycle per tick."""

    def __init__(self, **config_changes):
        self.config = dataclasses.replace(EgmStation(), **config_changes)
        self.clock = FakeClock()
        self.watchdog = EgmWatchdog(self.config, Q_INITIAL, clock=self.clock)
        self.context = self.watchdog.CreateDefaultContext()
        self.simulator = Simulator(self.watchdog, self.context)
        self.ticks = 0
        self.Set(q_reference=Q_INITIAL, v_reference=np.full(6, 0.5),
                 q_measured=Q_INITIAL, silence=math.inf)

    def Set(self, *, q_reference=None, v_reference=None, q_measured=None, silence=None):
        for name, value in (("position_reference", q_reference),
                            ("velocity_reference", v_reference),
                            ("position_measured", q_measured),
                            ("time_since_message", None if silence is None else [silence])):
            if value is not None:
                self.watchdog.GetInputPort(name).FixValue(self.context, value)

    def Tick(self, wall_time=PERIOD):
        self.clock.now += wall_time
        # Mid-period targets: each AdvanceTo runs exactly the tick at ticks·PERIOD.
        self.simulator.AdvanceTo((self.ticks + 0.5) * PERIOD)
        self.ticks += 1

    def Out(self, name):
        return self.watchdog.GetOutputPort(name).Eval(self.context)

    def State(self):
        return WatchdogState(int(self.Out("state")[0])), WatchdogReason(
            int(self.Out("reason")[0]))


def test_watchdog_holds_until_the_first_message_and_a_reference_from_there():
    h = WatchdogHarness()
    h.Tick()
    assert h.State() == (WatchdogState.kHolding, WatchdogReason.kNoMessageYet)
    np.testing.assert_array_equal(h.Out("velocity_reference"), np.zeros(6))
    np.testing.assert_array_equal(h.Out("position_reference"), Q_INITIAL)
    # Never aborts while waiting, however long.
    h.Set(silence=math.inf)
    for _ in range(3):
        h.Tick(wall_time=0.001)
    assert h.State()[0] == WatchdogState.kHolding
    # The first message: the arm is elsewhere than the reference (0.04 rad > 0.02), so
    # the hold moves to where the arm stands and stays.
    q_robot = Q_INITIAL + 0.05
    h.Set(silence=0.001, q_measured=q_robot, q_reference=Q_INITIAL + 0.01)
    h.Tick()
    assert h.State() == (WatchdogState.kHolding, WatchdogReason.kReferenceMismatch)
    np.testing.assert_array_equal(h.Out("position_reference"), q_robot)
    np.testing.assert_array_equal(h.Out("velocity_reference"), np.zeros(6))
    # A reference starting from the arm (within 0.02 rad): passed through unchanged.
    h.Set(q_reference=q_robot + 0.019)
    h.Tick()
    assert h.State() == (WatchdogState.kOk, WatchdogReason.kNone)
    np.testing.assert_array_equal(h.Out("position_reference"), q_robot + 0.019)
    np.testing.assert_array_equal(h.Out("velocity_reference"), np.full(6, 0.5))


def _Running(**config_changes):
    h = WatchdogHarness(**config_changes)
    h.Set(silence=0.0)
    h.Tick()
    assert h.State()[0] == WatchdogState.kOk
    return h


def test_silence_holds_within_one_cycle_of_the_deadline():
    h = _Running()  # watchdog_timeout 0.012
    h.Set(silence=0.012)  # at the deadline, not beyond: still ok
    h.Tick()
    assert h.State()[0] == WatchdogState.kOk
    q_last = Q_INITIAL - 0.02
    h.Set(silence=0.012 + PERIOD, q_measured=q_last, q_reference=Q_INITIAL + 0.3)
    h.Tick()  # the first tick past the deadline
    assert h.State() == (WatchdogState.kHolding, WatchdogReason.kSilence)
    np.testing.assert_array_equal(h.Out("velocity_reference"), np.zeros(6))
    np.testing.assert_array_equal(h.Out("position_reference"), q_last)
    # The hold does not follow the reference or later (stale) measurements.
    h.Set(q_reference=Q_INITIAL + 0.5, q_measured=Q_INITIAL)
    h.Tick()
    np.testing.assert_array_equal(h.Out("position_reference"), q_last)


def test_a_tick_overrun_holds_then_resumes_even_without_resume_after_silence():
    h = _Running(resume_after_silence=False)
    h.Tick(wall_time=0.0119)  # late, but not beyond watchdog_timeout
    assert h.State()[0] == WatchdogState.kOk
    h.Tick(wall_time=0.0121)
    assert h.State() == (WatchdogState.kHolding, WatchdogReason.kTickOverrun)
    np.testing.assert_array_equal(h.Out("velocity_reference"), np.zeros(6))
    np.testing.assert_array_equal(h.Out("position_reference"), Q_INITIAL)
    # On time again, the reference still at the arm: ok (an overrun is not a silence).
    h.Tick()
    assert h.State() == (WatchdogState.kOk, WatchdogReason.kNone)


def test_abort_after_abort_timeout_of_silence():
    h = _Running(resume_after_silence=True)
    h.Set(silence=0.5)
    h.Tick()
    assert h.State()[0] == WatchdogState.kHolding
    RaiseIfAborted(h.watchdog, h.context)  # holding is not aborted
    h.Set(silence=0.9999)
    h.Tick()
    assert h.State()[0] == WatchdogState.kHolding
    h.Set(silence=1.0)
    h.Tick()
    assert h.State() == (WatchdogState.kAborted, WatchdogReason.kAbortTimeout)
    with pytest.raises(RunAborted, match="silent for 1.000 s"):
        RaiseIfAborted(h.watchdog, h.context)
    # Final, even when messages come back.
    h.Set(silence=0.0)
    h.Tick()
    assert h.State()[0] == WatchdogState.kAborted
    np.testing.assert_array_equal(h.Out("velocity_reference"), np.zeros(6))


def test_resume_when_configured_waits_for_a_reference_from_the_arm():
    h = _Running(resume_after_silence=True)
    q_robot = Q_INITIAL + 0.004
    h.Set(silence=0.1, q_measured=q_robot)
    h.Tick()
    assert h.State()[0] == WatchdogState.kHolding
    # Messages are back, but the upstream reference ran on meanwhile: still holding.
    h.Set(silence=0.002, q_reference=Q_INITIAL + 0.2)
    h.Tick()
    assert h.State() == (WatchdogState.kHolding, WatchdogReason.kReferenceMismatch)
    np.testing.assert_array_equal(h.Out("position_reference"), q_robot)
    # The upstream re-anchored at the measurement: ok again, no jump.
    h.Set(q_reference=q_robot)
    h.Tick()
    assert h.State() == (WatchdogState.kOk, WatchdogReason.kNone)
    np.testing.assert_array_equal(h.Out("position_reference"), q_robot)
    np.testing.assert_array_equal(h.Out("velocity_reference"), np.full(6, 0.5))


def test_a_wait_for_a_reference_from_the_arm_aborts_after_abort_timeout():
    h = _Running(resume_after_silence=True)  # abort_timeout 1 s
    h.Set(q_reference=Q_INITIAL + 0.1)  # healthy messages, reference 0.1 rad away
    h.Set(silence=0.1)
    h.Tick()
    h.Set(silence=0.0)
    h.Tick(wall_time=0.004)  # the wait begins here
    assert h.State() == (WatchdogState.kHolding, WatchdogReason.kReferenceMismatch)
    # Ticks 10 ms apart (on time: below watchdog_timeout): 1 s of waiting is 100 ticks,
    # give or take one for the rounding of the summed clock.
    ticks = 0
    while h.State()[0] == WatchdogState.kHolding and ticks < 200:
        h.Tick(wall_time=0.01)
        ticks += 1
    assert 99 <= ticks <= 101
    assert h.State() == (WatchdogState.kAborted, WatchdogReason.kReferenceMismatch)


def test_no_resume_ends_the_run_when_messages_come_back():
    h = _Running(resume_after_silence=False)
    h.Set(silence=0.1)
    h.Tick()
    h.Set(silence=0.0)
    h.Tick()
    assert h.State() == (WatchdogState.kAborted, WatchdogReason.kNoResume)
    with pytest.raises(RunAborted, match="resume_after_silence is false"):
        RaiseIfAborted(h.watchdog, h.context)


def test_a_short_gap_resumes_even_without_resume_after_silence():
    # 20 ms without messages (a few lost datagrams) is below the outage threshold of
    # OUTAGE_FACTOR · watchdog_timeout = 60 ms: the hold ends when they come back.
    h = _Running(resume_after_silence=False)
    h.Set(silence=0.020)
    h.Tick()
    assert h.State() == (WatchdogState.kHolding, WatchdogReason.kSilence)
    h.Set(silence=0.0)
    h.Tick()
    assert h.State() == (WatchdogState.kOk, WatchdogReason.kNone)


def test_non_finite_reference_holds():
    h = _Running()
    h.Set(v_reference=[0.0, np.nan, 0.0, 0.0, 0.0, 0.0])
    h.Tick()
    assert h.State() == (WatchdogState.kHolding, WatchdogReason.kInvalidReference)
    np.testing.assert_array_equal(h.Out("velocity_reference"), np.zeros(6))


def test_watchdog_refuses_timeouts_out_of_order():
    with pytest.raises(ValueError, match="watchdog_timeout"):
        EgmWatchdog(EgmStation(watchdog_timeout=2.0, abort_timeout=1.0), Q_INITIAL)


def _Status(**flags):
    return ParseEgmRobot(MakeEgmRobot(seqno=3, tm_ms=0, position=np.zeros(6), **flags))


def test_check_robot_ready_names_the_state():
    CheckRobotReady(_Status())
    with pytest.raises(RuntimeError, match="no EgmRobot message"):
        CheckRobotReady(None)
    with pytest.raises(RuntimeError, match="motors are off"):
        CheckRobotReady(_Status(motors_on=False))
    with pytest.raises(RuntimeError, match="RAPID program is not running"):
        CheckRobotReady(_Status(rapid_running=False))
    with pytest.raises(RuntimeError, match="EGM motion is not running"):
        CheckRobotReady(_Status(mci_running=False))
    with pytest.raises(RuntimeError, match="motors are off.*EGM motion"):
        CheckRobotReady(_Status(motors_on=False, mci_running=False))


def test_station_status_layout_and_text():
    status = EgmStationStatus()
    context = status.CreateDefaultContext()
    for name, value in (("watchdog_state", 1.0), ("utilization", 120.0),
                        ("motors_on", 0.0), ("mci_running", 1.0), ("rapid_running", 0.0),
                        ("time_since_message", 0.001)):
        status.GetInputPort(name).FixValue(context, [value])
    np.testing.assert_array_equal(status.GetOutputPort("limit_status").Eval(context),
                                  [1.0, 1.0, 1.0, 0.0, 1.0])
    assert status.GetOutputPort("robot_ready").Eval(context)[0] == 0.0
    text = status.GetOutputPort("robot_status_text").Eval(context)
    assert "motors are off" in text and "RAPID program is not running" in text
    assert "EGM motion" not in text
    # Exactly 100 % is still within what the robot can do.
    status.GetInputPort("utilization").FixValue(context, [100.0])
    assert status.GetOutputPort("limit_status").Eval(context)[LIMIT_STATUS_UTILIZATION] == 0


# --- MakeEgmStation ---------------------------------------------------------------

def _EgmScenario(**changes):
    return ScenarioReplace(LoadScenario(data="{}"),
                           station=dataclasses.replace(EgmStation(), **changes))


def _EphemeralTransport(config):
    # Port 0: the scenario check requires 1..65535, so tests pass the transport.
    return EgmUdpTransport.FromConfig(config, listen_port=0)


def test_make_station_builds_the_egm_station_with_its_ports():
    scenario = _EgmScenario()
    station = MakeEgmStation(scenario, transport=_EphemeralTransport(scenario.station))
    try:
        inputs = {station.get_input_port(i).get_name()
                  for i in range(station.num_input_ports())}
        outputs = [station.get_output_port(i).get_name()
                   for i in range(station.num_output_ports())]
        assert inputs == set(STATION_INPUT_PORTS)
        assert outputs == [*STATION_OUTPUT_PORTS, "egm_counters", "watchdog_state",
                           "robot_ready", "robot_status_text"]
        assert station.get_name() == "station"
        context = station.CreateDefaultContext()
        # Before any message: the safe default (home), holding, not ready.
        np.testing.assert_array_equal(
            station.GetOutputPort("position_measured").Eval(context),
            HomePositions("irb120"))
        assert station.GetOutputPort("limit_status").size() == LIMIT_STATUS_SIZE
        assert station.GetOutputPort("robot_ready").Eval(context)[0] == 0.0
        assert "no EgmRobot message" in station.GetOutputPort("robot_status_text").Eval(
            context)
        with pytest.raises(RuntimeError, match="no EgmRobot message"):
            CheckEgmStationReady(station, context)
    finally:
        CloseEgmStation(station)


def test_the_run_can_start_where_the_robot_stands():
    scenario = _EgmScenario()
    station = MakeEgmStation(scenario, transport=_EphemeralTransport(scenario.station))
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        robot.bind(("127.0.0.1", 0))
        q_robot = np.array([0.3, -0.2, 0.1, 0.4, 0.9, -0.5])
        robot.sendto(MakeEgmRobot(seqno=1, tm_ms=0, position=q_robot).SerializeToString(),
                     station.GetSubsystemByName("egm_udp_transport").local_address())
        status = WaitForRobot(station, timeout=1.0)
        CheckRobotReady(status)
        context = station.CreateDefaultContext()
        SetEgmStationInitialPositions(station, context, status.position)
        # Before the first drain the measurement is already the robot's (deg round trip).
        np.testing.assert_allclose(
            station.GetOutputPort("position_measured").Eval(context), q_robot, atol=1e-15)
        # The watchdog holds there (whatever the references say) until the first drain.
        station.GetInputPort("position_reference").FixValue(context, np.zeros(6))
        station.GetInputPort("velocity_reference").FixValue(context, np.ones(6))
        watchdog = station.GetSubsystemByName("egm_watchdog")
        watchdog_context = watchdog.GetMyContextFromRoot(context)
        np.testing.assert_allclose(
            watchdog.GetOutputPort("position_reference").Eval(watchdog_context), q_robot,
            atol=1e-15)
    finally:
        robot.close()
        CloseEgmStation(station)


def test_make_station_dispatches_to_the_egm_station():
    # MakeStation binds the scenario's own port; pick one that is free right now.
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    station = MakeStation(_EgmScenario(listen_port=port))
    try:
        assert station.HasSubsystemNamed("egm_udp_transport")
        transport = station.GetSubsystemByName("egm_udp_transport")
        assert transport.local_address() == ("127.0.0.1", port)
    finally:
        CloseEgmStation(station)


class ScriptedRobot(threading.Thread):
    """Plays the controller: an EgmRobot every 4 ms (its clock: tm), joints stepping at
    a constant 0.5 rad/s on joint 1, and records every EgmSensor answer."""

    def __init__(self, pc_address, q0, duration):
        super().__init__(daemon=True)
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.settimeout(0.002)
        self.pc_address = pc_address
        self.q0 = np.asarray(q0, dtype=float)
        self.duration = duration
        self.answers = []
        self.sent = 0

    def Position(self, seqno):
        q = self.q0.copy()
        q[0] += 0.5 * PERIOD * seqno  # 0.5 rad/s on the robot's 4 ms clock
        return q

    def run(self):
        start = time.monotonic()
        seqno = 0
        while time.monotonic() - start < self.duration:
            message = MakeEgmRobot(seqno=seqno, tm_ms=4 * seqno,
                                   position=self.Position(seqno), utilization=50.0)
            self.socket.sendto(message.SerializeToString(), self.pc_address)
            self.sent += 1
            seqno += 1
            deadline = start + seqno * PERIOD
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self.socket.settimeout(remaining)
                try:
                    data, _ = self.socket.recvfrom(4096)
                except (TimeoutError, socket.timeout):
                    break
                answer = EgmSensor()
                answer.ParseFromString(data)
                self.answers.append(answer)
        self.socket.close()


def test_closed_exchange_with_a_scripted_robot_under_a_realtime_simulator():
    scenario = _EgmScenario(resume_after_silence=True, abort_timeout=5.0,
                            watchdog_timeout=0.1)
    station = MakeEgmStation(scenario, transport=_EphemeralTransport(scenario.station))
    q0 = HomePositions("irb120")
    robot = ScriptedRobot(station.GetSubsystemByName("egm_udp_transport").local_address(),
                          q0, duration=0.6)
    try:
        context = station.CreateDefaultContext()
        station.GetInputPort("position_reference").FixValue(context, q0 + 0.01)
        station.GetInputPort("velocity_reference").FixValue(context, np.full(6, 0.02))
        simulator = Simulator(station, context)
        simulator.set_target_realtime_rate(1.0)
        simulator.set_monitor(MakeEgmAbortMonitor(station))
        simulator.Initialize()
        robot.start()
        simulator.AdvanceTo(0.5)
        robot.join(timeout=5.0)
        assert not robot.is_alive()
        counters = station.GetOutputPort("egm_counters").Eval(context)
        # Some messages came and were answered (how many depends on the machine's load).
        assert counters[COUNTER_ACCEPTED] > 0
        assert counters[COUNTER_SENT] > 0
        # The robot stops listening at its end; answers sent after that are lost.
        assert 0 < len(robot.answers) <= counters[COUNTER_SENT]
        assert station.GetOutputPort("robot_ready").Eval(context)[0] == 1.0
        assert station.GetOutputPort("robot_status_text").Eval(context) == ""
        CheckEgmStationReady(station, context)
        RaiseIfStationAborted(station, context)
        # The measurement is the robot's newest message, in SI units.
        newest = station.GetSubsystemByName("egm_udp_transport").get_egm_robot_output_port(
        ).Eval(station.GetSubsystemContext(
            station.GetSubsystemByName("egm_udp_transport"), context))
        seqno = newest.header.seqno
        np.testing.assert_allclose(
            station.GetOutputPort("position_measured").Eval(context),
            robot.Position(seqno), atol=1e-12)  # deg round trip of ~1 rad values
        # Speed from tm differences of the robot's own clock: exactly 0.5 rad/s on J1
        # (to the rounding of a 2 mrad difference over 4 ms: ~1e-13 rad/s).
        expected_velocity = np.zeros(6)
        expected_velocity[0] = 0.5
        np.testing.assert_allclose(
            station.GetOutputPort("velocity_measured").Eval(context), expected_velocity,
            atol=1e-9)
        # The reference is within resume_tolerance of the arm: the very first answer
        # already passes it (the answer goes out after the watchdog saw the message).
        commands = [ParseEgmSensor(answer) for answer in robot.answers]
        np.testing.assert_allclose(commands[0].position, q0 + 0.01, atol=1e-15)
        np.testing.assert_allclose(commands[0].velocity, np.full(6, 0.02), atol=1e-15)
        np.testing.assert_allclose(commands[-1].velocity, np.full(6, 0.02), atol=1e-15)
        assert [c.seqno for c in commands] == sorted({c.seqno for c in commands})
        limit_status = station.GetOutputPort("limit_status").Eval(context)
        if limit_status[LIMIT_STATUS_WATCHDOG] == 0:
            np.testing.assert_array_equal(limit_status, np.zeros(LIMIT_STATUS_SIZE))
        assert limit_status[LIMIT_STATUS_UTILIZATION] == 0.0
        assert limit_status[LIMIT_STATUS_MOTORS_OFF] == 0.0
    finally:
        robot.join(timeout=5.0)
        CloseEgmStation(station)


def _StationAndRobotSocket():
    """A fake clock, an EGM station on a loopback port ticking on it, its transport, and
    an unbound socket to play the robot."""
    clock = FakeClock()
    scenario = _EgmScenario()
    transport = EgmUdpTransport.FromConfig(scenario.station, listen_port=0, clock=clock)
    station = MakeEgmStation(scenario, transport=transport, clock=clock)
    return clock, transport, station, socket.socket(socket.AF_INET, socket.SOCK_DGRAM)


def test_the_first_answer_holds_where_the_robot_stands():
    # Station default (home) and reference (home) are not where the robot is: the first
    # answer must be the robot's own position at zero speed, never the default.
    _, transport, station, robot = _StationAndRobotSocket()
    try:
        robot.bind(("127.0.0.1", 0))
        robot.settimeout(1.0)
        q_robot = HomePositions("irb120") + np.array([0.3, -0.2, 0.1, 0.0, 0.2, 0.4])
        context = station.CreateDefaultContext()
        station.GetInputPort("position_reference").FixValue(context,
                                                            HomePositions("irb120"))
        station.GetInputPort("velocity_reference").FixValue(context, np.full(6, 0.1))
        robot.sendto(MakeEgmRobot(seqno=1, tm_ms=0, position=q_robot).SerializeToString(),
                     transport.local_address())
        select.select([transport._socket], [], [], 1.0)
        Simulator(station, context).AdvanceTo(0.5 * PERIOD)
        answer = EgmSensor()
        answer.ParseFromString(robot.recvfrom(4096)[0])
        command = ParseEgmSensor(answer)
        np.testing.assert_allclose(command.position, q_robot, atol=1e-15)
        np.testing.assert_array_equal(command.velocity, np.zeros(6))
        assert station.GetOutputPort("watchdog_state").Eval(context)[0] == 1
    finally:
        robot.close()
        CloseEgmStation(station)


def test_abort_monitor_ends_advance_to_with_the_reason():
    clock, transport, station, robot = _StationAndRobotSocket()
    try:
        robot.bind(("127.0.0.1", 0))
        context = station.CreateDefaultContext()
        station.GetInputPort("position_reference").FixValue(context,
                                                            HomePositions("irb120"))
        station.GetInputPort("velocity_reference").FixValue(context, np.zeros(6))
        simulator = Simulator(station, context)
        simulator.set_monitor(MakeEgmAbortMonitor(station))
        robot.sendto(MakeEgmRobot(seqno=1, tm_ms=0, position=HomePositions("irb120")
                                  ).SerializeToString(), transport.local_address())
        simulator.AdvanceTo(0.5 * PERIOD)
        assert station.GetOutputPort("watchdog_state").Eval(context)[0] == 0
        # The robot falls silent; the fake clock jumps 0.5 s per tick: the first tick
        # sees 0.5 s of silence (hold), the second 1.0 s = abort_timeout (abort).
        with pytest.raises(RuntimeError, match="EGM watchdog aborted"):
            for k in range(1, 10):
                clock.now += 0.5
                simulator.AdvanceTo((k + 0.5) * PERIOD)
        with pytest.raises(RunAborted, match="silent for"):
            RaiseIfStationAborted(station, context)
    finally:
        robot.close()
        CloseEgmStation(station)
