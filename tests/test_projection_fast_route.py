"""The control loop's calls on plain floats: the hinted one-point projection (the scalar
route, projection module) and DesiredPath.PointFrame, against dense minimisation, the
vectorised route and the batch evaluators."""

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from drake_pathfollow.path import DesiredPath
from drake_pathfollow.path.generators import GENERATORS
from drake_pathfollow.path.projection import (
    CONTINUITY_TOLERANCE,
    DEFAULT_PERIOD,
    WindowHalfWidth,
)

# Newton stops at 1e-13 m and bounded Brent at xatol 1e-13 s below: both foot points are
# far inside the 1e-9 m the projection promises (DESIGN.md §3).
FOOT_TOLERANCE = 1e-9
# PointFrame and the batch evaluators run the same Horner steps on the same coefficients,
# in another order at most: rounding of numbers of order 1 (m, m/s, unit vectors).
FRAME_TOLERANCE = 1e-12


def Helix():
    angle = np.linspace(0.0, 4 * np.pi, 300)
    return DesiredPath.from_points(np.column_stack(
        [0.05 * np.cos(angle), 0.05 * np.sin(angle), 0.01 * angle / (2 * np.pi)]), 0.008)


def BladeRaster():
    points, normals = GENERATORS["blade_raster"](passes=3)
    return DesiredPath.from_points(points, 0.008, normals=normals)


def Circle():
    angle = np.linspace(0.0, 2 * np.pi, 60)
    points = np.column_stack([0.03 * np.cos(angle), 0.03 * np.sin(angle),
                              np.zeros_like(angle)])
    points[-1] = points[0]
    path = DesiredPath.from_points(points, 0.01)
    assert path.closed
    return path


def TightRaster():
    """2 mm passes joined by U-turns of 1 mm radius: two legs within one 4 mm window."""
    points, normals = GENERATORS["raster"]()
    return DesiredPath.from_points(points, 0.02, normals=normals)


def VerticalStretch(with_normals):
    points, normals = GENERATORS["vertical_stretch"]()
    return DesiredPath.from_points(points, 0.02, normals=normals if with_normals else None)


PATHS = {"helix": Helix, "blade_raster": BladeRaster, "circle": Circle}


def DenseWindowMinimum(path, p, hint, window):
    """The nearest point of P̄ to p with |s̄ − hint|·v ≤ window: dense samples, then
    bounded Brent around the best one (in s̄ − that sample's s̄: Brent's tolerance is
    relative to its variable, and √eps·s̄ would be 1e-9 m on a long path)."""
    low = max(hint - window / path.speed, 0.0)
    high = min(hint + window / path.speed, path.duration)
    sbar = np.linspace(low, high, 4001)
    best = int(np.argmin(np.sum((path.position(sbar) - p) ** 2, axis=1)))
    centre = sbar[best]
    before, after = sbar[max(best - 1, 0)] - centre, sbar[min(best + 1, 4000)] - centre
    result = minimize_scalar(lambda u: np.sum((path.position(centre + u) - p) ** 2),
                             bounds=(before, after), method="bounded",
                             options={"xatol": 1e-13})
    candidates = [centre + result.x, centre + before, centre + after]
    distances = [float(np.linalg.norm(path.position(s) - p)) for s in candidates]
    k = int(np.argmin(distances))
    return candidates[k], distances[k]


def DefaultWindow(path, p, hint):
    """The window project() takes without one (DesiredPath.project), m."""
    return WindowHalfWidth(path.speed, DEFAULT_PERIOD,
                           float(np.linalg.norm(p - path.position(hint))))


def NearPoints(path, rng, count, offset):
    """Points up to `offset` (m) off P̄ at random s̄ (the ends among them), and hints
    from the foot point's last tick to a few ticks away (the tool moving along)."""
    sbar = rng.uniform(0.0, path.duration, count)
    sbar[:4] = (0.0, path.duration, 1e-3, path.duration - 1e-3)
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    points = path.position(sbar) + offset * rng.uniform(0, 1, (count, 1)) * direction
    hints = np.clip(sbar + rng.uniform(-1.0, 1.0, count) * 0.5e-3 / path.speed, 0.0,
                    path.duration)
    return points, hints


@pytest.mark.parametrize("name", list(PATHS))
@pytest.mark.parametrize("window", [1e-3, 4e-3, None])
def test_scalar_route_matches_dense_minimisation_and_the_batch(name, window):
    path = PATHS[name]()
    rng = np.random.default_rng(5)
    points, hints = NearPoints(path, rng, 60, 1e-3)
    batch = path.project(points, sbar_hint=hints, window=window)
    for k, p in enumerate(points):
        one = path.project(p, sbar_hint=float(hints[k]), window=window)
        width = window if window is not None else DefaultWindow(path, p, hints[k])
        expected_sbar, expected_distance = DenseWindowMinimum(path, p, hints[k], width)
        np.testing.assert_allclose(one.point, path.position(expected_sbar), rtol=0,
                                   atol=FOOT_TOLERANCE)
        assert one.distance == pytest.approx(expected_distance, abs=FOOT_TOLERANCE)
        np.testing.assert_allclose(one.point, batch.point[k], rtol=0, atol=FOOT_TOLERANCE)
        # The result's fields agree with each other.
        np.testing.assert_allclose(one.point, path.position(one.sbar), rtol=0, atol=1e-15)
        np.testing.assert_allclose(one.offset, p - one.point, rtol=0, atol=1e-15)
        assert one.segment == path.segment(one.sbar)
        assert isinstance(one.sbar, float) and isinstance(one.segment, int)
        assert one.point.shape == one.offset.shape == (3,)


def test_scalar_route_finds_the_nearer_leg_of_a_tight_u_turn():
    # Around a U-turn of 1 mm radius a 4 mm window holds both legs (two minima of the
    # distance). With the hint on a minimum of one leg and the tool beside the other,
    # Newton from the hint stays on the hint's minimum; the scalar route must still find
    # the other leg's, nearer by far more than the continuity tolerance.
    path = TightRaster()
    rng = np.random.default_rng(3)
    sbar = rng.uniform(0.0, path.duration, 200000)
    other = sbar + rng.choice([-1.0, 1.0], len(sbar)) * rng.uniform(2.5e-3, 3.9e-3,
                                                                    len(sbar)) / path.speed
    keep = (other >= 0) & (other <= path.duration)
    sbar, other = sbar[keep], other[keep]
    # The two on different legs: closer in space than along the path.
    keep = np.linalg.norm(path.position(sbar) - path.position(other), axis=1) < 2.2e-3
    sbar, other = sbar[keep], other[keep]
    direction = rng.normal(size=(len(sbar), 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    points = path.position(other) + 2e-4 * direction
    checked = 0
    for p, start in zip(points, sbar):
        # The hint: the minimum of the distance on the first leg, near `start`.
        own = path.project(p, sbar_hint=float(start), window=1e-4)
        if abs(own.sbar - start) * path.speed > 0.9e-4:
            continue  # no minimum there, only the window's end
        one = path.project(p, sbar_hint=own.sbar, window=4e-3)
        _, expected_distance = DenseWindowMinimum(path, p, own.sbar, 4e-3)
        assert expected_distance - 1e-12 <= one.distance
        assert one.distance <= expected_distance + CONTINUITY_TOLERANCE + FOOT_TOLERANCE
        checked += own.distance > expected_distance + 1e-4
        if checked == 60:
            break
    assert checked == 60


@pytest.mark.parametrize("name", ["helix", "blade_raster", "circle", "tight_raster",
                                  "vertical_with_normals", "vertical_default_normal"])
def test_point_frame_matches_the_batch_evaluators(name):
    path = {"tight_raster": TightRaster,
            "vertical_with_normals": lambda: VerticalStretch(True),
            "vertical_default_normal": lambda: VerticalStretch(False)}.get(
                name, PATHS.get(name))()
    rng = np.random.default_rng(9)
    breaks = path.breaks
    sbar = np.concatenate([rng.uniform(0.0, path.duration, 200), breaks[::max(
        1, len(breaks) // 50)], breaks[-3:], path.control_sbar, [0.0, path.duration,
                                                                 -0.5, path.duration + 0.5]])
    expected = [path.position(sbar), path.velocity(sbar), path.acceleration(sbar),
                path.normal(sbar)]
    for k, s in enumerate(sbar):
        frame = path.PointFrame(float(s))
        floats = path.PointFrameFloats(float(s))
        for got, values, plain in zip(frame, expected, floats):
            assert isinstance(got, np.ndarray) and got.shape == (3,)
            np.testing.assert_allclose(got, values[k], rtol=0, atol=FRAME_TOLERANCE)
            assert isinstance(plain, tuple) and len(plain) == 3
            assert all(type(v) is float for v in plain)
            np.testing.assert_array_equal(np.array(plain), got)


def test_point_frame_refuses_a_non_finite_sbar():
    path = Circle()
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match="sbar"):
            path.PointFrame(bad)
        with pytest.raises(ValueError, match="sbar"):
            path.PointFrameFloats(bad)


def WigglyPath(seed):
    """A random walk of control points 0.5–3 mm apart turning by up to 100° at each:
    bends far tighter than the window, where the one-minimum shortcut must refuse."""
    rng = np.random.default_rng(seed)
    steps = rng.uniform(0.5e-3, 3e-3, 80)
    heading, points = np.array([1.0, 0.0, 0.0]), [np.zeros(3)]
    for step in steps:
        turn = rng.normal(size=3)
        turn -= (turn @ heading) * heading
        turn /= np.linalg.norm(turn)
        angle = rng.uniform(0.0, np.radians(100))
        heading = np.cos(angle) * heading + np.sin(angle) * turn
        points.append(points[-1] + step * heading)
    return DesiredPath.from_points(np.array(points), 0.01)


@pytest.mark.parametrize("seed", range(4))
def test_scalar_route_on_random_sharp_bends_is_the_window_minimum(seed):
    # Whatever the bends, the hinted projection is the nearest point of the window, or
    # (the continuity rule) a minimum at most CONTINUITY_TOLERANCE farther; never a
    # farther local minimum that the shortcut took for the only one.
    path = WigglyPath(seed)
    rng = np.random.default_rng(100 + seed)
    points, hints = NearPoints(path, rng, 150, 2e-3)
    for p, hint in zip(points, hints):
        for window in (1e-3, 4e-3):
            one = path.project(p, sbar_hint=float(hint), window=window)
            _, expected = DenseWindowMinimum(path, p, hint, window)
            assert expected - 1e-12 <= one.distance
            assert one.distance <= expected + CONTINUITY_TOLERANCE + FOOT_TOLERANCE
