"""The signals that stop a run or a study: Ctrl-C, kill, the terminal or ssh session
going away (SIGHUP), Ctrl-\\ (SIGQUIT). Each would otherwise end the process mid-cycle,
the robot's last correction still moving (a run) or the study's table stale (a sweep),
and nothing written. Here, below both the command line and the runs, so that each can
name them."""

import signal

STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP",
                                                       "SIGQUIT") if hasattr(signal, name))
