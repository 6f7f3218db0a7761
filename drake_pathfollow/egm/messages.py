"""EGM messages <-> SI vectors: the only place where degrees and millimetres exist.

The messages are the protocol's own, from the compiled ``egm.proto`` that the
``abb-robot-client`` package ships (``abb_robot_client._egm_protobuf.egm_pb2``). Both the
PC side (EgmStatusReceiver, EgmCommandSender) and the simulated controller
(fake-controller) build and read them through these functions, so the two ends cannot
disagree on units or fields.
"""

from dataclasses import dataclass

import numpy as np
from abb_robot_client._egm_protobuf import egm_pb2

# Re-exported so callers need one import.
EgmRobot = egm_pb2.EgmRobot
EgmSensor = egm_pb2.EgmSensor


@dataclass(frozen=True)
class RobotStatus:
    """What one EgmRobot message says, in SI units."""

    seqno: int
    tm_ms: int  # sender's clock, ms
    position: np.ndarray  # feedback joints, rad
    p_WE: np.ndarray | None  # feedback TCP position, m (None if absent)
    quaternion_WE: np.ndarray | None  # feedback TCP orientation (w, x, y, z)
    motors_on: bool
    mci_running: bool  # EGM motion control is running (mciState RUNNING)
    rapid_running: bool  # the RAPID program is running
    convergence_met: bool
    utilization: float  # utilizationRate, percent (> 100: references ask too much)
    # The states as received (their enum names, "MOTORS_UNDEFINED" included), None when
    # the message does not report one (older RobotWare): then its flag above is true
    # and a stop by that state cannot be seen.
    motor_state: str | None = None
    mci_state: str | None = None
    rapid_exec_state: str | None = None
    # CollisionInfo.collsionTriggered (the protocol's spelling): the controller's
    # collision detection has triggered. False when the message does not carry it.
    collision: bool = False
    # The controller's own planned joints (EgmRobot.planned), rad: where its reference
    # holds the arm; None when absent, not one per joint, not finite or all exactly zero
    # (a sender that leaves them at their default says nothing of the arm).
    planned: np.ndarray | None = None


@dataclass(frozen=True)
class SensorCommand:
    """What one EgmSensor message commands, in SI units."""

    seqno: int
    tm_ms: int
    position: np.ndarray  # planned joints, rad
    velocity: np.ndarray  # speedRef joints, rad/s (zeros when none was sent)
    # Whether the message carried speedRef.joints. ABB accepts planned.joints alone (no
    # speed feed-forward, as abb-robot-client's EGM.send_to_robot sends it); then
    # ``velocity`` is zero and this is False.
    has_speed_reference: bool = True


def MakeEgmRobot(*, seqno: int, tm_ms: int, position, p_WE=None, quaternion_WE=None,
                 motors_on: bool = True, mci_running: bool = True,
                 rapid_running: bool = True, convergence_met: bool = False,
                 utilization: float = 0.0, collision: bool | None = None,
                 planned=None) -> EgmRobot:
    """An EgmRobot datagram as the controller sends it (joints in degrees, mm);
    ``collision`` None leaves CollisionInfo out (older RobotWare); ``planned`` (rad,
    None: left out) its planned joints."""
    message = EgmRobot()
    message.header.seqno = int(seqno)
    message.header.tm = int(tm_ms)
    message.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
    message.feedBack.joints.joints.extend(np.rad2deg(np.asarray(position, float)).tolist())
    if planned is not None:
        message.planned.joints.joints.extend(
            np.rad2deg(np.asarray(planned, float)).tolist())
    if p_WE is not None:
        pos = message.feedBack.cartesian.pos
        pos.x, pos.y, pos.z = (1000.0 * np.asarray(p_WE, float)).tolist()
    if quaternion_WE is not None:
        orient = message.feedBack.cartesian.orient
        orient.u0, orient.u1, orient.u2, orient.u3 = np.asarray(quaternion_WE, float).tolist()
    message.motorState.state = (egm_pb2.EgmMotorState.MOTORS_ON if motors_on
                                else egm_pb2.EgmMotorState.MOTORS_OFF)
    message.mciState.state = (egm_pb2.EgmMCIState.MCI_RUNNING if mci_running
                              else egm_pb2.EgmMCIState.MCI_STOPPED)
    message.rapidExecState.state = (egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
                                    if rapid_running
                                    else egm_pb2.EgmRapidCtrlExecState.RAPID_STOPPED)
    message.mciConvergenceMet = bool(convergence_met)
    message.utilizationRate = float(utilization)
    if collision is not None:
        message.CollisionInfo.collsionTriggered = bool(collision)
    return message


def PlannedJoints(message: EgmRobot, num_joints: int = 6) -> np.ndarray | None:
    """RobotStatus.planned of ``message``: its planned joints in rad, or None."""
    planned = list(message.planned.joints.joints)
    if len(planned) != num_joints:
        return None
    values = np.deg2rad(np.asarray(planned, dtype=float))
    if not np.all(np.isfinite(values)) or not np.any(values):
        return None
    return values


def ParseEgmRobot(message: EgmRobot, num_joints: int = 6, *,
                  check_finite: bool = True) -> RobotStatus:
    """The SI content of an EgmRobot; ValueError naming what is missing or malformed
    (with ``check_finite`` false, non-finite joints are passed on for a supervisor to
    judge and name)."""
    joints = list(message.feedBack.joints.joints)
    if len(joints) != num_joints:
        raise ValueError(f"EgmRobot seqno {message.header.seqno}: feedBack.joints has "
                         f"{len(joints)} values, expected {num_joints}")
    position = np.deg2rad(np.array(joints, dtype=float))
    if check_finite and not np.all(np.isfinite(position)):
        raise ValueError(f"EgmRobot seqno {message.header.seqno}: non-finite joint value")
    cartesian = message.feedBack.cartesian
    has_pose = message.feedBack.HasField("cartesian")
    p_WE = (np.array([cartesian.pos.x, cartesian.pos.y, cartesian.pos.z]) / 1000.0
            if has_pose else None)
    quaternion = (np.array([cartesian.orient.u0, cartesian.orient.u1, cartesian.orient.u2,
                            cartesian.orient.u3]) if has_pose else None)
    return RobotStatus(
        seqno=int(message.header.seqno), tm_ms=int(message.header.tm), position=position,
        p_WE=p_WE, quaternion_WE=quaternion,
        # A state the message does not report is not held against the robot (a
        # controller or simulation that leaves the field out): the supervisor's
        # following-error check still stops an arm that does not move.
        motors_on=(not message.HasField("motorState")
                   or message.motorState.state == egm_pb2.EgmMotorState.MOTORS_ON),
        mci_running=(not message.HasField("mciState")
                     or message.mciState.state == egm_pb2.EgmMCIState.MCI_RUNNING),
        rapid_running=(not message.HasField("rapidExecState")
                       or message.rapidExecState.state
                       == egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING),
        convergence_met=bool(message.mciConvergenceMet),
        utilization=float(message.utilizationRate),
        motor_state=_StateName(message, "motorState", egm_pb2.EgmMotorState.MotorStateType),
        mci_state=_StateName(message, "mciState", egm_pb2.EgmMCIState.MCIStateType),
        rapid_exec_state=_StateName(message, "rapidExecState",
                                    egm_pb2.EgmRapidCtrlExecState.RapidCtrlExecStateType),
        collision=CollisionTriggered(message), planned=PlannedJoints(message, num_joints))


def CollisionTriggered(message: EgmRobot) -> bool:
    """Whether ``message`` says the controller's collision detection has triggered
    (CollisionInfo.collsionTriggered; False when it does not carry CollisionInfo)."""
    return (message.HasField("CollisionInfo")
            and bool(message.CollisionInfo.collsionTriggered))


def _StateName(message: EgmRobot, field: str, enum) -> str | None:
    """The name of the state ``field`` of ``message`` (e.g. "MOTORS_ON"), None when
    the message leaves the field out."""
    if not message.HasField(field):
        return None
    state = getattr(message, field)
    if not state.HasField("state"):
        # A value egm.proto does not list (a newer controller's) is kept among the
        # unknown fields and reads as the enum's first, *_UNDEFINED: not what came.
        return "a value this PC's egm.proto does not know, or none"
    return enum.Name(state.state)


def MakeEgmSensor(*, seqno: int, tm_ms: int, position, velocity) -> EgmSensor:
    """An EgmSensor correction: planned joints (deg) and joint speed references (deg/s).

    ``velocity`` None sends the position alone (no speedRef), as the controller also
    accepts; it has no default so that leaving out the feed-forward is a choice."""
    message = EgmSensor()
    message.header.seqno = int(seqno)
    message.header.tm = int(tm_ms)
    message.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    message.planned.joints.joints.extend(np.rad2deg(np.asarray(position, float)).tolist())
    if velocity is not None:
        message.speedRef.joints.joints.extend(
            np.rad2deg(np.asarray(velocity, float)).tolist())
    return message


def ParseEgmSensor(message: EgmSensor, num_joints: int = 6) -> SensorCommand:
    """The SI content of an EgmSensor; ValueError naming what is missing or malformed.

    A missing or empty ``speedRef.joints`` is a position-only correction (zero speed
    feed-forward, ``has_speed_reference`` False); a speed reference with another count
    than the planned joints is malformed, not position-only."""
    seqno = message.header.seqno
    position = list(message.planned.joints.joints)
    velocity = list(message.speedRef.joints.joints)
    has_speed_reference = len(velocity) > 0
    if len(position) != num_joints or (has_speed_reference
                                       and len(velocity) != num_joints):
        raise ValueError(
            f"EgmSensor seqno {seqno}: planned.joints has {len(position)} "
            f"and speedRef.joints {len(velocity)} values, expected {num_joints} each "
            f"(or no speedRef)")
    position = np.deg2rad(np.array(position, dtype=float))
    velocity = (np.deg2rad(np.array(velocity, dtype=float)) if has_speed_reference
                else np.zeros(num_joints))
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
        raise ValueError(f"EgmSensor seqno {seqno}: non-finite reference")
    return SensorCommand(seqno=int(seqno), tm_ms=int(message.header.tm),
                         position=position, velocity=velocity,
                         has_speed_reference=has_speed_reference)
