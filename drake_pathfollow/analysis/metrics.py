"""The numbers of a run: a RunLog and its DesiredPath turned into ``metrics.json``.

DESIGN.md §6 is the contract. Every metric is recomputed from the measured signals, not
read back from the controller's own outputs, so a bug in the controller's projection or
speed cannot hide in the numbers that judge it:

- the cross-track error is |p_WE − P̄(s̄)| with a fresh, exact projection of each measured
  p_WE (Newton-refined foot point, ~1e-9 m; DESIGN.md §3);
- the speed is the measured TCP speed from p_WE by central differences in time.

Windows (times in the log's clock, s):

- ramp-out start t_r: the first sample whose remaining arc length (duration − s̄)·v is
  at most the stopping distance of the speed profile (none if the run never got there);
  for a run held below v, where the stop comes below the speed it was commanded
  (FindWindows);
- converged_at_s t_c: the first sample after which the cross-track error stays at most
  the threshold (0.5 mm) up to the ramp-out;
- ramp-in end t_i: the first sample by which the tool has come the stopping distance
  along its way (the speed profile's ramp from rest is as long as its stop);
- steady window: the samples with max(t_c, t_i) ≤ t < t_r (to the end of the log when
  there is no ramp-out): neither the ramp from rest nor the stop is steady. Steady metrics are taken over it; when it is empty they are None and
  ``metrics["reasons"][key]`` says why.

Every value is a plain float / int / bool / None / list (and ``reasons`` a dict of str),
so ``json.dump`` takes the dict as it is.
"""

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from drake_pathfollow.control.differential_ik_solution import DifferentialIKStatus
from drake_pathfollow.path.projection import DEFAULT_PERIOD, WINDOW_MAXIMUM, StartFootPoint
from drake_pathfollow.analysis.run_log import SIGNALS, RunLog

# Columns of RunLog.errors (the controller's ERROR_NAMES, restated here so that the
# analysis does not import pydrake).
E1_COLUMN, E2_COLUMN, CROSS_TRACK_COLUMN, ROLL_ERROR_COLUMN, DIRECTION_ERROR_COLUMN = range(5)

DEFAULT_CONVERGE_THRESHOLD = 0.5e-3  # m, DESIGN.md §6.

# The path counts as completed when the foot point is this close (in arc length, m) to
# the end: the same half millimetre the tool must track the path within.
DEFAULT_END_TOLERANCE = 0.5e-3

# ... and when the tool itself ended this close to the path's end point, m. The foot
# point alone can reach the end with the tool anywhere: a tool that never came to the
# path (an arm held short of its start pose, 0.12 m away) projects onto the nearest end.
# The convergence threshold: a tool that ends farther off has not come back to the path
# (the controllers return it to the end point until it is this close). At 2 mm a 5 mm
# start offset onto a 3 mm path, or a push just before the end, stopped 1.9 mm off and
# was "completed"; every completed run of the results ends within 0.3 mm.
DEFAULT_END_POSITION_TOLERANCE = DEFAULT_CONVERGE_THRESHOLD
# Within this of the end point a controller finishes, m: half of what path_completed
# allows (controllers.path_controller.END_POSITION_TOLERANCE says why).
FINISH_POSITION_TOLERANCE = 0.5 * DEFAULT_END_POSITION_TOLERANCE

# A foot point that moves more than this along the path in one sample has skipped the
# path between, m: the projection's window (at most 4 mm of path a tick) lets it move no
# farther; only a re-acquire (a global search, for a tool far off) jumps beyond it.
PATH_SKIP_STEP = 5e-3

# The robot counts as stopped when its measured TCP speed at the end (FINAL_SPEED_WINDOW
# says how it is judged) is below this, m/s: 2 % of a slow 50 mm/s process speed, yet far above the quantisation noise of
# joint encoders through the forward kinematics (µm per tick).
DEFAULT_STOPPED_SPEED = 1e-3
# The TCP's speed at the end: its speed at the last sample, or, when lower, the slope of
# the least-squares line through its positions over this last stretch of the log (s;
# with fewer than 3 samples, the farthest it was from its final position divided by the
# stretch). A one-tick difference of a robot's noisy feedback (1e-3 deg of encoder noise
# is ~10 µm at the tool: up to 5 mm/s over 4 ms) reads a resting arm as moving; the
# line's slope does not, nor a servo ringing about where it stands, yet still sees an
# arm that creeps; the last sample's speed alone sees an arm that has just come to rest
# after its deceleration. How far the positions stray from the line
# (final_vibration_m) is judged against the end position tolerance.
FINAL_SPEED_WINDOW = 0.1

# The settle time the runs pass is this many time constants 1/|β_s| of the converging
# path (runs.simulate: 3/|β_s|, the approach 95 % done); an excursion ends once the tool
# stays inside the threshold for one of them (ComputeMetrics' excursion_dwell).
SETTLE_TIME_CONSTANTS = 3.0

# Below this cross-track error (m) the direction of p_DC is left to the start's carried
# direction (the arrival's normal speed of a tool exactly on the path at arrival).
_DIRECTION_FLOOR = 1e-6

# Samples re-projected per call of DesiredPath.project (see _Reproject).
_PROJECTION_CHUNK = 32
# Most path (m) one chunk of the reprojection may span at the path speed.
_CHUNK_PATH = 2e-3
# Samples projected one by one at the start of a log (_Reproject), 0.1 s at 4 ms.
_SAMPLE_BY_SAMPLE = 25


class TrackingSignals:
    """Per-sample quantities derived from the measured TCP positions of a log.

    sbar: s̄ of the exact foot point, s (K,). foot: P̄(s̄), m (K, 3). offset: p_DC =
    p_WE − foot, m (K, 3). cross_track: |offset|, m (K,). velocity: dp_WE/dt by central
    differences, the chord over the two neighbours (one-sided at the two ends), m/s
    (K, 3). speed: |velocity|, m/s (K,). weight: the time each sample stands for, s (K,):
    half its two neighbouring intervals, the whole one at the ends (all alike at even
    ticks, so that a weighted mean is then the plain one).
    remaining: arc length left to the path end, (duration − s̄)·v, m (K,).
    travelled: length of the tool's way from its first sample, m (K,).
    """

    def __init__(self, log: RunLog, path):
        ValidateLog(log)
        self.sbar, self.foot, self.offset = _Reproject(log, path)
        self.cross_track = np.linalg.norm(self.offset, axis=1)
        # The chord over the two neighbours, not np.gradient's second-order weights on
        # uneven spacing: an EGM log's rows are 4 ms apart, then 8, 56 or 120 ms over
        # late cycles and holds, and those weights swung the speed there (fourth
        # new-user round: 23.2 mm/s max where no 40 ms of the log ran above 12.2). On
        # even ticks the two are the same central difference, error ~|p'''| h² / 6.
        p = np.asarray(log.p_WE, dtype=float)
        t = np.asarray(log.t, dtype=float)
        self.velocity = np.empty_like(p)
        self.weight = np.empty(len(t))
        if len(t) >= 2:
            self.velocity[1:-1] = (p[2:] - p[:-2]) / (t[2:] - t[:-2])[:, None]
            self.velocity[0] = (p[1] - p[0]) / (t[1] - t[0])
            self.velocity[-1] = (p[-1] - p[-2]) / (t[-1] - t[-2])
            self.weight[1:-1] = 0.5 * (t[2:] - t[:-2])
            self.weight[0], self.weight[-1] = t[1] - t[0], t[-1] - t[-2]
        else:
            self.velocity[:] = 0.0
            self.weight[:] = 1.0
        self.speed = np.linalg.norm(self.velocity, axis=1)
        self.remaining = (path.duration - self.sbar) * path.speed
        # The tool's own way, not its foot point's: the ramp from rest is the tool's
        # speed along the converging path, and a foot point that slides ahead to a tool
        # started on the path beyond its start has not ramped.
        steps = np.linalg.norm(np.diff(np.asarray(log.p_WE, dtype=float), axis=0), axis=1)
        self.travelled = np.concatenate([[0.0], np.cumsum(steps)])


def ValidateLog(log: RunLog) -> int:
    """Checks the shapes and the clock of a log; returns the number of samples K.

    Raises:
        ValueError: fewer than 3 samples (central differences need them), a field whose
            first axis is not K or whose width is wrong, a non-finite time or TCP
            position (naming the index), or a time that does not increase.
    """
    t = np.asarray(log.t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"RunLog.t must have shape (K,), got shape {t.shape}")
    count = len(t)
    if count < 3:
        raise ValueError(f"RunLog: need at least 3 samples for central differences, got {count}")
    for name, (width, _) in SIGNALS.items():
        value = np.asarray(getattr(log, name))
        if value.shape[:1] != (count,):
            raise ValueError(
                f"RunLog.{name}: first axis must have the K = {count} samples of t, "
                f"got shape {value.shape}")
        if width is None:
            continue
        expected = (count, 3, 3) if name == "R_WE" else (count,) if width == 1 else (count, width)
        if value.shape != expected and not (width == 1 and value.shape == (count, 1)):
            raise ValueError(f"RunLog.{name}: expected shape {expected}, got {value.shape}")
    for name in ("t", "p_WE"):
        value = np.asarray(getattr(log, name), dtype=float)
        bad = np.argwhere(~np.isfinite(value))
        if len(bad):
            raise ValueError(
                f"RunLog.{name}: non-finite value at index {tuple(int(i) for i in bad[0])}")
    not_increasing = np.flatnonzero(np.diff(t) <= 0)
    if len(not_increasing):
        index = int(not_increasing[0]) + 1
        raise ValueError(
            f"RunLog.t must increase strictly: t[{index}] = {float(t[index])!r} "
            f"after t[{index - 1}] = {float(t[index - 1])!r}")
    return count


@dataclasses.dataclass(frozen=True)
class Windows:
    """Sample indices of a run's phases (module docstring).

    ramp_out_index: first sample of the ramp-out, K when the run never got there.
    converged_index: first sample after which the error stays under the threshold up
    to the ramp-out, None when there is none.
    reason: why the steady window is empty (None when it is not).
    ramp_in_index: first sample past the ramp from rest.
    """
    ramp_out_index: int
    converged_index: int | None
    reason: str | None
    ramp_in_index: int = 0

    @property
    def steady(self) -> slice:
        """The steady window's samples (empty when there is none)."""
        if self.converged_index is None:
            return slice(0, 0)
        return slice(max(self.converged_index, self.ramp_in_index), self.ramp_out_index)


def FindWindows(signals: TrackingSignals, t, *, stopping_distance: float,
                converge_threshold: float = DEFAULT_CONVERGE_THRESHOLD,
                stopping_speed=None, speed_command=None,
                ramp_out_lead: float = 0.0) -> Windows:
    """The ramp-out start and the convergence sample of a run (module docstring).

    With ``stopping_speed`` (the profile's speed allowed at a distance from the end,
    SpeedProfile.stopping_speed) and the logged ``speed_command``, a run held below v
    (a speed plan, a cap) starts its ramp-out only where that stop curve comes below the
    speed it was commanded as it came within the stopping distance: at 100 mm/s asked and
    60 planned the stop bites 38 mm from the end, not at the 150 mm v needs, and a short
    path kept no steady window at all.

    ``ramp_out_lead`` (s): the controller takes the stop where the tool will be when its
    command executes, the measured foot point plus what the commands in flight travel
    (PathController.InFlightDistance, lead·v in steady state): its stop begins that much
    earlier along the measured remaining distance, remaining − lead·speed_command."""
    count = len(t)
    remaining = np.asarray(signals.remaining, dtype=float)
    if ramp_out_lead > 0 and speed_command is not None:
        remaining = remaining - ramp_out_lead * np.ravel(speed_command)
    ramping_out = np.flatnonzero(remaining <= stopping_distance)
    ramp_out_index = int(ramping_out[0]) if len(ramping_out) else count
    if stopping_speed is not None and speed_command is not None and len(ramping_out):
        # Where the stop curve comes down to the speed commanded then: the command is
        # on it from there. (Against the speed commanded as the stopping distance began,
        # a path too short to reach its speed entered it still ramping in, slow, and
        # the curve never came below that: the steady window ran to the run's end, the
        # ramp down and the standstill in it, a new user's hands.)
        command = np.ravel(np.asarray(speed_command, dtype=float))[ramp_out_index:]
        caps = np.array([stopping_speed(max(float(r), 0.0))
                         for r in remaining[ramp_out_index:]])
        biting = np.flatnonzero((command > 0) & (caps <= (1 + 1e-3) * command))
        ramp_out_index += int(biting[0]) if len(biting) else len(caps)
    if ramp_out_index == 0:
        return Windows(ramp_out_index, None, (
            f"the run started inside the ramp-out (remaining arc length "
            f"{signals.remaining[0]:.6g} m <= stopping distance {stopping_distance:g} m): "
            "no steady window"))
    above = np.flatnonzero(signals.cross_track[:ramp_out_index] > converge_threshold)
    converged_index = int(above[-1]) + 1 if len(above) else 0
    travelled = signals.travelled
    # (to round-off: a foot point at exactly the stopping distance has ramped)
    ramped = np.flatnonzero(travelled >= stopping_distance * (1 - 1e-9))
    ramp_in_index = int(ramped[0]) if len(ramped) else count
    if stopping_speed is not None and speed_command is not None and ramp_in_index:
        # A run held below v (a plan, a cap) is past its ramp from rest once the ramp
        # allows more than it was commanded: the ramp is the stop played backwards in
        # distance, stopping_speed(travelled). The stopping distance at v put the
        # window's start 150 mm into a 252 mm raster asked at 100 mm/s and run at 71-93
        # (new-user audit: 0.38 s of a 2.53 s run, the warning blaming an arrival).
        command = np.ravel(np.asarray(speed_command, dtype=float))[:ramp_in_index]
        allowed = np.array([stopping_speed(max(float(d), 0.0))
                            for d in travelled[:ramp_in_index]])
        capped = np.flatnonzero((command > 0) & (allowed > (1 + 1e-3) * command))
        if len(capped):
            ramp_in_index = int(capped[0])
    if max(converged_index, ramp_in_index) < ramp_out_index:
        return Windows(ramp_out_index, converged_index, None, ramp_in_index)
    if converged_index < ramp_out_index:
        return Windows(ramp_out_index, None, (
            "the ramp from rest ran into the ramp-out: the path is shorter than the "
            "speed profile's ramp and stop"), ramp_in_index)
    where = ("the last sample before the ramp-out" if ramp_out_index < count
             else "the last sample (the run never reached the ramp-out)")
    return Windows(ramp_out_index, None, (
        f"never converged: the cross-track error was still "
        f"{signals.cross_track[ramp_out_index - 1]:.6g} m > {converge_threshold:g} m at "
        f"t = {t[ramp_out_index - 1]:.6g} s, {where}"))


def _Excursions(metrics, reasons, t, cross_track, threshold, dwell=0.0) -> None:
    """The times the tool left the path after it first came onto it (a push, a stall, a
    fault): converged_at_s is the *last* time the error came under the threshold, so a
    push mid-path moves it, and the steady window with it, to after the push. Here:
    excursions (count of stretches above the threshold after the first arrival),
    excursion_max_m (the largest error in them), recovery_time_max_s (the longest of them
    from leaving to being back; None while the last has not come back).

    An excursion ends only once the tool stays inside the threshold for ``dwell`` s: a
    stretch inside shorter than that, between two stretches outside, is part of one
    excursion (QA8: a 20 N push swung the tool through the band, 16 ms inside with
    |p_DC| down to 0.18 mm, and out again for 1 s: one push, not two; a hysteresis at
    half the band would not have joined them). The last stretch inside, which runs to the
    end of the log, always ends the excursion before it."""
    arrived = np.flatnonzero(cross_track <= threshold)
    if not len(arrived):
        why = f"the cross-track error never came down to {threshold:g} m"
        for key in ("excursions", "excursion_max_m", "recovery_time_max_s"):
            metrics[key] = None
            reasons[key] = why
        return
    above = np.concatenate([[False], cross_track[arrived[0]:] > threshold, [False]])
    edges = np.flatnonzero(np.diff(above.astype(np.int8)))
    starts, ends = edges[0::2] + arrived[0], edges[1::2] + arrived[0]  # [start, end)
    # Join the stretches whose gap inside, from the first sample back to the first one
    # out again, lasted less than the dwell.
    if len(starts) > 1:
        # first[i]: stretch i begins an excursion; it ends with the stretch before the
        # next one that does (or with the last).
        first = np.concatenate([[True], t[starts[1:]] - t[ends[:-1]] >= dwell])
        starts, ends = starts[first], ends[np.concatenate([first[1:], [True]])]
    metrics["excursions"] = int(len(starts))
    metrics["excursion_max_m"] = (float(max(cross_track[a:b].max()
                                            for a, b in zip(starts, ends)))
                                  if len(starts) else 0.0)
    if len(starts) and ends[-1] >= len(t):
        metrics["recovery_time_max_s"] = None
        reasons["recovery_time_max_s"] = (
            f"the tool left the path at t = {t[starts[-1]]:.3f} s and had not come back "
            f"within {threshold:g} m by the end of the run")
    else:
        metrics["recovery_time_max_s"] = (float(max(t[b] - t[a - 1]
                                                    for a, b in zip(starts, ends)))
                                          if len(starts) else 0.0)


def ComputeMetrics(log: RunLog, path, *, stopping_distance: float,
                   converge_threshold: float = DEFAULT_CONVERGE_THRESHOLD,
                   end_tolerance: float = DEFAULT_END_TOLERANCE,
                   end_position_tolerance: float = DEFAULT_END_POSITION_TOLERANCE,
                   stopped_speed: float = DEFAULT_STOPPED_SPEED,
                   settle_time: float = 0.0, command_latency: float = 0.0,
                   stopping_speed=None, ramp_out_lead: float = 0.0,
                   excursion_dwell: float | None = None,
                   disturbed_at: float | None = None) -> dict:
    """The metrics of one run (DESIGN.md §6 and the extras listed below), SI units.

    Args:
        log: the run's RunLog.
        path: the DesiredPath the run followed.
        stopping_distance: arc length of the speed profile's ramp-out, m
            (SpeedProfile.stopping_distance); 0 when the run had none.
        ramp_out_lead: how far ahead of the measurement the controller took its stop,
            s (PathController.latency_lead; FindWindows).
        stopping_speed: the profile's speed allowed at a distance from the end
            (SpeedProfile.stopping_speed), or None: with it, the ramp-out of a run held
            below v starts where the stop comes below its commanded speed (FindWindows).
        converge_threshold: cross-track error that counts as on the path, m.
        end_tolerance: arc length from the end within which the path counts as reached, m.
        end_position_tolerance: distance from the path's end point within which the
            tool must have stopped for the path to count as completed, m.
        stopped_speed: measured TCP speed below which the robot counts as stopped, m/s.
        command_latency: how long after it is commanded the station executes a speed,
            s (speed_on_command_fraction compares with the command that long before).
        settle_time: how long after converged_at_s the approach counts as over, s; the
            ``tracking_*`` metrics cover the steady window minus that (e.g. three time
            constants 3/|β_s| of the converging path); a run that never left the
            threshold (started on the path) has no approach: the whole steady window. The steady window starts where
            the error first stays under the threshold, so its max is the threshold
            itself whenever the run starts off the path; the tracking window shows how
            well the tool stays on the path once there.
        disturbed_at: when the run's first scripted disturbance (a push) began, s of the
            log's time, or None: the approach's overshoot is measured before it (a push
            34 ms after the arrival was counted as a 49 mm overshoot, new-user audit).
        excursion_dwell: how long the tool must stay inside the threshold for an
            excursion to end, s (_Excursions); None: settle_time / 3, one time constant
            1/|β_s| of the converging path when settle_time is its three, the time the
            converging law takes the error from the threshold to 1/e of it (0.18 mm): a
            return to stay, while a swing through the band after a push lasts a few ticks
            (16 ms in QA8). 0: every stretch outside is an excursion of its own.

    Returns:
        A JSON-ready dict. DESIGN.md §6 keys: cross_track_rms_m, cross_track_max_m,
        speed_mean_mps, speed_std_mps, speed_max_mps, speed_target_mps, overshoot_m,
        converged_at_s, path_completed, final_position_error_m,
        orientation_error_max_rad, ik_alpha_095_fraction (steady ticks with α ≥ 0.95),
        speed_on_command_fraction (steady samples whose measured speed is within 1 % of v
        of the commanded speed, the speed plan's),
        joint_range_rad (max − min of each joint over the run), ik_alpha_min (over the ticks the station did not
        hold), tick_compute_p50_s, tick_compute_p99_s,
        realtime_factor (overshoot_m is max(0, max −p_DC(t)·u(t)) over the approach,
        before the ramp-out, the first leave more than settle_time after the first
        arrival and ``disturbed_at``, with u(t) the start's direction u0 = p_DC(0)/|p_DC(0)| carried along
        the path by its frame to the foot point s̄(t) (CarriedDirections; u0 itself on
        a straight stretch), and 0 for a start within converge_threshold). Extras: duration_s (of the path, L / v), path_length_m,
        path_smoothing_m, path_smoothing_deviation_rms_m and _max_m (with
        path.smoothing: how far the path is from the control points), run_duration_s,
        convergence_time_s (converged_at_s − t[0]),
        arrival_normal_speed_mps (TCP velocity towards the path, along
        −p_DC(t)/|p_DC(t)| at the first sample t whose error is at most the threshold:
        the paper's "no normal impact on arrival"), approach_length_m (arc length
        from the start's foot point to the first arrival's, the stretch followed off
        the path; 0 for a start on it), roll_error_max_rad (steady), ik_failed_ticks (ticks whose diff IK
        solve failed and the command braked or took the closest twist),
        station_hold_ticks (ticks the station held the arm), limit_events (ticks with any
        limit flag set), speed_max_overall_mps, cross_track_max_overall_m (from the
        first arrival to the end: excursions and the ramp-out included), steady_window_s [start, end],
        ramp_out_start_s, initial_offset_m, final_remaining_m, final_speed_mps,
        finished, excursions, excursion_max_m and recovery_time_max_s (the tool leaving
        the path after its first arrival, each ending once the tool stays back for
        excursion_dwell: _Excursions), start_skipped_m (arc length from the
        path's start to the foot point of the tool's first position, StartSkipped: a
        start along the path), path_skipped_m (arc length not followed: the foot point's
        forward steps beyond PATH_SKIP_STEP, and start_skipped_m when above
        end_tolerance, their union: a path skipped is not completed), projection_mismatch_max_m (largest |logged p_DC − exact p_DC|: how far
        the controller's own projection was off), converge_threshold_m,
        stopping_distance_m, samples. ``reasons`` maps every key whose value is None
        (and path_completed when False) to a sentence saying why.

    Raises:
        ValueError: a malformed log (see ValidateLog) or a bad parameter.
    """
    for name, value, smallest in (("stopping_distance", stopping_distance, ">= 0"),
                                  ("end_tolerance", end_tolerance, ">= 0"),
                                  ("end_position_tolerance", end_position_tolerance,
                                   "> 0"),
                                  ("converge_threshold", converge_threshold, "> 0"),
                                  ("stopped_speed", stopped_speed, "> 0")):
        if not (np.isfinite(value) and (value > 0 or (value == 0 and smallest == ">= 0"))):
            raise ValueError(
                f"ComputeMetrics: {name} must be a finite number {smallest}, got {value!r}")
    signals = TrackingSignals(log, path)
    t = np.asarray(log.t, dtype=float)
    count = len(t)
    metrics = {}
    reasons = {}

    def Put(key, value, reason=None):
        """Stores value, or None and the reason when it is None / not finite."""
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            metrics[key] = None
            reasons[key] = reason or "not finite"
        else:
            metrics[key] = value

    # --- the path and the run -----------------------------------------------------------
    metrics["speed_target_mps"] = float(path.speed)
    metrics["duration_s"] = float(path.duration)
    metrics["path_length_m"] = float(path.length)
    smoothing = getattr(path, "smoothing", None)
    if smoothing is not None:
        # With path.smoothing the path is not through the control points: how far from them.
        metrics["path_smoothing_m"] = smoothing.length
        metrics["path_smoothing_deviation_rms_m"] = smoothing.deviation_rms
        metrics["path_smoothing_deviation_max_m"] = smoothing.deviation_max
    metrics["run_duration_s"] = float(t[-1] - t[0])
    metrics["samples"] = int(count)
    metrics["converge_threshold_m"] = float(converge_threshold)
    metrics["stopping_distance_m"] = float(stopping_distance)

    # --- windows ------------------------------------------------------------------------
    windows = FindWindows(signals, t, stopping_distance=stopping_distance,
                          converge_threshold=converge_threshold,
                          stopping_speed=stopping_speed, speed_command=log.speed_command,
                          ramp_out_lead=ramp_out_lead)
    ramp_out_index, converged_index = windows.ramp_out_index, windows.converged_index
    steady_reason = windows.reason
    if ramp_out_index < count:
        Put("ramp_out_start_s", float(t[ramp_out_index]))
    elif np.any(np.asarray(signals.remaining) <= stopping_distance):
        # Within the stopping distance (from v, the asked speed) but no stop seen: a
        # speed plan or cap held the command below the stop's curve all along (the helix
        # asked at 1 m/s: 1.58 m of stop on a 0.252 m path, "never came within" it).
        Put("ramp_out_start_s", None, "the commanded speed never came up to the stop's "
            f"speed curve (the stopping distance {stopping_distance:g} m at "
            f"{path.speed:g} m/s asked is more than was left of the path), so no "
            "ramp-out could be told apart from the ramp from rest")
    else:
        Put("ramp_out_start_s", None, "the foot point never came within the stopping "
            f"distance {stopping_distance:g} m of the path end")
    if converged_index is None:
        Put("converged_at_s", None, steady_reason)
        Put("convergence_time_s", None, steady_reason)
        Put("steady_window_s", None, steady_reason)
    else:
        Put("converged_at_s", float(t[converged_index]))
        Put("convergence_time_s", float(t[converged_index] - t[0]))
        end_time = t[ramp_out_index] if ramp_out_index < count else t[-1]
        Put("steady_window_s", [float(t[windows.steady.start]), float(end_time)])
    steady = windows.steady

    # --- steady-window metrics ----------------------------------------------------------
    cross_track = signals.cross_track[steady]
    speed = signals.speed[steady]
    # Means over time, not over samples: an EGM log's samples are uneven (a run slowed
    # by its holds read as 4 % faster than asked, new-user audit).
    weight = signals.weight[steady]
    errors = np.asarray(log.errors, dtype=float)[steady]
    Put("cross_track_rms_m", _Reduce(lambda x: math.sqrt(np.mean(x * x)), cross_track),
        steady_reason)
    Put("cross_track_max_m", _Reduce(np.max, cross_track), steady_reason)
    Put("speed_mean_mps", _Reduce(lambda x: _WeightedMean(x, weight), speed), steady_reason)
    Put("speed_std_mps", _Reduce(lambda x: math.sqrt(_WeightedMean(
        (x - _WeightedMean(x, weight)) ** 2, weight)), speed), steady_reason)
    Put("speed_max_mps", _Reduce(np.max, speed), steady_reason)
    # Where the speed plan lowers the speed the commanded speed is the plan's: the share
    # of the steady window whose measured speed is within 1 % of v of the command (the
    # tool is as fast as the plan allows, not slower), the command taken
    # command_latency earlier (the station executes it that much later).
    commanded = np.interp(t - command_latency, t,
                          np.asarray(log.speed_command, dtype=float).ravel())[steady]
    Put("speed_on_command_fraction",
        _Reduce(lambda x: _WeightedMean((x <= 0.01 * path.speed).astype(float), weight),
                np.abs(speed - commanded)), steady_reason)
    direction_reason = steady_reason or "the logged direction error is NaN over the window"
    Put("orientation_error_max_rad",
        _Reduce(np.nanmax, np.abs(errors[:, DIRECTION_ERROR_COLUMN])), direction_reason)
    roll_reason = steady_reason or "the logged roll error is NaN over the window"
    Put("roll_error_max_rad", _Reduce(np.nanmax, np.abs(errors[:, ROLL_ERROR_COLUMN])),
        roll_reason)
    if not (np.isfinite(settle_time) and settle_time >= 0):
        raise ValueError(f"ComputeMetrics: settle_time must be >= 0, got {settle_time!r}")
    metrics["settle_time_s"] = float(settle_time)
    if converged_index is not None:
        # A run that started on the path and stayed on it has no approach to settle
        # from: it tracks from the start of the steady window.
        on_path_throughout = converged_index == 0
        # Inside the steady window always: a ramp-in that ends after the settle time
        # put the ramp's samples in the tracking window.
        tracking_start = (t[steady.start] if on_path_throughout
                          else max(t[converged_index] + settle_time, t[steady.start]))
        tracking = np.flatnonzero((t >= tracking_start) & (np.arange(count) < steady.stop))
    else:
        tracking = np.zeros(0, dtype=int)
    tracking_reason = steady_reason or (
        "the steady window is shorter than the settle time" if len(tracking) == 0 else None)
    Put("tracking_cross_track_rms_m",
        _Reduce(lambda x: math.sqrt(np.mean(x * x)), signals.cross_track[tracking]),
        tracking_reason)
    Put("tracking_cross_track_max_m", _Reduce(np.max, signals.cross_track[tracking]),
        tracking_reason)
    # From the first arrival, not from converged_at_s (after the last time the tool
    # left the threshold, so at most the threshold itself before the ramp-out, whatever
    # a push did: new-user audit, 0.4988 mm said after a 49.6 mm excursion).
    # The samples within the threshold: the first is the arrival.
    arrived = np.flatnonzero(signals.cross_track <= converge_threshold)
    Put("cross_track_max_overall_m",
        float(np.max(signals.cross_track[arrived[0]:])) if len(arrived) else None,
        None if len(arrived) else (
            f"the tool never converged: its cross-track error never came down to "
            f"{converge_threshold:g} m"))
    Put("speed_max_overall_mps", float(np.max(signals.speed)))
    if excursion_dwell is None:
        excursion_dwell = settle_time / SETTLE_TIME_CONSTANTS
    if not (math.isfinite(excursion_dwell) and excursion_dwell >= 0):
        raise ValueError(
            f"ComputeMetrics: excursion_dwell must be >= 0, got {excursion_dwell!r}")
    _Excursions(metrics, reasons, t, signals.cross_track, converge_threshold,
                excursion_dwell)

    # --- approach: overshoot and arrival ------------------------------------------------
    initial_offset = signals.offset[0]
    # A start ahead along the path: the logged p_DC(0) is from a foot point still
    # sliding to the tool (StartSkipped), partly along the path (QA6: 12 mm said for a
    # tool 0.45 mm from it); the offset is then the tool's from where the foot point
    # comes to rest.
    slid = SlidStartFootPoint(path, log)
    logged_start = float(np.ravel(np.asarray(log.sbar_c, dtype=float))[0])
    start_offset = StartOffset(path, log, slid)
    if (math.isfinite(logged_start)
            and abs(slid - logged_start) * path.speed > end_tolerance):
        initial_offset = start_offset
    initial_distance = float(np.linalg.norm(initial_offset))
    metrics["initial_offset_m"] = initial_distance
    start_sbar = slid if initial_offset is start_offset else float(signals.sbar[0])
    if initial_distance <= converge_threshold:
        # A start already on the path (within the threshold): p_DC(0) is then the start
        # pose's rounding (µm), its direction arbitrary, and the "far side" would only
        # measure tracking noise. So there is no approach, and no overshoot.
        metrics["overshoot_m"] = 0.0
    else:
        # The far side is where p_DC points against the start's direction carried
        # along the path (CarriedDirections: u0 on a straight stretch, the radial
        # direction it started in on a circle or a helix); only before the ramp-out,
        # where a stop at the path end could swing p_DC anywhere.
        end = max(ramp_out_index, 1)
        # ... and only the approach's: up to the first time the tool leaves the path
        # again more than settle_time after it first came onto it (a push mid-path is
        # an excursion, not an overshoot of the approach; settle_time 0: no such end).
        if len(arrived) and settle_time > 0:
            later = np.flatnonzero((signals.cross_track > converge_threshold)
                                   & (t > t[arrived[0]] + settle_time)
                                   & (np.arange(count) > arrived[0]))
            if len(later):
                end = max(1, min(end, int(later[0])))
        if disturbed_at is not None:
            end = max(1, min(end, int(np.searchsorted(t, disturbed_at))))
        carried = CarriedDirections(path, start_sbar, initial_offset / initial_distance,
                                    signals.sbar[:end])
        crossed = -np.sum(signals.offset[:end] * carried, axis=1)
        metrics["overshoot_m"] = max(0.0, float(np.max(crossed)))
    if initial_distance <= converge_threshold:
        Put("arrival_normal_speed_mps", None,
            f"the run started on the path (initial offset {initial_distance:.6g} m <= "
            f"{converge_threshold:g} m): no arrival")
    else:
        if len(arrived):
            # Towards the path as it is there: along −p_DC/|p_DC| at the arrival sample
            # (on a curve the start's direction u0 has turned by then, and the velocity
            # along u0 is mostly along the path: QA8's circle 29 mm/s for 1 mm/s).
            k = int(arrived[0])
            offset = signals.offset[k]
            distance = float(np.linalg.norm(offset))
            towards = (offset / distance if distance > _DIRECTION_FLOOR else
                       CarriedDirections(path, start_sbar, initial_offset / initial_distance,
                                         signals.sbar[k:k + 1])[0])
            Put("arrival_normal_speed_mps", float(-signals.velocity[k] @ towards))
        else:
            Put("arrival_normal_speed_mps", None,
                f"the cross-track error never came down to {converge_threshold:g} m")
    Put("approach_length_m", *_ApproachLength(path, signals, start_sbar, arrived,
                                              initial_distance, converge_threshold))

    # --- the end of the run -------------------------------------------------------------
    metrics["final_position_error_m"] = float(
        np.linalg.norm(np.asarray(log.p_WE[-1], dtype=float) - path.position(path.duration)))
    final_remaining = float(signals.remaining[-1])
    final_speed = float(signals.speed[-1])
    # The window's samples (the whole log when shorter).
    first = max(0, int(np.searchsorted(t, t[-1] - FINAL_SPEED_WINDOW, side="left")))
    vibration = 0.0
    if count - first >= 3 and t[-1] > t[first]:
        # The window's least-squares line: its slope is how fast the TCP goes on, what
        # it does about the line how it vibrates. A servo that rings at rest (±0.005 deg
        # at 23 Hz, 0.09 mm at the tool) read 1.8 mm/s as its farthest excursion over
        # the window and was "still moving"; its line's slope is 0.15 mm/s.
        p_WE = np.asarray(log.p_WE, dtype=float)[first:]
        tau = t[first:] - np.mean(t[first:])
        centred = p_WE - np.mean(p_WE, axis=0)
        slope = (tau @ centred) / (tau @ tau)
        final_speed = min(final_speed, float(np.linalg.norm(slope)))
        vibration = float(np.max(np.linalg.norm(centred - np.outer(tau, slope), axis=1)))
    elif count > 1 and t[-1] > t[first]:
        p_WE = np.asarray(log.p_WE, dtype=float)
        excursion = float(np.max(np.linalg.norm(p_WE[first:] - p_WE[-1], axis=1)))
        final_speed = min(final_speed, excursion / (t[-1] - t[first]))
    metrics["final_vibration_m"] = vibration
    finished = bool(np.ravel(log.finished)[-1] > 0.5)
    metrics["final_remaining_m"] = final_remaining
    metrics["final_speed_mps"] = final_speed
    metrics["finished"] = finished
    missing = []
    if final_remaining > end_tolerance:
        missing.append(f"the foot point stopped {final_remaining:.6g} m before the path "
                       f"end (tolerance {end_tolerance:g} m)")
    if metrics["final_position_error_m"] > end_position_tolerance:
        missing.append(f"the tool stopped {metrics['final_position_error_m']:.6g} m from "
                       f"the path's end point (tolerance {end_position_tolerance:g} m)")
    if final_speed >= stopped_speed:
        missing.append(f"the TCP still moved at {final_speed:.6g} m/s at the end (the "
                       f"last sample's speed, or its least-squares line's over the last "
                       f"{FINAL_SPEED_WINDOW:g} s if slower; stopped below "
                       f"{stopped_speed:g} m/s)")
    if vibration > end_position_tolerance:
        missing.append(f"the TCP vibrated {vibration:.6g} m about where it stood over the "
                       f"last {FINAL_SPEED_WINDOW:g} s (tolerance {end_position_tolerance:g} "
                       "m)")
    if not finished:
        missing.append("the controller never raised its finished flag")
    # A path is completed only if it was followed all along: a foot point that jumped
    # forward (a start or a push farther than the re-acquire distance onto another pass
    # of a raster) left the path in between undone however the run ended.
    # The run's own foot point (logged s̄_c): what the controller followed.
    arc = np.ravel(np.asarray(log.sbar_c, dtype=float)) * path.speed
    steps = np.diff(arc)
    jumps = np.flatnonzero(steps > PATH_SKIP_STEP)
    # A tool that starts beside the path ahead of its start: its foot point slides to it
    # a window (at most 4 mm) a tick, no step a jump, and the path behind it is never
    # followed. As at the end, a start within end_tolerance of the path's counts as on
    # it, and so does one more off the path than along it (StartSkipCounts).
    start_skipped = StartSkipped(path, log, slid)
    metrics["start_skipped_m"] = start_skipped
    skipped = [(arc[k], arc[k + 1]) for k in jumps]
    start_counts = StartSkipCounts(start_skipped, float(np.linalg.norm(start_offset)),
                                   end_tolerance, length=OpenLength(path))
    if start_counts:
        skipped.append((0.0, start_skipped))
        where = ("at or past the path's end: none of it was followed"
                 if StartAtPathEnd(start_skipped, OpenLength(path), end_tolerance)
                 else "beside the path ahead of its start")
        missing.append(
            f"the tool started {start_skipped * 1e3:.1f} mm along the path (its foot "
            f"point at the start, s̄ = {start_skipped / path.speed:.3f} s): the first "
            f"{start_skipped * 1e3:.1f} mm of path were not followed (the start pose, "
            f"start_offset or initial_joints, put the tool {where})")
    metrics["path_skipped_m"] = _UnionLength(skipped)
    # Jumps inside the skipped start are the start's (a re-acquire at the first tick).
    jumps = [k for k in jumps if not start_counts or arc[k + 1] > start_skipped]
    if jumps:
        first = int(jumps[0])
        missing.append(
            f"the foot point jumped {len(jumps)} time(s) along the path, first from "
            f"{arc[first] * 1e3:.1f} to {arc[first + 1] * 1e3:.1f} mm at t = "
            f"{t[first + 1]:.3f} s (the tool re-acquired the path elsewhere): "
            f"{float(steps[jumps].sum()) * 1e3:.1f} mm of path were not followed")
    metrics["path_completed"] = not missing
    if missing:
        reasons["path_completed"] = "; ".join(missing)

    # --- differential IK, limits, timing ------------------------------------------------
    alpha = np.asarray(log.alpha, dtype=float).ravel()
    status = np.asarray(log.ik_status, dtype=float).ravel()
    # While the station holds the arm (the EGM supervisor, a stall) the diff IK does not
    # solve and logs α = 0; that is counted in station_hold_ticks, not here.
    held = status == DifferentialIKStatus.kHeldByStation
    solved = ~held
    Put("ik_alpha_min", _Reduce(np.nanmin, alpha[solved]),
        "alpha is NaN at every sample" if np.any(solved)
        else "the station held the arm at every sample")
    # Ticks whose diff IK solve failed (status other than solved or stuck): the command
    # braked instead of following the twist.
    followed = np.isin(status, (DifferentialIKStatus.kSolutionFound,
                                DifferentialIKStatus.kStuck))
    metrics["ik_failed_ticks"] = int(np.count_nonzero(~followed & ~held))
    # How much of the motion the diff IK ran at (nearly) the asked twist: the share of
    # the solved ticks of the steady window with α ≥ 0.95 (DESIGN.md §6's production
    # bound: on ≥ 99 % of them).
    steady_alpha = alpha[steady][solved[steady]]
    Put("ik_alpha_095_fraction",
        _Reduce(lambda x: float(np.mean(x >= 0.95)), steady_alpha[np.isfinite(steady_alpha)]),
        steady_reason or "no solved tick in the steady window")
    # Each joint's travel over the run, max − min (the wrist's turn at U-turns: 193° of
    # joint 6 on the blade raster with travel tool_axis).
    q = np.asarray(log.q, dtype=float).reshape(count, -1)
    metrics["joint_range_rad"] = [float(x) for x in (q.max(axis=0) - q.min(axis=0))]
    metrics["station_hold_ticks"] = int(np.count_nonzero(held))
    limit_status = np.asarray(log.limit_status).reshape(count, -1)
    metrics["limit_events"] = int(np.count_nonzero(np.any(limit_status != 0, axis=1)))
    tick = np.asarray(log.tick_compute_s, dtype=float).ravel()
    tick_reason = "no control tick was timed (tick_compute_s is empty)"
    Put("tick_compute_p50_s", _Reduce(lambda x: float(np.percentile(x, 50)), tick), tick_reason)
    Put("tick_compute_p99_s", _Reduce(lambda x: float(np.percentile(x, 99)), tick), tick_reason)
    if log.wall_s > 0 and np.isfinite(log.wall_s):
        Put("realtime_factor", float(log.simulated_s) / float(log.wall_s))
    else:
        Put("realtime_factor", None, f"wall_s = {log.wall_s!r} is not a positive time")
    logged_offset = np.asarray(log.p_DC_W, dtype=float)
    mismatch = np.linalg.norm(logged_offset - signals.offset, axis=1)
    Put("projection_mismatch_max_m", _Reduce(np.nanmax, mismatch),
        "the logged p_DC_W is NaN at every sample")

    metrics["reasons"] = reasons
    return metrics


# The keys DESIGN.md §6 makes every metrics.json carry.
CONTRACT_KEYS = ("cross_track_rms_m", "cross_track_max_m", "speed_mean_mps",
                 "speed_std_mps", "speed_max_mps", "speed_target_mps", "overshoot_m",
                 "converged_at_s", "path_completed", "final_position_error_m",
                 "orientation_error_max_rad", "ik_alpha_min", "tick_compute_p50_s",
                 "tick_compute_p99_s", "realtime_factor")


def MetricsWithoutPath(samples: int, why: str) -> dict:
    """The metrics of a run that stopped before its path: every contract key, None
    (path_completed False), ``reasons`` saying ``why`` of each, as ComputeMetrics's
    dict is shaped (a Ctrl-C in the move to the start wrote ``reasons`` as a list and
    left the keys out: new-user audit)."""
    metrics = {key: None for key in CONTRACT_KEYS}
    metrics["path_completed"] = False
    metrics["samples"] = int(samples)
    metrics["reasons"] = {key: why for key in CONTRACT_KEYS}
    return metrics


def WriteMetrics(metrics: dict, filename) -> Path:
    """Writes metrics as JSON (sorted keys, indent 2); NaN/inf are refused."""
    filename = Path(filename)
    with open(filename, "w", encoding="utf-8") as file:
        json.dump(metrics, file, sort_keys=True, indent=2, allow_nan=False)
        file.write("\n")
    return filename


def LogColumns(log: RunLog) -> list[str]:
    """CSV column names of a log: SIGNALS names, vectors as name_0, name_1, ...

    A signal one column wide keeps its bare name, as in the CSV RunRecorder streams
    during a run, so both files have the same header.
    """
    names = []
    for name in SIGNALS:
        width = _Flatten(log, name).shape[1]
        names += [name] if width == 1 else [f"{name}_{i}" for i in range(width)]
    return names


def WriteLogCsv(log: RunLog, filename) -> Path:
    """Writes one row per sample with a header line (LogColumns), for a spreadsheet."""
    count = ValidateLog(log)
    table = np.hstack([_Flatten(log, name) for name in SIGNALS])
    filename = Path(filename)
    with open(filename, "w", newline="", encoding="utf-8") as file:
        writer = csv.writer(file)
        writer.writerow(LogColumns(log))
        for row in range(count):
            # repr of a float is the shortest string that reads back to the same value.
            writer.writerow([repr(float(x)) for x in table[row]])
    return filename


def CarriedDirections(path, start_sbar: float, start_direction, sbar) -> np.ndarray:
    """The start's offset direction carried along the path to each s̄, W, (K, 3) unit.

    The path's own frame at s̄: its unit tangent x, its normal z (DesiredPath.normal)
    and y = z × x. ``start_direction`` (the tool's offset from its foot point at
    ``start_sbar``) is taken across the path there, as components (a, b) along (z, y),
    and the same components are read at each s̄: a z(s̄) + b y(s̄). On a straight stretch
    whose normal does not turn it is the start's direction itself; on a circle or a
    helix (the default normal, Z minus its tangent part) the radial direction the tool
    started in stays radial, as does a direction along a scan's surface normals."""
    sbar = np.atleast_1d(np.asarray(sbar, dtype=float))
    every = np.concatenate([[float(start_sbar)], sbar])
    tangent = np.asarray(path.velocity(every), dtype=float).reshape(-1, 3)
    tangent = tangent / np.linalg.norm(tangent, axis=1)[:, None]
    normal = np.asarray(path.normal(every), dtype=float).reshape(-1, 3)
    side = np.cross(normal, tangent)
    direction = np.asarray(start_direction, dtype=float)
    a, b = float(direction @ normal[0]), float(direction @ side[0])
    length = math.hypot(a, b)
    if length == 0.0:  # along the tangent: no side to carry
        return np.zeros((len(sbar), 3))
    a, b = a / length, b / length
    return a * normal[1:] + b * side[1:]


def StartSkipCounts(along: float, off_path: float,
                    tolerance: float = DEFAULT_END_TOLERANCE, *,
                    length: float | None = None) -> bool:
    """Whether a start whose foot point lies ``along`` m along the path, the tool
    ``off_path`` m from the path there, skips that stretch: beyond ``tolerance``, and
    more along the path than off it, or (``length``: an open path's length) with the foot
    point at the path's end, whatever the distance: the tool then goes straight to the
    end, and none of the path is followed (a 30 mm line started 70 mm past its end was
    "path completed", 10 mm past it not). A tool started beside the path converges
    over the first stretch too, unsanded, and a start 10 mm off a path whose start leans
    20° from the offset's normal lies 3.4 mm along it (QA7: the README's own --start-offset 0
    0.01 0 on a scan not along X, called not completed); a start mostly along the path
    (QA6: 20 mm along, 0.45 mm off) skips what lies before it. The plan warns by the
    same rule (planning.tool_side_check.WarnStartAlongPath)."""
    return along > tolerance and (along > off_path
                                  or StartAtPathEnd(along, length, tolerance))


def _ApproachLength(path, signals: TrackingSignals, start_sbar: float, arrived,
                    initial_distance: float, threshold: float):
    """(value, reason) of approach_length_m: the arc length from the start's foot point
    to the foot point where the tool first came within ``threshold`` of the path (the
    first of the samples ``arrived``), m.
    That stretch was followed off the path, beside it (a short path asked fast can be
    all approach: the helix at 1 m/s reached its end 1.7 mm off it, "completed")."""
    if initial_distance <= threshold:
        return 0.0, None
    if not len(arrived):
        return None, f"the cross-track error never came down to {threshold:g} m"
    along = float(signals.sbar[int(arrived[0])]) - float(start_sbar)
    if path.closed:
        # Within one lap (the projection's s̄ wraps there).
        along %= path.duration
    return max(0.0, along * path.speed), None


def OpenLength(path) -> float | None:
    """The path's length, m, or None for a closed one (it has no end to start past)."""
    return None if path.closed else path.length


def StartAtPathEnd(along: float, length: float | None, tolerance: float) -> bool:
    """Whether a start's foot point ``along`` m along an open path of ``length`` m
    (OpenLength; None: closed) lies at its end, within ``tolerance``."""
    return length is not None and along >= length - tolerance


def StartOffset(path, log, slid: float) -> np.ndarray:
    """The tool's first position from where its foot point comes to rest, s̄ = ``slid``
    (SlidStartFootPoint), W, m."""
    return (np.asarray(log.p_WE, dtype=float)[0]
            - np.asarray(path.position(slid), dtype=float))


def SlidStartFootPoint(path, log) -> float:
    """s̄ where the run's projection, started at s̄ = 0, comes to rest for the tool's
    first position (path.projection.StartFootPoint, at the log's tick)."""
    t = np.ravel(np.asarray(log.t, dtype=float))
    period = float(t[1] - t[0]) if len(t) > 1 and t[1] > t[0] else DEFAULT_PERIOD
    return StartFootPoint(path, np.asarray(log.p_WE, dtype=float)[0], period)


def StartSkipped(path, log, slid: float | None = None) -> float:
    """Arc length from the path's start to the foot point of the tool's first position,
    m: where a projection started at s̄ = 0 comes to rest (StartFootPoint), as the
    run's does (Projector.StartAtPathStart; a tool beside the path 20 mm
    along it is followed from there, and the 20 mm before it never are); or the logged
    s̄_c(0) when the run's foot point started beyond PATH_SKIP_STEP (a re-acquire before
    the first sample). 0 for a tool across the path from its start or behind it.
    ``slid``: SlidStartFootPoint, when the caller has it."""
    if slid is None:
        slid = SlidStartFootPoint(path, log)
    skipped = slid * path.speed
    logged = float(np.ravel(np.asarray(log.sbar_c, dtype=float))[0]) * path.speed
    if math.isfinite(logged) and logged > PATH_SKIP_STEP:
        skipped = max(skipped, logged)
    return float(skipped)


def _UnionLength(intervals) -> float:
    """Total length of the union of [a, b] intervals (a ≤ b), m."""
    total, reach = 0.0, -math.inf
    for low, high in sorted(intervals):
        if high > reach:
            total += high - max(low, reach)
            reach = high
    return float(total)


def _Flatten(log, name):
    value = np.asarray(getattr(log, name), dtype=float)
    return value.reshape(len(value), -1)


# The time over which the measured joints' speed is taken for JointSpeedExcess, s.
JOINT_SPEED_SPAN = 0.016


def JointSpeedExcess(log, velocity_limits, span: float | None = None) -> dict:
    """The measured joints' speeds against the model's limits: each joint's largest
    |v| (joint_speed_max_rad_s), the samples where any joint was faster than its limit
    (joint_speed_over_limit_samples) and the joint furthest over it with its speed
    (joint_speed_over_limit_joint, 1-based; None: none was). Nothing in the simulated
    plant caps a joint's speed: a push the servo cannot hold flung joint 5 at 1404 deg/s
    against its 320, and the run counted no limit event (new-user audit).

    With ``span`` (s), the speed is the chord of the readings ``log.q`` over ``span``
    of ``log.t`` about each sample (the one-cycle differences where the log is
    shorter): on the robot's clock a message counted as two cycles or none (a header.tm
    that jitters by 1.5 ms) read joint 4 at 95 deg/s for an arm at 24 (an independent
    robot side); over four cycles the count is right to a quarter of one."""
    if span is not None and len(getattr(log, "t", ())) > 2:
        v = _ChordSpeeds(np.asarray(log.t, dtype=float), np.asarray(log.q, dtype=float),
                         span)
    else:
        v = np.abs(np.asarray(log.v, dtype=float))
    limits = np.asarray(velocity_limits, dtype=float)
    if v.ndim != 2 or v.shape[1] != len(limits) or not len(v):
        return {}
    over = v > limits * (1 + 1e-6)
    peak = np.nanmax(v, axis=0)
    ratio = peak / limits
    worst = int(np.argmax(ratio))
    return {"joint_speed_max_rad_s": peak.tolist(),
            "joint_speed_over_limit_samples": int(np.count_nonzero(over.any(axis=1))),
            "joint_speed_over_limit_joint": worst + 1 if over.any() else None,
            "joint_speed_limit_rad_s": limits.tolist()}


def _ChordSpeeds(t, q, span: float) -> np.ndarray:
    """|q(t + span/2) - q(t - span/2)| / (their times apart) at each sample, the samples
    nearest those times within the log (at its ends, the span shrinks)."""
    lower = np.searchsorted(t, t - 0.5 * span, side="left")
    upper = np.searchsorted(t, t + 0.5 * span, side="right") - 1
    upper = np.maximum(upper, np.minimum(lower + 1, len(t) - 1))
    lower = np.minimum(lower, upper - 1)
    dt = t[upper] - t[lower]
    with np.errstate(invalid="ignore", divide="ignore"):
        speed = np.abs(q[upper] - q[lower]) / dt[:, None]
    speed[~(dt > 0)] = 0.0
    return speed


def _WeightedMean(values, weight) -> float:
    """The mean of ``values`` weighted by ``weight`` (TrackingSignals.weight)."""
    return float(np.sum(values * weight) / np.sum(weight))


def _Reduce(function, values):
    """function(values) as a float, or None for an empty (or all-NaN) array."""
    values = np.asarray(values, dtype=float)
    if values.size == 0 or np.all(np.isnan(values)):
        return None
    return float(function(values))


def _Reproject(log, path):
    """Exact foot points of the measured p_WE, each hinted by the previous foot point.

    Hinting sample k by the foot point of k − 1 keeps s̄ on the pass the tool is on
    (DESIGN.md §3) but costs one Python call per sample. Instead each chunk of samples is
    hinted by the last foot point of the chunk before, with the window (arc length, m)
    widened by the path the chunk spans at v: ds̄/dt ≈ 1 near the path, so every
    sample's own predecessor-hinted window lies inside the widened one. A chunk spans
    at most _PROJECTION_CHUNK samples and _CHUNK_PATH of path at v, so that the widened
    window stays short of a neighbouring pass at any speed. The first chunk takes the
    logged s̄_c(0) as hint (a global search if it is not finite).
    """
    t = np.asarray(log.t, dtype=float)
    p_WE = np.asarray(log.p_WE, dtype=float)
    sbar = np.empty(len(t))
    first = float(np.ravel(log.sbar_c)[0])
    hint = first if math.isfinite(first) else None
    hint_time = t[0]
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    chunk = _PROJECTION_CHUNK if step <= 0 else max(
        1, min(_PROJECTION_CHUNK, int(_CHUNK_PATH / (path.speed * step))))
    # The first samples one at a time, as the projector hints them: a run's projection
    # starts at s̄ = 0 (the logged s̄_c(0)) and slides along to a tool that starts on the
    # path ahead of its start (4 mm of window a tick); a chunk's one widened window would
    # hold the foot points short of it and count the slide as cross-track error.
    first_rows = min(len(t), _SAMPLE_BY_SAMPLE)
    # Never a global re-acquire once hinted, as the run's projector (Projector.
    # StartAtPathStart): a tool 10.5 mm beside a raster's start, or pushed 15 mm off,
    # would be projected onto another pass, with an invented overshoot and convergence.
    for k in range(first_rows):
        sbar[k] = path.project(p_WE[k], sbar_hint=hint,
                               reacquire_distance=math.inf if hint is not None else None).sbar
        hint, hint_time = float(sbar[k]), t[k]
    for start in range(first_rows, len(t), chunk):
        rows = slice(start, min(start + chunk, len(t)))
        window = WINDOW_MAXIMUM + path.speed * (t[rows.stop - 1] - hint_time)
        sbar[rows] = path.project(p_WE[rows], sbar_hint=hint, window=window,
                                  reacquire_distance=math.inf).sbar
        hint, hint_time = float(sbar[rows.stop - 1]), t[rows.stop - 1]
    foot = path.position(sbar)
    return sbar, foot, p_WE - foot
