"""The tool orientation the path asks for at s̄: the travel axis along its tangent and the
approach axis against its surface normal. The start pose, the reach check along the path
and the joint speed limit all put the tool this way."""

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix

from drake_pathfollow.control.travel import (
    AlignmentRate, BaseAzimuthRate, DesiredApproachAxisInPlane, HeadingRate, HeadingTarget, PathLine,
    ReverseSign, RotateAbout, SignedAngleAbout)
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


# Spacing of the grid the heading is carried along when the plan needs it between the
# asked points (the hold policy transports it, follow and reverse filter it), m.
_HEADING_GRID_SPACING = 0.5e-3


def ToolOrientationsAlongPath(path: DesiredPath, sbar, travel_axis_E, approach_axis_E,
                              travel=None) -> list[RotationMatrix]:
    """R_WE at each s̄ (increasing) as the run's travel mode will put the tool there:
    with ``travel`` None or mode tool_axis, ToolOrientationOnPath (turned about the travel
    axis by the tilt angle); with tool_plane, the approach axis on the lead/tilt target
    (DesiredApproachAxisInPlane) and the heading as its policy carries it from the start
    (along the tangent there): ``hold`` transports it with the approach axis (the
    smallest rotation between neighbouring samples), ``follow`` and ``reverse`` run the
    controller's heading filter along the path at the path speed onto the tangent
    (follow) or the path's line (reverse, PathLine); a turn faster than
    max_heading_rate is followed late."""
    sbar = np.asarray(sbar, dtype=float).ravel()
    a_E = np.asarray(travel_axis_E, dtype=float)
    b_E = np.asarray(approach_axis_E, dtype=float)
    if travel is None or travel.mode == "tool_axis":
        tilt = 0.0 if travel is None else travel.tilt_angle
        result = []
        for s in sbar:
            R = ToolOrientationOnPath(path, s, a_E, b_E)
            if tilt:
                a_W = R.matrix() @ a_E
                R = RotationMatrix(AngleAxis(tilt, a_W)) @ R
            result.append(R)
        return result
    if len(sbar) == 0:
        return []
    # The asked points on a fine grid: the heading's policy is carried between them.
    step = _HEADING_GRID_SPACING / path.speed
    grid = np.union1d(sbar, np.arange(sbar[0], sbar[-1], step))
    wanted = set(np.searchsorted(grid, sbar).tolist())
    result = []
    a_W = b_W = None
    sign, rate, g_previous = 1.0, 0.0, None
    line = PathLine(path, travel.reverse_window) if travel.heading == "reverse" else None
    for k, s in enumerate(grid):
        dP = path.velocity(s)
        b_new = DesiredApproachAxisInPlane(dP, path.normal(s), travel.lead_angle,
                                           travel.tilt_angle)
        if a_W is None:
            a_W = HeadingTarget(dP, b_new)
            g_previous = a_W
        else:
            # Carry the heading with the approach axis's smallest rotation.
            turn = AlignmentRate(b_W, b_new, 1.0)
            angle = float(np.linalg.norm(turn))
            if angle > 0:
                a_W = RotateAbout(turn / angle, a_W, angle)
            a_W = a_W - b_new * float(a_W @ b_new)
            a_W /= np.linalg.norm(a_W)
            if travel.heading == "hold":
                # Turned with the tool's way round the base axis (the controller's hold).
                p0, p1 = path.position(grid[k - 1]), path.position(s)
                azimuth = BaseAzimuthRate(p0, p1 - p0)
                a_W = RotateAbout(b_new, a_W, azimuth * float(b_new[2]))
            else:
                dt = float(s - grid[k - 1])
                g = HeadingTarget(dP if line is None else line(s), b_new)
                if g is not None:
                    if line is not None:
                        sign = ReverseSign(a_W, g, sign, travel.reverse_hysteresis)
                    feedforward = (SignedAngleAbout(b_new, g_previous, g) / dt
                                   if g_previous is not None else 0.0)
                    error = SignedAngleAbout(b_new, a_W, sign * g)
                    rate = HeadingRate(error, feedforward, rate, travel, dt)
                    a_W = RotateAbout(b_new, a_W, rate * dt)
                    g_previous = g
        b_W = b_new
        if k in wanted:
            result.append(RotationMatrix(_Basis(a_W, b_W, a_E, b_E)))
    return result
