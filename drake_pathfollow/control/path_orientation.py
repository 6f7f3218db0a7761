"""The tool orientation the path asks for at s̄: the travel axis along its tangent and the
approach axis against its surface normal. The start pose, the reach check along the path
and the joint speed limit all put the tool this way."""

import dataclasses
import math
import weakref

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix

from drake_pathfollow.control import vector3
from drake_pathfollow.control.travel import (
    AlignmentRateOnFloats, BaseAzimuthRate, DesiredApproachAxisInPlaneOnFloats,
    HeadingRate, HeadingTarget, PathLine, ReverseSign, RotateAbout, RotateAboutOnFloats,
    SignedAngleAbout)
from drake_pathfollow.path import DesiredPath


def ToolOrientationOnPath(path: DesiredPath, sbar: float, travel_axis_E,
                          approach_axis_E) -> RotationMatrix:
    """R_WE with the travel axis along the path tangent and the approach axis against
    the surface normal at s̄."""
    a_E = np.asarray(travel_axis_E, dtype=float)
    b_E = np.asarray(approach_axis_E, dtype=float)
    a_W = path.velocity(sbar) / np.linalg.norm(path.velocity(sbar))
    b_W = -np.asarray(path.normal(sbar), dtype=float)
    b_W = b_W - a_W * (a_W @ b_W)
    b_W /= np.linalg.norm(b_W)
    # R_WE maps the E basis (a_E, b_E, a_E × b_E) onto the W basis (a_W, b_W, a_W × b_W).
    basis_E = np.column_stack([a_E, b_E, np.cross(a_E, b_E)])
    basis_W = np.column_stack([a_W, b_W, np.cross(a_W, b_W)])
    return RotationMatrix(basis_W @ basis_E.T)


def _Basis(a_W, b_W, a_E, b_E) -> np.ndarray:
    """R_WE mapping the E basis (a_E, b_E, a_E × b_E) onto (a_W, b_W, a_W × b_W)."""
    # The crosses on floats: np.cross costs ~20 µs a call, and the planner asks for
    # thousands of frames.
    basis_E = np.column_stack([a_E, b_E, vector3.Cross(a_E, b_E)])
    basis_W = np.column_stack([a_W, b_W, vector3.Cross(a_W, b_W)])
    return basis_W @ basis_E.T


# Spacing of the grid the heading is carried along (the hold policy transports it,
# follow and reverse filter it), m. The grid starts at the path start whatever points
# are asked, so the orientation at an s̄ does not depend on which others are asked (the
# planner refines its joint path by asking more).
_HEADING_GRID_SPACING = 0.5e-3
# Step of the central differences of the orientation along the path, m.
_DIFFERENCE_STEP = 1e-6
# Longest step the heading is carried with the approach axis in, m (Transported).
_TRANSPORT_STEP = 0.05e-3
# The heading carried along each path's grid, per travel settings and tool axes: it does
# not depend on the points asked (the planner asks again as it refines).
_CARRIED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
# The follow / reverse target's turn and the speed cap from it, per path and settings.
_TARGET_TURNS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
# Fraction of max_heading_rate the speed plan lets the follow and reverse target turn at
# (HeadingSpeedCap): the rest is the filter's to catch up with the lag its acceleration
# limit leaves where a turn begins (the joints' margin is the same 0.8). At the asked
# speed, a spiral's tangent turning at 5 rad/s against 0.5 left the tool pointing
# backwards (heading error π), a blade's U-turns 2.6 rad behind.
HEADING_RATE_MARGIN = 0.8
# How far the planned follow / reverse heading may fall behind its target where the
# target's rate steps (HeadingSpeedCap lowers the speed until it does not), rad; how
# often the cap is lowered for it; how many grid points before a lag's build-up are
# slowed with it.
HEADING_LAG_TOLERANCE = 0.05
_LAG_ITERATIONS = 6
_LAG_LEAD_POINTS = 4
# A lag below this is none (where the build-up of one starts), rad.
_LAG_FLOOR = 1e-3 * HEADING_LAG_TOLERANCE


def ToolOrientationsAlongPath(path: DesiredPath, sbar, travel_axis_E, approach_axis_E,
                              travel=None) -> list[RotationMatrix]:
    """R_WE at each s̄ as the run's travel mode will put the tool there:
    with ``travel`` None or mode tool_axis, ToolOrientationOnPath (turned about the travel
    axis by the tilt angle); with tool_plane, the approach axis on the lead/tilt target
    (DesiredApproachAxisInPlane) and the heading as its policy carries it from the path
    start (along the policy's target there: the tangent, reverse's the path's line, so
    the start pose, solved with this frame at s̄ = 0, is on it): ``hold`` transports it with the approach axis (the
    smallest rotation between neighbouring grid points) and turns it with the tool's way
    round the base axis, ``follow`` and ``reverse`` run the controller's heading filter
    along the path onto the tangent (follow) or the path's line (reverse, PathLine) at
    the path speed or, where the target turns faster than that lets the filter follow,
    at the speed the plan holds the run to there (HeadingSpeedCap). The
    heading is carried on a fixed grid from the path start and taken part of a step to
    an s̄ between its points: the result at an s̄ is the same whatever else is asked."""
    return _FramesAlongPath(path, sbar, travel_axis_E, approach_axis_E, travel)[0]


def ToolAngularVelocitiesAlongPath(path: DesiredPath, sbar, travel_axis_E,
                                   approach_axis_E, travel=None) -> np.ndarray:
    """ω_WE per metre of path (rad/m, in W, (n, 3)) of the orientation
    ToolOrientationsAlongPath gives, at each s̄: its derivative along the path, not a
    difference between the asked points (which on a 3 mm U-turn with lead, 1 mm apart,
    is off by tens of percent). tool_axis: a central difference of the closed form;
    tool_plane: the same of the heading carried between the grid's points (a smooth
    function of s̄ there: b × b' plus the policy's spin about b, up to the transport's
    step)."""
    return _FramesAlongPath(path, sbar, travel_axis_E, approach_axis_E, travel,
                            rates=True)[1]


def HeadingSpeedCap(path: DesiredPath, travel) -> tuple[np.ndarray, np.ndarray] | None:
    """The path speed at which the follow / reverse heading stays on its target: (s̄ of
    the heading grid (n,), v_max there in m/s (n,), inf where the target does not
    turn), None with tool_axis or hold.

    The target (the tangent, or the path's line for reverse, within the plane of the
    approach axis on its lead/tilt target) turns about that axis by κ_h rad per metre of
    path, so at v m/s by κ_h·v rad/s: the heading filter, at most max_heading_rate,
    follows it only while κ_h·v is below that; the cap is HEADING_RATE_MARGIN of it
    (each point taking the faster turn of its two grid steps). Where the target's rate
    steps (a bend starts, ends or reverses) the filter's rate follows at
    max_heading_acceleration and the heading falls behind by (step)²/(2α): the planner
    runs the filter at the capped speed (the heading it carries) and lowers the cap
    where the heading falls more than HEADING_LAG_TOLERANCE behind, until it does not
    (up to _LAG_ITERATIONS times; PlannedHeadingLag says what is left)."""
    if travel is None or travel.mode != "tool_plane" or travel.heading == "hold":
        return None
    carried = _Carried(path, travel)
    return carried[0], carried[5]


def _RateCap(path, travel) -> np.ndarray:
    """HEADING_RATE_MARGIN·max_heading_rate / |κ_h| at each heading grid point, m/s."""
    _, turn = _TargetTurn(path, travel)
    per_point = np.abs(turn)
    per_point = np.maximum(np.concatenate([per_point, [0.0]]),
                           np.concatenate([[0.0], per_point]))
    with np.errstate(divide="ignore", over="ignore"):
        return HEADING_RATE_MARGIN * travel.max_heading_rate / per_point


def PlannedHeadingLag(path: DesiredPath, travel_axis_E, approach_axis_E,
                      travel) -> tuple[float, float] | None:
    """How far the follow / reverse heading the planner carries along the path (the
    controller's filter run at the speed HeadingSpeedCap leaves) lags its target at
    most: (|lag| rad, s̄ where), None with tool_axis or hold. (The heading in W does not
    depend on the tool's axes; they are taken for symmetry with the other functions.)"""
    if travel is None or travel.mode != "tool_plane" or travel.heading == "hold":
        return None
    grid, lags = _Carried(path, travel)[0], _Carried(path, travel)[4]
    k = int(np.argmax(np.abs(lags)))
    return float(abs(lags[k])), float(grid[k])


def _HeadingGrid(path) -> np.ndarray:
    """The fixed grid of s̄ the heading is carried along (from the path start)."""
    duration, speed = path.duration, path.speed
    step = _HEADING_GRID_SPACING / speed
    grid = np.arange(0.0, duration, step)
    if duration - grid[-1] > 1e-9 * step:
        grid = np.append(grid, duration)
    else:
        grid[-1] = duration
    return grid


def _ApproachOnFloats(path, travel, s) -> np.ndarray:
    return np.array(_ApproachTuple(path, travel, s))


def _ApproachTuple(path, travel, s) -> tuple:
    # On floats (PointFrameFloats, the controller's own): called for every 0.05 mm
    # sub-step, where path.velocity and path.normal cost ~80 µs a point in numpy.
    _, dP, _, normal = path.PointFrameFloats(s)
    return DesiredApproachAxisInPlaneOnFloats(dP, normal, travel.lead_angle,
                                              travel.tilt_angle)


def _TargetTurn(path, travel):
    """(heading grid s̄ (n,), the follow / reverse target's turn about the approach
    axis over each grid step, rad per metre of path (n − 1,)); the reverse target's sign
    is left out (a switch is the heading's, not the path's)."""
    key = travel
    cached = _TARGET_TURNS.setdefault(path, {})
    if key not in cached:
        grid = _HeadingGrid(path)
        line = (PathLine(path, travel.reverse_window) if travel.heading == "reverse"
                else None)
        targets, axes = [], []
        for s in grid:
            b = _ApproachOnFloats(path, travel, s)
            direction = (np.array(path.PointFrameFloats(s)[1]) if line is None
                         else line(s))
            targets.append(HeadingTarget(direction, b))
            axes.append(b)
        turn = np.zeros(len(grid) - 1)
        for k in range(1, len(grid)):
            if targets[k] is not None and targets[k - 1] is not None:
                turn[k - 1] = (SignedAngleAbout(axes[k], targets[k - 1], targets[k])
                               / ((grid[k] - grid[k - 1]) * path.speed))
        cached[key] = (grid, turn)
    return cached[key]


def _ToolAxisFrame(path, s, a_E, b_E, tilt) -> RotationMatrix:
    R = ToolOrientationOnPath(path, s, a_E, b_E)
    if tilt:
        a_W = R.matrix() @ a_E
        R = RotationMatrix(AngleAxis(tilt, a_W)) @ R
    return R


def _FramesAlongPath(path, sbar, travel_axis_E, approach_axis_E, travel, rates=False):
    """(R_WE list, ω_WE per metre (n, 3) or None) at the s̄ ``sbar``."""
    sbar = np.asarray(sbar, dtype=float).ravel()
    a_E = np.asarray(travel_axis_E, dtype=float)
    b_E = np.asarray(approach_axis_E, dtype=float)
    duration, speed = path.duration, path.speed
    h = _DIFFERENCE_STEP / speed

    def Bracket(s):
        return max(s - h, 0.0), min(s + h, duration)

    if travel is None or travel.mode == "tool_axis":
        tilt = 0.0 if travel is None else travel.tilt_angle
        result = [_ToolAxisFrame(path, s, a_E, b_E, tilt) for s in sbar]
        if not rates:
            return result, None
        w = np.empty((len(sbar), 3))
        for i, s in enumerate(sbar):
            lo, hi = Bracket(s)
            before = _ToolAxisFrame(path, lo, a_E, b_E, tilt)
            after = _ToolAxisFrame(path, hi, a_E, b_E, tilt)
            relative = (before.inverse() @ after).ToAngleAxis()
            w[i] = before.matrix() @ (relative.axis() * relative.angle()
                                      / ((hi - lo) * speed))
        return result, w
    if len(sbar) == 0:
        return [], np.zeros((0, 3)) if rates else None

    def Approach(s):
        return _ApproachOnFloats(path, travel, s)

    def Transported(a_W, b_W, s0, s1, b_new):
        return _Transported(path, travel, a_W, b_W, s0, s1, b_new)

    grid, headings, approaches, spins = _Carried(path, travel)[:4]
    hold = travel.heading == "hold"

    def Frame(s):
        s = min(max(float(s), 0.0), duration)
        k = int(np.searchsorted(grid, s))
        if grid[k] == s:
            a_s, b_s = headings[k], approaches[k]
        else:
            # Part of the step from grid point k − 1: carried the same way, the spin
            # linear between the points' (hold: turned with the way round the base
            # axis so far).
            b_s = Approach(s)
            a_s = Transported(headings[k - 1], approaches[k - 1], grid[k - 1], s, b_s)
            dt = s - grid[k - 1]
            if hold:
                p0 = np.array(path.PointFrameFloats(grid[k - 1])[0])
                p1 = np.array(path.PointFrameFloats(s)[0])
                angle = BaseAzimuthRate(p0, p1 - p0) * float(b_s[2])
            else:
                # The turn of the step as a cubic in its fraction f with the step's
                # whole turn and the spins at its ends (per s̄) as slopes.
                step = grid[k] - grid[k - 1]
                f = dt / step
                start, end, total = spins[k]
                angle = ((f ** 3 - 2 * f ** 2 + f) * start * step
                         + (3 * f ** 2 - 2 * f ** 3) * total + (f ** 3 - f ** 2) * end * step)
            a_s = RotateAbout(b_s, a_s, angle)
        return RotationMatrix(_Basis(a_s, b_s, a_E, b_E))

    result = [Frame(s) for s in sbar]
    if not rates:
        return result, None
    # The derivative of this R_WE(s̄) itself (between grid points a smooth function of
    # s̄), so that the joint path's q' is the derivative of the q it solves.
    w = np.empty((len(sbar), 3))
    for i, s in enumerate(sbar):
        lo, hi = Bracket(s)
        before, after = Frame(lo), Frame(hi)
        relative = (before.inverse() @ after).ToAngleAxis()
        w[i] = before.matrix() @ (relative.axis() * relative.angle() / ((hi - lo) * speed))
    return result, w


def _CarriedOnce(a_W, b_W, b_new) -> tuple:
    """The heading a_W carried with the approach axis's smallest rotation b_W → b_new
    (3-vectors as tuples or arrays; a tuple back). On floats: the planner carries a
    heading through ~10⁴ sub-steps a path, where numpy's per-call cost on 3-vectors
    was most of the plan's time."""
    turn = AlignmentRateOnFloats(b_W, b_new, 1.0)
    angle = vector3.Norm(turn)
    if angle > 0:
        a_W = RotateAboutOnFloats(vector3.Divide(turn, angle), a_W, angle)
    a_W = vector3.AddScaled(a_W, -vector3.Dot(a_W, b_new), b_new)
    return vector3.Unit(a_W)


def _Transported(path, travel, a_W, b_W, s0, s1, b_new) -> np.ndarray:
    """_CarriedOnce through sub-steps of at most _TRANSPORT_STEP: one smallest rotation
    from a fixed b spins the heading about b by ~θ|b'|/2 as b moves off (0.6 rad/m on a
    3 mm U-turn with a 10° lead over half a millimetre), a kink at each grid point that
    the joint path's q'' (joint 6's) then sees; the sub-steps make it a hundredth."""
    count = max(1, int(math.ceil((s1 - s0) * path.speed / _TRANSPORT_STEP - 1e-9)))
    a_W, b_W = vector3.Floats(a_W), vector3.Floats(b_W)
    for j in range(1, count):
        b_j = _ApproachTuple(path, travel, s0 + (s1 - s0) * j / count)
        a_W = _CarriedOnce(a_W, b_W, b_j)
        b_W = b_j
    return np.array(_CarriedOnce(a_W, b_W, vector3.Floats(b_new)))


def _Carried(path, travel):
    """_CarryHeading's result for these settings, cached per path (the heading in W
    does not depend on the tool's axes), with (follow and reverse) the speed cap it was
    carried at, lowered where it left the heading more than HEADING_LAG_TOLERANCE
    behind (HeadingSpeedCap)."""
    cached = _CARRIED.setdefault(path, {})
    if travel not in cached:
        def Approach(s):
            return _ApproachOnFloats(path, travel, s)

        def Transported(a_W, b_W, s0, s1, b_new):
            return _Transported(path, travel, a_W, b_W, s0, s1, b_new)

        if travel.heading == "hold":
            cached[travel] = _CarryHeading(path, travel, Approach, Transported) + (None,)
        else:
            cap = _RateCap(path, travel)
            for _ in range(_LAG_ITERATIONS):
                carried = _CarryHeading(path, travel, Approach, Transported, cap)
                lower = _LowerCap(cap, carried[4])
                if lower is None:
                    break
                cap = lower
            else:
                carried = _CarryHeading(path, travel, Approach, Transported, cap)
            cached[travel] = carried + (cap,)
    return cached[travel]


def _LowerCap(cap, lags):
    """The cap lowered where the heading carried at it falls more than
    HEADING_LAG_TOLERANCE behind (None if it nowhere does): for each excursion of the
    lag above the tolerance, over the stretch where it builds up to its peak (back from
    the peak while it grows from above _LAG_FLOOR, and _LAG_LEAD_POINTS before), to the stretch's lowest cap
    times the square root of tolerance / peak (the lag an acceleration-limited filter
    leaves goes with the rate step squared, the step with the speed), at most 0.9."""
    size = np.abs(lags)
    over = size > HEADING_LAG_TOLERANCE
    if not over.any():
        return None
    lowered = cap.copy()
    n, k = len(size), 0
    while k < n:
        if not over[k]:
            k += 1
            continue
        stop = k
        while stop < n and over[stop]:
            stop += 1
        peak = k + int(np.argmax(size[k:stop]))
        start = peak
        while start > 0 and _LAG_FLOOR < size[start - 1] <= size[start]:
            start -= 1
        region = slice(max(0, start - _LAG_LEAD_POINTS), peak + 1)
        finite = cap[region][np.isfinite(cap[region])]
        # A straight stretch (no cap) before the bend is slowed to the bend's cap.
        reference = float(finite.min()) if finite.size else math.inf
        factor = min(0.9, 0.95 * math.sqrt(HEADING_LAG_TOLERANCE / size[peak]))
        lowered[region] = np.minimum(lowered[region],
                                     np.minimum(cap[region], reference) * factor)
        k = stop
    return lowered


# Longest time step of the heading filter the planner runs (_FilterStep), s: a grid
# step at the speed the heading's turn allows can take a second or more.
_FILTER_STEP = 0.01
_FILTER_STEPS_MAX = 10000


def _FilterStep(error: float, feedforward: float, rate: float, travel,
                duration: float) -> tuple[float, float]:
    """The controller's heading filter (HeadingRate) run for ``duration`` from the
    signed ``error`` to a target turning at ``feedforward`` rad/s and the rate ``rate``,
    in sub-steps of at most _FILTER_STEP, each with the exact gain of its length
    ((1 − e^(−k·h))/h for k = heading_gain: the Euler gain overshoots where k·h nears 1;
    heading_gain 60 on 25 ms steps made a zig-zag heading Toppra could not
    parameterize). The rate is linear in time over each sub-step. Returns (the heading's
    turn, rad; the rate at the end, rad/s)."""
    # At most _FILTER_STEPS_MAX sub-steps (each exact for its length): a plan that crawls
    # (a heading acceleration of 1e-300) made one step last for ever, and planning
    # never ended; the plan is refused afterwards (RefuseCrawlingPlan).
    count = min(_FILTER_STEPS_MAX, max(1, int(math.ceil(duration / _FILTER_STEP - 1e-9))))
    h = duration / count
    exact = dataclasses.replace(
        travel, heading_gain=-math.expm1(-travel.heading_gain * h) / h)
    angle = 0.0
    for _ in range(count):
        previous = rate
        rate = HeadingRate(error, feedforward, previous, exact, h)
        turn = 0.5 * (previous + rate) * h
        angle += turn
        error += feedforward * h - turn
    return angle, rate


def _CarryHeading(path, travel, Approach, Transported, cap=None):
    """The heading policy run along the fixed grid from the path start: (grid s̄,
    headings (n, 3), approach axes (n, 3), the spin of the step into each point in rad
    per s̄ (hold: (n,), its mean; follow and reverse: (n, 3), at the step's start and
    end, and the step's whole turn in rad), the heading's signed lag behind its target at each point, rad (0 with hold)).

    follow and reverse run the controller's filter (HeadingRate) in the time the tool
    takes over each step at the path speed or, slower, at HeadingSpeedCap's: the speed
    plan holds the run to that cap, so this is the heading the run will have. Its gain
    is the exact one of the step, (1 − e^(−k·dt))/dt, not k: with the grid's 25 ms
    steps at 20 mm/s and heading_gain 60 (k·dt = 1.5, where the controller's 4 ms tick
    has 0.24) the Euler step overshot its target at every point, a zig-zag heading
    Toppra found no parameterization for."""
    speed = path.speed
    hold = travel.heading == "hold"
    grid = _HeadingGrid(path)
    # The heading at the grid points and the spin (rad per s̄) of the step into each.
    headings, approaches = np.empty((len(grid), 3)), np.empty((len(grid), 3))
    spins = np.zeros(len(grid))
    # follow / reverse: the filter's rate (rad/s) at each point and the factor by which
    # the step into it is slower than at the path speed.
    rates, stretches = np.zeros(len(grid)), np.ones(len(grid))
    if not hold:
        # How much slower than at the path speed the tool passes each point: the speed
        # HeadingSpeedCap allows there, which the speed plan holds the run to.
        stretches = np.maximum(1.0, speed / (_RateCap(path, travel) if cap is None
                                             else cap))
    totals = np.zeros(len(grid))  # the heading's turn over the step into each point
    lags = np.zeros(len(grid))
    a_W = b_W = None
    sign, rate, g_previous = 1.0, 0.0, None
    line = PathLine(path, travel.reverse_window) if travel.heading == "reverse" else None
    for k, s in enumerate(grid):
        dP = np.array(path.PointFrameFloats(s)[1])
        b_new = Approach(s)
        if a_W is None:
            # The start heading is the policy's target there (reverse: the path's line,
            # not the first tangent, which on a 90° zigzag is 45° off it and left the
            # plan creeping at 0.1 mm/s while the heading turned; the start pose is
            # solved with this frame, ToolOrientationsAlongPath at s̄ = 0).
            a_W = HeadingTarget(dP if line is None else line(s), b_new)
            if a_W is None:
                a_W = HeadingTarget(dP, b_new)
            g_previous = a_W
        else:
            a_W = Transported(a_W, b_W, grid[k - 1], s, b_new)
            dt = float(s - grid[k - 1])
            if hold:
                # Turned with the tool's way round the base axis (the controller's hold).
                p0 = np.array(path.PointFrameFloats(grid[k - 1])[0])
                p1 = np.array(path.PointFrameFloats(s)[0])
                azimuth = BaseAzimuthRate(p0, p1 - p0)
                a_W = RotateAbout(b_new, a_W, azimuth * float(b_new[2]))
                spins[k] = azimuth * float(b_new[2]) / dt
            else:
                g = HeadingTarget(dP if line is None else line(s), b_new)
                if g is not None:
                    # The step's time at the speed the plan allows the turn (≥ dt):
                    # the reciprocal of that speed averaged between the points.
                    dt_run = dt * 0.5 * (stretches[k - 1] + stretches[k])
                    if line is not None:
                        sign = ReverseSign(a_W, g, sign, travel.reverse_hysteresis)
                    # The target's turn over the step, spread evenly over its time.
                    turned = (SignedAngleAbout(b_new, g_previous, g)
                              if g_previous is not None else 0.0)
                    # The error at the step's start (against the target before its
                    # turn, which is fed forward).
                    error = SignedAngleAbout(b_new, a_W, sign * g) - turned
                    angle, rate = _FilterStep(error, turned / dt_run, rate, travel,
                                              dt_run)
                    a_W = RotateAbout(b_new, a_W, angle)
                    lags[k] = SignedAngleAbout(b_new, a_W, sign * g)
                    g_previous = g
                    totals[k] = angle
                rates[k] = rate
        b_W = b_new
        headings[k], approaches[k] = a_W, b_W
    if not hold:
        # Per step: the spin per s̄ at its start and end, and its whole turn (Frame).
        per_point = rates * stretches
        spins = np.stack([np.concatenate([[0.0], per_point[:-1]]), per_point, totals],
                         axis=1)
    return grid, headings, approaches, spins, lags
