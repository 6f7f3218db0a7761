"""Is the robot ready to move under EGM? ``CheckRobotReady`` and its reasons, and what
the robot's state fields say (``DescribeRobotReady``)."""

from drake_pathfollow.egm.messages import RobotStatus

__all__ = ["RobotNotReadyReasons", "RobotStatusNotReadyReasons", "DescribeRobotReady",
           "CheckRobotReady", "NO_MESSAGE_YET", "ROBOT_READY"]

# The robot's state fields: (RobotStatus flag, its state's name there, the EgmRobot
# field, the value that is running, what is not running, what a stop by it is).
_STATES = (
    ("motors_on", "motor_state", "motorState", "MOTORS_ON", "motors are off",
     "motors are not on", "the motors going off"),
    ("rapid_running", "rapid_exec_state", "rapidExecState", "RAPID_RUNNING",
     "the RAPID program is not running", "the RAPID program is not running",
     "the RAPID program stopping"),
    ("mci_running", "mci_state", "mciState", "MCI_RUNNING",
     "EGM motion is not running", "EGM motion is not running", "EGM motion stopping"),
)
# Why EGM motion does not run (mciState): its instruction is not active.
_MCI_CAUSE = "EGMRunJoint not active"
# The off values of each state (a value received that is neither running nor off,
# e.g. *_UNDEFINED, is named as received, not as off).
_OFF = {"motorState": "MOTORS_OFF", "rapidExecState": "RAPID_STOPPED",
        "mciState": "MCI_STOPPED"}

ROBOT_READY = "robot ready: motors on, EGM and RAPID running"
# A collision the controller reports: the arm was stopped against something, or is
# about to be; the PC must not push its command on into it.
COLLISION_REASON = ("the controller reports a collision (CollisionInfo.collsionTriggered): "
                    "its collision detection triggered")


def _Reason(field: str, off_text: str, not_running_text: str, running: str,
            received: str | None) -> str:
    """What keeps the robot from moving by state ``field``: the value ``received``
    named as it came (None: only the flag is known, not the value)."""
    cause = f": {_MCI_CAUSE}" if field == "mciState" else ""
    if received is None:
        return f"{off_text} ({field} not {running}{cause})"
    text = off_text if received == _OFF[field] else not_running_text
    return f"{text} ({field} {received}{cause})"


def RobotNotReadyReasons(*, motors_on: bool, rapid_running: bool, mci_running: bool,
                         motor_state: str | None = None,
                         rapid_exec_state: str | None = None,
                         mci_state: str | None = None,
                         collision: bool = False) -> list[str]:
    """What keeps a robot reporting these flags from moving under EGM (empty: ready).
    ``*_state``: the value received (RobotStatus's), named in the reason; without it
    the reason says only that the state was not the running one. ``collision``: the
    message reports a collision (RobotStatus.collision)."""
    flags = {"motors_on": motors_on, "rapid_running": rapid_running,
             "mci_running": mci_running}
    states = {"motor_state": motor_state, "rapid_exec_state": rapid_exec_state,
              "mci_state": mci_state}
    reasons = [_Reason(field, off_text, not_running_text, running, states[state])
               for flag, state, field, running, off_text, not_running_text, _ in _STATES
               if not flags[flag]]
    if collision:
        reasons.append(COLLISION_REASON)
    return reasons


def RobotStatusNotReadyReasons(status: RobotStatus) -> list[str]:
    """RobotNotReadyReasons of a message (``ParseEgmRobot``'s), naming the values
    received."""
    return RobotNotReadyReasons(
        motors_on=status.motors_on, rapid_running=status.rapid_running,
        mci_running=status.mci_running, motor_state=status.motor_state,
        rapid_exec_state=status.rapid_exec_state, mci_state=status.mci_state,
        collision=status.collision)


def DescribeRobotReady(status: RobotStatus) -> str:
    """The line that says a robot is ready (``status`` ready by CheckRobotReady): what
    it reported running, and which of motorState / mciState / rapidExecState it did not
    report (older RobotWare leaves them out): a stop by those the PC cannot see; only
    the supervisor's following-error and frozen-feedback checks stop the run then."""
    unreported = [(field, stop) for _, state, field, _, _, _, stop in _STATES
                  if getattr(status, state) is None]
    if not unreported:
        return ROBOT_READY
    running = [text for state, text in (("motor_state", "motors on"),
                                        ("mci_state", "EGM motion running"),
                                        ("rapid_exec_state", "RAPID running"))
               if getattr(status, state) is not None]
    fields = [field for field, _ in unreported]
    stops = [stop for _, stop in unreported]

    def Listed(items, conjunction):
        return (items[0] if len(items) == 1
                else ", ".join(items[:-1]) + f" {conjunction} " + items[-1])

    head = (f"robot ready: {', '.join(running)}; " if running
            else "robot ready by its feedback alone: ")
    return (f"{head}{Listed(fields, 'and')} not reported (older RobotWare?): the PC "
            f"cannot see {Listed(stops, 'or')} by {'it' if len(fields) == 1 else 'them'}; "
            "only the following-error and frozen-feedback checks stop the run then")


NO_MESSAGE_YET = ("no EgmRobot message received yet (is the RAPID program sending to "
                  "this PC's listen_host:listen_port?)")


def CheckRobotReady(status: RobotStatus | None) -> None:
    """Raises RuntimeError naming what is not ready: no message yet, motors off, the
    RAPID program stopped, or EGM motion (MCI) not running, with the values received.
    ``status`` is what :func:`drake_pathfollow.egm.messages.ParseEgmRobot` returns, or
    None."""
    if status is None:
        raise RuntimeError(f"robot not ready: {NO_MESSAGE_YET}")
    problems = RobotStatusNotReadyReasons(status)
    if problems:
        raise RuntimeError(f"robot not ready (EgmRobot seqno {status.seqno}): "
                           + "; ".join(problems))
