"""CheckScenario: every value of a loaded scenario within the range a run can use, and
warnings for values that are legal but unwise."""

import functools
import inspect
import math
import typing

import numpy as np

from drake_pathfollow.control.travel import HEADING_POLICIES, TRAVEL_MODES
from drake_pathfollow.path.generators import GENERATORS
from drake_pathfollow.path.smoothing import MAX_SMOOTHING
from drake_pathfollow.scenario.config import (
    CONTROLLER_SCHEMES,
    MAX_PATH_LIFT,
    PUSH_FRAMES,
    SPEED_PLANNERS,
    TRAVEL_DEFAULTS,
    ControllerConfig,
    DisturbanceConfig,
    PathConfig,
    Scenario,
    ScenarioError,
    SimEgmStation,
)
from drake_pathfollow.scenario.loop_checks import (
    CheckLoopGains,
    CheckStationLag,
    CheckWatchdogAgainstPeriod,
)
from drake_pathfollow.scenario.number_checks import (
    CheckMetres,
    CheckNumber,
    CheckUnitVector,
    CheckVector,
    Clipped,
    IsFinite,
    RadiansText,
)
from drake_pathfollow.scenario.warnings_once import Warn

# Fastest path speed a scenario may ask for, m/s: above every arm's TCP speed (the IRB
# 120's is 6.2 m/s). A speed the arm cannot give is otherwise capped by the plan, so this
# only catches a speed in mm/s (30 for 30 mm/s).
MAX_PATH_SPEED = 10.0
# Largest simulated measurement noise, m: 10 mm is twenty times what the metrics call
# converged; beyond it a value is a unit mistake (0.1 for 0.1 mm), not a sensor.
MAX_MEASUREMENT_NOISE_POSITION = 0.01
# Largest simulated rotation noise, rad (5.7 deg a reading per axis): an optical tracker
# reads a tool's orientation to about 0.1 deg, the arm's own kinematics far better;
# beyond it a value is one in degrees (1 for 1 deg ran as 57 deg of noise, unsaid).
MAX_MEASUREMENT_NOISE_ROTATION = 0.1
# Fastest TCP speed station.max_move_tcp_speed may allow the move to the start, m/s.
MAX_MOVE_TCP_SPEED = 2.0
# Slowest path speed a scenario may ask for, m/s (0.1 mm/s).
MIN_PATH_SPEED = 1e-4
# The EGM cycle a station may have, s. ABB's \SampleRate is a multiple of 4 ms; the
# simulated station may run a faster loop to study it, down to 1 ms (the plant's default
# step), but every cycle is a diff IK solve, and a shorter one is only run time (at
# 1e-300 s the run failed in numpy, "Maximum allowed dimension exceeded"). A cycle
# longer than the longest lag of an EGM cell (MAX_STATION_LAG, 0.2 s, below) is no EGM
# cell's (at 1e300 s every gain was refused as "must be below 0 1/s").
MIN_EGM_PERIOD = 0.001
MAX_EGM_PERIOD = 0.2
# The shortest plant step, s: the servo's fastest pole (servo_kd, 40 1/s: 25 ms) and the
# controller's lag (6 ms) are resolved hundreds of times over at 1e-5 s, a hundredth of
# the default 1 ms, which already costs a hundred times its steps; shorter is no model.
MIN_PLANT_TIME_STEP = 1e-5
# The longest silence EgmStation waits out before it ends the run, s: the controller
# has ended its EGM session long before (\CommTimeout, 1 s by default,
# docs/real_cell.md); waiting a minute for a cell that is gone only keeps the run on.
MAX_ABORT_TIMEOUT = 60.0
# Longest stall a scenario may ask for, s. A stall rehearses a hold a run must come back
# from; on the robot, EgmStation ends a run silent for abort_timeout (1 s by default) and
# the controller the EGM session after \CommTimeout (1 s by default, docs/real_cell.md).
# Ten times that leaves room for a cell set to wait longer. The run's time limit grows
# by the stall, so a longer one is a unit slip or a typo, and the run went on with it
# (500 meant as ms: the arm held 8 minutes; 1.0e6: days).
MAX_STALL_DURATION = 10.0
# Longest time_margin, s: the wait beyond the planned path for the tool to come onto it
# and settle at its end (3/|beta_s|: 1.5 s at the default rate; the default margin is
# 10 s). A run not done 10 minutes after its plan has stuck (off the path, out of
# reach), and a margin beyond that only keeps it going before it is called off (1.0e6:
# 11 days).
MAX_TIME_MARGIN = 600.0


def CheckScenario(scenario: Scenario, *, where: str = "<scenario>") -> None:
    """Raises :class:`ScenarioError` for values no run can use, naming the key: every
    gain, limit, period and time is finite and within its range."""
    from drake_pathfollow.models import ROBOT_NAMES as robots
    from drake_pathfollow.models import TOOL_MODELS, IsOwnModel

    if scenario.robot not in robots:
        raise ScenarioError(f"{where}: robot '{scenario.robot}' is not one of {robots}")
    if scenario.tool not in TOOL_MODELS and not IsOwnModel(scenario.tool):
        # Else refused only as the plant is built, naming no file.
        raise ScenarioError(f"{where}: tool '{scenario.tool}' is not one of "
                            f"{', '.join(TOOL_MODELS)}, nor a path to your own tool's "
                            ".sdf file")
    if scenario.workpiece not in ("blade", "gear", "none") and not IsOwnModel(
            scenario.workpiece):
        raise ScenarioError(
            f"{where}: workpiece '{scenario.workpiece}' is not one of blade, gear, none, "
            "nor a path to your own workpiece's .sdf file")
    for name, v in (("X_WP.translation", scenario.X_WP.translation),
                    ("X_WP.rpy", scenario.X_WP.rpy),
                    ("start_offset", scenario.start_offset)):
        CheckVector(where, name, v, 3)
    for name, v in (("X_WP.translation", scenario.X_WP.translation),
                    ("start_offset", scenario.start_offset)):
        CheckMetres(where, name, v)
    turned = [float(x) for x in scenario.X_WP.rpy if abs(float(x)) > 2.0 * math.pi]
    if turned:
        raise ScenarioError(
            f"{where}: X_WP.rpy is in radians, and {turned[0]:g} is more than a turn: is it "
            f"in degrees? ({turned[0]:g}° is {RadiansText(turned[0])} rad)")
    path = scenario.path
    sources = (*GENERATORS, "file")
    if path.source not in sources:
        raise ScenarioError(f"{where}: path.source '{path.source}' is not one of {sources}")
    if path.source == "file" and not path.file:
        raise ScenarioError(f"{where}: path.source is 'file' but path.file is empty")
    if path.source != "file" and path.file:
        # New-user audit: path.file beside a generated source was ignored without a word.
        Warn(where, f"path.file ({Clipped(path.file)}) is not read: path.source is "
                     f"'{path.source}' (set path.source: file to follow the file)")
    CheckNumber(where, "path.speed", path.speed, above=0, unit="m/s")
    if path.speed < MIN_PATH_SPEED:
        # No run is meant below 0.1 mm/s: at 1e-5 m/s a blade raster takes 7 hours, at
        # 1e-6 Toppra fails inside Drake on an assertion.
        raise ScenarioError(
            f"{where}: path.speed must be >= {MIN_PATH_SPEED:g} m/s (0.1 mm/s; slower, a "
            f"run takes hours and the speed planner fails), got {path.speed:g}")
    if path.speed > MAX_PATH_SPEED:
        raise ScenarioError(
            f"{where}: path.speed is in m/s, and {path.speed:g} m/s is more than any arm "
            f"moves a tool (at most {MAX_PATH_SPEED:g}): is it in mm/s? ({path.speed:g} "
            f"mm/s is {path.speed / 1000:g} m/s)")
    # The range DesiredPath accepts: below 1e-10 round-off dominates the speed error.
    if not (1e-10 <= path.tolerance <= 0.5):
        raise ScenarioError(
            f"{where}: path.tolerance must be in [1e-10, 0.5], got {path.tolerance}")
    CheckNumber(where, "path.lift", path.lift, at_least=0.0, at_most=MAX_PATH_LIFT,
                unit="m")
    if not (isinstance(path.smoothing, (int, float)) and not isinstance(path.smoothing, bool)
            and IsFinite(path.smoothing) and 0.0 <= path.smoothing <= MAX_SMOOTHING):
        raise ScenarioError(
            f"{where}: path.smoothing must be a length in [0, {MAX_SMOOTHING:g}] m (0.002 "
            f"for 2 mm; 0 builds the path through every point), got "
            f"{Clipped(str(path.smoothing))}")
    for key, value in path.generator_args.items():
        CheckNumber(where, f"path.generator_args.{key}", value)
    if path.source in GENERATORS:
        _CheckGeneratorArgs(path, where)
    c = scenario.controller
    CheckNumber(where, "controller.beta_s", c.beta_s, below=0, unit="1/s")
    for name, unit in (("k1", "1/s"), ("k2", "1/s"), ("k_roll", "1/s")):
        CheckNumber(where, f"controller.{name}", getattr(c, name), above=0, unit=unit)
    # The limits the speed plan works with, within bounds no tool or arm is outside of:
    # 1e-300 planned a path at 1e-288 mm/s (and ran for minutes), hung the planner or
    # overflowed it (1e300) (a new user's hands).
    for name, unit, low, high in (
            ("max_angular_speed", "rad/s", 1e-3, 100.0),
            ("max_angular_acceleration", "rad/s²", 1e-3, 1e4),
            ("command_angular_acceleration", "rad/s²", 1e-3, 1e4),
            ("max_acceleration", "m/s²", 1e-4, 100.0),
            ("max_jerk", "m/s³", 1e-3, 1e7)):
        CheckNumber(where, f"controller.{name}", getattr(c, name), at_least=low,
                    at_most=high, unit=unit)
    if not 0.01 <= c.max_tilt_angle <= math.pi / 2 + 1e-9:
        # Below 0.01 rad the tool hardly leans towards the path: from above it, a run
        # with 1e-300 never came down onto it.
        raise ScenarioError(
            f"{where}: controller.max_tilt_angle must be in [0.01, π/2] rad, got "
            f"{Clipped(str(c.max_tilt_angle))}")
    # Negative: the station's own; a lag of a second is no EGM cell's (10-20 ms).
    CheckNumber(where, "controller.latency_compensation", c.latency_compensation,
                at_most=1.0, unit="s (negative: the station's own)")
    if c.scheme not in CONTROLLER_SCHEMES:
        raise ScenarioError(
            f"{where}: controller.scheme '{c.scheme}' is not one of "
            f"{', '.join(CONTROLLER_SCHEMES)}")
    if c.direction_law not in ("theta_psi", "sphere"):
        raise ScenarioError(
            f"{where}: controller.direction_law '{c.direction_law}' is not one of "
            "theta_psi, sphere")
    _CheckTravel(c, where)
    _WarnBaselineTravel(c, where)
    if c.speed_planner not in SPEED_PLANNERS:
        raise ScenarioError(f"{where}: controller.speed_planner '{c.speed_planner}' is not "
                            f"one of {', '.join(SPEED_PLANNERS)}")
    CheckVector(where, "controller.travel_axis_E", c.travel_axis_E, 3)
    CheckVector(where, "controller.approach_axis_E", c.approach_axis_E, 3)
    CheckUnitVector("controller.travel_axis_E", c.travel_axis_E, where)
    CheckUnitVector("controller.approach_axis_E", c.approach_axis_E, where)
    dot = sum(a * b for a, b in zip(c.travel_axis_E, c.approach_axis_E))
    if abs(dot) > 1e-6:
        raise ScenarioError(
            f"{where}: controller.travel_axis_E and approach_axis_E must be orthogonal")
    s = scenario.station
    # Both stations: the cap of the approach move's TCP speed (a `run`).
    CheckNumber(where, "station.max_move_tcp_speed", s.max_move_tcp_speed, above=0,
                unit="m/s")
    if s.max_move_tcp_speed > MAX_MOVE_TCP_SPEED:
        # A unit slip here takes the approach move's TCP cap away (250 as mm/s).
        raise ScenarioError(
            f"{where}: station.max_move_tcp_speed is in m/s, and "
            f"{s.max_move_tcp_speed:g} m/s is more than any move to the start needs (at "
            f"most {MAX_MOVE_TCP_SPEED:g}; T1 is 0.25): is it in mm/s?")
    CheckNumber(where, "station.egm_period", s.egm_period, at_least=MIN_EGM_PERIOD,
                at_most=MAX_EGM_PERIOD, unit="s")
    if isinstance(s, SimEgmStation):
        CheckNumber(where, "station.plant_time_step", s.plant_time_step,
                    at_least=MIN_PLANT_TIME_STEP, unit="s")
        CheckNumber(where, "station.time_constant", s.time_constant, above=0, unit="s")
        CheckNumber(where, "station.delay", s.delay, at_least=0, unit="s")
        if s.plant_time_step > s.egm_period:
            raise ScenarioError(
                f"{where}: station.plant_time_step ({s.plant_time_step}) must not exceed "
                f"egm_period ({s.egm_period})")
        steps = s.egm_period / s.plant_time_step
        if not s.kinematic and abs(steps - round(steps)) > 1e-6:
            # The servo reference is exact only at plant steps on cycle times.
            raise ScenarioError(
                f"{where}: station.egm_period ({s.egm_period} s) must be a whole number "
                f"of plant_time_step ({s.plant_time_step} s)")
        _CheckServoGains(s, where)
        CheckStationLag(s, where)
    else:
        if not (isinstance(s.listen_port, int) and 0 <= s.listen_port < 65536):
            raise ScenarioError(
                f"{where}: station.listen_port must be in 0..65535 (0: a free one, "
                f"printed when the run starts), got {s.listen_port}")
        if not (isinstance(s.controller_port, int) and 0 <= s.controller_port < 65536):
            raise ScenarioError(
                f"{where}: station.controller_port must be in 0..65535 (0: any), got "
                f"{s.controller_port}")
        from drake_pathfollow.egm.addresses import CheckListenHost

        try:
            CheckListenHost(s.listen_host)
        except ValueError as e:
            raise ScenarioError(f"{where}: station.listen_host: {e}") from e
        CheckNumber(where, "station.abort_timeout", s.abort_timeout, above=0,
                    at_most=MAX_ABORT_TIMEOUT, unit="s")
        if not (IsFinite(s.watchdog_timeout) and 0 < s.watchdog_timeout < s.abort_timeout):
            raise ScenarioError(
                f"{where}: station.watchdog_timeout must be > 0 and < abort_timeout "
                f"({s.abort_timeout} s), got {s.watchdog_timeout}")
        if not (isinstance(s.max_missed_cycles, int) and s.max_missed_cycles >= 1):
            raise ScenarioError(
                f"{where}: station.max_missed_cycles must be an integer >= 1, got "
                f"{s.max_missed_cycles}")
        for name, unit in (("feedback_limit_margin", "rad"),
                           ("max_following_error", "rad"), ("max_joint_speed", "rad/s")):
            CheckNumber(where, f"station.{name}", getattr(s, name), above=0, unit=unit)
        CheckWatchdogAgainstPeriod(s, where)
        CheckNumber(where, "station.following_lag", s.following_lag, at_least=0,
                    below=s.abort_timeout, unit="s")
        # A UDP datagram carries at most 65507 bytes of payload (IPv4).
        if not (isinstance(s.max_datagram_bytes, int) and 0 < s.max_datagram_bytes <= 65507):
            raise ScenarioError(f"{where}: station.max_datagram_bytes must be in 1..65507 "
                                f"(a UDP datagram), got {s.max_datagram_bytes}")
    q = scenario.initial_joints
    if q and (len(q) != 6 or not all(IsFinite(x) for x in q)):
        raise ScenarioError(f"{where}: initial_joints must be empty or 6 values (rad, finite), "
                            f"got {len(q)}: {Clipped(repr(q))}")
    if q:
        _CheckInitialJoints(scenario.robot, q, where)
    CheckNumber(where, "time_margin", scenario.time_margin, above=0,
                at_most=MAX_TIME_MARGIN, unit="s")
    d = scenario.disturbances
    for name in ("measurement_noise_position", "measurement_noise_rotation"):
        CheckNumber(where, f"disturbances.{name}", getattr(d, name), at_least=0)
    if d.measurement_noise_position > MAX_MEASUREMENT_NOISE_POSITION:
        raise ScenarioError(
            f"{where}: disturbances.measurement_noise_position is in metres, and "
            f"{d.measurement_noise_position:g} m is more than "
            f"{MAX_MEASUREMENT_NOISE_POSITION * 1e3:g} mm of noise a reading: is it in mm? "
            f"({d.measurement_noise_position:g} mm is "
            f"{d.measurement_noise_position / 1000:g} m)")
    if d.measurement_noise_rotation > MAX_MEASUREMENT_NOISE_ROTATION:
        raise ScenarioError(
            f"{where}: disturbances.measurement_noise_rotation is in radians, and "
            f"{d.measurement_noise_rotation:g} rad "
            f"({math.degrees(d.measurement_noise_rotation):.3g} deg) is more than the "
            f"{MAX_MEASUREMENT_NOISE_ROTATION:g} rad of noise a reading a tool pose "
            f"measurement has: is it in degrees? ({d.measurement_noise_rotation:g} deg "
            f"is {math.radians(d.measurement_noise_rotation):.4g} rad)")
    # numpy's generators take seeds in [0, 2^32) for a legacy RandomState, any >= 0 else.
    if not (isinstance(d.noise_seed, int) and 0 <= d.noise_seed < 2 ** 32):
        raise ScenarioError(
            f"{where}: disturbances.noise_seed must be an integer in [0, 2^32), got "
            f"{d.noise_seed}")
    CheckNumber(where, "disturbances.stall_duration", d.stall_duration, above=0, unit="s")
    if d.stall_duration > MAX_STALL_DURATION:
        # The hint only where the value in ms would be a stall that can run.
        in_ms = (f": is it in ms? ({d.stall_duration:g} ms is "
                 f"{d.stall_duration / 1000:g} s)"
                 if d.stall_duration / 1000 <= MAX_STALL_DURATION else "")
        raise ScenarioError(
            f"{where}: disturbances.stall_duration is in seconds, and "
            f"{d.stall_duration:g} s is more than the {MAX_STALL_DURATION:g} s a stall "
            f"may hold the arm (a real cell ends the run after 1 s of it){in_ms}")
    if not IsFinite(d.stall_at):
        raise ScenarioError(f"{where}: disturbances.stall_at must be finite, got {d.stall_at}")
    disturbed = (d.measurement_noise_position > 0 or d.measurement_noise_rotation > 0
                 or d.stall_at >= 0)
    if d.pushes and not isinstance(s, SimEgmStation):
        raise ScenarioError(
            f"{where}: disturbances.pushes act on the simulated arm only: a real arm is "
            "pushed by hand (remove them for the !EgmStation)")
    if disturbed and not isinstance(s, SimEgmStation):
        raise ScenarioError(
            f"{where}: disturbances are only injected into a !SimEgmStation run; remove "
            "them for the real cell")
    _CheckPushes(scenario, where)
    _WarnMeasurementNoise(d, s.egm_period, where)
    CheckLoopGains(scenario, where)


def _CheckPushes(scenario: "Scenario", where: str) -> None:
    """Each push finite, with a duration > 0, from a time >= 0, in a known frame, on a
    dynamic simulated arm. (That it ends within the time the run is allowed is checked
    when the run's path is known: diagram.AddToolPush.)"""
    pushes = scenario.disturbances.pushes
    if not pushes:
        return
    s = scenario.station
    if isinstance(s, SimEgmStation) and s.kinematic:
        raise ScenarioError(
            f"{where}: disturbances.pushes need station.kinematic false: a kinematic arm "
            "is its lagged command and has no dynamics a force could move")
    for index, push in enumerate(pushes):
        key = f"disturbances.pushes[{index}]"
        CheckNumber(where, f"{key}.at", push.at, at_least=0, unit="s")
        CheckNumber(where, f"{key}.duration", push.duration, above=0, unit="s")
        CheckVector(where, f"{key}.force", push.force, 3)
        if push.frame not in PUSH_FRAMES:
            raise ScenarioError(f"{where}: {key}.frame '{push.frame}' is not one of "
                                f"{', '.join(PUSH_FRAMES)}")


def _WarnBaselineTravel(c: "ControllerConfig", where: str) -> None:
    """The baselines track the tool_axis orientation (the tool turned onto the path):
    a lead, a tilt or a heading policy set for one of them is not applied, and a run
    that turns joint 6 by 193° with no lead should not come as a surprise."""
    if c.scheme == "converging_path":
        return
    ignored = [f"controller.{name} ({getattr(c, name)!r})"
               for name in ("lead_angle", "tilt_angle", "heading")
               if getattr(c, name) != getattr(TRAVEL_DEFAULTS, name)]
    if ignored:
        Warn(where, f"{', '.join(ignored)} {'is' if len(ignored) == 1 else 'are'} not "
             f"applied by controller.scheme {c.scheme}: the baselines track the tool_axis "
             "orientation (travel, lead, tilt and heading are converging_path's)")


def _WarnMeasurementNoise(d: "DisturbanceConfig", period: float, where: str) -> None:
    """Position noise the loop cannot tell from a real error: from the 0.5 mm the
    contract calls converged, the tool is steered by it, and the finish waits for the
    mean of enough measurements (PathController, "The finish": 12 σ² / tolerance²
    ticks), which at a few mm takes seconds at the path's end."""
    from drake_pathfollow.analysis.metrics import (
        DEFAULT_CONVERGE_THRESHOLD,
        FINISH_POSITION_TOLERANCE,
    )

    sigma = d.measurement_noise_position
    if sigma >= DEFAULT_CONVERGE_THRESHOLD:
        tolerance = FINISH_POSITION_TOLERANCE
        ticks = math.ceil(12.0 * sigma * sigma / (tolerance * tolerance))
        Warn(where, f"disturbances.measurement_noise_position ({sigma:g} m) is at least "
             f"the {DEFAULT_CONVERGE_THRESHOLD:g} m the metrics call converged: the tool "
             f"is steered by noise of that size, and the finish waits for the mean of "
             f"{ticks} measurements at the end point ({ticks * period:.1f} s at "
             f"egm_period {period:g} s)")


def _CheckGeneratorArgs(path: PathConfig, where: str) -> None:
    """The generator's own signature, at load: an argument it does not take, or a
    fraction for a count, named with its key (the run would say "helix() got an
    unexpected keyword argument 'pich'", naming neither the file nor the key)."""
    generator = GENERATORS[path.source]
    parameters = inspect.signature(generator).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())
    # generator_args hold numbers only: a string argument (blade_raster's naca) cannot be
    # given here, so it is not offered.
    offered = [name for name, p in parameters.items()
               if p.kind in (inspect.Parameter.KEYWORD_ONLY,
                             inspect.Parameter.POSITIONAL_OR_KEYWORD)
               and _TakesNumber(p.annotation)]
    for key, value in path.generator_args.items():
        if key not in parameters and not takes_any:
            raise ScenarioError(
                f"{where}: path.generator_args ['{key}'] do not fit generator "
                f"'{path.source}': path.generator_args.{key} is not one of its arguments "
                f"({', '.join(offered)})")
        if key in parameters and _TakesInteger(parameters[key].annotation) and not float(
                value).is_integer():
            raise ScenarioError(
                f"{where}: path.generator_args.{key} must be a whole number (generator "
                f"'{path.source}' counts {key}), got {value}")


def _TakesNumber(annotation) -> bool:
    if annotation is inspect.Parameter.empty:
        return False
    options = typing.get_args(annotation) or (annotation,)
    return any(option in (int, float) for option in options)


def _TakesInteger(annotation) -> bool:
    options = typing.get_args(annotation) or (annotation,)
    return int in options and float not in options


@functools.lru_cache(maxsize=None)
def _JointPositionLimits(robot: str) -> tuple[np.ndarray, np.ndarray]:
    # The robot's model is the one source of its limits: parsed once per robot (40 ms).
    from drake_pathfollow.models import ArmLimits, MakeRobotPlant

    limits = ArmLimits(MakeRobotPlant(robot))
    return limits.position_lower, limits.position_upper


def _CheckInitialJoints(robot: str, q: list[float], where: str) -> None:
    """initial_joints within the robot's joint position limits (a start beyond them ends
    as "the path is out of reach ... joint 1 would have to reach 703 deg")."""
    lower, upper = _JointPositionLimits(robot)
    for index, (value, low, high) in enumerate(zip(q, lower, upper)):
        if not low <= value <= high:
            raise ScenarioError(
                f"{where}: initial_joints[{index}] = {value:g} rad "
                f"({math.degrees(value):.1f} deg) is outside joint {index + 1}'s limits "
                f"[{math.degrees(low):.0f} deg, {math.degrees(high):.0f} deg] of the "
                f"{robot}")


def _CheckTravel(c: "ControllerConfig", where: str) -> None:
    if c.travel not in TRAVEL_MODES:
        raise ScenarioError(f"{where}: controller.travel '{c.travel}' is not one of "
                            f"{', '.join(TRAVEL_MODES)}")
    if c.heading not in HEADING_POLICIES:
        raise ScenarioError(f"{where}: controller.heading '{c.heading}' is not one of "
                            f"{', '.join(HEADING_POLICIES)}")
    for name in ("lead_angle", "tilt_angle"):
        CheckNumber(where, f"controller.{name}", getattr(c, name), above=-1.0472,
                    below=1.0472, unit="rad (within ±60°)")
    if c.travel == "tool_axis" and c.lead_angle != 0.0:
        raise ScenarioError(
            f"{where}: controller.lead_angle needs controller.travel tool_plane: with "
            "tool_axis the travel axis lies along the path, so the approach axis cannot "
            "lean along it")
    CheckNumber(where, "controller.reverse_window", c.reverse_window, above=0, unit="m")
    # As the speed plan's own limits above (1e-300 hung the planner).
    for name, unit, low, high in (("heading_gain", "1/s", 1e-3, 1e4),
                                  ("max_heading_rate", "rad/s", 1e-3, 100.0),
                                  ("max_heading_acceleration", "rad/s²", 1e-3, 1e4)):
        CheckNumber(where, f"controller.{name}", getattr(c, name), at_least=low,
                    at_most=high, unit=unit)
    CheckNumber(where, "controller.reverse_hysteresis", c.reverse_hysteresis, at_least=0,
                below=math.pi / 2, unit="rad")


def _CheckServoGains(s: SimEgmStation, where: str) -> None:
    """The inner servo's gains: each joint under inverse dynamics is a double integrator
    q̈ = −kp e − kd ė − ki ∫e. Continuous time, it is stable iff kp, kd > 0 and
    0 <= ki < kp kd (Routh-Hurwitz on s³ + kd s² + kp s + ki). The plant steps it with
    h = plant_time_step, its velocity first (v+ = v + h q̈, q+ = q + h v+); without ki
    the step's eigenvalues stay inside the unit circle iff kd h < 2 and
    kp h² + 2 kd h < 4 (Jury: det = 1 − kd h, trace = 2 − kp h² − kd h)."""
    CheckNumber(where, "station.servo_kp", s.servo_kp, above=0, unit="1/s²")
    CheckNumber(where, "station.servo_kd", s.servo_kd, above=0, unit="1/s")
    CheckNumber(where, "station.servo_ki", s.servo_ki, at_least=0, unit="1/s³")
    if not s.servo_ki < s.servo_kp * s.servo_kd:
        raise ScenarioError(
            f"{where}: station.servo_ki ({s.servo_ki}) must be < servo_kp * servo_kd "
            f"({s.servo_kp * s.servo_kd:g}): a larger integral gain makes the servo "
            "unstable")
    h = s.plant_time_step
    if not s.kinematic and not (s.servo_kd * h < 2 and
                                s.servo_kp * h * h + 2 * s.servo_kd * h < 4):
        raise ScenarioError(
            f"{where}: station.servo_kp ({s.servo_kp}) and servo_kd ({s.servo_kd}) are too "
            f"large for plant_time_step {h} s: the servo diverges unless "
            f"servo_kp h² + 2 servo_kd h < 4 (here {s.servo_kp * h * h + 2 * s.servo_kd * h:g})")
