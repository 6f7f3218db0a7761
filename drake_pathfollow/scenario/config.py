"""The scenario's dataclasses: every field of a scenario file, documented field by field,
with its default; where a loaded scenario came from."""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from drake_pathfollow.control.travel import TravelSettings


@dataclass
class PoseConfig:
    """A rigid pose: translation in metres, roll-pitch-yaw in radians (extrinsic X-Y-Z,
    as Drake's RollPitchYaw)."""

    translation: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


def PoseFromConfig(pose: PoseConfig) -> RigidTransform:
    """The RigidTransform of a scenario pose (translation m, roll-pitch-yaw rad)."""
    return RigidTransform(RollPitchYaw(np.asarray(pose.rpy, dtype=float)),
                          np.asarray(pose.translation, dtype=float))


@dataclass
class PathConfig:
    """Where the desired path comes from and how fast the tool travels it.

    ``source`` is a generator name from :mod:`drake_pathfollow.path.generators`
    (``blade_raster``, ``gear_flank``, ``gear_tooth``, ``helix``, ``vertical_stretch``,
    ``raster``)
    or ``file``. Generated paths are expressed in the workpiece frame and placed with the
    workpiece pose; a file's points are in the world frame unless ``in_workpiece_frame``.
    Surface normals (a file's, a generator's) point out of the material; the tool
    approaches against them.
    """

    source: str = "blade_raster"
    # Control point file (CSV or .npy, metres) when source is "file".
    file: str = ""
    in_workpiece_frame: bool = False
    # Keyword arguments passed to the generator (floats or ints), e.g. {passes: 3}.
    generator_args: dict[str, float] = field(default_factory=dict)
    # Tool travel speed v along the path, m/s (the paper used 0.008).
    speed: float = 0.008
    # Bound on max | |dP/ds| - v | / v of the re-parameterised spline.
    tolerance: float = 1e-6
    # False ignores the path's surface normals: the tool then keeps its approach axis
    # against +Z_W (pointing down), e.g. for a helix whose radial normals would make the
    # tool reach round the back of the cylinder.
    use_normals: bool = True
    # Offset of the path off the part, m, 0 <= lift <= 0.2: every control point moved
    # this far along its unit surface normal, out of the material (p_i + lift n_i),
    # before the spline; the normals unchanged. A dry run exactly lift clear of the
    # part on any X_WP and from any source (without normals: the path's default
    # normal). planning.scenario_path.LiftPoints.
    lift: float = 0.0
    # The length over which measured points are averaged before the path is built
    # through them, m (0: through every point, as given): a scan's noise, shorter than
    # it, is smoothed out, the part's shape, longer, kept (path.smoothing: a least-squares
    # spline on knots this far apart, closer in tighter bends; the run says how far the
    # path is from the points). A few mm for a laser scan; at most MAX_SMOOTHING.
    smoothing: float = 0.0


# The largest path.lift, m.
MAX_PATH_LIFT = 0.2

# The path controllers a scenario can run (controller.scheme): the paper's, and the
# baselines it is compared with (drake_pathfollow.controllers).
SPEED_PLANNERS = ("toppra", "caps")
# The travel mode's defaults are TravelSettings' (one place for them).
TRAVEL_DEFAULTS = TravelSettings()
CONTROLLER_SCHEMES = ("converging_path", "time_tracking", "closest_point", "vector_field")


@dataclass
class ControllerConfig:
    """Gains and options of the converging-path controller (DESIGN.md §4)."""

    # Which controller drives the tool: "converging_path" (the paper's scheme), or a
    # baseline to compare it with: "time_tracking" (reference P̄(t) on the clock,
    # feed-forward + proportional feedback), "closest_point" (foot point tangent plus a
    # correction along the normal, Micaelli–Samson style), "vector_field" (singularity-
    # free guiding vector field, Yao et al.). The baselines close in on the path at the
    # rate |beta_s| and track the path's orientation with gain k1; every other option
    # below (speed profile, angular caps, latency compensation) applies to them too.
    scheme: str = "converging_path"
    # Convergence rate of the converging path, 1/s; must be negative.
    beta_s: float = -2.0
    # Orientation gains of the direction law, 1/s.
    k1: float = 8.0
    k2: float = 8.0
    # Gain of the roll loop that keeps the approach axis against the surface normal, 1/s.
    k_roll: float = 8.0
    # travel tool_axis: how the travel axis is turned onto the tangent (tool_plane
    # translates along the tangent itself and uses neither).
    # "sphere" (singularity-free, on the unit sphere; the default: within 0.3 % of the
    # paper's law on every benchmark path and the only one that completes a vertical
    # stretch, see benchmarks/results/closed_loop.md) or "theta_psi" (the paper's law).
    direction_law: str = "sphere"
    # How the tool travels (README, "Travel modes"; drake_pathfollow.control.travel):
    # "tool_plane" (the default): it translates along the converging path's tangent
    # within its X_E-Y_E plane, its approach axis on the surface normal, its heading
    # about that axis set by `heading`; "tool_axis": the paper's eq. 12 literally, the
    # tool translates along travel_axis_E and the direction law turns the whole tool
    # onto the tangent (the wrist turns with every bend of the path).
    travel: str = TRAVEL_DEFAULTS.mode
    # tool_plane: "hold" (the heading is not steered: it turns only as the normal
    # turns), "follow" (the travel axis follows the tangent through a rate- and
    # acceleration-limited filter), "reverse" (onto the path's line, +Y_E or -Y_E
    # pass by pass, as the paper's Fig. 5: the tool never turns 180°).
    heading: str = TRAVEL_DEFAULTS.heading
    # CAM lead and tilt of the tool against the path frame (x along the path, z the
    # surface normal), rad: the tool's axis tipped about y towards the travel direction,
    # and about x. lead_angle needs tool_plane.
    lead_angle: float = TRAVEL_DEFAULTS.lead_angle
    tilt_angle: float = TRAVEL_DEFAULTS.tilt_angle
    # follow / reverse: heading gain (1/s), its largest rate (rad/s) and acceleration
    # (rad/s²); reverse: the extra angle beyond 90° before the sign switches (rad) and
    # the stretch of path either side over which the path's line is averaged (m; it
    # must exceed π R / 2 for a U-turn of radius R to pass without a turn).
    heading_gain: float = TRAVEL_DEFAULTS.heading_gain
    max_heading_rate: float = TRAVEL_DEFAULTS.max_heading_rate
    max_heading_acceleration: float = TRAVEL_DEFAULTS.max_heading_acceleration
    reverse_hysteresis: float = TRAVEL_DEFAULTS.reverse_hysteresis
    reverse_window: float = TRAVEL_DEFAULTS.reverse_window
    # Travel axis and approach axis, unit vectors in the tool frame E; the approach axis
    # points out of the tool's face into the surface, away from the flange (+Z_E for
    # sanding_tool): one pointing back to the flange is refused.
    travel_axis_E: list[float] = field(default_factory=lambda: [0.0, 1.0, 0.0])
    approach_axis_E: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])
    # Largest lean of the converging tangent out of the surface, rad (0.785 = 45°; 1.5708
    # = π/2: none, the paper's model). From above the surface the paper's tangent points
    # nearly along the normal, which the tool can only follow by pitching into the
    # surface (86° from 5 mm above a 2 mm/s path at beta_s = -6, beyond the wrist's
    # range); capped (a smooth saturation, LimitTilt), the tool descends at up to this
    # angle and bends onto the path as the paper's once |beta_s| d_n << v tan(max_tilt_angle).
    # The approach within the surface is the paper's.
    max_tilt_angle: float = 0.785
    # Largest tool angular speed the controller commands, rad/s. The direction law's
    # feedback asks k·(error) rad/s, several rad/s for a large initial error, which the
    # joints' acceleration limits cannot deliver at once. With travel tool_plane it caps
    # the approach axis's swing only: the turn about the approach axis is the heading
    # policy's (limited by max_heading_rate, or the plan's own with hold) and, in the
    # speed plan, the joints'.
    max_angular_speed: float = 1.5
    # Tool angular acceleration the path's turns may ask for, rad/s².
    max_angular_acceleration: float = 20.0
    # Largest rate of change of the commanded tool angular velocity, rad/s², for every
    # controller: the converging tangent turns by |beta_s|·δp/v for a position error δp,
    # so measurement noise would otherwise ask the wrist for accelerations no joint has
    # (see README, "Angular acceleration of the command"). A trade-off, measured: with
    # 0.1 mm noise on the 2 mm/s flank, 20 keeps the cross-track rms at 0.04 mm where 60
    # lets it reach 0.29 mm; at 50-100 mm/s the direction loop needs more (the fast runs
    # of benchmarks/closed_loop.py use 300: the vertical stretch overshoots 6.9 mm at 20,
    # 1.6 at 300, and the gear tooth at 50 mm/s stops 6.5 mm short of its end at 100).
    command_angular_acceleration: float = 20.0
    # How the speed along the path is limited where the arm cannot keep v:
    # "toppra" (the default): Drake's Toppra on the joint path q(s) solved every
    # millimetre along the path, every joint within 80 % of its speed and acceleration
    # limits, the TCP at most v and the tool's turn under max_angular_speed; made
    # jerk-limited (max_acceleration, max_jerk) and every drop reported. "caps": the
    # hand-written caps before it (curvature_speed_limit, joint_speed_limit below), kept
    # to reproduce the results made with them.
    speed_planner: str = "toppra"
    # False: constant v always, no speed limit of either planner. With speed_planner
    # caps: slow down where a turn of the path would ask more than 80 % of
    # max_angular_speed or max_angular_acceleration at the path speed.
    curvature_speed_limit: bool = True
    # speed_planner caps: also slow down where the joints would need more than 80 % of their speed
    # or acceleration limits to keep the tool on the path at v (JointSpeedBound on the
    # joint angles solved every millimetre along the path): in the blade's U-turns at
    # 100 mm/s joint 6 needs 1.5 times its acceleration limit at the tool's own cap.
    joint_speed_limit: bool = True
    # Time from a measurement to the execution of the command computed from it, s: the
    # translation then follows the travel axis as it will be, not as it was measured.
    # Negative: the station's own (SimEgmStation: delay + time_constant + egm_period;
    # EgmStation: only egm_period, as the real controller's lag is not known here: set
    # the value measured on the cell, see docs/real_cell.md). 0: off (the paper's model).
    latency_compensation: float = -1.0
    # After the station held the arm (an EGM watchdog hold, a stall), bring the speed
    # back along the ramp from rest instead of commanding v at once (converging_path
    # only: the baselines are compared as published). False: the paper's step back to v.
    ramp_after_hold: bool = True
    # Speed profile: limits of the ramp from rest to v and of the stop at the path end.
    max_acceleration: float = 0.05
    max_jerk: float = 1.0


@dataclass
class SimEgmStation:
    """The simulated ABB controller in EGM joint mode (``SimEgmRobot``)."""

    # EGM cycle: how often references are sampled and measurements are sent, s.
    egm_period: float = 0.004
    # Time step of the MultibodyPlant in dynamic mode, s.
    plant_time_step: float = 0.001
    # Controller lag: pure delay, then a first-order lag (ABB documents 10-20 ms in all).
    delay: float = 0.008
    time_constant: float = 0.006
    # True: no dynamics; the lagged reference is the measured state (fast sweeps).
    kinematic: bool = False
    # Inner joint servo of the dynamic mode (InverseDynamicsController gains).
    servo_kp: float = 400.0
    servo_kd: float = 40.0
    servo_ki: float = 0.0
    # Largest TCP speed of the joint move a `run` makes to the start pose, m/s: its
    # duration is stretched (beyond the joint limits) until the TCP, by FK along the
    # move, is no faster. 250 mm/s as on the real cell (EgmStation), so that a
    # simulated `run` rehearses its approach; `simulate` makes no such move.
    max_move_tcp_speed: float = 0.25


@dataclass
class EgmStation:
    """The real ABB controller over EGM (UDP). The robot's messages are the loop's clock:
    every EgmRobot starts one control tick on its measurement (docs/real_cell.md)."""

    # Where EGM datagrams from the robot arrive: the PC's address on the robot network.
    # Every spelling of "all interfaces" (0.0.0.0, ::, 0, ...) is refused. Port 0: a
    # free port, printed when the run starts (for tests; a controller needs a fixed one).
    listen_host: str = "127.0.0.1"
    listen_port: int = 6510
    # The only sender trusted; datagrams from anyone else are dropped and counted.
    controller_host: str = "127.0.0.1"
    # The controller's UDP port; 0: any port of controller_host, pinned at the first
    # well-formed EgmRobot (datagrams from its other ports are then dropped and
    # reported). Give it when known: then nobody else can take the session.
    controller_port: int = 0
    egm_period: float = 0.004
    # Largest datagram accepted, bytes.
    max_datagram_bytes: int = 4096
    # Silence of the robot after which the PC holds (decelerates to rest within the
    # joints' acceleration limits from the last command), s.
    watchdog_timeout: float = 0.012
    # Silence after which the run ends, s.
    abort_timeout: float = 1.0
    # After a silence: True resumes when messages come back, False ends the run.
    resume_after_silence: bool = False
    # Robot cycles in a row that the PC may leave unanswered (it was late, or the
    # robot's datagrams were lost) before it holds. A late or lost cycle below this is
    # counted, not held: the controller keeps the last correction for it (with
    # \PosCorrGain:=1 the arm waits at its position reference). 10 cycles = 40 ms: a
    # shared or virtual PC stalls for 20-50 ms now and then, and each hold costs a stop
    # and a ramp back to speed; a hung PC is held within 40 ms all the same.
    max_missed_cycles: int = 10
    # Feedback supervision; a violation ends the run (the last command braked to rest
    # within the acceleration limits). A joint reported this far beyond its limits, rad:
    feedback_limit_margin: float = 0.05
    # ... or farther from the last commanded position than this, rad (5 deg), plus the
    # commanded speed times following_lag: an arm lags its command by about its speed
    # times the controller's lag.
    max_following_error: float = 0.0873
    # The controller's lag behind the command, s: EGM's 10-20 ms, up to about 150 ms with
    # a strong \LpFilter. 0.1 s: the approach move at 70 deg/s may then lag 12 deg.
    following_lag: float = 0.1
    # Largest joint speed ever commanded, rad/s (70 deg/s; every joint's model limit
    # applies too). RAPID's \MaxSpeedDeviation must exceed it (docs/real_cell.md sets
    # 100 deg/s).
    max_joint_speed: float = 1.2217
    # Largest TCP speed of any joint move the PC commands (the approach to the start
    # pose), m/s: its duration is stretched (beyond the joint limits) until the TCP, by
    # FK along the move, is no faster. 250 mm/s is the T1 limit (manual reduced speed,
    # ISO 10218-1) the controller supervises the TCP at: a first run in T1 must not
    # exceed it. The path's own speed is the scenario's (path.speed).
    max_move_tcp_speed: float = 0.25
    # Run the loop with real-time priority (SCHED_FIFO; needs CAP_SYS_NICE or root):
    # docs/real_cell.md, section 2.5.
    realtime_priority: bool = False


# The frames a push's force may be given in (PushConfig.frame).
PUSH_FRAMES = ("world", "path")


@dataclass
class PushConfig:
    """A push on the simulated tool: a constant force on the tool body at the TCP (E's
    origin) from ``at`` for ``duration`` s of simulated time, through the plant's
    applied spatial force input, so that the arm yields to it as its servo's stiffness
    allows and the loop sees a real disturbance (measurement, lag and all)."""

    # Start of the push, s of simulated time (from the start of the path).
    at: float = 0.0
    # Force on the tool, N: [x, y, z] in ``frame``.
    force: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # How long it acts, s.
    duration: float = 0.1
    # "world": the force in W. "path": in the path frame at the tool's foot point while
    # it acts (x along the path's tangent, z its surface normal, y = z × x).
    frame: str = "world"


@dataclass
class DisturbanceConfig:
    """Disturbances injected into a simulated run (the comparison's test cases); all off
    by default. Only for a !SimEgmStation: a real cell brings its own."""

    # Gaussian noise on the tool pose the projector and the controller see (not on the
    # logged, true pose): standard deviation per axis of the position, m, and of the
    # rotation vector, rad; drawn afresh at every control tick from noise_seed.
    measurement_noise_position: float = 0.0
    measurement_noise_rotation: float = 0.0
    noise_seed: int = 0
    # The arm stalls (holds where it is, the commands ignored; the diff IK told, as by the
    # EGM watchdog) from stall_at to stall_at + stall_duration, s of simulated time;
    # negative stall_at: no stall. stall_duration at most MAX_STALL_DURATION (10 s); the
    # stall must start within the run (checked once the path is known: AddArmStall).
    stall_at: float = -1.0
    stall_duration: float = 0.5
    # Pushes on the tool (PushConfig), e.g. [{at: 5.0, force: [0, 20, 0], duration: 0.1,
    # frame: path}]; a dynamic !SimEgmStation only (a kinematic arm has nothing to push).
    pushes: list[PushConfig] = field(default_factory=list)


@dataclass
class Scenario:
    """One run: robot, tool, workpiece, path, controller and station."""

    # Robot model name: "irb120" or "irb1200".
    robot: str = "irb120"
    # Tool model name on the robot's flange.
    tool: str = "sanding_tool"
    # Workpiece model name: "blade", "gear" or "none".
    workpiece: str = "blade"
    # Pose of the workpiece frame in the world (robot base) frame.
    X_WP: PoseConfig = field(
        default_factory=lambda: PoseConfig(translation=[0.35, -0.06, 0.10])
    )
    path: PathConfig = field(default_factory=PathConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    station: Union[SimEgmStation, EgmStation] = field(default_factory=SimEgmStation)
    # Start of the tool relative to the path start, metres in W (paper: pushed off path);
    # along the path it skips that stretch (warned): give it across the path (turned
    # with X_WP for a turned part). Ignored (said) when initial_joints is set.
    start_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Robot joint positions the run starts from, rad; empty: solved by IK for the
    # path start plus start_offset.
    initial_joints: list[float] = field(default_factory=list)
    # Simulated time allowed beyond the path's duration before the run is called off, s
    # (at most MAX_TIME_MARGIN, 600).
    time_margin: float = 10.0
    disturbances: DisturbanceConfig = field(default_factory=DisturbanceConfig)


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the field and the file."""


# The attribute a loaded Scenario keeps its file's name in (not a field: it is no key of
# the YAML, and a scenario made in Python has none).
_SOURCE_ATTRIBUTE = "_drake_pathfollow_source"


# ... and the folder of its file (absolute), which its relative path.file is read from.
_FOLDER_ATTRIBUTE = "_drake_pathfollow_folder"


def SetScenarioSource(scenario: Scenario, where: str | None,
                      folder: str | Path | None = None) -> None:
    """Records where ``scenario`` came from (its file's name, or "<scenario text>"), for
    the checks made after loading (diagram.AddToolPush) to name it as LoadScenario's do,
    and its file's ``folder`` (ScenarioFolder)."""
    setattr(scenario, _SOURCE_ATTRIBUTE, where)
    setattr(scenario, _FOLDER_ATTRIBUTE, None if folder is None else str(folder))


def ScenarioFolder(scenario: Scenario) -> Path | None:
    """The absolute folder of the file ``scenario`` was loaded from (LoadScenario), None
    for one loaded from text or made in Python."""
    folder = getattr(scenario, _FOLDER_ATTRIBUTE, None)
    return None if folder is None else Path(folder)


def ScenarioSource(scenario: Scenario) -> str | None:
    """Where ``scenario`` was loaded from (LoadScenario: the file's name, or "<scenario
    text>"); None for one made in Python."""
    return getattr(scenario, _SOURCE_ATTRIBUTE, None)


def ScenarioPointsFile(scenario: Scenario, base_dir=None) -> Path | None:
    """The points file a scenario's path reads (``path.file``, relative to
    ``base_dir``, the scenario file's folder; by default the folder of the file the
    scenario was loaded from, ScenarioFolder, else the working folder), None for a
    generated path: the one rule the planner, the command line's checks, the studies
    and the output folder's check resolve it by. (A scenario loaded in Python and run
    with SimulateScenario read its path.file from the working folder, where the command
    line reads it from the scenario's: a file of that name there was run silently.)"""
    config = scenario.path
    if config.source != "file":
        return None
    # "~/scan.csv" is the user's home, as a shell would read it.
    filename = Path(config.file).expanduser()
    if base_dir is None:
        base_dir = ScenarioFolder(scenario)
    if not filename.is_absolute() and base_dir is not None:
        filename = Path(base_dir) / filename
    return filename


def ScenarioErrorPrefix(scenario: Scenario) -> str:
    """"<file>: " for a scenario loaded from a file or text (ScenarioSource), else "":
    the start of a ScenarioError's message, as LoadScenario's checks write it."""
    where = ScenarioSource(scenario)
    return f"{where}: " if where else ""


def TravelSettingsOf(c: "ControllerConfig") -> TravelSettings:
    """The controller's travel mode and heading policy as the controller takes them."""
    return TravelSettings(
        mode=c.travel, heading=c.heading, lead_angle=c.lead_angle, tilt_angle=c.tilt_angle,
        heading_gain=c.heading_gain, max_heading_rate=c.max_heading_rate,
        max_heading_acceleration=c.max_heading_acceleration,
        reverse_hysteresis=c.reverse_hysteresis, reverse_window=c.reverse_window)


def RobotStationOf(scenario: Scenario) -> EgmStation:
    """The scenario's EGM station, or the default one when the scenario was written for
    simulation (``run`` then takes the addresses from its command line)."""
    return scenario.station if isinstance(scenario.station, EgmStation) else EgmStation()
