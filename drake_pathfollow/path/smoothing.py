"""Measured control points smoothed before the path is built through them
(``path.smoothing``).

A spline through every point of a scan follows its noise: 10 µm of noise on points
0.5 mm apart bends the path at radii of a few mm between them, which the speed plan must
slow the tool for (a 20 mm/s stroke ran at 3.4 mm/s on average, for joint 4's
acceleration), and 30 µm makes it refuse the path. Smoothing replaces each point by a
least-squares fit of all of them near it, so noise shorter than the smoothing length is
averaged out while the part's shape, longer than it, is kept.

The fit is a penalised regression spline (a P-spline): cubic B-splines on knots spaced
the smoothing length apart along the points' chord length (made again on the fit's own,
see SmoothPoints), fitted to the points by least squares with a small penalty on the
coefficients' second differences. Its cost is linear in the number of points and its
conditioning does not depend on their density (unlike a smoothing spline's penalty,
which for a 10⁵-point scan is 10¹² times its data term); the penalty only decides what a
knot interval without points gets (across a gap in the scan). Normals, when given, are
fitted on the same knots and made unit again: the tool's orientation is smoothed over
the same length as its position.

Where the path bends tighter than the length, the knots are closer: a radius apart
(_BEND_SPACING), as the fit before measured the bend. A raster's 2 mm U-turns smoothed
over 4 mm are then kept within 0.04 mm instead of cut by 0.52 mm; the price is that
noise in such a bend is averaged over fewer points, so the speed plan may slow the tool
there. Knots are never closer than MIN_SPACING_POINTS of the points' spacing (a shorter
length is widened to that). A point far from its neighbours' running median (a spike:
dust, a reflection; OUTLIER_FACTOR) is left out of the fit, so that it is neither
averaged into its neighbours nor taken for a bend.

Each point keeps its row: the smoothed points are as many, in the same order (an exact
repeat stays a repeat, which DesiredPath then drops with its warning), and a closed path
stays closed (periodic B-splines, its last point its first).
"""

import math
from dataclasses import dataclass

import numpy as np
import scipy.ndimage
import scipy.sparse
import scipy.sparse.linalg
from scipy.interpolate import BSpline

# The largest path.smoothing, m: a smoothing length beyond this would take away any part
# a cell works on (and is most likely a length in mm).
MAX_SMOOTHING = 0.05
# The second-difference penalty, relative to the points one coefficient weighs: small
# enough to leave the fit the data's wherever there are points (at 1e-4 it flattened a
# clean helix by 0.17 µm over 5 mm knots, three times a cubic spline's own error; at
# 1e-6 by 8 nm), large enough to make the coefficients of an empty knot interval (a gap
# in the scan) defined.
_PENALTY = 1e-6
_DEGREE = 3
# Fits in all, each on the chord length of the one before (the first on the points')
# and with its knots closer where the one before bends tighter than the length.
_PARAMETER_PASSES = 4
# Knots in a bend: this many of its radius apart. Closer keeps it better and averages its
# noise over fewer points: on a raster of 2 mm U-turns with 10 µm of noise, smoothed over
# 4 mm, half a radius kept them within 0.035 mm but its noise held the plan to 7 mm/s
# (of 50), two radii within 0.11 mm at 49 mm/s, one within 0.055 mm at 33 mm/s (knots
# 4 mm apart throughout: cut by 0.52 mm, at 50 mm/s).
_BEND_SPACING = 1.0
# The closest knots: this many of the points' median spacing (fewer points than that in
# an interval average nothing, and knots closer than the points asked for 10^9 intervals
# of a 1 nm length), and the length over MAX_REFINEMENT.
MIN_SPACING_POINTS = 4.0
# A point farther from its neighbours' running median than this many times the
# distance of the points near it (and than the median of all) is an outlier (dust, a
# reflection): left out of the fits, so that it is neither averaged into its neighbours
# nor, bending the fit, taken for a bend to place knots in (a 3 mm spike smoothed over
# 5 mm was kept whole and the path reversed there). 3D Gaussian noise reaches 6 times its
# median distance with a probability far below 1e-9 a point.
OUTLIER_FACTOR = 6.0
# The running median's half width (points: robust to two outliers in a row), and the
# half width of the window the distances' own median is taken over.
_OUTLIER_RUN = 2
_OUTLIER_WINDOW = 10
_OUTLIER_FLOOR = 0.1
_MAX_REFINEMENT = 16.0
# Newton steps of each point's projection onto the fit (quadratic convergence from a
# parameter within the noise of the nearest point's).
_PROJECTION_STEPS = 4


@dataclass(frozen=True)
class SmoothingReport:
    """How far the smoothed path is from the points (m: each point's distance from the
    fitted curve), and the row of the farthest (an index into the points given)."""

    length: float
    deviation_rms: float
    deviation_max: float
    farthest_index: int
    # How a message names that point ("line 95" of a points file; "" for a generated
    # path's, named by its index).
    farthest: str = ""
    # Points left out of the fit as outliers (OUTLIER_FACTOR).
    outliers: int = 0
    # The offset applied to the smoothed points afterwards (path.lift, m): the distances
    # are the smoothed path's before it.
    lift: float = 0.0


def SmoothPoints(points, normals, length: float, *, closed: bool):
    """(points, normals or None, SmoothingReport): ``points`` (N, 3) and ``normals`` (N, 3
    or None) replaced by the P-spline fit over ``length`` (m) evaluated at each point's
    chord length, the normals made unit. ``closed``: the path's last point is its first
    (the fit periodic, the seam kept).

    Raises:
        ValueError: length not in (0, MAX_SMOOTHING], or points that are not finite
            (checked and named by the path's own checks: the caller smooths only
            finite points).
    """
    if not (math.isfinite(length) and 0.0 < length <= MAX_SMOOTHING):
        raise ValueError(f"path.smoothing must be in (0, {MAX_SMOOTHING:g}] m, got {length}")
    points = np.asarray(points, dtype=float)
    if not np.all(np.isfinite(points)):
        raise ValueError("SmoothPoints: points must be finite")
    columns = [points]
    if normals is not None:
        normals = np.asarray(normals, dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            columns.append(normals / np.linalg.norm(normals, axis=1)[:, None])
    values = np.hstack(columns)
    # The points' own chord length is no measure of where they are along the part once
    # their noise is comparable with their spacing (10 µm of noise on points 5 µm apart
    # made it five times the path's length, and the knots 2 mm of it apart 0.4 mm of
    # path): the fit is made again on the chord length of the fitted points, which
    # converges to their arc length (PARAMETER_PASSES in all).
    # Bends tighter than the length would be cut (a 2 mm U-turn smoothed over 4 mm moved
    # 0.46 mm in): each pass after the first also places the knots closer where the one
    # before bends, BEND_SPACING of its radius apart (_Breaks).
    fitted, curve = points, None
    spacing = MedianSpacing(points)
    # Knots closer than the points can support average nothing.
    length = max(length, min(MIN_SPACING_POINTS * spacing, MAX_SMOOTHING))
    kept = (~_Outliers(points, closed, spacing) if len(points) > 2 * _OUTLIER_WINDOW
            else np.ones(len(points), dtype=bool))
    for _ in range(_PARAMETER_PASSES):
        u = _ChordLength(fitted[:, :3])
        total = float(u[-1])
        if total <= 0.0:
            raise ValueError("SmoothPoints: the points do not span any length")
        curvature = None if curve is None else _Curvature(curve, u)
        knots = _Knots(_Breaks(u, total, length, spacing, curvature, closed), closed)
        basis = _Basis(u, total, knots, closed)
        coefficients = _Fit(basis[kept], values[kept], closed)
        fitted = basis @ coefficients
        curve = _Curve(knots, coefficients[:, :3], closed)
    smoothed = fitted[:, :3]
    if closed:
        smoothed[-1] = smoothed[0]
    smoothed_normals = None
    if normals is not None:
        smoothed_normals = fitted[:, 3:]
        norm = np.linalg.norm(smoothed_normals, axis=1)
        # A normal that averages to nothing (normals flipping back and forth) is the
        # path's checks' to refuse, as the given ones would be.
        smoothed_normals = np.where(norm[:, None] > 0, smoothed_normals
                                    / np.where(norm > 0, norm, 1.0)[:, None], 0.0)
        if closed:
            smoothed_normals[-1] = smoothed_normals[0]
    deviation = _DistanceToCurve(points, u, total, curve, closed)
    farthest = int(np.argmax(deviation))
    report = SmoothingReport(length=float(length),
                             deviation_rms=float(np.sqrt(np.mean(deviation ** 2))),
                             deviation_max=float(deviation[farthest]),
                             farthest_index=farthest,
                             outliers=int(np.count_nonzero(~kept)))
    return smoothed, smoothed_normals, report


def MedianSpacing(points) -> float:
    """The median distance between consecutive points, exact repeats left out (0 when
    all are repeats)."""
    chords = np.linalg.norm(np.diff(np.asarray(points, dtype=float), axis=0), axis=1)
    chords = chords[chords > 0]
    return float(np.median(chords)) if len(chords) else 0.0


def _ChordLength(points):
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0),
                                                           axis=1))])


def _Outliers(points, closed: bool, spacing: float):
    """Which points (``spacing``: their MedianSpacing) are outliers: farther from the running median of the 5 around them
    (each coordinate's) than OUTLIER_FACTOR times both that distance's median over the
    21 points around (a bend moves many neighbours alike, a spike one or two) and its
    median over all. Judged on the points, before any fit: a fit bends towards a spike
    and its neighbours with it (a 3 mm spike smoothed over 5 mm pulled the fit 1.6 mm
    up and its neighbours 0.4-1 mm, hiding it in their scale)."""
    mode = "wrap" if closed else "nearest"
    rows = points[:-1] if closed else points  # a loop's last point is its first
    median = scipy.ndimage.median_filter(rows, size=(2 * _OUTLIER_RUN + 1, 1), mode=mode)
    distance = np.linalg.norm(rows - median, axis=1)
    local = scipy.ndimage.median_filter(distance, size=2 * _OUTLIER_WINDOW + 1, mode=mode)
    # A floor for points without noise, whose distances are their path's own geometry
    # (where a raster's pass meets its U-turn, 20 µm against none around): a tenth of
    # their spacing.
    floor = _OUTLIER_FLOOR * spacing
    outliers = distance > OUTLIER_FACTOR * np.maximum(np.maximum(local, np.median(distance)),
                                                      floor)
    return np.append(outliers, outliers[0]) if closed else outliers


def _Curve(knots, coefficients, closed: bool) -> BSpline:
    """The fitted curve: periodic coefficients laid out over the extended knots."""
    if closed:
        count = len(knots) - _DEGREE - 1
        coefficients = coefficients[np.arange(count) % len(coefficients)]
    return BSpline(knots, coefficients, _DEGREE)


def _Curvature(curve: BSpline, u):
    """|P' x P''| / |P'|^3 of ``curve`` at ``u``, 1/m."""
    d1, d2 = curve(u, 1), curve(u, 2)
    speed = np.linalg.norm(d1, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        curvature = np.linalg.norm(np.cross(d1, d2), axis=1) / speed ** 3
    return np.where(np.isfinite(curvature), curvature, 0.0)


def _Breaks(u, total: float, length: float, spacing: float, curvature,
            closed: bool):
    """The knots' positions over [0, total] (both ends included): ``length`` apart, and
    where ``curvature`` (1/m at ``u``, None: uniform) bends tighter, BEND_SPACING of the
    radius apart, over ``length`` either side of the bend (the fit that measured it had
    cut the bend short); never closer than MIN_SPACING_POINTS of the points' median
    ``spacing`` or 1/MAX_REFINEMENT of the length."""
    closest = min(length, max(length / _MAX_REFINEMENT, MIN_SPACING_POINTS * spacing))
    if curvature is None:
        density = np.full(len(u), 1.0 / length)
    else:
        wanted = np.clip(_BEND_SPACING / np.maximum(curvature, 1e-12), closest, length)
        # The densest within ``length`` either side: a running maximum on a grid a
        # tenth of the length apart (no finer than the points), read back at the points.
        step = max(length / 10.0, spacing)
        grid = np.linspace(0.0, total, max(2, int(math.ceil(total / step)) + 1))
        on_grid = scipy.ndimage.maximum_filter1d(
            np.interp(grid, u, 1.0 / wanted), size=2 * int(math.ceil(length / step)) + 1,
            mode="wrap" if closed else "nearest")
        density = np.maximum(np.interp(u, grid, on_grid), 1.0 / wanted)
    # Knots where the cumulative density crosses whole numbers.
    cumulative = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1])
                                                  * np.diff(u))])
    intervals = max(1, int(math.ceil(cumulative[-1])))
    breaks = np.interp(np.linspace(0.0, cumulative[-1], intervals + 1), cumulative, u)
    breaks[0], breaks[-1] = 0.0, total
    return breaks


def _Knots(breaks, closed: bool):
    """Cubic B-spline knots on ``breaks``: clamped at both ends, or periodic (the
    breaks' first and last intervals continued round the loop)."""
    k = _DEGREE
    if not closed:
        return np.concatenate([np.full(k, breaks[0]), breaks, np.full(k, breaks[-1])])
    # A periodic basis needs more intervals than its degree to be one.
    if len(breaks) - 1 < k + 1:
        breaks = np.linspace(breaks[0], breaks[-1], k + 2)
    period = breaks[-1] - breaks[0]
    m = len(breaks) - 1
    return np.concatenate([breaks[m - k:m] - period, breaks, breaks[1:k + 1] + period])


def _DistanceToCurve(points, u, total: float, curve: BSpline, closed: bool):
    """Each point's distance from the fitted curve (its nearest point, by Newton's
    method from its own parameter ``u``): how far the path is from it. Not the distance
    to its own smoothed point, which also counts how far along the curve the fit put
    it (10 µm of noise on points 5 µm apart read as 21 µm rms of it)."""
    first, second = curve.derivative(1), curve.derivative(2)
    start = np.linalg.norm(curve(np.minimum(u, total)) - points, axis=1)
    t = np.array(u, dtype=float)
    for _ in range(_PROJECTION_STEPS):
        offset = curve(t) - points
        d1, d2 = first(t), second(t)
        slope = np.einsum("ij,ij->i", offset, d1)
        curvature = np.einsum("ij,ij->i", d1, d1) + np.einsum("ij,ij->i", offset, d2)
        t = t - slope / np.where(curvature > 0, curvature, np.inf)
        t = np.mod(t, total) if closed else np.clip(t, 0.0, total)
    # Newton from a point's own parameter is a descent to the nearest point near it;
    # never a longer distance than that parameter's.
    return np.minimum(np.linalg.norm(curve(t) - points, axis=1), start)


def _Basis(u, total: float, knots, closed: bool):
    """The sparse design matrix of the cubic B-splines on ``knots`` (_Knots) at ``u``;
    periodic (the coefficients one per interval, the basis folded onto them) when
    ``closed``."""
    k = _DEGREE
    if closed:
        intervals = len(knots) - 2 * k - 1
        # The last point (u = total) is the first: evaluated at 0, where the basis is.
        design = BSpline.design_matrix(np.where(u >= total, 0.0, u), knots, k).tocoo()
        # Coefficient j + intervals is coefficient j.
        return scipy.sparse.csr_matrix(
            (design.data, (design.row, design.col % intervals)),
            shape=(len(u), intervals))
    # The last point sits on the last knot: a hair inside, as the basis is half-open.
    inside = np.minimum(u, np.nextafter(total, 0.0))
    return BSpline.design_matrix(inside, knots, k).tocsr()


def _Fit(basis, values, closed: bool):
    """The coefficients of the penalised least-squares fit of ``values`` (N, d) on
    ``basis``."""
    count = basis.shape[1]
    if closed:
        # Second differences round the loop.
        rows = np.arange(count)
        second = scipy.sparse.csr_matrix(
            (np.tile([1.0, -2.0, 1.0], count),
             (np.repeat(rows, 3), np.stack([rows, (rows + 1) % count,
                                            (rows + 2) % count], axis=1).ravel())),
            shape=(count, count))
    else:
        second = scipy.sparse.diags([1.0, -2.0, 1.0], [0, 1, 2],
                                    shape=(max(count - 2, 1), count))
    gram = (basis.T @ basis).tocsc()
    # Scaled by the points each coefficient weighs, so the penalty's share does not
    # change with the points' density.
    weight = _PENALTY * basis.shape[0] / count
    system = (gram + weight * (second.T @ second)).tocsc()
    return scipy.sparse.linalg.splu(system).solve(np.asarray(basis.T @ values))
