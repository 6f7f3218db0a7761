"""Measured control points smoothed before the path is built through them
(``path.smoothing``).

A spline through every point of a scan follows its noise: 10 µm of noise on points
0.5 mm apart bends the path at radii of a few mm between them, which the speed plan must
slow the tool for (a 20 mm/s run planned at 1.7 mm/s by joint 4's acceleration) and 30 µm
makes it refuse the path. Smoothing replaces each point by a least-squares fit of all of
them near it, so noise shorter than the smoothing length is averaged out while the
part's shape, longer than it, is kept.

The fit is a penalised regression spline (a P-spline): cubic B-splines on knots spaced
the smoothing length apart along the points' chord length (made again on the fit's own, see SmoothPoints), fitted to the points by
least squares with a small penalty on the coefficients' second differences. Its cost is
linear in the number of points and its conditioning does not depend on their density
(unlike a smoothing spline's penalty, which for a 10⁵-point scan is 10¹² times its data
term); the penalty only decides what a knot interval without points gets (a straight
fill across a gap in the scan). Normals, when given, are fitted on the same knots and made
unit again: the tool's orientation is smoothed over the same length as its position.

Each point keeps its row: the smoothed points are as many, in the same order (an exact
repeat stays a repeat, which DesiredPath then drops with its warning), and a closed path
stays closed (periodic B-splines, its last point its first).
"""

import math
from dataclasses import dataclass

import numpy as np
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
# Fits in all, each on the chord length of the one before (the first on the points').
_PARAMETER_PASSES = 3
# Newton steps of each point's projection onto the fit (quadratic convergence from a
# parameter within the noise of the nearest point's).
_PROJECTION_STEPS = 4


@dataclass(frozen=True)
class SmoothingReport:
    """How far smoothing moved the points (m), and the row of the one moved farthest
    (an index into the points given)."""

    length: float
    deviation_rms: float
    deviation_max: float
    farthest_index: int
    # How a message names that point ("line 95" of a points file; "" for a generated
    # path's, named by its index).
    farthest: str = ""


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
    fitted = points
    for _ in range(_PARAMETER_PASSES):
        u = _ChordLength(fitted[:, :3])
        total = float(u[-1])
        if total <= 0.0:
            raise ValueError("SmoothPoints: the points do not span any length")
        basis, knots = _Basis(u, total, length, closed)
        coefficients = _Fit(basis, values, closed)
        fitted = basis @ coefficients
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
    deviation = _DistanceToCurve(points, u, total, knots, coefficients[:, :3], closed)
    farthest = int(np.argmax(deviation))
    report = SmoothingReport(length=float(length),
                             deviation_rms=float(np.sqrt(np.mean(deviation ** 2))),
                             deviation_max=float(deviation[farthest]),
                             farthest_index=farthest)
    return smoothed, smoothed_normals, report


def _ChordLength(points):
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0),
                                                           axis=1))])


def _DistanceToCurve(points, u, total: float, knots, coefficients, closed: bool):
    """Each point's distance from the fitted curve (its nearest point, by Newton's
    method from its own parameter ``u``): how far the path is from it. Not the distance
    to its own smoothed point, which also counts how far along the curve the fit put
    it (10 µm of noise on points 5 µm apart read as 21 µm rms of it)."""
    if closed:
        # The periodic coefficients laid out over the extended knots.
        count = len(knots) - _DEGREE - 1
        coefficients = coefficients[np.arange(count) % len(coefficients)]
    curve = BSpline(knots, coefficients, _DEGREE)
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


def _Basis(u, total: float, length: float, closed: bool):
    """(the sparse design matrix of cubic B-splines at ``u``, their knots): knots
    ``length`` apart at most, uniform over [0, total]; periodic (the coefficients one
    per interval, the basis folded onto them) when ``closed``."""
    k = _DEGREE
    intervals = max(1, int(math.ceil(total / length)))
    if closed:
        # A periodic basis needs more intervals than its degree to be one.
        intervals = max(intervals, k + 1)
        step = total / intervals
        knots = step * np.arange(-k, intervals + k + 1)
        # The last point (u = total) is the first: evaluated at 0, where the basis is.
        design = BSpline.design_matrix(np.where(u >= total, 0.0, u), knots, k).tocoo()
        # Coefficient j + intervals is coefficient j.
        design = scipy.sparse.csr_matrix(
            (design.data, (design.row, design.col % intervals)),
            shape=(len(u), intervals))
        return design, knots
    knots = np.concatenate([np.zeros(k), np.linspace(0.0, total, intervals + 1),
                            np.full(k, total)])
    # The last point sits on the last knot: a hair inside, as the basis is half-open.
    inside = np.minimum(u, np.nextafter(total, 0.0))
    return BSpline.design_matrix(inside, knots, k).tocsr(), knots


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
