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

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder

from drake_pathfollow.control.curvature_speed_limit import CurvatureSpeedLimit
from drake_pathfollow.control.joint_speed_limit import JointPathDerivatives, JointSpeedBound
from drake_pathfollow.models import GetRobotLimits, HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.egm.egm_station import EgmStationLimits
from drake_pathfollow.scenario import EgmStation, Scenario, SimEgmStation
from drake_pathfollow.scenario_path import MakeDesiredPath
from drake_pathfollow.start_pose import CheckPathReachable, SolveStartPositions
from drake_pathfollow.station.make_station import MakeStation
from drake_pathfollow.station.sim_egm_robot import (
    SetInitialPositions as SetStationInitialPositions)
from drake_pathfollow.systems.differential_ik import DifferentialIK
from drake_pathfollow.systems.disturbances import ArmStall, PoseNoise
from drake_pathfollow.systems.joint_move import (
    MOVE_FRACTION, CommandSelector, JointMoveSource)
from drake_pathfollow.systems.make_path_controller import MakePathController
from drake_pathfollow.systems.path_controller import PathController
from drake_pathfollow.systems.path_source import PathSource
from drake_pathfollow.systems.projector import Projector
from drake_pathfollow.systems.run_recorder import RunRecorder


# Spacing of the joint angles solved along the path for the joints' speed limit, m.
JOINT_LIMIT_SPACING = 1e-3


@dataclass
class PathFollowingDiagram:
    """The built diagram and handles on its parts."""

    diagram: Diagram
    scenario: Scenario
    path: DesiredPath
    station: Diagram
    path_source: PathSource
    projector: Projector
    # The converging-path controller or the baseline the scenario names.
    controller: PathController
    diff_ik: DifferentialIK
    recorder: RunRecorder
    # Joint angles the run starts from (tool at path start + start offset).
    q_start: np.ndarray
    # Joint angles along the path from the reachability check, (n, 6).
    q_along_path: np.ndarray
    # With joint_move: the move to the start pose and the switch to path following.
    joint_move: JointMoveSource | None = None
    selector: CommandSelector | None = None
    # Joint limits the chain plans with (the model's; on the EGM station with the speeds
    # capped at station.max_joint_speed), and those of the move to the start.
    limits: object = None
    move_limits: object = None
    # With scenario.disturbances: the systems that inject them (else None).
    pose_noise: PoseNoise | None = None
    arm_stall: ArmStall | None = None

    def SetInitialConditions(self, diagram_context) -> None:
        """Puts the arm at q_start at rest, with the commands agreeing with it."""
        SetStationInitialPositions(
            self.station, self.station.GetMyMutableContextFromRoot(diagram_context),
            self.q_start)
        self.diff_ik.SetInitialPositions(
            self.diff_ik.GetMyMutableContextFromRoot(diagram_context), self.q_start)
        if self.pose_noise is not None:
            X_WE = self.station.GetOutputPort("X_WE_measured").Eval(
                self.station.GetMyContextFromRoot(diagram_context))
            self.pose_noise.SetInitialPose(
                self.pose_noise.GetMyMutableContextFromRoot(diagram_context), X_WE)
        if self.arm_stall is not None:
            self.arm_stall.SetInitialPositions(
                self.arm_stall.GetMyMutableContextFromRoot(diagram_context), self.q_start)


def MoveLimits(limits, scenario: Scenario):
    """Joint speeds and accelerations of the move to the start pose: MOVE_FRACTION of
    the model's, and never above the station's speed cap (EgmStation.max_joint_speed,
    which RAPID's \\MaxSpeedDeviation must exceed)."""
    velocity = MOVE_FRACTION * np.asarray(limits.velocity, dtype=float)
    station = scenario.station
    if isinstance(station, EgmStation):
        velocity = np.minimum(velocity, station.max_joint_speed)
    return dataclasses.replace(
        limits, velocity=velocity,
        acceleration=MOVE_FRACTION * np.asarray(limits.acceleration, dtype=float))


def ControlPeriod(scenario: Scenario) -> float:
    """The EGM cycle the whole loop runs at."""
    return float(scenario.station.egm_period)


def BuildPathFollowingDiagram(scenario: Scenario, *, meshcat=None,
                              path: DesiredPath | None = None,
                              csv_filename: str | Path | None = None,
                              base_dir: str | Path | None = None,
                              check_reachable: bool = True,
                              joint_move: bool = False) -> PathFollowingDiagram:
    """Builds the closed loop for ``scenario``.

    Args:
        path: the desired path (default: the scenario's, see MakeDesiredPath).
        csv_filename: where the recorder streams its rows as the run goes.
        base_dir: folder relative file names in the scenario are taken from.
        check_reachable: solve the tool pose along the path first and fail early (with
            UnreachableError naming the point) if the arm cannot follow it. The joints'
            speed limit (controller.joint_speed_limit) solves it anyway, every 1 mm.
        joint_move: put a JointMoveSource and a CommandSelector in front of the station,
            to bring a real arm from wherever it is to the start pose first.
    """
    if path is None:
        path = MakeDesiredPath(scenario, base_dir=base_dir)
    period = ControlPeriod(scenario)
    control = scenario.controller

    # The controller's own model of the arm (no workpiece): diff IK and start-pose IK.
    controller_plant = MakeRobotPlant(scenario.robot, scenario.tool)
    frame_E = TcpFrame(controller_plant)
    # The robot is the model instance that owns the joints (the tool has none).
    robot_instance = controller_plant.GetJointByName("joint_1").model_instance()
    model_limits = GetRobotLimits(controller_plant, robot_instance)
    egm = isinstance(scenario.station, EgmStation)
    # On the real cell the joint speed cap (under RAPID's \MaxSpeedDeviation) is what
    # the chain plans with and the supervisor enforces.
    limits = EgmStationLimits(scenario) if egm else model_limits
    home = HomePositions(scenario.robot)

    # Where the run starts, and whether the path can be followed at all, before building.
    if scenario.initial_joints:
        q_start = np.asarray(scenario.initial_joints, dtype=float)
    else:
        q_start = SolveStartPositions(controller_plant, frame_E, path, scenario.start_offset,
                                      home, control.travel_axis_E, control.approach_axis_E)
    joint_limited = control.curvature_speed_limit and control.joint_speed_limit
    # The joints' speed limit needs q(s) densely (its second derivative); the reach check
    # alone, 24 points.
    samples = (max(24, int(np.ceil(path.length / JOINT_LIMIT_SPACING)) + 1)
               if joint_limited else 24)
    q_along_path = (CheckPathReachable(controller_plant, frame_E, path, q_start,
                                       control.travel_axis_E, control.approach_axis_E,
                                       num_samples=samples)
                    if check_reachable or joint_limited else np.zeros((0, len(q_start))))

    speed_limit = None
    if control.curvature_speed_limit:
        caps = []
        if joint_limited:
            sbar = np.linspace(0.0, path.duration, samples)
            dq_ds, d2q_ds2 = JointPathDerivatives(
                controller_plant, frame_E, path, sbar, q_along_path,
                control.travel_axis_E, control.approach_axis_E)
            caps.append((sbar, JointSpeedBound(dq_ds, d2q_ds2, limits.velocity,
                                               limits.acceleration)))
        speed_limit = CurvatureSpeedLimit(
            path, max_angular_speed=control.max_angular_speed,
            max_angular_acceleration=control.max_angular_acceleration,
            max_acceleration=control.max_acceleration, caps=caps)

    latency = control.latency_compensation
    if latency < 0:
        station_config = scenario.station
        latency = (station_config.delay + station_config.time_constant + period
                   if isinstance(station_config, SimEgmStation) else period)

    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario, meshcat=meshcat))
    path_source = builder.AddNamedSystem("path_source", PathSource(path))
    # The projector's hint and the controller's clock advance after the chain has run on
    # the measurement (1/2) and before the next one arrives: at 3/4 of the cycle; on
    # the EGM station before its supervisor makes the command (COMMAND_OFFSET), whose
    # update would otherwise invalidate the measurement and make the chain compute the
    # projection and the command a second time in the same cycle.
    bookkeeping = (0.55 if egm else 0.75) * period
    projector = builder.AddNamedSystem("projector",
                                       Projector(period=period, offset=bookkeeping))
    controller = builder.AddNamedSystem("controller", MakePathController(
        control, speed=path.speed, speed_limit=speed_limit, latency=latency,
        period=period, offset=bookkeeping))
    diff_ik = builder.AddNamedSystem("diff_ik", DifferentialIK(
        controller_plant, frame_E, limits, period=period, nominal_positions=q_start,
        offset=0.5 * period,
        # From rest the acceleration limits allow only a small α at first; it grows
        # tick by tick. Calling that "stuck" (and commanding zero) would never start.
        maximum_scaling_to_report_stuck=0.0,
        # The EGM supervisor brakes what it sent when it holds; the chain brakes the
        # same command by the same law. (A simulated stall stops the arm itself.)
        hold="brake" if egm else "follow_measurement",
        # The robot's clock: a tick that comes after skipped cycles integrates them.
        max_step_periods=(scenario.station.max_missed_cycles + 1) if egm else 1))
    limit_status_size = station.GetOutputPort("limit_status").size()
    recorder = builder.AddNamedSystem("recorder", RunRecorder(
        period=period, offset=0.5 * period, limit_status_size=limit_status_size,
        csv_filename=csv_filename))

    X_WE = station.GetOutputPort("X_WE_measured")
    # What the projector and the controller see: the measurement, or with measurement
    # noise a noisy copy (the recorder logs the true pose, which the metrics judge).
    disturbances = scenario.disturbances
    pose_noise = None
    X_WE_seen = X_WE
    if (disturbances.measurement_noise_position > 0
            or disturbances.measurement_noise_rotation > 0):
        pose_noise = builder.AddNamedSystem("pose_noise", PoseNoise(
            position_std=disturbances.measurement_noise_position,
            rotation_std=disturbances.measurement_noise_rotation, period=period,
            seed=disturbances.noise_seed,
            # After the station's measurement (t_k), before the chain (T/2).
            offset=0.25 * period))
        builder.Connect(X_WE, pose_noise.get_X_WE_input_port())
        X_WE_seen = pose_noise.get_X_WE_noisy_output_port()
    desired_path = path_source.get_desired_path_output_port()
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
    # Who learns that the station holds the arm: the diff IK (its commands follow the
    # arm), a controller that ramps its speed in again afterwards, and the joint move
    # (it re-plans from where the arm stands). Connected below to what holds it.
    held_by = [diff_ik.get_hold_input_port()]
    if controller.has_hold_input_port():
        held_by.append(controller.get_hold_input_port())
    move = selector = move_limits = None
    if joint_move:
        # It looks at the hold with the chain, half a cycle after the supervisor.
        move_limits = MoveLimits(model_limits, scenario)
        move = builder.AddNamedSystem("joint_move", JointMoveSource(
            len(q_start), period=period, offset=0.5 * period,
            velocity_limit=move_limits.velocity,
            acceleration_limit=move_limits.acceleration, fraction=1.0,
            brake_acceleration=limits.acceleration))
        selector = builder.AddNamedSystem("command_selector",
                                          CommandSelector(len(q_start), CommandSelector.MOVE))
        builder.Connect(station.GetOutputPort("position_measured"),
                        move.GetInputPort("position_measured"))
        held_by.append(move.get_hold_input_port())
        builder.Connect(move.GetOutputPort("position"), selector.GetInputPort("move_position"))
        builder.Connect(move.GetOutputPort("velocity"), selector.GetInputPort("move_velocity"))
        builder.Connect(diff_ik.get_position_command_output_port(),
                        selector.GetInputPort("path_position"))
        builder.Connect(diff_ik.get_velocity_command_output_port(),
                        selector.GetInputPort("path_velocity"))
        position_reference = selector.GetOutputPort("position_reference")
        velocity_reference = selector.GetOutputPort("velocity_reference")
    else:
        position_reference = diff_ik.get_position_command_output_port()
        velocity_reference = diff_ik.get_velocity_command_output_port()
    # 1 holding, 2 aborted: either way the commands follow the arm.
    hold = (station.GetOutputPort("supervisor_state")
            if station.HasOutputPort("supervisor_state") else None)
    arm_stall = None
    if disturbances.stall_at >= 0:
        arm_stall = builder.AddNamedSystem("arm_stall", ArmStall(
            len(q_start), start=disturbances.stall_at,
            duration=disturbances.stall_duration, period=period, offset=0.75 * period))
        builder.Connect(position_reference, arm_stall.GetInputPort("position_command"))
        builder.Connect(velocity_reference, arm_stall.GetInputPort("velocity_command"))
        hold = arm_stall.GetOutputPort("hold")
        position_reference = arm_stall.GetOutputPort("position_reference")
        velocity_reference = arm_stall.GetOutputPort("velocity_reference")
    if hold is not None:
        for port in held_by:
            builder.Connect(hold, port)
    builder.Connect(velocity_reference, station.GetInputPort("velocity_reference"))
    builder.Connect(position_reference, station.GetInputPort("position_reference"))

    signal = recorder.get_signal_input_port
    builder.Connect(X_WE, recorder.get_X_WE_measured_input_port())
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
            ("q_command", diff_ik.get_position_command_output_port()),
            ("v_command", diff_ik.get_velocity_command_output_port())):
        builder.Connect(port, signal(name))

    diagram = builder.Build()
    diagram.set_name("path_following")
    return PathFollowingDiagram(
        diagram=diagram, scenario=scenario, path=path, station=station,
        path_source=path_source, projector=projector, controller=controller,
        diff_ik=diff_ik, recorder=recorder, q_start=q_start, q_along_path=q_along_path,
        joint_move=move, selector=selector, limits=limits,
        move_limits=move_limits, pose_noise=pose_noise,
        arm_stall=arm_stall)

