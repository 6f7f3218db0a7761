"""The speed plan's drops and the stop at the path end, taken where the tool will be when
the command executes (ConvergingPathController.CalcCommand, PathController.InFlightDistance).

The measured foot point is the station's latency old. Looked up there, the plan's drops
and the stop act a latency late: with 60 ms of station delay a 3 mm raster at 100 mm/s
entered its U-turns at 98 mm/s where the plan says 62, and a 20 mm circle at 50 mm/s
stopped 2.6 mm past its end point before the return brought it back. By hand on a
straight line (the in-flight distance), then in closed loop (DESIGN.md §4's "a stop
exactly at the path end", §6's contract)."""

import math
import warnings

import numpy as np
import pytest

from drake_pathfollow.control.speed_profile import SpeedProfile
from drake_pathfollow.controllers import ConvergingPathController
from drake_pathfollow.controllers.path_controller import END_POSITION_TOLERANCE
from drake_pathfollow.egm.egm_lag import EgmLagModel
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.runs.simulate import SimulateScenario
from drake_pathfollow.scenario import LoadScenario

from test_finish_lag_and_noise import FixMeasuredTool

PERIOD = 0.004


def _Tick(controller, context, path, p_WE):
    """Fixes the measured tool at p_WE on the path, returns the commanded speed and
    advances one tick."""
    FixMeasuredTool(controller, context, path, p_WE)
    speed = controller.get_speed_command_output_port().Eval(context)[0]
    context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
    return speed


def test_the_stop_on_a_pure_delay_ends_at_the_end_point():
    # A line at 10 mm/s, the arm a pure delay of 15 ticks (latency 15 T, the lead
    # 14.5 T) behind the commands, each held over its tick. The controller measures the
    # tool, commands, and the commanded speed moves the arm 15 ticks later. Braking on
    # the measured foot point, the tool stops latency·v·(something under 1) past the
    # end point; with what the commands in flight will still travel subtracted it stops
    # at the end: the prediction is then exact but for the half tick the lead leaves
    # (the command sent this tick is not yet in flight): v·T/2 at most, and less as the
    # speed comes to zero.
    speed, delay_ticks = 0.01, 15
    points = np.column_stack([np.linspace(0.0, 0.02, 5), np.zeros(5), np.zeros(5)])
    path = DesiredPath.from_points(points, speed)
    controller = ConvergingPathController(
        beta_s=-2.0, k1=4.0, k2=4.0, k_roll=5.0, speed=speed, max_acceleration=0.05,
        max_jerk=1.0, max_angular_speed=10.0, latency=delay_ticks * PERIOD,
        period=PERIOD, travel=None)
    context = controller.CreateDefaultContext()
    controller.SetStartTime(context, 0.0)
    x, sent = 0.0, [0.0] * delay_ticks
    farthest = 0.0
    for _ in range(int(6.0 / PERIOD)):
        v = _Tick(controller, context, path, [x, 0.0, 0.0])
        sent.append(v)
        x += sent.pop(0) * PERIOD
        farthest = max(farthest, x)
    end = 0.02
    assert farthest - end <= 0.5 * speed * PERIOD
    assert controller.latency_lead == pytest.approx((delay_ticks - 0.5) * PERIOD)
    # Without the prediction: the profile at the measured distance left.
    profile = SpeedProfile(speed, 0.05, 1.0)
    x, sent, farthest_old = 0.0, [0.0] * delay_ticks, 0.0
    for k in range(int(6.0 / PERIOD)):
        sent.append(profile(k * PERIOD, max(end - x, 0.0)))
        x += sent.pop(0) * PERIOD
        farthest_old = max(farthest_old, x)
    assert farthest_old - end > 10 * (farthest - end) + 0.1e-3


def _StopOnTheStationLag(delay, tau, lag_time_constant, speed=0.05):
    """A 20 mm line at ``speed`` run by the controller (tool_axis, measured on the path)
    against the simulated station's own lag (EgmLagModel: the references delayed by
    ``delay`` and lagged by ``tau``, the sample a cycle later), its latency the plan's,
    delay + tau + T. Returns how far past the end point the arm went, m."""
    end = 0.02
    points = np.column_stack([np.linspace(0.0, end, 5), np.zeros(5), np.zeros(5)])
    path = DesiredPath.from_points(points, speed)
    controller = ConvergingPathController(
        beta_s=-2.0, k1=4.0, k2=4.0, k_roll=5.0, speed=speed, max_acceleration=1.0,
        max_jerk=20.0, max_angular_speed=10.0, latency=delay + tau + PERIOD,
        period=PERIOD, travel=None, lag_time_constant=lag_time_constant)
    context = controller.CreateDefaultContext()
    controller.SetStartTime(context, 0.0)
    arm = EgmLagModel(1, PERIOD, delay, tau)
    arm.reset([0.0])
    x, reference = 0.0, 0.0
    farthest = 0.0
    for _ in range(int(2.0 / PERIOD)):
        v = _Tick(controller, context, path, [x, 0.0, 0.0])
        reference += v * PERIOD
        x = float(arm.step([reference], [v])[0][0])
        farthest = max(farthest, x)
    return farthest - end


@pytest.mark.parametrize("delay, tau", [(0.004, 0.1), (0.148, 0.052), (0.06, 0.006)])
def test_the_stop_counts_the_station_time_constant_as_a_lag(delay, tau):
    # The station's first-order lag trails a ramp by τ, as a delay would, but while
    # braking at a it holds a·τ²/2 more of the older, faster commands than a delay of τ
    # (∫ (v + a u) exp(−u/τ) du against ∫_0^τ (v + a u) du; 3 mm at the stop's peak
    # deceleration of 0.61 m/s² with τ = 100 ms, less as the stop ends): counted as a
    # delay, the stop at 50 mm/s went 0.95 mm past the end point. Counted as the lag it
    # is, the stop ends where the prediction puts it, within this harness's timing:
    # it samples the arm half a tick before the loop the plan's latency describes (no
    # diff IK half tick), v·T/2 (to a µm of the lag model's own round-off).
    speed = 0.05
    past = _StopOnTheStationLag(delay, tau, lag_time_constant=tau, speed=speed)
    assert abs(past) <= 0.5 * speed * PERIOD + 1e-6
    if tau >= 0.1:
        assert _StopOnTheStationLag(delay, tau, lag_time_constant=0.0, speed=speed) > 0.5e-3


def test_in_flight_distance_is_the_lead_times_the_speed_in_steady_state():
    # 14 ms of latency (the default station), 4 ms ticks: a lead of 12 ms, three whole
    # ticks. 26 ms: a lead of 24 ms, six ticks. 15 ms: 13 ms, three ticks and a quarter.
    speed = 0.02
    points = np.column_stack([np.linspace(0.0, 0.2, 5), np.zeros(5), np.zeros(5)])
    path = DesiredPath.from_points(points, speed)
    for latency in (0.014, 0.026, 0.015, 0.0):
        controller = ConvergingPathController(
            beta_s=-2.0, k1=4.0, k2=4.0, k_roll=5.0, speed=speed, max_acceleration=0.05,
            max_jerk=1.0, max_angular_speed=10.0, latency=latency, period=PERIOD,
            travel=None)
        context = controller.CreateDefaultContext()
        controller.SetStartTime(context, -100.0)
        for _ in range(20):
            _Tick(controller, context, path, [0.05, 0.0, 0.0])
        lead = max(latency - 0.5 * PERIOD, 0.0)
        assert controller.InFlightDistance(context) == pytest.approx(lead * speed,
                                                                    abs=1e-15)


# The fast settings of the travel QA (QA5): the plan's drops are then short and steep.
RUN = """
robot: irb120
workpiece: none
X_WP: {translation: [0.35, -0.06, 0.12]}
path:
  source: PATH
  generator_args: ARGS
  use_normals: false
  speed: SPEED
controller: {travel: tool_plane, heading: hold, beta_s: -5.0, max_acceleration: 1.0,
             max_jerk: 20.0, max_angular_speed: 7.0, command_angular_acceleration: 30.0}
station: !SimEgmStation {delay: DELAY, time_constant: TAU}
"""


def _Run(path, args, speed, delay, tau):
    # CheckScenario warns of the lag: it is what is tested.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scenario = LoadScenario(data=RUN.replace("PATH", path).replace(
            "ARGS", args).replace("SPEED", str(speed)).replace("DELAY", str(delay)).replace(
            "TAU", str(tau)))
    return SimulateScenario(scenario, save_figures=False)


def test_a_raster_with_a_long_station_lag_keeps_the_planned_drop_in_its_u_turns():
    # A 3 mm raster at 100 mm/s: the plan drops to about 62 mm/s in each U-turn. With
    # 60 ms of station delay the tool entered them at up to 98 mm/s (the drop taken at
    # the measured foot point, 6 mm behind), 0.8 mm off the path. Now the tool's speed
    # at each point is the plan's there, but for where the prediction puts the tool:
    # within half a tick (the lead's), i.e. a·T/2 of speed along a limit that changes
    # at the plan's max_acceleration a (1 m/s²): 2 mm/s, 3.2 % of 62 mm/s (the
    # first-order lag's a·τ²/2 along s adds (a/v)·a·τ²/2, 0.5 %, while braking only).
    result = _Run("raster", "{passes: 2, pass_spacing: 0.003, pass_length: 0.04}", 0.1,
                  0.06, 0.006)
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    log, plan = result.log, result.built.plan
    speed = np.linalg.norm(np.diff(log.p_WE, axis=0), axis=1) / np.diff(log.t)
    sbar = 0.5 * (log.sbar_c[1:] + log.sbar_c[:-1])
    limit = np.array([plan.speed_limit(s) for s in sbar])
    # Within the U-turn (the plan below 90 % of v), the tool moving (not the ramps).
    drop = limit < 0.9 * 0.1
    assert drop.any()
    assert limit[drop].min() == pytest.approx(0.062, abs=0.005)
    assert np.max(speed[drop] / limit[drop]) <= 1.0 + 1.0 * PERIOD / (2 * limit[drop].min())


def test_the_stop_with_a_long_station_lag_arrives_at_the_end_point():
    # A 20 mm arc (0.9 of a circle) at 50 mm/s, 60 ms of station delay and a 6 ms time
    # constant: the tool went 2.6 mm past the end point and came back, finishing 0.46 s
    # after its foot point reached the end. The stop now starts from where the tool
    # will be: what is left is the first-order lag taken as a delay, short by a·τ²/2
    # while braking at a (the stop's peak deceleration 1.5 v / T_ramp), and the held
    # tick's a·T²/2: (0.61 m/s²)·(36 + 16 µs²)/2 = 16 µm past the end point at most.
    speed, delay, tau = 0.05, 0.06, 0.006
    result = _Run("helix", "{radius: 0.02, pitch: 0.0001, turns: 0.9}", speed, delay, tau)
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    log, path = result.log, result.built.plan.path
    end = path.position(path.duration)
    tangent = path.velocity(path.duration) / np.linalg.norm(path.velocity(path.duration))
    profile = result.built.controller.speed_profile
    a_peak = 1.5 * speed / profile.ramp_time
    T = PERIOD
    # From the foot point's arrival within 0.5 mm of the end.
    at_end = np.flatnonzero((path.duration - log.sbar_c) * path.speed <= 0.5e-3)[0]
    past = float(np.max((log.p_WE[at_end:] - end) @ tangent))
    assert past <= a_peak * (tau ** 2 + T ** 2) / 2
    assert m["final_position_error_m"] <= END_POSITION_TOLERANCE
    # Finished within: the stop's last 0.5 mm (the quartic of SpeedProfile at
    # r = 0.5 mm), the latency to see it, and the finish's ticks at the end point.
    finished = np.flatnonzero(log.finished > 0.5)[0]
    rho = 0.5e-3 / (speed * profile.ramp_time)
    x = next(x for x in np.linspace(0.0, 1.0, 100001) if x ** 3 - 0.5 * x ** 4 >= rho)
    latency = delay + tau + T
    allowed = x * profile.ramp_time + latency + (1 + math.ceil(latency / T)) * T
    assert log.t[finished] - log.t[at_end] <= allowed
    # Nothing oscillates: once within the tolerance after the end, it stays there.
    distance = np.linalg.norm(log.p_WE[at_end:] - end, axis=1)
    inside = np.flatnonzero(distance <= END_POSITION_TOLERANCE)[0]
    assert np.all(distance[inside:] <= END_POSITION_TOLERANCE)


def test_the_stop_keeps_the_acceleration_and_jerk_limits_with_the_default_lag():
    # The default station (14 ms): braking on the measured foot point, the stop came a
    # latency late and caught up: 1.5 m/s² commanded on this 20 mm arc at 50 mm/s
    # (252 m/s³ on the full circle) against max_acceleration 1 and max_jerk 20 (the
    # blade at 8 mm/s: 0.092 against 0.05 and 23 against 1), and 0.21 mm past the end
    # point. Taken where the tool will be, the command is the profile's own
    # (SpeedProfile: 1.5 v/T_ramp and 6 v/T_ramp², within both limits), and so are its
    # differences over a tick (a mean of the derivative over the tick).
    result = _Run("helix", "{radius: 0.02, pitch: 0.0001, turns: 0.9}", 0.05, 0.004, 0.006)
    assert result.metrics["path_completed"], result.metrics["reasons"]
    command = result.log.speed_command
    acceleration = np.diff(command) / PERIOD
    jerk = np.diff(acceleration) / PERIOD
    assert np.max(np.abs(acceleration)) <= 1.0
    assert np.max(np.abs(jerk)) <= 20.0
