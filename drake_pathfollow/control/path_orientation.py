"""The tool orientation the path asks for at s̄: the travel axis along its tangent and the
approach axis against its surface normal. The start pose, the reach check along the path
and the joint speed limit all put the tool this way."""

import math
import weakref

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix

from drake_pathfollow.control.travel import (
    AlignmentRate, BaseAzimuthRate, DesiredApproachAxisInPlaneOnFloats, HeadingRate,
    HeadingTarget, PathLine, ReverseSign, RotateAbout, SignedAngleAbout)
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
    basis_E = np.column_stack([a_E, b_E, np.cross(a_E, b_E)])
    basis_W = np.column_stack([a_W, b_W, np.cross(a_W, b_W)])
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


def ToolOrientationsAlongPath(path: DesiredPath, sbar, travel_axis_E, approach_axis_E,
                              travel=None) -> list[RotationMatrix]:
    """R_WE at each s̄ as the run's travel mode will put the tool there:
    with ``travel`` None or mode tool_axis, ToolOrientationOnPath (turned about the travel
    axis by the tilt angle); with tool_plane, the approach axis on the lead/tilt target
    (DesiredApproachAxisInPlane) and the heading as its policy carries it from the path
    start (along the tangent there): ``hold`` transports it with the approach axis (the
    smallest rotation between neighbouring grid points) and turns it with the tool's way
    round the base axis, ``follow`` and ``reverse`` run the controller's heading filter
    along the path at the path speed onto the tangent (follow) or the path's line
    (reverse, PathLine); a turn faster than max_heading_rate is followed late. The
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
        # On floats (PointFrameFloats, the controller's own): called for every 0.05 mm
        # sub-step, where path.velocity and path.normal cost ~80 µs a point in numpy.
        _, dP, _, normal = path.PointFrameFloats(s)
        return np.array(DesiredApproachAxisInPlaneOnFloats(
            dP, normal, travel.lead_angle, travel.tilt_angle))

    def Carried(a_W, b_W, b_new):
        # The heading carried with the approach axis's smallest rotation.
        turn = AlignmentRate(b_W, b_new, 1.0)
        angle = float(np.linalg.norm(turn))
        if angle > 0:
            a_W = RotateAbout(turn / angle, a_W, angle)
        a_W = a_W - b_new * float(a_W @ b_new)
        return a_W / np.linalg.norm(a_W)

    def Transported(a_W, b_W, s0, s1, b_new):
        # Carried through sub-steps of at most _TRANSPORT_STEP: one smallest rotation
        # from a fixed b spins the heading about b by ~θ|b'|/2 as b moves off (0.6 rad/m
        # on a 3 mm U-turn with a 10° lead over half a millimetre), a kink at each grid
        # point that the joint path's q'' (joint 6's) then sees; the sub-steps make it
        # a hundredth.
        count = max(1, int(math.ceil((s1 - s0) * speed / _TRANSPORT_STEP - 1e-9)))
        for j in range(1, count):
            b_j = Approach(s0 + (s1 - s0) * j / count)
            a_W = Carried(a_W, b_W, b_j)
            b_W = b_j
        return Carried(a_W, b_W, b_new)

    key = (tuple(a_E), tuple(b_E), travel)
    cached = _CARRIED.setdefault(path, {})
    if key not in cached:
        cached[key] = _CarryHeading(path, travel, Approach, Transported)
    grid, headings, approaches, spins = cached[key]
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
                f = dt / (grid[k] - grid[k - 1])
                angle = (spins[k - 1] + 0.5 * f * (spins[k] - spins[k - 1])) * dt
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


def _CarryHeading(path, travel, Approach, Transported):
    """The heading policy run along the fixed grid from the path start: (grid s̄,
    headings (n, 3), approach axes (n, 3), spin of the step into each point, rad per
    s̄)."""
    duration, speed = path.duration, path.speed
    hold = travel.heading == "hold"
    step = _HEADING_GRID_SPACING / speed
    grid = np.arange(0.0, duration, step)
    if duration - grid[-1] > 1e-9 * step:
        grid = np.append(grid, duration)
    else:
        grid[-1] = duration
    # The heading at the grid points and the spin (rad per s̄) of the step into each.
    headings, approaches = np.empty((len(grid), 3)), np.empty((len(grid), 3))
    spins = np.zeros(len(grid))
    a_W = b_W = None
    sign, rate, g_previous = 1.0, 0.0, None
    line = PathLine(path, travel.reverse_window) if travel.heading == "reverse" else None
    for k, s in enumerate(grid):
        dP = np.array(path.PointFrameFloats(s)[1])
        b_new = Approach(s)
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
                    if line is not None:
                        sign = ReverseSign(a_W, g, sign, travel.reverse_hysteresis)
                    feedforward = (SignedAngleAbout(b_new, g_previous, g) / dt
                                   if g_previous is not None else 0.0)
                    error = SignedAngleAbout(b_new, a_W, sign * g)
                    previous = rate
                    rate = HeadingRate(error, feedforward, rate, travel, dt)
                    # The spin linear between grid points (trapezoidal), so that the
                    # tool's rate has no steps along the path.
                    a_W = RotateAbout(b_new, a_W, 0.5 * (previous + rate) * dt)
                    g_previous = g
                spins[k] = rate
        b_W = b_new
        headings[k], approaches[k] = a_W, b_W
    return grid, headings, approaches, spins
