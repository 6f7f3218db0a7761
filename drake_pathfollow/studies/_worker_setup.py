"""The set-up of every worker process of the local cluster a study starts (a Dask
preload: ``dask_setup`` runs in the worker as it starts).

Ctrl-C at a terminal reaches every process of its foreground group, the workers too:
each then died printing its own KeyboardInterrupt traceback, tens of lines of them under
the client's one-line message. The client stops its workers itself when interrupted
(engine.RunStudy), so they ignore SIGINT.
"""

import signal
import threading


def dask_setup(worker) -> None:  # noqa: ARG001 — the signature Dask calls
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
