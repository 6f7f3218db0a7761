"""DesiredPath.project against brute-force minimisation; raster pass keeping; re-acquire."""

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from drake_pathfollow.path import DesiredPath, Projection, ProjectionBatch
from drake_pathfollow.path.projection import (
    DEFAULT_PERIOD,
    DEFAULT_REACQUIRE_DISTANCE,
    WINDOW_MAXIMUM,
    WindowHalfWidth,
)

SPEED = 0.008  # m/s
PASS_SPACING = 0.002  # m between raster passes
PASS_LENGTH = 0.05  # m
PASS_COUNT = 6


def Helix(count=300, radius=0.05, pitch=0.01, turns=2.0):
    angle = np.linspace(0.0, 2 * np.pi * turns, count)
    return np.column_stack([radius * np.cos(angle), radius * np.sin(angle),
                            pitch * angle / (2 * np.pi)])


def Involute(count=200, base_radius=0.03, roll_start=0.2, roll_end=1.2):
    roll = np.linspace(roll_start, roll_end, count)
    return np.column_stack([base_radius * (np.cos(roll) + roll * np.sin(roll)),
                            base_radius * (np.sin(roll) - roll * np.cos(roll)),
                            np.zeros(count)])


def Surface(x, y):
    """Curved workpiece surface z(x, y), m."""
    return 0.01 * np.sin(40 * x) + 5.0 * y ** 2


def Raster():
    """Boustrophedon passes along x, PASS_SPACING apart in y, joined by semicircles.

    Returns the points and the index range [first, last] of each pass's straight part.
    """
    pieces, ranges, count = [], [], 0
    for k in range(PASS_COUNT):
        x = np.linspace(0.0, PASS_LENGTH, 101)
        if k % 2:
            x = x[::-1]
        y = np.full_like(x, k * PASS_SPACING)
        pieces.append(np.column_stack([x, y]))
        ranges.append((count, count + len(x) - 1))
        count += len(x)
        if k + 1 < PASS_COUNT:
            # Semicircle of radius PASS_SPACING / 2 beyond the pass end, without its ends.
            angle = np.linspace(-np.pi / 2, np.pi / 2, 12)[1:-1]
            side = -1.0 if k % 2 else 1.0
            centre = np.array([x[-1], (k + 0.5) * PASS_SPACING])
            turn = centre + 0.5 * PASS_SPACING * np.column_stack(
                [side * np.cos(angle), np.sin(angle)])
            pieces.append(turn)
            count += len(turn)
    xy = np.vstack(pieces)
    return np.column_stack([xy, Surface(xy[:, 0], xy[:, 1])]), ranges


def BruteForceFoot(path, p, samples=200001):
    """Global nearest point by dense sampling, then bounded Brent around the best sample."""
    sbar = np.linspace(0.0, path.duration, samples)
    best = int(np.argmin(np.sum((path.position(sbar) - p) ** 2, axis=1)))
    low, high = sbar[max(best - 1, 0)], sbar[min(best + 1, samples - 1)]
    result = minimize_scalar(lambda s: np.sum((path.position(s) - p) ** 2),
                             bounds=(low, high), method="bounded",
                             options={"xatol": 1e-13})
    candidates = [result.x, low, high]
    distances = [np.linalg.norm(path.position(s) - p) for s in candidates]
    return path.position(candidates[int(np.argmin(distances))]), min(distances)


@pytest.fixture(scope="module")
def raster():
    points, ranges = Raster()
    return DesiredPath.from_points(points, SPEED), ranges


def PathAndOffsetScale(name, raster):
    """One of the test paths and how far off it the test points may lie."""
    if name == "raster":
        path, _ = raster
        # Within half the pass spacing the nearest pass is unambiguous.
        return path, 0.4 * PASS_SPACING
    return DesiredPath.from_points(Helix() if name == "helix" else Involute(), SPEED), 0.003


@pytest.mark.parametrize("name", ["helix", "involute", "raster"])
def test_project_matches_brute_force(name, raster):
    path, scale = PathAndOffsetScale(name, raster)
    rng = np.random.default_rng(7)
    sbar = rng.uniform(0.0, path.duration, 25)
    direction = rng.normal(size=(25, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    points = path.position(sbar) + scale * rng.uniform(0, 1, (25, 1)) * direction
    # Also points beyond both ends: the foot point is the end itself.
    points = np.vstack([points, path.position(0.0) - 0.001 * path.velocity(0.0) / SPEED,
                        path.position(path.duration)
                        + 0.001 * path.velocity(path.duration) / SPEED])
    batch = path.project(points)
    for k, p in enumerate(points):
        expected_point, expected_distance = BruteForceFoot(path, p)
        single = path.project(p)
        # Both are minimisers of the same function; Brent's xatol 1e-13 s and Newton's
        # 1e-13 m stop leave both far below the 1e-9 m required.
        np.testing.assert_allclose(single.point, expected_point, rtol=0, atol=1e-9)
        assert single.distance == pytest.approx(expected_distance, abs=1e-12)
        np.testing.assert_allclose(batch.point[k], single.point, rtol=0, atol=1e-15)
    assert batch.sbar[-2] == 0.0 and batch.sbar[-1] == path.duration


@pytest.mark.parametrize("name", ["helix", "involute", "raster"])
def test_one_point_with_a_hint_matches_brute_force_and_the_batch(name, raster):
    # The control loop's call (one point, the previous foot point as hint) takes the
    # scalar route; a batch takes the vectorised one. Both must find the true foot point.
    path, scale = PathAndOffsetScale(name, raster)
    rng = np.random.default_rng(11)
    count = 40
    sbar = rng.uniform(0.0, path.duration, count)
    # Two near the ends, with hints beyond them (clamped there).
    sbar[:2] = (0.02, path.duration - 0.02)
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    points = path.position(sbar) + scale * rng.uniform(0, 1, (count, 1)) * direction
    hints = sbar + rng.normal(scale=0.02, size=count)
    hints[:2] = (-0.1, path.duration + 0.1)
    batch = path.project(points, sbar_hint=hints)
    checked_outside = 0
    for k, p in enumerate(points):
        one = path.project(p, sbar_hint=hints[k])
        assert isinstance(one, Projection)
        _, expected_distance = BruteForceFoot(path, p)
        hint = min(max(hints[k], 0.0), path.duration)
        # The default window: its half-width is in arc length, from |p − P̄(hint)|.
        window = WindowHalfWidth(SPEED, DEFAULT_PERIOD,
                                 np.linalg.norm(p - path.position(hint))) / SPEED
        assert abs(one.sbar - hint) <= window
        # The global projection (checked against brute force above) is the true foot
        # point; where it lies in the window, the hinted one must find it to 1e-9 m.
        # (Against the brute force's own point the distance is compared instead: near a
        # flat minimum its bounded Brent stops up to 2e-9 m along the path from it.)
        true = path.project(p)
        if abs(true.sbar - hint) < window:
            np.testing.assert_allclose(one.point, true.point, rtol=0, atol=1e-9)
            assert one.distance <= expected_distance + 1e-15
        else:
            checked_outside += 1
        # Never farther than the vectorised route (its candidates are a subset).
        assert one.distance <= batch.distance[k] + 1e-12
        np.testing.assert_allclose(one.offset, p - one.point, atol=0)
        assert one.distance == pytest.approx(np.linalg.norm(one.offset), rel=1e-15)
        assert one.segment == path.segment(one.sbar)
        assert one.distance >= expected_distance - 1e-12
    # Most true foot points are in their window (the 1e-9 m check ran on them).
    assert checked_outside <= count // 4


def test_foot_point_is_orthogonal_and_consistent(raster):
    path, _ = raster
    rng = np.random.default_rng(3)
    sbar = rng.uniform(0.01, path.duration - 0.01, 50)
    points = path.position(sbar) + rng.uniform(-3e-4, 3e-4, (50, 3))
    batch = path.project(points, sbar_hint=sbar)
    assert isinstance(batch, ProjectionBatch) and len(batch) == 50
    tangent = path.velocity(batch.sbar) / SPEED
    # (p − P̄)·P̄' = 0 at an interior foot point; 1e-12 m is the Newton stop.
    np.testing.assert_allclose(np.sum(batch.offset * tangent, axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(batch.offset, points - batch.point, atol=0)
    np.testing.assert_allclose(batch.distance, np.linalg.norm(batch.offset, axis=1),
                               rtol=1e-15)
    np.testing.assert_array_equal(batch.segment, path.segment(batch.sbar))
    one = batch[4]
    assert isinstance(one, Projection)
    assert one.sbar == batch.sbar[4] and one.segment == batch.segment[4]


def test_hint_keeps_the_tool_on_its_own_pass(raster):
    path, ranges = raster
    sbar_of = path.control_sbar
    pass_index = 2
    first, last = ranges[pass_index]
    start, end = sbar_of[first], sbar_of[last]
    # Tool offset 1.2 mm towards the next pass, i.e. 0.8 mm from it: the global nearest
    # point is on the next pass, the tool's own pass is 1.2 mm away.
    offset = np.array([0.0, 1.2e-3, 0.0])
    margin = 0.5  # s of s̄ kept from the turns (4 mm at 8 mm/s)
    hint = start + margin
    snapped_globally = 0
    samples = np.arange(start + margin, end - margin, 0.004)
    for sbar_true in samples:
        p = path.position(sbar_true) + offset
        p[2] = Surface(p[0], p[1])  # the tool rides the surface
        foot = path.project(p, sbar_hint=hint)
        assert start <= foot.sbar <= end, f"snapped to another pass at s̄={sbar_true}"
        assert abs(foot.point[1] - pass_index * PASS_SPACING) < 1e-9
        if not start <= path.project(p).sbar <= end:
            snapped_globally += 1
        hint = foot.sbar
    # The test has teeth: without the hint the nearest point is on the neighbour pass,
    # 0.8 mm away against 1.2 mm, at every sample (4 mm from the turns, the neighbour
    # pass is straight and parallel there).
    assert snapped_globally == len(samples)


def test_far_tool_reacquires_the_global_nearest_point(raster):
    path, ranges = raster
    # 0.2 m beyond the turn between passes 3 and 4 (that turn's apex is the nearest
    # point), while the hint sits at the start of pass 0.
    apex_y = 3.5 * PASS_SPACING
    p = np.array([PASS_LENGTH + 0.2, apex_y, Surface(PASS_LENGTH, apex_y)])
    hint = path.control_sbar[ranges[0][0]] + 0.5
    expected_point, expected_distance = BruteForceFoot(path, p)
    foot = path.project(p, sbar_hint=hint)
    np.testing.assert_allclose(foot.point, expected_point, rtol=0, atol=1e-9)
    assert foot.distance == pytest.approx(expected_distance, abs=1e-12)
    # Sanity: ~0.2 m less the turn radius; the 10-point spline of the semicircle is off
    # the circle by O(10 µm).
    assert foot.distance == pytest.approx(0.2 - 0.5 * PASS_SPACING, abs=1e-4)
    # With re-acquire disabled the result stays in the window around the hint (2 mm of
    # path given, in metres of arc length).
    stuck = path.project(p, sbar_hint=hint, window=0.002, reacquire_distance=1.0)
    assert abs(stuck.sbar - hint) <= 0.002 / SPEED + 1e-9
    assert stuck.distance > foot.distance + 0.01


def test_projection_input_errors(raster):
    path, _ = raster
    with pytest.raises(ValueError, match=r"shape \(3,\) or \(K, 3\)"):
        path.project(np.zeros(2))
    with pytest.raises(ValueError, match=r"non-finite value at index \(1,\)"):
        path.project(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="window"):
        path.project(np.zeros(3), sbar_hint=0.0, window=0.0)
    with pytest.raises(ValueError, match=r"non-finite value at index \(1, 2\)"):
        path.project(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.inf]]))
    with pytest.raises(ValueError, match="sbar_hint: non-finite value at index 1"):
        path.project(np.zeros((2, 3)), sbar_hint=np.array([0.0, np.inf]))


def Hairpin(gap):
    """Two straight legs along x (y = 0 out, y = gap back), 0.1 m long, 1 mm apart in
    points, joined by a semicircle of radius gap / 2 beyond x = 0.1 m."""
    x = np.linspace(0.0, 0.1, 101)
    angle = np.linspace(-np.pi / 2, np.pi / 2, 17)[1:-1]
    turn = np.column_stack([0.1 + 0.5 * gap * np.cos(angle),
                            0.5 * gap + 0.5 * gap * np.sin(angle)])
    xy = np.vstack([np.column_stack([x, 0 * x]), turn,
                    np.column_stack([x[::-1], gap + 0 * x])])
    return np.column_stack([xy, np.zeros(len(xy))])


@pytest.mark.parametrize("ratio", [0.99, 1.01], ids=["just_below", "just_beyond"])
def test_reacquire_threshold_is_the_reacquire_distance(ratio):
    # The tool between the legs of a hairpin 15 mm wide, beside the middle of the outward
    # leg at ratio · DEFAULT_REACQUIRE_DISTANCE (10 mm) from it, the hint on that leg.
    # The return leg is then 15 − 10 = 5 mm away: nearer, but the window around the hint
    # (at most WINDOW_MAXIMUM = 4 mm of path) holds only the outward leg. Just below the distance the
    # windowed foot point must be kept (the tool stays on its own pass); just beyond it
    # the global search runs and its nearer foot point on the return leg is taken.
    gap = 0.015
    path = DesiredPath.from_points(Hairpin(gap), SPEED)
    d = ratio * DEFAULT_REACQUIRE_DISTANCE
    p = np.array([0.05, d, 0.0])
    hint = 0.05 / SPEED  # s̄ of x = 50 mm on the outward leg
    foot = path.project(p, sbar_hint=hint)
    # The legs are straight to round-off 50 knots away from the turn (a not-a-knot
    # spline's disturbance decays by 2 − √3 per knot), so the foot points are exact.
    if ratio < 1:
        np.testing.assert_allclose(foot.point, [0.05, 0.0, 0.0], rtol=0, atol=1e-9)
        assert foot.distance == pytest.approx(d, abs=1e-9)
        assert abs(foot.sbar - hint) <= WINDOW_MAXIMUM / SPEED
    else:
        np.testing.assert_allclose(foot.point, [0.05, gap, 0.0], rtol=0, atol=1e-9)
        assert foot.distance == pytest.approx(gap - d, abs=1e-9)
        # On the return leg: past the outward leg and the turn.
        assert foot.sbar > (0.1 + np.pi * gap / 2) / SPEED
