"""Checks of the user's path data (DESIGN.md §7).

Scanned data reaches this module before any spline is fitted: every defect raises a
ValueError whose message names the problem and the offending index, so a bad file never
turns into a NaN deep inside a simulation.

Decision on repeated points: consecutive points that are *exactly* equal (a scanner
writing the same sample twice) are dropped, keeping the first of each run, with a
``warnings.warn`` naming the dropped indices. So is a point within DOUBLE_SAMPLE_FRACTION
of the local spacing of the one before it (a double sample, or a point one rounding step
from its neighbour): a spline through two points that close turns as sharply as their
tiny chord points, whatever its length, and bent a straight 100 mm line by 1.7 mm over
its whole length when the second lay 1 nm beside the first (a new user's hands). Points
that are merely close are kept: the chord-length parameter handles uneven spacing.

Messages name the user's rows by index (0-based, as the caller's array has them). While
``NamingRows(RowNames(filename, lines))`` is in force (scenario_path.MakeDesiredPath,
for a points file) they start with the file's name and name each row by its line in the
file (CSV, 1-based, as an editor counts them) or its row of the array (.npy, 0-based, as
numpy counts them) instead.
"""

import contextlib
import contextvars
import math
import warnings

import numpy as np

# The fewest control points that still give a not-a-knot cubic spline its own cubic
# segments (with 3 points scipy falls back to a single parabola).
MINIMUM_NUMBER_OF_POINTS = 4
# What a user with two or three points (a straight edge, one bend) can do: points spaced
# along a straight edge give a straight spline.
_FEW_POINTS_HINT = "; for a straight edge, give 4 or more points along it"

# Bounds of the speed tolerance |(|dP̄/ds̄| − v)| / v. Below 1e-10 the rounding of the
# spline derivative (≈1e-16 · |p| / knot spacing) is of the same order as the bound;
# above 0.5 the "constant speed" promise means nothing.
MINIMUM_TOLERANCE = 1e-10
MAXIMUM_TOLERANCE = 0.5

# The least angle between a normal and the path's tangent at its point. The tool's
# approach axis is the normal's part across the path, b = −(n − (n·t)t)/|n − (n·t)t|
# (DesiredPath.normal, path_orientation.ToolOrientationOnPath), and |n − (n·t)t| =
# sin θ for a unit n at θ to t: an error δ in the normal's direction (scan noise, the
# normal spline between control points, the tangent turning between them) turns b by up
# to δ / sin θ, and as θ → 0 b is any direction round the path (a normal along the
# tangent once gave a roll error of 180°). At 30° the error is at most doubled, and a
# normal that leans along the path by more than cos 30° = 87 % of its length is no
# surface normal of a surface the path lies on (those are perpendicular to it): the
# columns hold something else (tangents, a wrong order) and the data is refused.
NORMAL_MINIMUM_ANGLE_DEGREES = 30.0

# A normal shorter than this (in whatever units the user gave) is refused as zero length.
NORMAL_MINIMUM_LENGTH = 1e-12

# The largest angle between the given normals of consecutive control points. A normal
# exported the wrong way round (one row, or a whole pass of a scan) turns by ~180° from
# its neighbour; between the two the normals' spline passes near zero and the approach
# axis is whatever normalising that gives (QA6: "out of reach, joint 4 at -189°"). A
# sharp edge between two faces turns the normal by 90°, a 45° chamfer's edges by 45°
# each: 120° lets every real edge through and no flip.
NORMAL_MAXIMUM_TURN_DEGREES = 120.0

# A chord between consecutive control points longer than GAP_MEDIAN_FACTOR times the
# median chord and than GAP_MINIMUM_LENGTH is warned as a gap (a stretch of the scan
# missing): the spline bridges it with a cubic that may bulge well off the chord (7 mm
# past a pass's end over a 30 mm gap in a 3 mm scan, QA6), over an edge or a hole the
# data never showed. The floor keeps a dense scan's harmless 1 mm step, and the factor a
# sparse CAD polyline's evenly long chords, from being flagged. A warning, not a refusal:
# the path may be meant to jump (a CAD polyline with one long straight).
GAP_MEDIAN_FACTOR = 10.0
GAP_MINIMUM_LENGTH = 5e-3

# Samples of the spline across each gap for how far it leaves the chord there.
_GAP_SAMPLES = 64

# A path whose last point lies within this fraction of its chord length of its first is
# closed (a loop). Points computed from closed forms (cos 2π) miss by ~1e-16 |p|, and a
# file written with 17 significant digits repeats the point exactly; a gap of a billionth
# of the path's length (a nanometre on a metre) is no gap a user can mean.
CLOSED_PATH_RELATIVE_GAP = 1e-9
# An open path whose last point is within this much of its median spacing of its first,
# its ends running on into each other (directions within 60°), is warned about
# (WarnNearlyClosed): a loop that was not closed. (Two spacings had named hairpins, a
# figure eight and coarse test paths whose ends only happen to be near.)
NEARLY_CLOSED_SPACINGS = 0.5
NEARLY_CLOSED_COSINE = 0.5

# The largest turn between consecutive chords (at one control point) that a path may
# take. A cubic spline through a corner that turns by θ at one point slows to
# |σ'| ≈ cos(θ/2) of the chord-length speed there (the mean of the two chord directions)
# and rounds it with a radius that shrinks like cos²(θ/2) of the point spacing: at 150°
# a radius of ~1/50 of the spacing, at 180° a cusp (|σ'| = 0). Beyond 150° the path
# reverses on itself rather than turning a corner.
MAXIMUM_TURN_DEGREES = 150.0

# The least |dσ/dφ| (a fraction of the chord-length speed 1) the spline σ through the
# points may fall to: where it tends to 0 the spline has a cusp even if no chord turns
# sharply (uneven spacing, 3D). A tenth is what a single-point corner of 169° gives
# (cos(84.3°)), well past MAXIMUM_TURN_DEGREES, so sharp but legitimate corners pass.
MINIMUM_SPLINE_SPEED = 0.1

# A chord shorter than this fraction of the median of the chords around it (within
# DOUBLE_SAMPLE_WINDOW of it on either side) joins a double sample: its later point is
# dropped. Points ten times closer than their neighbours (a dense stretch in a bend)
# are kept; a scanner's double sample is a thousandth of the spacing or less.
DOUBLE_SAMPLE_FRACTION = 0.01
DOUBLE_SAMPLE_WINDOW = 5

# A control point where the chords turn by this much or more has a corner the spline
# rounds; when the spline leaves the straight lines between the points around it by
# more than CORNER_OFF_CHORD (m) it is said (WarnRoundedCorners): a square given by its
# four corners was followed as a circle 7.5 mm outside its sides, and a 90° corner with
# points 10 mm apart overshot by 0.85 mm, the run saying "path completed" and a
# cross-track error of micrometres (measured against the spline).
CORNER_TURN_DEGREES = 30.0
CORNER_OFF_CHORD = 1e-4
# Spline samples per chord for CORNER_OFF_CHORD, and the chords on either side of a
# corner measured (the spline rings on into its neighbours).
_CORNER_SAMPLES = 32
_CORNER_REACH = 2

# Samples of |σ'| per spline segment for MINIMUM_SPLINE_SPEED: they resolve a dip of
# |σ'| to |σ''| h / 128 (h the segment's length), far below the bound at any turn the
# chord check lets through.
_SPLINE_SPEED_SAMPLES = 64


def ValidatePoints(points, normals=None):
    """Checks control points (and optional normals) and drops exact consecutive repeats.

    Args:
        points: array-like (N, 3), metres.
        normals: None or array-like (N, 3), one surface normal per point (any length > 0).

    Returns:
        (points, normals, kept_indices): float arrays with the exact consecutive
        duplicates removed (normals is None when none were given) and the indices of the
        input rows that were kept.

    Raises:
        ValueError: wrong shape, fewer than 4 points, NaN/inf (index and coordinate),
        zero total length, or bad normals shape / NaN.
    """
    points = _AsFloatArray(points, "points")
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{MessagePrefix()}points must have shape (N, 3), got "
                         f"shape {points.shape}")
    _CheckFinite(points, "points", ("x", "y", "z"))
    if normals is not None:
        normals = _AsFloatArray(normals, "normals")
        if normals.shape != points.shape:
            raise ValueError(
                f"{MessagePrefix()}normals must have the same shape as points "
                f"{points.shape}, got shape {normals.shape}")
        _CheckFinite(normals, "normals", ("nx", "ny", "nz"))
    if len(points) < MINIMUM_NUMBER_OF_POINTS:
        raise ValueError(
            f"{MessagePrefix()}points: need at least {MINIMUM_NUMBER_OF_POINTS} points, "
            f"got {len(points)}{_FEW_POINTS_HINT}")

    repeated = np.flatnonzero(np.all(points[1:] == points[:-1], axis=1)) + 1
    if len(repeated) == len(points) - 1:
        raise ValueError(
            f"{MessagePrefix()}points: zero total length (all {len(points)} points "
            f"equal {points[0]})")
    kept = np.ones(len(points), dtype=bool)
    kept[repeated] = False
    kept_indices = np.flatnonzero(kept)
    if len(repeated):
        warnings.warn(
            f"{MessagePrefix()}points: dropped {len(repeated)} exact consecutive "
            f"duplicate point(s) at {NameRows(repeated)} (each equals the point before "
            f"it)",
            stacklevel=3)
        points = points[kept]
        if normals is not None:
            normals = normals[kept]
    dropped_rows = [int(i) for i in repeated]
    chords = np.linalg.norm(np.diff(points, axis=0), axis=1)
    local = _LocalSpacing(chords)
    doubled, doubled_chords = _DoubleSamples(chords, local)
    if len(doubled):
        dropped_rows += [int(i) for i in kept_indices[doubled]]
        worst = int(np.argmin(chords[doubled_chords]))
        chord = doubled_chords[worst]
        warnings.warn(
            f"{MessagePrefix()}points: dropped {len(doubled)} near-duplicate point(s) at "
            f"{NameRows(kept_indices[doubled], 'control point')}, each closer to its "
            f"neighbour than {DOUBLE_SAMPLE_FRACTION:.0%} of the spacing around them "
            f"({NameRows(kept_indices[[chord, chord + 1]], 'control point', ' and ')} are "
            f"{_Length(chords[chord])} apart, where the points are "
            f"{_Length(local[chord])} apart): a spline through a double "
            "sample turns as sharply as its tiny chord and bends the path around it",
            stacklevel=3)
        keep = np.ones(len(points), dtype=bool)
        keep[doubled] = False
        points, kept_indices = points[keep], kept_indices[keep]
        if normals is not None:
            normals = normals[keep]
    if len(points) < MINIMUM_NUMBER_OF_POINTS:
        raise ValueError(
            f"{MessagePrefix()}points: need at least {MINIMUM_NUMBER_OF_POINTS} distinct "
            f"points, got {len(points)} after dropping duplicates at "
            f"{NameRows(sorted(dropped_rows))}{_FEW_POINTS_HINT}")
    WarnGaps(points, kept_indices)
    return points, normals, kept_indices


def _LocalSpacing(chords):
    """The median of the chords within DOUBLE_SAMPLE_WINDOW of each chord (itself
    included), m, leaving out those shorter than DOUBLE_SAMPLE_FRACTION of the median
    chord: a scan that paused for a few samples (six within micrometres, 1 mm apart
    elsewhere) was its own spacing there, kept, and refused as a hairpin (a new user's
    hands). A window of only such chords takes the median chord."""
    n = len(chords)
    overall = float(np.median(chords))
    spaced = np.where(chords >= DOUBLE_SAMPLE_FRACTION * overall, chords, np.nan)
    window = min(n, 2 * DOUBLE_SAMPLE_WINDOW + 1)
    if n <= window:
        local = np.full(n, float(np.nanmedian(spaced)) if np.any(np.isfinite(spaced))
                        else overall)
        return local
    windows = np.lib.stride_tricks.sliding_window_view(spaced, window)
    counted = np.isfinite(windows).any(axis=1)
    medians = np.full(len(windows), overall)
    if np.any(counted):
        medians[counted] = np.nanmedian(windows[counted], axis=1)
    half = window // 2
    return np.concatenate([np.full(half, medians[0]), medians,
                           np.full(n - len(medians) - half, medians[-1])])


def _DoubleSamples(chords, local):
    """(points, chords): of the points whose ``chords`` (between consecutive points)
    and their ``local`` spacing (_LocalSpacing) are given, the indices of those dropped
    as double samples, and of the chord each ends, one per tiny chord (shorter than
    DOUBLE_SAMPLE_FRACTION of its local spacing): its later point, or its earlier one
    for the path's last chord (the end point is kept); a point once."""
    tiny = np.flatnonzero(chords < DOUBLE_SAMPLE_FRACTION * local)
    dropped, their_chords, taken = [], [], set()
    last = len(chords)
    for k in tiny:
        point = int(k + 1 if k + 1 < last else k)
        if point == 0 or point in taken:
            continue
        taken.add(point)
        dropped.append(point)
        their_chords.append(int(k))
    order = np.argsort(dropped)
    return (np.asarray(dropped, dtype=int)[order],
            np.asarray(their_chords, dtype=int)[order])


def _Length(metres: float) -> str:
    """A short distance as a person reads it: nm, µm or mm."""
    if metres < 1e-9:
        return f"{metres:.3g} m"  # a rounding step of the coordinates (1.7e-18 m)
    if metres < 1e-6:
        return f"{metres * 1e9:.3g} nm"
    if metres < 1e-3:
        return f"{metres * 1e6:.3g} µm"
    return f"{metres * 1e3:.3g} mm"


def WarnGaps(points, indices=None):
    """Warns (warnings.warn) of a gap: a chord longer than GAP_MEDIAN_FACTOR times the
    median chord and than GAP_MINIMUM_LENGTH, naming the two rows, the gap and the
    median spacing in mm, and how far the chord-length spline through the points leaves
    the chord there.

    Args:
        points: (N, 3) float array without consecutive duplicates, metres.
        indices: the index of each row in the user's input (to report), default 0..N-1.

    Returns:
        The positions (0-based, into ``points``) of the first point of each gap.
    """
    if indices is None:
        indices = np.arange(len(points))
    chords = np.linalg.norm(np.diff(points, axis=0), axis=1)
    median = float(np.median(chords))
    gaps = np.flatnonzero((chords > GAP_MEDIAN_FACTOR * median)
                          & (chords > GAP_MINIMUM_LENGTH))
    if not len(gaps):
        return gaps
    k = int(gaps[np.argmax(chords[gaps])])
    bulge = _SplineOffChord(points, gaps)
    widest = (f"; the widest, {chords[k] * 1e3:.1f} mm, between "
              f"{NameRows([indices[k], indices[k + 1]], 'control point', ' and ')}"
              if len(gaps) > 1 else "")
    first = int(gaps[0])
    warnings.warn(
        f"{MessagePrefix()}points: a gap of {chords[first] * 1e3:.1f} mm between "
        f"{NameRows([indices[first], indices[first + 1]], 'control point', ' and ')}, "
        f"{chords[first] / median:.1f} times the median spacing {median * 1e3:.2f} mm"
        + ("" if bulge is None else
           f" (the spline leaves the chord there by up to {bulge[0] * 1e3:.1f} mm)")
        + (f"; {len(gaps)} such gaps{widest}" if len(gaps) > 1 else "")
        + ": is a stretch of the data missing? The tool follows the spline across it",
        stacklevel=4)
    return gaps


def WarnNearlyClosed(points, indices=None) -> bool:
    """Warns (warnings.warn) of an open path whose last point is within
    NEARLY_CLOSED_SPACINGS of the median spacing of its first, and whose ends run on into
    each other (NEARLY_CLOSED_COSINE), naming both rows: a
    scanned loop whose last sample is a fresh one of its start is followed as an open
    path, its ends not joined (a 3° turn of the tangent at the seam, smoothed), where
    the first point repeated as the last closes it. Returns whether it warned.

    Args:
        points: (N, 3) float array without consecutive duplicates, metres, not closed
            (IsClosed false).
        indices: the index of each row in the user's input (to report), default 0..N-1.
    """
    if indices is None:
        indices = np.arange(len(points))
    chords = np.linalg.norm(np.diff(points, axis=0), axis=1)
    median = float(np.median(chords))
    gap = float(np.linalg.norm(points[-1] - points[0]))
    if not (len(points) >= 8 and gap <= NEARLY_CLOSED_SPACINGS * median):
        return False
    # A loop's ends run on into each other; a hairpin's, or a zig-zag's, whose ends only
    # happen to be near, do not.
    end, start = _Unit(points[-1] - points[-2]), _Unit(points[1] - points[0])
    if float(np.dot(end, start)) < NEARLY_CLOSED_COSINE:
        return False
    warnings.warn(
        f"{MessagePrefix()}points: the last point ({NameRows([indices[-1]])}) is "
        f"{gap * 1e3:.3g} mm from the first ({NameRows([indices[0]])}), less than "
        f"half the points' median spacing {median * 1e3:.3g} mm: "
        "a loop? Repeat the first point as the last to close it (followed all the way "
        "round, no seam); as it is, the path is open and its ends do not join",
        stacklevel=4)
    return True


def _Unit(vector):
    norm = float(np.linalg.norm(vector))
    return vector / norm if norm > 0 else vector


def _SplineOffChord(points, gaps):
    """How far the chord-length spline DesiredPath.from_points fits leaves each gap's
    chord, m (array per gap), or None when the spline cannot be made here (the checks
    after ValidatePoints say why)."""
    # Imported here: scipy is only needed when there is a gap to measure.
    from scipy.interpolate import CubicSpline

    points = np.array(points, dtype=float)
    closed = IsClosed(points)
    if closed:
        points[-1] = points[0]
    phi = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0),
                                                          axis=1))])
    try:
        sigma = CubicSpline(phi, points, bc_type="periodic" if closed else "not-a-knot",
                            axis=0)
    except ValueError:
        return None
    fractions = np.arange(1, _GAP_SAMPLES) / _GAP_SAMPLES
    off = []
    for k in gaps:
        start, chord = points[k], points[k + 1] - points[k]
        samples = sigma(phi[k] + fractions * (phi[k + 1] - phi[k])) - start
        along = np.clip(samples @ chord / (chord @ chord), 0.0, 1.0)
        off.append(float(np.max(np.linalg.norm(samples - along[:, None] * chord, axis=1))))
    return np.array(off) if np.all(np.isfinite(off)) else None


def IsClosed(points):
    """True if the last point equals the first within CLOSED_PATH_RELATIVE_GAP of the
    chord length of the (N, 3) points."""
    chord_length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
    gap = float(np.linalg.norm(points[-1] - points[0]))
    return gap <= CLOSED_PATH_RELATIVE_GAP * chord_length


def CheckNoReversal(points, indices=None, closed=False):
    """Refuses a path that reverses on itself at a control point (hairpin or cusp).

    Args:
        points: (N, 3) float array without consecutive duplicates.
        indices: the index of each row in the user's input (to report), default 0..N-1.
        closed: the path is a loop (points[-1] == points[0]): the seam is checked too.

    Raises:
        ValueError: the chords before and after a control point turn by more than
            MAXIMUM_TURN_DEGREES (the first such point is named).
    """
    if indices is None:
        indices = np.arange(len(points))
    chords = np.diff(points, axis=0)
    chords /= np.linalg.norm(chords, axis=1)[:, None]
    after = chords[1:]
    before = chords[:-1]
    corner = np.arange(1, len(points) - 1)
    if closed:
        before = np.vstack([chords[-1:], before])
        after = np.vstack([chords[:1], after])
        corner = np.concatenate([[0], corner])
    turn = np.degrees(np.arccos(np.clip(np.sum(before * after, axis=1), -1.0, 1.0)))
    reversed_ = np.flatnonzero(turn > MAXIMUM_TURN_DEGREES)
    if len(reversed_):
        k = reversed_[0]
        raise ValueError(_ReversalMessage(indices[corner[k]], turn[k],
                                          hint=_ShortChordHint(points, corner[k], closed)))


# A chord beside a reversal shorter than this fraction of the spacing around it is named
# in the refusal: a sample a little behind its neighbour (a double sample just over
# DOUBLE_SAMPLE_FRACTION) reverses the path in a tiny chord, and "a hairpin: split the
# path there" misled (a new user's hands: 14 µm on a 1 mm scan).
_SHORT_CHORD_FRACTION = 0.1


def _ShortChordHint(points, k, closed) -> str:
    """The refusal's note on a short chord beside control point ``k`` (of the points as
    given to CheckNoReversal), "" if none."""
    lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
    local = _LocalSpacing(lengths)
    beside = [j for j in ((k - 1) % len(lengths) if closed else k - 1, k)
              if 0 <= j < len(lengths)]
    j = min(beside, key=lambda j: lengths[j] / local[j])
    if not lengths[j] < _SHORT_CHORD_FRACTION * local[j]:
        return ""
    return (f"; the chord there is {_Length(lengths[j])} where the points are "
            f"{_Length(local[j])} apart: a sample just behind its neighbour (a scan's "
            "jitter, a double sample)? drop it, or smooth the path (path.smoothing)")


def CheckSplineSpeed(sigma, indices=None, closed=False):
    """Refuses a cusp of the chord-length spline σ: |σ'(φ)| < MINIMUM_SPLINE_SPEED.

    Args:
        sigma: scipy CubicSpline σ(φ) through the points, φ the cumulative chord length.
        indices: the index of each control point in the user's input (to report).
        closed: the path is a loop (for the turn reported at the seam).

    Raises:
        ValueError: naming the control point nearest the slowest point of σ.
    """
    breaks = np.asarray(sigma.x)
    coefficients = np.asarray(sigma.c)
    if indices is None:
        indices = np.arange(len(breaks))
    width = np.diff(breaks)
    fractions = (np.arange(_SPLINE_SPEED_SAMPLES) + 0.5) / _SPLINE_SPEED_SAMPLES
    # Chunks of segments bound the (rows × samples × 3) temporaries to a few MB.
    chunk = 4096
    for first in range(0, len(width), chunk):
        segment = np.arange(first, min(first + chunk, len(width)))
        t = width[segment, None] * fractions[None, :]
        c = coefficients[:, segment]
        derivative = ((3 * c[0][:, None, :] * t[..., None] + 2 * c[1][:, None, :])
                      * t[..., None] + c[2][:, None, :])
        speed = np.linalg.norm(derivative, axis=2)
        slow = np.flatnonzero(np.min(speed, axis=1) < MINIMUM_SPLINE_SPEED)
        if len(slow):
            row = slow[0]
            column = int(np.argmin(speed[row]))
            k = int(segment[row]) + (1 if fractions[column] > 0.5 else 0)
            points = sigma(breaks)
            raise ValueError(_ReversalMessage(
                indices[k], _ChordTurn(points, k, closed),
                f", the spline through the points slows to |dσ/dφ| = "
                f"{speed[row, column]:.2g} of its chord-length speed there"))


def WarnRoundedCorners(sigma, indices=None, closed=False):
    """Warns (warnings.warn) when the chord-length spline σ through the points leaves
    the straight lines between them by more than CORNER_OFF_CHORD near a control point
    where the chords turn by CORNER_TURN_DEGREES or more: the path rounds that corner
    (and rings on into the chords beside it), which a run then follows to micrometres
    of the spline, not of the corner. Names the worst corner, its turn, how far the
    spline is off there, and how many corners are. Returns the number of such corners.

    Args:
        sigma: scipy CubicSpline σ(φ) through the points, φ the cumulative chord length.
        indices: the index of each control point in the user's input (to report).
        closed: the path is a loop (the seam's turn counts too).
    """
    breaks = np.asarray(sigma.x)
    points = sigma(breaks)
    n = len(points)
    if indices is None:
        indices = np.arange(n)
    chords = np.diff(points, axis=0)
    lengths = np.linalg.norm(chords, axis=1)
    unit = chords / lengths[:, None]
    turn = np.zeros(n)
    turn[1:-1] = np.degrees(np.arccos(np.clip(np.sum(unit[:-1] * unit[1:], axis=1),
                                              -1.0, 1.0)))
    if closed:
        turn[0] = turn[-1] = math.degrees(math.acos(float(np.clip(unit[-1] @ unit[0],
                                                                  -1.0, 1.0))))
    # ... and a point beside a chord far shorter than the spacing around it: a jog there
    # turns little at each end, but the spline swings round it (a new user's hands: a
    # point 0.3 mm along and 0.1 mm beside a straight line of 10 mm chords put the tool
    # 0.63 mm off it, with no turn of 30°).
    # Only a jog: the chords turning one way into the short chord and the other way out
    # of it (an S in it). On a curve sampled unevenly they turn the same way at both
    # ends, and the spline's distance from the straight lines there is the curve's own.
    short = lengths < _SHORT_CHORD_FRACTION * _LocalSpacing(lengths)
    short[[0, -1]] = False
    k = np.flatnonzero(short)
    if len(k):
        into = np.cross(chords[k - 1], chords[k])
        out_of = np.cross(chords[k], chords[k + 1])
        short[k] = np.einsum("ij,ij->i", into, out_of) < 0
    near_short = np.zeros(n, dtype=bool)
    near_short[:-1] |= short
    near_short[1:] |= short
    if not closed:
        near_short[[0, -1]] = False
    corners = np.flatnonzero((turn >= CORNER_TURN_DEGREES) | near_short)
    if closed:
        corners = corners[corners < n - 1]  # the seam once
    # A gap's chord is said by WarnGaps, with how far the spline leaves it: its ends
    # and its chord are not a corner's too.
    gap = ((lengths > GAP_MEDIAN_FACTOR * np.median(lengths))
           & (lengths > GAP_MINIMUM_LENGTH))
    if np.any(gap):
        beside = gap[np.clip(corners - 1, 0, n - 2)] | gap[np.clip(corners, 0, n - 2)]
        corners = corners[~beside]
    if not len(corners):
        return 0
    # The chords from _CORNER_REACH before each corner to _CORNER_REACH after it (the
    # seam's neighbours across it on a loop), each measured once, all in one call.
    reach = np.arange(-_CORNER_REACH, _CORNER_REACH)
    near = corners[:, None] + reach[None, :]
    if closed:
        near %= n - 1
        valid = np.ones(near.shape, dtype=bool)
    else:
        valid = (near >= 0) & (near < n - 1)
    fractions = np.arange(1, _CORNER_SAMPLES) / _CORNER_SAMPLES
    segment_off = np.zeros(n - 1)
    valid &= ~gap[np.where(valid, near, 0)]
    every = np.unique(near[valid])
    # Chunks bound the (segments × samples × 3) temporaries to a few MB.
    for first in range(0, len(every), 4096):
        segments = every[first:first + 4096]
        t = breaks[segments, None] + fractions[None, :] * np.diff(breaks)[segments, None]
        samples = sigma(t.ravel()).reshape(len(segments), len(fractions), 3)
        samples -= points[segments][:, None, :]
        chord = chords[segments]
        along = np.clip(np.einsum("sfk,sk->sf", samples, chord)
                        / (lengths[segments] ** 2)[:, None], 0.0, 1.0)
        distance = np.linalg.norm(samples - along[..., None] * chord[:, None, :], axis=2)
        segment_off[segments] = np.max(distance, axis=1)
    off = np.max(np.where(valid, segment_off[np.where(valid, near, 0)], 0.0), axis=1)
    rounded = np.flatnonzero(off > CORNER_OFF_CHORD)
    if not len(rounded):
        return 0
    worst = rounded[np.argmax(off[rounded])]
    k = corners[worst]
    others = (f"; {len(rounded)} such points: "
              f"{NameRows(indices[corners[rounded]], 'control point')}"
              if len(rounded) > 1 else "")
    before, after = lengths[k - 1 if k > 0 else -1], lengths[k % (n - 1)]
    warnings.warn(
        f"{MessagePrefix()}points: the path rounds "
        f"{NameRows([indices[k]], 'control point')}, "
        f"where the chords turn {turn[k]:.0f}° (chords of {_Length(before)} and "
        f"{_Length(after)}): the spline through the points leaves the straight lines "
        f"between them by up to {_Length(off[worst])} there{others}. The path is the "
        "smooth spline through the points, not the polyline: if a corner is meant, give "
        "more points along each side near it; if a smooth curve, that is what is followed",
        stacklevel=4)
    return len(rounded)


def _ChordTurn(points, k, closed):
    """Turn in degrees between the chords before and after control point k (0 at an end
    of an open path)."""
    last = len(points) - 1
    if k in (0, last) and not closed:
        return 0.0
    before = points[k] - points[k - 1 if k > 0 else last - 1]
    after = points[k + 1 if k < last else 1] - points[k]
    cosine = before @ after / (np.linalg.norm(before) * np.linalg.norm(after))
    return math.degrees(math.acos(min(1.0, max(-1.0, cosine))))


def _ReversalMessage(index, turn, detail="", hint=""):
    return (f"{MessagePrefix()}points: the path reverses at "
            f"{NameRows([index], 'control point')} (turn of {turn:.0f}°{detail}): a "
            f"hairpin or cusp cannot be followed at constant speed; split the path "
            f"there{hint}")


def ValidateNormals(normals, tangents, indices=None):
    """Checks that each normal has a length and a direction across the path, and turns
    from the one before it by at most NORMAL_MAXIMUM_TURN_DEGREES.

    Args:
        normals: (N, 3) float array.
        tangents: (N, 3) unit tangents of the path at the same points.
        indices: the index of each row in the user's input (to report), default 0..N-1.

    Raises:
        ValueError: a normal of zero length, or within NORMAL_MINIMUM_ANGLE_DEGREES of
            the path tangent (either way along it), or more than
            NORMAL_MAXIMUM_TURN_DEGREES from the normal before it (a flipped normal),
            naming the rows.
    """
    if indices is None:
        indices = np.arange(len(normals))
    unit = _UnitNormals(normals, indices)
    # sin θ from the cross product, cos θ from the dot: atan2 is exact at both ends.
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(unit, tangents), axis=1),
                                  np.abs(np.sum(unit * tangents, axis=1))))
    parallel = np.flatnonzero(angle < NORMAL_MINIMUM_ANGLE_DEGREES)
    if len(parallel):
        raise ValueError(
            f"{MessagePrefix()}normals: parallel to the path tangent at "
            f"{NameRows(indices[parallel])}: {angle[parallel[0]]:.1f}° from it at the "
            f"first, and a normal needs {NORMAL_MINIMUM_ANGLE_DEGREES:g}° or more (the "
            f"tool's approach axis is its part across the path); give surface normals")
    _CheckNoFlip(unit, indices)


# The angle (degrees) between a closed path's first and last normals above which the
# last is said as it is replaced by the first's: a scan's repeated sample repeats its
# normal to within its noise, a few degrees.
SEAM_NORMAL_DEGREES = 10.0


def WarnSeamNormal(unit_normals, indices=None) -> None:
    """Warns (warnings.warn) when a closed path's last unit normal (its seam's point
    again) is more than SEAM_NORMAL_DEGREES from its first, which replaces it."""
    if indices is None:
        indices = np.arange(len(unit_normals))
    cosine = float(np.clip(unit_normals[0] @ unit_normals[-1], -1.0, 1.0))
    angle = math.degrees(math.acos(cosine))
    if angle > SEAM_NORMAL_DEGREES:
        warnings.warn(
            f"{MessagePrefix()}normals: the path is closed ({NameRows([indices[-1]])} is "
            f"{NameRows([indices[0]])} again), but its normal there is {angle:.0f}° from "
            f"the first's; the first's is used for both (the seam is one point)",
            stacklevel=4)


def CheckGivenNormals(normals, indices=None) -> None:
    """ValidateNormals's checks that need no path: each normal has a length and turns
    from the one before it by at most NORMAL_MAXIMUM_TURN_DEGREES. For normals as
    given, before anything averages them (path.smoothing would fold a flipped one into
    its neighbours and run the path with it)."""
    if indices is None:
        indices = np.arange(len(normals))
    _CheckNoFlip(_UnitNormals(np.asarray(normals, dtype=float), indices), indices)


def _UnitNormals(normals, indices):
    lengths = np.linalg.norm(normals, axis=1)
    zero = np.flatnonzero(lengths < NORMAL_MINIMUM_LENGTH)
    if len(zero):
        raise ValueError(
            f"{MessagePrefix()}normals: zero length at {NameRows(indices[zero])} "
            f"(|n| < {NORMAL_MINIMUM_LENGTH})")
    return normals / lengths[:, None]


def _CheckNoFlip(unit, indices) -> None:
    # The turn from each normal to the next, by atan2 as above.
    turn = np.degrees(np.arctan2(np.linalg.norm(np.cross(unit[:-1], unit[1:]), axis=1),
                                 np.sum(unit[:-1] * unit[1:], axis=1)))
    flipped = np.flatnonzero(turn > NORMAL_MAXIMUM_TURN_DEGREES)
    if len(flipped):
        k = int(flipped[0])
        more = ""
        if len(flipped) > 1:
            last = int(flipped[-1])
            more = (f"; {len(flipped)} such pairs, the last "
                    f"{NameRows([indices[last], indices[last + 1]], 'control point', ' and ')}")
        raise ValueError(
            f"{MessagePrefix()}normals: the normals at "
            f"{NameRows([indices[k], indices[k + 1]], 'control point', ' and ')} point "
            f"against each other ({turn[k]:.0f}° apart, more than "
            f"{NORMAL_MAXIMUM_TURN_DEGREES:g}°){more}: a flipped normal? Give every "
            f"normal pointing out of the material")


def ValidateSpeed(speed):
    """Raises ValueError unless speed is a finite number > 0 (m/s)."""
    if not _IsReal(speed) or not math.isfinite(speed) or speed <= 0:
        raise ValueError(f"speed must be a finite number > 0 m/s, got {speed!r}")
    return float(speed)


def ValidateTolerance(tolerance):
    """Raises ValueError unless MINIMUM_TOLERANCE ≤ tolerance ≤ MAXIMUM_TOLERANCE."""
    if (not _IsReal(tolerance) or not math.isfinite(tolerance)
            or not MINIMUM_TOLERANCE <= tolerance <= MAXIMUM_TOLERANCE):
        raise ValueError(
            f"tolerance must be in [{MINIMUM_TOLERANCE:g}, {MAXIMUM_TOLERANCE:g}] "
            f"(relative speed error), got {tolerance!r}")
    return float(tolerance)


def _IsReal(value):
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, bool)


def _AsFloatArray(value, name):
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name}: not an array of numbers ({error})") from None


def _CheckFinite(array, name, coordinate_names):
    bad = np.argwhere(~np.isfinite(array))
    if len(bad):
        row, column = bad[0]
        raise ValueError(
            f"{MessagePrefix()}{name}: non-finite value {array[row, column]} at "
            f"{NameRows([row])}, coordinate {coordinate_names[column]} ({len(bad)} "
            f"non-finite value(s) in total)")


def _ListIndices(indices, limit=10, last=", "):
    indices = [int(i) for i in indices]
    if len(indices) == 2:
        return f"{indices[0]}{last}{indices[1]}"
    shown = ", ".join(str(i) for i in indices[:limit])
    return shown + (f", ... ({len(indices)} in total)" if len(indices) > limit else "")


# --- naming the user's rows ------------------------------------------------------------
class RowNames:
    """Where the rows of a points file came from, to name them in messages.

    Args:
        filename: the points file, as the message should name it.
        lines: each row's 1-based line in a CSV file (points_io.LoadPointsAndLines), or
            None for an array file (.npy), whose rows are named 0-based.
    """

    def __init__(self, filename, lines=None):
        self.filename = str(filename)
        self.lines = None if lines is None else np.asarray(lines, dtype=np.int64)

    def Name(self, indices, last=", "):
        """"line 5" / "lines 26 and 27" / "row 3 (0-based)" for 0-based input
        indices; ``last`` joins a pair."""
        plural = "s" if len(indices) > 1 else ""
        if self.lines is not None:
            return f"line{plural} {_ListIndices(self.lines[indices], last=last)}"
        return f"row{plural} {_ListIndices(indices, last=last)} (0-based)"


_ROW_NAMES = contextvars.ContextVar("row_names", default=None)


@contextlib.contextmanager
def NamingRows(row_names: RowNames):
    """Within the block, messages of this module (and of DesiredPath.from_points's work
    budget) name the file and its lines or rows (module docstring); per thread and
    per asyncio task, as a contextvars.ContextVar is."""
    token = _ROW_NAMES.set(row_names)
    try:
        yield
    finally:
        _ROW_NAMES.reset(token)


def NameRows(indices, noun="index", last=", "):
    """The user's rows ``indices`` (0-based input indices) as a message names them:
    "index 3, 7" / "control point 29" / "control points 24 and 25" (``noun`` and
    ``last`` the word before a pair's second), or in a NamingRows block "line 5" /
    "lines 26 and 27" (CSV) or "row 3 (0-based)" (.npy)."""
    indices = np.atleast_1d(np.asarray(indices, dtype=np.int64))
    names = _ROW_NAMES.get()
    if names is not None:
        return names.Name(indices, last)
    plural = "s" if len(indices) > 1 and noun != "index" else ""
    return f"{noun}{plural} {_ListIndices(indices, last=last)}"


def MessagePrefix() -> str:
    """"<file>: " inside a NamingRows block, else "": the start of a message about the
    user's points."""
    names = _ROW_NAMES.get()
    return "" if names is None else f"{names.filename}: "
