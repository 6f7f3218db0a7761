"""path.smoothing: measured control points averaged over a length before the path is built
through them (drake_pathfollow.path.smoothing), against analytic curves.

The bounds are a least-squares spline's: on a clean curve the cubic spline's
approximation error, (5/384) h⁴ max|p''''| for knots h apart; on noise of σ per
coordinate, fitted values whose mean square in the two directions across the curve is
2σ² q/n for q coefficients fitted to n points (the trace of the fit's hat matrix is q).
"""

import math

import numpy as np
import pytest

from drake_pathfollow.cli import main as CliMain
from drake_pathfollow.path import DesiredPath, SavePoints
from drake_pathfollow.path.smoothing import SmoothPoints
from drake_pathfollow.planning.scenario_path import MakeDesiredPath
from drake_pathfollow.scenario import LoadScenario, ScenarioError

# A sampled rms of the fit's error spreads by about 1/sqrt(2q) (q ≈ 20 here: 16 %) about
# its expectation; 1.5 is three such spreads.
SPREAD = 1.5
SIGMA = 10e-6


def Sine(n):
    """(N, 3) points of y = -0.05 + 0.02 sin(π (x - 0.32) / 0.08), 80 mm along x, in reach
    of the IRB 120."""
    x = np.linspace(0.32, 0.40, n)
    return np.column_stack([x, -0.05 + 0.02 * np.sin((x - 0.32) / 0.08 * np.pi),
                            np.full_like(x, 0.12)])


def SineDistance(points):
    """Each point's distance from the sine (its offset across the curve in the plane,
    to first order, and out of it)."""
    x = points[:, 0]
    phase = (x - 0.32) / 0.08 * np.pi
    across = (points[:, 1] - (-0.05 + 0.02 * np.sin(phase))) / np.sqrt(
        1 + (0.02 * np.pi / 0.08 * np.cos(phase)) ** 2)
    return np.hypot(across, points[:, 2] - 0.12)


def Coefficients(points, length, closed=False):
    """q, the coefficients SmoothPoints fits: the knot intervals over the chord length,
    plus the degree's 3 unless periodic."""
    total = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
    intervals = math.ceil(total / length)
    return intervals if closed else intervals + 3


def Rms(values):
    return float(np.sqrt(np.mean(np.square(values))))


def test_a_clean_helix_keeps_its_shape_within_the_cubic_splines_error_bound():
    radius, rise = 0.05, 0.01  # rise per radian
    rho = math.hypot(radius, rise)
    s = np.arange(0.0, 0.15, 0.5e-3)  # arc length, 0.5 mm apart
    angle = s / rho
    helix = np.column_stack([radius * np.cos(angle), radius * np.sin(angle), rise * angle])
    length = 5e-3
    smoothed, _, report = SmoothPoints(helix, None, length, closed=False)
    # Distance from the helix: radial, and along its axis at the point's own angle.
    theta = np.unwrap(np.arctan2(smoothed[:, 1], smoothed[:, 0]))
    distance = np.hypot(np.hypot(smoothed[:, 0], smoothed[:, 1]) - radius,
                        (smoothed[:, 2] - rise * theta) * radius / rho)
    bound = 5.0 / 384.0 * length ** 4 * radius / rho ** 4  # |p''''| = R / ρ⁴
    assert distance.max() <= bound, (distance.max(), bound)
    assert report.deviation_max <= bound
    assert report.length == length


@pytest.mark.parametrize("count", [1601, 16001])
def test_noise_is_averaged_as_a_least_squares_fit_says(count):
    # 10 µm of noise on points 50 and 5 µm apart: the points' own chord length is up to
    # five times the path's, and the fit's parameter has to be its own (SmoothPoints).
    rng = np.random.default_rng(1)
    truth = Sine(count)
    noisy = truth + rng.normal(0.0, SIGMA, truth.shape)
    length = 5e-3
    smoothed, _, report = SmoothPoints(noisy, None, length, closed=False)
    expected = SIGMA * math.sqrt(2 * Coefficients(truth, length) / count)
    assert Rms(SineDistance(smoothed)) <= SPREAD * expected
    # The points' distance from the path is their noise across it: σ√2 rms (less the
    # q/n share the fit follows).
    assert report.deviation_rms == pytest.approx(SIGMA * math.sqrt(2), rel=0.1)
    # The path through them bends as the part does (its largest curvature, 31 1/m;
    # through the noisy points themselves the path has cusps, refused).
    path = DesiredPath.from_points(smoothed, 0.02, tolerance=1e-4)
    sbar = np.linspace(0.0, path.duration, 20001)
    v, a = path.velocity(sbar), path.acceleration(sbar)
    curvature = np.linalg.norm(np.cross(v, a), axis=1) / np.linalg.norm(v, axis=1) ** 3
    assert curvature.max() <= 1.1 * 0.02 * (np.pi / 0.08) ** 2


def test_normals_are_averaged_on_the_same_knots_and_stay_unit():
    rng = np.random.default_rng(2)
    count, spread, length = 1601, 0.02, 5e-3
    points = Sine(count)
    normals = np.array([0.0, 0.0, 1.0]) + rng.normal(0.0, spread, (count, 3))
    _, smoothed, _ = SmoothPoints(points, normals, length, closed=False)
    np.testing.assert_allclose(np.linalg.norm(smoothed, axis=1), 1.0, rtol=1e-12)
    # The angle from +Z: the two components across it, each of spread σ/|n| ≈ σ.
    angle = np.arccos(np.clip(smoothed[:, 2], -1.0, 1.0))
    assert Rms(angle) <= SPREAD * spread * math.sqrt(2 * Coefficients(points, length) / count)


def test_a_closed_path_stays_closed_and_has_no_seam():
    rng = np.random.default_rng(3)
    radius, count, length = 0.02, 801, 5e-3
    angle = np.linspace(0.0, 2 * np.pi, count)
    circle = np.column_stack([0.36 + radius * np.cos(angle), radius * np.sin(angle),
                              np.full(count, 0.12)])
    noisy = circle + rng.normal(0.0, SIGMA, circle.shape)
    noisy[-1] = noisy[0]
    smoothed, _, _ = SmoothPoints(noisy, None, length, closed=True)
    np.testing.assert_array_equal(smoothed[-1], smoothed[0])
    distance = np.hypot(np.hypot(smoothed[:, 0] - 0.36, smoothed[:, 1]) - radius,
                        smoothed[:, 2] - 0.12)
    expected = SIGMA * math.sqrt(2 * Coefficients(circle, length, closed=True) / (count - 1))
    assert Rms(distance) <= SPREAD * expected
    # Across the seam the points turn as everywhere else: the second difference there
    # (points -2, 0, 1; the last is the first) no larger than the loop's own.
    loop = smoothed[:-1]
    second = np.linalg.norm(np.roll(loop, -1, axis=0) - 2 * loop + np.roll(loop, 1, axis=0),
                            axis=1)
    assert second[0] <= 1.1 * np.max(second[1:])


def test_a_bend_tighter_than_the_length_is_kept():
    # A raster's 2 mm-radius U-turns (4 mm between passes) smoothed over 4 mm: knots the
    # length apart cut each (0.52 mm: (5/384) h^4 / R^3 = 0.42 mm for h = 2R); a radius
    # apart in the bend (what the fit before measured), by a tenth of that at most.
    import drake_pathfollow.path.smoothing as smoothing
    from drake_pathfollow.path.simple_paths import raster

    points, _ = raster(passes=3, pass_spacing=0.004, pass_length=0.08,
                       point_spacing=0.0003)
    length, radius = 0.004, 0.002
    _, _, kept = SmoothPoints(points, None, length, closed=False)
    uniform = smoothing._BEND_SPACING
    try:
        smoothing._BEND_SPACING = math.inf
        _, _, cut = SmoothPoints(points, None, length, closed=False)
    finally:
        smoothing._BEND_SPACING = uniform
    assert cut.deviation_max >= 5 / 384 * length ** 4 / radius ** 3
    assert kept.deviation_max <= 0.1 * cut.deviation_max


def test_a_gap_in_the_scan_is_bridged_and_the_rest_kept():
    # No point over 15 mm (three knot intervals): their coefficients are the penalty's.
    points = Sine(1601)
    kept = (points[:, 0] < 0.35) | (points[:, 0] > 0.365)
    smoothed, _, _ = SmoothPoints(points[kept], None, 5e-3, closed=False)
    assert np.all(np.isfinite(smoothed))
    # Away from the gap (a knot interval either side), the part's shape is kept.
    far = (points[kept][:, 0] < 0.345) | (points[kept][:, 0] > 0.370)
    assert SineDistance(smoothed[far]).max() <= 1e-6


def _Scenario(folder, points, smoothing):
    filename = folder / "scan.csv"
    SavePoints(filename, points)
    return LoadScenario(data=f"workpiece: none\npath: {{source: file, file: {filename}, "
                             f"speed: 0.02, smoothing: {smoothing}}}")


def test_the_point_moved_farthest_is_named_by_its_line(tmp_path):
    points = Sine(161)
    points[40, 2] += 1e-3  # a speck of dust under the scanner, line 42 with the header
    with pytest.warns(UserWarning, match=r"scan\.csv: path\.smoothing left 1 point\(s\) "
                                         r"out as outliers .* the farthest point, line 42, is "
                                         r"1 mm from the path"):
        path = MakeDesiredPath(_Scenario(tmp_path, points, 0.005))
    assert path.smoothing.farthest == "line 42"
    # Left out of the fit as an outlier, it is its whole height from the path, which
    # goes through the others (a least-squares fit would have followed it by its
    # leverage, about q/n).
    assert path.smoothing.outliers == 1
    assert path.smoothing.deviation_max == pytest.approx(1e-3, rel=1e-3)
    # Without smoothing the path goes through the points as given: no report.
    assert MakeDesiredPath(_Scenario(tmp_path, points, 0.0)).smoothing is None


def test_a_points_files_faults_are_still_named_with_smoothing(tmp_path):
    points = Sine(161)
    points[5, 1] = np.nan
    with pytest.raises(ValueError, match=r"scan\.csv.*line 7"):
        MakeDesiredPath(_Scenario(tmp_path, points, 0.005))


@pytest.mark.parametrize("fault, message", [
    ("flipped", r"scan\.csv: normals: the normals at lines 41 and 42 point against each "
                r"other \(180° apart"),
    ("zero", r"scan\.csv: normals: zero length at line 42"),
])
def test_a_normal_averaging_would_hide_is_refused_by_its_line(tmp_path, fault, message):
    # Smoothed, a flipped normal is folded into its neighbours and the path runs with
    # it; the fault is the data's, named as without smoothing.
    points = Sine(161)
    normals = np.tile([0.0, 0.0, 1.0], (161, 1))
    normals[40] = [0.0, 0.0, -1.0] if fault == "flipped" else 0.0
    filename = tmp_path / "scan.csv"
    SavePoints(filename, points, normals)
    scenario = LoadScenario(data=f"workpiece: none\npath: {{source: file, file: "
                                 f"{filename}, speed: 0.02, smoothing: 0.005}}")
    with pytest.raises(ValueError, match=message):
        MakeDesiredPath(scenario)


@pytest.mark.parametrize("length", [0.001, 1e-9])
def test_smoothing_over_too_few_points_is_warned_and_widened(tmp_path, length):
    # Knots closer than the points average nothing (1e-9 m had asked for 10^8 knot
    # intervals and crashed in the factorisation): the length is widened to 4 spacings.
    points = Sine(161)
    spacing = np.median(np.linalg.norm(np.diff(points, axis=0), axis=1))
    with pytest.warns(UserWarning, match=(
            rf"path\.smoothing {length * 1e3:.3g} mm is less than 4 of the points' "
            rf"spacings \(a median {spacing * 1e3:.3g} mm apart\), over which nothing is "
            rf"averaged: they are smoothed over {4 * spacing * 1e3:.3g} mm")):
        path = MakeDesiredPath(_Scenario(tmp_path, points, length))
    assert path.smoothing.length == pytest.approx(4 * spacing)


def test_a_spike_is_left_out_not_taken_for_a_bend(tmp_path):
    # One point 3 mm off a noisy scan, smoothed over 5 mm: a least-squares fit bent
    # towards it and the knots then closed in on that "bend" and kept it whole, and the
    # path reversed there. Left out, the fit there is the noise's, as elsewhere.
    rng = np.random.default_rng(4)
    truth = Sine(161)
    noisy = truth + rng.normal(0.0, SIGMA, truth.shape)
    noisy[100, 2] += 3e-3
    smoothed, _, report = SmoothPoints(noisy, None, 0.005, closed=False)
    assert report.outliers == 1 and report.farthest_index == 100
    assert report.deviation_max == pytest.approx(3e-3, rel=0.02)
    expected = SIGMA * math.sqrt(2 * Coefficients(truth, 0.005) / 160)
    assert Rms(SineDistance(np.delete(smoothed, 100, axis=0))) <= SPREAD * expected
    assert SineDistance(smoothed[95:106]).max() <= 6 * expected


@pytest.mark.parametrize("value", ["-0.001", "0.06", "true", "2mm"])
def test_a_smoothing_that_is_not_a_length_in_range_is_refused(value):
    with pytest.raises(ScenarioError, match=r"path\.smoothing must be a length in "
                                            r"\[0, 0\.05\] m|path\.smoothing"):
        LoadScenario(data=f"path: {{smoothing: {value}}}")


def test_the_option_takes_metres_and_refuses_a_unit(tmp_path, capsys):
    with pytest.raises(SystemExit) as exited:
        CliMain(["simulate", "--points", "scan.csv", "--smoothing", "3mm"])
    assert exited.value.code == 2
    assert "without its unit: --smoothing 0.003 for 3mm" in capsys.readouterr().err


def test_a_noisy_scan_smoothed_is_planned_at_the_speed_asked(tmp_path):
    # The README's example: 10 µm of noise on points 0.5 mm apart. Through every point
    # joint 4's acceleration holds a 20 mm/s stroke to a few mm/s; smoothed over 5 mm
    # the whole stroke runs at 20 mm/s, as the noise-free one does.
    from drake_pathfollow.planning.plan_run import PlanRun

    rng = np.random.default_rng(0)
    noisy = Sine(161) + rng.normal(0.0, SIGMA, (161, 3))
    smoothed = PlanRun(_Scenario(tmp_path, noisy, 0.005))
    # At the speed asked (Toppra's grid leaves it a hair under, 3e-8 m/s).
    assert smoothed.speed_limit is None or smoothed.speed_limit.minimum >= 0.02 * (1 - 1e-4)
    raw = PlanRun(_Scenario(tmp_path, noisy, 0.0))
    assert raw.speed_limit is not None and raw.speed_limit.minimum < 0.005


@pytest.mark.parametrize("smoothing", [0.0, 0.01])
def test_a_noisy_scan_slowed_by_the_plan_points_at_path_smoothing(tmp_path, smoothing):
    # A new user's hands: 50 µm of noise on a 2 mm spacing planned 7.2 of 20 mm/s, put
    # down to joint 5's acceleration; nothing pointed at path.smoothing, which removes
    # every drop.
    from drake_pathfollow.diagram import BuildPathFollowingDiagram
    from drake_pathfollow.path import SavePoints
    from drake_pathfollow.runs.speed_report import SaySpeedCap
    from drake_pathfollow.scenario import LoadScenario

    rng = np.random.default_rng(3)
    x = np.linspace(0.35, 0.45, 51)
    points = np.column_stack([x, np.zeros_like(x), np.full_like(x, 0.12)])
    points += rng.normal(0.0, 50e-6, points.shape)
    normals = np.tile([0.0, 0.0, 1.0], (len(x), 1))
    SavePoints(tmp_path / "scan.csv", points, normals)
    scenario = LoadScenario(data=f"""
path: {{source: file, file: {tmp_path / 'scan.csv'}, speed: 0.02, smoothing: {smoothing}}}
start_offset: [0, 0.005, 0]
""")
    built = BuildPathFollowingDiagram(scenario, check_reachable=False)
    said = []
    planned = SaySpeedCap(built, scenario, said.append)
    hint = [line for line in said if "path.smoothing" in line]
    if smoothing:
        assert not planned.drops and not hint, said
    else:
        assert planned.drops, said
        assert hint == ["  (if the points are a scan, its noise may be what the plan slows "
                        "for: path.smoothing, a length of 4 or more of the points' "
                        "spacings, takes it out; README, \"A scan's noise\")"], said
