"""The signals that stop a run or a study: Ctrl-C, kill, the terminal or ssh session
going away (SIGHUP), Ctrl-\\ (SIGQUIT), and for a run on the robot Ctrl-Z (SIGTSTP). Each would otherwise end the process mid-cycle,
the robot's last correction still moving (a run) or the study's table stale (a sweep),
and nothing written. Here, below both the command line and the runs, so that each can
name them."""

import contextlib
import signal

STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP",
                                                       "SIGQUIT") if hasattr(signal, name))
# ... and for a run on the robot, Ctrl-Z (SIGTSTP) too: a PC suspended while it drives
# the arm leaves the controller running on at its last speed for its \CommTimeout (an
# independent robot side: joint 5 11.6 deg past the last command). A simulation may be
# suspended as any program.
ROBOT_STOP_SIGNALS = STOP_SIGNALS + tuple(
    getattr(signal, name) for name in ("SIGTSTP",) if hasattr(signal, name))
# Ignored for a run on the robot: a run in the background writing to its terminal (stty
# tostop) would be suspended by SIGTTOU as it says its next line, mid-path; SIGTTIN
# (a background read, or one sent) stops the process the same way (an independent robot
# side: the controller ran on 6.2 deg).
ROBOT_IGNORED_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGTTOU", "SIGTTIN") if hasattr(signal, name))


def Preparing(stop_requested, what: str):
    """The context a run prepares in (reads, plans, builds; nothing moves yet, and the
    output folder is as it was): with a ``stop_requested`` that can (cli.StopFlag's
    Interruptible), a stop signal there raises RunInterrupted at once, naming ``what``
    was going on, instead of waiting for the run's loop to look (a 10^5-point plan took
    29 s, and then cleared the folder for an empty run)."""
    interruptible = getattr(stop_requested, "Interruptible", None)
    return contextlib.nullcontext() if interruptible is None else interruptible(what)
