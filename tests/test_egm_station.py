"""EgmSupervisor (ticked one robot cycle at a time, hand-computed answers), the station's
status, readiness, and the EGM station driven by EgmDrivenLoop against a scripted robot
socket (each datagram answered once, on the robot's time)."""

import dataclasses
import math
import re
import socket
import time

import numpy as np
import pytest
from pydrake.systems.analysis import InitializeParams, Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_pathfollow.egm.driven_loop import EgmDrivenLoop, RunAborted, RunInterrupted
from drake_pathfollow.station.egm_station import (
    EgmStationStatus, LIMIT_STATUS_UTILIZATION, MakeEgmStation,
    SetEgmStationInitialPositions)
from drake_pathfollow.egm.messages import MakeEgmRobot, ParseEgmRobot, ParseEgmSensor
from drake_pathfollow.egm.readiness import CheckRobotReady
from drake_pathfollow.egm.supervisor import (
    COMMAND_OFFSET, FROZEN_FEEDBACK_TIME, FROZEN_FEEDBACK_TRAVEL, JUMP_ACCELERATION_FACTOR,
    JUMP_SLACK, OUTAGE_FACTOR, SETTLE_WAIT, SETTLED_READING_SPEED, EgmSupervisor,
    SupervisorReason, SupervisorState)
from drake_pathfollow.egm.tick_source import EgmTick
from drake_pathfollow.egm.udp_transport import SESSION_START_RUN, EgmUdpTransport
from drake_pathfollow.models import GetRobotLimits, MakeRobotPlant
from drake_pathfollow.scenario import EgmStation, LoadScenario, ScenarioReplace
from drake_pathfollow.station.egm_settings import (
    DrivenLoopSettingsFromScenario, SupervisorSettingsFromScenario)

T = 0.004
Q0 = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
PLANT = MakeRobotPlant("irb120")
LIMITS = GetRobotLimits(PLANT, PLANT.GetJointByName("joint_1").model_instance())


class Ticked:
    """An EgmSupervisor advanced one robot cycle per Tick, every input fixed by the
    test."""

    def __init__(self, **config):
        self.config = dataclasses.replace(EgmStation(), **config)
        self.supervisor = EgmSupervisor(SupervisorSettingsFromScenario(self.config),
                                        LIMITS, Q0, command_offset=COMMAND_OFFSET * T)
        self.context = self.supervisor.CreateDefaultContext()
        self.simulator = Simulator(self.supervisor, self.context)
        self.simulator.Initialize()
        self.cycle = -1
        self.Fix(reference=Q0, velocity=np.zeros(6), reported=Q0)

    def Fix(self, *, reference=None, velocity=None, reported=None, running=None,
            planned=None):
        for name, value in (("position_reference", reference),
                            ("velocity_reference", velocity),
                            ("position_reported", reported),
                            ("robot_running", running),
                            ("planned_reported", planned)):
            if value is not None:
                self.supervisor.GetInputPort(name).FixValue(self.context, value)

    def Tick(self, *, fresh=True, cycles=1, missed=0, silence=0.0, stop=False, **fixed):
        self.Fix(**fixed)
        if cycles > 1:
            # As EgmDrivenLoop skips the cycles it was late for: no events in between.
            self.simulator.AdvanceTo((self.cycle + 0.8) * T)
            self.context.SetTime((self.cycle + cycles - 0.1) * T)
            self.simulator.Initialize(InitializeParams(
                suppress_initialization_events=True))
        self.cycle += cycles
        self.supervisor.GetInputPort("tick").FixValue(self.context, EgmTick(
            fresh=fresh, cycles=cycles, missed=missed, silence=silence,
            stop=stop).Vector())
        self.simulator.AdvanceTo((self.cycle + COMMAND_OFFSET + 0.05) * T)

    def Out(self, name):
        return self.supervisor.GetOutputPort(name).Eval(self.context).copy()

    def State(self):
        return self.supervisor.State(self.context), self.supervisor.Reason(self.context)


def _Running(**config):
    """Past the first message, passing references."""
    h = Ticked(**config)
    h.Tick()
    assert h.State() == (SupervisorState.kOk, SupervisorReason.kNone)
    return h


def test_holds_at_the_arm_until_the_first_message_then_starts_from_it():
    h = Ticked()
    assert h.State() == (SupervisorState.kHolding, SupervisorReason.kNoMessageYet)
    q_robot = Q0 + 0.05
    # The chain's reference starts from the robot (it was initialised from it).
    h.Tick(reported=q_robot, reference=q_robot, velocity=np.zeros(6))
    assert h.State()[0] == SupervisorState.kOk
    np.testing.assert_array_equal(h.Out("position_command"), q_robot)
    np.testing.assert_array_equal(h.Out("position_measured"), q_robot)


def test_references_pass_and_every_unsafe_one_is_clamped_and_counted():
    h = _Running()
    v = np.full(6, 0.01)
    h.Tick(reference=Q0 + v * T, velocity=v, reported=Q0)
    np.testing.assert_array_equal(h.Out("position_command"), Q0 + v * T)
    np.testing.assert_array_equal(h.Out("velocity_command"), v)
    assert h.supervisor.Counts(h.context)["clamped_cycles"] == 0
    # A step of 1 rad in joint 1 and 10 rad/s: clamped to the speed cap times one cycle.
    q = h.Out("position_command")
    cap = h.supervisor.speed_limit()
    assert cap[0] == pytest.approx(min(LIMITS.velocity[0], EgmStation().max_joint_speed))
    wild = q.copy()
    wild[0] += 1.0
    h.Tick(reference=wild, velocity=np.full(6, 10.0), reported=Q0)
    np.testing.assert_allclose(h.Out("position_command")[0], q[0] + cap[0] * T, rtol=1e-12)
    np.testing.assert_array_equal(h.Out("velocity_command"), cap)
    # Beyond the lower joint limit: the command stops at the limit.
    beyond = Q0.copy()
    beyond[2] = LIMITS.position_lower[2] - 0.5
    h2 = _Running()
    towards = np.zeros(6)
    towards[2] = -10.0
    for _ in range(1000):
        # The arm follows (no following error); the command walks at the cap, its speed
        # reference saying so (a reading that went from rest to the cap in one cycle
        # without it would be a jump).
        h2.Tick(reference=beyond, velocity=towards, reported=h2.Out("position_command"))
    assert h2.Out("position_command")[2] == LIMITS.position_lower[2]
    assert h.supervisor.Counts(h.context)["clamped_cycles"] == 1


def test_late_cycles_are_counted_not_held_and_the_step_covers_them():
    h = _Running()
    v = np.full(6, 0.1)
    # Two cycles skipped (the PC was late): the reference advanced over three cycles.
    h.Tick(cycles=3, missed=2, reference=Q0 + 3 * T * v, velocity=v)
    assert h.State()[0] == SupervisorState.kOk
    np.testing.assert_allclose(h.Out("position_command"), Q0 + 3 * T * v, rtol=1e-12)


def test_missed_cycles_in_a_row_hold_and_the_hold_brakes_from_the_last_command():
    h = _Running(max_missed_cycles=5)
    v = np.array([0.5, -0.3, 0.0, 0.2, 0.05, -1.0])
    q1 = Q0 + v * T
    h.Tick(reference=q1, velocity=v)
    h.Tick(cycles=6, missed=5, reference=q1 + 6 * T * v, velocity=v)
    assert h.State() == (SupervisorState.kHolding, SupervisorReason.kMissedCycles)
    # One step of the stop law, by hand: each speed moves towards 0 by a·h (h = 6T).
    a = LIMITS.acceleration
    h_step = 6 * T
    v_expected = v - np.clip(v, -a * h_step, a * h_step)
    np.testing.assert_allclose(h.Out("velocity_command"), v_expected, rtol=1e-12)
    np.testing.assert_allclose(h.Out("position_command"), q1 + h_step * v_expected,
                               rtol=1e-12)
    # Never towards the measurement (the arm reported far behind).
    for _ in range(50):
        previous = h.Out("velocity_command")
        h.Tick(reported=Q0, reference=h.Out("position_command"), velocity=np.zeros(6))
        assert np.all(np.abs(h.Out("velocity_command")) <= np.abs(previous))
        assert np.all(np.abs(h.Out("velocity_command") - previous) <= a * T * (1 + 1e-12))
    assert not np.any(h.Out("velocity_command"))


def test_silence_holds_then_resumes_from_the_held_command():
    h = _Running(watchdog_timeout=0.012)
    v = np.full(6, 0.2)
    h.Tick(reference=Q0 + v * T, velocity=v)
    q_last = h.Out("position_command")
    # 12 ms is not yet silence; 13 ms is.
    h.Tick(fresh=False, silence=0.012, reference=q_last + v * T, velocity=v)
    assert h.State()[0] == SupervisorState.kOk
    h.Tick(fresh=False, silence=0.013)
    assert h.State() == (SupervisorState.kHolding, SupervisorReason.kSilence)
    assert h.supervisor.Counts(h.context)["holds"] == 1
    for _ in range(10):
        h.Tick(fresh=False, silence=0.02)
    assert not np.any(h.Out("velocity_command"))
    held = h.Out("position_command")
    # Messages back after 20 ms (short of an outage): resume once the upstream
    # reference starts from the held command.
    h.Tick(reference=held + 0.01, velocity=np.zeros(6), reported=held)
    assert h.State() == (SupervisorState.kHolding, SupervisorReason.kWaitingForReference)
    h.Tick(reference=held, velocity=np.zeros(6), reported=held)
    assert h.State()[0] == SupervisorState.kOk


def test_an_outage_ends_the_run_without_resume_after_silence():
    h = _Running(watchdog_timeout=0.012, resume_after_silence=False)
    h.Tick(fresh=False, silence=0.07)  # 5 × 12 ms = 60 ms: an outage
    h.Tick(reference=Q0, reported=Q0)
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kNoResume)
    assert "resume_after_silence is false" in h.supervisor.Describe(h.context)


def test_abort_after_abort_timeout_of_silence():
    h = _Running(abort_timeout=1.0)
    h.Tick(fresh=False, silence=0.5)
    assert h.State()[0] == SupervisorState.kHolding
    h.Tick(fresh=False, silence=1.0)
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kSilenceAbort)
    assert "silent for 1.000 s" in h.supervisor.Describe(h.context)


@pytest.mark.parametrize("reading, reason, text", [
    (math.nan, SupervisorReason.kFeedbackNotFinite, "joint 6 as nan"),
    (math.radians(1e9), SupervisorReason.kFeedbackOutOfRange, "joint 6 at"),
    (0.6 + math.radians(30.0), SupervisorReason.kFeedbackJump, "joint 6 reading jumped by 29.9"),
])
def test_bad_feedback_stops_braking_the_last_command_to_rest(reading, reason, text):
    h = _Running()
    v = np.full(6, 0.1)
    h.Tick(reference=Q0 + v * T, velocity=v, reported=Q0 + v * T)
    q_commanded = h.Out("position_command")
    v_commanded = h.Out("velocity_command")
    q_good = h.Out("position_measured")
    bad = q_good.copy()
    bad[5] = reading
    h.Tick(reported=bad, reference=q_commanded + v * T, velocity=v)
    assert h.State() == (SupervisorState.kStopped, reason)
    assert text in h.supervisor.Describe(h.context)
    # The last command decelerates at the acceleration limits, from where and how fast
    # it went (not a step to zero speed: up to 10 times the limit on an independent
    # robot side), and never towards the reading.
    a = LIMITS.acceleration
    np.testing.assert_allclose(h.Out("velocity_command"), np.maximum(v_commanded - a * T, 0),
                               rtol=1e-12)
    np.testing.assert_allclose(h.Out("position_command"),
                               q_commanded + h.Out("velocity_command") * T, rtol=0,
                               atol=0.5 * a.max() * T * T)
    # The chain never sees the bad reading.
    np.testing.assert_array_equal(h.Out("position_measured"), q_good)
    # Final: good feedback afterwards changes nothing; the command comes to rest by the
    # braking distance v²/2a at most.
    speeds = [v_commanded, h.Out("velocity_command")]
    for _ in range(10):
        h.Tick(reported=q_good, reference=Q0, velocity=v)
        assert h.State()[0] == SupervisorState.kStopped
        speeds.append(h.Out("velocity_command"))
    steps = np.abs(np.diff(np.array(speeds), axis=0))
    assert np.all(steps <= a * T * (1 + 1e-12))
    assert not np.any(speeds[-1])
    travel = h.Out("position_command") - q_commanded
    assert np.all(travel >= 0) and np.all(travel <= v_commanded ** 2 / (2 * a) + a * T * T)


def test_a_reading_that_steps_faster_than_its_joint_was_moving_is_a_jump():
    # Joint 2 moves at 0.3 rad/s (17 deg/s), its readings a cycle behind its command;
    # then one reading is 1 deg (17.5 mrad) farther on. Its speed limit alone would
    # allow 1.5 × 4.36 rad/s × 4 ms + 2 mrad = 28 mrad; the joint moving at 0.3 rad/s
    # and changing speed at most 2 × 15 rad/s² over the two cycles can move
    # (0.3 + 30 × 0.008) × 0.004 + 0.002 = 4.2 mrad.
    h = _Running()
    v = np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    for k in range(1, 10):
        h.Tick(reference=Q0 + v * T * k, velocity=v, reported=Q0 + v * T * (k - 1))
        assert h.State()[0] == SupervisorState.kOk, k
    bad = Q0 + v * T * 9
    bad[1] += math.radians(1.0)
    h.Tick(reference=Q0 + v * T * 10, velocity=v, reported=bad)
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kFeedbackJump)
    a = LIMITS.acceleration[1]
    bound = (0.3 + JUMP_ACCELERATION_FACTOR * a * 2 * T) * T + JUMP_SLACK
    assert f"jumped by {math.degrees(0.3 * T + math.radians(1.0)):.3f} deg" in (
        h.supervisor.Describe(h.context))
    assert f"more than the {math.degrees(bound):.3f} deg it can move" in (
        h.supervisor.Describe(h.context))


@pytest.mark.parametrize("acceleration_factor", [1.0, 1.9])
def test_a_joint_speeding_up_and_stopping_at_its_acceleration_limit_is_no_jump(
        acceleration_factor):
    # Every joint accelerates from rest, cruises, brakes and reverses at up to 1.9 times
    # its acceleration limit (a servo overshooting its command), its readings a cycle
    # behind the command, one message in five lost: never a jump.
    h = _Running()
    a = acceleration_factor * LIMITS.acceleration
    cruise = 0.9 * h.supervisor.speed_limit()  # the commands' cap: 70 deg/s
    q, v = Q0.copy(), np.zeros(6)
    readings = []
    for k in range(1, 160):
        target = cruise if k < 60 else -cruise
        v_next = np.clip(target, v - a * T, v + a * T)
        q = q + 0.5 * (v + v_next) * T
        v = v_next
        readings.append(q.copy())
        lost = k % 5 == 0
        h.Tick(reference=q, velocity=v, reported=readings[-2] if k > 1 else Q0,
               fresh=not lost)
        assert h.State()[0] == SupervisorState.kOk, (k, h.supervisor.Describe(h.context))


def test_a_reading_that_wanders_from_the_command_is_a_following_error():
    h = _Running(max_following_error=0.05)
    # Creeping 0.01 rad per cycle (not a jump) until 0.05 rad from the command.
    for k in range(1, 5):
        h.Tick(reported=Q0 + np.array([0, 0, 0.01 * k, 0, 0, 0]))
        assert h.State()[0] == SupervisorState.kOk
    far = Q0 + np.array([0, 0, 0.051, 0, 0, 0])
    h.Tick(reported=far)
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kFollowingError)
    assert "joint 3" in h.supervisor.Describe(h.context)
    # The reading may be the fault (a resolver's drift as much as an arm that lags): the
    # stop holds the last command (at rest here: nothing to brake), never steps to the
    # reading 0.051 rad away (2.9 deg in one cycle, where the speed cap allows 0.28), and
    # the chain keeps the last accepted reading.
    np.testing.assert_array_equal(h.Out("position_command"), Q0)
    np.testing.assert_array_equal(h.Out("velocity_command"), np.zeros(6))
    np.testing.assert_array_equal(h.Out("position_measured"),
                                  Q0 + np.array([0, 0, 0.04, 0, 0, 0]))
    h.Tick(reported=far)
    np.testing.assert_array_equal(h.Out("position_command"), Q0)


def test_the_following_bound_grows_with_the_commanded_speed_times_the_lag():
    # An arm 0.12 s behind a command moving at 0.5 rad/s is 0.06 rad off: within
    # max_following_error (0.05) + 0.5 × following_lag (0.1 s) = 0.1 rad; at rest the
    # same offset is a fault.
    h = _Running(max_following_error=0.05, following_lag=0.1)
    v = np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    for k in range(1, 60):
        behind = Q0 + v * T * max(k - 30, 0)  # 30 cycles late
        h.Tick(reference=Q0 + v * T * k, velocity=v, reported=behind)
        assert h.State()[0] == SupervisorState.kOk, k
    still = Q0 + v * T * 59
    h.Tick(reference=still, velocity=np.zeros(6), reported=Q0 + v * T * 29)
    h.Tick(reference=still, velocity=np.zeros(6), reported=Q0 + v * T * 29)
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kFollowingError)


def test_a_non_finite_reference_stops():
    h = _Running()
    bad = Q0.copy()
    bad[1] = math.nan
    h.Tick(reference=bad)
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kInvalidReference)
    np.testing.assert_array_equal(h.Out("position_command"), Q0)
    assert np.all(np.isfinite(h.Out("position_command")))


def test_a_stop_request_brakes_to_rest():
    h = _Running()
    v = np.full(6, 0.3)
    h.Tick(reference=Q0 + v * T, velocity=v)
    h.Tick(stop=True, reference=Q0 + 2 * v * T, velocity=v)
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kStopRequested)
    speeds = [h.Out("velocity_command")]
    for _ in range(20):
        h.Tick(reference=Q0, velocity=v)  # whatever the chain says now
        speeds.append(h.Out("velocity_command"))
    assert not np.any(speeds[-1])
    assert np.all(np.diff(np.abs(np.array(speeds)), axis=0) <= 1e-15)


# robot_running: motors_on, rapid_running, mci_running, collision_free.
RUNNING = np.ones(4)


def _Accelerations(commands, speeds):
    """Each joint's largest |Δv|/T of the speed references and |Δ²q|/T² of the
    positions over a run of commands, as fractions of its acceleration limit."""
    q, v = np.vstack(commands), np.vstack(speeds)
    a = np.asarray(LIMITS.acceleration)
    return (np.max(np.abs(np.diff(v, axis=0)), axis=0) / T / a,
            np.max(np.abs(np.diff(q, n=2, axis=0)), axis=0) / T ** 2 / a)


def _StopAndReturn(h, q_command, v_command, *, flags, robot, cycles=400):
    """Tick with the controller's ``flags`` after a stop; ``robot(q_command, k)``: the
    reading it sends at cycle k. The commands and speeds from ``q_command`` on, and the
    first cycle at which the stop was complete (None: not within ``cycles``)."""
    commands, speeds, complete = [q_command], [v_command], None
    for k in range(cycles):
        h.Tick(reference=Q0, velocity=np.zeros(6), reported=robot(commands[-1], k),
               running=flags(k))
        assert h.State() == (SupervisorState.kStopped, SupervisorReason.kRobotNotRunning)
        commands.append(h.Out("position_command"))
        speeds.append(h.Out("velocity_command"))
        if complete is None and h.supervisor.StopComplete(h.context):
            complete = k
    return commands, speeds, complete


@pytest.mark.parametrize("off, text", [
    (0, "motors are off"), (1, "the RAPID program is not running"),
    (2, "EGM motion is not running"),
    (3, "the controller reports a collision (CollisionInfo.collsionTriggered)")])
def test_a_robot_that_stops_following_mid_run_brakes_then_goes_to_where_the_arm_stands(
        off, text):
    h = Ticked()
    h.Tick(running=RUNNING)
    v = np.full(6, 0.1)
    # The arm follows a cycle behind.
    for k in range(1, 4):
        h.Tick(reference=Q0 + v * T * k, velocity=v, reported=Q0 + v * T * (k - 1))
    assert h.State()[0] == SupervisorState.kOk
    q_command, v_command = h.Out("position_command"), h.Out("velocity_command")
    flags = RUNNING.copy()
    flags[off] = 0.0
    q_arm = Q0 + v * T * 3
    h.Tick(reference=Q0 + v * T * 5, velocity=v, reported=q_arm, running=flags)
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kRobotNotRunning)
    assert "stopped following mid-run: " + text in h.supervisor.Describe(h.context)
    # The first command after the stop brakes the last one (0.1 rad/s less a·T), not
    # stepping to the reading; after a collision it is at rest at once where the last
    # one was (braking on would push on towards what the arm hit).
    a = np.asarray(LIMITS.acceleration)
    collision = text.startswith("the controller reports a collision")
    if collision:
        np.testing.assert_array_equal(h.Out("velocity_command"), np.zeros(6))
        np.testing.assert_array_equal(h.Out("position_command"), q_command)
    else:
        np.testing.assert_allclose(h.Out("velocity_command"),
                                   np.maximum(v - a * T, 0.0), rtol=1e-12)
    assert not h.supervisor.StopComplete(h.context)
    commands, speeds, complete = _StopAndReturn(
        h, h.Out("position_command"), h.Out("velocity_command"),
        flags=lambda k: flags if k < 50 else RUNNING, robot=lambda q, k: q_arm)
    # Then at rest where the arm stands, not at the command that ran on ahead of it:
    # when the controller follows again it has nowhere to go. Within the limits all
    # the way (round-off: 1e-9).
    np.testing.assert_array_equal(commands[-1], q_arm)
    np.testing.assert_array_equal(speeds[-1], np.zeros(6))
    assert complete is not None and complete < 50
    # (From the stop's first command on after a collision: its step to rest is the
    # one the controller's own stop has already made.)
    speed_change, step_change = _Accelerations(
        ([] if collision else [q_command]) + commands,
        ([] if collision else [v_command]) + speeds)
    assert np.all(speed_change <= 1 + 1e-9) and np.all(step_change <= 1 + 1e-9), (
        speed_change, step_change)


@pytest.mark.parametrize("planned_off_deg, goes", [(3.0, False), (0.5, True)])
def test_a_settled_reading_its_planned_joints_contradict_is_not_gone_to(planned_off_deg,
                                                                         goes):
    # Third independent robot side: a reading drifted 3 deg (inside the following
    # bound), then a RAPID stop: the command went to the reading, and a controller that
    # followed again drove the arm there at 52 deg/s. The controller's planned joints
    # said the arm was 3 deg from it: the command now stays where it braked to.
    h = Ticked()
    h.Tick(running=RUNNING)
    v = np.full(6, 0.1)
    for k in range(1, 4):
        h.Tick(reference=Q0 + v * T * k, velocity=v, reported=Q0 + v * T * (k - 1))
    flags = RUNNING.copy()
    flags[1] = 0.0
    q_arm = Q0 + v * T * 3
    reading = q_arm + np.where(np.arange(6) == 2, np.deg2rad(planned_off_deg), 0.0)
    h.Fix(planned=q_arm)
    # The reading drifts there over 30 cycles (120 ms) and stays, the planned joints
    # where the arm is.
    commands, speeds, complete = _StopAndReturn(
        h, h.Out("position_command"), h.Out("velocity_command"),
        flags=lambda k: flags, robot=lambda q, k: q_arm + min(k / 30, 1) * (reading - q_arm))
    assert complete is not None
    np.testing.assert_array_equal(speeds[-1], np.zeros(6))
    if goes:
        np.testing.assert_array_equal(commands[-1], reading)
    else:
        # At rest where the last command braked to, nowhere near the reading's joint 3.
        assert abs(commands[-1][2] - reading[2]) > np.deg2rad(2.0)
        assert np.max(np.abs(commands[-1] - q_arm)) < np.deg2rad(0.5)


def test_a_robot_that_stops_far_behind_its_command_is_not_jumped_back_to():
    # A strong \LpFilter: the arm 40 cycles (160 ms) behind a command moving at
    # 0.5 rad/s, 0.08 rad. The robot then says EGM motion stopped and stands still: the
    # command brakes (0.5 rad/s at 15 rad/s²: 9 cycles, 8 mrad on), then goes back to
    # the arm rest to rest within the acceleration and speed limits, and stays there.
    h = Ticked(max_following_error=0.2)
    h.Tick(running=RUNNING)
    v = np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    for k in range(1, 60):
        h.Tick(reference=Q0 + v * T * k, velocity=v,
               reported=Q0 + v * T * max(k - 40, 0), running=RUNNING)
        assert h.State()[0] == SupervisorState.kOk, k
    q_command, v_command = h.Out("position_command"), h.Out("velocity_command")
    q_arm = Q0 + v * T * 19
    flags = RUNNING.copy()
    flags[2] = 0.0
    commands, speeds, complete = _StopAndReturn(
        h, q_command, v_command, flags=lambda k: flags, robot=lambda q, k: q_arm)
    joint_2 = np.vstack(commands)[:, 1]
    # Braked forwards first (never stepped back while moving on), then back.
    a = LIMITS.acceleration[1]
    assert joint_2.max() == pytest.approx(q_command[1] + 0.5 ** 2 / (2 * a), abs=0.5 * T)
    np.testing.assert_array_equal(commands[-1], q_arm)
    np.testing.assert_array_equal(speeds[-1], np.zeros(6))
    assert complete is not None
    speed_change, step_change = _Accelerations(commands, speeds)
    assert np.all(speed_change <= 1 + 1e-9) and np.all(step_change <= 1 + 1e-9), (
        speed_change, step_change)
    assert np.max(np.abs(np.vstack(speeds))) <= h.supervisor.speed_limit()[1] * (1 + 1e-12)


def test_a_state_that_flickers_while_the_arm_follows_never_reverses_it():
    # The independent robot side's case: RAPID_STOPPED in one message, running again in
    # the next, the controller following all along (80 ms of \LpFilter lag). A step
    # back to the reading reversed joint 6 from +0.42 to -1.35 rad/s at 17-25 times the
    # acceleration limit. Now: braked to rest within the limits, the arm catching up
    # with it, and the command goes back at most the distance the settled readings
    # allow (SETTLED_READING_SPEED times the lag).
    tau = 0.08
    h = Ticked(max_following_error=0.2)
    h.Tick(running=RUNNING)
    v = np.array([0.0, 0.2, 0.25, 0.0, 0.0, 0.42])
    arm = [Q0.copy()]
    gain = 1.0 - math.exp(-T / tau)

    def Follow(q_command, k=None):
        arm[0] = arm[0] + (q_command - arm[0]) * gain
        return arm[0]

    for k in range(1, 100):
        # A ramp from rest, then 0.2-0.42 rad/s.
        ramp = np.minimum(k * T / 0.1, 1.0)
        h.Tick(reference=h.Out("position_command") + ramp * v * T, velocity=ramp * v,
               reported=Follow(h.Out("position_command")), running=RUNNING)
        assert h.State()[0] == SupervisorState.kOk, k
    q_command, v_command = h.Out("position_command"), h.Out("velocity_command")
    flags = RUNNING.copy()
    flags[1] = 0.0
    commands, speeds, complete = _StopAndReturn(
        h, q_command, v_command, flags=lambda k: flags if k == 0 else RUNNING,
        robot=Follow)
    assert complete is not None
    q = np.vstack(commands)
    back = q.max(axis=0) - q[-1]
    assert np.all(back <= SETTLED_READING_SPEED * tau * 1.5), back
    np.testing.assert_array_equal(speeds[-1], np.zeros(6))
    speed_change, step_change = _Accelerations(commands, speeds)
    assert np.all(speed_change <= 1 + 1e-9) and np.all(step_change <= 1 + 1e-9), (
        speed_change, step_change)


def test_a_robot_not_yet_running_is_waited_for_not_stopped():
    # The PC answers at rest while the robot is brought to EGM (run_on_robot waits for
    # robot_ready): those messages say "not running" and must not end the run.
    h = Ticked()
    waiting = np.array([1.0, 1.0, 0.0, 1.0])
    for _ in range(5):
        h.Tick(running=waiting)
        assert h.State() == (SupervisorState.kOk, SupervisorReason.kNone)
    h.Tick(running=RUNNING)
    h.Tick(running=waiting)
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kRobotNotRunning)


def test_readings_frozen_while_the_command_moves_on_are_a_fault():
    h = _Running()
    # The command moves 3e-4 rad a cycle on joint 2; the readings repeat Q0 bit for bit.
    step = np.array([0.0, 3e-4, 0.0, 0.0, 0.0, 0.0])
    v = step / T
    # Tick k judges the command made at tick k − 1, Q0 + (k − 1)·step: past
    # FROZEN_FEEDBACK_TRAVEL (1e-3 rad) first at k = 5, so the fault comes at the first
    # tick FROZEN_FEEDBACK_TIME (0.25 s, 62.5 cycles) after that: k = 68.
    assert (FROZEN_FEEDBACK_TRAVEL, FROZEN_FEEDBACK_TIME) == (1e-3, 0.25)
    for k in range(1, 68):
        h.Tick(reference=Q0 + step * k, velocity=v, reported=Q0.copy())
        assert h.State()[0] == SupervisorState.kOk, k
    last_command = h.Out("position_command")
    h.Tick(reference=Q0 + step * 68, velocity=v, reported=Q0.copy())
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kFeedbackFrozen)
    text = h.supervisor.Describe(h.context)
    # Repeated since the first reading (tick 0): 68 cycles.
    assert f"joint 2 reading has not changed for {68 * T:.3f} s" in text
    # The command brakes from where it was, at the acceleration limit (FAULT_REASONS).
    a = LIMITS.acceleration[1]
    assert h.Out("velocity_command")[1] == pytest.approx(max(v[1] - a * T, 0.0))
    assert h.Out("position_command")[1] == pytest.approx(
        last_command[1] + h.Out("velocity_command")[1] * T)


def test_one_frozen_joint_among_moving_ones_is_a_fault():
    # Joint 1's reading repeats while its command moves on; the others follow a cycle
    # behind. Frozen from tick 1; its command 3e-4 rad a cycle past 1e-3 rad at k = 5; the
    # fault 0.25 s (63 cycles) later, at k = 68.
    h = _Running()
    v = np.full(6, 0.075)
    for k in range(1, 69):
        reported = Q0 + v * T * (k - 1)
        reported[0] = Q0[0]
        h.Tick(reference=Q0 + v * T * k, velocity=v, reported=reported)
        if k < 68:
            assert h.State()[0] == SupervisorState.kOk, k
    assert h.State() == (SupervisorState.kStopped, SupervisorReason.kFeedbackFrozen)
    assert "joint 1 reading has not changed" in h.supervisor.Describe(h.context)


def test_readings_that_repeat_are_not_frozen_while_the_command_rests_or_the_arm_lags():
    # An arm at rest a little short of a command at rest: its readings repeat, the
    # command does not move: fine for as long as it lasts.
    h = _Running()
    near = Q0 + 2 * FROZEN_FEEDBACK_TRAVEL
    h.Tick(reference=near, velocity=np.zeros(6))
    for _ in range(150):
        h.Tick(reference=near, velocity=np.zeros(6), reported=Q0.copy())
    assert h.State() == (SupervisorState.kOk, SupervisorReason.kNone)
    # An arm that starts to follow a moving command 0.2 s late (a heavy low-pass filter):
    # its readings repeat until then, and it is not a fault.
    h = _Running()
    v = np.full(6, 0.05)
    lag = 50
    for k in range(1, 200):
        reported = Q0 + v * T * max(k - lag, 0)
        h.Tick(reference=Q0 + v * T * k, velocity=v, reported=reported)
        assert h.State() == (SupervisorState.kOk, SupervisorReason.kNone), k


def test_supervisor_refuses_timeouts_out_of_order():
    with pytest.raises(ValueError, match="watchdog_timeout"):
        Ticked(watchdog_timeout=2.0, abort_timeout=1.0)


def test_check_robot_ready_names_the_state():
    def Status(**flags):
        return ParseEgmRobot(MakeEgmRobot(seqno=3, tm_ms=12, position=Q0, **flags))

    CheckRobotReady(Status())
    with pytest.raises(RuntimeError, match="no EgmRobot message"):
        CheckRobotReady(None)
    with pytest.raises(RuntimeError, match="motors are off"):
        CheckRobotReady(Status(motors_on=False))
    with pytest.raises(RuntimeError, match="RAPID program is not running"):
        CheckRobotReady(Status(rapid_running=False))
    with pytest.raises(RuntimeError, match="motors are off.*EGM motion"):
        CheckRobotReady(Status(motors_on=False, mci_running=False))


def test_station_status_layout_and_text():
    status = EgmStationStatus()
    context = status.CreateDefaultContext()
    for name, value in (("supervisor_state", 1.0), ("utilization", 120.0),
                        ("motors_on", 0.0), ("mci_running", 1.0), ("rapid_running", 0.0),
                        ("has_message", 1.0)):
        status.GetInputPort(name).FixValue(context, [value])
    np.testing.assert_array_equal(status.GetOutputPort("limit_status").Eval(context),
                                  [1.0, 1.0, 1.0, 0.0, 1.0])
    assert status.GetOutputPort("robot_ready").Eval(context)[0] == 0.0
    text = status.GetOutputPort("robot_status_text").Eval(context)
    assert "motors are off" in text and "RAPID program is not running" in text
    assert "EGM motion" not in text
    status.GetInputPort("utilization").FixValue(context, [100.0])
    assert status.GetOutputPort("limit_status").Eval(context)[LIMIT_STATUS_UTILIZATION] == 0


# --- the station driven by the robot's messages --------------------------------------

class RampReference(LeafSystem):
    """A chain stand-in: at half a cycle, q = q0 + v·(t − t0) and q̇ = v, counting its
    updates (one per tick computed)."""

    def __init__(self, q0, v):
        super().__init__()
        self.q0, self.v = np.asarray(q0, float), np.asarray(v, float)
        self.updates = 0
        self._q = self.DeclareDiscreteState(self.q0)
        self.DeclarePeriodicDiscreteUpdateEvent(T, T / 2, self._Update)
        self.DeclareStateOutputPort("position", self._q)
        self.DeclareVectorOutputPort("velocity", 6,
                                     lambda context, output: output.SetFromVector(self.v))

    def _Update(self, context, discrete_state):
        self.updates += 1
        discrete_state.set_value(self._q, self.q0 + self.v * context.get_time())


class ScriptedRobot:
    """The test plays the controller: one EgmRobot per call, then reads the answer."""

    def __init__(self):
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.settimeout(2.0)
        self.address = None  # the PC's, once it listens

    def Send(self, seqno, q, **flags):
        self.socket.sendto(MakeEgmRobot(seqno=seqno, tm_ms=4 * seqno, position=q,
                                        **flags).SerializeToString(), self.address)

    def Answer(self):
        from drake_pathfollow.egm.messages import EgmSensor

        message = EgmSensor()
        message.ParseFromString(self.socket.recvfrom(4096)[0])
        return ParseEgmSensor(message)

    def Quiet(self, wait=0.05) -> bool:
        self.socket.settimeout(wait)
        try:
            self.socket.recvfrom(4096)
            return False
        except socket.timeout:
            return True
        finally:
            self.socket.settimeout(2.0)


class DrivenStation:
    """The EGM station on a ramp chain (q = Q0 + v·t), driven by EgmDrivenLoop against a
    ScriptedRobot; ``clock``: the wall clock of transport and loop."""

    def __init__(self, v, *, clock=time.monotonic, say=None, pin=True, **config):
        scenario = ScenarioReplace(LoadScenario(data="{}"), station=dataclasses.replace(
            EgmStation(), **config))
        builder = DiagramBuilder()
        self.station = builder.AddNamedSystem("station", MakeEgmStation(scenario))
        self.chain = builder.AddSystem(RampReference(Q0, v))
        builder.Connect(self.chain.GetOutputPort("position"),
                        self.station.GetInputPort("position_reference"))
        builder.Connect(self.chain.GetOutputPort("velocity"),
                        self.station.GetInputPort("velocity_reference"))
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.robot = ScriptedRobot()
        self.transport = EgmUdpTransport(
            listen_host="127.0.0.1", listen_port=0, controller_host="127.0.0.1",
            controller_port=self.robot.socket.getsockname()[1] if pin else 0,
            clock=clock)
        self.robot.address = self.transport.local_address()
        self.stop = None
        self.loop = EgmDrivenLoop(self.simulator, self.station, self.transport,
                                  DrivenLoopSettingsFromScenario(scenario.station),
                                  stop_requested=lambda: self.stop, clock=clock,
                                  say=say)

    def Start(self, q):
        self.robot.Send(0, q)
        status = self.loop.WaitForFirstMessage(2.0)
        SetEgmStationInitialPositions(self.station, self.simulator.get_mutable_context(),
                                      status.position)
        self.simulator.Initialize()
        self.loop.Step()
        return self.robot.Answer()

    def Close(self):
        self.robot.socket.close()
        self.transport.Close()


def test_every_message_is_one_tick_on_the_robots_time():
    v = np.array([0.01, -0.02, 0.03, 0.0, 0.05, 0.1])
    d = DrivenStation(v)
    try:
        first = d.Start(Q0)
        assert first.tm_ms == 0
        answers = [first]
        seqnos = [1, 2, 3, 6, 7, 8, 12]  # two gaps: lost datagrams or a late PC
        for seqno in seqnos:
            d.robot.Send(seqno, Q0 + v * 4e-3 * seqno)
            d.loop.Step()
            answers.append(d.robot.Answer())
        # One answer per message and nothing else: no ticks back to back.
        assert d.robot.Quiet()
        assert d.chain.updates == 1 + len(seqnos)
        # The answer carries the robot's time ...
        assert [a.tm_ms for a in answers[1:]] == [4 * s for s in seqnos]
        # ... and its position step is speedRef × the robot time between the answers.
        for previous, answer in zip(answers[1:], answers[2:]):
            dt = 1e-3 * (answer.tm_ms - previous.tm_ms)
            np.testing.assert_allclose(answer.position - previous.position,
                                       answer.velocity * dt, rtol=1e-9, atol=1e-12)
        counts = d.loop.counts
        assert counts["skipped_ticks"] == 2 + 3 and counts["lost_cycles"] == 5
        assert counts["late_cycles"] == 0
    finally:
        d.Close()


def test_a_backlog_is_answered_once_on_the_newest_message():
    v = np.full(6, 0.01)
    d = DrivenStation(v)
    try:
        d.Start(Q0)
        for seqno in (1, 2, 3):
            d.robot.Send(seqno, Q0)
        import select

        select.select([d.transport.fileno()], [], [], 1.0)
        d.loop.Step()
        answer = d.robot.Answer()
        assert answer.tm_ms == 12
        assert d.robot.Quiet()
        assert d.loop.counts["late_cycles"] == 2
    finally:
        d.Close()


def _ThreeInTheWait(monkeypatch, gap: float) -> dict:
    """The loop's counts after one Step during whose wait (select) the robot sent
    seqnos 6, 7, 8, ``gap`` s apart: together (0), or over a stall of the PC inside its
    wait; the answer is on the newest."""
    import select

    d = DrivenStation(np.full(6, 0.01))
    try:
        d.Start(Q0)
        # The kernel turns receive stamps on lazily (a deferred work item; under load
        # it came after the first datagrams of a new socket, which were then stamped
        # as read): a few cycles 20 ms apart first, one message each.
        for seqno in range(1, 6):
            d.robot.Send(seqno, Q0)
            time.sleep(0.02)
            d.loop.Step()
            d.robot.Answer()
        real_select = select.select

        def ArriveWhileWaiting(*args):
            monkeypatch.setattr(select, "select", real_select)
            for seqno in (6, 7, 8):
                d.robot.Send(seqno, Q0)
                if gap:
                    time.sleep(gap)
            return real_select(*args)

        monkeypatch.setattr(select, "select", ArriveWhileWaiting)
        d.loop.Step()
        assert d.robot.Answer().tm_ms == 32
        assert d.robot.Quiet()
        return dict(d.loop.counts)
    finally:
        d.Close()


def test_a_bunch_that_came_while_the_pc_waited_is_counted_bunched_not_late(
        monkeypatch):
    # Independent robot side: three datagrams every 12 ms read as 1041 late cycles of an
    # idle PC. Arriving together while the loop waits, they are the robot's (or the
    # network's) bunching: answered once on the newest, counted apart.
    counts = _ThreeInTheWait(monkeypatch, gap=0.0)
    assert (counts["bunched_cycles"], counts["late_cycles"]) == (2, 0)


def test_a_backlog_over_a_stall_inside_the_wait_is_late_not_bunched(monkeypatch):
    # A second independent robot side: the PC stopped 150 ms (SIGSTOP) inside its wait
    # for the next datagram; the backlog it then found, sent every 4 ms, was counted as
    # 37 bunched cycles, the robot's or the network's. The kernel's receive stamps show
    # it came over the stall: late.
    counts = _ThreeInTheWait(monkeypatch, gap=0.004)
    assert (counts["bunched_cycles"], counts["late_cycles"]) == (0, 2)


def test_the_loop_answers_until_the_walk_to_a_stopped_arm_is_done():
    # Independent robot side: after motors off the command walked towards the arm but
    # the loop ended after STOP_HOLD_CYCLES at zero speed, 0.7 deg short of it. The arm
    # 40 cycles behind a command at 0.5 rad/s on joint 2 (0.08 rad): answered until the
    # command has braked and gone back there (a command at rest while the readings are
    # judged is not the end), then held STOP_HOLD_CYCLES.
    from drake_pathfollow.egm.driven_loop import STOP_HOLD_CYCLES

    v = np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    d = DrivenStation(v, max_following_error=0.5)
    try:
        d.Start(Q0)
        for seqno in range(1, 61):
            d.robot.Send(seqno, Q0 + v * T * max(seqno - 40, 0))
            d.loop.Step()
            d.robot.Answer()
        q_arm = Q0 + v * T * 20
        answers = []
        with pytest.raises(RunAborted, match="motors are off"):
            for seqno in range(61, 200):
                d.robot.Send(seqno, q_arm, motors_on=False)
                d.loop.Step()
                answers.append(d.robot.Answer())
        positions = np.array([a.position for a in answers])
        assert not np.any(answers[-1].velocity)
        np.testing.assert_allclose(positions[-1], q_arm, atol=1e-12)
        arrived = int(np.argmax(np.all(np.abs(positions - q_arm) <= 1e-12, axis=1)))
        # The brake (9 cycles), the readings judged settled, and the way back (0.088 rad
        # rest to rest at 15 rad/s²: 2·sqrt(0.088/15) = 0.153 s, 38 cycles).
        assert arrived >= 40
        assert len(answers) - arrived >= STOP_HOLD_CYCLES
    finally:
        d.Close()


def test_bad_feedback_ends_the_loop_after_holding_the_last_command():
    v = np.full(6, 0.01)
    d = DrivenStation(v)
    try:
        d.Start(Q0)
        d.robot.Send(1, Q0)
        d.loop.Step()
        commanded = d.robot.Answer().position
        bad = Q0.copy()
        bad[5] += math.radians(30.0)
        with pytest.raises(RunAborted, match="joint 6 reading jumped by 30.000 deg"):
            for seqno in range(2, 20):
                d.robot.Send(seqno, bad)
                d.loop.Step()
                answer = d.robot.Answer()
                np.testing.assert_array_equal(answer.position, commanded)
                np.testing.assert_array_equal(answer.velocity, np.zeros(6))
    finally:
        d.Close()


def test_the_station_stops_the_loop_when_the_robot_stops_following():
    v = np.full(6, 0.01)
    d = DrivenStation(v)
    try:
        d.Start(Q0)
        for seqno in range(1, 4):
            d.robot.Send(seqno, Q0 + v * T * (seqno - 1))
            d.loop.Step()
            d.robot.Answer()
        q_arm = Q0 + v * T * 3
        answers = []
        with pytest.raises(RunAborted, match="EGM motion is not running"):
            for seqno in range(4, 20):
                d.robot.Send(seqno, q_arm, mci_running=False)
                try:
                    d.loop.Step()
                finally:
                    answers.append(d.robot.Answer())
        # Braked from 0.01 rad/s (in one cycle, a·T = 0.06), then back to the arm.
        np.testing.assert_array_equal(answers[0].velocity, np.zeros(6))
        np.testing.assert_allclose(answers[-1].position, q_arm, atol=1e-12)
        np.testing.assert_array_equal(answers[-1].velocity, np.zeros(6))
    finally:
        d.Close()


def _StartOnTheRamp(d, v, messages: int = 3, behind: int = 1) -> list:
    """Starts ``d`` at Q0 and runs ``messages`` of an arm following the ramp
    ``behind`` cycles behind; the answers."""
    d.Start(Q0)
    answers = []
    for seqno in range(1, messages + 1):
        d.robot.Send(seqno, Q0 + v * T * (seqno - behind))
        d.loop.Step()
        answers.append(d.robot.Answer())
    return answers


def test_a_collision_stops_the_command_at_once_then_takes_it_to_the_arm():
    # An independent robot side: on collsionTriggered the command braked on forward,
    # 0.13 deg past an arm its controller had stopped in 8 ms, and waited there. A
    # collision is zero speed at once, where the command is (README), then the arm.
    v = np.full(6, 0.2)
    d = DrivenStation(v)
    try:
        answers = _StartOnTheRamp(d, v)
        assert np.all(answers[-1].velocity > 0)
        q_arm = Q0 + v * T * 2.5
        with pytest.raises(RunAborted, match="collision"):
            for seqno in range(4, 200):
                d.robot.Send(seqno, q_arm, collision=True)
                try:
                    d.loop.Step()
                finally:
                    answers.append(d.robot.Answer())
        after = answers[3:]
        np.testing.assert_array_equal(after[0].velocity, np.zeros(6))
        np.testing.assert_array_equal(after[0].position, answers[2].position)
        # Never beyond the last command in the way it moved, and ending on the arm.
        positions = np.array([a.position for a in after])
        assert np.all(positions <= answers[2].position + 1e-12)
        np.testing.assert_allclose(after[-1].position, q_arm, atol=1e-12)
        np.testing.assert_array_equal(after[-1].velocity, np.zeros(6))
    finally:
        d.Close()


def test_a_new_session_during_a_stop_is_answered_with_where_the_arm_stands():
    # An independent robot side: EGM stopped mid-path (MCI_STOPPED) and a new session
    # began 20 ms later with the arm where it stopped; the PC answered it with its
    # braked command, ahead of the arm, which the controller followed, then stepped it
    # back to the reading: the arm reversed.
    v = np.full(6, 0.2)
    said = []
    d = DrivenStation(v, say=said.append)
    try:
        _StartOnTheRamp(d, v)
        q_arm = Q0 + v * T * 2.5
        for seqno in range(4, 6):
            d.robot.Send(seqno, q_arm, mci_running=False)
            d.loop.Step()
            d.robot.Answer()
        time.sleep(0.02)
        first = None
        with pytest.raises(RunAborted, match="EGM motion is not running"):
            for seqno in range(60000, 60300):  # far from the old sequence
                d.robot.Send(seqno, q_arm)
                time.sleep(0.002)
                d.loop.Step()
                # (No answer to a datagram refused while the new sequence is not yet
                # taken up, and none before a silent tick is due.)
                d.robot.socket.settimeout(0.05)
                try:
                    answer = d.robot.Answer()
                except socket.timeout:
                    continue
                finally:
                    d.robot.socket.settimeout(2.0)
                if first is None and any("restarted its sequence" in t for t in said):
                    first = answer
        assert first is not None, said
        # (To the round trip through degrees.)
        np.testing.assert_allclose(first.position, q_arm, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(first.velocity, np.zeros(6))
    finally:
        d.Close()


def test_a_stop_request_brings_the_command_to_rest_then_ends():
    v = np.full(6, 0.2)
    d = DrivenStation(v)
    try:
        d.Start(Q0)
        answers = []
        with pytest.raises(RunInterrupted):
            for seqno in range(1, 200):
                if seqno == 5:
                    d.stop = 15  # SIGTERM
                d.robot.Send(seqno, Q0)
                try:
                    d.loop.Step()
                finally:
                    answers.append(d.robot.Answer())
        assert not np.any(answers[-1].velocity)
        # At least a few cycles at rest went out before the end.
        at_rest = [not np.any(a.velocity) for a in answers]
        assert all(at_rest[-5:])
    finally:
        d.Close()


@pytest.mark.parametrize("unanswered", [0, 40])
def test_a_silence_after_the_pc_left_the_robot_unanswered_says_so(unanswered):
    # An independent robot side: the PC starved of its CPU left the robot unanswered
    # for 0.5 s, the controller's \CommTimeout ended its session, and the PC said only
    # "the robot has been silent for 1.002 s". 40 cycles (0.16 s) unanswered before the
    # robot's last message: said; none: a silence of the robot's own, said as before.
    d = DrivenStation(np.zeros(6), resume_after_silence=False)
    try:
        d.Start(Q0)
        seqno = 1
        for seqno in range(1, 5):
            d.robot.Send(seqno, Q0)
            d.loop.Step()
            d.robot.Answer()
        for seqno in range(seqno + 1, seqno + 1 + unanswered):
            d.robot.Send(seqno, Q0)
        d.robot.Send(seqno + 1, Q0)
        with pytest.raises(RunAborted) as stop:
            for _ in range(2000):
                d.loop.Step()
        text = str(stop.value)
        assert "the robot has been silent for" in text
        said = "just before it fell silent the PC had answered none of the robot's"
        assert (said in text) is (unanswered > 0), text
        if unanswered:
            assert "messages for 0.160 s (40 of them read late: the PC fell behind)" in text
    finally:
        d.Close()


class _SteppedClock:
    """time.monotonic plus the seconds a test says the PC was frozen for."""

    def __init__(self):
        self.frozen = 0.0

    def __call__(self):
        return time.monotonic() + self.frozen


def test_a_silence_after_a_pc_stall_says_how_long_the_pc_did_not_run():
    # An independent robot side froze the PC for 1.5 s; its socket held only the first
    # 26 of the robot's messages, and the stop said the PC had left "26 of its cycles
    # in a row unanswered (0.105 s)". The arrivals bracket the whole stall.
    clock = _SteppedClock()
    d = DrivenStation(np.zeros(6), resume_after_silence=False, clock=clock)
    try:
        d.Start(Q0)
        seqno = 1
        for seqno in range(1, 5):
            d.robot.Send(seqno, Q0)
            d.loop.Step()
            d.robot.Answer()
        for seqno in range(seqno + 1, seqno + 1 + 26):
            d.robot.Send(seqno, Q0)
        # The backlog is queued before the PC wakes 1.5 s on (transport and loop share
        # the clock, so their arrival stamps step together).
        time.sleep(0.05)
        clock.frozen = 1.5
        with pytest.raises(RunAborted) as stop:
            for _ in range(2000):
                d.loop.Step()
        text = str(stop.value)
        # 1.5 s plus the test's own 0.05 s sleep and cycles, less the one cycle the
        # robot waits for an answer anyway.
        match = re.search(r"answered none of the robot's messages for ([0-9.]+) s "
                          r"\(25 of them read late", text)
        assert match, text
        assert 1.5 <= float(match.group(1)) < 1.5 + 0.5, text
    finally:
        d.Close()


def test_a_second_port_streaming_without_a_port_given_stops_the_run_at_rest():
    # An independent robot side: --controller HOST, and a second sender on the host
    # streaming beside the robot; it took the session and was driven along the path.
    d = DrivenStation(np.full(6, 0.05), pin=False)
    second = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    second.bind(("127.0.0.1", 0))
    try:
        for seqno in range(3):  # a session is taken by a run of three in sequence
            d.robot.Send(seqno, Q0)
        status = d.loop.WaitForFirstMessage(2.0)
        SetEgmStationInitialPositions(d.station, d.simulator.get_mutable_context(),
                                      status.position)
        d.simulator.Initialize()
        answers = []
        with pytest.raises(RunAborted) as stop:
            d.loop.Step()
            answers.append(d.robot.Answer())
            for seqno in range(3, 60):
                second.sendto(MakeEgmRobot(seqno=9000 + seqno, tm_ms=4 * seqno,
                                           position=Q0).SerializeToString(),
                              d.robot.address)
                d.robot.Send(seqno, Q0)
                d.loop.Step()
                answers.append(d.robot.Answer())
        text = str(stop.value)
        assert f"127.0.0.1:{second.getsockname()[1]} sends EgmRobot messages" in text
        assert f"beside the session's 127.0.0.1:{d.robot.socket.getsockname()[1]}" in text
        assert "--controller HOST:PORT" in text
        # Found within the first cycles of its stream, the arm at rest.
        assert len(answers) <= SESSION_START_RUN + 5 + 2
        assert not np.any(answers[-1].velocity)
    finally:
        second.close()
        d.Close()


@pytest.mark.parametrize("speed_deg_s, said", [(4.0, True), (0.0, False)])
def test_an_arm_moving_as_the_session_starts_is_said(speed_deg_s, said):
    # An independent robot side: the arm creeping at J3 4 deg/s when the PC started;
    # the command started at rest where the first reading stood, a step of speed the
    # controller then made, and nothing was said. Noise of 2e-5 rad at rest says nothing.
    lines = []
    d = DrivenStation(np.zeros(6), say=lines.append)
    rng = np.random.default_rng(1)
    v = np.zeros(6)
    v[2] = np.radians(speed_deg_s)
    try:
        d.Start(Q0)
        for seqno in range(1, 8):
            d.robot.Send(seqno, Q0 + v * T * seqno + rng.uniform(-2e-5, 2e-5, 6))
            d.loop.Step()
            d.robot.Answer()
        warned = [line for line in lines if "moving as the EGM session started" in line]
        assert bool(warned) is said, lines
        if said:
            assert warned[0].startswith("warning: the arm was moving as the EGM session "
                                        "started (joint 3 at 4.0 deg/s over its first "
                                        "16 ms of readings)"), warned
    finally:
        d.Close()


def test_the_outage_rule_judges_the_silence_the_run_says():
    # An independent robot side: a 65 ms drop was said as "silent for 0.071 s" and
    # stopped as "an outage of 0.063 s" (the last silent tick's), and a 60 ms one was
    # said as 0.062 s and followed on although an outage is 60 ms and longer. Both now
    # say the silence the supervisor judged at its last tick without a message; the
    # message here comes 20 ms after that tick.
    said = []
    d = DrivenStation(np.zeros(6), resume_after_silence=False, say=said.append)
    try:
        d.Start(Q0)
        for seqno in range(1, 5):
            d.robot.Send(seqno, Q0)
            d.loop.Step()
            d.robot.Answer()
        limit = OUTAGE_FACTOR * EgmStation().watchdog_timeout
        start = time.monotonic()
        while time.monotonic() - start < 1.2 * limit:
            d.loop.Step()
            d.robot.Answer()
        time.sleep(0.02)
        with pytest.raises(RunAborted) as stop:
            for seqno in range(4 + 20, 4 + 100):
                d.robot.Send(seqno, Q0)
                d.loop.Step()
                d.robot.Answer()
        line = next(text for text in said if "then its valid messages resumed" in text)
        said_s = float(re.search(r"silent for ([0-9.]+) s", line).group(1))
        judged_s = float(re.search(r"after an outage of ([0-9.]+) s",
                                   str(stop.value)).group(1))
        assert said_s == judged_s >= limit, (line, str(stop.value))
    finally:
        d.Close()


def test_a_session_ended_after_convergence_held_says_so():
    # An independent robot side: mciConvergenceMet true from t = 2 s, then EGMRunJoint
    # returned; the stop said only "EGM motion is not running", though convergence
    # holding for \CondTime is the first cause of a session that ends by itself.
    d = DrivenStation(np.zeros(6))
    try:
        d.Start(Q0)

        def Send(seqno, converged, **flags):
            message = MakeEgmRobot(seqno=seqno, tm_ms=4 * seqno, position=Q0, **flags)
            message.mciConvergenceMet = converged
            d.robot.socket.sendto(message.SerializeToString(), d.robot.address)

        for seqno in range(1, 20):
            Send(seqno, converged=seqno >= 10)
            d.loop.Step()
            d.robot.Answer()
        with pytest.raises(RunAborted) as stop:
            for seqno in range(20, 200):
                Send(seqno, converged=True, mci_running=False)
                d.loop.Step()
                d.robot.Answer()
        text = str(stop.value)
        assert "EGM motion is not running" in text
        assert "; mciConvergenceMet had held since t = 0.040 s (robot time)" in text, text
        assert d.loop.Stats()["convergence_met_cycles"] >= 10
    finally:
        d.Close()


@pytest.mark.parametrize("offset_deg, said", [(0.0, False), (5.0, True)])
def test_planned_joints_off_the_pcs_references_are_said(offset_deg, said):
    # An independent robot side reported EgmRobot.planned 5 deg off the PC's command on
    # joint 1 for a whole run: not a word, exit 0. The robot's planned is what it
    # executes; the run goes on (the feedback is what the supervisor judges).
    lines = []
    d = DrivenStation(np.full(6, 0.01))
    d.loop._say = lines.append
    try:
        answer = d.Start(Q0)
        for seqno in range(1, 120):
            message = MakeEgmRobot(seqno=seqno, tm_ms=4 * seqno, position=answer.position)
            planned = np.rad2deg(answer.position)
            planned[0] += offset_deg
            message.planned.joints.joints.extend(planned.tolist())
            d.robot.socket.sendto(message.SerializeToString(), d.robot.address)
            d.loop.Step()
            answer = d.robot.Answer()
        stats = d.loop.Stats()
    finally:
        d.Close()
    warned = [line for line in lines if "the robot's planned joints" in line]
    assert bool(warned) is said, lines
    if said:
        assert len(warned) == 1
        assert "5.00 deg on joint 1 from every reference the PC sent" in warned[0]
        assert stats["planned_off_max_deg"] == pytest.approx(5.0, abs=0.01)
        assert stats["planned_off_cycles"] >= 100
    else:
        assert stats["planned_off_max_deg"] <= 1e-9


@pytest.mark.parametrize("ran_on, drift", [(True, 1.5e-3), (False, 1.5e-3), (True, 0.1)])
def test_a_hold_for_cycles_the_pc_missed_brakes_from_where_the_arm_ran_on_to(ran_on,
                                                                            drift):
    # The PC left 12 cycles unanswered (seqnos 41-52 never answered: lost or late,
    # counted as missed), and the controller kept the last correction meanwhile, its
    # speed too: the arm ran on at 0.1 rad/s, 5.2 mrad past its reading before. The hold
    # must brake from there at that speed, a robot cycle's braking (a·T = 0.06-0.1
    # rad/s) at a time: braked from the last command instead, over the 13 periods since
    # it, the command stood 5 mrad behind the arm at rest (the arm pulled back, at 25
    # times the acceleration). An arm that stayed where the last command put it is held
    # from the last command, as before. Joint 6, at rest, reads 1.5 mrad off (noise, a
    # settling servo): it did not run on, and stays at its command; 0.1 rad off, beyond
    # the following bound, it is a following error, whatever the others did.
    from test_egm_end_to_end import LIMITS

    v = np.array([0.1, 0.1, 0.1, 0.1, 0.1, 0.0])
    d = DrivenStation(v)
    try:
        d.Start(Q0)
        for seqno in range(1, 41):
            d.robot.Send(seqno, Q0 + v * T * seqno)
            d.loop.Step()
            last = d.robot.Answer()
        q_arm = Q0 + v * T * (53 if ran_on else 40) + [0, 0, 0, 0, 0, drift]
        d.robot.Send(53, q_arm)
        if drift > 0.05:
            # (The stop then watches the readings for up to SETTLE_WAIT: none come.)
            with pytest.raises(RunAborted, match="joint 6 is 5.730 deg from the commanded"):
                for _ in range(int(1.5 * SETTLE_WAIT / T)):
                    d.loop.Step()
            return
        d.loop.Step()
        answer = d.robot.Answer()
        supervisor = d.station.GetSubsystemByName("egm_supervisor")
        context = supervisor.GetMyContextFromRoot(d.simulator.get_context())
        assert supervisor.Reason(context) == SupervisorReason.kMissedCycles
        step = np.asarray(LIMITS.acceleration) * T
        if ran_on:
            assert supervisor.Counts(context)["resumed_from_arm"] == 1
            moving = v > 0
            np.testing.assert_allclose(answer.velocity[moving], (v - step)[moving],
                                       rtol=0, atol=1e-12)
            np.testing.assert_allclose(answer.position[moving],
                                       (q_arm + T * (v - step))[moving], rtol=0,
                                       atol=1e-12)
            assert answer.velocity[5] == 0.0 and answer.position[5] == Q0[5]
        else:
            assert supervisor.Counts(context)["resumed_from_arm"] == 0
            # Braked from the last command, behind the arm no farther than it was.
            assert np.all(answer.position >= last.position - 1e-12)
    finally:
        d.Close()


@pytest.mark.parametrize("glitch", [True, False])
def test_a_reading_that_jumped_for_one_message_of_a_backlog_stops_the_run(glitch):
    # An independent robot side: the PC stalled 300 ms, and one message of the backlog
    # it then found read joint 2 20 deg off (the next back where it was). Against the
    # reading accepted before the stall that was within what the joint could move in
    # 300 ms, and the run went on. One message against the next, 4 ms apart, it is a
    # jump: the run stops, braking its last command. A backlog that moves smoothly is
    # not one.
    v = np.full(6, 0.05)
    d = DrivenStation(v)
    try:
        _StartOnTheRamp(d, v, messages=30, behind=0)
        for seqno in range(31, 106):  # 300 ms queued while the PC did not run
            q = Q0 + v * T * seqno
            if glitch and seqno == 70:
                q = q + np.where(np.arange(6) == 1, np.deg2rad(20.0), 0.0)
            d.robot.Send(seqno, q)
        time.sleep(0.02)
        if not glitch:
            d.loop.Step()
            d.robot.Answer()
            supervisor = d.station.GetSubsystemByName("egm_supervisor")
            context = supervisor.GetMyContextFromRoot(d.simulator.get_context())
            assert supervisor.State(context) != SupervisorState.kStopped
            return
        with pytest.raises(RunAborted, match=(
                r"joint 2 reading jumped by 20.0\d\d deg between two of its messages "
                r"\(seqno 69 and 70")):
            for seqno in range(106, 400):  # the arm at rest where it was
                d.loop.Step()
                d.robot.Answer()
                d.robot.Send(seqno, Q0 + v * T * 105)
    finally:
        d.Close()


@pytest.mark.parametrize("lost", [True, False])
def test_answers_that_do_not_reach_the_robot_end_the_run_where_the_arm_stands(lost):
    # An independent robot side: the PC's answers lost for 100 ms (the robot's own
    # messages coming), the controller holding its last correction and reporting it as
    # its planned joints. Unnoticed, the command went 0.9 deg ahead of the arm, which
    # lunged there at 30 deg/s once answers came through. Planned joints that followed
    # the answers and then stand still for max_missed_cycles messages while the answers
    # move on: the run stops with the command where the arm stands, at rest. A robot
    # that takes its answers up (planned following them) goes on.
    v = np.full(6, 0.1)
    d = DrivenStation(v)
    try:
        d.Start(Q0)
        held = Q0
        for seqno in range(1, 41):
            d.robot.Send(seqno, held, planned=held)
            d.loop.Step()
            held = np.asarray(d.robot.Answer().position)
        if not lost:
            for seqno in range(41, 80):
                d.robot.Send(seqno, held, planned=held)
                d.loop.Step()
                held = np.asarray(d.robot.Answer().position)
            supervisor = d.station.GetSubsystemByName("egm_supervisor")
            context = supervisor.GetMyContextFromRoot(d.simulator.get_context())
            assert supervisor.State(context) == SupervisorState.kOk
            return
        arm = held.copy()  # where the arm stands: at the correction it holds
        answers = []
        with pytest.raises(RunAborted, match=(
                r"planned joints \(EgmRobot.planned\) stood still for 10 of its messages"
                r".* the PC's answers are not reaching it")):
            for seqno in range(41, 120):
                d.robot.Send(seqno, arm, planned=arm)
                d.loop.Step()
                answers.append(d.robot.Answer())  # (lost on the way to the robot)
        # Detected after 10 messages, and the last answers are the arm's position at rest.
        assert len(answers) <= 10 + 1 + 5 + 1
        np.testing.assert_allclose(answers[-1].position, arm, atol=1e-9)
        assert not np.any(answers[-1].velocity)
    finally:
        d.Close()


def test_state_fields_that_stop_coming_mid_run_are_said_once():
    # A controller whose messages stopped carrying motorState, rapidExecState and
    # mciState went on with nothing said, where one that never sent them is said at the
    # start: the PC can no longer see the motors going off (an independent robot side).
    said = []
    d = DrivenStation(np.zeros(6), say=said.append)
    try:
        d.Start(Q0)
        for seqno in range(1, 6):
            d.robot.Send(seqno, Q0)
            d.loop.Step()
            d.robot.Answer()
        assert not [line for line in said if "no longer carry" in line]
        for seqno in range(6, 12):
            message = MakeEgmRobot(seqno=seqno, tm_ms=4 * seqno, position=Q0)
            for name in ("motorState", "mciState"):
                message.ClearField(name)
            d.robot.socket.sendto(message.SerializeToString(), d.robot.address)
            d.loop.Step()
            d.robot.Answer()
        lines = [line for line in said if "no longer carry" in line]
        assert lines == [
            "warning: the robot's messages no longer carry motorState and mciState (from "
            "seqno 6): the PC cannot see the motors going off or the program or EGM motion "
            "stopping by them any more; only the following-error and frozen-feedback "
            "checks stop the run then"], said
    finally:
        d.Close()
