"""The injected disturbances: PoseNoise's statistics and reproducibility, ArmStall's hold,
and the scenario checks that keep them off the real cell."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_pathfollow.scenario import LoadScenario, ScenarioError
from drake_pathfollow.systems.disturbances import ArmStall, PoseNoise

PERIOD = 0.004


def _noisy(noise, context, time):
    context.SetTime(time)
    return noise.get_X_WE_noisy_output_port().Eval(context)


def test_pose_noise_statistics_and_reproducibility():
    noise = PoseNoise(position_std=1e-4, rotation_std=1e-3, period=PERIOD, seed=7)
    context = noise.CreateDefaultContext()
    X = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.4, 0.0, 0.2])
    noise.get_X_WE_input_port().FixValue(context, X)
    count = 4000
    dp = np.empty((count, 3))
    dtheta = np.empty((count, 3))
    for k in range(count):
        # Mid-tick, where the chain runs (T/2).
        X_noisy = _noisy(noise, context, (k + 0.5) * PERIOD)
        dp[k] = X_noisy.translation() - X.translation()
        dR = X_noisy.rotation().multiply(X.rotation().inverse()).ToAngleAxis()
        dtheta[k] = dR.angle() * dR.axis()
    # Sample mean within 4 standard errors σ/√N, sample std within 4 of its own
    # standard error σ/√(2N) (a false failure has probability ~1e-4 per component).
    for samples, sigma in ((dp, 1e-4), (dtheta, 1e-3)):
        np.testing.assert_array_less(np.abs(samples.mean(axis=0)), 4 * sigma / np.sqrt(count))
        np.testing.assert_array_less(np.abs(samples.std(axis=0) - sigma),
                                     4 * sigma / np.sqrt(2 * count))
    # Within a tick the noise is the same however often it is evaluated; the same seed
    # gives the same run, another seed another.
    a = _noisy(noise, context, 10.25 * PERIOD).translation()
    b = _noisy(noise, context, 10.75 * PERIOD).translation()
    np.testing.assert_array_equal(a, b)
    other = PoseNoise(position_std=1e-4, rotation_std=1e-3, period=PERIOD, seed=7)
    other_context = other.CreateDefaultContext()
    other.get_X_WE_input_port().FixValue(other_context, X)
    np.testing.assert_array_equal(_noisy(other, other_context, 10.5 * PERIOD).translation(), a)
    third = PoseNoise(position_std=1e-4, rotation_std=1e-3, period=PERIOD, seed=8)
    third_context = third.CreateDefaultContext()
    third.get_X_WE_input_port().FixValue(third_context, X)
    assert not np.array_equal(_noisy(third, third_context, 10.5 * PERIOD).translation(), a)


def test_pose_noise_zero_is_the_identity_and_bad_values_are_refused():
    noise = PoseNoise(position_std=0.0, rotation_std=0.0, period=PERIOD)
    context = noise.CreateDefaultContext()
    X = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.4, 0.0, 0.2])
    noise.get_X_WE_input_port().FixValue(context, X)
    assert _noisy(noise, context, 0.01).IsExactlyEqualTo(X)
    with pytest.raises(ValueError, match="position_std must be >= 0"):
        PoseNoise(position_std=-1.0, rotation_std=0.0, period=PERIOD)


def test_arm_stall_holds_the_last_reference_and_tells_the_diff_ik():
    stall = ArmStall(2, start=0.1, duration=0.5, period=PERIOD, offset=0.75 * PERIOD)
    context = stall.CreateDefaultContext()
    stall.SetInitialPositions(context, [0.0, 0.0])
    position, velocity, hold = (stall.GetOutputPort(name) for name in
                                ("position_reference", "velocity_reference", "hold"))

    def Step(time, q, v):
        context.SetTime(time)
        stall.GetInputPort("position_command").FixValue(context, q)
        stall.GetInputPort("velocity_command").FixValue(context, v)
        context.SetDiscreteState(stall.EvalUniquePeriodicDiscreteUpdate(context))

    # Before the stall: the commands pass; the last one before it is latched.
    Step(0.095, [1.0, 2.0], [0.1, 0.2])
    np.testing.assert_array_equal(position.Eval(context), [1.0, 2.0])
    np.testing.assert_array_equal(velocity.Eval(context), [0.1, 0.2])
    assert hold.Eval(context)[0] == 0.0
    # During it: held there at rest, whatever the commands; hold is set.
    Step(0.3, [5.0, 6.0], [0.5, 0.6])
    np.testing.assert_array_equal(position.Eval(context), [1.0, 2.0])
    np.testing.assert_array_equal(velocity.Eval(context), [0.0, 0.0])
    assert hold.Eval(context)[0] == 1.0
    # After it (at start + duration): the commands pass again.
    context.SetTime(0.6)
    np.testing.assert_array_equal(position.Eval(context), [5.0, 6.0])
    assert hold.Eval(context)[0] == 0.0


def test_disturbance_config_is_checked():
    with pytest.raises(ScenarioError, match="disturbances.measurement_noise_position"):
        LoadScenario(data="disturbances: {measurement_noise_position: -0.001}")
    with pytest.raises(ScenarioError, match="disturbances.stall_duration"):
        LoadScenario(data="disturbances: {stall_at: 1.0, stall_duration: 0.0}")
    with pytest.raises(ScenarioError, match="only injected into a !SimEgmStation"):
        LoadScenario(data="station: !EgmStation {}\ndisturbances: {stall_at: 1.0}")
    with pytest.raises(ScenarioError, match="disturbances.stal"):
        LoadScenario(data="disturbances: {stal_at: 1.0}")
