"""``MakeEgmStation``: the real ABB controller over EGM, with the simulated station's ports.

Inside (system names in quotes)::

    "egm_tick_source" ─ egm_robot ─► "egm_status_receiver" ─ position_reported ─┐
          │ (set by the driving loop)       └─ motors, RAPID, MCI flags ─────────┤
          │                                    ("robot_running_flags")           ▼
          └───────── tick ──────────────────────────────────────────► "egm_supervisor"
    position_reference, velocity_reference ──────────────────────────────────►  │
                      position_measured (accepted) ◄──────────────────────────── ┤
    egm_sensor ◄─ "egm_command_sender" ◄─ position_command, velocity_command ◄───┘
    X_WE_measured ◄─ "tcp_pose" (FK of position_measured on our model)
    limit_status, robot_ready, robot_status_text ◄─ "egm_station_status"

The station does no I/O and keeps no clock: :class:`~drake_pathfollow.egm.driven_loop.
EgmDrivenLoop` receives each EgmRobot, pushes it into the tick source, advances the
diagram to the robot's time and sends ``egm_sensor``. Within one robot cycle T: at
t_k the receiver records the message and the supervisor judges it; at t_k + T/2 the
control chain runs on it; at t_k + ``COMMAND_OFFSET`` T the supervisor makes the command
and the loop sends it. The robot uses it on its next cycle: the one-cycle transport
delay the simulated station models.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Multiplexer

from drake_pathfollow.egm.readiness import NO_MESSAGE_YET, RobotNotReadyReasons
from drake_pathfollow.egm.supervisor import (
    COMMAND_OFFSET, ROBOT_RUNNING_FLAGS, EgmSupervisor)
from drake_pathfollow.egm.tick_source import EgmTickSource
from drake_pathfollow.egm.translators import EgmCommandSender, EgmStatusReceiver
from drake_pathfollow.models import ArmLimits, HomePositions, MakeRobotPlant
from drake_pathfollow.scenario import EgmStation, Scenario
from drake_pathfollow.station.egm_settings import SupervisorSettingsFromScenario
from drake_pathfollow.station.sim_egm_robot import TcpPoseFromPositions

__all__ = ["MakeEgmStation", "EgmStationStatus", "LIMIT_STATUS_SIZE",
           "SetEgmStationInitialPositions"]

# Layout of the EGM station's ``limit_status`` (all 0 while everything is fine, so the
# metrics' limit_events counts the cycles where something was not):
# the supervisor state (SupervisorState: 0 ok, 1 holding, 2 stopped), ...
LIMIT_STATUS_SUPERVISOR = 0
# ... utilizationRate above 100 % (the references ask more than the robot can do), ...
LIMIT_STATUS_UTILIZATION = 1
# ... motors off, EGM motion (MCI) not running, RAPID program not running (1.0 also
# before the first message, whose defaults are flags 0).
LIMIT_STATUS_MOTORS_OFF = 2
LIMIT_STATUS_MCI_STOPPED = 3
LIMIT_STATUS_RAPID_STOPPED = 4
LIMIT_STATUS_SIZE = 5


class EgmStationStatus(LeafSystem):
    """The EGM station's ``limit_status`` and ``robot_ready``.

    .. pydrake_system::

        name: EgmStationStatus
        input_ports:
        - supervisor_state
        - utilization
        - motors_on
        - mci_running
        - rapid_running
        - has_message
        output_ports:
        - limit_status
        - robot_ready
        - robot_status_text

    ``limit_status`` (``LIMIT_STATUS_SIZE``, layout ``LIMIT_STATUS_*``);
    ``robot_ready`` is 1.0 once a message has come (the receiver's ``seqno`` input is
    then valid: see ``has_message``) that says motors on, RAPID running and EGM motion
    running, else 0.0;
    ``robot_status_text`` (abstract str) says what is not ready ("" when ready).
    """

    def __init__(self):
        super().__init__()
        self._inputs = {name: self.DeclareVectorInputPort(name, 1) for name in (
            "supervisor_state", "utilization", "motors_on", "mci_running",
            "rapid_running", "has_message")}
        self.DeclareVectorOutputPort("limit_status", LIMIT_STATUS_SIZE,
                                     self._CalcLimitStatus)
        self.DeclareVectorOutputPort("robot_ready", 1, self._CalcRobotReady)
        self.DeclareAbstractOutputPort("robot_status_text", lambda: AbstractValue.Make(""),
                                       self._CalcRobotStatusText)

    def _Value(self, context, name) -> float:
        return float(self._inputs[name].Eval(context)[0])

    def _CalcLimitStatus(self, context, output):
        status = np.zeros(LIMIT_STATUS_SIZE)
        status[LIMIT_STATUS_SUPERVISOR] = self._Value(context, "supervisor_state")
        status[LIMIT_STATUS_UTILIZATION] = float(self._Value(context, "utilization") > 100)
        status[LIMIT_STATUS_MOTORS_OFF] = float(self._Value(context, "motors_on") < 0.5)
        status[LIMIT_STATUS_MCI_STOPPED] = float(self._Value(context, "mci_running") < 0.5)
        status[LIMIT_STATUS_RAPID_STOPPED] = float(
            self._Value(context, "rapid_running") < 0.5)
        output.SetFromVector(status)

    def _NotReadyReasons(self, context) -> list[str]:
        if self._Value(context, "has_message") < 0.5:
            return [NO_MESSAGE_YET]
        return RobotNotReadyReasons(
            motors_on=self._Value(context, "motors_on") > 0.5,
            rapid_running=self._Value(context, "rapid_running") > 0.5,
            mci_running=self._Value(context, "mci_running") > 0.5)

    def _CalcRobotReady(self, context, output):
        output.SetAtIndex(0, 0.0 if self._NotReadyReasons(context) else 1.0)

    def _CalcRobotStatusText(self, context, output):
        output.set_value("; ".join(self._NotReadyReasons(context)))


def MakeEgmStation(scenario: Scenario, plant: MultibodyPlant | None = None) -> Diagram:
    """The station of an ``EgmStation`` scenario, named ``station``; ``plant`` is the
    robot-and-tool plant (MakeRobotPlant) when the caller has built it already.

    Ports: inputs ``position_reference`` (6, rad), ``velocity_reference`` (6, rad/s);
    outputs ``position_measured`` (6, rad: the last reading the supervisor accepted),
    ``velocity_measured`` (6, rad/s, differenced robot feedback, see
    EgmStatusReceiver), ``X_WE_measured`` (RigidTransform, FK of position_measured on
    the scenario's robot and tool), ``limit_status`` (``LIMIT_STATUS_*``), and beyond the
    simulated station's: ``egm_sensor`` (the EgmSensor the loop sends this cycle),
    ``supervisor_state`` (SupervisorState: > 0.5 the arm is held), ``robot_ready``
    (1.0 or 0.0) and ``robot_status_text`` (str: what is not ready, "" when ready).

    Before the first message the measurement and the command are
    ``scenario.initial_joints`` (home when empty); put them where the arm stands with
    :func:`SetEgmStationInitialPositions`.
    """
    config = scenario.station
    if not isinstance(config, EgmStation):
        raise ValueError(f"station: MakeEgmStation needs an EgmStation, got "
                         f"{type(config).__name__}")
    initial_positions = (np.asarray(scenario.initial_joints, dtype=float)
                         if scenario.initial_joints else HomePositions(scenario.robot))
    period = config.egm_period
    builder = DiagramBuilder()
    source = builder.AddNamedSystem("egm_tick_source", EgmTickSource())
    receiver = builder.AddNamedSystem("egm_status_receiver", EgmStatusReceiver(
        initial_positions, period=period))
    if plant is None:
        plant = MakeRobotPlant(scenario.robot, scenario.tool)
    supervisor = builder.AddNamedSystem("egm_supervisor", EgmSupervisor(
        SupervisorSettingsFromScenario(config),
        ArmLimits(plant),
        initial_positions, command_offset=COMMAND_OFFSET * period))
    sender = builder.AddNamedSystem("egm_command_sender",
                                    EgmCommandSender(period=period))
    tcp_pose = builder.AddNamedSystem("tcp_pose", TcpPoseFromPositions(plant))
    status = builder.AddNamedSystem("egm_station_status", EgmStationStatus())

    builder.Connect(source.get_egm_robot_output_port(),
                    receiver.get_egm_robot_input_port())
    builder.Connect(source.get_tick_output_port(), supervisor.GetInputPort("tick"))
    builder.Connect(receiver.get_position_measured_output_port(),
                    supervisor.GetInputPort("position_reported"))
    builder.Connect(receiver.GetOutputPort("planned_reported"),
                    supervisor.GetInputPort("planned_reported"))
    # The supervisor stops the run when a running robot says it no longer is.
    flags = builder.AddNamedSystem("robot_running_flags",
                                   Multiplexer([1] * len(ROBOT_RUNNING_FLAGS)))
    for i, name in enumerate(ROBOT_RUNNING_FLAGS):
        builder.Connect(receiver.GetOutputPort(name), flags.get_input_port(i))
    builder.Connect(flags.get_output_port(0), supervisor.GetInputPort("robot_running"))
    for name in ("position_reference", "velocity_reference"):
        builder.ExportInput(supervisor.GetInputPort(name), name)
    builder.Connect(supervisor.GetOutputPort("position_command"),
                    sender.get_position_reference_input_port())
    builder.Connect(supervisor.GetOutputPort("velocity_command"),
                    sender.get_velocity_reference_input_port())
    position_measured = supervisor.GetOutputPort("position_measured")
    builder.Connect(position_measured, tcp_pose.GetInputPort("position"))
    builder.Connect(supervisor.get_state_output_port(),
                    status.GetInputPort("supervisor_state"))
    builder.Connect(receiver.GetOutputPort("has_message"),
                    status.GetInputPort("has_message"))
    for name in ("utilization", "motors_on", "mci_running", "rapid_running"):
        builder.Connect(receiver.GetOutputPort(name), status.GetInputPort(name))

    builder.ExportOutput(position_measured, "position_measured")
    builder.ExportOutput(receiver.get_velocity_measured_output_port(), "velocity_measured")
    builder.ExportOutput(tcp_pose.GetOutputPort("X_WE"), "X_WE_measured")
    builder.ExportOutput(status.GetOutputPort("limit_status"), "limit_status")
    builder.ExportOutput(sender.get_egm_sensor_output_port(), "egm_sensor")
    builder.ExportOutput(supervisor.get_state_output_port(), "supervisor_state")
    # What the robot is sent, for the chain to hold with (StationProfile.hold
    # "follow_command": the supervisor may re-anchor it where the arm stands).
    builder.ExportOutput(supervisor.GetOutputPort("position_command"), "position_commanded")
    builder.ExportOutput(supervisor.GetOutputPort("velocity_command"), "velocity_commanded")
    builder.ExportOutput(status.GetOutputPort("robot_ready"), "robot_ready")
    builder.ExportOutput(status.GetOutputPort("robot_status_text"), "robot_status_text")
    diagram = builder.Build()
    diagram.set_name("station")
    return diagram


def SetEgmStationInitialPositions(station: Diagram, root_context, q) -> None:
    """The measurement and the command before the first message, rad: call it with the
    position of the robot's first message, before Simulator.Initialize, so everything
    initialised from ``position_measured`` starts where the arm stands."""
    for name in ("egm_status_receiver", "egm_supervisor"):
        system = station.GetSubsystemByName(name)
        system.SetInitialPositions(system.GetMyMutableContextFromRoot(root_context), q)
