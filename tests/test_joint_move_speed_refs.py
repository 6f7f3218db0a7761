"""The joint move's speed references against its position references: each position
reference is the previous one plus speedRef times the tick's interval (the EGM
contract the path chain keeps, q_k = q_{k-1} + h·v_k; real-cell QA #10 found the move's
steps up to 1.6 % off it), while the move still ends exactly at its goal at rest
within its joint limits."""

import numpy as np
import pytest
from pydrake.systems.analysis import InitializeParams, Simulator

from drake_pathfollow.systems.joint_move import JointMoveSource, MoveDuration

PERIOD = 0.004
VELOCITY = np.full(6, 2.0)
ACCELERATION = np.full(6, 10.0)
FRACTION = 0.5
Q0 = np.array([0.3, -0.2, 0.1, 0.7, -0.4, 0.25])
Q1 = np.array([1.1, 0.45, -0.6, -0.3, 0.35, 1.8])


class _Ticks:
    """A JointMoveSource ticked at T/2 of every period T (as in the diagram), with the
    robot-driven loop's jump over skipped cycles; records (t, q, v) after each tick."""

    def __init__(self):
        self.source = JointMoveSource(6, period=PERIOD, offset=PERIOD / 2,
                                      velocity_limit=VELOCITY,
                                      acceleration_limit=ACCELERATION, fraction=FRACTION)
        self.simulator = Simulator(self.source)
        self.context = self.simulator.get_mutable_context()
        self.source.GetInputPort("position_measured").FixValue(self.context, Q0)
        self.source.get_hold_input_port().FixValue(self.context, [0.0])
        self.simulator.Initialize()
        self.cycle = 0
        self.t, self.q, self.v = [], [], []

    def Tick(self, cycles: int = 1) -> None:
        """The next tick, ``cycles`` robot cycles after the last (more than one: the
        cycles between are skipped, as EgmDrivenLoop skips them)."""
        if cycles > 1:
            self.simulator.AdvanceTo((self.cycle + 0.75) * PERIOD)
            self.context.SetTime((self.cycle + cycles - 0.1) * PERIOD)
            self.simulator.Initialize(InitializeParams(suppress_initialization_events=True))
        self.cycle += cycles
        self.simulator.AdvanceTo((self.cycle + 0.75) * PERIOD)
        self.t.append((self.cycle + 0.5) * PERIOD)
        self.q.append(self.source.GetOutputPort("position").Eval(self.context).copy())
        self.v.append(self.source.GetOutputPort("velocity").Eval(self.context).copy())

    def Hold(self, held: bool) -> None:
        self.source.get_hold_input_port().FixValue(self.context, [1.0 if held else 0.0])

    def Arrays(self):
        return np.array(self.t), np.array(self.q), np.array(self.v)


def _AssertStepsMatchSpeeds(t, q, v):
    """Every step q_k - q_{k-1} is v_k·(t_k - t_{k-1}) within 1 % (the contract),
    1e-12 rad for steps that are all but zero (a step of round-off at rest)."""
    h = np.diff(t)[:, None]
    predicted = v[1:] * h
    error = np.abs(np.diff(q, axis=0) - predicted)
    bad = np.flatnonzero((error > 0.01 * np.abs(predicted) + 1e-12).any(axis=1))
    assert bad.size == 0, (
        f"{bad.size} of {len(h)} steps differ from speedRef·h by more than 1 %; the "
        f"first at t = {t[bad[0] + 1]:.3f} s: step {np.diff(q, axis=0)[bad[0]]} vs "
        f"{predicted[bad[0]]}")


def test_each_position_reference_is_the_previous_plus_speed_ref_times_the_interval():
    ticks = _Ticks()
    T = MoveDuration(Q0, Q1, VELOCITY, ACCELERATION, fraction=FRACTION)
    # Two ticks before the move: at its start, at rest (the echo of the measurement).
    ticks.Tick()
    ticks.Tick()
    ticks.source.SetMove(ticks.context, Q0, Q1, t0=ticks.t[-1], duration=T)
    while ticks.context.get_time() < T + 0.2:
        ticks.Tick()
    t, q, v = ticks.Arrays()
    _AssertStepsMatchSpeeds(t, q, v)
    # The positions are the quintic's at each tick; it ends at its goal exactly, at rest.
    np.testing.assert_array_equal(q[-1], Q1)
    np.testing.assert_array_equal(v[-1], np.zeros(6))
    # Mean speeds over the steps are never above the quintic's peak speed, and their
    # changes over equal steps (second differences of the quintic) never above its peak
    # acceleration: the move's limits (fraction of the joints').
    assert np.all(np.abs(v) <= FRACTION * VELOCITY * (1 + 1e-9))
    assert np.all(np.abs(np.diff(v, axis=0)) / PERIOD
                  <= FRACTION * ACCELERATION * (1 + 1e-9))
    # The move reaches the speed limit of its slowest joint's ratio: not made slower.
    assert np.abs(v).max() >= 0.99 * FRACTION * VELOCITY.max()


def test_the_contract_holds_over_skipped_cycles_and_through_a_hold():
    # Cycles 2 and 3 skipped mid-acceleration (one tick covers 3 cycles), then a hold
    # from 0.5 s that brakes the reference to rest, then the rest of the move re-planned
    # from where its command stopped.
    ticks = _Ticks()
    T = MoveDuration(Q0, Q1, VELOCITY, ACCELERATION, fraction=FRACTION)
    ticks.Tick()
    ticks.source.SetMove(ticks.context, Q0, Q1, t0=ticks.t[-1], duration=T)
    while ticks.context.get_time() < 0.3:
        ticks.Tick()
    ticks.Tick(3)
    while ticks.context.get_time() < 0.5:
        ticks.Tick()
    ticks.Hold(True)
    while not (ticks.source.IsHeld(ticks.context) and not np.any(ticks.v[-1])):
        ticks.Tick()
    q_stopped = ticks.q[-1]
    ticks.Hold(False)
    ticks.Tick()
    assert not ticks.source.IsHeld(ticks.context)
    np.testing.assert_array_equal(ticks.q[-1], q_stopped)  # from the held command
    while ticks.context.get_time() < ticks.source.EndTime(ticks.context) + 0.1:
        ticks.Tick()
    t, q, v = ticks.Arrays()
    assert ticks.source.HoldCount(ticks.context) == 1
    _AssertStepsMatchSpeeds(t, q, v)
    np.testing.assert_array_equal(q[-1], Q1)
    np.testing.assert_array_equal(v[-1], np.zeros(6))
    assert np.all(np.abs(v) <= FRACTION * VELOCITY * (1 + 1e-9))


@pytest.mark.parametrize("cycles", [1, 2, 5])
def test_the_speed_ref_is_the_step_over_the_tick_s_interval(cycles):
    # Mid-move, the tick after `cycles` robot cycles sends the quintic's position at
    # its time and the mean speed since the last tick's (not the derivative there).
    ticks = _Ticks()
    T = MoveDuration(Q0, Q1, VELOCITY, ACCELERATION, fraction=FRACTION)
    ticks.source.SetMove(ticks.context, Q0, Q1, t0=0.0, duration=T)
    while ticks.context.get_time() < 0.4:
        ticks.Tick()
    t_last, q_last = ticks.t[-1], ticks.q[-1]
    ticks.Tick(cycles)
    h = ticks.t[-1] - t_last
    assert h == pytest.approx(cycles * PERIOD, abs=1e-12)
    q_quintic, _ = ticks.source.Quintic(ticks.context, ticks.t[-1])
    np.testing.assert_allclose(ticks.q[-1], q_quintic, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ticks.v[-1], (q_quintic - q_last) / h, rtol=0, atol=1e-9)
