"""The builder: path source, projector, converging-path controller (or the baseline the
scenario names), differential IK and the station, wired into one named Diagram from a
scenario (DESIGN.md §1); with the scenario's disturbances, the systems that inject them.

Timing follows the EGM cycle T (4 ms). At t_k the station samples the arm (the robot
sends its feedback); half a cycle later the control chain runs once on that measurement
(projection → controller → diff IK, in the diff IK's update) and the recorder logs it; at
t_k+1 the station takes the new references (the robot uses the newest correction on its
next cycle). The loop thus has the one-cycle transport delay of the real cell, plus the
controller lag the station models.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from pydrake.systems.framework import Diagram, DiagramBuilder, OutputPort

from drake_pathfollow.controllers.make_path_controller import MakePathController
from drake_pathfollow.controllers.controller_contract import CheckControllerPorts
from drake_pathfollow.controllers.path_controller import PathController
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.planning.plan_run import AllowedRunTime, PlanRun, RunPlan
from drake_pathfollow.planning.push_check import CheckPushLoads
from drake_pathfollow.scenario import Scenario, ScenarioError, ScenarioErrorPrefix
from drake_pathfollow.station.make_station import (
    PUSH_INPUT_PORT, MakeStation, MeshcatPublishPeriod)
from drake_pathfollow.station.station_handle import StationHandle
from drake_pathfollow.systems.differential_ik import DifferentialIK
from drake_pathfollow.systems.disturbances import ArmStall, PoseNoise, ToolPush
from drake_pathfollow.systems.joint_move import CommandSelector, JointMoveSource
from drake_pathfollow.systems.path_source import PathSource
from drake_pathfollow.systems.projector import Projector
from drake_pathfollow.systems.run_recorder import RunRecorder


@dataclass
class ControlChain:
    """Path source → projector → controller → diff IK."""

    path_source: PathSource
    projector: Projector
    # The converging-path controller or the baseline the scenario names.
    controller: PathController
    diff_ik: DifferentialIK


class References(NamedTuple):
    """The joint references (rad, rad/s) on their way to the station."""

    position: OutputPort
    velocity: OutputPort


@dataclass
class PathFollowingDiagram:
    """The built diagram and handles on its parts."""

    diagram: Diagram
    plan: RunPlan
    # The station's diagram, and its handle on what differs between kinds.
    station: Diagram
    station_handle: StationHandle
    path_source: PathSource
    projector: Projector
    controller: PathController
    diff_ik: DifferentialIK
    recorder: RunRecorder
    # With joint_move: the move to the start pose and the switch to path following.
    joint_move: JointMoveSource | None = None
    selector: CommandSelector | None = None
    # With scenario.disturbances: the systems that inject them (else None).
    pose_noise: PoseNoise | None = None
    arm_stall: ArmStall | None = None
    tool_push: ToolPush | None = None

    # What the plan decided, by the names the runs use.
    scenario = property(lambda self: self.plan.scenario)
    path = property(lambda self: self.plan.path)
    q_start = property(lambda self: self.plan.q_start)
    q_along_path = property(lambda self: self.plan.q_along_path)
    limits = property(lambda self: self.plan.limits)
    move_limits = property(lambda self: self.plan.move_limits)

    def StartProjectionAtPathStart(self, diagram_context) -> None:
        """The next projection looks near the path's start: the tool is at the start
        pose (Projector.StartAtPathStart says why)."""
        p_WE = self.station.GetOutputPort("X_WE_measured").Eval(
            self.station.GetMyContextFromRoot(diagram_context)).translation()
        self.projector.StartAtPathStart(
            self.projector.GetMyMutableContextFromRoot(diagram_context),
            float(np.linalg.norm(p_WE - self.path.position(0.0))))

    def SetInitialConditions(self, diagram_context) -> None:
        """Puts the arm at q_start at rest, with the commands agreeing with it."""
        self.station_handle.SetInitialPositions(diagram_context, self.q_start)
        self.diff_ik.SetInitialPositions(
            self.diff_ik.GetMyMutableContextFromRoot(diagram_context), self.q_start)
        self.StartProjectionAtPathStart(diagram_context)
        if self.pose_noise is not None:
            X_WE = self.station.GetOutputPort("X_WE_measured").Eval(
                self.station.GetMyContextFromRoot(diagram_context))
            self.pose_noise.SetInitialPose(
                self.pose_noise.GetMyMutableContextFromRoot(diagram_context), X_WE)
        if self.arm_stall is not None:
            self.arm_stall.SetInitialPositions(
                self.arm_stall.GetMyMutableContextFromRoot(diagram_context), self.q_start)


# What makes the run's path controller: (scenario, plan) -> PathController.
# Makes a run's controller (BuildPathFollowingDiagram's make_controller). The controller
# subclasses controllers.path_controller.PathController and keeps its contract: its
# ports (the base class declares them), one command per tick at offset =
# plan.station.bookkeeping_fraction·plan.period, ``finished`` only with the tool at the
# path's end, and an ``errors`` output of ERROR_NAMES's layout (cross_track, e1/e2, roll
# and direction errors; NaN where it has none). The metrics' orientation_error_max_rad
# reads that output's direction_error: a controller that reports 0 there scores 0.
MakeController = Callable[[Scenario, RunPlan], PathController]


def BuildPathFollowingDiagram(scenario: Scenario, *, meshcat=None,
                              path: DesiredPath | None = None,
                              csv_filename: str | Path | None = None,
                              base_dir: str | Path | None = None,
                              check_reachable: bool = True,
                              joint_move: bool = False,
                              plan: RunPlan | None = None,
                              make_controller: MakeController | None = None
                              ) -> PathFollowingDiagram:
    """Builds the closed loop for ``scenario``.

    Args:
        path: the desired path (default: the scenario's, see MakeDesiredPath),
            replacing all of ``scenario.path`` (speed and normals too); in W.
        csv_filename: where the recorder streams its rows as the run goes.
        base_dir: folder relative file names in the scenario are taken from.
        check_reachable: solve the tool pose along the path first and fail early (with
            UnreachableError naming the point) if the arm cannot follow it.
        joint_move: put a JointMoveSource and a CommandSelector in front of the station,
            to bring a real arm from wherever it is to the start pose first.
        plan: the run's plan (default: PlanRun of the above).
        make_controller: your controller instead of DefaultController's (the
            contract: MakeController).
    """
    # 1. Decide where the run starts, that the arm can follow the path, the limits, the
    #    speed limit and the latency, before anything is built.
    if plan is None:
        plan = PlanRun(scenario, path, base_dir=base_dir, check_reachable=check_reachable)
    builder = DiagramBuilder()

    # 2. The station, simulated or the robot over EGM: the same ports either way.
    # A long run drawn less often, so that its recording stays one a browser opens
    # (the path's duration at v, with room for the ramps and the speed plan's drops).
    station_handle = MakeStation(scenario, meshcat, meshcat_period=MeshcatPublishPeriod(
        1.25 * plan.path.duration + 5.0))
    station = builder.AddNamedSystem("station", station_handle.diagram)

    # 3. The control chain, and the recorder that logs it.
    chain = AddControlChain(builder, plan, make_controller)
    recorder = builder.AddNamedSystem("recorder", RunRecorder(
        period=plan.period, offset=0.5 * plan.period,
        limit_status_size=station.GetOutputPort("limit_status").size(),
        csv_filename=csv_filename))

    # 4. What the chain sees: the measured pose, or with measurement noise a noisy copy.
    pose_noise = AddPoseNoise(builder, plan)
    ConnectControlChain(builder, chain, station, pose_noise)

    # 5. The references to the station: the chain's, behind the move to the start pose
    #    (joint_move) and a simulated stall of the arm.
    references = References(chain.diff_ik.get_position_command_output_port(),
                            chain.diff_ik.get_velocity_command_output_port())
    # The commands the recorder logs: the references sent, the move's included.
    commands = references
    move = selector = None
    if joint_move:
        move, selector = AddJointMove(builder, plan)
        references = commands = ConnectJointMove(builder, station, move, selector,
                                                 references)
        ConnectChainActivity(builder, selector, chain)
    hold = station.GetOutputPort("supervisor_state")
    arm_stall = AddArmStall(builder, plan, chain)
    if arm_stall is not None:
        references, hold = ConnectArmStall(builder, arm_stall, references)
    builder.Connect(references.position, station.GetInputPort("position_reference"))
    builder.Connect(references.velocity, station.GetInputPort("velocity_reference"))
    # With scenario.disturbances.pushes: the force on the tool.
    tool_push = AddToolPush(builder, plan, chain, station)

    # 6. Who learns that the arm is held: the diff IK (its commands brake or follow the
    #    arm), a controller that ramps its speed in again afterwards, the joint move (it
    #    goes on from where its command stopped).
    ConnectHold(builder, hold, chain, move)
    if plan.station.hold == "follow_command":
        ConnectStationCommand(builder, station, chain, move)

    # 7. The recorder: the true pose, which the metrics judge, and the chain's signals.
    ConnectRecorder(builder, recorder, station, chain, commands)

    diagram = builder.Build()
    diagram.set_name("path_following")
    return PathFollowingDiagram(
        diagram=diagram, plan=plan, station=station, station_handle=station_handle,
        path_source=chain.path_source, projector=chain.projector,
        controller=chain.controller, diff_ik=chain.diff_ik, recorder=recorder,
        joint_move=move, selector=selector, pose_noise=pose_noise, arm_stall=arm_stall,
        tool_push=tool_push)


# --- the steps ------------------------------------------------------------------------


def DefaultController(scenario: Scenario, plan: RunPlan) -> PathController:
    """The controller ``scenario.controller.scheme`` names, with the plan's speed (the
    asked one, or the most the speed limit allows anywhere when that is less), speed
    limit, latency, period and heading table (MakePathController); the default of
    BuildPathFollowingDiagram's ``make_controller``."""
    period = plan.period
    # The speed profile's ramps are those of the speed the run reaches: a speed asked
    # beyond what the plan allows anywhere (a "fastest it can", or mm/s typed as m/s)
    # ramped in and braked as for the asked one, and the metrics took the stop of that
    # speed (0.34 m at 0.15 m/s) for a stretch the run never braked in.
    speed = plan.path.speed
    if plan.speed_limit is not None:
        speed = min(speed, plan.speed_limit.maximum)
    return MakePathController(
        scenario.controller, speed=speed, speed_limit=plan.speed_limit,
        latency=plan.latency, period=period,
        offset=plan.station.bookkeeping_fraction * period,
        heading_table=plan.heading_table,
        lag_time_constant=plan.lag_time_constant)


def AddControlChain(builder: DiagramBuilder, plan: RunPlan,
                    make_controller: MakeController | None = None) -> ControlChain:
    """Adds the path source, the projector, the controller (``make_controller``'s, by
    default DefaultController's) and the diff IK of ``plan``.

    Timing: the station samples the arm at t_k; the chain runs on it at t_k + T/2 (in
    the diff IK's update); the projector's hint and the controller's clock advance at
    the station's bookkeeping offset, after the chain and before the next measurement.
    """
    period, station = plan.period, plan.station
    bookkeeping = station.bookkeeping_fraction * period
    path_source = builder.AddNamedSystem("path_source", PathSource(plan.path))
    projector = builder.AddNamedSystem("projector",
                                       Projector(period=period, offset=bookkeeping))
    controller = (make_controller or DefaultController)(plan.scenario, plan)
    if not isinstance(controller, PathController):
        raise TypeError(f"make_controller returned a {type(controller).__name__}, not a "
                        "PathController (drake_pathfollow.controllers.path_controller)")
    CheckControllerPorts(controller)
    builder.AddNamedSystem("controller", controller)
    diff_ik = builder.AddNamedSystem("diff_ik", DifferentialIK(
        plan.plant, plan.frame_E, plan.limits, period=period,
        nominal_positions=plan.q_start, offset=0.5 * period,
        # From rest the acceleration limits allow only a small α at first; it grows
        # tick by tick. Calling that "stuck" (and commanding zero) would never start.
        maximum_scaling_to_report_stuck=0.0, jacobian_at="midpoint",
        hold=station.hold, max_step_periods=station.max_step_periods))
    return ControlChain(path_source, projector, controller, diff_ik)


def AddPoseNoise(builder: DiagramBuilder, plan: RunPlan) -> PoseNoise | None:
    """With the scenario's measurement noise, the system that adds it (else None)."""
    disturbances = plan.scenario.disturbances
    if (disturbances.measurement_noise_position <= 0
            and disturbances.measurement_noise_rotation <= 0):
        return None
    return builder.AddNamedSystem("pose_noise", PoseNoise(
        position_std=disturbances.measurement_noise_position,
        rotation_std=disturbances.measurement_noise_rotation, period=plan.period,
        seed=disturbances.noise_seed,
        # After the station's measurement (t_k), before the chain (T/2).
        offset=0.25 * plan.period))


def AddToolPush(builder: DiagramBuilder, plan: RunPlan, chain: ControlChain,
                station: Diagram) -> ToolPush | None:
    """With the scenario's pushes, the system whose force pushes the station's tool
    (else None), the path frame at the projector's foot point. Each push must end within
    the time the run is allowed (AllowedRunTime): one that would start after the run has
    ended is refused here, where the path is known."""
    scenario = plan.scenario
    pushes = scenario.disturbances.pushes
    if not pushes:
        return None
    # As runs.simulate.TimeLimit counts it (without holds and the speed plan's duration,
    # which are not known here).
    allowed = AllowedRunTime(scenario, plan.path.duration,
                             chain.controller.speed_profile.ramp_time,
                             approach_time=plan.approach_time)
    # "<file>: " as LoadScenario's own checks name the scenario.
    prefix = ScenarioErrorPrefix(scenario)
    for index, push in enumerate(pushes):
        if push.at + push.duration > allowed:
            raise ScenarioError(
                f"{prefix}disturbances.pushes[{index}]: at + duration "
                f"({push.at + push.duration:g} s) must be within the run: the path's "
                f"duration, its ramps and time_margin allow {allowed:g} s")
    CheckPushLoads(plan)
    push = builder.AddNamedSystem("tool_push", ToolPush(
        [(p.at, p.duration, p.force, p.frame) for p in pushes]))
    builder.Connect(chain.path_source.get_desired_path_output_port(),
                    push.GetInputPort("desired_path"))
    builder.Connect(chain.projector.get_sbar_c_output_port(), push.GetInputPort("sbar_c"))
    builder.Connect(push.get_F_E_W_output_port(), station.GetInputPort(PUSH_INPUT_PORT))
    return push


def ConnectControlChain(builder: DiagramBuilder, chain: ControlChain, station: Diagram,
                        pose_noise: PoseNoise | None) -> None:
    """The chain on the station's measurement (the pose through ``pose_noise``)."""
    X_WE_seen = station.GetOutputPort("X_WE_measured")
    if pose_noise is not None:
        builder.Connect(X_WE_seen, pose_noise.get_X_WE_input_port())
        X_WE_seen = pose_noise.get_X_WE_noisy_output_port()
    projector, controller, diff_ik = chain.projector, chain.controller, chain.diff_ik
    desired_path = chain.path_source.get_desired_path_output_port()
    builder.Connect(desired_path, projector.get_desired_path_input_port())
    builder.Connect(desired_path, controller.get_desired_path_input_port())
    builder.Connect(X_WE_seen, projector.get_X_WE_measured_input_port())
    builder.Connect(X_WE_seen, controller.get_X_WE_measured_input_port())
    builder.Connect(projector.get_sbar_c_output_port(), controller.get_sbar_c_input_port())
    builder.Connect(projector.get_p_DC_W_output_port(), controller.get_p_DC_W_input_port())
    builder.Connect(controller.get_V_WE_desired_output_port(),
                    diff_ik.get_V_WE_desired_input_port())
    builder.Connect(station.GetOutputPort("position_measured"),
                    diff_ik.get_position_measured_input_port())


def AddJointMove(builder: DiagramBuilder, plan: RunPlan):
    """The move to the start pose and the switch that hands over to the path (it looks
    at the hold with the chain, half a cycle after the station)."""
    num_joints = len(plan.q_start)
    move = builder.AddNamedSystem("joint_move", JointMoveSource(
        num_joints, period=plan.period, offset=0.5 * plan.period,
        velocity_limit=plan.move_limits.velocity,
        acceleration_limit=plan.move_limits.acceleration, fraction=1.0,
        brake_acceleration=plan.limits.acceleration,
        tcp_speed=plan.move_tcp_speed,
        tcp_speed_limit=plan.station.move_tcp_speed_cap))
    selector = builder.AddNamedSystem("command_selector",
                                      CommandSelector(num_joints, CommandSelector.MOVE))
    return move, selector


def ConnectJointMove(builder: DiagramBuilder, station: Diagram, move: JointMoveSource,
                     selector: CommandSelector, path_references: References) -> References:
    """The move from where the arm stands, and the selector between it and the path's
    ``path_references``; returns the selected references."""
    builder.Connect(station.GetOutputPort("position_measured"),
                    move.GetInputPort("position_measured"))
    builder.Connect(move.GetOutputPort("position"), selector.GetInputPort("move_position"))
    builder.Connect(move.GetOutputPort("velocity"), selector.GetInputPort("move_velocity"))
    builder.Connect(path_references.position, selector.GetInputPort("path_position"))
    builder.Connect(path_references.velocity, selector.GetInputPort("path_velocity"))
    return References(selector.GetOutputPort("position_reference"),
                      selector.GetOutputPort("velocity_reference"))


def AddArmStall(builder: DiagramBuilder, plan: RunPlan,
                chain: ControlChain) -> ArmStall | None:
    """With the scenario's stall, the system that holds the arm for a while (else None).
    The stall must start within the time the run is allowed (AllowedRunTime, which the
    stall lengthens by its own duration and ramp): one that would start after the run has
    ended would never happen, and is refused here, where the path is known."""
    scenario = plan.scenario
    disturbances = scenario.disturbances
    if disturbances.stall_at < 0:
        return None
    # As AddToolPush: without holds and the speed plan's duration, not known here.
    allowed = AllowedRunTime(scenario, plan.path.duration,
                             chain.controller.speed_profile.ramp_time,
                             approach_time=plan.approach_time)
    end = disturbances.stall_at + disturbances.stall_duration
    if end > allowed:
        raise ScenarioError(
            f"{ScenarioErrorPrefix(scenario)}disturbances.stall_at + stall_duration "
            f"({end:g} s) must be within the run: the path's duration, its ramps, "
            f"time_margin and the stall allow {allowed:g} s (the stall would never "
            "happen)")
    return builder.AddNamedSystem("arm_stall", ArmStall(
        len(plan.q_start), start=disturbances.stall_at,
        duration=disturbances.stall_duration, period=plan.period,
        offset=0.75 * plan.period))


def ConnectArmStall(builder: DiagramBuilder, arm_stall: ArmStall,
                    references: References) -> tuple[References, OutputPort]:
    """``references`` through the stall; returns them and the stall's hold."""
    builder.Connect(references.position, arm_stall.GetInputPort("position_command"))
    builder.Connect(references.velocity, arm_stall.GetInputPort("velocity_command"))
    return (References(arm_stall.GetOutputPort("position_reference"),
                       arm_stall.GetOutputPort("velocity_reference")),
            arm_stall.GetOutputPort("hold"))


def ConnectHold(builder: DiagramBuilder, hold: OutputPort, chain: ControlChain,
                move: JointMoveSource | None) -> None:
    """``hold`` (> 0.5: the arm is held) to everything whose commands must know."""
    builder.Connect(hold, chain.diff_ik.get_hold_input_port())
    if chain.controller.has_hold_input_port():
        builder.Connect(hold, chain.controller.get_hold_input_port())
    if move is not None:
        builder.Connect(hold, move.get_hold_input_port())


def ConnectStationCommand(builder: DiagramBuilder, station: Diagram, chain: ControlChain,
                          move: JointMoveSource | None) -> None:
    """The station's own command to the diff IK and the joint move, which take it while
    the station holds the arm (hold "follow_command")."""
    for kind in ("position", "velocity"):
        commanded = station.GetOutputPort(f"{kind}_commanded")
        builder.Connect(commanded, chain.diff_ik.GetInputPort(f"station_{kind}_command"))
        if move is not None:
            builder.Connect(commanded, move.GetInputPort(f"station_{kind}_command"))


def ConnectChainActivity(builder: DiagramBuilder, selector: CommandSelector,
                         chain: ControlChain) -> None:
    """The chain idles while the selector sends the move's references: its work then
    goes nowhere (it is started afresh at the path), and with the arm far from the
    path and moving fast every other projection was a global search, which put the
    PC's tick over its cycle (4.8 ms of CPU a 4 ms tick in a move from home). A
    controller of your own (MakeController) without an ``active`` input runs on."""
    active = selector.get_path_selected_output_port()
    builder.Connect(active, chain.projector.get_active_input_port())
    builder.Connect(active, chain.diff_ik.get_active_input_port())
    get_active = getattr(chain.controller, "get_active_input_port", None)
    if get_active is not None:
        builder.Connect(active, get_active())


def ConnectRecorder(builder: DiagramBuilder, recorder: RunRecorder, station: Diagram,
                    chain: ControlChain, commands: References) -> None:
    """The station's true measurement, every signal of the chain, and the ``commands``
    sent (the diff IK's, or the move's while the arm is brought to the start pose), to
    the recorder."""
    projector, controller, diff_ik = chain.projector, chain.controller, chain.diff_ik
    builder.Connect(station.GetOutputPort("X_WE_measured"),
                    recorder.get_X_WE_measured_input_port())
    for name, port in (
            ("q", station.GetOutputPort("position_measured")),
            ("v", station.GetOutputPort("velocity_measured")),
            ("limit_status", station.GetOutputPort("limit_status")),
            ("sbar_c", projector.get_sbar_c_output_port()),
            ("p_DC_W", projector.get_p_DC_W_output_port()),
            ("errors", controller.get_errors_output_port()),
            ("speed_command", controller.get_speed_command_output_port()),
            ("V_WE_desired", controller.get_V_WE_desired_output_port()),
            ("finished", controller.get_finished_output_port()),
            ("alpha", diff_ik.get_alpha_output_port()),
            ("ik_status", diff_ik.get_status_output_port()),
            ("q_command", commands.position),
            ("v_command", commands.velocity)):
        builder.Connect(port, recorder.get_signal_input_port(name))
