"""The approach move's TCP speed: capped by the station's max_move_tcp_speed (250 mm/s,
the T1 limit, by default) on top of the joint limits. Real-cell QA #4 measured the
move at 420-714 mm/s by FK of what the robot was sent."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_pathfollow.models import ArmLimits, HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.planning.plan_run import MoveLimits
from drake_pathfollow.scenario import (
    CheckScenario, EgmStation, Scenario, ScenarioError, SimEgmStation)
from drake_pathfollow.station.profile import StationProfileOf
from drake_pathfollow.systems.joint_move import JointMoveSource, MoveDuration, MoveTcpSpeed

PERIOD = 0.004
T1_SPEED = 0.250  # m/s: ISO 10218-1's manual reduced speed
# A move from the home pose that turns every joint (largest step 46 deg).
STEP = np.array([0.6, 0.5, -0.4, 0.8, -0.6, 0.7])


def _Arm(robot):
    plant = MakeRobotPlant(robot, "sanding_tool")
    return plant, TcpFrame(plant)


def _TcpPositions(plant, frame_E, Q):
    context = plant.CreateDefaultContext()
    out = []
    for q in Q:
        plant.SetPositions(context, q)
        out.append(frame_E.CalcPoseInWorld(context).translation())
    return np.array(out)


def _Source(robot, station):
    """The approach move as the diagram builds it: the station's move limits, its TCP
    cap, the model's accelerations for a hold."""
    plant, frame_E = _Arm(robot)
    limits = ArmLimits(plant)
    profile = StationProfileOf(Scenario(robot=robot, station=station))
    move = MoveLimits(limits, profile)
    tcp_speed = MoveTcpSpeed(plant, frame_E)
    source = JointMoveSource(6, period=PERIOD, offset=PERIOD / 2,
                             velocity_limit=move.velocity,
                             acceleration_limit=move.acceleration, fraction=1.0,
                             brake_acceleration=limits.acceleration,
                             tcp_speed=tcp_speed,
                             tcp_speed_limit=profile.move_tcp_speed_cap)
    return plant, frame_E, move, tcp_speed, source, profile.move_tcp_speed_cap


def _Run(source, q0, hold_from=None, hold_until=None):
    """Ticks ``source`` (fixed measurement q0) to its end; the references, (n, 6)."""
    simulator = Simulator(source)
    context = simulator.get_mutable_context()
    source.GetInputPort("position_measured").FixValue(context, q0)
    hold = source.get_hold_input_port()
    hold.FixValue(context, [0.0])
    simulator.Initialize()
    simulator.AdvanceTo(2 * PERIOD)
    duration = source.PlanMove(context, q0, q0 + STEP, context.get_time())
    peak = source.PeakTcpSpeed(context)
    Q = []
    while context.get_time() < source.EndTime(context) + 0.05 or source.IsHeld(context):
        t = context.get_time()
        if hold_from is not None:
            hold.FixValue(context, [1.0 if hold_from <= t < hold_until else 0.0])
        simulator.AdvanceTo(t + PERIOD)
        Q.append(source.GetOutputPort("position").Eval(context).copy())
    return np.array(Q), duration, peak


@pytest.mark.parametrize("robot", ["irb120", "irb1200"])
def test_the_approach_move_s_tcp_speed_is_capped_at_the_station_s_limit(robot):
    station = EgmStation()
    assert station.max_move_tcp_speed == T1_SPEED
    assert SimEgmStation().max_move_tcp_speed == T1_SPEED
    plant, frame_E, move, tcp_speed, source, cap = _Source(robot, station)
    assert cap == T1_SPEED
    q0 = HomePositions(robot)
    # By the joint limits alone the move is far faster than T1 at the TCP.
    by_joints = MoveDuration(q0, q0 + STEP, move.velocity, move.acceleration,
                             fraction=1.0)
    sampled, bound = tcp_speed.PeakFactors(q0, q0 + STEP)
    assert sampled / by_joints > 1.5 * cap
    Q, duration, (peak_sampled, peak_bound) = _Run(source, q0)
    assert duration == pytest.approx(bound / cap, rel=1e-12)
    assert peak_bound == pytest.approx(cap, rel=1e-12) and peak_sampled <= peak_bound
    # What the station is sent: each chord between two references is no faster than
    # the move's fastest instant, which the bound keeps at the cap ...
    chord = np.linalg.norm(np.diff(_TcpPositions(plant, frame_E, Q), axis=0), axis=1)
    assert chord.max() / PERIOD <= cap * (1 + 1e-9)
    # ... and the stretch is no longer than the bound's slack needs (the chord at the
    # peak is the peak speed to O(h²) of a 4 ms step over a move of seconds).
    assert chord.max() / PERIOD >= cap * sampled / bound * (1 - 1e-3)
    np.testing.assert_array_equal(Q[-1], q0 + STEP)


def test_a_move_replanned_after_a_hold_keeps_the_cap():
    plant, frame_E, _, _, source, cap = _Source("irb120", EgmStation())
    q0 = HomePositions("irb120")
    Q, _, _ = _Run(source, q0, hold_from=1.0, hold_until=1.3)
    chord = np.linalg.norm(np.diff(_TcpPositions(plant, frame_E, Q), axis=0), axis=1)
    assert chord.max() / PERIOD <= cap * (1 + 1e-9)
    np.testing.assert_array_equal(Q[-1], q0 + STEP)


@pytest.mark.parametrize("robot", ["irb120", "irb1200"])
def test_the_peak_bound_holds_between_the_samples(robot):
    # Against the shape factor |J(q)·Δq|·s'(x) sampled 20 times finer than the bound's
    # most samples: never above the bound, and the largest sample never above the
    # true peak.
    plant, frame_E = _Arm(robot)
    tcp_speed = MoveTcpSpeed(plant, frame_E)
    q0 = HomePositions(robot)
    rng = np.random.default_rng(7)
    x = np.linspace(0.0, 1.0, 20001)
    s = x ** 3 * (10 - 15 * x + 6 * x * x)
    ds = 30 * x * x * (1 - x) ** 2
    for dq in (STEP, rng.uniform(-1.5, 1.5, 6)):
        sampled, bound = tcp_speed.PeakFactors(q0, q0 + dq)
        dense = max(d * tcp_speed.Speed(q0 + si * dq, dq) for si, d in zip(s, ds))
        assert sampled <= dense * (1 + 1e-12)
        assert dense <= bound


@pytest.mark.parametrize("station", [EgmStation, SimEgmStation])
@pytest.mark.parametrize("value", [0.0, -0.25, float("nan"), float("inf"), "fast"])
def test_the_scenario_refuses_a_tcp_cap_that_is_not_a_positive_speed(station, value):
    with pytest.raises(ScenarioError, match=r"station\.max_move_tcp_speed must be (a finite number )?> 0 m/s"):
        CheckScenario(Scenario(station=station(max_move_tcp_speed=value)))


def test_planning_and_saying_a_move_takes_few_kinematics_evaluations():
    # Planned between two EGM cycles at the move's start, while the robot waits for
    # answers: an even 1 % grid evaluated the Jacobian ~1000 times for every move, twice
    # (the plan, then the peak it says), 60 ms on this machine, and every run held at its
    # start for "the PC fell behind". Now each move's factors are bounded within
    # max_samples evaluations (the bound halving only near the peak), and the peak said
    # reuses the plan's.
    plant, frame_E, _, tcp_speed, source, _ = _Source("irb120", EgmStation())
    q0 = HomePositions("irb120")
    rng = np.random.default_rng(3)
    for dq in (STEP, *rng.uniform(-1.5, 1.5, (5, 6))):
        before = tcp_speed.evaluations
        context = source.CreateDefaultContext()
        source.PlanMove(context, q0, q0 + dq, 0.0)
        source.PeakTcpSpeed(context)
        evaluations = tcp_speed.evaluations - before
        assert evaluations <= 512, evaluations
        # The bound holds (test_the_peak_bound_holds_between_the_samples checks it
        # against a dense grid) and is within the slack where the halving reached it.
        sampled, bound = tcp_speed.PeakFactors(q0, q0 + dq)
        assert sampled <= bound
        if evaluations < 512:
            assert bound <= sampled * 1.05 * (1 + 1e-12)
