"""Foot point of the tool on the desired path (paper §3.2, DESIGN.md §3).

The paper takes the nearest of a set of samples, so its s̄_c is only as good as the
sample spacing. Here:

1. Candidates: the nearest samples of P̄ (knots and midpoints of its segments, uniform
   in s̄) from a scipy cKDTree.
2. With a hint (the previous s̄_c) only candidates within the window count: |s̄ − hint|·v
   ≤ window, a half-width in arc length (m), plus the hint itself, and the refined s̄_c
   stays inside the window; if none of the KD-tree's nearest samples lies in the window,
   the window's samples are searched directly (numpy, no Python loop over samples).
   The window is the caller's (m) or, by default, WindowHalfWidth's rule from what the
   foot point can do in one control tick and the tool's error (see the constants below):
   it is never more than WINDOW_MAXIMUM = 4 mm of path, so on a raster whose passes lie
   2 mm apart the window never reaches a neighbouring pass except through the U-turn
   joining them, whatever the path speed (a window fixed in s̄ held 0.25 s = 25 mm of
   path at 100 mm/s, and s̄_c jumped passes). Among the refined minima in the window the
   nearest wins, but one within CONTINUITY_TOLERANCE of its distance and nearer the hint
   along the path is preferred: the foot point stays continuous where two stretches of
   the path are as near as each other.
3. Re-acquire: when the windowed foot point is farther from p than reacquire_distance,
   the global search (no window) is run too and its foot point is taken if it is closer.
   So a tool pushed far off (or started anywhere) finds the path again.
4. Each candidate is refined by Newton on g(s̄) = (P̄(s̄) − p)·P̄'(s̄) = 0 with
   g' = |P̄'|² + (P̄ − p)·P̄'', inside the bracket of ±2 sample spacings around it
   (crossing segment boundaries, clamped to [0, duration]); steps leaving the bracket
   are replaced by bisection, and the bracket keeps g(low) < 0 < g(high), so the result is
   a local minimum of the distance (or a bracket end). The closest refined candidate wins.
   Only candidates that are discrete minima (no farther than their two neighbouring
   samples) are refined, plus the nearest one.
5. Closed paths (P̄(duration) = P̄(0)): s̄ never wraps, so the seam is where a loop starts
   and ends. Without a hint the search is the windowed one around s̄ = 0 (the run
   starts there), with the re-acquire of step 3: a tool near the start of the loop
   projects onto its start, not onto its end at the same place. With a hint, a
   re-acquired foot point is not taken if the short way from the hint to it crosses the
   seam (|s̄ − hint| > duration / 2): neither the start of a loop jumps to its end nor
   the end back to its start.

Batches: p of shape (K, 3) (with a scalar or (K,) hint) gives a ProjectionBatch whose
fields are arrays; every step above is vectorised over the batch.

One point with a hint (the control loop's call, once per tick) takes a scalar route with
the same steps: the window's samples are few (4 mm of path at most), so
its discrete minima are found on that slice directly instead of through the KD-tree, and
Newton runs on plain floats. numpy's per-call overhead on 3-vectors dominated the
vectorised route there (benchmarks/results/path.md). The candidates are a superset of the
vectorised route's, so the foot point is the same or nearer.
Most ticks need not look at the samples at all: Newton from the hint comes first, and
where bounds of |P̄'|, |P̄''| and |P̄'''| over the window's segments prove that
g' = |P̄'|² + (P̄ − p)·P̄'' > 0 on the whole window, the distance has one minimum there
and every candidate would end on it (or on a bracket end farther from p): the hint's
root is the answer (PathProjector._UnimodalOne). Sharp bends within the window (a 2 mm
raster's U-turns), a tool far off the path and a foot point off a path end are left to
the candidates.
"""

import dataclasses
import math

import numpy as np
from scipy.spatial import cKDTree

# --- the search window around the hint, in arc length -----------------------------------
# Half-width w = clamp(WINDOW_TICK_FACTOR·v·period + WINDOW_ERROR_FACTOR·d, WINDOW_MINIMUM,
# WINDOW_MAXIMUM), m, with d the tool's distance from the path (WindowHalfWidth).
#
# Tick term. In one period the tool moves ≈ v·period; its foot point moves that times
# R/(R − d) at a bend of radius R with the tool at d on the inside (R/(R + d) outside).
# The tightest bends the window is for are a 2 mm raster's U-turns (R = 1 mm) with the
# cross-track error at most R/2 = 0.5 mm: a factor 2. Another 1.5 covers the tool
# moving faster than v while it catches up a lag: 3 in all.
WINDOW_TICK_FACTOR = 3.0
# Error term. A tool at d from the path inside a bend sharper than its radius (d > R)
# has two feet, one on each leg; at a right-angle corner they lie d before and d after
# the corner, so the foot point moves 2d when the tool crosses the bisector. The window
# holds both feet for corners of 90° and wider. (DesiredPath.project, without a last
# distance, takes d = |p − P̄(hint)|: then the true foot point, within that distance of p,
# lies within 2d of P̄(hint) wherever the path does not turn back within the window.)
WINDOW_ERROR_FACTOR = 2.0
# At least 1 mm: at the paper's 8 mm/s the tick term is 0.1 mm, while 1 mm holds the foot
# point's travel over 30 ticks there (a late or held measurement), the tool's jitter, and
# at least one sample of P̄ each side of the hint (the samples follow the knots, 0.8 mm
# apart on benchmarks/bench_path.py's 10⁴-point helix), so the window has minima of its
# own to start Newton from.
WINDOW_MINIMUM = 1e-3
# At most 4 mm: a 2 mm raster's passes are joined by U-turns of π·1 mm = 3.1 mm of path,
# and the point of the next pass beside the tool lies 2e + 3.1 mm along the path when the
# tool is e from the pass end, the previous pass's a whole pass length farther still
# (13 mm on 10 mm passes). A window of 4 mm reaches no neighbouring pass but through the
# U-turn the tool is taking, and it still holds the tick term up to v = 0.33 m/s (above
# that the foot point may trail the tool by a tick in the tightest bends; the fastest
# runs of the package are at 0.1 m/s, tests/test_projection_window.py goes to 0.2).
WINDOW_MAXIMUM = 4e-3
# Control period the default window assumes (the Projector's default), s.
DEFAULT_PERIOD = 0.004
# Two local minima of the distance closer than this (m) are the same to the measurement:
# the IRB 120's position repeatability is 0.01 mm. The one nearer the hint is taken.
CONTINUITY_TOLERANCE = 1e-5


def WindowHalfWidth(speed, period, distance):
    """Half-width of the search window around the hint, m (see the constants above).

    Args:
        speed: the path speed v, m/s.
        period: time since the hint was taken (the control period), s.
        distance: the tool's distance from the path, m: the last foot point's |p_DC|, or
            an upper bound of it. A scalar or an array (then the result is an array).
    """
    width = WINDOW_TICK_FACTOR * speed * period + WINDOW_ERROR_FACTOR * distance
    if isinstance(width, float) or np.ndim(width) == 0:
        return min(max(float(width), WINDOW_MINIMUM), WINDOW_MAXIMUM)
    return np.clip(width, WINDOW_MINIMUM, WINDOW_MAXIMUM)


def StartFootPoint(path, p_start, period: float = DEFAULT_PERIOD) -> float:
    """s̄ of the foot point a run's projection comes to rest on for a tool held at
    ``p_start``: from s̄ = 0 (Projector.StartAtPathStart), each step within the window
    of one control ``period`` (WindowHalfWidth) and never re-acquired, until it stops
    moving. The plan's warning of a start ahead along the path and the metrics' skipped
    start both use it, so that the two agree. s̄ never wraps: on a closed path a start
    behind the seam stays at 0."""
    p_start = np.asarray(p_start, dtype=float)
    sbar = 0.0
    distance = float(np.linalg.norm(p_start - path.position(0.0)))
    # The window is at least WINDOW_MINIMUM: the walk cannot take more steps than that.
    for _ in range(int(math.ceil(path.length / WINDOW_MINIMUM)) + 2):
        projection = path.project(p_start, sbar_hint=sbar,
                                  window=WindowHalfWidth(path.speed, period, distance),
                                  reacquire_distance=math.inf)
        if projection.sbar <= sbar + 1e-12:
            break
        sbar, distance = float(projection.sbar), float(projection.distance)
    return sbar


# Default distance beyond which the windowed foot point is distrusted and a global search
# runs, m. Larger than any tracking error the controller tolerates yet far below the size
# of a workpiece.
DEFAULT_REACQUIRE_DISTANCE = 0.01

# KD-tree candidates per point: global search, and windowed search (more, since some fall
# outside the window).
_GLOBAL_CANDIDATES = 8
_WINDOW_CANDIDATES = 16

# Half-width of each candidate's Newton bracket, in sample spacings. The continuous
# minimum next to a discrete minimum lies within one spacing; two leave margin.
_BRACKET_SAMPLES = 2

_MAXIMUM_NEWTON_ITERATIONS = 100


@dataclasses.dataclass(frozen=True, eq=False)
class Projection:
    """Foot point of one point p on P̄.

    sbar: s̄_c, s. point: p_D = P̄(s̄_c) in W, m, (3,). segment: index j of the P̄ segment.
    distance: |p − p_D|, m. offset: p_DC = p − p_D, m, (3,).
    """
    sbar: float
    point: np.ndarray
    segment: int
    distance: float
    offset: np.ndarray


def _MakeProjection(sbar, point, segment, distance, offset):
    """Projection(sbar, point, segment, distance, offset), built without the frozen
    dataclass's object.__setattr__ per field (half the cost; the scalar route builds
    one per control tick)."""
    projection = object.__new__(Projection)
    projection.__dict__.update(sbar=sbar, point=point, segment=segment, distance=distance,
                               offset=offset)
    return projection


@dataclasses.dataclass(frozen=True, eq=False)
class ProjectionBatch:
    """Foot points of K points: the fields of Projection as arrays (K,), (K, 3)."""
    sbar: np.ndarray
    point: np.ndarray
    segment: np.ndarray
    distance: np.ndarray
    offset: np.ndarray

    def __len__(self):
        return len(self.sbar)

    def __getitem__(self, index):
        return Projection(float(self.sbar[index]), self.point[index],
                          int(self.segment[index]), float(self.distance[index]),
                          self.offset[index])


# --- piecewise-cubic evaluation --------------------------------------------------------
def SegmentIndex(breaks, sbar):
    """Segment j of each s̄ (breaks[j] ≤ s̄ < breaks[j+1], the last segment closed)."""
    return np.clip(np.searchsorted(breaks, sbar, side="right") - 1, 0, len(breaks) - 2)


def EvaluateSpline(spline, sbar, order):
    """Derivative `order` (0..3) of a 3D scipy CubicSpline at s̄ (n,) -> (n, 3).

    Direct Horner evaluation on the coefficient array: cheaper than PPoly.__call__ for
    the small batches of a projection, and the same numbers.
    """
    return _EvaluatePiecewise(spline.x, spline.c, sbar, order)


def _EvaluatePiecewise(breaks, coefficients, sbar, order):
    segment = SegmentIndex(breaks, sbar)
    return _Horner(coefficients[:, segment], (sbar - breaks[segment])[..., None], order)


def EvaluateSpeed(spline, parameter, segment):
    """|dσ/dφ| at parameter (any shape) within the given segment (same shape)."""
    c = spline.c[:, segment]
    return np.linalg.norm(_Horner(c, (parameter - spline.x[segment])[..., None], 1),
                          axis=-1)


def _Horner(c, t, order):
    if order == 0:
        return ((c[0] * t + c[1]) * t + c[2]) * t + c[3]
    if order == 1:
        return (3 * c[0] * t + 2 * c[1]) * t + c[2]
    if order == 2:
        return 6 * c[0] * t + 2 * c[1]
    if order == 3:
        return np.broadcast_to(6 * c[0], np.broadcast_shapes(c[0].shape, t.shape)).copy()
    raise ValueError(f"order must be 0, 1, 2 or 3, got {order}")


def _PositionAndDerivatives(breaks, coefficients, sbar):
    segment = SegmentIndex(breaks, sbar)
    c = coefficients[:, segment]
    t = (sbar - breaks[segment])[:, None]
    position = ((c[0] * t + c[1]) * t + c[2]) * t + c[3]
    first = (3 * c[0] * t + 2 * c[1]) * t + c[2]
    second = 6 * c[0] * t + 2 * c[1]
    return position, first, second


# --- the projector ---------------------------------------------------------------------
class PathProjector:
    """Nearest-point queries on one P̄ (a scipy CubicSpline of s̄ with uniform knots)."""

    def __init__(self, spline, speed, closed=False):
        self._spline = spline
        self._closed = bool(closed)
        # scipy rebuilds x and c as arrays on every attribute access; keep them.
        self._breaks = np.asarray(spline.x)
        self._coefficients = np.asarray(spline.c)
        self._duration = float(spline.x[-1])
        number = 2 * (len(spline.x) - 1)
        self._sample_spacing = self._duration / number
        self._sample_sbar = self._duration * np.arange(number + 1) / number
        self._samples = EvaluateSpline(spline, self._sample_sbar, 0)
        self._tree = cKDTree(self._samples)
        # For the scalar route: breaks as floats, and the segment count; P̄'s knots are
        # uniform in s̄ (DesiredPath resamples at s_i = i·L/m), so a segment index is a
        # division, checked against the breaks for rounding.
        self._break_list = self._breaks.tolist()
        self._num_segments = len(self._break_list) - 1
        self._knot_spacing = self._duration / self._num_segments
        # Each segment's coefficients as a float tuple, made on first use (a tick touches
        # a few segments): _Cubic.
        self._cubics = [None] * self._num_segments
        # Per segment, bounds over its span for the scalar route's unimodality test and
        # Newton's convergence (_UnimodalOne): |P̄''| ≤ M (the norm of an affine function
        # of t peaks at an end), |P̄'| within M·h/2 of its value at the midpoint, so
        # between L and U, and |P̄'''| = J = |6a|. Stored as [−L, U, M, J] rows: one max
        # over a window's rows gives all four.
        width = np.diff(self._breaks)[:, None]
        a, b, c = self._coefficients[0], self._coefficients[1], self._coefficients[2]
        second = np.maximum(np.linalg.norm(2 * b, axis=1),
                            np.linalg.norm(6 * a * width + 2 * b, axis=1))
        half = 0.5 * width
        middle_speed = np.linalg.norm((3 * a * half + 2 * b) * half + c, axis=1)
        self._segment_bounds = np.column_stack([
            second * half[:, 0] - middle_speed, middle_speed + second * half[:, 0], second,
            np.linalg.norm(6 * a, axis=1)])
        # The s̄ span of the segments of the last window bounded, and their max −L, U, M, J.
        self._window_bounds = (math.inf, -math.inf, 0.0, 0.0, 0.0, 0.0)
        # Newton stops once a step moves the foot point less than 1e-13 m (far below
        # the 1e-9 m promised) or reaches the rounding of s̄ itself.
        self._step_tolerance = max(1e-13 / speed, 8 * np.finfo(float).eps * self._duration)
        self._speed = float(speed)
        self._default_tick_width = WINDOW_TICK_FACTOR * self._speed * DEFAULT_PERIOD

    def _Position(self, sbar):
        return _EvaluatePiecewise(self._breaks, self._coefficients, sbar, 0)

    @property
    def sample_sbar(self):
        return self._sample_sbar

    @property
    def samples(self):
        return self._samples

    def Project(self, p, sbar_hint, window, reacquire_distance):
        """Projection of p (3,) or ProjectionBatch of p (K, 3); see the module docstring.

        Args:
            p: (3,) or (K, 3), m.
            sbar_hint: None, or the previous s̄_c (scalar or (K,)), s.
            window: half-width of the search window around the hint in arc length, m
                (scalar, or (K,) for a batch), or None for WindowHalfWidth(v,
                DEFAULT_PERIOD, |p − P̄(hint)|) per point.
            reacquire_distance: m.
        """
        if (sbar_hint is not None
                and (isinstance(sbar_hint, float) or np.ndim(sbar_hint) == 0)
                and (p.shape if isinstance(p, np.ndarray) else np.shape(p)) == (3,)):
            one = self._ProjectOne(p, sbar_hint, window, reacquire_distance)
            if one is not None:
                return one
        points = np.asarray(p, dtype=float)
        single = points.ndim == 1
        if points.shape[-1:] != (3,) or points.ndim > 2:
            raise ValueError(f"p must have shape (3,) or (K, 3), got shape {points.shape}")
        points = np.atleast_2d(points)
        bad = np.argwhere(~np.isfinite(points))
        if len(bad):
            where = tuple(int(i) for i in bad[0][1:] if single) if single else tuple(
                int(i) for i in bad[0])
            raise ValueError(f"p: non-finite value at index {where}")
        if window is not None:
            width = np.asarray(window, dtype=float)
            if width.ndim > 1 or (width.ndim == 1 and (single or len(width) != len(points))):
                raise ValueError(f"window must be a scalar or of shape ({len(points)},) (m of "
                                 f"path per point), got shape {width.shape}")
            bad = np.flatnonzero(~(np.isfinite(np.atleast_1d(width))
                                   & (np.atleast_1d(width) > 0)))
            if len(bad):
                where = f" at index {int(bad[0])}" if width.ndim else ""
                raise ValueError(f"window must be a finite half-width > 0 m of path (arc "
                                 f"length, not s̄), got {float(np.atleast_1d(width)[bad[0]])}"
                                 f"{where}")
        if not reacquire_distance > 0:  # inf: never a global search
            raise ValueError(
                f"reacquire_distance must be a number > 0 m, got {reacquire_distance!r}")

        if sbar_hint is None and not self._closed:
            sbar, distance = self._Global(points)
        else:
            if sbar_hint is None:
                # A closed path: its start and end are the same place; the start wins.
                hints = np.zeros(len(points))
            else:
                hints = np.broadcast_to(np.asarray(sbar_hint, dtype=float),
                                        (len(points),))
            if not np.all(np.isfinite(hints)):
                raise ValueError(
                    f"sbar_hint: non-finite value at index "
                    f"{int(np.flatnonzero(~np.isfinite(hints))[0])}")
            hints = np.clip(hints, 0.0, self._duration)
            if window is None:
                width = WindowHalfWidth(
                    self._speed, DEFAULT_PERIOD,
                    np.linalg.norm(points - self._Position(hints), axis=1))
            width = np.broadcast_to(width, (len(points),))
            sbar, distance = self._Windowed(points, hints, width / self._speed)
            far = np.flatnonzero(distance > reacquire_distance)
            if len(far):
                global_sbar, global_distance = self._Global(points[far])
                closer = global_distance < distance[far]
                if self._closed and sbar_hint is not None:
                    closer &= (np.abs(global_sbar - hints[far]) <= 0.5 * self._duration)
                sbar[far[closer]] = global_sbar[closer]

        foot = self._Position(sbar)
        offset = points - foot
        distance = np.linalg.norm(offset, axis=1)
        segment = SegmentIndex(self._breaks, sbar)
        if single:
            return Projection(float(sbar[0]), foot[0], int(segment[0]), float(distance[0]),
                              offset[0])
        return ProjectionBatch(sbar, foot, segment, distance, offset)

    def _Global(self, points):
        count = min(_GLOBAL_CANDIDATES, len(self._samples))
        _, index = self._tree.query(points, k=count)
        index = np.reshape(index, (len(points), count))
        valid = self._DiscreteMinima(points, index, np.ones(index.shape, dtype=bool))
        return self._RefineBest(points, self._sample_sbar[index], valid,
                                np.zeros(len(points)), np.full(len(points), self._duration))

    def _Windowed(self, points, hints, window):
        """Foot points within |s̄ − hint| ≤ window (s̄, (K,)) of each row's hint."""
        count = min(_WINDOW_CANDIDATES, len(self._samples))
        _, index = self._tree.query(points, k=count)
        index = np.reshape(index, (len(points), count))
        valid = np.abs(self._sample_sbar[index] - hints[:, None]) <= window[:, None]
        for row in np.flatnonzero(~np.any(valid, axis=1)):
            # None of the globally nearest samples is in the window: search the window.
            first = max(0, int(np.ceil((hints[row] - window[row]) / self._sample_spacing)))
            last = min(len(self._samples) - 1,
                       int(np.floor((hints[row] + window[row]) / self._sample_spacing)))
            if last < first:
                first = last = int(round(hints[row] / self._sample_spacing))
            squared = np.sum((self._samples[first:last + 1] - points[row]) ** 2, axis=1)
            taken = min(count, len(squared))
            index[row, :taken] = first + np.argpartition(squared, taken - 1)[:taken]
            valid[row, :taken] = True
            valid[row, taken:] = False
        valid = self._DiscreteMinima(points, index, valid)
        candidates = np.hstack([hints[:, None], self._sample_sbar[index]])
        valid = np.hstack([np.ones((len(points), 1), dtype=bool), valid])
        return self._RefineBest(points, candidates, valid,
                                np.maximum(hints - window, 0.0),
                                np.minimum(hints + window, self._duration), hints)

    def _DiscreteMinima(self, points, index, valid):
        """Keeps the valid samples no farther from p than their two neighbours, and the
        nearest valid one. The others lie on a slope whose minimum another candidate
        reaches, so refining them would only cost Newton iterations."""
        last = len(self._samples) - 1
        def Squared(rows):
            return np.sum((self._samples[rows] - points[:, None, :]) ** 2, axis=2)
        squared = Squared(index)
        local = ((squared <= Squared(np.maximum(index - 1, 0)))
                 & (squared <= Squared(np.minimum(index + 1, last))))
        nearest = np.argmin(np.where(valid, squared, np.inf), axis=1)
        local[np.arange(len(points)), nearest] = True
        return valid & local

    def _RefineBest(self, points, candidates, valid, lowest, highest, hints=None):
        """Refines every valid candidate within [lowest, highest] of its row; the closest
        wins, or with hints the one nearest the hint among those within
        CONTINUITY_TOLERANCE of the closest."""
        rows, columns = np.nonzero(valid)
        start = np.clip(candidates[rows, columns], lowest[rows], highest[rows])
        reach = _BRACKET_SAMPLES * self._sample_spacing
        low = np.maximum(start - reach, lowest[rows])
        high = np.minimum(start + reach, highest[rows])
        refined = self._Newton(points[rows], start, low, high)
        distance = np.full(candidates.shape, np.inf)
        distance[rows, columns] = np.linalg.norm(
            self._Position(refined) - points[rows], axis=1)
        sbar = np.zeros(candidates.shape)
        sbar[rows, columns] = refined
        best = np.argmin(distance, axis=1)
        picked = np.arange(len(points))
        if hints is not None:
            # Continuity: of the true local minima (strictly inside their bracket) as near
            # as the nearest, the one nearest the hint.
            interior = np.zeros(candidates.shape, dtype=bool)
            interior[rows, columns] = (refined > low) & (refined < high)
            close = interior & (distance <= distance[picked, best][:, None]
                                + CONTINUITY_TOLERANCE)
            along = np.where(close, np.abs(sbar - hints[:, None]), np.inf)
            nearest = np.argmin(along, axis=1)
            switch = along[picked, nearest] < np.abs(sbar[picked, best] - hints)
            best = np.where(switch, nearest, best)
        return sbar[picked, best], distance[picked, best]

    def _Newton(self, points, start, low, high):
        """Local minimum of |P̄(s̄) − p| in [low, high] from start, per row."""
        def Gradient(sbar, rows):
            position, first, second = _PositionAndDerivatives(
                self._breaks, self._coefficients, sbar)
            residual = position - points[rows]
            return (np.sum(residual * first, axis=1),
                    np.sum(first * first, axis=1) + np.sum(residual * second, axis=1))

        everything = np.arange(len(start))
        low, high = low.copy(), high.copy()
        gradient_low, _ = Gradient(low, everything)
        gradient_high, _ = Gradient(high, everything)
        result = np.clip(start, low, high)
        # The distance grows from `low` (or falls up to `high`): the minimum of the bracket
        # is that end. If both hold, the bracket holds a maximum: keep the nearer end.
        at_low = gradient_low >= 0
        at_high = gradient_high <= 0
        result[at_low] = low[at_low]
        result[at_high] = high[at_high]
        both = np.flatnonzero(at_low & at_high)
        if len(both):
            distance_low = np.linalg.norm(
                self._Position(low[both]) - points[both], axis=1)
            distance_high = np.linalg.norm(
                self._Position(high[both]) - points[both], axis=1)
            result[both] = np.where(distance_low <= distance_high, low[both], high[both])

        active = np.flatnonzero(~(at_low | at_high))
        for _ in range(_MAXIMUM_NEWTON_ITERATIONS):
            if not len(active):
                break
            value = result[active]
            gradient, curvature = Gradient(value, active)
            high[active] = np.where(gradient > 0, value, high[active])
            low[active] = np.where(gradient <= 0, value, low[active])
            with np.errstate(divide="ignore", invalid="ignore"):
                newton = value - gradient / curvature
            inside = (curvature > 0) & (newton >= low[active]) & (newton <= high[active])
            update = np.where(inside, newton, 0.5 * (low[active] + high[active]))
            result[active] = update
            done = ((np.abs(update - value) <= self._step_tolerance)
                    | (high[active] - low[active] <= self._step_tolerance))
            active = active[~done]
        return result

    # --- the scalar route: one point, a hint ----------------------------------------
    def _ProjectOne(self, p, sbar_hint, window, reacquire_distance):
        """Projection of one point near its hint, or None where the vectorised route must
        answer (bad input, for its messages; a windowed foot point farther than
        reacquire_distance, for the global search).

        The hint's candidate first: Newton from the hint on its bracket. Where that root
        is bracketed and the distance provably has no other stationary point in the
        window (_UnimodalOne), every other candidate would end on the same root or on a
        bracket end farther from p, so the root is the answer without looking at the
        window's samples (most ticks). Otherwise all candidates are refined (_ScanOne).
        """
        x, y, z = p.tolist() if isinstance(p, np.ndarray) else p
        x, y, z = float(x), float(y), float(z)
        hint = float(sbar_hint)
        # One test for all four (a sum of finite numbers that overflows only sends the
        # point to the vectorised route).
        if not (math.isfinite(x + y + z + hint) and reacquire_distance > 0):
            return None
        duration = self._duration
        hint = min(max(hint, 0.0), duration)
        if window is None:
            # WindowHalfWidth(v, DEFAULT_PERIOD, |p − P̄(hint)|), on floats.
            hx, hy, hz = self._PointOne(hint)
            width = min(max(self._default_tick_width + WINDOW_ERROR_FACTOR * math.sqrt(
                (hx - x) ** 2 + (hy - y) ** 2 + (hz - z) ** 2), WINDOW_MINIMUM),
                WINDOW_MAXIMUM)
        elif isinstance(window, float) or np.ndim(window) == 0:
            width = float(window)
            if not (math.isfinite(width) and width > 0):
                return None
        else:
            return None
        window = width / self._speed
        lowest = max(hint - window, 0.0)
        highest = min(hint + window, duration)
        reach = _BRACKET_SAMPLES * self._sample_spacing
        low, high = max(hint - reach, lowest), min(hint + reach, highest)

        (sbar, point, segment, low_end, gradient_low, high_end, gradient_high,
         rate) = self._HintRootOne(x, y, z, hint, low, high, lowest, highest)
        if rate > 0:
            squared = (point[0] - x) ** 2 + (point[1] - y) ** 2 + (point[2] - z) ** 2
            # g(low) < 0 < g(high), so _NewtonOne's end tests would have let its
            # iteration run, the same as this one up to the early stop: known where an
            # end was evaluated (or an iterate beyond it, g rising), else from the other
            # end's g and g' ≥ rate on the window.
            below = (low_end > low and gradient_low is not None) or (
                gradient_low < 0 if gradient_low is not None
                else gradient_high - (high_end - low) * rate < 0)
            above = gradient_high is not None or (
                gradient_low + (high - low_end) * rate > 0)
            if below and above:
                return self._ResultOne(x, y, z, sbar, point, squared, reacquire_distance,
                                       segment)
            # The iteration stopped on a window end where g has the sign that makes it
            # a minimum (a tool beyond a path end): g keeps that sign over the window,
            # the distance falls towards that end, and the candidate nearest it ends
            # there too.
            if ((sbar == highest and low_end == highest and gradient_low is not None)
                    or (sbar == lowest and high_end == lowest
                        and gradient_high is not None)):
                return self._ResultOne(x, y, z, sbar, point, squared, reacquire_distance,
                                       segment)
        return self._ScanOne(x, y, z, hint, window, lowest, highest, reacquire_distance)

    def _ScanOne(self, x, y, z, hint, window, lowest, highest, reacquire_distance):
        """The window's candidates (the hint, the discrete minima of its samples, the
        nearest sample), each refined; the nearest wins, with the continuity rule."""
        spacing = self._sample_spacing
        last_sample = len(self._sample_sbar) - 1
        first = max(0, math.ceil((hint - window) / spacing))
        last = min(last_sample, math.floor((hint + window) / spacing))
        if last < first:
            first = last = min(max(round(hint / spacing), 0), last_sample)
        # The window's samples and one neighbour each side (for the discrete minima).
        lo = max(first - 1, 0)
        hi = min(last + 1, last_sample)
        d = self._samples[lo:hi + 1] - (x, y, z)
        squared = (d * d).sum(axis=1).tolist()
        candidates = [hint]
        nearest, nearest_squared = first, math.inf
        for i in range(first, last + 1):
            value = squared[i - lo]
            if value < nearest_squared:
                nearest, nearest_squared = i, value
            if (value <= squared[max(i - 1, 0) - lo]
                    and value <= squared[min(i + 1, last_sample) - lo]):
                candidates.append(self._sample_sbar[i])
        if self._sample_sbar[nearest] not in candidates:
            candidates.append(self._sample_sbar[nearest])

        reach = _BRACKET_SAMPLES * spacing
        refined = []
        best_sbar, best_squared, best_point = hint, math.inf, None
        for start in candidates:
            start = min(max(float(start), lowest), highest)
            low, high = max(start - reach, lowest), min(start + reach, highest)
            sbar = self._NewtonOne(x, y, z, start, low, high)
            point = self._PointOne(sbar)
            value = (point[0] - x) ** 2 + (point[1] - y) ** 2 + (point[2] - z) ** 2
            if low < sbar < high:
                # Strictly inside its bracket: a true local minimum (g = 0, g' > 0).
                refined.append((sbar, value, point))
            if value < best_squared:
                best_sbar, best_squared, best_point = sbar, value, point
        if refined:
            # Continuity: of the minima as near as the nearest, the one nearest the hint.
            close = (math.sqrt(best_squared) + CONTINUITY_TOLERANCE) ** 2
            along = abs(best_sbar - hint)
            for sbar, value, point in refined:
                if value <= close and abs(sbar - hint) < along:
                    best_sbar, best_squared, best_point = sbar, value, point
                    along = abs(sbar - hint)
        return self._ResultOne(x, y, z, best_sbar, best_point, best_squared,
                               reacquire_distance)

    def _ResultOne(self, x, y, z, sbar, point, squared, reacquire_distance, segment=None):
        """The Projection of p = (x, y, z) at s̄ (P̄(s̄) = point, |p − point|² =
        squared), or None beyond reacquire_distance."""
        distance = math.sqrt(squared)
        if distance > reacquire_distance:
            return None
        px, py, pz = point
        return _MakeProjection(sbar, np.array(point),
                               self._SegmentOne(sbar) if segment is None else segment,
                               distance, np.array((x - px, y - py, z - pz)))

    def _UnimodalOne(self, sbar, distance, lowest, highest):
        """(A lower bound > 0 of g' = |P̄'|² + (P̄ − p)·P̄'' on [lowest, highest], an upper
        bound of |g''| / 2g' there), given |P̄(s̄) − p| = distance at a s̄ of the window;
        (0, 0) where the segments' bounds give none.

        On the window |P̄ − p| ≤ r = distance + U·|s − s̄|, g' ≥ L² − r·M and
        |g''| = |3 P̄'·P̄'' + (P̄ − p)·P̄'''| ≤ 3 U·M + r·J (U, L, M, J: the bounds of
        __init__ over the window's segments). g' > 0 there means g rises through at most
        one root: the distance has one minimum in the window. Half of L² at least is
        asked, far above the rounding of the bounds; where the path bends too sharply
        for that within the window the scan runs instead.
        """
        cached = self._window_bounds
        if not cached[0] <= lowest <= highest <= cached[1]:
            # The window's segments and one more each side (no rounding check needed:
            # more segments only loosen the bounds); the next ticks' windows mostly lie
            # within them too.
            first = max(int(lowest / self._knot_spacing) - 1, 0)
            last = min(int(highest / self._knot_spacing) + 2, self._num_segments)
            cached = self._window_bounds = (
                self._break_list[first], self._break_list[last],
                *self._segment_bounds[first:last].max(axis=0).tolist())
        _, _, slowest, fastest, second, third = cached
        slowest = -slowest
        if slowest <= 0:
            return 0.0, 0.0
        farthest = distance + fastest * max(sbar - lowest, highest - sbar)
        rate = slowest * slowest - farthest * second
        if rate < 0.5 * slowest * slowest:
            return 0.0, 0.0
        return rate, (3 * fastest * second + farthest * third) / (2 * rate)

    def _SegmentOne(self, sbar):
        breaks = self._break_list
        j = min(max(int(sbar / self._knot_spacing), 0), self._num_segments - 1)
        while j > 0 and sbar < breaks[j]:
            j -= 1
        while j < self._num_segments - 1 and sbar >= breaks[j + 1]:
            j += 1
        return j

    def _Cubic(self, sbar):
        """(t, the segment's coefficients as floats, the segment j) at s̄ (_SegmentOne
        inlined): a, b, c, d of ((a·t + b)·t + c)·t + d (x y z each), then 3a, 2b, 6a."""
        breaks = self._break_list
        last = self._num_segments - 1
        j = min(max(int(sbar / self._knot_spacing), 0), last)
        while j > 0 and sbar < breaks[j]:
            j -= 1
        while j < last and sbar >= breaks[j + 1]:
            j += 1
        cubic = self._cubics[j]
        if cubic is None:
            (a0, a1, a2), (b0, b1, b2), (c0, c1, c2), (d0, d1, d2) = (
                self._coefficients[:, j, :].tolist())
            # With 3a, 2b and 6a for the derivatives ((3·a)·t is what 3·a·t computes).
            cubic = self._cubics[j] = (a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2,
                                       3 * a0, 3 * a1, 3 * a2, 2 * b0, 2 * b1, 2 * b2,
                                       6 * a0, 6 * a1, 6 * a2)
        return sbar - breaks[j], cubic, j

    def _PointOne(self, sbar, with_segment=False):
        """P̄(s̄) as a float 3-tuple (and its segment, with_segment)."""
        t, (a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2, *_), j = self._Cubic(sbar)
        point = (((a0 * t + b0) * t + c0) * t + d0, ((a1 * t + b1) * t + c1) * t + d1,
                 ((a2 * t + b2) * t + c2) * t + d2)
        return (point, j) if with_segment else point

    def _GradientOne(self, x, y, z, sbar):
        """g = (P̄ − p)·P̄' and g' = |P̄'|² + (P̄ − p)·P̄'' at s̄."""
        (t, (a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2, a30, a31, a32, b20, b21, b22,
             a60, a61, a62), _) = self._Cubic(sbar)
        r0 = ((a0 * t + b0) * t + c0) * t + d0 - x
        r1 = ((a1 * t + b1) * t + c1) * t + d1 - y
        r2 = ((a2 * t + b2) * t + c2) * t + d2 - z
        f0 = (a30 * t + b20) * t + c0
        f1 = (a31 * t + b21) * t + c1
        f2 = (a32 * t + b22) * t + c2
        s0 = a60 * t + b20
        s1 = a61 * t + b21
        s2 = a62 * t + b22
        return (r0 * f0 + r1 * f1 + r2 * f2,
                f0 * f0 + f1 * f1 + f2 * f2 + r0 * s0 + r1 * s1 + r2 * s2)

    def _NewtonOne(self, x, y, z, start, low, high):
        """_Newton for one point, on floats (the same bracket and steps)."""
        gradient_low, _ = self._GradientOne(x, y, z, low)
        gradient_high, _ = self._GradientOne(x, y, z, high)
        at_low = gradient_low >= 0
        at_high = gradient_high <= 0
        if at_low and at_high:
            pl, ph = self._PointOne(low), self._PointOne(high)
            distance_low = math.dist(pl, (x, y, z))
            distance_high = math.dist(ph, (x, y, z))
            return low if distance_low <= distance_high else high
        if at_low:
            return low
        if at_high:
            return high
        return self._HintRootOne(x, y, z, start, low, high)[0]

    def _HintRootOne(self, x, y, z, start, low, high, lowest=None, highest=None):
        """_NewtonOne's iteration without its end tests: (s̄, P̄(s̄) (a float 3-tuple),
        its segment, the final bracket's low end, g there, its high end, g there, rate),
        g None at an end never evaluated.

        With the window [lowest, highest]: rate is _UnimodalOne's bound of g' there from
        the distance at the start, 0 (and the iteration not run) where it has none; and
        Newton stops as soon as its error bound after a step δ, K·δ²·1.3 (K
        _UnimodalOne's bound of |g''|/2g'), is below 1 % of the step tolerance: one
        evaluation before the step itself is (1e-15 m from where that stops).
        Without the window: rate 0, the plain iteration.

        _GradientOne inlined, the segment kept while the iterates stay on it (the
        control loop's time goes here).
        """
        gradient_low = gradient_high = None
        value = min(max(start, low), high)
        tolerance = self._step_tolerance
        segment_start = segment_end = math.inf
        rate = converged = 0.0
        for iteration in range(_MAXIMUM_NEWTON_ITERATIONS):
            if not segment_start <= value < segment_end:
                (t, (a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2, a30, a31, a32, b20, b21,
                     b22, a60, a61, a62), j) = self._Cubic(value)
                segment_start = self._break_list[j]
                segment_end = (self._break_list[j + 1] if j < self._num_segments - 1
                               else math.inf)
            else:
                t = value - segment_start
            r0 = ((a0 * t + b0) * t + c0) * t + d0 - x
            r1 = ((a1 * t + b1) * t + c1) * t + d1 - y
            r2 = ((a2 * t + b2) * t + c2) * t + d2 - z
            if not iteration and lowest is not None:
                rate, bound = self._UnimodalOne(
                    value, math.sqrt(r0 * r0 + r1 * r1 + r2 * r2), lowest, highest)
                if rate <= 0:
                    return value, None, None, low, None, high, None, 0.0
                # Newton's error e' ≤ K·e², e ≤ δ + e': with K·δ ≤ 0.1 either e' ≤ 1.3·K·δ²
                # or e' ≥ 0.79 / K, more than the window holds when K·width ≤ 0.5.
                # (K = 0: g is linear on the window, one Newton step is exact.)
                if bound <= 0:
                    converged = math.inf
                elif bound * (highest - lowest) <= 0.5:
                    converged = min(math.sqrt(0.01 * tolerance / (1.3 * bound)),
                                    0.1 / bound)
            f0 = (a30 * t + b20) * t + c0
            f1 = (a31 * t + b21) * t + c1
            f2 = (a32 * t + b22) * t + c2
            gradient = r0 * f0 + r1 * f1 + r2 * f2
            curvature = (f0 * f0 + f1 * f1 + f2 * f2 + r0 * (a60 * t + b20)
                         + r1 * (a61 * t + b21) + r2 * (a62 * t + b22))
            if gradient > 0:
                high, gradient_high = value, gradient
            else:
                low, gradient_low = value, gradient
            newton = value - gradient / curvature if curvature != 0 else math.nan
            inside = curvature > 0 and low <= newton <= high
            update = newton if inside else 0.5 * (low + high)
            step = abs(update - value)
            value = update
            if (step <= tolerance or high - low <= tolerance
                    or (inside and step <= converged)):
                break
        if segment_start <= value < segment_end:
            t = value - segment_start
            point = (((a0 * t + b0) * t + c0) * t + d0, ((a1 * t + b1) * t + c1) * t + d1,
                     ((a2 * t + b2) * t + c2) * t + d2)
        else:
            point, j = self._PointOne(value, True)
        return value, point, j, low, gradient_low, high, gradient_high, rate
