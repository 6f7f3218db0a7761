"""One study case in a process of its own, forked from the worker's.

pydrake 1.51's Python ``LeafSystem`` subclasses with ports or events are never freed:
the callbacks Drake keeps in C++ hold the Python system in a cycle the garbage collector
cannot see (RobotLocomotion/drake#23930, #24162). Every diagram built in a process stays
in it, about 10 MB a run of this package's diagram, and a worker running a long study
grew without bound (a new user's hands: 349 to 536 MB over 21 cases, 50 GB at 10 000).
A forked child runs the case and exits, and the memory goes with it; the fork is
copy-on-write, so the worker's imported pydrake costs it nothing (milliseconds a case
against the seconds a case takes). A case that crashes its process (a segfault) is a
failed case, not a lost worker.
"""

import os
import pickle
import signal
import traceback
from typing import Any, Callable

__all__ = ["CanFork", "RunInChild"]


def CanFork() -> bool:
    """Whether cases can run in forked children here (POSIX)."""
    return hasattr(os, "fork")


def RunInChild(function: Callable, *args) -> tuple[Any, str | None]:
    """(``function(*args)``, None) computed in a forked child, or (None, what went
    wrong): what it raised, with its traceback, a result that cannot be pickled, or how
    the child ended when it died without a result."""
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: compute, send, and leave at once
        status = 0
        try:
            os.close(read_fd)
            try:
                payload = (function(*args), None)
            except BaseException as e:  # noqa: BLE001 — sent to the parent as the error
                payload = (None, f"{type(e).__name__}: {e}\n{traceback.format_exc()}")
            try:
                data = pickle.dumps(payload)
            except Exception as e:  # noqa: BLE001
                data = pickle.dumps((None, f"the case's result cannot be pickled: "
                                           f"{type(e).__name__}: {e}"))
            with os.fdopen(write_fd, "wb") as pipe:
                pipe.write(data)
        except BaseException:  # noqa: BLE001 — never return into the worker's code
            status = 1
        finally:
            # No atexit handlers, no flushing of the worker's buffers twice.
            os._exit(status)
    os.close(write_fd)
    with os.fdopen(read_fd, "rb") as pipe:
        data = pipe.read()
    _, status = os.waitpid(pid, 0)
    if data:
        try:
            return pickle.loads(data)
        except Exception as e:  # noqa: BLE001
            return None, f"the case's result could not be read: {type(e).__name__}: {e}"
    return None, f"the case's process ended without a result ({_Ended(status)})"


def _Ended(status: int) -> str:
    if os.WIFSIGNALED(status):
        number = os.WTERMSIG(status)
        try:
            name = signal.Signals(number).name
        except ValueError:
            name = str(number)
        return f"killed by {name}"
    return f"exit code {os.WEXITSTATUS(status)}"
