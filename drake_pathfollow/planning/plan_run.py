"""``PlanRun``: the start pose, the joint path, the speed limits and the latency of a run,
decided from the scenario and the path alone, without building a diagram."""

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame

from drake_pathfollow.control.curvature_speed_limit import CurvatureSpeedLimit
from drake_pathfollow.planning.joint_speed_limit import JointPathDerivatives, JointSpeedBound
from drake_pathfollow.models import (
    ArmLimits, CapJointSpeeds, HomePositions, MakeRobotPlant, RobotLimits, TcpFrame)
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.scenario import Scenario
from drake_pathfollow.planning.scenario_path import MakeDesiredPath
from drake_pathfollow.planning.start_pose import CheckPathReachable, SolveStartPositions
from drake_pathfollow.station.profile import StationProfile, StationProfileOf
from drake_pathfollow.systems.joint_move import MOVE_FRACTION

# Spacing of the joint angles solved along the path for the joints' speed limit, m.
JOINT_LIMIT_SPACING = 1e-3
# Points along the path at which the reach check alone solves the tool pose.
REACH_CHECK_SAMPLES = 24


@dataclass
class RunPlan:
    """Everything a run decides before its diagram is built."""

    scenario: Scenario
    path: DesiredPath
    # How the station times, limits and holds the arm.
    station: StationProfile
    # The controller's own model of the arm (robot and tool, no workpiece) and its tool
    # frame E: what the diff IK and the start-pose IK solve with.
    plant: MultibodyPlant
    frame_E: Frame
    # The model's joint limits; those the chain plans with (the speeds capped by the
    # station); those of the move to the start pose.
    model_limits: RobotLimits
    limits: RobotLimits
    move_limits: RobotLimits
    # Joint angles the run starts from (tool at the path start + start offset), rad.
    q_start: np.ndarray
    # Joint angles along the path from the reach check, (n, 6) (empty without it).
    q_along_path: np.ndarray
    # The path speed's limit from curvature and the joints (None: the constant speed).
    speed_limit: CurvatureSpeedLimit | None
    # The latency the controller compensates, s.
    latency: float

    @property
    def period(self) -> float:
        return self.station.period


def MoveLimits(model_limits: RobotLimits, station: StationProfile) -> RobotLimits:
    """Joint speeds and accelerations of the move to the start pose: MOVE_FRACTION of
    the model's, and never above the station's speed cap."""
    velocity = np.minimum(MOVE_FRACTION * np.asarray(model_limits.velocity, dtype=float),
                          station.joint_speed_cap)
    return dataclasses.replace(
        model_limits, velocity=velocity,
        acceleration=MOVE_FRACTION * np.asarray(model_limits.acceleration, dtype=float))


def PlanRun(scenario: Scenario, path: DesiredPath | None = None, *,
            base_dir: str | Path | None = None,
            check_reachable: bool = True) -> RunPlan:
    """Plans the run of ``scenario`` along ``path`` (default: the scenario's, see
    MakeDesiredPath; ``base_dir`` is where its relative file names are taken from).

    Solves the start pose and, with ``check_reachable``, the tool pose along the path,
    failing early with UnreachableError naming the point if the arm cannot follow it
    (the joints' speed limit, controller.joint_speed_limit, solves it anyway, every
    JOINT_LIMIT_SPACING).
    """
    if path is None:
        path = MakeDesiredPath(scenario, base_dir=base_dir)
    control = scenario.controller
    station = StationProfileOf(scenario)
    plant = MakeRobotPlant(scenario.robot, scenario.tool)
    frame_E = TcpFrame(plant)
    model_limits = ArmLimits(plant)
    # On the real cell the joint speed cap (under RAPID's \MaxSpeedDeviation) is what
    # the chain plans with and the supervisor enforces.
    limits = CapJointSpeeds(model_limits, station.joint_speed_cap)
    axes = (control.travel_axis_E, control.approach_axis_E)

    if scenario.initial_joints:
        q_start = np.asarray(scenario.initial_joints, dtype=float)
    else:
        q_start = SolveStartPositions(plant, frame_E, path, scenario.start_offset,
                                      HomePositions(scenario.robot), *axes)
    joint_limited = control.curvature_speed_limit and control.joint_speed_limit
    # The joints' speed limit needs q(s) densely (its second derivative).
    samples = (max(REACH_CHECK_SAMPLES, int(np.ceil(path.length / JOINT_LIMIT_SPACING)) + 1)
               if joint_limited else REACH_CHECK_SAMPLES)
    q_along_path = (CheckPathReachable(plant, frame_E, path, q_start, *axes,
                                       num_samples=samples)
                    if check_reachable or joint_limited else np.zeros((0, len(q_start))))

    speed_limit = None
    if control.curvature_speed_limit:
        caps = []
        if joint_limited:
            sbar = np.linspace(0.0, path.duration, samples)
            dq_ds, d2q_ds2 = JointPathDerivatives(plant, frame_E, path, sbar,
                                                  q_along_path, *axes)
            caps.append((sbar, JointSpeedBound(dq_ds, d2q_ds2, limits.velocity,
                                               limits.acceleration)))
        speed_limit = CurvatureSpeedLimit(
            path, max_angular_speed=control.max_angular_speed,
            max_angular_acceleration=control.max_angular_acceleration,
            max_acceleration=control.max_acceleration, caps=caps)

    latency = (control.latency_compensation if control.latency_compensation >= 0
               else station.latency)
    return RunPlan(scenario=scenario, path=path, station=station, plant=plant,
                   frame_E=frame_E, model_limits=model_limits, limits=limits,
                   move_limits=MoveLimits(model_limits, station), q_start=q_start,
                   q_along_path=q_along_path, speed_limit=speed_limit, latency=latency)
