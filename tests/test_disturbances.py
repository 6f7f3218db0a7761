"""The injected disturbances: PoseNoise's statistics and reproducibility, ArmStall's hold,
and the scenario checks that keep them off the real cell."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from drake_pathfollow.scenario import LoadScenario, ScenarioError
from drake_pathfollow.systems.disturbances import ArmStall, PoseNoise

PERIOD = 0.004


def test_pose_noise_statistics_and_reproducibility():
    noise = PoseNoise(position_std=1e-4, rotation_std=1e-3, period=PERIOD, seed=7)
    X = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.4, 0.0, 0.2])
    count = 4000
    dp = np.empty((count, 3))
    dtheta = np.empty((count, 3))
    for k in range(count):
        X_noisy = noise.Noisy(X, (k + 0.25) * PERIOD)
        dp[k] = X_noisy.translation() - X.translation()
        dR = X_noisy.rotation().multiply(X.rotation().inverse()).ToAngleAxis()
        dtheta[k] = dR.angle() * dR.axis()
    # Sample mean within 4 standard errors σ/√N, sample std within 4 of its own
    # standard error σ/√(2N) (a false failure has probability ~1e-4 per component).
    for samples, sigma in ((dp, 1e-4), (dtheta, 1e-3)):
        np.testing.assert_array_less(np.abs(samples.mean(axis=0)), 4 * sigma / np.sqrt(count))
        np.testing.assert_array_less(np.abs(samples.std(axis=0) - sigma),
                                     4 * sigma / np.sqrt(2 * count))
    # One draw per tick; the same seed gives the same run, another seed another.
    a = noise.Noisy(X, 10.25 * PERIOD).translation()
    np.testing.assert_array_equal(noise.Noisy(X, 10.75 * PERIOD).translation(), a)
    same = PoseNoise(position_std=1e-4, rotation_std=1e-3, period=PERIOD, seed=7)
    np.testing.assert_array_equal(same.Noisy(X, 10.5 * PERIOD).translation(), a)
    other = PoseNoise(position_std=1e-4, rotation_std=1e-3, period=PERIOD, seed=8)
    assert not np.array_equal(other.Noisy(X, 10.5 * PERIOD).translation(), a)


def test_pose_noise_is_sampled_and_held():
    noise = PoseNoise(position_std=1e-4, rotation_std=0.0, period=PERIOD, seed=1,
                      offset=0.25 * PERIOD)
    simulator = Simulator(noise)
    context = simulator.get_mutable_context()
    X = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.4, 0.0, 0.2])
    noise.get_X_WE_input_port().FixValue(context, X)
    noise.SetInitialPose(context, X)
    output = noise.get_X_WE_noisy_output_port()
    # Before the first sample: the initial pose.
    simulator.AdvanceTo(0.1 * PERIOD)
    assert output.Eval(context).IsExactlyEqualTo(X)
    # Between samples at 3.25 T and 4.25 T the output holds the 3.25 T draw.
    for time in (3.3 * PERIOD, 4.2 * PERIOD):
        simulator.AdvanceTo(time)
        np.testing.assert_array_equal(output.Eval(context).translation(),
                                      noise.Noisy(X, 3.25 * PERIOD).translation())


def test_pose_noise_zero_is_the_identity_and_bad_values_are_refused():
    noise = PoseNoise(position_std=0.0, rotation_std=0.0, period=PERIOD)
    X = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.4, 0.0, 0.2])
    assert noise.Noisy(X, 0.01).IsExactlyEqualTo(X)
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


# A 30 mm pass at 10 mm/s (as tests/test_push_disturbance.py's): its run is allowed
# a few seconds plus time_margin.
_PASS = ("workpiece: none, X_WP: {translation: [0.35, -0.06, 0.12]}, "
         "path: {source: raster, generator_args: {passes: 1, pass_length: 0.03}, "
         "speed: 0.01}")


@pytest.mark.parametrize("text, message", [
    # A typo: the run's time limit grew by it, and the run went on for days.
    ("disturbances: {stall_at: 1.0, stall_duration: 1.0e6}",
     r"disturbances.stall_duration is in seconds, and 1e\+06 s is more than the 10 s"),
    # Meant as 500 ms: the arm held for 8 minutes without a word.
    ("disturbances: {stall_at: 1.0, stall_duration: 500}",
     r"disturbances.stall_duration .* is it in ms\? \(500 ms is 0.5 s\)"),
    ("time_margin: 1.0e6", r"time_margin must be in \(0, 600\] s, got 1000000.0"),
])
def test_time_like_disturbances_are_bounded_naming_key_and_file(tmp_path, text, message):
    scenario = tmp_path / "long.yaml"
    scenario.write_text(text + "\n")
    with pytest.raises(ScenarioError, match=f"^{scenario}: {message}"):
        LoadScenario(filename=scenario)


def test_the_longest_stall_and_margin_load():
    LoadScenario(data="{disturbances: {stall_at: 1.0, stall_duration: 10.0}, "
                      "time_margin: 600}")


def test_a_stall_after_the_run_is_refused_naming_it():
    from drake_pathfollow.diagram import BuildPathFollowingDiagram

    # It would start long after the run is called off: it never happened, unsaid.
    scenario = LoadScenario(data="{%s, disturbances: {stall_at: 1.0e6}}" % _PASS)
    with pytest.raises(ScenarioError, match=r"^<scenario text>: disturbances.stall_at \+ "
                                            r"stall_duration \(1e\+06 s\) must be within "
                                            r"the run"):
        BuildPathFollowingDiagram(scenario, check_reachable=False)
