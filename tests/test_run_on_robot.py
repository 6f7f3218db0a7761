"""The run sequence (joint move to the start pose, path, hold) on the simulated station."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.runs.run_on_robot import RunScenario
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.systems.joint_move import JointMoveSource, MoveDuration


def test_move_duration_respects_the_limits():
    velocity = np.full(6, 2.0)
    acceleration = np.full(6, 10.0)
    q0, q1 = np.zeros(6), np.array([1.0, 0, 0, 0, 0, 0])
    T = MoveDuration(q0, q1, velocity, acceleration, fraction=0.5)
    # Quintic: peak speed 15/8·Δ/T ≤ 1 rad/s and peak acceleration 10/√3·Δ/T² ≤ 5 rad/s².
    assert T == pytest.approx(max(15 / 8 / 1.0, np.sqrt(10 / np.sqrt(3) / 5.0)))
    # The source, ticked every 4 ms: before a move it echoes the measurement at rest;
    # with one, its reference at each tick is the quintic at that tick's time.
    period = 0.004
    source = JointMoveSource(6, period=period, velocity_limit=velocity,
                             acceleration_limit=acceleration, fraction=0.5)
    simulator = Simulator(source)
    context = simulator.get_mutable_context()
    source.GetInputPort("position_measured").FixValue(context, np.full(6, 0.3))
    source.get_hold_input_port().FixValue(context, [0.0])
    simulator.Initialize()
    np.testing.assert_array_equal(source.GetOutputPort("position").Eval(context),
                                  np.full(6, 0.3))
    np.testing.assert_array_equal(source.GetOutputPort("velocity").Eval(context), np.zeros(6))
    source.SetMove(context, q0, q1, t0=0.1, duration=T)
    times, q, v = [], [], []
    for k in range(int((0.1 + T + 0.2) / period)):
        simulator.AdvanceTo((k + 0.5) * period)  # runs the tick at k·period
        times.append(k * period)
        q.append(source.GetOutputPort("position").Eval(context)[0])
        v.append(source.GetOutputPort("velocity").Eval(context)[0])
        q_quintic, v_quintic = source.Quintic(context, times[-1])
        assert q[-1] == pytest.approx(q_quintic[0], abs=1e-12)
    times, q, v = np.array(times), np.array(q), np.array(v)
    assert q[0] == 0.0 and q[-1] == pytest.approx(1.0)
    assert np.abs(v).max() <= 1.0 + 1e-9
    # v is the step just taken over its interval (the EGM contract: q_k = q_{k-1} + h·v_k).
    np.testing.assert_allclose(np.diff(q) / np.diff(times), v[1:], rtol=0, atol=1e-12)
    assert np.abs(np.gradient(v, times)).max() <= 5.0 * 1.01


def test_run_moves_from_home_to_the_start_then_follows_the_path(tmp_path):
    # The 7 mm gear flank on the kinematic station, the arm starting at its home pose.
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "gear_flank.yaml")
    scenario.station.kinematic = True
    result = RunScenario(scenario, out_dir=tmp_path, realtime=False, save_figures=False)
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    # The log starts at the path start (after the move): the tool 10 mm beside the path.
    assert m["initial_offset_m"] == pytest.approx(0.010, abs=0.5e-3)
    assert m["tracking_cross_track_max_m"] <= 0.3e-3
    assert (tmp_path / "metrics.json").is_file() and (tmp_path / "log.npz").is_file()


def test_a_run_refuses_to_start_the_path_away_from_the_start_pose():
    from drake_pathfollow.runs.run_on_robot import CheckAtStart

    q_start = np.deg2rad([10.0, -20.0, 30.0, -40.0, 50.0, -60.0])
    CheckAtStart(q_start + np.deg2rad(0.5), q_start)
    q = q_start.copy()
    q[3] += np.deg2rad(73.6)
    with pytest.raises(RuntimeError, match=r"joint 4 is 73\.60 deg from it after the move"):
        CheckAtStart(q, q_start)


def test_joint_move_brakes_while_held_and_replans_from_where_its_command_stopped():
    # A 1 rad move of joint 1, limits 2 rad/s and 10 rad/s² at fraction 0.5: planned in
    # 1.875 s. Ticks every T = 4 ms at T/2 (as in the diagram). Held from 0.5 s: the
    # reference decelerates from its last value at the acceleration limit (the
    # supervisor's law, BrakeStep), whatever the measurement says; once the hold is
    # over and the reference at rest, the rest of the move is planned from there.
    from drake_pathfollow.control.braking import BrakeStep

    period, velocity, acceleration = 0.004, np.full(6, 2.0), np.full(6, 10.0)
    source = JointMoveSource(6, period=period, offset=period / 2, velocity_limit=velocity,
                             acceleration_limit=acceleration, fraction=0.5)
    simulator = Simulator(source)
    context = simulator.get_mutable_context()
    q0, q1 = np.zeros(6), np.array([1.0, 0, 0, 0, 0, 0])
    T = MoveDuration(q0, q1, velocity, acceleration, fraction=0.5)
    measured = source.GetInputPort("position_measured")
    hold = source.get_hold_input_port()
    measured.FixValue(context, q0)
    hold.FixValue(context, [0.0])
    simulator.Initialize()
    source.SetMove(context, q0, q1, t0=0.0, duration=T)
    simulator.AdvanceTo(0.5)
    q_h = source.GetOutputPort("position").Eval(context).copy()
    v_h = source.GetOutputPort("velocity").Eval(context).copy()
    assert 0.0 < q_h[0] < 1.0 and v_h[0] > 0.5
    measured.FixValue(context, np.full(6, -3.0))  # nonsense: never a target
    hold.FixValue(context, [1.0])
    q, v = q_h, v_h
    for _ in range(10):
        simulator.AdvanceTo(context.get_time() + period)
        q, v = BrakeStep(q, v, acceleration, period)
        np.testing.assert_allclose(source.GetOutputPort("position").Eval(context), q,
                                   rtol=0, atol=1e-15)
        np.testing.assert_allclose(source.GetOutputPort("velocity").Eval(context), v,
                                   rtol=0, atol=1e-15)
    assert source.IsHeld(context) and source.HoldCount(context) == 1
    simulator.AdvanceTo(0.8)  # braked to rest by now (v_h / a < 0.2 s)
    q_rest = source.GetOutputPort("position").Eval(context).copy()
    assert not np.any(source.GetOutputPort("velocity").Eval(context))
    hold.FixValue(context, [0.0])
    simulator.AdvanceTo(0.8 + period)  # the tick at 0.802 re-plans
    assert not source.IsHeld(context)
    T_rest = MoveDuration(q_rest, q1, velocity, acceleration, fraction=0.5)
    assert source.EndTime(context) == pytest.approx(0.802 + T_rest, abs=1e-9)
    np.testing.assert_allclose(source.GetOutputPort("position").Eval(context), q_rest,
                               atol=1e-12)
    simulator.AdvanceTo(source.EndTime(context) + 0.1)
    np.testing.assert_allclose(source.GetOutputPort("position").Eval(context), q1, atol=1e-12)
    assert source.HoldCount(context) == 1
