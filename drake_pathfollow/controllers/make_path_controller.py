"""The path controller a scenario names (controller.scheme), built from its gains."""

import math

from drake_pathfollow.controllers.closest_point import ClosestPointController
from drake_pathfollow.controllers.converging_path_controller import (
    ConvergingPathController,
)
from drake_pathfollow.controllers.path_controller import PathController
from drake_pathfollow.controllers.time_tracking import TimeTrackingController
from drake_pathfollow.controllers.vector_field import GuidingVectorFieldController
from drake_pathfollow.scenario import CONTROLLER_SCHEMES, ControllerConfig, TravelSettingsOf

_BASELINES = {"time_tracking": TimeTrackingController,
              "closest_point": ClosestPointController,
              "vector_field": GuidingVectorFieldController}


def MakePathController(control: ControllerConfig, *, speed: float, speed_limit=None,
                       latency: float = 0.0, period: float = 0.004,
                       offset: float = 0.0, heading_table=None,
                       lag_time_constant: float = 0.0) -> PathController:
    """The converging-path controller, or the baseline ``control.scheme`` names, with the
    same speed profile, angular speed and acceleration caps, speed limit and latency
    lead. The baselines converge at the rate |beta_s| and track the orientation with
    gain k1. ``heading_table`` (RunPlan.heading_table) is the heading the held wrist
    gives the tool along the path (tool_plane, hold). ``lag_time_constant``: the part of
    ``latency`` that is a first-order lag (the converging path's stop counts it as one;
    PathController)."""
    common = dict(speed=speed, max_acceleration=control.max_acceleration,
                  max_jerk=control.max_jerk, travel_axis_E=control.travel_axis_E,
                  approach_axis_E=control.approach_axis_E,
                  max_angular_speed=control.max_angular_speed,
                  max_angular_acceleration=control.command_angular_acceleration,
                  speed_limit=speed_limit,
                  latency=latency, period=period, offset=offset)
    if control.scheme == "converging_path":
        return ConvergingPathController(
            beta_s=control.beta_s, k1=control.k1, k2=control.k2, k_roll=control.k_roll,
            direction_law=control.direction_law,
            max_tilt=min(control.max_tilt_angle, math.pi / 2),
            ramp_after_hold=control.ramp_after_hold, travel=TravelSettingsOf(control),
            heading_table=heading_table, lag_time_constant=lag_time_constant,
            **common)
    if control.scheme in _BASELINES:
        return _BASELINES[control.scheme](gain=abs(control.beta_s),
                                          orientation_gain=control.k1, **common)
    raise ValueError(f"controller.scheme '{control.scheme}' is not one of "
                     f"{', '.join(CONTROLLER_SCHEMES)}")
