"""The tool orientation the baselines track: travel axis along the path's tangent and
approach axis against its surface normal, at the controller's reference point.

The converging-path controller steers the travel axis onto the converging path's tangent
(it translates along that axis, the paper's kinematic model). The baselines command the
translation directly, as most path and trajectory controllers for arms do, and track the
orientation separately: R_WE_d(σ) of the path at the parameter σ of their reference
point, with a feed-forward of its rate along the path and a proportional feedback on the
rotation error.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.math import RotationMatrix

from drake_pathfollow.control.tool_roll import DesiredApproachAxis, RollError
from drake_pathfollow.control.unit_vector import ToolAxes

# Stretch of s̄ over which the rate of R_WE_d along the path is taken, s.
_RATE_STEP = 0.01


def DesiredToolRotation(path, sbar: float, a_E, b_E, frame=None) -> np.ndarray:
    """R_WE_d at s̄: the travel axis a_E onto the unit tangent, the approach axis b_E
    against the normal (made perpendicular to the tangent). ``frame`` is
    path.PointFrame(s̄) when the caller has it."""
    _, tangent, _, normal = path.PointFrame(sbar) if frame is None else frame
    a_d = tangent / np.linalg.norm(tangent)
    b_d = DesiredApproachAxis(a_d, normal)
    frame_W = np.column_stack([a_d, b_d, np.cross(a_d, b_d)])
    frame_E = np.column_stack([a_E, b_E, np.cross(a_E, b_E)])
    return frame_W @ frame_E.T


def RotationVector(R) -> np.ndarray:
    """The rotation vector (axis · angle, |angle| ≤ π) of the rotation matrix R."""
    angle_axis = RotationMatrix(np.asarray(R, dtype=float)).ToAngleAxis()
    return angle_axis.angle() * angle_axis.axis()


@dataclass(frozen=True)
class OrientationCommand:
    w_WE: np.ndarray  # angular velocity of E in W, rad/s
    direction_error: float  # angle between measured and desired travel axis, rad
    roll_error: float  # about the travel axis, to the approach axis against the normal, rad


class OrientationTracker:
    """ω = ω_d(σ)·σ̇ + k · rotvec(R_WE_d(σ) R_WEᵀ), capped at ``max_angular_speed`` (scaled,
    so its axis is kept)."""

    def __init__(self, *, gain: float, max_angular_speed: float, travel_axis_E,
                 approach_axis_E):
        if not gain > 0:
            raise ValueError(f"OrientationTracker: gain must be > 0, got {gain}")
        if not max_angular_speed > 0:
            raise ValueError(
                f"OrientationTracker: max_angular_speed must be > 0, got {max_angular_speed}")
        self._gain = gain
        self._max_angular_speed = max_angular_speed
        self._a_E, self._b_E = ToolAxes(travel_axis_E, approach_axis_E, "OrientationTracker")

    def __call__(self, path, R_WE, sbar: float, sbar_dot: float) -> OrientationCommand:
        R_WE = np.asarray(R_WE, dtype=float)
        # One evaluation of the path at σ (PointFrame: the tick's route) for R_WE_d and
        # the roll's normal.
        frame = path.PointFrame(sbar)
        R_d = DesiredToolRotation(path, sbar, self._a_E, self._b_E, frame)
        # The rate of R_WE_d along the path by a difference over a short stretch, taken
        # backwards at the very end.
        step = _RATE_STEP if sbar + _RATE_STEP <= path.duration else -_RATE_STEP
        R_next = DesiredToolRotation(path, sbar + step, self._a_E, self._b_E)
        w_feedforward = RotationVector(R_next @ R_d.T) / step * sbar_dot
        w_WE = w_feedforward + self._gain * RotationVector(R_d @ R_WE.T)
        norm = float(np.linalg.norm(w_WE))
        if norm > self._max_angular_speed:
            w_WE = w_WE * (self._max_angular_speed / norm)
        a_W = R_WE @ self._a_E
        a_d = R_d @ self._a_E
        direction_error = float(np.arctan2(np.linalg.norm(np.cross(a_W, a_d)), a_W @ a_d))
        roll_error = RollError(a_W, R_WE @ self._b_E,
                               DesiredApproachAxis(a_W, frame[3]))
        return OrientationCommand(w_WE=w_WE, direction_error=direction_error,
                                  roll_error=roll_error)

