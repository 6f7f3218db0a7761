"""The scenario: everything a run needs, as dataclasses loaded from YAML.

A scenario file names the robot, the tool, the workpiece and where it sits, the path and
its speed, the controller gains and which station drives the arm. Every field has a
default, so ``{}`` is a valid scenario (the blade raster on the simulated IRB 120).
Loading goes through :func:`LoadScenario`, which refuses unknown keys and bad values with
a message that names them.

SI units throughout (m, rad, s); the EGM boundary alone speaks mm and degrees.
"""


import contextlib
import contextvars
import dataclasses
import functools
import inspect
import math
import typing
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw

from drake_pathfollow.control.travel import HEADING_POLICIES, TRAVEL_MODES, TravelSettings
from drake_pathfollow.path.generators import GENERATORS
from drake_pathfollow.path.smoothing import MAX_SMOOTHING
from drake_pathfollow.spelled_units import WithoutUnitHint
from drake_pathfollow.yaml_input import ParseYaml, ReadYamlText, TaggedMapping, YamlInputError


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
_TRAVEL_DEFAULTS = TravelSettings()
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
    travel: str = _TRAVEL_DEFAULTS.mode
    # tool_plane: "hold" (the heading is not steered: it turns only as the normal
    # turns), "follow" (the travel axis follows the tangent through a rate- and
    # acceleration-limited filter), "reverse" (onto the path's line, +Y_E or -Y_E
    # pass by pass, as the paper's Fig. 5: the tool never turns 180°).
    heading: str = _TRAVEL_DEFAULTS.heading
    # CAM lead and tilt of the tool against the path frame (x along the path, z the
    # surface normal), rad: the tool's axis tipped about y towards the travel direction,
    # and about x. lead_angle needs tool_plane.
    lead_angle: float = _TRAVEL_DEFAULTS.lead_angle
    tilt_angle: float = _TRAVEL_DEFAULTS.tilt_angle
    # follow / reverse: heading gain (1/s), its largest rate (rad/s) and acceleration
    # (rad/s²); reverse: the extra angle beyond 90° before the sign switches (rad) and
    # the stretch of path either side over which the path's line is averaged (m; it
    # must exceed π R / 2 for a U-turn of radius R to pass without a turn).
    heading_gain: float = _TRAVEL_DEFAULTS.heading_gain
    max_heading_rate: float = _TRAVEL_DEFAULTS.max_heading_rate
    max_heading_acceleration: float = _TRAVEL_DEFAULTS.max_heading_acceleration
    reverse_hysteresis: float = _TRAVEL_DEFAULTS.reverse_hysteresis
    reverse_window: float = _TRAVEL_DEFAULTS.reverse_window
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


# Largest scenario file read, bytes: the shipped ones are 1-3 kB.
MAX_SCENARIO_FILE_BYTES = 1_000_000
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


def LoadScenario(*, filename: str | Path | None = None, data: str | None = None) -> Scenario:
    """Loads and checks a scenario from a YAML file or string.

    Unknown keys, wrong types and values out of range raise :class:`ScenarioError`
    naming the key (and the file). The file must be a regular file (after symlinks) of
    at most MAX_SCENARIO_FILE_BYTES, and not empty; YAML aliases (``*name``) and a key
    given twice are refused, before anything is expanded (see
    :mod:`drake_pathfollow.yaml_input`: a few hundred bytes of nested aliases expand to
    gigabytes, the "billion laughs"; a scenario is short enough to write its values
    out). Numbers may be written with an exponent (``1e-2``, ``1.0e6``), as YAML 1.2
    reads them.
    """
    where = str(filename) if filename is not None else "<scenario text>"
    try:
        if filename is not None:
            text = ReadYamlText(filename, what="scenario file",
                                max_bytes=MAX_SCENARIO_FILE_BYTES)
        else:
            text = data
            if len(text) > MAX_SCENARIO_FILE_BYTES:
                raise ScenarioError(
                    f"{where}: {len(text)} characters, more than the "
                    f"{MAX_SCENARIO_FILE_BYTES} a scenario may have")
        document = ParseYaml(text, where, what="scenario")
    except YamlInputError as e:
        raise ScenarioError(str(e)) from None
    if document is None:
        # Drake's loader would say "expected str, bytes or os.PathLike object, not
        # NoneType"; "{}" is the scenario of every default.
        raise ScenarioError(
            f"{where}: the scenario {'file' if filename is not None else 'text'} is empty "
            "(write {} for the default scenario)")
    if not isinstance(document, dict):
        # Drake's loader would say "YAML root was a <class 'list'> but should have been a
        # dict", which names neither what a scenario is nor how to write one.
        raise ScenarioError(
            f"{where}: a scenario must be a mapping of scenario fields (robot: irb120, "
            f"path: {{...}}, ...; {{}} for the defaults), this one's top level is "
            f"{_YAML_KINDS.get(type(document), 'a ' + type(document).__name__)}")
    # Drake's loader names an unknown key but not the section it is in; this walk of the
    # raw document against the dataclasses names the full key (path.sped).
    _CheckKeys(document, Scenario, "", where)
    try:
        # The text already read and checked, not the file again (it may have changed).
        scenario = yaml_load_typed(schema=Scenario, data=text,
                                   allow_yaml_with_no_schema=False)
    except Exception as e:  # yaml_load_typed raises RuntimeError/KeyError/TypeError
        raise ScenarioError(f"{where}: {_Clipped(str(e), 300)}") from e
    CheckScenario(scenario, where=where)
    SetScenarioSource(scenario, where)
    return scenario


# What a YAML document that is not a mapping is, as a user wrote it.
_YAML_KINDS = {list: "a list", str: "a string", int: "a number", float: "a number",
               bool: "true or false"}


# The attribute a loaded Scenario keeps its file's name in (not a field: it is no key of
# the YAML, and a scenario made in Python has none).
_SOURCE_ATTRIBUTE = "_drake_pathfollow_source"


def SetScenarioSource(scenario: Scenario, where: str | None) -> None:
    """Records where ``scenario`` came from (its file's name, or "<scenario text>"), for
    the checks made after loading (diagram.AddToolPush) to name it as LoadScenario's do."""
    setattr(scenario, _SOURCE_ATTRIBUTE, where)


def ScenarioSource(scenario: Scenario) -> str | None:
    """Where ``scenario`` was loaded from (LoadScenario: the file's name, or "<scenario
    text>"); None for one made in Python."""
    return getattr(scenario, _SOURCE_ATTRIBUTE, None)


def ScenarioPointsFile(scenario: Scenario, base_dir=None) -> Path | None:
    """The points file a scenario's path reads (``path.file``, relative to
    ``base_dir``, the scenario file's folder), None for a generated path: the one rule
    the planner, the command line's checks, the studies and the output folder's check
    resolve it by."""
    config = scenario.path
    if config.source != "file":
        return None
    # "~/scan.csv" is the user's home, as a shell would read it.
    filename = Path(config.file).expanduser()
    if not filename.is_absolute() and base_dir is not None:
        filename = Path(base_dir) / filename
    return filename


def ScenarioErrorPrefix(scenario: Scenario) -> str:
    """"<file>: " for a scenario loaded from a file or text (ScenarioSource), else "":
    the start of a ScenarioError's message, as LoadScenario's checks write it."""
    where = ScenarioSource(scenario)
    return f"{where}: " if where else ""


def _CheckKeys(document, schema, prefix: str, where: str) -> None:
    if not isinstance(document, dict):
        return  # Drake's loader reports wrong types with their value
    hints = typing.get_type_hints(schema)
    for key, value in document.items():
        name = f"{prefix}{key}"
        if key not in hints:
            known = ", ".join(f.name for f in dataclasses.fields(schema))
            raise ScenarioError(f"{where}: unknown key '{name}' (known here: {known})")
        hint = hints[key]
        options = typing.get_args(hint) if typing.get_origin(hint) is Union else (hint,)
        classes = [option for option in options if dataclasses.is_dataclass(option)]
        if isinstance(value, TaggedMapping):
            matching = [c for c in classes if c.__name__ == value.tag]
            if not matching:
                names = ", ".join(f"!{c.__name__}" for c in classes)
                raise ScenarioError(
                    f"{where}: '{name}' has the tag !{value.tag}, which is not one of "
                    f"{names}")
            _CheckKeys(value, matching[0], f"{name}.", where)
        elif isinstance(value, dict) and len(classes) == 1:
            _CheckKeys(value, classes[0], f"{name}.", where)
        elif classes and not isinstance(value, dict):
            spelled = " or ".join(
                f"!{c.__name__} {{...}}" if len(classes) > 1 else "a mapping {...} of "
                f"{', '.join(f.name for f in dataclasses.fields(c))}" for c in classes)
            raise ScenarioError(
                f"{where}: '{name}' must be {spelled}, got {_Clipped(repr(value))}")
        elif hint in _SCALARS:
            _CheckScalar(hint, value, name, where)
        elif typing.get_origin(hint) is list:
            (item,) = typing.get_args(hint)
            if not isinstance(value, list):
                raise ScenarioError(f"{where}: '{name}' must be a list of "
                                    f"{_ItemsSpelled(item)}, got {_Clipped(repr(value))}")
            for index, element in enumerate(value):
                if dataclasses.is_dataclass(item):
                    # A list of mappings (disturbances.pushes): each one's keys.
                    if not isinstance(element, dict):
                        raise ScenarioError(
                            f"{where}: '{name}[{index}]' must be a mapping {{...}} of "
                            f"{', '.join(f.name for f in dataclasses.fields(item))}, got "
                            f"{_Clipped(repr(element))}")
                    _CheckKeys(element, item, f"{name}[{index}].", where)
                    continue
                # Finite or not: CheckScenario says so of the whole vector.
                _CheckScalar(item, element, f"{name}[{index}]", where, finite=False)
        elif typing.get_origin(hint) is dict:
            _, item = typing.get_args(hint)
            if not isinstance(value, dict):
                raise ScenarioError(f"{where}: '{name}' must be a mapping of names to "
                                    f"{_ItemsSpelled(item)}, got {_Clipped(repr(value))}")
            for key_, element in value.items():
                _CheckScalar(item, element, f"{name}.{key_}", where)


_SCALARS = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}
_PLURALS = {float: "numbers", int: "integers", bool: "true or false", str: "strings"}


def _ItemsSpelled(item) -> str:
    """What a list of ``item`` holds, in words: "numbers", or for a list of mappings
    (disturbances.pushes) "mappings [{at, force, ...}, ...]" (a mapping where the list
    was meant raised a KeyError: third new-user round)."""
    if dataclasses.is_dataclass(item):
        keys = ", ".join(f.name for f in dataclasses.fields(item))
        return f"mappings, one a line ('- {{{keys}}}')"
    return _PLURALS[item]


def _CheckScalar(hint, value, name: str, where: str, *, finite: bool = True) -> None:
    if not _ScalarFits(hint, value):
        # "5 mm" for a float: the refusal says what to write (0.005).
        hint_text = WithoutUnitHint(value) if hint in (float, int) else ""
        raise ScenarioError(f"{where}: '{name}' must be {_SCALARS[hint]}, got "
                            f"{_Clipped(repr(value))}{hint_text}")
    # No field of a scenario means anything by .inf or .nan: refused here with the key,
    # not deep inside the run.
    if finite and hint is float and not _IsFinite(value):
        raise ScenarioError(
            f"{where}: '{name}' must be a finite number, got {_Clipped(str(value))}")


def _IsFinite(value) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer too large for a float
        return False


def _ScalarFits(hint, value) -> bool:
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, hint)


def _Clipped(text: str, size: int = 80) -> str:
    # A message stays one readable line, whatever the document holds.
    return text if len(text) <= size else text[:size] + "..."


def _check_unit(name: str, v: list[float], where: str) -> None:
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise ScenarioError(f"{where}: {name} must be 3 finite numbers, got {v}")
    if abs(math.sqrt(sum(x * x for x in v)) - 1.0) > 1e-6:
        raise ScenarioError(f"{where}: {name} must be a unit vector, got {v}")


def _Radians(degrees: float) -> str:
    """``degrees`` in radians, to four places (1e300° in %g, not 300 digits)."""
    value = math.radians(degrees)
    return f"{value:.4f}" if abs(value) < 1e6 else f"{value:.4g}"


def _CheckNumber(where: str, name: str, value, *, above=None, at_least=None, below=None,
                 at_most=None, unit: str = "") -> None:
    """Raises ScenarioError naming ``name`` unless ``value`` is a finite number within
    the bounds given (``above``/``below`` exclusive, ``at_least``/``at_most`` not)."""
    ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
          and _IsFinite(value)
          and (above is None or value > above) and (at_least is None or value >= at_least)
          and (below is None or value < below) and (at_most is None or value <= at_most))
    if ok:
        return
    low = (f"({above:g}" if above is not None else
           f"[{at_least:g}" if at_least is not None else None)
    high = (f"{below:g})" if below is not None else
            f"{at_most:g}]" if at_most is not None else None)
    if low and high:
        bounds = f"in {low}, {high}"
    elif low:
        bounds = f"> {above:g}" if above is not None else f">= {at_least:g}"
    elif high:
        bounds = f"< {below:g}" if below is not None else f"<= {at_most:g}"
    else:
        bounds = "finite"
    # "> 0 m/s", but "> 0 (1/s)": a unit that starts with a digit reads as a number.
    unit = (f" ({unit})" if unit[:1].isdigit() else f" {unit}") if unit else ""
    # inf is > 0: "must be > 0, got inf" would read as a contradiction.
    finite = ("a finite number " if bounds != "finite"
              and isinstance(value, (int, float)) and not _IsFinite(value) else "")
    # A string (set from code, or quoted in YAML) is said as one: "got 0.02" read as
    # a contradiction.
    got = (_Clipped(str(value)) if isinstance(value, (int, float))
           else f"{_Clipped(repr(value))} (a {type(value).__name__}, not a number)")
    raise ScenarioError(f"{where}: {name} must be {finite}{bounds}{unit}, got {got}")


def _CheckVector(where: str, name: str, v, size: int) -> None:
    if (len(v) != size
            or not all(isinstance(x, (int, float)) and _IsFinite(x) for x in v)):
        raise ScenarioError(
            f"{where}: {name} must be {size} finite numbers, got {_Clipped(repr(v))}")


def _CheckMetres(where: str, name: str, v) -> None:
    """A position (X_WP.translation, start_offset) within the cell: the arms here reach
    under 1 m and a cell is a few metres across, so a coordinate beyond
    points_io.MAXIMUM_COORDINATE (10 m, the bound of a points file's too) is a slip of
    units. Unrefused, 1e300 m swallowed the path's own coordinates in round-off, and the
    run blamed the path ("reverses at control point 5")."""
    from drake_pathfollow.path.points_io import MAXIMUM_COORDINATE

    largest = max(abs(float(x)) for x in v)
    if largest > MAXIMUM_COORDINATE:
        in_mm = (f": is it in mm? ({largest:g} mm is {largest / 1000:g} m)"
                 if largest / 1000 <= MAXIMUM_COORDINATE else "")
        raise ScenarioError(
            f"{where}: {name} is in metres, and {largest:g} m is more than the "
            f"{MAXIMUM_COORDINATE:g} m a cell spans (the robots here reach under 1 m)"
            f"{in_mm}")


def CheckScenario(scenario: Scenario, *, where: str = "<scenario>") -> None:
    """Raises :class:`ScenarioError` for values no run can use, naming the key: every
    gain, limit, period and time is finite and within its range."""
    from drake_pathfollow.models import ROBOT_NAMES as robots
    from drake_pathfollow.models import TOOL_MODELS

    if scenario.robot not in robots:
        raise ScenarioError(f"{where}: robot '{scenario.robot}' is not one of {robots}")
    if scenario.tool not in TOOL_MODELS:
        # Else refused only as the plant is built, naming no file.
        raise ScenarioError(f"{where}: tool '{scenario.tool}' is not one of "
                            f"{', '.join(TOOL_MODELS)}")
    if scenario.workpiece not in ("blade", "gear", "none"):
        raise ScenarioError(
            f"{where}: workpiece '{scenario.workpiece}' is not one of blade, gear, none"
        )
    for name, v in (("X_WP.translation", scenario.X_WP.translation),
                    ("X_WP.rpy", scenario.X_WP.rpy),
                    ("start_offset", scenario.start_offset)):
        _CheckVector(where, name, v, 3)
    for name, v in (("X_WP.translation", scenario.X_WP.translation),
                    ("start_offset", scenario.start_offset)):
        _CheckMetres(where, name, v)
    turned = [float(x) for x in scenario.X_WP.rpy if abs(float(x)) > 2.0 * math.pi]
    if turned:
        raise ScenarioError(
            f"{where}: X_WP.rpy is in radians, and {turned[0]:g} is more than a turn: is it "
            f"in degrees? ({turned[0]:g}° is {_Radians(turned[0])} rad)")
    path = scenario.path
    sources = (*GENERATORS, "file")
    if path.source not in sources:
        raise ScenarioError(f"{where}: path.source '{path.source}' is not one of {sources}")
    if path.source == "file" and not path.file:
        raise ScenarioError(f"{where}: path.source is 'file' but path.file is empty")
    if path.source != "file" and path.file:
        # New-user audit: path.file beside a generated source was ignored without a word.
        _Warn(where, f"path.file ({_Clipped(path.file)}) is not read: path.source is "
                     f"'{path.source}' (set path.source: file to follow the file)")
    _CheckNumber(where, "path.speed", path.speed, above=0, unit="m/s")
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
    _CheckNumber(where, "path.lift", path.lift, at_least=0.0, at_most=MAX_PATH_LIFT,
                 unit="m")
    if not (isinstance(path.smoothing, (int, float)) and not isinstance(path.smoothing, bool)
            and _IsFinite(path.smoothing) and 0.0 <= path.smoothing <= MAX_SMOOTHING):
        raise ScenarioError(
            f"{where}: path.smoothing must be a length in [0, {MAX_SMOOTHING:g}] m (0.002 "
            f"for 2 mm; 0 builds the path through every point), got "
            f"{_Clipped(str(path.smoothing))}")
    for key, value in path.generator_args.items():
        _CheckNumber(where, f"path.generator_args.{key}", value)
    if path.source in GENERATORS:
        _CheckGeneratorArgs(path, where)
    c = scenario.controller
    _CheckNumber(where, "controller.beta_s", c.beta_s, below=0, unit="1/s")
    for name, unit in (("k1", "1/s"), ("k2", "1/s"), ("k_roll", "1/s")):
        _CheckNumber(where, f"controller.{name}", getattr(c, name), above=0, unit=unit)
    # The limits the speed plan works with, within bounds no tool or arm is outside of:
    # 1e-300 planned a path at 1e-288 mm/s (and ran for minutes), hung the planner or
    # overflowed it (1e300) (a new user's hands).
    for name, unit, low, high in (
            ("max_angular_speed", "rad/s", 1e-3, 100.0),
            ("max_angular_acceleration", "rad/s²", 1e-3, 1e4),
            ("command_angular_acceleration", "rad/s²", 1e-3, 1e4),
            ("max_acceleration", "m/s²", 1e-4, 100.0),
            ("max_jerk", "m/s³", 1e-3, 1e7)):
        _CheckNumber(where, f"controller.{name}", getattr(c, name), at_least=low,
                     at_most=high, unit=unit)
    if not 0.01 <= c.max_tilt_angle <= math.pi / 2 + 1e-9:
        # Below 0.01 rad the tool hardly leans towards the path: from above it, a run
        # with 1e-300 never came down onto it.
        raise ScenarioError(
            f"{where}: controller.max_tilt_angle must be in [0.01, π/2] rad, got "
            f"{_Clipped(str(c.max_tilt_angle))}")
    # Negative: the station's own; a lag of a second is no EGM cell's (10-20 ms).
    _CheckNumber(where, "controller.latency_compensation", c.latency_compensation,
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
    _CheckVector(where, "controller.travel_axis_E", c.travel_axis_E, 3)
    _CheckVector(where, "controller.approach_axis_E", c.approach_axis_E, 3)
    _check_unit("controller.travel_axis_E", c.travel_axis_E, where)
    _check_unit("controller.approach_axis_E", c.approach_axis_E, where)
    dot = sum(a * b for a, b in zip(c.travel_axis_E, c.approach_axis_E))
    if abs(dot) > 1e-6:
        raise ScenarioError(
            f"{where}: controller.travel_axis_E and approach_axis_E must be orthogonal")
    s = scenario.station
    # Both stations: the cap of the approach move's TCP speed (a `run`).
    _CheckNumber(where, "station.max_move_tcp_speed", s.max_move_tcp_speed, above=0,
                 unit="m/s")
    if s.max_move_tcp_speed > MAX_MOVE_TCP_SPEED:
        # A unit slip here takes the approach move's TCP cap away (250 as mm/s).
        raise ScenarioError(
            f"{where}: station.max_move_tcp_speed is in m/s, and "
            f"{s.max_move_tcp_speed:g} m/s is more than any move to the start needs (at "
            f"most {MAX_MOVE_TCP_SPEED:g}; T1 is 0.25): is it in mm/s?")
    _CheckNumber(where, "station.egm_period", s.egm_period, at_least=MIN_EGM_PERIOD,
                 at_most=MAX_EGM_PERIOD, unit="s")
    if isinstance(s, SimEgmStation):
        _CheckNumber(where, "station.plant_time_step", s.plant_time_step,
                     at_least=MIN_PLANT_TIME_STEP, unit="s")
        _CheckNumber(where, "station.time_constant", s.time_constant, above=0, unit="s")
        _CheckNumber(where, "station.delay", s.delay, at_least=0, unit="s")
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
        _CheckStationLag(s, where)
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
        _CheckNumber(where, "station.abort_timeout", s.abort_timeout, above=0,
                     at_most=MAX_ABORT_TIMEOUT, unit="s")
        if not (_IsFinite(s.watchdog_timeout) and 0 < s.watchdog_timeout < s.abort_timeout):
            raise ScenarioError(
                f"{where}: station.watchdog_timeout must be > 0 and < abort_timeout "
                f"({s.abort_timeout} s), got {s.watchdog_timeout}")
        if not (isinstance(s.max_missed_cycles, int) and s.max_missed_cycles >= 1):
            raise ScenarioError(
                f"{where}: station.max_missed_cycles must be an integer >= 1, got "
                f"{s.max_missed_cycles}")
        for name, unit in (("feedback_limit_margin", "rad"),
                           ("max_following_error", "rad"), ("max_joint_speed", "rad/s")):
            _CheckNumber(where, f"station.{name}", getattr(s, name), above=0, unit=unit)
        _CheckWatchdogAgainstPeriod(s, where)
        _CheckNumber(where, "station.following_lag", s.following_lag, at_least=0,
                     below=s.abort_timeout, unit="s")
        # A UDP datagram carries at most 65507 bytes of payload (IPv4).
        if not (isinstance(s.max_datagram_bytes, int) and 0 < s.max_datagram_bytes <= 65507):
            raise ScenarioError(f"{where}: station.max_datagram_bytes must be in 1..65507 "
                                f"(a UDP datagram), got {s.max_datagram_bytes}")
    q = scenario.initial_joints
    if q and (len(q) != 6 or not all(_IsFinite(x) for x in q)):
        raise ScenarioError(f"{where}: initial_joints must be empty or 6 values (rad, finite), "
                            f"got {len(q)}: {_Clipped(repr(q))}")
    if q:
        _CheckInitialJoints(scenario.robot, q, where)
    _CheckNumber(where, "time_margin", scenario.time_margin, above=0,
                 at_most=MAX_TIME_MARGIN, unit="s")
    d = scenario.disturbances
    for name in ("measurement_noise_position", "measurement_noise_rotation"):
        _CheckNumber(where, f"disturbances.{name}", getattr(d, name), at_least=0)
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
    _CheckNumber(where, "disturbances.stall_duration", d.stall_duration, above=0, unit="s")
    if d.stall_duration > MAX_STALL_DURATION:
        # The hint only where the value in ms would be a stall that can run.
        in_ms = (f": is it in ms? ({d.stall_duration:g} ms is "
                 f"{d.stall_duration / 1000:g} s)"
                 if d.stall_duration / 1000 <= MAX_STALL_DURATION else "")
        raise ScenarioError(
            f"{where}: disturbances.stall_duration is in seconds, and "
            f"{d.stall_duration:g} s is more than the {MAX_STALL_DURATION:g} s a stall "
            f"may hold the arm (a real cell ends the run after 1 s of it){in_ms}")
    if not _IsFinite(d.stall_at):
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
    _CheckLoopGains(scenario, where)


class ScenarioWarning(UserWarning):
    """A scenario value that is legal but unwise (CheckScenario says which and why).

    Its message is "<where>: <what>"; ``where`` (the file, or how the scenario was
    given) and ``what`` (the key and why) are kept apart, so that the same warning about
    the same scenario checked twice is told once (ScenarioWarningsOnce)."""

    def __init__(self, message: str, *, where: str = "", what: str = ""):
        super().__init__(message)
        self.where = where
        self.what = what or message


# The warnings said within ScenarioWarningsOnce, by what they say (None: outside it).
_WARNED: contextvars.ContextVar[set | None] = contextvars.ContextVar(
    "scenario_warnings_said", default=None)


@contextlib.contextmanager
def ScenarioWarningsOnce():
    """Within it, a ScenarioWarning says its key and problem once, however often the
    scenario is checked: the CLI checks a loaded file again with its options applied,
    and the same warning came twice, under two names for the same file (the first,
    with the file's name, is the one kept). Nested, the outermost one counts."""
    if _WARNED.get() is not None:
        yield
        return
    token = _WARNED.set(set())
    try:
        yield
    finally:
        _WARNED.reset(token)


def _Warn(where: str, what: str) -> None:
    said = _WARNED.get()
    if said is not None:
        if what in said:
            return
        said.add(what)
    warnings.warn(ScenarioWarning(f"{where}: {what}", where=where, what=what), stacklevel=3)


# watchdog_timeout in robot cycles (station.egm_period = the RAPID \SampleRate) below
# which a run is refused, and below which it is warned of: the watchdog counts from the
# newest message, so a timeout of one cycle and a bit holds on every cycle whose message
# comes a little late (QA: \SampleRate 12 ms with the default 12 ms watchdog held 22
# times on a 7.6 s path, at 83 % of the asked speed); two cycles hold only on a message
# that is a full cycle late, three leave a cycle of jitter.
MIN_WATCHDOG_CYCLES = 2.0
WARN_WATCHDOG_CYCLES = 3.0


def _CheckWatchdogAgainstPeriod(s: "EgmStation", where: str) -> None:
    """Refuses a station.watchdog_timeout below MIN_WATCHDOG_CYCLES station.egm_period,
    warns below WARN_WATCHDOG_CYCLES (the default 12 ms is 3 cycles of 4 ms)."""
    cycles = s.watchdog_timeout / s.egm_period
    # (The relative slack: 0.012 / 0.004 is 2.9999999999999996 in floating point.)
    if cycles < MIN_WATCHDOG_CYCLES * (1 - 1e-9):
        raise ScenarioError(
            f"{where}: station.watchdog_timeout ({s.watchdog_timeout:g} s) must be at least "
            f"{MIN_WATCHDOG_CYCLES:g} x station.egm_period ({s.egm_period:g} s, the "
            f"robot's \\SampleRate), not {cycles:.3g} x: the arm would be held on "
            f"every late message; set watchdog_timeout: "
            f"{WARN_WATCHDOG_CYCLES * s.egm_period:g}")
    if cycles < WARN_WATCHDOG_CYCLES * (1 - 1e-9):
        _Warn(where, f"station.watchdog_timeout ({s.watchdog_timeout:g} s) is below "
              f"{WARN_WATCHDOG_CYCLES:g} x station.egm_period ({s.egm_period:g} s, the "
              f"robot's \\SampleRate): a message one cycle late is then a hold; set "
              f"watchdog_timeout: {WARN_WATCHDOG_CYCLES * s.egm_period:g}")


# The lag of a real ABB controller in EGM, s: 10-20 ms documented, up to about 150 ms
# with a strong \LpFilter (EgmStation.following_lag). The simulated one may model any of
# these; a lag beyond MAX_STATION_LAG is no EGM cell's.
ABB_DOCUMENTED_LAG = (0.010, 0.020)
MAX_STATION_LAG = 0.2
# Phase (rad) a first-order correction loop may lose at its gain crossover before it
# warns (a phase margin below about 33 deg: an overshoot of a quarter and more) and at
# which it is refused (no margin: it oscillates without bound).
WARN_LOOP_PHASE = 1.0
MAX_LOOP_PHASE = math.pi / 2


def _CheckStationLag(s: SimEgmStation, where: str) -> None:
    """The simulated controller's delay against its EGM cycle (EgmLagModel delays by whole
    cycles) and a plausible real controller's lag."""
    from drake_pathfollow.egm.egm_lag import DELAY_CYCLE_TOLERANCE

    cycles = s.delay / s.egm_period
    if abs(cycles - round(cycles)) > DELAY_CYCLE_TOLERANCE:
        raise ScenarioError(
            f"{where}: station.delay ({s.delay:g} s) must be a whole number of "
            f"station.egm_period ({s.egm_period:g} s): the simulated controller delays its "
            f"references by whole EGM cycles (nearest: {round(cycles)} cycles = "
            f"{round(cycles) * s.egm_period:g} s)")
    lag = s.delay + s.time_constant
    if lag > MAX_STATION_LAG:
        raise ScenarioError(
            f"{where}: station.delay + time_constant ({lag:g} s) must be <= "
            f"{MAX_STATION_LAG:g} s: an ABB controller in EGM lags 10-20 ms (about 150 ms "
            "with a strong \\LpFilter); beyond that the path's speed profile and stop are "
            "executed long after the controller decided them")
    if s.time_constant < 0.5 * s.egm_period:
        _Warn(where, f"station.time_constant ({s.time_constant:g} s) is below half the "
              f"EGM cycle station.egm_period ({s.egm_period:g} s): no real controller "
              "follows each cycle's reference step at once (ABB documents a lag of 10-20 "
              "ms); the simulated arm then jerks at every cycle and its speed overshoots "
              "the path speed (28 % at delay 0, time_constant 1e-6 on a 10 mm/s raster)")


def StationLoopLag(scenario: "Scenario") -> tuple[float, float, str]:
    """The loop's lag from a measurement to its effect on the next one, as (pure delay,
    first-order time constant, how it was found), s: on the simulated station its own
    (the one-cycle transport delay, the controller's delay, half a cycle for the held
    command, and its time constant); on the robot the controller's
    latency_compensation when given (measured on the cell), else the EGM cycle and the
    least lag ABB documents."""
    s = scenario.station
    T = s.egm_period
    if isinstance(s, SimEgmStation):
        return (1.5 * T + s.delay, s.time_constant,
                "1.5 station.egm_period + station.delay, and station.time_constant")
    # The least a real controller's lag can be: a latency_compensation below it (0 for
    # the paper's model, without a lead) is a choice of lead, not a measured lag, and
    # must not loosen the bound (it let beta_s -150 through to a real arm).
    least = T + ABB_DOCUMENTED_LAG[0]
    latency = scenario.controller.latency_compensation
    if latency >= least:
        return (latency + 0.5 * T, 0.0,
                "controller.latency_compensation + half a station.egm_period")
    return (least + 0.5 * T, 0.0,
            "1.5 station.egm_period + the 10 ms ABB documents at least")


def LoopPhase(gain: float, delay: float, time_constant: float) -> float:
    """The phase (rad) a first-order correction ẋ = −gain·x loses at ω = gain to a pure
    ``delay`` and a first-order lag of ``time_constant``: gain·delay + atan(gain·τ). The
    loop (an integrator of gain ``gain`` behind that lag) has its gain crossover at or
    below ω = gain, so this bounds its phase lag there: below π/2 it has a margin, at
    π/2 and beyond it oscillates without bound (for a pure delay, the classical
    gain·delay < π/2 of ẋ = −gain·x(t − delay))."""
    return gain * delay + math.atan(gain * time_constant)


def _CheckLoopGains(scenario: "Scenario", where: str) -> None:
    """Every first-order correction of the controller against the loop's lag
    (StationLoopLag, LoopPhase): the converging path's rate |beta_s| (the cross-track
    error decays as exp(beta_s t) through the station's lag), the roll gain k_roll,
    the direction law's k1, k2 (travel tool_axis, or k1 as a baseline's orientation
    gain) and the heading gain (heading follow, reverse). Refused at no phase margin,
    warned below WARN_LOOP_PHASE's. Also the latency compensation against the station's
    own latency, and a convergence too slow for the time a run is allowed."""
    c, s = scenario.controller, scenario.station
    delay, time_constant, how = StationLoopLag(scenario)
    gains = [("controller.beta_s", abs(c.beta_s), "the converging path's rate |beta_s|")]
    gains.append(("controller.k_roll", c.k_roll, "the roll loop's gain"))
    if c.scheme == "converging_path" and c.travel == "tool_axis":
        gains += [("controller.k1", c.k1, "the direction law's gain"),
                  ("controller.k2", c.k2, "the direction law's gain")]
    elif c.scheme != "converging_path":
        gains.append(("controller.k1", c.k1, "the baseline's orientation gain"))
    if c.scheme == "converging_path" and c.travel == "tool_plane" and c.heading != "hold":
        gains.append(("controller.heading_gain", c.heading_gain, "the heading's gain"))
    for key, gain, what in gains:
        phase = LoopPhase(gain, delay, time_constant)
        if phase >= MAX_LOOP_PHASE:
            limit = _LargestGain(delay, time_constant, MAX_LOOP_PHASE)
            raise ScenarioError(
                f"{where}: {key} ({gain:g} 1/s in magnitude) must be below {limit:.3g} "
                f"1/s for this station's lag ({how}: {delay:g} s and {time_constant:g} s; "
                f"gain·egm_period = {gain * s.egm_period:.3g}): {what} loses {phase:.3g} rad "
                f">= π/2 of phase to the lag (gain·delay + atan(gain·time_constant)), so "
                "its correction oscillates without bound")
        if phase >= WARN_LOOP_PHASE:
            _Warn(where, f"{key} ({gain:g} 1/s) leaves {what} a phase margin of "
                  f"{math.degrees(math.pi / 2 - phase):.0f} deg against this station's "
                  f"lag ({how}); it overshoots by a quarter or more (below "
                  f"{_LargestGain(delay, time_constant, WARN_LOOP_PHASE):.3g} 1/s it "
                  "does not)")
    # A tool that starts off the path comes 95 % of the way in 3 / |beta_s|.
    settle = 3.0 / abs(c.beta_s)
    if settle > scenario.time_margin:
        _Warn(where, f"controller.beta_s ({c.beta_s:g} 1/s) converges in 3/|beta_s| = "
              f"{settle:.3g} s, longer than time_margin ({scenario.time_margin:g} s): a "
              "tool started or pushed off the path is still off it when the run ends")
    if c.scheme == "converging_path" and c.travel == "tool_axis":
        for key, gain in (("controller.k1", c.k1), ("controller.k2", c.k2)):
            # The benchmarks' fastest tool_axis runs have k = |beta_s| / 5 and run clean.
            if gain < 0.1 * abs(c.beta_s):
                _Warn(where, f"{key} ({gain:g} 1/s) is below a tenth of "
                      f"|controller.beta_s| ({abs(c.beta_s):g} 1/s): the direction law is "
                      "the inner loop of the converging path (the tool translates along "
                      "its travel axis), and an inner loop that much slower than the outer "
                      "one lets the tool overshoot the path (37 mm at k1 = k2 = 1e-6 on a "
                      "46 mm raster)")
    _CheckLatencyCompensation(scenario, where)


def _LargestGain(delay: float, time_constant: float, phase: float) -> float:
    """The gain at which LoopPhase reaches ``phase`` (bisection: it increases with it)."""
    low, high = 0.0, 1.0
    while LoopPhase(high, delay, time_constant) < phase:
        high *= 2.0
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if LoopPhase(middle, delay, time_constant) < phase \
            else (low, middle)
    return low


def _CheckLatencyCompensation(scenario: "Scenario", where: str) -> None:
    """The latency the controller leads its command by, against the station's own. The
    lead cancels the tool's drift to the outside of a bend, v²κ·(L − L_c)/|beta_s| for
    a loop latency L; a lead L_c beyond 2 L drifts it to the inside by more than no lead
    at all would to the outside, and (foot point and travel axis extrapolated that far)
    misses the bends it anticipates."""
    c, s = scenario.controller, scenario.station
    L_c = c.latency_compensation
    if L_c < 0:
        return  # the station's own
    if isinstance(s, SimEgmStation):
        own = s.delay + s.time_constant + s.egm_period
        what = ("the station's own latency (station.delay + time_constant + egm_period "
                f"= {own:g} s)")
    else:
        # The robot's latency is what the cell measured; at most the lag an EGM cell
        # shows with a strong \LpFilter, plus the cycle.
        own = s.egm_period + 0.15
        what = (f"the largest latency of an EGM cell (egm_period + 150 ms with a strong "
                f"\\LpFilter = {own:g} s)")
    if L_c > 2.0 * own:
        raise ScenarioError(
            f"{where}: controller.latency_compensation ({L_c:g} s) must be at most twice "
            f"{what}: a lead beyond it puts the tool farther inside every bend than no "
            "lead at all would put it outside (0.2 s on a 46 mm raster at 10 mm/s: 1.7 mm "
            "overshoot; 1 s: the run fails)")
    if isinstance(s, SimEgmStation) and L_c > 0 and abs(L_c - own) > 0.5 * own:
        _Warn(where, f"controller.latency_compensation ({L_c:g} s) differs from "
              f"{what} by more than half of it: leave it negative to use the station's own")
    if isinstance(s, EgmStation) and L_c > s.egm_period + ABB_DOCUMENTED_LAG[1]:
        _Warn(where, f"controller.latency_compensation ({L_c:g} s) exceeds egm_period + "
              f"the 20 ms ABB documents ({s.egm_period + ABB_DOCUMENTED_LAG[1]:g} s): set "
              "the latency measured on the cell (docs/real_cell.md)")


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
        _CheckNumber(where, f"{key}.at", push.at, at_least=0, unit="s")
        _CheckNumber(where, f"{key}.duration", push.duration, above=0, unit="s")
        _CheckVector(where, f"{key}.force", push.force, 3)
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
               if getattr(c, name) != getattr(_TRAVEL_DEFAULTS, name)]
    if ignored:
        _Warn(where, f"{', '.join(ignored)} {'is' if len(ignored) == 1 else 'are'} not "
              f"applied by controller.scheme {c.scheme}: the baselines track the tool_axis "
              "orientation (travel, lead, tilt and heading are converging_path's)")


def _WarnMeasurementNoise(d: "DisturbanceConfig", period: float, where: str) -> None:
    """Position noise the loop cannot tell from a real error: from the 0.5 mm the
    contract calls converged, the tool is steered by it, and the finish waits for the
    mean of enough measurements (PathController, "The finish": 12 σ² / tolerance²
    ticks), which at a few mm takes seconds at the path's end."""
    from drake_pathfollow.analysis.metrics import (
        DEFAULT_CONVERGE_THRESHOLD, FINISH_POSITION_TOLERANCE)

    sigma = d.measurement_noise_position
    if sigma >= DEFAULT_CONVERGE_THRESHOLD:
        tolerance = FINISH_POSITION_TOLERANCE
        ticks = math.ceil(12.0 * sigma * sigma / (tolerance * tolerance))
        _Warn(where, f"disturbances.measurement_noise_position ({sigma:g} m) is at least "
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


def TravelSettingsOf(c: "ControllerConfig") -> TravelSettings:
    """The controller's travel mode and heading policy as the controller takes them."""
    return TravelSettings(
        mode=c.travel, heading=c.heading, lead_angle=c.lead_angle, tilt_angle=c.tilt_angle,
        heading_gain=c.heading_gain, max_heading_rate=c.max_heading_rate,
        max_heading_acceleration=c.max_heading_acceleration,
        reverse_hysteresis=c.reverse_hysteresis, reverse_window=c.reverse_window)


def _CheckTravel(c: "ControllerConfig", where: str) -> None:
    if c.travel not in TRAVEL_MODES:
        raise ScenarioError(f"{where}: controller.travel '{c.travel}' is not one of "
                            f"{', '.join(TRAVEL_MODES)}")
    if c.heading not in HEADING_POLICIES:
        raise ScenarioError(f"{where}: controller.heading '{c.heading}' is not one of "
                            f"{', '.join(HEADING_POLICIES)}")
    for name in ("lead_angle", "tilt_angle"):
        _CheckNumber(where, f"controller.{name}", getattr(c, name), above=-1.0472,
                     below=1.0472, unit="rad (within ±60°)")
    if c.travel == "tool_axis" and c.lead_angle != 0.0:
        raise ScenarioError(
            f"{where}: controller.lead_angle needs controller.travel tool_plane: with "
            "tool_axis the travel axis lies along the path, so the approach axis cannot "
            "lean along it")
    _CheckNumber(where, "controller.reverse_window", c.reverse_window, above=0, unit="m")
    # As the speed plan's own limits above (1e-300 hung the planner).
    for name, unit, low, high in (("heading_gain", "1/s", 1e-3, 1e4),
                                  ("max_heading_rate", "rad/s", 1e-3, 100.0),
                                  ("max_heading_acceleration", "rad/s²", 1e-3, 1e4)):
        _CheckNumber(where, f"controller.{name}", getattr(c, name), at_least=low,
                     at_most=high, unit=unit)
    _CheckNumber(where, "controller.reverse_hysteresis", c.reverse_hysteresis, at_least=0,
                 below=math.pi / 2, unit="rad")


def _CheckServoGains(s: SimEgmStation, where: str) -> None:
    """The inner servo's gains: each joint under inverse dynamics is a double integrator
    q̈ = −kp e − kd ė − ki ∫e. Continuous time, it is stable iff kp, kd > 0 and
    0 <= ki < kp kd (Routh-Hurwitz on s³ + kd s² + kp s + ki). The plant steps it with
    h = plant_time_step, its velocity first (v+ = v + h q̈, q+ = q + h v+); without ki
    the step's eigenvalues stay inside the unit circle iff kd h < 2 and
    kp h² + 2 kd h < 4 (Jury: det = 1 − kd h, trace = 2 − kp h² − kd h)."""
    _CheckNumber(where, "station.servo_kp", s.servo_kp, above=0, unit="1/s²")
    _CheckNumber(where, "station.servo_kd", s.servo_kd, above=0, unit="1/s")
    _CheckNumber(where, "station.servo_ki", s.servo_ki, at_least=0, unit="1/s³")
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


def ScenarioReplace(scenario: Scenario, **changes) -> Scenario:
    """A copy of ``scenario`` with top-level fields replaced, checked again."""
    result = dataclasses.replace(scenario, **changes)
    where = ScenarioSource(scenario)
    CheckScenario(result, **({"where": where} if where else {}))
    SetScenarioSource(result, where)
    return result


def RobotStationOf(scenario: Scenario) -> EgmStation:
    """The scenario's EGM station, or the default one when the scenario was written for
    simulation (``run`` then takes the addresses from its command line)."""
    return scenario.station if isinstance(scenario.station, EgmStation) else EgmStation()
