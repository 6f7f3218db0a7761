"""Every bad input to DesiredPath.from_points names the problem and the index."""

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
    points = Arc()
    points = np.insert(points, 3, points[2] + 1e-9, axis=0)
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
    # Nor a hairpin whose ends are near (its ends run against each other).
    hairpin = np.concatenate([_Circle(181)[:91], _Circle(181)[:91][::-1] + [0, 0, 1e-4]])
    for quiet in (_Circle(361), _Circle(361)[:300], hairpin[:-1]):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            DesiredPath.from_points(quiet, 0.02)
