"""What the three baselines share: their gains, the speed they may travel at a point of
the path, the orientation they track there, and the latency lead of their feed-forward."""

import math

import numpy as np

from drake_pathfollow.controllers.path_controller import (
    ControllerCommand,
    PathController,
)
from drake_pathfollow.controllers.tool_orientation import OrientationTracker


class BaselineController(PathController):
    """A PathController that commands the tool's translation directly (holonomic) and
    tracks the path's orientation at its reference point with an OrientationTracker.

    Args:
        gain: the convergence rate of the translation, 1/s (the comparison uses
            |β_s| of the converging path, so that every controller closes in on the
            path at the same rate near it).
        orientation_gain: 1/s (the comparison uses k1 of the direction law).
        speed_limit: optional v_max(σ) (e.g. CurvatureSpeedLimit).
        latency: time from a measurement to the execution of the command, s; the
            feed-forward (the path's tangent) is taken that far ahead along the path,
            so that a lagging arm does not cut corners (the same lead the
            converging-path controller gets).
    """

    def __init__(self, *, gain: float, orientation_gain: float, speed: float,
                 max_acceleration: float, max_jerk: float, travel_axis_E=(0.0, 1.0, 0.0),
                 approach_axis_E=(0.0, 0.0, 1.0), max_angular_speed: float = 1.5,
                 speed_limit=None, latency: float = 0.0, period: float = 0.004,
                 offset: float = 0.0, start_time: float = 0.0,
                 max_angular_acceleration: float = math.inf):
        super().__init__(speed=speed, max_acceleration=max_acceleration,
                         max_jerk=max_jerk, period=period, offset=offset,
                         start_time=start_time,
                         max_angular_acceleration=max_angular_acceleration,
                         latency=latency)
        name = type(self).__name__
        if not (np.isfinite(gain) and gain > 0):
            raise ValueError(f"{name}: gain must be > 0, got {gain}")
        self._gain = float(gain)
        self._latency = float(latency)
        self._speed_limit = speed_limit
        self._orientation = OrientationTracker(
            gain=orientation_gain, max_angular_speed=max_angular_speed,
            travel_axis_E=travel_axis_E, approach_axis_E=approach_axis_E)

    @property
    def gain(self) -> float:
        return self._gain

    def ProfiledSpeed(self, path, elapsed: float, sbar: float) -> float:
        """The speed profile (ramp from rest, stop at the end of the path as seen from
        the parameter σ = ``sbar``) within the speed limit at σ."""
        remaining = max(path.duration - sbar, 0.0) * path.speed
        speed = self.speed_profile(elapsed, remaining)
        if self._speed_limit is not None:
            speed = min(speed, self._speed_limit(sbar))
        return speed

    def UnitTangentAhead(self, path, sbar: float, sbar_dot: float) -> np.ndarray:
        """The path's unit tangent ``latency`` ahead of σ at the rate σ̇."""
        tangent = path.PointFrame(min(sbar + self._latency * sbar_dot, path.duration))[1]
        return tangent / np.linalg.norm(tangent)

    def Command(self, context, *, v_WE, sbar: float, sbar_dot: float, speed: float,
                tracking_error: float, finished: bool,
                reference_rate: float = 0.0) -> ControllerCommand:
        """Completes a command: the orientation at σ, the errors, the finish. With the
        reference σ stopped at the path's end (speed 0) the command is ``at_end``: the
        finish is then PathController's judgement of the measured tool (which waits out
        the latency), not the tick's ``finished``."""
        path = self.get_desired_path_input_port().Eval(context)
        R_WE = self.get_X_WE_measured_input_port().Eval(context).rotation().matrix()
        orientation = self._orientation(path, R_WE, sbar, sbar_dot)
        errors = np.array([np.nan, np.nan, tracking_error, orientation.roll_error,
                           orientation.direction_error])
        return ControllerCommand(
            V_WE=np.concatenate([orientation.w_WE, v_WE]), errors=errors, speed=speed,
            finished=finished, reference_rate=reference_rate,
            at_end=max(path.duration - sbar, 0.0) * path.speed <= 1e-9 and speed == 0.0)
