"""The desired path P̄(s̄): a cubic spline travelled at constant speed v (paper §3.1).

DESIGN.md §2. From control points p_k (a scan or a generator):

1. φ: cumulative chord length of the control points.
2. σ(φ): not-a-knot cubic spline through the points (paper eq. 2).
3. s(φ): arc length per segment by Gauss–Legendre quadrature of |σ'(φ)| (eqs. 5–6).
4. s_i = i·L/m, i = 0..m; φ_i = s⁻¹(s_i) by safeguarded Newton; s̄_i = s_i / v (eq. 4).
5. P̄(s̄): not-a-knot cubic spline through (s̄_i, σ(φ_i)) (eq. 7), so |dP̄/ds̄| ≈ v (eq. 3).

The paper leaves m open; here m grows until the relative speed error
max | |dP̄/ds̄| − v | / v, measured between the knots of P̄ (not only at them), is at most
the requested tolerance. s̄ has units of time: on the path ds̄/dt = 1.

Evaluation outside [0, duration] is clamped: position(-1) is the start point and every
derivative is the one-sided derivative at the end. Callers that integrate s̄ past the end
therefore see the path stop there instead of a cubic extrapolated into the workpiece.

Closed paths (the last point equals the first, validation.IsClosed) are built with
periodic splines (σ, P̄ and the normals' spline), so the tangent and curvature are
continuous through the seam; s̄ still runs from 0 to duration once round the loop, and
the projection resolves the seam to the start (projection module docstring).

Points where the path reverses (a hairpin or cusp) are refused before any arc length is
computed (validation.CheckNoReversal, CheckSplineSpeed), and the quadrature and the
resampling have a work budget, so no input keeps from_points busy for more than seconds
(or, beyond 65536 points, in proportion to their number): an exhausted budget raises a
ValueError naming the control points where the work went.
"""

import bisect
import math

import numpy as np
from scipy.interpolate import CubicSpline

from drake_pathfollow.path import validation
from drake_pathfollow.path.projection import (
    DEFAULT_REACQUIRE_DISTANCE, EvaluateSpeed, EvaluateSpline, PathProjector,
    SegmentIndex)

# Gauss–Legendre nodes per integration interval. The integrand |σ'(φ)| is the square root
# of a quartic that stays near 1 under chord-length parametrisation, so its error decays
# like ρ^(−2n) with ρ well above 2; 16 nodes put it below 1e-20 of the segment length in
# ordinary cases. A 10-node estimate on every segment catches the rest (see below).
_QUADRATURE_NODES = 16
_QUADRATURE_CHECK_NODES = 10
# Relative difference between the 16- and 10-node results above which a segment is split
# in halves (recursively): the 10-node rule is already this accurate there, the 16-node
# rule far more.
_QUADRATURE_RELATIVE_TOLERANCE = 1e-14
_QUADRATURE_MAXIMUM_DEPTH = 30
# Gauss–Legendre intervals one from_points may integrate on any one σ segment, and in
# all for a path of up to _QUADRATURE_BUDGET_SEGMENTS segments (every Newton step of the
# arc-length inversion integrates again; 16 + 10 nodes each): ~10 s of work on one idle
# core. The shipped generators need at most 2.9e4 in all at the default tolerance and
# 1.7e5 at 1e-9, a 149° corner at one control point 1.3e6 at 1e-9 (most of it on the
# two segments at the corner); without a bound a near-cusp made the bisection recurse
# for minutes.
_MAXIMUM_QUADRATURE_INTERVALS = 1 << 21
# A longer path may integrate in proportion, 2**21 / 2**16 = 32 intervals per σ segment
# (the time with it: ~10 µs an interval with the rest of the build), while one
# segment's bound stays the near-cusp bound above. A smooth path needs one interval per
# segment for the lengths and about two per P̄ knot for each build's inversion: 2.0 per
# segment for 10**6 points of a helix written with 17 digits (P̄ with as many
# segments), 11.5 for the same points written with 9 digits, whose rounding (1e-9 m on
# a 0.4 µm spacing) makes the spline wiggle and P̄ need 3.3 knots per segment to hold
# the speed (13 and 3.6 for the first 2000 of them). A flat 2**21 was 2 per segment at
# 10**6 points: the 9-digit CSV was refused, the same points as .npy built.
_QUADRATURE_BUDGET_SEGMENTS = 1 << 16

# Rows per vectorised chunk: bounds the temporary (rows × nodes × 3) arrays to ~10 MB.
_CHUNK = 1 << 15

# Fractions of each P̄ interval where the speed is checked (midpoint included).
_SPEED_CHECK_FRACTIONS = np.array([1 / 8, 1 / 4, 3 / 8, 1 / 2, 5 / 8, 3 / 4, 7 / 8])

# Points per interval of the dense re-check of suspicious intervals.
_DENSE_CHECK_POINTS = 64
_DENSE_FRACTIONS = (np.arange(_DENSE_CHECK_POINTS) + 0.5) / _DENSE_CHECK_POINTS

# The largest P̄ the adaptive loop will build before declaring the tolerance unreachable
# (the shipped generators need at most 1.1e5 segments at tolerance 1e-9; inverting the
# arc length at 2**20 knots alone would exceed the quadrature budget above), or this
# many P̄ segments per σ segment for longer paths: the 9-digit 10**6 points above need
# 3.3, and a build at 8 per segment costs about the 32 quadrature intervals per segment
# the budget allows (0.8 GB of coefficients at 10**6 points).
_MAXIMUM_SEGMENTS = 1 << 20
_SEGMENTS_PER_CONTROL_SEGMENT = 8

# |+Z_W − (Z·t)t| below this means the tangent t is vertical: use +X_W instead.
_DEFAULT_NORMAL_FALLBACK = 1e-6

# The default normal +Z_W − (Z·t)t turns at |dt/ds| / sin θ, θ the tangent's angle to
# the vertical, and flips by 180° where the tangent passes through vertical. Where
# sin θ < this (θ < 10°) it is replaced by a rotation-minimising frame (its normal turns
# at most at |dt/ds|), blended back to ±(Z − (Z·t)t) by the end of the stretch. Outside
# those stretches the default normal turns at most 5.8 times as fast as the tangent.
_DEFAULT_NORMAL_VERTICAL_SINE = math.sin(math.radians(10.0))
# Tangent samples per P̄ segment to find those stretches, and the rotation-minimising
# frame's steps per P̄ segment inside them (double reflection, error O(step⁴)).
_DEFAULT_NORMAL_SAMPLES = 4


class DesiredPath:
    """A path P̄(s̄) in the world frame W, at constant speed v; build with from_points.

    Positions in metres, s̄ in seconds (s̄ = arc length / v). position / velocity /
    acceleration / jerk / normal / segment accept a scalar s̄ (→ (3,) or int) or an array
    of shape (K,) (→ (K, 3) or (K,)); s̄ outside [0, duration] is clamped to the ends.
    """

    def __init__(self, *, control_points, control_sbar, speed, tolerance, spline,
                 speed_error_max, normal_spline, closed=False, control_indices=None):
        # Use DesiredPath.from_points; this only stores what it computed.
        self._control_points = control_points
        self._control_sbar = control_sbar
        self._speed = speed
        self._tolerance = tolerance
        self._spline = spline
        # A float once: scipy's PPoly.x costs ~5 µs a read, and the loop reads it often.
        self._duration = float(spline.x[-1])
        self._speed_error_max = speed_error_max
        self._normal_spline = normal_spline
        # PointFrameFloats's _SegmentTable of P̄ and of the normals' spline, made on
        # first use.
        self._fast = None
        self._closed = bool(closed)
        self._control_indices = (np.arange(len(control_points)) if control_indices is None
                                 else np.asarray(control_indices))
        self._projector = PathProjector(spline, speed, closed=self._closed)
        self._default_normal = (None if normal_spline is not None
                                else _DefaultNormal(spline))
        # How its control points were smoothed (path.smoothing.SmoothingReport, set by
        # planning.scenario_path.MakeDesiredPath); None: they are the points as given.
        self.smoothing = None

    @classmethod
    def from_points(cls, points, speed, normals=None, tolerance=1e-6):
        """Builds P̄ from control points.

        Args:
            points: (N, 3) control points in W, metres, N ≥ 4. Exact consecutive
                duplicates are dropped with a warning (validation module docstring).
                A last point equal to the first (validation.IsClosed) makes a closed
                path, built periodic (the last point and normal become the first's).
                A turn of more than 150° at a control point (validation.CheckNoReversal)
                or a cusp of the spline (CheckSplineSpeed) is refused.
            speed: tool speed v > 0, m/s.
            normals: None or (N, 3) surface normals at the points (any non-zero length,
                not parallel to the path).
            tolerance: bound on max | |dP̄/ds̄| − v | / v, in [1e-10, 0.5].

        Raises:
            ValueError: bad input (message names the problem and index), a path that
                reverses at a control point (hairpin, cusp), an arc length or a
                tolerance the work budget cannot reach (the control points named), or a
                tolerance where the speed error stops falling.
        """
        speed = validation.ValidateSpeed(speed)
        tolerance = validation.ValidateTolerance(tolerance)
        points, normals, kept_indices = validation.ValidatePoints(points, normals)
        closed = validation.IsClosed(points)
        if closed:
            # The periodic splines need the seam's values bit-identical.
            points[-1] = points[0]
        else:
            validation.WarnNearlyClosed(points, kept_indices)
        validation.CheckNoReversal(points, kept_indices, closed)

        boundary = "periodic" if closed else "not-a-knot"
        phi = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0),
                                                              axis=1))])
        sigma = CubicSpline(phi, points, bc_type=boundary, axis=0)
        validation.CheckSplineSpeed(sigma, kept_indices, closed)
        validation.WarnRoundedCorners(sigma, kept_indices, closed)
        work = _QuadratureWork(kept_indices)
        segment_lengths = _SegmentArcLengths(sigma, np.arange(len(phi) - 1), phi[:-1],
                                             phi[1:], work)
        arc_length_at_knots = np.concatenate([[0.0], np.cumsum(segment_lengths)])
        control_sbar = arc_length_at_knots / speed

        if normals is not None:
            tangents = EvaluateSpline(sigma, phi, 1)
            tangents /= np.linalg.norm(tangents, axis=1)[:, None]
            validation.ValidateNormals(normals, tangents, kept_indices)
            unit_normals = normals / np.linalg.norm(normals, axis=1)[:, None]
            if closed:
                # One point, one normal: the first's (a scan repeating its first sample
                # repeats its normal too). One that differs is said: the data disagree
                # with themselves at the seam (a new user's hands: replaced silently).
                validation.WarnSeamNormal(unit_normals, kept_indices)
                unit_normals[-1] = unit_normals[0]
            normal_spline = CubicSpline(control_sbar, unit_normals, bc_type=boundary,
                                        axis=0)
        else:
            normal_spline = None

        spline, speed_error_max = _ResampleAtConstantSpeed(
            sigma, phi, arc_length_at_knots, speed, tolerance, len(phi) - 1, closed, work,
            control_sbar)
        return cls(control_points=points, control_sbar=control_sbar, speed=speed,
                   tolerance=tolerance, spline=spline, speed_error_max=speed_error_max,
                   normal_spline=normal_spline, closed=closed,
                   control_indices=kept_indices)

    # --- properties -------------------------------------------------------------------
    @property
    def length(self):
        """Arc length L of the path, m (of σ, by quadrature)."""
        return self.duration * self._speed

    @property
    def duration(self):
        """Last s̄ knot, L / v, s."""
        return self._duration

    @property
    def speed(self):
        """The speed v, m/s."""
        return self._speed

    @property
    def has_normals(self) -> bool:
        """True when the path was given normals (else ``normal`` is the default one)."""
        return self._normal_spline is not None

    @property
    def closed(self):
        """True for a loop (last control point = first, validation.IsClosed): P̄ is
        periodic, P̄(duration) = P̄(0) with the same tangent and curvature."""
        return self._closed

    @property
    def tolerance(self):
        """The requested bound on the relative speed error."""
        return self._tolerance

    @property
    def speed_error_max(self):
        """Achieved max | |dP̄/ds̄| − v | / v on the check grid between the knots."""
        return self._speed_error_max

    @property
    def breaks(self):
        """The s̄ knots of P̄, (m + 1,), s (a copy)."""
        return self._spline.x.copy()

    @property
    def num_segments(self):
        """Number m of cubic segments of P̄."""
        return len(self._spline.x) - 1

    @property
    def control_sbar(self):
        """s̄ of each (kept) control point, s."""
        return self._control_sbar.copy()

    @property
    def control_points(self):
        """The control points after validation (exact duplicates dropped), m."""
        return self._control_points.copy()

    @property
    def control_indices(self):
        """Index in the user's input of each kept control point (a copy)."""
        return self._control_indices.copy()

    @property
    def spline(self):
        """The scipy CubicSpline P̄(s̄) (knots breaks, coefficients c[4, m, 3])."""
        return self._spline

    # --- evaluation -------------------------------------------------------------------
    def position(self, sbar):
        """P̄(s̄), m."""
        return self._Evaluate(sbar, 0)

    def velocity(self, sbar):
        """dP̄/ds̄, m/s (norm ≈ v)."""
        return self._Evaluate(sbar, 1)

    def acceleration(self, sbar):
        """d²P̄/ds̄², m/s²."""
        return self._Evaluate(sbar, 2)

    def jerk(self, sbar):
        """d³P̄/ds̄³, m/s³ (piecewise constant)."""
        return self._Evaluate(sbar, 3)

    def segment(self, sbar):
        """Index j of the P̄ segment holding s̄ (breaks[j] ≤ s̄ < breaks[j+1])."""
        sbar_clamped = self._Clamp(sbar)
        index = SegmentIndex(self._spline.x, np.atleast_1d(sbar_clamped))
        return int(index[0]) if np.ndim(sbar_clamped) == 0 else index

    def PointFrame(self, sbar: float):
        """P̄(s̄), P̄'(s̄), P̄''(s̄) and normal(s̄) at one s̄, each (3,): the control loop's
        call (several times a tick), the same numbers as position(), velocity(),
        acceleration() and normal(); PointFrameFloats's values as arrays."""
        position, velocity, acceleration, normal = self.PointFrameFloats(sbar)
        return (np.array(position), np.array(velocity), np.array(acceleration),
                np.array(normal))

    def PointFrameFloats(self, sbar: float):
        """PointFrame's four vectors as float 3-tuples: one segment search and Horner's
        rule on the segment's coefficients (kept as float tuples), no numpy."""
        sbar = float(sbar)
        if not math.isfinite(sbar):
            raise ValueError(f"sbar: non-finite value {sbar}")
        fast = self._fast
        if fast is None:
            fast = self._fast = (_SegmentTable(self._spline), None if self._normal_spline
                                 is None else _SegmentTable(self._normal_spline))
        table, normal_table = fast
        sbar = min(max(sbar, 0.0), table.end)
        t, (a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2) = table.Cubic(sbar)
        position = (((a0 * t + b0) * t + c0) * t + d0, ((a1 * t + b1) * t + c1) * t + d1,
                    ((a2 * t + b2) * t + c2) * t + d2)
        vx = (3 * a0 * t + 2 * b0) * t + c0
        vy = (3 * a1 * t + 2 * b1) * t + c1
        vz = (3 * a2 * t + 2 * b2) * t + c2
        acceleration = (6 * a0 * t + 2 * b0, 6 * a1 * t + 2 * b1, 6 * a2 * t + 2 * b2)
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        tx, ty, tz = vx / speed, vy / speed, vz / speed
        if normal_table is None:
            normal = self._default_normal.EvaluateOne(sbar, tx, ty, tz)
        else:
            u, (a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2) = normal_table.Cubic(sbar)
            nx = ((a0 * u + b0) * u + c0) * u + d0
            ny = ((a1 * u + b1) * u + c1) * u + d1
            nz = ((a2 * u + b2) * u + c2) * u + d2
            along = nx * tx + ny * ty + nz * tz
            nx, ny, nz = nx - along * tx, ny - along * ty, nz - along * tz
            length = math.sqrt(nx * nx + ny * ny + nz * nz)
            normal = (nx / length, ny / length, nz / length)
        return position, (vx, vy, vz), acceleration, normal

    def normal(self, sbar):
        """Unit vector orthogonal to the tangent at s̄.

        With normals given: the unit normals interpolated along s̄ (cubic spline through
        the control points' s̄), minus their tangent component, normalised. Without
        normals: ±(+Z_W minus its tangent component), normalised, + from the start;
        where the tangent comes within 10° of vertical a rotation-minimising frame
        carries the normal on (continuously, no flip where the tangent passes through
        vertical) and is blended back to the nearer of ±(Z − (Z·t)t) by the end of that
        stretch (_DefaultNormal). A path that starts vertical starts from
        +X_W − (X·t)t.
        """
        sbar_clamped = self._Clamp(sbar)
        sbar_array = np.atleast_1d(sbar_clamped)
        tangent = EvaluateSpline(self._spline, sbar_array, 1)
        tangent /= np.linalg.norm(tangent, axis=1)[:, None]
        if self._normal_spline is not None:
            normal = _OrthogonalPart(self._normal_spline(sbar_array), tangent)
            normal /= np.linalg.norm(normal, axis=1)[:, None]
        else:
            normal = self._default_normal.Evaluate(sbar_array, tangent)
        return normal[0] if np.ndim(sbar_clamped) == 0 else normal

    def project(self, p, sbar_hint=None, window=None, reacquire_distance=None):
        """Foot point of p on P̄ (DESIGN.md §3); see PathProjector.Project.

        Args:
            p: (3,) point in W, or (K, 3) points.
            sbar_hint: None (global search; on a closed path the start is searched
                first, see the projection module's step 5) or the previous s̄_c
                (scalar or (K,)).
            window: half-width of the search window around the hint, in metres of path
                (arc length, not s̄; scalar, or (K,) for a batch). Default None:
                projection.WindowHalfWidth(v, DEFAULT_PERIOD = 4 ms, |p − P̄(hint)|),
                between WINDOW_MINIMUM = 1 mm and WINDOW_MAXIMUM = 4 mm (the projection
                module says why). The Projector system passes its own rule's width.
            reacquire_distance: a windowed foot point farther than this from p (m) triggers
                a global search, taken if closer; default DEFAULT_REACQUIRE_DISTANCE;
                math.inf: never (the foot point stays in the window).

        Returns:
            Projection for p of shape (3,), ProjectionBatch for (K, 3).
        """
        return self._projector.Project(
            p, sbar_hint, window,
            DEFAULT_REACQUIRE_DISTANCE if reacquire_distance is None
            else reacquire_distance)

    def _Clamp(self, sbar):
        sbar = np.asarray(sbar, dtype=float)
        if sbar.ndim > 1:
            raise ValueError(f"sbar must be a scalar or shape (K,), got shape {sbar.shape}")
        bad = np.flatnonzero(~np.isfinite(np.atleast_1d(sbar)))
        if len(bad):
            raise ValueError(f"sbar: non-finite value at index {int(bad[0])}")
        return np.clip(sbar, 0.0, self.duration)

    def _Evaluate(self, sbar, order):
        sbar_clamped = self._Clamp(sbar)
        values = EvaluateSpline(self._spline, np.atleast_1d(sbar_clamped), order)
        return values[0] if np.ndim(sbar_clamped) == 0 else values


def _OrthogonalPart(vectors, unit_tangents):
    return vectors - np.sum(vectors * unit_tangents, axis=1)[:, None] * unit_tangents


def _UpNormal(unit_tangents):
    """Z − (Z·t)t normalised, X − (X·t)t where the tangent is vertical (the default
    normal away from vertical tangents)."""
    normal = _OrthogonalPart(np.tile([0.0, 0.0, 1.0], (len(unit_tangents), 1)),
                             unit_tangents)
    length = np.linalg.norm(normal, axis=1)
    fallback = length < _DEFAULT_NORMAL_FALLBACK
    if np.any(fallback):
        normal[fallback] = _OrthogonalPart(
            np.tile([1.0, 0.0, 0.0], (int(fallback.sum()), 1)), unit_tangents[fallback])
        length[fallback] = np.linalg.norm(normal[fallback], axis=1)
    return normal / length[:, None]


class _SegmentTable:
    """A 3D scipy CubicSpline's knots as a list and each segment's 12 coefficients as a
    float tuple (made on first use), for evaluation at one s̄ without numpy."""

    def __init__(self, spline):
        self.breaks = spline.x.tolist()
        self.end = self.breaks[-1]
        self._coefficients = np.asarray(spline.c)
        self._cubics = [None] * (len(self.breaks) - 1)

    def Cubic(self, sbar):
        """(s̄ − the segment's first knot, its coefficients a, b, c, d (x y z each)) of
        the segment holding s̄ (breaks[j] ≤ s̄ < breaks[j+1], the last one closed)."""
        breaks = self.breaks
        j = min(max(bisect.bisect_right(breaks, sbar) - 1, 0), len(breaks) - 2)
        cubic = self._cubics[j]
        if cubic is None:
            (a0, a1, a2), (b0, b1, b2), (c0, c1, c2), (d0, d1, d2) = (
                self._coefficients[:, j, :].tolist())
            cubic = self._cubics[j] = (a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2)
        return sbar - breaks[j], cubic


class _DefaultNormal:
    """The normal of a path without data normals, continuous along it.

    Away from vertical tangents it is σ_k (Z − (Z·t)t)/|…| with a sign σ_k = ±1 per
    stretch between near-vertical stretches (+1 before the first), so it equals the
    plain formula up to a sign that changes only where the tangent passed through
    vertical. On each stretch [a, b] where the tangent is within 10° of vertical the
    normal is the rotation-minimising frame started from the normal at a (double
    reflection, Wang et al. 2008), turned about the tangent by a linearly growing angle
    so that it arrives at b on the nearer of ±(Z − (Z·t)t), which fixes the sign after
    b. For a path in a vertical plane the frame stays in that plane and no turn is
    needed: the normal turns exactly with the tangent.
    """

    def __init__(self, spline):
        duration = float(spline.x[-1])
        number = _DEFAULT_NORMAL_SAMPLES * (len(spline.x) - 1)
        sbar = duration * np.arange(number + 1) / number
        tangent = EvaluateSpline(spline, sbar, 1)
        tangent /= np.linalg.norm(tangent, axis=1)[:, None]
        vertical = np.hypot(tangent[:, 0], tangent[:, 1]) < _DEFAULT_NORMAL_VERTICAL_SINE
        # Stretches [first, last] of samples: the near-vertical samples and one well-
        # conditioned sample on each side (where the plain formula is trusted).
        change = np.flatnonzero(np.diff(vertical.astype(int)))
        starts = list(change[vertical[change + 1]] + 1)
        ends = list(change[vertical[change]])
        if vertical[0]:
            starts.insert(0, 0)
        if vertical[-1]:
            ends.append(number)
        self._zones = []  # (s̄_a, s̄_b, CubicSpline of the normal over [a, b])
        self._signs = [1.0]
        sign = 1.0
        for start, end in zip(starts, ends):
            first, last = max(start - 1, 0), min(end + 1, number)
            # The frame's steps: the samples, refined to a quarter of a sample spacing.
            fine = np.linspace(sbar[first], sbar[last], 4 * (last - first) + 1)
            position = EvaluateSpline(spline, fine, 0)
            fine_tangent = EvaluateSpline(spline, fine, 1)
            fine_tangent /= np.linalg.norm(fine_tangent, axis=1)[:, None]
            up = _UpNormal(fine_tangent[[0, -1]])
            normal = np.empty_like(position)
            normal[0] = sign * up[0]
            for i in range(len(fine) - 1):
                normal[i + 1] = _DoubleReflection(
                    position[i], position[i + 1], fine_tangent[i], fine_tangent[i + 1],
                    normal[i])
            if last < number:
                target_sign = 1.0 if normal[-1] @ up[1] >= 0 else -1.0
                target = target_sign * up[1]
                mismatch = math.atan2(np.cross(normal[-1], target) @ fine_tangent[-1],
                                      normal[-1] @ target)
                angle = mismatch * (fine - fine[0]) / (fine[-1] - fine[0])
                normal = (normal * np.cos(angle)[:, None]
                          + np.cross(fine_tangent, normal) * np.sin(angle)[:, None])
                normal[-1] = target
                sign = target_sign
            self._zones.append((float(fine[0]), float(fine[-1]),
                                CubicSpline(fine, normal, bc_type="not-a-knot", axis=0)))
            self._signs.append(sign)
        self._zone_start = np.array([zone[0] for zone in self._zones])
        self._zone_end = np.array([zone[1] for zone in self._zones])
        self._zone_start_list = self._zone_start.tolist()
        self._zone_end_list = self._zone_end.tolist()

    def EvaluateOne(self, sbar, tx, ty, tz):
        """Evaluate at one s̄ (in [0, duration]) with unit tangent (tx, ty, tz), on floats
        outside the near-vertical stretches; a float 3-tuple."""
        before = bisect.bisect_right(self._zone_start_list, sbar)
        if before > 0 and sbar <= self._zone_end_list[before - 1]:
            normal = self.Evaluate(np.array([sbar]), np.array([[tx, ty, tz]]))[0]
            return tuple(normal.tolist())
        # _UpNormal: Z − (Z·t)t, or X − (X·t)t where the tangent is vertical.
        nx, ny, nz = -tz * tx, -tz * ty, 1.0 - tz * tz
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        if length < _DEFAULT_NORMAL_FALLBACK:
            nx, ny, nz = 1.0 - tx * tx, -tx * ty, -tx * tz
            length = math.sqrt(nx * nx + ny * ny + nz * nz)
        scale = self._signs[before] / length
        return (nx * scale, ny * scale, nz * scale)

    def Evaluate(self, sbar, unit_tangents):
        """The unit normal at s̄ (K,) given the unit tangents there (K, 3)."""
        normal = _UpNormal(unit_tangents)
        if not self._zones:
            return normal
        # Zones before (or holding) each s̄: the sign after the last one ended.
        before = np.searchsorted(self._zone_start, sbar, side="right")
        inside = (before > 0) & (sbar <= self._zone_end[np.maximum(before - 1, 0)])
        signs = np.asarray(self._signs)[before]
        normal *= signs[:, None]
        for zone in np.unique(before[inside] - 1):
            rows = np.flatnonzero(inside & (before - 1 == zone))
            carried = _OrthogonalPart(self._zones[zone][2](sbar[rows]),
                                      unit_tangents[rows])
            normal[rows] = carried / np.linalg.norm(carried, axis=1)[:, None]
        return normal


def _DoubleReflection(x0, x1, t0, t1, r0):
    """The rotation-minimising frame's normal at x1 from r0 at x0 (Wang et al. 2008)."""
    v1 = x1 - x0
    c1 = v1 @ v1
    if c1 == 0.0:
        return r0
    r_left = r0 - (2.0 / c1) * (v1 @ r0) * v1
    t_left = t0 - (2.0 / c1) * (v1 @ t0) * v1
    v2 = t1 - t_left
    c2 = v2 @ v2
    r1 = r_left if c2 == 0.0 else r_left - (2.0 / c2) * (v2 @ r_left) * v2
    r1 = r1 - (r1 @ t1) * t1
    return r1 / np.linalg.norm(r1)


# --- arc length of σ -------------------------------------------------------------------
_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(_QUADRATURE_NODES)
_CHECK_NODES, _CHECK_WEIGHTS = np.polynomial.legendre.leggauss(_QUADRATURE_CHECK_NODES)


def _Integrate(sigma, segment, start, end, nodes, weights):
    """∫ |σ'(φ)| dφ over [start, end] ⊂ segment (vectorised, Gauss–Legendre)."""
    result = np.empty(len(segment))
    for first in range(0, len(segment), _CHUNK):
        rows = slice(first, first + _CHUNK)
        half = 0.5 * (end[rows] - start[rows])
        phi = (start[rows] + half)[:, None] + half[:, None] * nodes[None, :]
        speed = EvaluateSpeed(sigma, phi, np.broadcast_to(segment[rows][:, None],
                                                          phi.shape))
        result[rows] = half * (speed @ weights)
    return result


class _QuadratureWork:
    """Counts the Gauss–Legendre intervals of one from_points against its budget:
    _MAXIMUM_QUADRATURE_INTERVALS on any one σ segment (a near-cusp) and in all, or in
    proportion for more than _QUADRATURE_BUDGET_SEGMENTS segments; counted per segment
    to name where the work went."""

    def __init__(self, kept_indices):
        self.kept_indices = kept_indices
        self.intervals = 0
        self.per_segment = np.zeros(max(len(kept_indices) - 1, 1), dtype=np.int64)
        self.limit = max(_MAXIMUM_QUADRATURE_INTERVALS,
                         _MAXIMUM_QUADRATURE_INTERVALS * len(self.per_segment)
                         // _QUADRATURE_BUDGET_SEGMENTS)

    def Add(self, segment):
        self.intervals += len(segment)
        np.add.at(self.per_segment, segment, 1)
        if self.intervals > self.limit:
            self._Refuse(self.limit)
        most = self.per_segment[segment].max() if len(segment) else 0
        if most > _MAXIMUM_QUADRATURE_INTERVALS:
            self._Refuse(_MAXIMUM_QUADRATURE_INTERVALS)

    def _Refuse(self, limit):
        k = int(np.argmax(self.per_segment))
        pair = validation.NameRows(self.kept_indices[[k, k + 1]], "control point",
                                   last=" and ")
        raise ValueError(
            f"{validation.MessagePrefix()}points: the arc length between {pair} needs "
            f"more than {limit} quadrature intervals in all (a near-cusp of the spline "
            f"through the points, or a tolerance too tight for it); smooth or split the "
            f"path there, or loosen the tolerance")


def _SegmentArcLengths(sigma, segment, start, end, work, depth=0):
    """Arc length of σ over each [start, end] (inside one segment), adaptively split."""
    work.Add(segment)
    fine = _Integrate(sigma, segment, start, end, _NODES, _WEIGHTS)
    coarse = _Integrate(sigma, segment, start, end, _CHECK_NODES, _CHECK_WEIGHTS)
    unsure = np.flatnonzero(np.abs(fine - coarse) >
                            _QUADRATURE_RELATIVE_TOLERANCE * np.maximum(fine, 1e-300))
    if len(unsure) and depth < _QUADRATURE_MAXIMUM_DEPTH:
        middle = 0.5 * (start[unsure] + end[unsure])
        fine[unsure] = (
            _SegmentArcLengths(sigma, segment[unsure], start[unsure], middle, work,
                               depth + 1)
            + _SegmentArcLengths(sigma, segment[unsure], middle, end[unsure], work,
                                 depth + 1))
    return fine


def _InvertArcLength(sigma, phi, arc_length_at_knots, targets, work):
    """φ with s(φ) = target for each target, by Newton safeguarded with bisection.

    s(φ) is increasing, f(φ) = s(φ) − target has f' = |σ'(φ)| ≥ 0, and the root is
    bracketed by the σ knots around the target; a Newton step that leaves the current
    bracket (or a vanishing |σ'|) is replaced by bisection.
    """
    segment = np.clip(np.searchsorted(arc_length_at_knots, targets, side="right") - 1, 0,
                      len(phi) - 2)
    low = phi[segment].copy()
    high = phi[segment + 1].copy()
    span = arc_length_at_knots[segment + 1] - arc_length_at_knots[segment]
    fraction = np.clip((targets - arc_length_at_knots[segment]) / span, 0.0, 1.0)
    result = low + fraction * (high - low)
    # Rounding floor of s(φ) itself: cumulative sums of the segment lengths.
    residual_tolerance = 8 * np.finfo(float).eps * max(arc_length_at_knots[-1], 1e-300)
    active = np.arange(len(targets))
    for _ in range(100):
        if not len(active):
            break
        seg = segment[active]
        value = result[active]
        # Adaptive like the segment lengths: a bend where |σ'| nearly vanishes needs it.
        residual = (arc_length_at_knots[seg]
                    + _SegmentArcLengths(sigma, seg, phi[seg], value, work)
                    - targets[active])
        high[active] = np.where(residual > 0, value, high[active])
        low[active] = np.where(residual < 0, value, low[active])
        slope = EvaluateSpeed(sigma, value, seg)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = value - residual / slope
        inside = (slope > 0) & (newton >= low[active]) & (newton <= high[active])
        update = np.where(inside, newton, 0.5 * (low[active] + high[active]))
        done = (np.abs(residual) <= residual_tolerance) | (
            high[active] - low[active] <= 4 * np.finfo(float).eps * np.abs(value))
        update = np.where(done, value, update)
        result[active] = update
        active = active[~done]
    return result


def _ResampleAtConstantSpeed(sigma, phi, arc_length_at_knots, speed, tolerance,
                             initial_segments, closed, work, control_sbar):
    """P̄ through σ at uniform arc length, with m grown until the speed error ≤ tolerance.

    Interpolation theory predicts the speed error of P̄ falls like m^(−rate) with rate
    between 2 (σ''' jumps at its knots) and 3; the rate is re-estimated from the last two
    builds to predict the next m. A closed path gets a periodic P̄. Errors name the
    control point nearest the worst speed error.
    """
    def Where(sbar_worst):
        k = int(np.argmin(np.abs(control_sbar - sbar_worst)))
        return (f" (worst near "
                f"{validation.NameRows([work.kept_indices[k]], 'control point')})")

    length = arc_length_at_knots[-1]
    duration = length / speed
    maximum_segments = max(_MAXIMUM_SEGMENTS,
                           _SEGMENTS_PER_CONTROL_SEGMENT * initial_segments)
    segments = max(16, initial_segments)
    rate = 3.0
    previous = None
    stalled = 0
    while True:
        targets = length * np.arange(segments + 1) / segments
        phi_resampled = _InvertArcLength(sigma, phi, arc_length_at_knots, targets, work)
        phi_resampled[0], phi_resampled[-1] = phi[0], phi[-1]
        sbar = duration * np.arange(segments + 1) / segments
        values = sigma(phi_resampled)
        if closed:
            values[-1] = values[0]
        spline = CubicSpline(sbar, values, bc_type="periodic" if closed else "not-a-knot",
                             axis=0)
        error, sbar_worst = _SpeedError(spline, speed, tolerance)
        if error <= tolerance:
            return spline, error
        # P̄'s knots falling on or between σ's knots (where σ's third derivative jumps)
        # make the error wobble by tens of per cent from one m to the next: only a fall
        # that fails twice in a row is the floor of rounding or a near-cusp.
        stalled = stalled + 1 if previous is not None and error >= previous[1] else 0
        if stalled >= 2:
            raise ValueError(
                f"tolerance {tolerance:g} is not reachable for these points: the speed "
                f"error stopped falling ({previous[1]:.3g} with {previous[0]} segments, "
                f"{error:.3g} with {segments}{Where(sbar_worst)}); rounding or a "
                f"near-cusp of the spline through the points limits it")
        if previous is not None:
            rate = float(np.clip(math.log(previous[1] / error)
                                 / math.log(segments / previous[0]), 1.0, 4.0))
        if not stalled:
            previous = (segments, error)
        growth = np.clip(1.1 * (error / tolerance) ** (1.0 / rate), 1.25, 16.0)
        built, segments = segments, int(math.ceil(segments * growth))
        if segments > maximum_segments:
            raise ValueError(_OutOfSegments(tolerance, error, built, segments,
                                            Where(sbar_worst), phi, maximum_segments))


def _OutOfSegments(tolerance, error, built, needed, where, phi, maximum_segments) -> str:
    """The refusal of a tolerance the next P̄ would need more than ``maximum_segments``
    segments for (the limit itself not reached: the build stops before it)."""
    spacing = float(np.median(np.diff(phi)))
    message = (f"tolerance {tolerance:g} is out of reach for these points: the speed "
               f"error is still {error:.3g} with {built} segments{where}, and the next "
               f"build would need about {needed}, ")
    if maximum_segments > _MAXIMUM_SEGMENTS:
        # The bound of so many points (over 2**17) is per point, and P̄ needing more
        # than _SEGMENTS_PER_CONTROL_SEGMENT segments per point means the spline
        # through them wiggles between them (their rounding or noise): a smooth path
        # through 10**6 points needs one or two.
        return message + (
            f"more than the {_SEGMENTS_PER_CONTROL_SEGMENT} per control point a path "
            f"may have: the points are a median {spacing * 1e6:.3g} µm apart, a scan "
            "denser than the "
            "tolerance can use (its rounding or noise makes the spline through it "
            "wiggle); smooth it (path.smoothing, the length it is averaged over: a "
            "few mm) or decimate it (keep every k-th point), or loosen path.tolerance")
    return message + (
        f"more than a path is allowed (its points a median {spacing * 1e3:.3g} mm "
        "apart); smooth the path there (a near-cusp or a tight bend), or loosen "
        "path.tolerance")


def _SpeedError(spline, speed, tolerance):
    """(max | |P̄'| − v | / v over P̄, an s̄ where it is reached), sampled densely where
    it matters.

    Every interval is checked at its knots and at _SPEED_CHECK_FRACTIONS; intervals whose
    sampled error exceeds half the tolerance are re-checked at _DENSE_CHECK_POINTS points,
    so a peak between the coarse fractions cannot hide a violation. (Per interval the
    error is the square root of a quartic in s̄ with at most three extrema; 7 interior
    samples catch its peak to well within a factor 2, and the dense grid resolves the
    peak to O((1/64)²) of its curvature.)
    """
    breaks = spline.x
    at_knots = np.abs(np.linalg.norm(spline(breaks, 1), axis=1) - speed) / speed
    worst, where = float(np.max(at_knots)), float(breaks[np.argmax(at_knots)])
    number = len(breaks) - 1
    for first in range(0, number, _CHUNK):
        segment = np.arange(first, min(first + _CHUNK, number))
        error = _IntervalSpeedError(spline, speed, segment, _SPEED_CHECK_FRACTIONS)
        suspect = segment[error > 0.5 * tolerance]
        if float(np.max(error)) > worst:
            worst, where = float(np.max(error)), float(breaks[segment[np.argmax(error)]])
        for start in range(0, len(suspect), _CHUNK // 8):
            rows = suspect[start:start + _CHUNK // 8]
            dense = _IntervalSpeedError(spline, speed, rows, _DENSE_FRACTIONS)
            if float(np.max(dense)) > worst:
                worst, where = float(np.max(dense)), float(breaks[rows[np.argmax(dense)]])
    return worst, where


def _IntervalSpeedError(spline, speed, segment, fractions):
    breaks = spline.x
    width = breaks[segment + 1] - breaks[segment]
    sbar = breaks[segment][:, None] + width[:, None] * fractions
    segment_grid = np.broadcast_to(segment[:, None], sbar.shape)
    return np.max(np.abs(EvaluateSpeed(spline, sbar, segment_grid) - speed), axis=1) / speed
