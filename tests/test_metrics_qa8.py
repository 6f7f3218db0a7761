"""The approach metrics on curved paths and the excursions of one push (QA8 items 3, 8).

Synthetic logs with answers known by hand, no simulation. On a circle and a helix about
Z the tool is at P̄(s̄) + d(t)·r̂(s̄), r̂ the outward radial unit vector at the foot point
(horizontal and orthogonal to the tangent on both), s̄ = t: its exact foot point is P̄(s̄),
its cross-track error |d|, its velocity towards the path −d'(t) (the tangential part
v + d v/R is along the path), and d < 0 is a crossing to the path's far side by −d.
"""

import math

import numpy as np
import pytest

from drake_pathfollow.analysis.metrics import ComputeMetrics
from drake_pathfollow.analysis.run_log import RunLog
from drake_pathfollow.path import DesiredPath

SPEED = 0.02  # m/s
RADIUS = 0.05  # m
CENTER = np.array([0.4, 0.0, 0.3])
TICK = 0.004  # s
THRESHOLD = 0.5e-3  # m, the metrics' default


def _Curve(turns: float, pitch: float):
    """``turns`` of a circle (pitch 0) or a helix about Z through CENTER, as a DesiredPath."""
    angle = np.linspace(0.0, 2 * math.pi * turns, int(200 * turns) + 1)
    points = CENTER + np.c_[RADIUS * np.cos(angle), RADIUS * np.sin(angle),
                            pitch * angle / (2 * math.pi)]
    return DesiredPath.from_points(points, SPEED)


@pytest.fixture(scope="module", params=["circle", "helix"])
def curve(request):
    # Three quarters of a circle; one turn of a 20 mm pitch helix (QA8's helix).
    return _Curve(0.75, 0.0) if request.param == "circle" else _Curve(1.0, 0.02)


def _Radial(path, sbar):
    """The outward horizontal unit vector at P̄(s̄), orthogonal to the tangent there."""
    position = path.position(sbar)
    radial = position - CENTER
    radial[:, 2] = 0.0
    tangent = path.velocity(sbar)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    radial -= np.sum(radial * tangent, axis=1)[:, None] * tangent
    return radial / np.linalg.norm(radial, axis=1)[:, None]


def _Log(path, t, d, sbar=None):
    """A log whose tool is at P̄(s̄) + d·r̂(s̄) (s̄ = t unless given)."""
    t = np.asarray(t, dtype=float)
    sbar = np.minimum(t, path.duration) if sbar is None else np.asarray(sbar, dtype=float)
    d = np.broadcast_to(np.asarray(d, dtype=float), t.shape)
    offset = d[:, None] * _Radial(path, sbar)
    count = len(t)
    return RunLog(
        t=t, q=np.zeros((count, 6)), v=np.zeros((count, 6)),
        p_WE=path.position(sbar) + offset, R_WE=np.tile(np.eye(3), (count, 1, 1)),
        sbar_c=sbar.copy(), p_DC_W=offset, errors=np.zeros((count, 5)),
        speed_command=np.full(count, SPEED), V_WE_desired=np.zeros((count, 6)),
        alpha=np.ones(count), ik_status=np.zeros(count), q_command=np.zeros((count, 6)),
        v_command=np.zeros((count, 6)), limit_status=np.zeros((count, 6)),
        finished=np.zeros(count), tick_compute_s=np.full(10, 1e-3),
        simulated_s=float(t[-1]), wall_s=float(t[-1]))


def test_an_approach_from_outside_that_never_crosses_has_no_overshoot(curve):
    # d(t) = d0 e^{−λt} from 10 mm outside: the tool never crosses the path. The start's
    # direction u0 has turned by ω t (ω = v/R = 0.4 rad/s on the circle) by the time the
    # tool is within 1 mm, past 90° from 3.9 s: along the fixed u0 a tool still outside
    # read as beyond the path (QA8: 0.19 mm on a scan, 0.05 mm on a circle).
    d0, rate = 10e-3, 0.5
    t = np.arange(0, int(curve.duration / TICK) + 1) * TICK
    metrics = ComputeMetrics(_Log(curve, t, d0 * np.exp(-rate * t)), curve,
                             stopping_distance=0.0)
    assert metrics["initial_offset_m"] == pytest.approx(d0, abs=1e-9)
    assert metrics["overshoot_m"] == pytest.approx(0.0, abs=1e-9)
    # Towards the path at the arrival sample: λ d with d in (thr e^{−λh}, thr], times the
    # central difference's sinh(λh)/(λh) and cos(ωh) (1 − 1e-6): the radial speed built
    # in, not the ~20 mm/s along the path the fixed u0 picks up there (QA8: 29.3 mm/s
    # reported for 1.03 mm/s on a circle).
    arrival = metrics["arrival_normal_speed_mps"]
    assert rate * THRESHOLD * math.exp(-rate * TICK) * (1 - 1e-5) <= arrival
    assert arrival <= rate * THRESHOLD * (1 + (rate * TICK) ** 2 / 6 * 1.01)


def test_an_approach_that_crosses_the_path_overshoots_by_the_crossing(curve):
    # The step response of a second-order system, d(t) = d0 e^{−ζωt}(cos ω_d t +
    # ζω/ω_d sin ω_d t): it crosses to the inside (d < 0), first and farthest by
    # d0 exp(−πζ/√(1−ζ²)) at t = π/ω_d = 1.8 s, when the path has turned 0.73 rad from
    # the start's direction (along the fixed u0 the crossing read 0.75 of itself).
    d0, zeta, omega = 10e-3, 0.5, 2.0
    omega_d = omega * math.sqrt(1 - zeta ** 2)
    t = np.arange(0, int(6.0 / TICK) + 1) * TICK
    d = d0 * np.exp(-zeta * omega * t) * (np.cos(omega_d * t)
                                          + zeta * omega / omega_d * np.sin(omega_d * t))
    metrics = ComputeMetrics(_Log(curve, t, d), curve, stopping_distance=0.0)
    crossing = d0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))
    # Sampling the peak misses by at most |d''| (h/2)² / 2 ≤ d0 ω² h² / 8; the exact
    # projection is good to ~1e-9 m.
    assert metrics["overshoot_m"] == pytest.approx(
        crossing, abs=d0 * omega ** 2 * TICK ** 2 / 8 + 1e-8)
    # The arrival is the first sample within the threshold, on the way in: d' there is
    # the formula's, d'(t) = −d0 ω²/ω_d e^{−ζωt} sin ω_d t.
    arrived = int(np.flatnonzero(np.abs(d) <= THRESHOLD)[0])
    speed = d0 * omega ** 2 / omega_d * math.exp(-zeta * omega * t[arrived]) * math.sin(
        omega_d * t[arrived])
    # Central differences of a smooth d: error ~|d'''| h² / 6 (here < 1e-6 m/s).
    assert metrics["arrival_normal_speed_mps"] == pytest.approx(speed, abs=1e-6)


def _LineLog(t, offset):
    """A log on a straight path along +X_W, the tool offset·Z_W off it at s̄ = t."""
    points = np.array([0.4, -0.15, 0.3]) + np.linspace(0.0, 0.3, 7)[:, None] * [1, 0, 0]
    line = DesiredPath.from_points(points, 0.05)
    sbar = np.minimum(t, line.duration)
    p_WE = line.position(sbar) + np.asarray(offset)[:, None] * [0.0, 0.0, 1.0]
    count = len(t)
    finished = (sbar >= line.duration).astype(float)
    log = RunLog(
        t=t, q=np.zeros((count, 6)), v=np.zeros((count, 6)), p_WE=p_WE,
        R_WE=np.tile(np.eye(3), (count, 1, 1)), sbar_c=sbar.copy(),
        p_DC_W=p_WE - line.position(sbar), errors=np.zeros((count, 5)),
        speed_command=np.full(count, 0.05), V_WE_desired=np.zeros((count, 6)),
        alpha=np.ones(count), ik_status=np.zeros(count), q_command=np.zeros((count, 6)),
        v_command=np.zeros((count, 6)), limit_status=np.zeros((count, 6)),
        finished=finished, tick_compute_s=np.full(10, 1e-3), simulated_s=float(t[-1]),
        wall_s=float(t[-1]))
    return log, line


def test_one_push_that_swings_through_the_band_for_16_ms_is_one_excursion():
    # QA8's 20 N push: on the path, out to 36 mm at t = 2 s, swung back through the path
    # (|p_DC| down to 0.18 mm, below half the band) for 16 ms from 2.3 s, out again
    # (1 mm) and back to stay at 3.3 s. settle_time 1.5 s (3/|β_s| at β_s = −2): an
    # excursion ends once the tool stays inside one time constant, 0.5 s.
    t = np.arange(0, 1501) * TICK
    offset = np.zeros(len(t))
    offset[(t >= 2.0 - 1e-9) & (t < 2.3 - 1e-9)] = 36e-3
    offset[(t >= 2.3 - 1e-9) & (t < 2.316 - 1e-9)] = -0.18e-3
    offset[(t >= 2.316 - 1e-9) & (t < 3.3 - 1e-9)] = 1e-3
    log, line = _LineLog(t, offset)
    metrics = ComputeMetrics(log, line, stopping_distance=0.02, settle_time=1.5)
    assert metrics["excursions"] == 1
    assert metrics["excursion_max_m"] == pytest.approx(36e-3, abs=1e-9)
    # From the last sample on the path (2 s − TICK) to the first back to stay (3.3 s).
    assert metrics["recovery_time_max_s"] == pytest.approx(1.3 + TICK, abs=1e-9)
    # Every stretch outside its own excursion with no dwell (the count before QA8).
    apart = ComputeMetrics(log, line, stopping_distance=0.02, settle_time=1.5,
                           excursion_dwell=0.0)
    assert apart["excursions"] == 2
    assert apart["recovery_time_max_s"] == pytest.approx(3.3 - 2.316 + TICK, abs=1e-9)


def test_two_pushes_a_second_apart_stay_two_excursions():
    # tests/test_push_disturbance.py's two pushes, 1 s apart: 0.856 s on the path between
    # them, more than the 0.5 s dwell; and a return 0.2 s before the end of the log
    # (shorter than the dwell, but nothing follows it) is a return.
    t = np.arange(0, 1501) * TICK
    offset = np.zeros(len(t))
    offset[(t >= 1.0 - 1e-9) & (t < 1.144 - 1e-9)] = 1.6e-3
    offset[(t >= 2.0 - 1e-9) & (t < 2.152 - 1e-9)] = -1.7e-3
    offset[(t >= 5.0 - 1e-9) & (t < 5.8 - 1e-9)] = 0.8e-3
    log, line = _LineLog(t, offset)
    metrics = ComputeMetrics(log, line, stopping_distance=0.02, settle_time=1.5)
    assert metrics["excursions"] == 3
    assert metrics["excursion_max_m"] == pytest.approx(1.7e-3, abs=1e-9)
    assert metrics["recovery_time_max_s"] == pytest.approx(0.8 + TICK, abs=1e-9)


def test_the_excursion_dwell_must_be_a_time():
    t = np.arange(0, 101) * TICK
    log, line = _LineLog(t, np.zeros(len(t)))
    with pytest.raises(ValueError, match="excursion_dwell must be >= 0"):
        ComputeMetrics(log, line, stopping_distance=0.0, excursion_dwell=-1.0)
