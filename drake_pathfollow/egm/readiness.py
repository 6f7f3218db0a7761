"""Is the robot ready to move under EGM? ``CheckRobotReady`` and its reasons."""

from drake_pathfollow.egm.messages import RobotStatus

__all__ = ["RobotNotReadyReasons", "CheckRobotReady", "NO_MESSAGE_YET"]


def RobotNotReadyReasons(*, motors_on: bool, rapid_running: bool,
                         mci_running: bool) -> list[str]:
    """What keeps a robot reporting these flags from moving under EGM (empty: ready)."""
    problems = []
    if not motors_on:
        problems.append("motors are off (motorState MOTORS_OFF)")
    if not rapid_running:
        problems.append("the RAPID program is not running (rapidExecState "
                        "RAPID_STOPPED)")
    if not mci_running:
        problems.append("EGM motion is not running (mciState not MCI_RUNNING: "
                        "EGMRunJoint not active)")
    return problems


NO_MESSAGE_YET = ("no EgmRobot message received yet (is the RAPID program sending to "
                  "this PC's listen_host:listen_port?)")


def CheckRobotReady(status: RobotStatus | None) -> None:
    """Raises RuntimeError naming what is not ready: no message yet, motors off, the
    RAPID program stopped, or EGM motion (MCI) not running. ``status`` is what
    :func:`drake_pathfollow.egm.messages.ParseEgmRobot` returns, or None."""
    if status is None:
        raise RuntimeError(f"robot not ready: {NO_MESSAGE_YET}")
    problems = RobotNotReadyReasons(motors_on=status.motors_on,
                                    rapid_running=status.rapid_running,
                                    mci_running=status.mci_running)
    if problems:
        raise RuntimeError(f"robot not ready (EgmRobot seqno {status.seqno}): "
                           + "; ".join(problems))
