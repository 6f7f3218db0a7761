"""Metrics of synthetic runs whose answers are known by hand (DESIGN.md §6).

Every log here travels a straight path along +X_W, so the exact foot point of a tool at
P̄(s̄) + d·n (n ⟂ path) is P̄(s̄) itself and the cross-track error is |d|.
"""

import csv
import json
import math

import numpy as np
import pytest

from drake_pathfollow.analysis.metrics import (
    DEFAULT_STOPPED_SPEED, DIRECTION_ERROR_COLUMN, ROLL_ERROR_COLUMN, ComputeMetrics, LogColumns, TrackingSignals,
    ValidateLog, WriteLogCsv, WriteMetrics)
from drake_pathfollow.control.speed_profile import SpeedProfile
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.analysis.run_log import RunLog

SPEED = 0.05  # m/s
LENGTH = 0.3  # m, so the path lasts 6 s.
START = np.array([0.4, -0.15, 0.3])
AXIS = np.array([1.0, 0.0, 0.0])
NORMAL = np.array([0.0, 0.0, 1.0])
TICK = 0.004  # s


@pytest.fixture(scope="module")
def line():
    points = START + np.linspace(0.0, LENGTH, 7)[:, None] * AXIS
    return DesiredPath.from_points(points, SPEED)


def MakeLog(t, sbar, offset, **fields):
    """A log whose tool is at P̄(sbar) + offset·NORMAL at each t (offset scalar per sample)."""
    t = np.asarray(t, dtype=float)
    count = len(t)
    sbar = np.asarray(sbar, dtype=float)
    offset = np.broadcast_to(np.asarray(offset, dtype=float), (count,))
    p_WE = START + (SPEED * sbar)[:, None] * AXIS + offset[:, None] * NORMAL
    values = dict(
        t=t, q=np.zeros((count, 6)), v=np.zeros((count, 6)), p_WE=p_WE,
        R_WE=np.tile(np.eye(3), (count, 1, 1)), sbar_c=sbar.copy(),
        p_DC_W=offset[:, None] * NORMAL, errors=np.zeros((count, 5)),
        speed_command=np.full(count, SPEED), V_WE_desired=np.zeros((count, 6)),
        alpha=np.ones(count), ik_status=np.zeros(count), q_command=np.zeros((count, 6)),
        v_command=np.zeros((count, 6)), limit_status=np.zeros((count, 6)),
        finished=np.zeros(count), tick_compute_s=np.full(10, 1e-3), simulated_s=float(t[-1]),
        wall_s=float(t[-1]))
    values.update(fields)
    return RunLog(**values)


def test_sinusoidal_cross_track_and_windows(line):
    # d(t) = A sin(ωt), 2 Hz, sampled at 5 ms: 100 samples a period, the peaks on samples.
    amplitude, frequency, tick = 0.3e-3, 2.0, 0.005
    t = np.arange(0, 1201) * tick  # to s̄ = 6 s, the path end
    offset = amplitude * np.sin(2 * np.pi * frequency * t)
    errors = np.zeros((len(t), 5))
    errors[:, DIRECTION_ERROR_COLUMN] = 0.01
    errors[:, ROLL_ERROR_COLUMN] = -0.02
    errors[t >= 5.0, DIRECTION_ERROR_COLUMN] = 0.5  # in the ramp-out: excluded
    log = MakeLog(t, t, offset, errors=errors)
    # The ramp-out starts where (6 − s̄)·v ≤ 0.05 m, at s̄ = 5 s, and the ramp from
    # rest ends where s̄·v ≥ 0.05 m, at s̄ = 1 s: the steady window is [1, 5) s, exactly
    # 8 periods, so the sampled mean of sin² is exactly 1/2.
    metrics = ComputeMetrics(log, line, stopping_distance=0.05)
    assert metrics["converged_at_s"] == 0.0
    assert metrics["steady_window_s"] == pytest.approx([1.0, 5.0], abs=1e-12)
    assert metrics["ramp_out_start_s"] == pytest.approx(5.0, abs=1e-12)
    # The projection is exact to ~1e-9 m (DESIGN.md §3).
    assert metrics["cross_track_rms_m"] == pytest.approx(amplitude / math.sqrt(2), abs=1e-9)
    assert metrics["cross_track_max_m"] == pytest.approx(amplitude, abs=1e-9)
    assert metrics["orientation_error_max_rad"] == pytest.approx(0.01)
    assert metrics["roll_error_max_rad"] == pytest.approx(0.02)
    assert metrics["overshoot_m"] == 0.0  # started on the path
    assert metrics["arrival_normal_speed_mps"] is None
    assert "started on the path" in metrics["reasons"]["arrival_normal_speed_mps"]
    assert metrics["speed_target_mps"] == SPEED
    assert metrics["duration_s"] == pytest.approx(LENGTH / SPEED, rel=1e-9)
    assert metrics["path_length_m"] == pytest.approx(LENGTH, rel=1e-9)
    assert metrics["projection_mismatch_max_m"] < 1e-9
    json.dumps(metrics, allow_nan=False)


def test_speed_from_central_differences(line):
    # s(t) = v t + B sin(ωt): speed v + Bω cos(ωt), mean v, std Bω/√2, max v + Bω.
    # A central difference of sin(ωt) returns sinc(ωh)·ω cos(ωt): amplitude error
    # Bω (ωh)²/6 ≈ 1.3e-7 m/s here; the mean over whole periods has none.
    amplitude, omega, tick = 2e-3, 2 * np.pi * 1.0, 0.005
    t = np.arange(0, 1101) * tick
    sbar = t + amplitude / SPEED * np.sin(omega * t)
    log = MakeLog(t, sbar, 0.0)
    metrics = ComputeMetrics(log, line, stopping_distance=0.0)
    amplitude_rate = amplitude * omega
    sampling = amplitude_rate * (omega * tick) ** 2 / 6
    assert metrics["steady_window_s"] == pytest.approx([0.0, 5.5])
    # One-sided differences at the two ends add an error ~ B ω² h / 2 to two samples.
    end_samples = 2 * amplitude * omega ** 2 * tick / 2 / len(t)
    assert metrics["speed_mean_mps"] == pytest.approx(SPEED, abs=sampling + end_samples)
    assert metrics["speed_std_mps"] == pytest.approx(amplitude_rate / math.sqrt(2),
                                                     abs=2 * sampling + end_samples)
    assert metrics["speed_max_mps"] == pytest.approx(SPEED + amplitude_rate, abs=sampling)
    assert metrics["speed_max_overall_mps"] == pytest.approx(SPEED + amplitude_rate,
                                                             abs=sampling)


def test_exponential_approach_from_10_mm(line):
    # d(t) = d0 e^{−λt}: no overshoot, converged when d = 0.5 mm, t* = ln(d0/thr)/λ.
    d0, rate = 10e-3, 2.0
    t = np.arange(0, 1501) * TICK
    log = MakeLog(t, t, d0 * np.exp(-rate * t))
    metrics = ComputeMetrics(log, line, stopping_distance=0.0)
    crossing = math.log(d0 / 0.5e-3) / rate
    # The first sample at or after the crossing.
    assert crossing <= metrics["converged_at_s"] < crossing + TICK
    assert metrics["convergence_time_s"] == metrics["converged_at_s"]
    assert metrics["overshoot_m"] == 0.0
    assert metrics["initial_offset_m"] == pytest.approx(d0, abs=1e-12)
    # Speed towards the path at that sample is λ d, with d in (thr e^{−λh}, thr]; the
    # central difference multiplies it by sinh(λh)/(λh) ≤ 1 + (λh)²/6·1.01.
    arrival = metrics["arrival_normal_speed_mps"]
    assert rate * 0.5e-3 * math.exp(-rate * TICK) <= arrival
    assert arrival <= rate * 0.5e-3 * (1 + (rate * TICK) ** 2 / 6 * 1.01)
    assert metrics["cross_track_max_m"] <= 0.5e-3
    # The foot point runs at v from s̄ = 0: the stretch followed beside the path is v·t
    # at the first sample within the threshold, one tick past the crossing at most.
    approach = metrics["approach_length_m"]
    assert SPEED * crossing - 1e-9 <= approach < SPEED * (crossing + TICK) + 1e-9


def test_approach_length_of_a_start_on_the_path_and_of_one_never_arriving(line):
    t = np.arange(0, 1001) * TICK
    on = ComputeMetrics(MakeLog(t, t, 0.2e-3), line, stopping_distance=0.0)
    assert on["approach_length_m"] == 0.0
    off = ComputeMetrics(MakeLog(t, t, 1e-3), line, stopping_distance=0.0)
    assert off["approach_length_m"] is None
    assert "never came down to 0.0005 m" in off["reasons"]["approach_length_m"]


def test_tracking_window_starts_after_the_settle_time(line):
    # d(t) = d0 e^{−λt} + C: the steady window starts at the 0.5 mm crossing t* (its max is
    # the threshold); after t* + 3/λ the approach term is below 0.5 mm · e^{−3}, so the
    # tracking max is C + 0.5e-3·e^{−3} at its first sample and the rms lies between C
    # and that.
    d0, rate, floor = 10e-3, 2.0, 0.02e-3
    t = np.arange(0, 1501) * TICK
    log = MakeLog(t, t, d0 * np.exp(-rate * t) + floor)
    metrics = ComputeMetrics(log, line, stopping_distance=0.0, settle_time=3.0 / rate)
    assert metrics["settle_time_s"] == 1.5
    assert metrics["cross_track_max_m"] == pytest.approx(0.5e-3, abs=d0 * rate * TICK)
    start = metrics["converged_at_s"] + 1.5
    first = d0 * np.exp(-rate * t[t >= start][0]) + floor
    assert metrics["tracking_cross_track_max_m"] == pytest.approx(first, rel=1e-9)
    assert first <= floor + 0.5e-3 * math.exp(-3.0)
    assert floor < metrics["tracking_cross_track_rms_m"] < first
    # A settle time longer than the steady window leaves nothing to measure, and says so.
    metrics = ComputeMetrics(log, line, stopping_distance=0.0, settle_time=100.0)
    assert metrics["tracking_cross_track_max_m"] is None
    assert "shorter than the settle time" in metrics["reasons"]["tracking_cross_track_max_m"]


def test_speed_on_command_compares_with_the_command_a_latency_before(line):
    # The tool moves at v; the command is v until 2 s, then 0.9 v. Taken a latency of
    # 0.1 s before, the command says 0.9 v from 2.1 s on, which the tool never does: the
    # share on command is that of the window before it.
    t = np.arange(0, 1201) * TICK
    command = np.where(t < 2.0, SPEED, 0.9 * SPEED)
    log = MakeLog(t, t, 0.0, speed_command=command)
    m = ComputeMetrics(log, line, stopping_distance=0.0, command_latency=0.1)
    start, end = m["steady_window_s"]
    expected = np.mean(t[(t >= start) & (t < end)] < 2.1)
    assert m["speed_on_command_fraction"] == pytest.approx(expected, abs=2 / len(t))


def test_a_run_that_never_left_the_path_tracks_from_the_start(line):
    # On the path from the first sample (0.2 mm sinusoid, never above 0.5 mm): there is no
    # approach to settle from, so the tracking window is the steady window whatever the
    # settle time.
    t = np.arange(0, 1501) * TICK
    offset = 0.2e-3 * np.sin(2 * np.pi * t)
    metrics = ComputeMetrics(MakeLog(t, t, offset), line, stopping_distance=0.0,
                             settle_time=100.0)
    assert metrics["converged_at_s"] == 0.0
    assert metrics["tracking_cross_track_max_m"] == metrics["cross_track_max_m"]
    assert metrics["tracking_cross_track_rms_m"] == metrics["cross_track_rms_m"]


def test_start_within_the_threshold_has_no_overshoot(line):
    # 0.3 mm above the path, then 0.2 mm below it: tracking noise, not an approach.
    t = np.arange(0, 501) * TICK
    log = MakeLog(t, t, np.where(t < 1.0, 0.3e-3, -0.2e-3))
    metrics = ComputeMetrics(log, line, stopping_distance=0.0)
    assert metrics["overshoot_m"] == 0.0
    assert metrics["converged_at_s"] == 0.0
    # The same offsets from a start 0.6 mm above do count: 0.2 mm past the path.
    log = MakeLog(t, t, np.where(t < 0.1, 0.6e-3, np.where(t < 1.0, 0.3e-3, -0.2e-3)))
    metrics = ComputeMetrics(log, line, stopping_distance=0.0)
    assert metrics["overshoot_m"] == pytest.approx(0.2e-3, abs=1e-12)


def test_damped_approach_overshoot(line):
    # Step response of a second-order system, d(t) = d0 e^{−ζωt}(cos ω_d t +
    # ζω/ω_d sin ω_d t): its first undershoot is d0 exp(−πζ/√(1−ζ²)) at t = π/ω_d.
    d0, zeta, omega = 10e-3, 0.5, 10.0
    omega_d = omega * math.sqrt(1 - zeta ** 2)
    t = np.arange(0, 1501) * TICK
    d = d0 * np.exp(-zeta * omega * t) * (np.cos(omega_d * t)
                                          + zeta * omega / omega_d * np.sin(omega_d * t))
    log = MakeLog(t, t, d)
    metrics = ComputeMetrics(log, line, stopping_distance=0.0)
    overshoot = d0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))
    # Sampling the peak misses by at most |d''| (h/2)² / 2 ≤ d0 ω² h² / 8 = 2e-6 m.
    assert metrics["overshoot_m"] == pytest.approx(overshoot, abs=d0 * omega ** 2 * TICK ** 2 / 8)
    assert metrics["overshoot_m"] <= overshoot + 1e-12
    # Converged: the last time |d| exceeded 0.5 mm, found on a fine grid of the formula.
    fine = np.linspace(0, 6, 600001)
    d_fine = d0 * np.exp(-zeta * omega * fine) * (
        np.cos(omega_d * fine) + zeta * omega / omega_d * np.sin(omega_d * fine))
    last_above = fine[np.flatnonzero(np.abs(d_fine) > 0.5e-3)[-1]]
    assert last_above <= metrics["converged_at_s"] <= last_above + TICK + 1e-5


def test_completed_run_and_run_that_stops_short(line):
    # Travel at v to the end (6 s), then dwell 0.2 s with the finished flag raised.
    t = np.arange(0, 1551) * TICK
    sbar = np.minimum(t, LENGTH / SPEED)
    finished = (t >= 6.1).astype(float)
    done = ComputeMetrics(MakeLog(t, sbar, 0.0, finished=finished), line,
                          stopping_distance=0.02)
    assert done["path_completed"] is True
    assert "path_completed" not in done["reasons"]
    assert done["final_position_error_m"] == pytest.approx(0.0, abs=1e-9)
    assert done["final_speed_mps"] == 0.0

    # Stop 20 mm before the end, flag never raised.
    sbar = np.minimum(t, (LENGTH - 0.02) / SPEED)
    short = ComputeMetrics(MakeLog(t, sbar, 0.0), line, stopping_distance=0.01)
    assert short["path_completed"] is False
    assert "0.02 m before the path end" in short["reasons"]["path_completed"]
    assert "finished flag" in short["reasons"]["path_completed"]
    assert short["final_position_error_m"] == pytest.approx(0.02, abs=1e-9)
    assert short["final_remaining_m"] == pytest.approx(0.02, abs=1e-9)
    # It never entered the ramp-out, so the steady window runs to the last sample; it
    # opens after the ramp from rest, 0.01 m at 0.05 m/s.
    assert short["ramp_out_start_s"] is None
    assert short["steady_window_s"] == pytest.approx([0.2, t[-1]])

    # Reached the end but still moving at the last sample.
    t = np.arange(0, 1501) * TICK
    moving = ComputeMetrics(MakeLog(t, t, 0.0, finished=np.ones(len(t))), line,
                            stopping_distance=0.02)
    assert moving["path_completed"] is False
    assert "still moved at 0.05 m/s" in moving["reasons"]["path_completed"]


def test_a_resting_tool_with_noisy_feedback_has_stopped(line):
    # At the end and at rest, its measured position jittering ±10 µm a coordinate (1e-3
    # deg of a robot's encoder noise at the tool): a one-tick difference reads up to
    # 8.7 mm/s; the slope of the least-squares line through the last 0.1 s of it (26
    # samples), at most 2·√3·10 µm over 0.1 s, 0.35 mm/s, below 1 mm/s.
    t = np.arange(0, 1551) * TICK
    sbar = np.minimum(t, LENGTH / SPEED)
    finished = (t >= 6.1).astype(float)
    log = MakeLog(t, sbar, 0.0, finished=finished)
    rng = np.random.default_rng(7)
    resting = t >= 6.0
    log.p_WE[resting] += rng.uniform(-1e-5, 1e-5, (int(resting.sum()), 3))
    done = ComputeMetrics(log, line, stopping_distance=0.02)
    assert np.linalg.norm(log.p_WE[-1] - log.p_WE[-2]) / TICK > DEFAULT_STOPPED_SPEED
    assert done["final_speed_mps"] <= 2 * np.sqrt(3) * 1e-5 / 0.1
    assert done["path_completed"] is True, done["reasons"]

    def Ending(motion):
        log = MakeLog(t, sbar, 0.0, finished=finished)
        log.p_WE[resting] += motion(t[resting] - 6.0)[:, None] * NORMAL
        return ComputeMetrics(log, line, stopping_distance=0.02)

    # A servo ringing at rest, ±0.09 mm at the tool at 23 Hz (an independent robot
    # side's ±0.005 deg): its farthest excursion over 0.1 s read 1.8 mm/s, "still
    # moving". The least-squares line through 26 samples of sin(ωt + φ) over 2.3
    # periods has a slope of at most ~0.15 mm/s; what it rings about the line is
    # its amplitude.
    ringing = Ending(lambda s: 0.09e-3 * np.sin(2 * np.pi * 23 * s))
    assert ringing["path_completed"] is True, ringing["reasons"]
    assert ringing["final_speed_mps"] < 0.2e-3
    assert ringing["final_vibration_m"] == pytest.approx(0.09e-3, rel=0.1)
    # Ringing beyond the end position tolerance (0.5 mm) is not an arm at its end.
    shaking = Ending(lambda s: 0.6e-3 * np.sin(2 * np.pi * 23 * s))
    assert shaking["path_completed"] is False
    assert "vibrated" in shaking["reasons"]["path_completed"]
    # Creeping at 2 mm/s, within the end tolerance all the while: still moving.
    creeping = Ending(lambda s: np.minimum(2e-3 * s, 0.4e-3))
    assert creeping["path_completed"] is False
    assert creeping["final_speed_mps"] == pytest.approx(2e-3, rel=1e-6)
    assert "still moved" in creeping["reasons"]["path_completed"]


def test_a_foot_point_at_the_end_is_not_enough_when_the_tool_is_beside_it(line):
    # The foot point at the end, stopped, flag raised: completed only if the tool is
    # within end_position_tolerance of the end point, the convergence threshold. 0.4 mm
    # above it passes; 0.6 mm, 1.9 mm (a push just before the end) and 0.12 m (an arm held
    # short of its start pose) do not.
    # The tool along the whole path at that offset, then stopped at its end for 0.4 s
    # (a log that starts at the end would have skipped the path: start_skipped_m).
    t = np.arange(0, 1601) * TICK
    sbar = np.minimum(t, LENGTH / SPEED)
    for offset, completed in ((0.4e-3, True), (0.6e-3, False), (1.9e-3, False),
                              (0.12, False)):
        metrics = ComputeMetrics(MakeLog(t, sbar, offset, finished=np.ones(len(t))), line,
                                 stopping_distance=0.02)
        assert metrics["final_remaining_m"] == pytest.approx(0.0, abs=1e-9)
        assert metrics["path_completed"] is completed, offset
        if not completed:
            assert (f"the tool stopped {offset:.6g} m from the path's end point "
                    "(tolerance 0.0005 m)") in metrics["reasons"]["path_completed"]


def test_never_converges(line):
    t = np.arange(0, 1001) * TICK
    metrics = ComputeMetrics(MakeLog(t, t, 1e-3), line, stopping_distance=0.0)
    assert metrics["converged_at_s"] is None
    assert "never converged" in metrics["reasons"]["converged_at_s"]
    for key in ("cross_track_rms_m", "cross_track_max_m", "speed_mean_mps", "speed_std_mps",
                "speed_max_mps", "orientation_error_max_rad", "steady_window_s",
                "cross_track_max_overall_m", "convergence_time_s"):
        assert metrics[key] is None, key
        assert "never converged" in metrics["reasons"][key], key
    assert metrics["arrival_normal_speed_mps"] is None
    assert "never came down" in metrics["reasons"]["arrival_normal_speed_mps"]
    json.dumps(metrics, allow_nan=False)


def test_run_inside_the_ramp_out_has_no_steady_window(line):
    # 10 mm from the end with a 20 mm stopping distance: the ramp-out starts at t[0].
    t = np.arange(0, 51) * TICK
    sbar = (LENGTH - 0.01) / SPEED + t * 0.1
    metrics = ComputeMetrics(MakeLog(t, sbar, 0.0), line, stopping_distance=0.02)
    assert metrics["ramp_out_start_s"] == 0.0
    assert metrics["converged_at_s"] is None and metrics["cross_track_rms_m"] is None
    assert "started inside the ramp-out" in metrics["reasons"]["cross_track_rms_m"]


def test_diff_ik_limits_and_timing(line):
    t = np.arange(0, 101) * TICK
    alpha = np.ones(len(t))
    alpha[40] = 0.7
    limit_status = np.zeros((len(t), 6))
    limit_status[[10, 11, 50], [0, 3, 5]] = 1
    limit_status[11, 4] = -1  # two joints on one tick count once
    ik_status = np.zeros(len(t))
    ik_status[[5, 6, 7]] = [1, 2, 3]  # failed, stuck (not a failure), invalid input
    log = MakeLog(t, t, 0.0, alpha=alpha, limit_status=limit_status, ik_status=ik_status,
                  tick_compute_s=np.arange(1, 101) * 1e-3, simulated_s=2.0, wall_s=0.5)
    metrics = ComputeMetrics(log, line, stopping_distance=0.0)
    assert metrics["ik_alpha_min"] == 0.7
    assert metrics["ik_failed_ticks"] == 2
    # Ticks the station held (status 5, α logged as 0) are not the IK's scaling.
    held_alpha = alpha.copy()
    held_alpha[60:70] = 0.0
    held_status = ik_status.copy()
    held_status[60:70] = 5
    held = ComputeMetrics(MakeLog(t, t, 0.0, alpha=held_alpha, ik_status=held_status), line,
                          stopping_distance=0.0)
    assert held["ik_alpha_min"] == 0.7
    assert held["station_hold_ticks"] == 10
    assert held["ik_failed_ticks"] == 2
    assert metrics["limit_events"] == 3
    # Linear-interpolated percentiles of 1..100 ms: 50.5 ms and 1 + 0.99·99 = 99.01 ms.
    assert metrics["tick_compute_p50_s"] == pytest.approx(50.5e-3, rel=1e-12)
    assert metrics["tick_compute_p99_s"] == pytest.approx(99.01e-3, rel=1e-12)
    assert metrics["realtime_factor"] == 4.0

    empty = ComputeMetrics(MakeLog(t, t, 0.0, tick_compute_s=np.zeros(0), wall_s=0.0), line,
                           stopping_distance=0.0)
    assert empty["tick_compute_p50_s"] is None and empty["realtime_factor"] is None
    assert "empty" in empty["reasons"]["tick_compute_p99_s"]
    assert "wall_s" in empty["reasons"]["realtime_factor"]


def test_reprojection_ignores_the_logged_foot_point(line):
    # A controller whose logged s̄_c and p_DC lag 0.1 s behind: the metrics re-project.
    t = np.arange(0, 1001) * TICK
    log = MakeLog(t, t, 0.2e-3)
    log.sbar_c = np.maximum(t - 0.1, 0.0)
    log.p_DC_W = log.p_WE - line.position(log.sbar_c)
    metrics = ComputeMetrics(log, line, stopping_distance=0.0)
    assert metrics["cross_track_max_m"] == pytest.approx(0.2e-3, abs=1e-9)
    # The lag is 0.1 s · v = 5 mm along the path.
    assert metrics["projection_mismatch_max_m"] == pytest.approx(5e-3, rel=1e-6)


def test_stopping_distance_from_a_speed_profile(line):
    profile = SpeedProfile(SPEED, max_acceleration=0.5, max_jerk=5.0)
    t = np.arange(0, 1501) * TICK
    metrics = ComputeMetrics(MakeLog(t, t, 0.0), line,
                             stopping_distance=profile.stopping_distance)
    # The ramp-out starts at s̄ = duration − stopping distance / v, to one tick.
    expected = LENGTH / SPEED - profile.stopping_distance / SPEED
    assert expected <= metrics["ramp_out_start_s"] < expected + TICK


@pytest.mark.parametrize("change, message", [
    (dict(t=np.array([0.0, 0.1, 0.1, 0.2])), r"t\[2\] = 0.1 after t\[1\]"),
    (dict(alpha=np.ones(3)), "RunLog.alpha: first axis"),
    (dict(q=np.zeros((4, 5))), r"RunLog.q: expected shape \(4, 6\)"),
    (dict(p_WE=np.array([[0, 0, 0], [0, np.nan, 0], [0, 0, 0], [0, 0, 0]])),
     r"RunLog.p_WE: non-finite value at index \(1, 1\)"),
])
def test_bad_logs_are_refused(line, change, message):
    log = MakeLog(np.arange(4) * TICK, np.arange(4) * TICK, 0.0)
    for name, value in change.items():
        setattr(log, name, value)
    with pytest.raises(ValueError, match=message):
        ComputeMetrics(log, line, stopping_distance=0.0)


def test_bad_parameters_are_refused(line):
    log = MakeLog(np.arange(4) * TICK, np.arange(4) * TICK, 0.0)
    with pytest.raises(ValueError, match="stopping_distance must be"):
        ComputeMetrics(log, line, stopping_distance=-1.0)
    with pytest.raises(ValueError, match="end_position_tolerance must be a finite number > 0"):
        ComputeMetrics(log, line, stopping_distance=0.0, end_position_tolerance=0.0)
    with pytest.raises(ValueError, match="converge_threshold must be a finite number > 0"):
        ComputeMetrics(log, line, stopping_distance=0.0, converge_threshold=0.0)
    with pytest.raises(ValueError, match="need at least 3 samples"):
        ValidateLog(MakeLog(np.arange(2) * TICK, np.arange(2) * TICK, 0.0))


def test_write_metrics_and_log_csv(line, tmp_path):
    t = np.arange(0, 11) * TICK
    log = MakeLog(t, t, 1e-4, limit_status=np.zeros((len(t), 2)))
    metrics = ComputeMetrics(log, line, stopping_distance=0.0)
    written = WriteMetrics(metrics, tmp_path / "metrics.json")
    text = written.read_text()
    assert json.loads(text) == metrics
    keys = [line_.split('"')[1] for line_ in text.splitlines() if line_.startswith('  "')]
    assert keys == sorted(keys)

    WriteLogCsv(log, tmp_path / "log.csv")
    with open(tmp_path / "log.csv", newline="") as file:
        rows = list(csv.reader(file))
    header = rows[0]
    assert header == LogColumns(log)
    assert header[:3] == ["t", "q_0", "q_1"]
    assert "R_WE_8" in header and "errors_4" in header and "limit_status_1" in header
    assert "limit_status_2" not in header and "sbar_c" in header
    # 1 + 6 + 6 + 3 + 9 + 1 + 3 + 5 + 1 + 6 + 1 + 1 + 6 + 6 + 2 + 1 columns.
    assert len(header) == 58
    assert len(rows) == 1 + len(t)
    table = np.array(rows[1:], dtype=float)
    np.testing.assert_array_equal(table[:, header.index("t")], t)
    np.testing.assert_array_equal(table[:, header.index("p_WE_2")], log.p_WE[:, 2])
    # R_WE row-major: R_WE_4 is R[1, 1].
    np.testing.assert_array_equal(table[:, header.index("R_WE_4")], log.R_WE[:, 1, 1])
    # A one-wide limit_status keeps its bare name, as RunRecorder's streamed CSV does.
    log.limit_status = np.zeros((len(t), 1))
    assert "limit_status" in LogColumns(log) and "limit_status_0" not in LogColumns(log)


def test_reprojection_stays_on_its_pass_of_a_hairpin():
    # Out along +x at y = 0, a 1 mm-radius U-turn, back along −x at y = 2 mm. On the way
    # back the tool sits 1.2 mm off towards the first pass: 0.8 mm from it, so a global
    # nearest point would take the wrong pass; the hinted projection must keep 1.2 mm.
    radius, leg = 1e-3, 0.1
    out = np.column_stack([np.linspace(0.0, leg, 11), np.zeros(11)])
    turn_angles = np.linspace(-np.pi / 2, np.pi / 2, 9)[1:-1]
    turn = np.column_stack([leg + radius * np.cos(turn_angles),
                            radius + radius * np.sin(turn_angles)])
    back = np.column_stack([np.linspace(leg, 0.0, 11), np.full(11, 2 * radius)])
    points = np.column_stack([np.vstack([out, turn, back]), np.full(29, 0.3)])
    hairpin = DesiredPath.from_points(points, SPEED)
    t = np.arange(0.0, hairpin.duration, TICK)
    tangent = hairpin.velocity(t) / SPEED
    left = np.cross([0.0, 0.0, 1.0], tangent)
    distance_from_turn = SPEED * t - (leg + np.pi * radius)
    # 0 until 5 mm past the turn, 1.2 mm from 20 mm past it, linear in between.
    offset = 1.2e-3 * np.clip((distance_from_turn - 5e-3) / 15e-3, 0.0, 1.0)
    log = MakeLog(t, t, 0.0, p_WE=hairpin.position(t) + offset[:, None] * left,
                  p_DC_W=offset[:, None] * left)
    signals = TrackingSignals(log, hairpin)
    back_leg = distance_from_turn > 30e-3
    # Two knots (20 mm) from the turn the not-a-knot spline's straight legs still bend by
    # a few µm; 50 µm separates 1.2 mm (right pass) from 0.8 mm (wrong pass) by far.
    np.testing.assert_allclose(signals.cross_track[back_leg], 1.2e-3, atol=50e-6)
    np.testing.assert_allclose(signals.sbar[back_leg], t[back_leg], atol=1e-3)
    assert np.all(np.diff(signals.sbar) > 0)
    # And the case is a real trap: the unhinted nearest point is on the first pass.
    unhinted = hairpin.project(log.p_WE[back_leg], sbar_hint=None)
    np.testing.assert_allclose(unhinted.distance, 0.8e-3, atol=50e-6)


def test_a_foot_point_that_jumps_along_the_path_leaves_it_not_completed(line):
    # The tool on the path at v, except that at s̄ = 1 s the foot point jumps to s̄ = 4 s
    # (a re-acquire onto another stretch of the path), then on to the end and stopped
    # there: everything else says completed, but 0.15 m of path were never followed.
    t = np.arange(0, 1301) * TICK
    sbar = np.minimum(t, LENGTH / SPEED)
    sbar = np.where(t >= 1.0, np.minimum(t + 3.0, LENGTH / SPEED), sbar)
    finished = (sbar >= LENGTH / SPEED).astype(float)
    metrics = ComputeMetrics(MakeLog(t, sbar, 0.0, finished=finished), line,
                             stopping_distance=0.02)
    # The jump and the tick's own v·T.
    assert metrics["path_skipped_m"] == pytest.approx(3.0 * SPEED + SPEED * TICK, abs=1e-12)
    assert metrics["path_completed"] is False
    assert ("the foot point jumped 1 time(s) along the path, first from 49.8 to 200.0 mm "
            "at t = 1.000 s") in metrics["reasons"]["path_completed"]
    # A foot point that moves at most the projection's 4 mm window a sample skips nothing.
    steady = ComputeMetrics(MakeLog(t, np.minimum(t, LENGTH / SPEED), 0.0,
                                    finished=(t >= LENGTH / SPEED).astype(float)), line,
                            stopping_distance=0.02)
    assert steady["path_skipped_m"] == 0.0


def test_a_push_mid_path_is_counted_as_an_excursion_with_its_recovery(line):
    # On the path from the start, then 2 mm off for 0.5 s from t = 2 s (a push, decaying
    # back under 0.5 mm at t = 2.5 s), then on again: converged_at_s is the last arrival
    # (DESIGN.md §6), the excursion is said apart.
    t = np.arange(0, 1501) * TICK
    sbar = np.minimum(t, LENGTH / SPEED)
    offset = np.where((t >= 2.0) & (t < 2.5), 2e-3, 0.0)
    finished = (sbar >= LENGTH / SPEED).astype(float)
    metrics = ComputeMetrics(MakeLog(t, sbar, offset, finished=finished), line,
                             stopping_distance=0.02)
    assert metrics["excursions"] == 1
    assert metrics["excursion_max_m"] == pytest.approx(2e-3)
    # From the last sample on the path (t = 2 s - TICK) to the first back (2.5 s).
    assert metrics["recovery_time_max_s"] == pytest.approx(0.5 + TICK)
    # Never off again: no excursion; and off at the end: not recovered.
    on = ComputeMetrics(MakeLog(t, sbar, 0.0, finished=finished), line,
                        stopping_distance=0.02)
    assert (on["excursions"], on["excursion_max_m"], on["recovery_time_max_s"]) == (0, 0, 0)
    late = ComputeMetrics(MakeLog(t, sbar, np.where(t >= 5.0, 1e-3, 0.0), finished=finished),
                          line, stopping_distance=0.02)
    assert late["excursions"] == 1 and late["recovery_time_max_s"] is None
    assert "had not come back" in late["reasons"]["recovery_time_max_s"]
    json.dumps(metrics, allow_nan=False)


def test_the_tracking_window_lies_inside_the_steady_window(line):
    # 1 mm off until t = 0.1 s (converged there), settle 0.05 s, but the ramp from rest
    # lasts until the tool has come the 0.02 m stopping distance along its way (at
    # 0.05 m/s, less the 1 mm drop onto the path and the blip's: 0.36-0.4 s): a 0.4 mm
    # blip at t = 0.3 s is in neither window.
    t = np.arange(0, 1501) * TICK
    sbar = np.minimum(t, LENGTH / SPEED)
    offset = np.where(t < 0.1, 1e-3, 0.0)
    offset = np.where(np.abs(t - 0.3) < 0.5 * TICK, 0.4e-3, offset)
    metrics = ComputeMetrics(MakeLog(t, sbar, offset, finished=(sbar >= LENGTH / SPEED)
                                     .astype(float)), line, stopping_distance=0.02,
                             settle_time=0.05)
    assert 0.3 + TICK < metrics["steady_window_s"][0] <= 0.4
    assert metrics["cross_track_max_m"] == pytest.approx(0.0, abs=1e-12)
    assert metrics["tracking_cross_track_max_m"] == pytest.approx(0.0, abs=1e-12)


def test_a_foot_point_that_slides_ahead_at_the_start_has_not_ramped(line):
    # The tool starts on the path 10 mm beyond its start and the run's projection at
    # s̄ = 0 (logged s̄_c(0) = 0): the foot point slides to the tool in the first samples.
    # The ramp from rest is the tool's own way (0.02 m here), and the slide is no
    # cross-track error.
    t = np.arange(0, 1201) * TICK
    ahead = 0.01 / SPEED
    sbar = np.minimum(ahead + 0.5 * np.minimum(t, 1.0) ** 2 * 1.0 + np.maximum(t - 1.0, 0.0)
                      * 1.0, LENGTH / SPEED)
    log = MakeLog(t, sbar, 0.0)
    log.sbar_c[0] = 0.0
    metrics = ComputeMetrics(log, line, stopping_distance=0.02)
    assert metrics["converged_at_s"] == pytest.approx(0.0, abs=3 * TICK)
    # 0.02 m along its way: 0.5 (ds̄/dt)' t² v = 0.02 at t = 0.894 s.
    assert metrics["steady_window_s"][0] == pytest.approx(math.sqrt(0.02 / (0.5 * SPEED)),
                                                          abs=TICK)


def _HeldRun(speed_at):
    """(t, s, log) of a tool on the line commanded speed_at(s) (m/s) at each tick, at
    that speed, to the end."""
    t, s, speeds = [0.0], [0.0], []
    while s[-1] < LENGTH and len(t) < 100000:
        speed = speed_at(s[-1])
        speeds.append(speed)
        s.append(min(s[-1] + max(speed, 1e-5) * TICK, LENGTH))
        t.append(t[-1] + TICK)
    speeds.append(0.0)
    t, s = np.array(t), np.array(s)
    return t, s, MakeLog(t, s / SPEED, 0.0, speed_command=np.array(speeds))


def _ProfileDistanceAt(profile, speed):
    """The distance from rest (or to it) at which the v profile is at ``speed``:
    v T (x³ − x⁴/2) where S(x) = 3x² − 2x³ = speed / v, by bisection."""
    lo, hi = 0.0, 1.0
    for _ in range(60):
        x = 0.5 * (lo + hi)
        lo, hi = (x, hi) if 3 * x * x - 2 * x ** 3 < speed / SPEED else (lo, x)
    return SPEED * profile.ramp_time * (x ** 3 - 0.5 * x ** 4)


def test_a_run_held_below_v_ramps_out_where_its_stop_bites(line):
    # Asked 50 mm/s, the speed plan holds the tool at 20: the stop curve (the v profile
    # played back in distance) comes below 20 mm/s at r(20) = v T (x³ − x⁴/2), S(x) = 0.4,
    # much nearer the end than the 50 mm/s stopping distance v T / 2.
    from drake_pathfollow.control.speed_profile import SpeedProfile

    profile = SpeedProfile(speed=SPEED, max_acceleration=0.05, max_jerk=1.0)
    cruise = 0.02
    t, s, log = _HeldRun(lambda s: min(cruise, profile.stopping_speed(LENGTH - s)))
    r_bite = _ProfileDistanceAt(profile, cruise)
    assert r_bite < 0.5 * profile.stopping_distance
    held = ComputeMetrics(log, line, stopping_distance=profile.stopping_distance,
                          stopping_speed=profile.stopping_speed)
    k = int(np.searchsorted(t, held["ramp_out_start_s"]))
    assert LENGTH - s[k] == pytest.approx(r_bite, abs=cruise * TICK)
    # Without the stop curve: where the 50 mm/s stopping distance begins.
    plain = ComputeMetrics(log, line, stopping_distance=profile.stopping_distance)
    k = int(np.searchsorted(t, plain["ramp_out_start_s"]))
    assert LENGTH - s[k] == pytest.approx(profile.stopping_distance, abs=cruise * TICK)


def test_a_path_too_short_for_its_speed_has_no_steady_window(line):
    # A new user's hands: a 31.6 mm path asked at 50 mm/s ramped up to 37.5 and
    # straight down again; its ramp-out was never told from the ramp (the command at
    # the stopping distance's start was still ramping in, and the stop curve never
    # came below it), and the "steady" window ran from the peak to the run's end, the
    # ramp down and the standstill in it: speed mean 13 mm/s "of 50". The ramp-out
    # begins where the command meets the stop curve, at the peak mid-path, and the
    # steady metrics are none, saying why.
    from drake_pathfollow.control.speed_profile import SpeedProfile

    profile = SpeedProfile(speed=8 * SPEED, max_acceleration=0.05, max_jerk=1.0)
    assert profile.stopping_distance > LENGTH / 2
    t, s, log = _HeldRun(lambda s: min(profile.stopping_speed(s),
                                       profile.stopping_speed(LENGTH - s)))
    metrics = ComputeMetrics(log, line, stopping_distance=profile.stopping_distance,
                             stopping_speed=profile.stopping_speed)
    k = int(np.searchsorted(t, metrics["ramp_out_start_s"]))
    assert s[k] == pytest.approx(LENGTH / 2, abs=2 * SPEED * 8 * TICK)
    assert metrics["steady_window_s"] is None and metrics["speed_mean_mps"] is None
    assert "the path is shorter than the speed profile's ramp and stop" in (
        metrics["reasons"]["steady_window_s"])


def test_a_run_held_below_v_is_past_its_ramp_where_the_ramp_passes_its_command(line):
    # Fourth new-user round: asked 100 mm/s, run at 71-93, the steady window began
    # after the 100 mm/s stopping distance (150 mm of a 252 mm raster): 0.38 s of 2.53 s.
    # Held at 20 of 50 mm/s, the ramp from rest (the stop played backwards in distance)
    # passes 20 mm/s at r(20) from the start, where the window begins.
    from drake_pathfollow.control.speed_profile import SpeedProfile

    profile = SpeedProfile(speed=SPEED, max_acceleration=0.05, max_jerk=1.0)
    cruise = 0.02
    t, s, log = _HeldRun(lambda s: min(cruise, profile.stopping_speed(s),
                                       profile.stopping_speed(LENGTH - s)))
    r_pass = _ProfileDistanceAt(profile, cruise)
    held = ComputeMetrics(log, line, stopping_distance=profile.stopping_distance,
                          stopping_speed=profile.stopping_speed)
    k = int(np.searchsorted(t, held["steady_window_s"][0]))
    assert s[k] == pytest.approx(r_pass, abs=2 * cruise * TICK)
    assert r_pass < 0.5 * profile.stopping_distance
    # Without the stop curve: after the 50 mm/s stopping distance.
    plain = ComputeMetrics(log, line, stopping_distance=profile.stopping_distance)
    k = int(np.searchsorted(t, plain["steady_window_s"][0]))
    assert s[k] == pytest.approx(profile.stopping_distance, abs=cruise * TICK)


def test_the_speed_is_a_mean_over_time_on_uneven_samples(line):
    # Fourth new-user round: an EGM run slowed by its holds (rows 4 ms apart, then 56 or
    # 120 ms) said 8.35 mm/s against its 7.76 travelled: np.gradient's weights on uneven
    # spacing, averaged per sample. The tool here runs at SPEED, stopping 120 ms every
    # 0.5 s (one row then): distance over time is SPEED · 0.5 / 0.62.
    t, s = [0.0], [0.0]
    while s[-1] < 0.8 * LENGTH:
        if len(t) % 125 == 0:
            t.append(t[-1] + 0.12)  # held: one row 120 ms on, the tool where it was
            s.append(s[-1])
        t.append(t[-1] + TICK)
        s.append(s[-1] + SPEED * TICK)
    t, s = np.array(t), np.array(s)
    metrics = ComputeMetrics(MakeLog(t, s / SPEED, 0.0), line, stopping_distance=0.0)
    window = metrics["steady_window_s"]
    inside = (t >= window[0]) & (t < window[1])
    k = np.flatnonzero(inside)
    travelled = (s[k[-1]] - s[k[0]]) / (t[k[-1]] - t[k[0]])
    assert travelled < 0.85 * SPEED
    assert metrics["speed_mean_mps"] == pytest.approx(travelled, rel=0.01)
    # The chord over the two neighbours: nothing faster than the tool ran.
    assert metrics["speed_max_mps"] <= SPEED * (1 + 1e-9)


def test_a_push_mid_path_is_not_an_overshoot_of_the_approach(line):
    # 2 mm off, converging in 0.5 s (no overshoot), then pushed 3 mm through the path to
    # its far side at t = 3 s: an excursion, not the approach's overshoot (it was 3 mm).
    t = np.arange(0, 1501) * TICK
    sbar = np.minimum(t, LENGTH / SPEED)
    offset = np.where(t < 0.5, 2e-3 * (1 - t / 0.5), 0.0)
    offset = np.where((t >= 3.0) & (t < 3.2), -3e-3, offset)
    metrics = ComputeMetrics(MakeLog(t, sbar, offset), line, stopping_distance=0.02,
                             settle_time=0.3)
    assert metrics["overshoot_m"] == pytest.approx(0.0, abs=1e-12)
    assert metrics["excursions"] == 1 and metrics["excursion_max_m"] == pytest.approx(3e-3)
    # An overshoot right after the arrival still counts: through to 1 mm beyond.
    offset = np.where((t >= 0.5) & (t < 0.6), -1e-3, offset)
    metrics = ComputeMetrics(MakeLog(t, sbar, offset), line, stopping_distance=0.02,
                             settle_time=0.3)
    assert metrics["overshoot_m"] == pytest.approx(1e-3)


def test_a_push_right_after_the_arrival_is_not_an_overshoot_when_its_time_is_known(line):
    # New-user audit: a push 34 ms after the arrival (within settle_time, where a swing
    # to the far side is the approach's own) was said as a 49 mm overshoot. A run that
    # knows when its pushes came (simulate: disturbances.pushes) measures the overshoot
    # before the first.
    t = np.arange(0, 1501) * TICK
    sbar = np.minimum(t, LENGTH / SPEED)
    offset = np.where(t < 0.5, 2e-3 * (1 - t / 0.5), 0.0)
    pushed = np.where((t >= 0.52) & (t < 0.7), -3e-3, offset)
    unknown = ComputeMetrics(MakeLog(t, sbar, pushed), line, stopping_distance=0.02,
                             settle_time=0.3)
    assert unknown["overshoot_m"] == pytest.approx(3e-3)
    known = ComputeMetrics(MakeLog(t, sbar, pushed), line, stopping_distance=0.02,
                           settle_time=0.3, disturbed_at=0.52)
    assert known["overshoot_m"] == pytest.approx(0.0, abs=1e-12)
    assert known["excursion_max_m"] == pytest.approx(3e-3)
    # An overshoot before the push is still the approach's.
    swung = np.where((t >= 0.5) & (t < 0.51), -1e-3, pushed)
    assert ComputeMetrics(MakeLog(t, sbar, swung), line, stopping_distance=0.02,
                          settle_time=0.3, disturbed_at=0.52)["overshoot_m"] == (
        pytest.approx(1e-3))


def test_the_overall_cross_track_max_runs_from_the_first_arrival(line):
    # New-user audit: from converged_at_s (after the tool last left the threshold) the
    # "overall" max was at most the threshold itself, 0.4988 mm after a 49.6 mm push.
    # From the first arrival, the excursion is in it; the approach before it is not.
    t = np.arange(0, 1501) * TICK
    sbar = np.minimum(t, LENGTH / SPEED)
    offset = np.where(t < 0.5, 5e-3 * (1 - t / 0.5), 0.0)
    offset = np.where((t >= 3.0) & (t < 3.2), 2e-3, offset)
    metrics = ComputeMetrics(MakeLog(t, sbar, offset), line, stopping_distance=0.02)
    assert metrics["cross_track_max_overall_m"] == pytest.approx(2e-3)
    calm = np.where(t < 0.5, 5e-3 * (1 - t / 0.5), 1e-4)
    assert ComputeMetrics(MakeLog(t, sbar, calm), line, stopping_distance=0.02)[
        "cross_track_max_overall_m"] == pytest.approx(
        max(1e-4, float(np.max(calm[calm <= 0.5e-3]))))


def test_a_stop_that_never_bit_is_not_said_to_be_out_of_reach(line):
    # The helix asked at 1 m/s: its 1.58 m stopping distance is more than the 0.252 m
    # path, the speed plan held it to 98 mm/s, and the stop's curve never came below
    # the command: "the foot point never came within the stopping distance" of a path
    # it was inside all along. A curve that stays above the command stands for that.
    t = np.arange(0, 1501) * TICK
    metrics = ComputeMetrics(MakeLog(t, np.minimum(t, LENGTH / SPEED), 0.0), line,
                             stopping_distance=0.5, stopping_speed=lambda remaining: 1.0)
    assert metrics["ramp_out_start_s"] is None
    reason = metrics["reasons"]["ramp_out_start_s"]
    assert reason.startswith("the commanded speed never came up to the stop's speed curve")
    assert "never came within" not in reason
