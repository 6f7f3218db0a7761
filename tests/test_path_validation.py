"""Every bad input to DesiredPath.from_points names the problem and the index."""

import re
import warnings

import numpy as np
import pytest

from drake_pathfollow.path import DesiredPath

SPEED = 0.008


def Arc(count=8):
    angle = np.linspace(0.0, 1.0, count)
    return np.column_stack([0.1 * np.cos(angle), 0.1 * np.sin(angle), 0.01 * angle])


def test_fewer_than_four_points():
    with pytest.raises(ValueError, match="at least 4 points, got 3"):
        DesiredPath.from_points(Arc(3), SPEED)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_point_names_index_and_coordinate(value):
    points = Arc()
    points[5, 1] = value
    with pytest.raises(ValueError, match=r"points: non-finite value .* at index 5, "
                                         r"coordinate y"):
        DesiredPath.from_points(points, SPEED)


@pytest.mark.parametrize("shape", [(8, 2), (8,), (8, 3, 1)])
def test_wrong_point_shape(shape):
    with pytest.raises(ValueError, match=r"points must have shape \(N, 3\), got shape"):
        DesiredPath.from_points(np.zeros(shape), SPEED)


def test_points_not_numbers():
    with pytest.raises(ValueError, match="points: not an array of numbers"):
        DesiredPath.from_points([["a", "b", "c"]] * 5, SPEED)


def test_exact_consecutive_duplicates_are_dropped_with_a_warning():
    points = Arc()
    repeated = np.insert(points, [3, 6, 6], points[[2, 5, 5]], axis=0)
    # Rows 3 (copy of 2) and 7, 8 (copies of 6) repeat the row before them.
    with pytest.warns(UserWarning, match=r"dropped 3 exact consecutive duplicate "
                                         r"point\(s\) at index 3, 7, 8"):
        path = DesiredPath.from_points(repeated, SPEED)
    reference = DesiredPath.from_points(points, SPEED)
    np.testing.assert_array_equal(path.control_points, points)
    assert path.length == reference.length


def test_duplicate_normals_follow_their_points():
    # A distinct normal per point (leaning outwards by a different amount each), and
    # point 3 repeated with a normal of its own pointing the other way: the first of the
    # run is kept with its normal, so the path is the one built without the repeat.
    points = Arc()
    angle = np.linspace(0.0, 1.0, len(points))
    normals = np.column_stack([0.1 * (1 + angle) * np.cos(angle),
                               0.1 * (1 + angle) * np.sin(angle), np.ones(len(points))])
    repeated = np.insert(points, 4, points[3], axis=0)
    repeated_normals = np.insert(normals, 4, [0.3, -0.2, -1.0], axis=0)
    with pytest.warns(UserWarning, match="at index 4 "):
        path = DesiredPath.from_points(repeated, SPEED, normals=repeated_normals)
    reference = DesiredPath.from_points(points, SPEED, normals=normals)
    np.testing.assert_array_equal(path.control_sbar, reference.control_sbar)
    sbar = np.linspace(0.0, path.duration, 101)
    np.testing.assert_array_equal(path.normal(sbar), reference.normal(sbar))
    # At the control points the normal is the given one (the normal spline interpolates
    # the unit normals there) made perpendicular to P̄' and normalised: n = m/|m|,
    # m = u − (u·T)T. Round-off of the spline's evaluation at its own knots: 1e-14.
    unit = normals / np.linalg.norm(normals, axis=1)[:, None]
    tangent = path.velocity(path.control_sbar)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    across = unit - tangent * np.sum(unit * tangent, axis=1)[:, None]
    np.testing.assert_allclose(path.normal(path.control_sbar),
                               across / np.linalg.norm(across, axis=1)[:, None],
                               rtol=0, atol=1e-14)
    # Every given normal leans at most 0.2 off +Z (and the path 0.1 off level): all point
    # up along the path; the dropped one pointed down.
    assert np.all(path.normal(sbar)[:, 2] > 0.9)


def test_close_but_distinct_points_are_kept():
    # A twentieth of the spacing from its neighbour, along the path: uneven spacing, not
    # a double sample (DOUBLE_SAMPLE_FRACTION, a hundredth, below).
    points = Arc()
    points = np.insert(points, 3, points[2] + 0.05 * (points[3] - points[2]), axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path = DesiredPath.from_points(points, SPEED)
    assert len(path.control_points) == len(points)


def test_zero_total_length():
    with pytest.raises(ValueError, match="zero total length"):
        DesiredPath.from_points(np.ones((6, 3)), SPEED)


def test_too_few_points_after_dropping_duplicates():
    points = Arc(4)
    with pytest.warns(UserWarning), pytest.raises(
            ValueError, match="at least 4 distinct points, got 3 .* index 2"):
        DesiredPath.from_points(points[[0, 1, 1, 2]], SPEED)


def test_normals_wrong_shape():
    with pytest.raises(ValueError, match=r"normals must have the same shape as points "
                                         r"\(8, 3\), got shape \(7, 3\)"):
        DesiredPath.from_points(Arc(), SPEED, normals=np.ones((7, 3)))


def test_normals_non_finite():
    normals = np.tile([0.0, 0.0, 1.0], (8, 1))
    normals[6, 0] = np.nan
    with pytest.raises(ValueError, match="normals: non-finite value nan at index 6, "
                                         "coordinate nx"):
        DesiredPath.from_points(Arc(), SPEED, normals=normals)


def test_normal_of_zero_length():
    normals = np.tile([0.0, 0.0, 1.0], (8, 1))
    normals[4] = 0.0
    with pytest.raises(ValueError, match="normals: zero length at index 4"):
        DesiredPath.from_points(Arc(), SPEED, normals=normals)


def test_normal_parallel_to_the_tangent():
    # A straight line along x: the tangent is exactly +X.
    points = np.column_stack([np.linspace(0, 0.1, 6), np.zeros(6), np.zeros(6)])
    normals = np.tile([0.0, 0.0, 1.0], (6, 1))
    normals[2] = [-3.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="normals: parallel to the path tangent at index 2"):
        DesiredPath.from_points(points, SPEED, normals=normals)


def test_parallel_normal_index_counts_dropped_duplicates():
    # The reported index is the user's row, not the row after dropping duplicates.
    points = np.column_stack([np.linspace(0, 0.1, 6), np.zeros(6), np.zeros(6)])
    points = np.insert(points, 1, points[0], axis=0)
    normals = np.tile([0.0, 0.0, 1.0], (7, 1))
    normals[4] = [1.0, 0.0, 0.0]
    with pytest.warns(UserWarning), pytest.raises(
            ValueError, match="parallel to the path tangent at index 4"):
        DesiredPath.from_points(points, SPEED, normals=normals)


@pytest.mark.parametrize("speed", [0.0, -0.01, np.nan, np.inf, "fast", True])
def test_bad_speed(speed):
    with pytest.raises(ValueError, match="speed must be a finite number > 0 m/s"):
        DesiredPath.from_points(Arc(), speed)


@pytest.mark.parametrize("tolerance", [0.0, 1e-12, 0.6, -1e-6, np.nan])
def test_tolerance_out_of_range(tolerance):
    with pytest.raises(ValueError, match=r"tolerance must be in \[1e-10, 0.5\]"):
        DesiredPath.from_points(Arc(), SPEED, tolerance=tolerance)


def _Circle(count, radius=0.02):
    angle = np.linspace(0.0, 2 * np.pi, count)
    return np.column_stack([0.36 + radius * np.cos(angle), radius * np.sin(angle),
                            np.full(count, 0.12)])


def test_a_loop_whose_last_point_misses_its_first_is_warned_as_open():
    # A scanned loop whose last sample is a fresh one of its start, 0.06 mm from it
    # (spacing 0.35 mm): followed as an open path with its ends not joined, unsaid
    # before. Closed exactly, or an arc whose ends are far apart: nothing said.
    points = _Circle(361)
    points[-1, 1] += 6e-5
    with pytest.warns(UserWarning, match=r"points: the last point \(index 360\) is 0\.06 "
                                         r"mm from the first \(index 0\), less than half "
                                         r"the points' median spacing 0\.349 mm: a loop\?"):
        path = DesiredPath.from_points(points, 0.02)
    assert not path.closed
    # Nor a hairpin whose ends are near (its ends run against each other). (Its two
    # 90° turns 0.1 mm apart are rounded corners, WarnRoundedCorners: not a loop.)
    hairpin = np.concatenate([_Circle(181)[:91], _Circle(181)[:91][::-1] + [0, 0, 1e-4]])
    for quiet in (_Circle(361), _Circle(361)[:300], hairpin[:-1]):
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            DesiredPath.from_points(quiet, 0.02)
        assert not [w for w in record if "rounds control point" not in str(w.message)]


# --- double samples and rounded corners (a new user's seventh round) -------------------

def _Line(count=11, spacing=0.01):
    """Points on a straight line along y, ``spacing`` apart."""
    y = spacing * np.arange(count)
    return np.column_stack([np.full(count, 0.35), y, np.full(count, 0.15)])


def _OffLine(path, samples=4000):
    """The largest distance of the path from the line x = 0.35, z = 0.15, m."""
    sbar = np.linspace(0.0, path.duration, samples)
    p = np.array([path.position(s) for s in sbar])
    return float(np.max(np.hypot(p[:, 0] - 0.35, p[:, 2] - 0.15)))


@pytest.mark.parametrize("offset", [1e-9, 1e-6, 1e-5])
def test_a_double_sample_beside_the_line_is_dropped_and_said(offset):
    # A point `offset` beside its predecessor, across the line: kept, the spline turned
    # 90° and back in that tiny chord and bent the whole line by 1.7 mm, whatever the
    # offset (scale-free). Dropped, the path is the line again, exactly: a cubic through
    # collinear points is that line.
    points = np.insert(_Line(), 7, _Line()[6] + [offset, 0.5 * offset, 0.0], axis=0)
    with pytest.warns(UserWarning, match=r"dropped 1 near-duplicate point\(s\) at control "
                                         r"point 7, .*control points 6 and 7 are"):
        path = DesiredPath.from_points(points, SPEED)
    assert _OffLine(path) < 1e-12
    assert path.length == pytest.approx(0.1, abs=1e-12)


def test_a_point_one_rounding_step_from_its_neighbour_is_dropped_not_a_scipy_error():
    points = _Line()
    points[4, 1] = np.nextafter(points[3, 1], 1.0)
    with pytest.warns(UserWarning, match="near-duplicate point"):
        path = DesiredPath.from_points(points, SPEED)
    assert _OffLine(path) < 1e-12


def test_a_dense_stretch_is_not_a_double_sample():
    # Ten times the density over a stretch (a bend scanned finely) is kept, every point.
    y = np.concatenate([0.01 * np.arange(5), 0.04 + 0.001 * np.arange(1, 5),
                        0.044 + 0.01 * np.arange(1, 6)])
    points = np.column_stack([np.full(len(y), 0.35), y, 0.15 + 0.01 * np.sin(20 * y)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path = DesiredPath.from_points(points, SPEED)
    assert len(path.control_points) == len(points)


def _OffPolyline(points, closed):
    """The largest distance of the chord-length spline through ``points`` from the
    polyline between them, m (dense sampling, independent of the warning's)."""
    from scipy.interpolate import CubicSpline

    phi = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0),
                                                          axis=1))])
    sigma = CubicSpline(phi, points, bc_type="periodic" if closed else "not-a-knot",
                        axis=0)
    worst = 0.0
    for k in range(len(points) - 1):
        t = np.linspace(phi[k], phi[k + 1], 2001)
        q = sigma(t) - points[k]
        chord = points[k + 1] - points[k]
        along = np.clip(q @ chord / (chord @ chord), 0.0, 1.0)
        worst = max(worst, float(np.max(np.linalg.norm(q - along[:, None] * chord,
                                                       axis=1))))
    return worst


def _SaidOff(message):
    import re

    value, unit = re.search(r"by up to ([0-9.]+) (mm|µm)", message).groups()
    return float(value) * (1e-3 if unit == "mm" else 1e-6)


def test_a_square_given_by_its_corners_is_said_to_be_rounded():
    side = 0.04
    square = np.array([[0, 0, 0], [side, 0, 0], [side, side, 0], [0, side, 0], [0, 0, 0]])
    with pytest.warns(UserWarning, match=r"rounds control point 0, where the chords turn "
                                         r"90° .*4 such points") as record:
        path = DesiredPath.from_points(square, SPEED)
    message = next(str(w.message) for w in record if "rounds" in str(w.message))
    # The figure said is the spline's own distance from the sides (to the three digits
    # said, and the warning's 32 samples a chord), here 7.5 mm: the square became a
    # near-circle 175 mm round, not 160.
    assert _SaidOff(message) == pytest.approx(_OffPolyline(square, True), rel=5e-3)
    assert path.length > 1.09 * 4 * side


def test_a_corner_between_two_straights_is_said_with_its_overshoot():
    straight = np.column_stack([np.full(6, 0.35), np.linspace(-0.05, 0.0, 6), np.zeros(6)])
    across = np.column_stack([np.linspace(0.35, 0.31, 5)[1:], np.zeros(4), np.zeros(4)])
    points = np.vstack([straight, across])
    with pytest.warns(UserWarning, match=r"rounds control point 5, where the chords turn "
                                         r"90°") as record:
        DesiredPath.from_points(points, SPEED)
    message = next(str(w.message) for w in record if "rounds" in str(w.message))
    assert _SaidOff(message) == pytest.approx(_OffPolyline(points, False), rel=5e-3)


def test_a_densely_sampled_curve_is_not_said_to_round_a_corner():
    # 200 points round a circle turn 1.8° each: no corner, and the spline is within
    # the sagitta of the chords (r (1 - cos 0.9°), 6 µm), below CORNER_OFF_CHORD.
    angle = np.linspace(0.0, 2 * np.pi, 200)
    circle = np.column_stack([0.05 * np.cos(angle), 0.05 * np.sin(angle), 0 * angle])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DesiredPath.from_points(circle, SPEED)


def test_a_closed_paths_last_normal_unlike_its_first_is_said():
    # A closed circle, normals +Z but the last row's tilted 30°: replaced by the first's
    # silently before (a new user's hands).
    angle = np.linspace(0.0, 2 * np.pi, 37)
    circle = np.column_stack([0.03 * np.cos(angle), 0.03 * np.sin(angle), 0 * angle])
    normals = np.tile([0.0, 0.0, 1.0], (len(angle), 1))
    normals[-1] = [0.5, 0.0, np.sqrt(0.75)]
    with pytest.warns(UserWarning, match=r"normals: the path is closed \(index 36 is "
                                         r"index 0 again\), but its normal there is 30°"):
        path = DesiredPath.from_points(circle, SPEED, normals=normals)
    assert path.closed
    # Within SEAM_NORMAL_DEGREES: nothing said.
    normals[-1] = [np.sin(np.radians(5)), 0.0, np.cos(np.radians(5))]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DesiredPath.from_points(circle, SPEED, normals=normals)


def test_a_scan_that_paused_for_several_samples_is_one_point_there():
    # Six samples within micrometres on a 1 mm scan (the scanner paused): inside the
    # cluster the spacing was the cluster's own, and the file was refused as a hairpin
    # (a new user's hands). The chords of the cluster are left out of the local spacing.
    rng = np.random.default_rng(3)
    line = _Line(count=101, spacing=0.001)
    pause = line[50] + rng.uniform(-3e-6, 3e-6, (6, 3))
    points = np.vstack([line[:51], pause, line[51:]])
    with pytest.warns(UserWarning, match=r"dropped 6 near-duplicate point\(s\)"):
        path = DesiredPath.from_points(points, SPEED)
    assert path.length == pytest.approx(0.1, abs=2e-5)


def test_a_reversal_in_a_tiny_chord_names_the_chord():
    # A sample 14 µm behind its neighbour on a 1 mm scan, just over the double sample's
    # 1 %: a reversal, but "a hairpin: split the path there" alone misled.
    points = _Line(count=101, spacing=0.001)
    points = np.insert(points, 51, points[50] - [0.0, 1.4e-5, 0.0], axis=0)
    with pytest.raises(ValueError, match=r"reverses at control point \d+ .*the chord there "
                                         r"is 14 µm where the points are 1 mm apart"):
        DesiredPath.from_points(points, SPEED)


def test_a_jog_off_a_straight_line_is_said():
    # A point 0.3 mm along and 0.1 mm beside a line of 10 mm chords: each end turns
    # under 30°, but the spline swings 0.5 mm round the jog. (A curve sampled unevenly
    # turns the same way at both ends of its short chord: test_close_but_distinct_...)
    points = np.insert(_Line(), 7, _Line()[6] + [0.0001, 0.0003, 0.0], axis=0)
    with pytest.warns(UserWarning, match=r"rounds control point [67], where the chords "
                                         r"turn \d+° \(chords of 10 mm and 316 µm") as record:
        DesiredPath.from_points(points, SPEED)
    message = next(str(w.message) for w in record if "rounds" in str(w.message))
    assert _SaidOff(message) == pytest.approx(_OffPolyline(points, False), rel=5e-3)


def test_a_point_a_rounding_step_away_is_said_in_metres():
    points = _Line()
    points[4, 1] = np.nextafter(points[3, 1], 1.0)
    with pytest.warns(UserWarning) as record:
        DesiredPath.from_points(points, SPEED)
    message = next(str(w.message) for w in record if "near-duplicate" in str(w.message))
    assert re.search(r"are \d(\.\d+)?e-\d+ m apart", message), message
