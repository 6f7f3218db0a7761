"""The end of a run (PathController, "The finish"): a finish judged on a measurement
the station's latency old, and on noisy measurements.

With a long station lag the tool measured at the end point is still moving on the
commands in flight, and a single noisy sample within the finish tolerance says nothing
of where the tool is. By hand on a straight line, then in closed loop on a 20 mm circle
at 50 mm/s (the contract: completed within 0.5 mm of the end point, DESIGN.md §6)."""

import math
import warnings

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from drake_pathfollow.analysis.metrics import DEFAULT_END_POSITION_TOLERANCE
from drake_pathfollow.controllers import ConvergingPathController
from drake_pathfollow.controllers.path_controller import END_POSITION_TOLERANCE
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.runs.simulate import SimulateScenario
from drake_pathfollow.scenario import LoadScenario

SCENARIOS = ModelsDirectory() / "scenarios"
SPEED = 0.01
BETA_S = -2.0
PERIOD = 0.004
# Travel axis +Y_E along +X_W, approach axis +Z_E along −Z_W.
R_WE_ALONG_X = RotationMatrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))


@pytest.fixture(scope="module")
def line_path():
    # 0.1 m along +X_W at 10 mm/s.
    points = np.column_stack([np.linspace(0.0, 0.1, 11), np.zeros(11), np.zeros(11)])
    return DesiredPath.from_points(points, SPEED)


def _Controller(latency=0.0):
    return ConvergingPathController(
        beta_s=BETA_S, k1=4.0, k2=4.0, k_roll=5.0, speed=SPEED, max_acceleration=0.05,
        max_jerk=1.0, max_angular_speed=10.0, latency=latency, period=PERIOD)


def FixMeasuredTool(controller, context, path, p_WE) -> None:
    """Fixes the controller's inputs for a tool measured at p_WE (travel axis along
    +X_W), the foot point its projection onto ``path``."""
    p_WE = np.asarray(p_WE, dtype=float)
    sbar_c = path.project(p_WE).sbar
    controller.get_desired_path_input_port().FixValue(context, path)
    controller.get_X_WE_measured_input_port().FixValue(context,
                                                       RigidTransform(R_WE_ALONG_X, p_WE))
    controller.get_sbar_c_input_port().FixValue(context, [sbar_c])
    controller.get_p_DC_W_input_port().FixValue(context, p_WE - path.position(sbar_c))


def _Tick(controller, context, path, p_WE):
    """Fixes the measured tool at p_WE (its foot point clamped at the end), returns
    (finished flag, commanded translation) and advances one tick."""
    FixMeasuredTool(controller, context, path, p_WE)
    flag = controller.get_finished_output_port().Eval(context)[0]
    v = controller.get_V_WE_desired_output_port().Eval(context)[3:].copy()
    context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
    return flag, v


def test_the_finish_waits_out_the_latency_with_the_tool_at_the_end_point(line_path):
    # 20 ms of latency, 4 ms ticks: the commands of the last 5 ticks are still in flight
    # when a tool is measured at the end point. It finishes on the 1 + 5th consecutive
    # tick there, correcting towards the end point until then (β_s · offset).
    controller = _Controller(latency=0.020)
    ticks = 1 + math.ceil(0.020 / PERIOD)
    context = controller.CreateDefaultContext()
    controller.SetStartTime(context, -100.0)
    end = line_path.position(line_path.duration)
    p_WE = end + [0.1e-3, 0.0, 0.0]
    flags = []
    for _ in range(10):
        flag, v = _Tick(controller, context, line_path, p_WE)
        if flag == 0.0:
            np.testing.assert_allclose(v, BETA_S * (p_WE - end), atol=1e-15)
        flags.append(flag)
    assert flags == [0.0] * 5 + [1.0] * 5
    # A tool that leaves the tolerance (the lag carries it on at 7.5 mm/s, 0.03 mm a
    # tick, out to 0.41 mm) starts the count again: it finishes on the 6th tick after
    # the last one outside. (The kink at the start, a second difference of 0.03 mm, is
    # read as noise of a few µm: the count's reach is then 0.27 mm, and 0.26 mm counts.)
    controller.SetStartTime(context, -100.0)
    sequence = [end + [x, 0.0, 0.0] for x in np.arange(0.20e-3, 0.42e-3, 0.03e-3)]
    assert len(sequence) == 8
    sequence += [p_WE] * 10
    flags = [_Tick(controller, context, line_path, p)[0] for p in sequence]
    assert flags.index(1.0) == 7 + ticks
    assert controller.finish_ticks == ticks


def test_one_noisy_sample_within_the_tolerance_does_not_finish(line_path):
    # The true tool 1 mm past the end point, measured with 2.5 mm of noise per axis:
    # now and then a sample falls within the 0.25 mm finish tolerance. That one sample
    # latched the finish with the tool 1 mm off (the contract's completed is 0.5 mm).
    # With the noise estimated from the measurements, it needs the mean of
    # 12 σ² / tolerance² = 1200 ticks within the tolerance.
    controller = _Controller()
    context = controller.CreateDefaultContext()
    controller.SetStartTime(context, -100.0)
    end = line_path.position(line_path.duration)
    true = end + [1e-3, 0.0, 0.0]
    noise = np.random.default_rng(0).normal(0.0, 2.5e-3, size=(400, 3))
    # Tick 300: the lucky sample at the end point.
    noise[300] = end + [0.1e-3, 0.0, 0.0] - true
    flags = []
    for n in noise:
        flag, _ = _Tick(controller, context, line_path, true + n)
        flags.append(flag)
    assert max(flags) == 0.0
    assert controller.MeasurementNoise(context) == pytest.approx(2.5e-3, rel=0.15)


def test_a_noisy_tool_at_rest_at_the_end_point_finishes_on_its_mean(line_path):
    # The same noise, the true tool at the end point, at rest (the controller's
    # correction is not executed here): it finishes once enough ticks average within the
    # tolerance, 12 σ²/tolerance² = 1200 ticks with the true σ, and not much before: σ is
    # estimated over NOISE_AVERAGING_TIME (62 ticks, its square within about a third at
    # three standard deviations); a count whose mean is off starts again, at most twice.
    controller = _Controller()
    context = controller.CreateDefaultContext()
    controller.SetStartTime(context, -100.0)
    end = line_path.position(line_path.duration)
    sigma = 2.5e-3
    noise = np.random.default_rng(1).normal(0.0, sigma, size=(3000, 3))
    flags = np.array([_Tick(controller, context, line_path, end + n)[0] for n in noise])
    first = int(np.argmax(flags > 0.5))
    assert flags[first] == 1.0
    needed = 12.0 * sigma ** 2 / END_POSITION_TOLERANCE ** 2
    assert 0.6 * needed <= first <= 2.5 * needed


CIRCLE = """
robot: irb120
workpiece: none
X_WP: {translation: [0.35, -0.06, 0.12]}
path:
  source: helix
  generator_args: {radius: 0.02, pitch: 0.0001, turns: 0.9}
  use_normals: false
  speed: 0.05
controller: {beta_s: -2.0, k1: 4.0, k2: 4.0, k_roll: 4.0, max_acceleration: 1.0,
             max_jerk: 20.0, travel: TRAVEL}
station: !SimEgmStation {delay: DELAY, time_constant: TAU}
disturbances: {measurement_noise_position: NOISE, noise_seed: 0}
"""


def _Circle(travel="tool_plane", delay=0.008, tau=0.006, noise=0.0):
    # CheckScenario warns of the lag and of the noise: both are what is tested.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return LoadScenario(data=CIRCLE.replace("TRAVEL", travel).replace(
            "DELAY", str(delay)).replace("TAU", str(tau)).replace("NOISE", str(noise)))


@pytest.mark.parametrize("travel", ["tool_plane", "tool_axis"])
@pytest.mark.parametrize("delay, tau", [(0.04, 0.02), (0.12, 0.06), (0.16, 0.04)],
                         ids=["60ms", "180ms", "200ms"])
def test_a_long_station_lag_completes_at_the_end_point(travel, delay, tau):
    # 60 ms to the 0.2 s CheckScenario accepts (delay + time_constant). The controller
    # finished on the first measurement within the tolerance and the arm went on by the
    # commands in flight: 2.3 mm past the end at 60 ms, 8.3 mm at 180 ms (tool_plane).
    m = SimulateScenario(_Circle(travel, delay, tau), save_figures=False).metrics
    assert m["path_completed"], m["reasons"]
    assert m["final_position_error_m"] <= DEFAULT_END_POSITION_TOLERANCE


def test_measurement_noise_completes_at_the_true_end_point():
    # 1 mm of noise per axis: one sample within the tolerance finished the run with the
    # true tool 1.04 mm off the end point. The metrics' final error is the true tool's.
    m = SimulateScenario(_Circle(noise=0.001), save_figures=False).metrics
    assert m["path_completed"], m["reasons"]
    assert m["final_position_error_m"] <= DEFAULT_END_POSITION_TOLERANCE


def test_the_return_to_the_end_point_ramps_from_rest(line_path):
    # The reference long stopped at the end and the tool at rest 5 mm beside the end
    # point: the return's law asks |β_s| · 5 mm = 10 mm/s towards it. From rest, the
    # command's translation grows by max_acceleration · T = 0.2 mm/s a tick along the
    # line to the end point (50 ticks to the law's 10 mm/s), never in one step.
    controller = _Controller()
    context = controller.CreateDefaultContext()
    controller.SetStartTime(context, -100.0)
    end = line_path.position(line_path.duration)
    p_WE = end + [0.0, 5e-3, 0.0]
    towards = np.array([0.0, -1.0, 0.0])
    for k in range(1, 61):
        flag, v = _Tick(controller, context, line_path, p_WE)
        assert flag == 0.0
        np.testing.assert_allclose(v, min(k * 0.05 * PERIOD, 10e-3) * towards, atol=1e-15)


def test_a_path_that_ends_before_the_tool_is_on_it_returns_without_a_jolt():
    # A 7 mm gear flank asked at 100 mm/s from 10 mm beside it: the speed profile stops
    # the reference at the end (at most 18 mm/s on 7 mm) with the tool still 5 mm off,
    # at rest. Its return used to start at 30 mm/s in one tick (7.4 m/s² asked of the
    # tool) and the diff IK scaled that tick to α 0.61. It now ramps at the controller's
    # max_acceleration, no tick is scaled, and the run completes within the contract's
    # 0.5 mm of the end point.
    scenario = LoadScenario(filename=SCENARIOS / "gear_flank.yaml")
    scenario.path.speed = 0.1
    result = SimulateScenario(scenario)
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["final_position_error_m"] <= DEFAULT_END_POSITION_TOLERANCE
    assert m["ik_alpha_min"] == 1.0
    # The return: from the reference's stop (the last tick with a speed) to the finish
    # (whose twist stops the translation at once, the tool within the tolerance).
    v = np.asarray(result.log.V_WE_desired)[:, 3:]
    stop = np.flatnonzero(np.asarray(result.log.speed_command).ravel() > 0)[-1]
    finish = np.flatnonzero(np.asarray(result.log.finished).ravel() > 0.5)[0]
    assert finish - stop > 50  # the return is under way from rest for a while
    step = np.linalg.norm(np.diff(v[stop:finish], axis=0), axis=1)
    assert step.max() <= scenario.controller.max_acceleration * PERIOD * (1 + 1e-9)
