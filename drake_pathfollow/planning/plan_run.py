"""``PlanRun``: the start pose, the joint path, the speed limits and the latency of a run,
decided from the scenario and the path alone, without building a diagram."""

import dataclasses
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame

from drake_pathfollow.analysis.metrics import DEFAULT_CONVERGE_THRESHOLD
from drake_pathfollow.control.curvature_speed_limit import CurvatureSpeedLimit
from drake_pathfollow.control.path_orientation import (
    HeadingSpeedCap, PlannedHeadingLag, ToolOrientationsAlongPath)
from drake_pathfollow.planning.joint_speed_limit import (
    JointPath, JointPathDerivatives, JointSpeedBound, RefinedJointPath, ToolJacobian)
from drake_pathfollow.planning.toppra_speed import ToppraSpeedLimit
from drake_pathfollow.models import (
    ROBOT_JOINT_NAMES, ArmLimits, CapJointSpeeds, HomePositions, MakeRobotPlant, RobotLimits,
    TcpFrame)
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.scenario import (
    MIN_PATH_SPEED, CheckScenario, Scenario, ScenarioError, ScenarioErrorPrefix,
    ScenarioWarning, TravelSettingsOf)
from drake_pathfollow.planning.scenario_path import MakeDesiredPath
from drake_pathfollow.planning.start_pose import (
    CheckPathReachable, HoldsWrist, JointWindingError, SolveStartPositions,
    UnreachableError, WarnInitialJoints)
from drake_pathfollow.planning.tool_side_check import (
    CheckApproachAxis, CheckStartSide, CheckToolSide, WarnStartAlongPath)
from drake_pathfollow.control.travel import TravelSettings
from drake_pathfollow.station.profile import StationProfile, StationProfileOf
from drake_pathfollow.systems.joint_move import MOVE_FRACTION, MoveTcpSpeed

# Spacing of the joint angles solved along the path for the joints' speed limit, m.
JOINT_LIMIT_SPACING = 1e-3
# Points along the path at which the reach check alone solves the tool pose.
REACH_CHECK_SAMPLES = 24
# A planned follow / reverse heading further than this behind its target is said before
# the run, rad (README: "for tools that need a direction").
HEADING_LAG_WARNING = 0.1
# The drop cause the follow / reverse heading's turn gives (HeadingSpeedCap).
HEADING_RATE_CAUSE = ("heading rate (controller.max_heading_rate, "
                      "max_heading_acceleration)")


def RefuseCrawlingPlan(scenario: Scenario, path: DesiredPath, speed_limit) -> None:
    """ScenarioError when the speed plan drops below MIN_PATH_SPEED anywhere, naming
    where and what holds it: a cap set absurdly low (max_angular_speed 1e-300 planned the
    path at 3.5e-288 mm/s and ran for minutes at 0 % of it; a heading acceleration of
    1e-300 at 9e-6 mm/s, 2440 s for a 2.4 s path: a new user's hands), which no run at
    path.speed below that bound would be let do."""
    if speed_limit is None or not float(speed_limit.minimum) < MIN_PATH_SPEED:
        return
    drops = [drop for drop in getattr(speed_limit, "drops", ())
             if drop.v_minimum < MIN_PATH_SPEED]
    where = (drops[0].Describe() if drops else
             f"lowest {float(speed_limit.minimum) * 1e3:.3g} mm/s: the path's turns "
             f"(controller.max_angular_speed {scenario.controller.max_angular_speed:g} "
             f"rad/s, max_angular_acceleration "
             f"{scenario.controller.max_angular_acceleration:g} rad/s²), or a cap of the "
             "joints")
    raise ScenarioError(
        f"{ScenarioErrorPrefix(scenario)}the speed plan drops below the "
        f"{MIN_PATH_SPEED * 1e3:g} mm/s a run may go ({where}): the limit it names is set "
        f"far too low for this path at {path.speed * 1e3:g} mm/s")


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
    # The path speed's limit (controller.speed_planner): Toppra's under the joints'
    # limits, the hand-written caps from the tool's turns and the joints, or None (the
    # constant speed).
    speed_limit: "PathSpeedLimit | CurvatureSpeedLimit | None"
    # The latency the controller compensates, s.
    latency: float
    # tool_plane with the hold policy: the heading the arm takes along the path with
    # joint 6 still, (s̄ samples (n,), unit travel axis in W (n, 3), its rate per s̄ on
    # the joint path (n, 3)); None otherwise.
    heading_table: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    # The TCP's speed along a joint move by FK of ``plant``: with
    # station.move_tcp_speed_cap, what stretches the move to the start pose.
    move_tcp_speed: MoveTcpSpeed | None = None
    # The joint path the speed plan runs on and the held heading is read from: the
    # reach check's samples refined where the spline through them leaves the path
    # (RefinedJointPath); None when neither needs q(s) densely.
    joint_path: JointPath | None = None
    # tool_plane with follow or reverse: how far the planned heading lags its target at
    # most, (rad, s̄ where) (PlannedHeadingLag, at the speed the plan allows); None
    # otherwise.
    heading_lag: tuple[float, float] | None = None
    # The part of ``latency`` that is a first-order lag, s: the station's time constant
    # when the latency is the station's own, 0 when the scenario sets its own
    # (controller.latency_compensation >= 0; PathController counts it as a lag).
    lag_time_constant: float = 0.0
    # The tool's distance from the path at q_start (its foot point's), m.
    start_distance: float = 0.0

    @property
    def period(self) -> float:
        return self.station.period

    @property
    def approach_time(self) -> float:
        """How long the converging path may take to bring the tool from its start onto
        the path, s: its distance at no more than the path speed (the converging path
        runs at v, towards the path and along it), then the converging path's three
        time constants 3/|beta_s|; 0 for a start on the path. (30 mm above a 2 mm/s
        flank is 15 s of it: without it such a run was called off mid-approach, "a
        larger time_margin gives a slow arm more time".)"""
        if self.start_distance <= DEFAULT_CONVERGE_THRESHOLD:
            return 0.0
        return self.start_distance / self.path.speed + ConvergenceAllowance(self.scenario)


def MoveLimits(model_limits: RobotLimits, station: StationProfile) -> RobotLimits:
    """Joint speeds and accelerations of the move to the start pose: MOVE_FRACTION of
    the model's, and never above the station's speed cap. (Its TCP speed is capped too,
    at station.move_tcp_speed_cap, by RunPlan.move_tcp_speed: that depends on where
    the move starts.)"""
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
    # Again, for a scenario changed after it was loaded (the Python API): else a path
    # speed of -0.01 was blamed on the points file, and a start_offset of two numbers
    # was a numpy broadcast error (a new user's hands).
    # Its refusals only: its warnings were said as it was loaded, and twice is noise.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        CheckScenario(scenario, where="the scenario as given to the run")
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
    # How the tool will be oriented along the path: the converging-path controller's
    # travel mode; the baselines track the tool_axis orientation.
    travel = TravelSettingsOf(control) if control.scheme == "converging_path" else None

    # The tool on the outer side of the surface, before the start is solved: normals
    # into the part make an upward face's start unreachable (the message would blame the
    # placement) and a back face's reachable, with the spindle through the part.
    CheckApproachAxis(scenario, plant, frame_E)
    CheckToolSide(scenario, path, travel)
    if scenario.initial_joints:
        q_start = np.asarray(scenario.initial_joints, dtype=float)
        start_source = "initial_joints"
        # The wrist near J5 = 0, the tool far off the path, start_offset ignored (QA6);
        # where they put the tool along the path is WarnStartAlongPath's, below.
        WarnInitialJoints(plant, frame_E, path, q_start, scenario.start_offset)
    else:
        q_start = SolveStartPositions(plant, frame_E, path, scenario.start_offset,
                                      HomePositions(scenario.robot), *axes,
                                      travel=travel)
        start_source = f"path start + start_offset {list(scenario.start_offset)}"
    p_start = _ToolPosition(plant, frame_E, q_start)
    CheckStartSide(scenario, path, p_start, start_source)
    WarnStartAlongPath(scenario, path, p_start, station.period, start_source)
    planner = control.speed_planner if control.curvature_speed_limit else "none"
    joint_limited = planner == "toppra" or (planner == "caps" and control.joint_speed_limit)
    wrist_held = HoldsWrist(travel)
    # The joints' speed limit needs q(s) densely (its second derivative), and so does
    # the heading the held wrist gives the tool.
    dense = joint_limited or wrist_held
    samples = (max(REACH_CHECK_SAMPLES, int(np.ceil(path.length / JOINT_LIMIT_SPACING)) + 1)
               if dense else REACH_CHECK_SAMPLES)
    if check_reachable or dense:
        # q_start's last joint may come back turned by whole turns (_WalkPath).
        q_start, q_along_path = _WalkPath(plant, frame_E, path, q_start, axes, samples,
                                          travel,
                                          shift_last_joint=not scenario.initial_joints)
    else:
        q_along_path = np.zeros((0, len(q_start)))
    sbar_samples = np.linspace(0.0, path.duration, samples)
    # Through samples 1 mm apart a 3 mm U-turn with a 10° lead left the path by 0.3 mm
    # (the TCP's speed per metre 0.4-2.4): the plan was for a path the arm does not run.
    joint_path = (RefinedJointPath(plant, frame_E, path, sbar_samples, q_along_path, *axes,
                                   travel=travel) if dense else None)
    heading_table = rotations = None
    if wrist_held:
        rotations = ToolRotations(plant, frame_E, joint_path.q)
        a_E = np.asarray(control.travel_axis_E, dtype=float)
        heading = np.array([R.matrix() @ a_E for R in rotations])
        heading_table = (joint_path.sbar, heading,
                         HeadingRates(plant, frame_E, joint_path, heading, path.speed))

    # follow / reverse: the speed at which the heading stays on its turning target
    # (the planned heading is the one the run has at it).
    heading_cap = HeadingSpeedCap(path, travel) if travel is not None else None
    if heading_cap is not None and np.min(heading_cap[1]) < MIN_PATH_SPEED:
        # Before the speed planner, which never ended on a cap of 1e-300 mm/s.
        k = int(np.argmin(heading_cap[1]))
        raise ScenarioError(
            f"{ScenarioErrorPrefix(scenario)}the heading ({travel.heading}) could follow "
            f"the path's turn at {heading_cap[0][k] * path.speed * 1e3:.1f} mm of path only "
            f"at {heading_cap[1][k] * 1e3:.3g} mm/s, below the {MIN_PATH_SPEED * 1e3:g} "
            f"mm/s a run may go: controller.max_heading_rate ({travel.max_heading_rate:g} "
            f"rad/s) or max_heading_acceleration ({travel.max_heading_acceleration:g} "
            "rad/s²) is far too small (the defaults: "
            f"{TravelSettings().max_heading_rate:g}, "
            f"{TravelSettings().max_heading_acceleration:g})")
    heading_lag = (PlannedHeadingLag(path, *axes, travel) if travel is not None
                   else None)
    if heading_cap is not None and planner == "none" and np.min(heading_cap[1]) < path.speed:
        k = int(np.argmin(heading_cap[1]))
        warnings.warn(
            f"speed plan: the heading ({travel.heading}) cannot follow its target at "
            f"{heading_cap[0][k] * path.speed * 1e3:.1f} mm of path at the constant "
            f"speed (controller.speed_planner none or curvature_speed_limit false): it "
            f"turns faster than controller.max_heading_rate allows there above "
            f"{heading_cap[1][k] * 1e3:.2g} mm/s, and the heading will lag it",
            stacklevel=2)
        heading_cap = None
    elif heading_lag is not None and heading_lag[0] > HEADING_LAG_WARNING:
        warnings.warn(
            f"speed plan: the heading ({travel.heading}) lags its target by up to "
            f"{heading_lag[0]:.2f} rad ({np.degrees(heading_lag[0]):.0f} deg) at "
            f"{heading_lag[1] * path.speed * 1e3:.1f} mm of path; "
            "controller.max_heading_rate / max_heading_acceleration bound its turn",
            stacklevel=2)
    speed_limit = None
    if planner == "toppra":
        try:
            speed_limit = PathSpeedLimit(ToppraSpeedLimit(
                plant, frame_E, joint_path.sbar * path.speed, joint_path.q,
                joint_path.dq_ds,
                velocity_limit=limits.velocity, acceleration_limit=limits.acceleration,
                speed=path.speed, max_acceleration=control.max_acceleration,
                max_jerk=control.max_jerk, max_angular_speed=control.max_angular_speed,
                joint_names=ROBOT_JOINT_NAMES,
                free_spin_axis_E=FreeSpinAxis(control, travel),
                speed_caps=() if heading_cap is None else
                [(heading_cap[0] * path.speed, heading_cap[1], HEADING_RATE_CAUSE)]),
                path.speed)
        except RuntimeError as e:
            # Toppra can fail on a joint path it cannot discretise (it says so); the
            # run is not lost for it: the caps bound the same joints, with s̈ = 0.
            warnings.warn(f"speed plan: {e}; the hand-written speed caps are used "
                          "instead (controller.speed_planner caps)", stacklevel=2)
            planner = "caps"
    if planner == "caps":
        caps = []
        if joint_limited:
            dq_ds, d2q_ds2 = JointPathDerivatives(plant, frame_E, path, joint_path.sbar,
                                                  joint_path.q, *axes, travel=travel)
            caps.append((joint_path.sbar, JointSpeedBound(dq_ds, d2q_ds2, limits.velocity,
                                                          limits.acceleration)))
        if heading_cap is not None:
            caps.append((heading_cap[0], np.minimum(heading_cap[1], 1e6 * path.speed)))
        speed_limit = CurvatureSpeedLimit(
            path, max_angular_speed=control.max_angular_speed,
            max_angular_acceleration=control.max_angular_acceleration,
            max_acceleration=control.max_acceleration, caps=caps,
            frames=_PlannedFrames(path, axes, travel, None if joint_path is None
                                  else joint_path.sbar, rotations))

    RefuseCrawlingPlan(scenario, path, speed_limit)
    WarnSpeedUnits(scenario, path, speed_limit)
    own_latency = control.latency_compensation < 0
    latency = station.latency if own_latency else control.latency_compensation
    WarnLagInBends(path, speed_limit, station.time_constant)
    if joint_path is not None:
        WarnNearJointLimits(joint_path.sbar * path.speed, joint_path.q, model_limits,
                            travel)
    elif len(q_along_path):
        WarnNearJointLimits(sbar_samples * path.speed, q_along_path, model_limits, travel)
    return RunPlan(scenario=scenario, path=path, station=station, plant=plant,
                   frame_E=frame_E, model_limits=model_limits, limits=limits,
                   move_limits=MoveLimits(model_limits, station), q_start=q_start,
                   q_along_path=q_along_path, speed_limit=speed_limit, latency=latency,
                   heading_table=heading_table, joint_path=joint_path,
                   heading_lag=heading_lag,
                   lag_time_constant=station.time_constant if own_latency else 0.0,
                   move_tcp_speed=MoveTcpSpeed(plant, frame_E),
                   start_distance=StartDistance(plant, frame_E, path, q_start))


def StartDistance(plant, frame_E, path: DesiredPath, q_start) -> float:
    """The distance of E at ``q_start`` from the path (its foot point's), m."""
    return float(path.project(_ToolPosition(plant, frame_E, q_start)).distance)


def _WalkPath(plant, frame_E, path, q_start, axes, samples, travel,
              shift_last_joint: bool) -> tuple[np.ndarray, np.ndarray]:
    """(the start, the joint angles along the path): CheckPathReachable from
    ``q_start``; where the path winds the last joint past a
    limit (JointWindingError) and the start was solved (``shift_last_joint``: not the
    scenario's initial_joints), walked again with the start's last joint turned by the
    whole turns that fit its range along the path (QA8: a 1.9-turn spiral, 684° of
    winding in joint 6's 800°, refused from the solved start and run from one a turn
    over), said in a warning."""
    try:
        return q_start, CheckPathReachable(plant, frame_E, path, q_start, *axes,
                                           num_samples=samples, travel=travel)
    except UnreachableError as e:
        error = e
    if (not isinstance(error, JointWindingError) or not shift_last_joint
            or error.shift is None):
        return _WalkWithTheWristFlipped(plant, frame_E, path, q_start, axes, samples,
                                        travel, error, shift_last_joint)
    shifted = np.array(q_start, dtype=float)
    shifted[error.joint] += error.shift
    q_along_path = CheckPathReachable(plant, frame_E, path, shifted, *axes,
                                      num_samples=samples, travel=travel)
    warnings.warn(
        f"start pose: joint {error.joint + 1} starts at "
        f"{np.degrees(shifted[error.joint]):.0f}° rather than "
        f"{np.degrees(q_start[error.joint]):.0f}° (the same tool pose, "
        f"{error.shift / (2 * math.pi):+.0f} turn): the path winds it by "
        f"{np.degrees(np.ptp(q_along_path[:, error.joint])):.0f}°, which from the nearer "
        "start would pass its limit", stacklevel=3)
    return shifted, q_along_path


def _FlippedWrists(plant, q) -> list[np.ndarray]:
    """``q`` with the wrist flipped (joint 4 ± π, joint 5 negated, joint 6 ∓ π: the same
    flange pose on a spherical wrist), each within the joint limits, nearest first."""
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    flipped = []
    for d4 in (math.pi, -math.pi):
        for d6 in (-math.pi, math.pi):
            other = np.array(q, dtype=float)
            other[3] += d4
            other[4] = -other[4]
            other[5] += d6
            if np.all(other >= lower) and np.all(other <= upper):
                flipped.append(other)
    # Nearest first; between flips as near (joint 6 a half turn either way), the one
    # with joints 4 and 6 nearest their middles, the most room both ways (a new user's
    # hands: -332° where +28° was the same pose, the spindle a turn from home).
    return sorted(flipped, key=lambda other: (round(float(np.sum(np.abs(other - q))), 9),
                                              abs(other[3]) + abs(other[5])))


def _WalkWithTheWristFlipped(plant, frame_E, path, q_start, axes, samples, travel, error,
                             shift_last_joint: bool):
    """_WalkPath's answer from the start with its wrist flipped, the same tool pose,
    when the walk from ``q_start`` ran into ``error`` (a joint's limit): said in a
    warning; ``error`` again (with the flip named as tried) when no flip walks either.
    The start pose is solved nearest the home pose, and on a path round a part its wrist
    can head for a limit the other wrist never nears (a new user's hands: a 60° arc
    round a cylinder refused, "joint 4 would have to reach -161°", and run to "path
    completed" from the flipped wrist given as initial_joints)."""
    # The flip moves joints 4-6 only: it mends no other joint's limit, nor a point
    # beyond reach (a second's walk for nothing, said as tried: a new user's hands).
    wrist = (3, 4, 5)
    limited = error.joint if isinstance(error, JointWindingError) else getattr(
        error, "limited_joint", None)
    if not shift_last_joint or plant.num_positions() != 6 or limited not in wrist:
        raise error
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q_start)
    X_WE = plant.CalcRelativeTransform(context, plant.world_frame(), frame_E)
    for flipped in _FlippedWrists(plant, q_start):
        plant.SetPositions(context, flipped)
        X_flipped = plant.CalcRelativeTransform(context, plant.world_frame(), frame_E)
        if not X_WE.IsNearlyEqualTo(X_flipped, 1e-9):
            continue  # not a spherical wrist
        try:
            q_along_path = CheckPathReachable(plant, frame_E, path, flipped, *axes,
                                              num_samples=samples, travel=travel)
        except UnreachableError:
            continue
        why = str(error).split("; along the path")[0]
        why = why[why.find("joint"):] if "joint" in why else why
        angles = ", ".join
        warnings.warn(
            "start pose: the wrist starts flipped (joints 4, 5, 6 at "
            f"{angles(f'{np.degrees(x):.0f}°' for x in flipped[3:])} rather than "
            f"{angles(f'{np.degrees(x):.0f}°' for x in q_start[3:])}, the same tool pose): "
            f"from the other, {why}", stacklevel=4)
        return flipped, q_along_path
    if type(error) is UnreachableError:
        raised = UnreachableError(f"{error}; nor does the start with the wrist flipped "
                                  "(the same tool pose) follow the path")
        raised.limited_joint = limited
        raise raised from None
    raise error


# ω·τ (the tool's turn rate in a bend at the planned speed times the station's time
# constant) above which the plan warns: a first-order lag's phase there, atan(ωτ), is
# 45° and no longer the delay τ that the latency lead takes it for.
LAG_IN_BENDS_WARNING = 1.0


# How far above what the arm and the speed profile can give a path the asked speed may
# be before it is warned as a likely speed in mm/s: the speed plan's drops and a short
# path's ramp keep a deliberate run within a few times of its asked speed (the shipped
# scenarios and the benchmarks' 50-100 mm/s runs within 4), while a speed in mm/s
# taken as m/s (10 for 10 mm/s, under MAX_PATH_SPEED) is a thousand times too fast.
SPEED_UNIT_WARNING_FACTOR = 10.0


def SpeedUnitLine(scenario: Scenario, path: DesiredPath, speed_limit) -> str | None:
    """The warning that the asked speed (path.speed, or --speed) is more than
    SPEED_UNIT_WARNING_FACTOR times what the run can reach, asking whether it is in
    mm/s; None when it is not. What the run can reach is the lower of the speed plan's
    highest limit anywhere on the path (Toppra's, when planned: not its fastest
    constant speed, which one tight bend can hold far below the speed a deliberate run
    asks) and sqrt(max_acceleration x the path's length), the peak of an
    acceleration-limited ramp in and stop over the whole path (the jerk limit only
    lowers it)."""
    asked = path.speed
    ramp = math.sqrt(scenario.controller.max_acceleration * path.length)
    reach, what = ramp, (f"the speed profile reaches at most {ramp * 1e3:.3g} mm/s on "
                         f"this {path.length * 1e3:.4g} mm path (controller."
                         f"max_acceleration {scenario.controller.max_acceleration:g} m/s²)")
    highest = getattr(speed_limit, "maximum", None)
    if highest is not None and highest < ramp:
        reach, what = highest, (f"the speed plan reaches at most {highest * 1e3:.3g} mm/s "
                                "anywhere on this path (the arm's joint limits)")
    if not asked > SPEED_UNIT_WARNING_FACTOR * reach:
        return None
    in_mm = asked / 1000
    hint = (f": is it in mm/s? ({asked:g} mm/s is {in_mm:g} m/s: --speed {in_mm:g})"
            if in_mm <= reach else "")
    return (f"{ScenarioErrorPrefix(scenario)}path.speed (--speed) {asked:g} m/s is "
            f"{asked / reach:.3g} times what the run can reach: {what}; the run is capped "
            f"far below what was asked{hint}")


def WarnSpeedUnits(scenario: Scenario, path: DesiredPath, speed_limit) -> None:
    """Warns SpeedUnitLine's line, if any: a speed in mm/s at or under MAX_PATH_SPEED
    was taken as m/s silently (--speed 10 ran a 109 mm path in 11 ms, exit 0)."""
    line = SpeedUnitLine(scenario, path, speed_limit)
    if line is not None:
        warnings.warn(line, stacklevel=3)


def WarnLagInBends(path: DesiredPath, speed_limit, time_constant: float) -> None:
    """Warns where the station's first-order lag (``time_constant``, s) is too long for
    a bend of the path at the speed the plan runs it: v(s)·κ(s)·τ above
    LAG_IN_BENDS_WARNING (QA: a 100 ms time constant at 62 mm/s in a 1.5 mm U-turn, ωτ
    = 4, left the path by 22 mm), naming where, the radius and the speed that keeps ωτ
    at 1. On floats, every millimetre of path."""
    if not time_constant > 0:
        return
    count = max(2, int(math.ceil(path.length / 1e-3)) + 1)
    worst = None
    for k in range(count):
        sbar = path.duration * k / (count - 1)
        _, dP, ddP, _ = path.PointFrameFloats(sbar)
        speed2 = dP[0] * dP[0] + dP[1] * dP[1] + dP[2] * dP[2]
        if speed2 <= 0:
            continue
        cross = (dP[1] * ddP[2] - dP[2] * ddP[1], dP[2] * ddP[0] - dP[0] * ddP[2],
                 dP[0] * ddP[1] - dP[1] * ddP[0])
        curvature = math.sqrt(sum(c * c for c in cross)) / speed2 ** 1.5
        speed = path.speed if speed_limit is None else min(path.speed,
                                                          speed_limit(sbar))
        turn = speed * curvature * time_constant
        if worst is None or turn > worst[0]:
            worst = (turn, sbar, curvature)
    if worst is None or worst[0] <= LAG_IN_BENDS_WARNING:
        return
    turn, sbar, curvature = worst
    radius = 1.0 / curvature
    warnings.warn(
        f"speed plan: station.time_constant ({time_constant:g} s) is long for the bend "
        f"at {sbar * path.speed * 1e3:.1f} mm of path (radius {radius * 1e3:.2g} mm): the "
        f"tool turns at {turn / time_constant:.3g} rad/s there, omega*tau = {turn:.2g} > "
        f"{LAG_IN_BENDS_WARNING:g}: a lag the latency lead cannot make up, the tool "
        f"leaves the path in that bend (omega*tau is 1 at "
        f"{radius / time_constant * 1e3:.3g} mm/s there)", stacklevel=3)


# How close to a joint's limit the planned joint path may come before the plan warns
# (QA8-travel: joint 6 within a few degrees of its limit said nothing): the converging
# path, a push off the path or the heading's turn move the joints around the plan, and
# a joint held at its limit leaves the tool off the path or stalls the run there.
JOINT_LIMIT_MARGIN_WARNING = math.radians(10.0)


def WarnNearJointLimits(s, q, limits: RobotLimits, travel=None) -> None:
    """Warns, once per joint, where the planned joint angles ``q`` ((n, 6), at arc
    lengths ``s`` (n,), m) come within JOINT_LIMIT_MARGIN_WARNING of ``limits``' (the
    model's) position limits: the closest sample's margin, the limit and where."""
    q = np.asarray(q, dtype=float)
    lower = np.asarray(limits.position_lower, dtype=float)
    upper = np.asarray(limits.position_upper, dtype=float)
    for j in range(q.shape[1]):
        to_lower, to_upper = q[:, j] - lower[j], upper[j] - q[:, j]
        margins = np.minimum(to_lower, to_upper)
        k = int(np.argmin(margins))
        if not margins[k] < JOINT_LIMIT_MARGIN_WARNING:
            continue
        limit = lower[j] if to_lower[k] <= to_upper[k] else upper[j]
        hint = "move or turn the workpiece (X_WP), or start elsewhere (initial_joints)"
        if j == q.shape[1] - 1 and not HoldsWrist(travel):
            hint += ("; controller.travel: tool_plane with heading: hold keeps joint "
                     f"{j + 1} still")
        warnings.warn(
            f"joint path: joint {j + 1} comes within {np.degrees(margins[k]):.1f}° of its "
            f"limit ({np.degrees(limit):+.0f}°) at {float(s[k]) * 1e3:.1f} mm of path: the "
            "converging path has little room there for a push off the path or a "
            f"correction of the tool, and a joint at its limit stops following; {hint}",
            stacklevel=3)


def FreeSpinAxis(control, travel) -> np.ndarray | None:
    """The tool axis (in E) whose spin the angular cap leaves free: with tool_plane
    travel the approach axis, else None (the cap counts all of ω).

    With tool_plane the heading laws limit the turn about the approach axis themselves
    (max_heading_rate, or the plan's heading fed forward), so the cap, there for the
    direction and alignment feedback, counts only the approach axis's own swing. Counted
    whole, the spin that a lead angle with heading hold asks of joint 4 at every U-turn
    (1.07 of 1.07 rad/s on the led blade, each joint under 18 % of its limit) held the
    blade to 9 mm/s."""
    if travel is None or travel.mode != "tool_plane":
        return None
    b_E = np.asarray(control.approach_axis_E, dtype=float)
    return b_E / np.linalg.norm(b_E)


def AllowedRunTime(scenario: Scenario, path_duration: float, ramp_time: float,
                   planned_duration: float | None = None, approach_time: float = 0.0
                   ) -> float:
    """How long a run may take from the start of its path before it is called off, s:
    the path's duration and its two ramps, or ``planned_duration`` (the speed plan's, a
    plan far below v) if longer; the approach from the start (RunPlan.approach_time);
    time_margin; a scheduled stall's duration and the ramp in after it; the converging
    path's three time constants for each push. (The time the station's holds cost on
    the robot comes on top: runs.simulate.TimeLimit.)"""
    allowed = path_duration + 2 * ramp_time + approach_time
    if planned_duration is not None:
        allowed = max(allowed, planned_duration)
    allowed += scenario.time_margin
    disturbances = scenario.disturbances
    if disturbances.stall_at >= 0:
        allowed += disturbances.stall_duration + ramp_time
    return allowed + len(disturbances.pushes) * ConvergenceAllowance(scenario)


def ConvergenceAllowance(scenario: Scenario) -> float:
    """The time a run allows the converging path to bring the tool back onto the path,
    s: its three time constants 3/|beta_s| (95 % of the way), at most time_margin. A rate
    so slow that they pass time_margin is warned of as leaving the tool off the path
    when the run ends (scenario.CheckScenario), and the run does end: uncapped,
    beta_s -1e-6 gave a time limit of 35 days (new-user audit)."""
    return min(3.0 / abs(scenario.controller.beta_s), scenario.time_margin)


class PathSpeedLimit:
    """A ToppraSpeedLimit (a function of arc length) as the controllers call a speed
    limit: v_max(s̄) with s = s̄·v; its drops, the fastest constant speed."""

    def __init__(self, toppra: ToppraSpeedLimit, speed: float):
        self.toppra = toppra
        self._speed = float(speed)

    def __call__(self, sbar) -> float:
        return self.toppra(sbar * self._speed)

    @property
    def minimum(self) -> float:
        return self.toppra.minimum

    @property
    def maximum(self) -> float:
        return self.toppra.maximum

    @property
    def drops(self):
        return self.toppra.drops

    @property
    def fastest_constant_speed(self) -> float:
        return self.toppra.fastest_constant_speed

    def DropAt(self, sbar):
        """The drop holding s̄ (None if the limit is the asked speed there)."""
        s = sbar * self._speed
        for drop in self.drops:
            if drop.s_start <= s <= drop.s_end:
                return drop
        return None

    def NearestDrop(self, sbar):
        """The drop holding s̄, else the nearest one (a peak between two dips of one
        stretch below the asked speed lies in neither), None if there is no drop."""
        s = sbar * self._speed
        return min(self.drops, default=None,
                   key=lambda d: 0.0 if d.s_start <= s <= d.s_end
                   else min(abs(s - d.s_start), abs(s - d.s_end)))


def _ToolPosition(plant, frame_E, q) -> np.ndarray:
    """p_WE of the tool at joint angles q."""
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.asarray(q, dtype=float))
    return plant.CalcRelativeTransform(context, plant.world_frame(),
                                       frame_E).translation()


def HeadingRates(plant, frame_E, joint_path, heading, speed: float) -> np.ndarray:
    """d(R_WE a_E)/ds̄ at the joint path's samples, (n, 3): ω × a with ω the tool's
    angular velocity per s̄ on the joint path (J_ω q'(s) v), ``heading`` the rows
    R_WE a_E. The held heading's table interpolates with them (DirectionTable)."""
    context = plant.CreateDefaultContext()
    rates = np.empty_like(heading)
    for k, (q, dq_ds) in enumerate(zip(joint_path.q, joint_path.dq_ds)):
        J_w = ToolJacobian(plant, context, frame_E, q)[:3]
        rates[k] = np.cross(J_w @ (dq_ds * speed), heading[k])
    return rates


def ToolRotations(plant, frame_E, q_along_path) -> list:
    """R_WE (RotationMatrix) of the tool at each row of joint angles."""
    context = plant.CreateDefaultContext()
    rotations = []
    for q in q_along_path:
        plant.SetPositions(context, q)
        rotations.append(plant.CalcRelativeTransform(
            context, plant.world_frame(), frame_E).rotation())
    return rotations


def _PlannedFrames(path, axes, travel, sbar_samples, rotations):
    """The tool's R_WE at an array of s̄ for CurvatureSpeedLimit: None (its own,
    tool_axis), the travel mode's (ToolOrientationsAlongPath), or those solved along
    the path with the wrist held (the sample at or after each s̄)."""
    if travel is None or travel.mode == "tool_axis":
        return None
    if rotations is None:
        return lambda s: np.stack([R.matrix() for R in ToolOrientationsAlongPath(
            path, s, *axes, travel)])
    matrices = np.stack([R.matrix() for R in rotations])
    return lambda s: matrices[np.clip(np.searchsorted(sbar_samples, s), 0,
                                      len(sbar_samples) - 1)]
