"""Output that never blocks the thread driving the robot.

A run's lines (its progress, what it says, Python's warnings) go to stdout and stderr,
and a write there blocks when nobody reads: a terminal paused with Ctrl-S, ``| less``
left on its first page, an ssh session whose link stalls. The EGM loop prints from the
thread that answers the robot, so such a write froze it with the last answer moving: an
independent robot side saw the arm run on 2.97 deg at 3 deg/s (18 deg with a 6 s
\\CommTimeout) while the PC's stdout was not read, and the PC said afterwards that it had
brought the arm to rest.

:func:`UnblockedOutput` puts a queue in front of both streams for as long as a run
lasts: a write appends to it and returns at once; a writer thread empties it into the
real stream, and only that thread waits for a reader. A queue that grows beyond
``MAX_QUEUED`` writes drops the newest and says how many at the end. A stream that is
closed (``sys.stdout`` None: started with ``>&-``) takes the lines and discards them.
"""

import collections
import contextlib
import os
import sys
import threading
import time

# Writes held for a stream nobody reads, at most: at a few lines a second, an hour of a
# run's output.
MAX_QUEUED = 20_000
# How long the end of a run still waits for a reader once a stop signal came, s.
GIVE_UP_WAIT = 2.0


class QueuedStream:
    """A text stream whose write() queues ``text`` for a writer thread (never waits for
    the reader of ``target``); ``target`` None: the text is discarded."""

    def __init__(self, target, max_queued: int = MAX_QUEUED):
        self.target = target
        self.dropped = 0
        self._queue = collections.deque()
        self._max_queued = max_queued
        self._ready = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._Write, name="unblocked-output",
                                        daemon=True)
        self._thread.start()

    # The text-stream interface print(), warnings and traceback use.
    def write(self, text: str) -> int:
        if self.target is None or not text:
            return len(text)
        with self._ready:
            if len(self._queue) >= self._max_queued:
                self.dropped += 1
            else:
                self._queue.append(text)
                self._ready.notify()
        return len(text)

    def flush(self) -> None:
        """Returns at once: the writer thread flushes after each write it makes."""

    def isatty(self) -> bool:
        return bool(self.target is not None and self.target.isatty())

    @property
    def encoding(self) -> str:
        return getattr(self.target, "encoding", None) or "utf-8"

    def Close(self, give_up=None) -> bool:
        """Waits until every queued write has reached the stream (the run is over:
        waiting for a reader is harmless now), then ends the writer thread; True then.
        ``give_up`` (a callable, e.g. the run's stop flag): once it is true, waits
        GIVE_UP_WAIT more and returns False with the writes still queued: a stop signal
        must end a finished run whose terminal is paused (an independent robot side:
        SIGINT and SIGTERM went unheeded until the reader came back)."""
        with self._ready:
            self._closing = True
            self._ready.notify()
        asked = None
        while True:
            self._thread.join(timeout=0.1)
            if not self._thread.is_alive():
                return True
            if asked is None and give_up is not None and give_up():
                asked = time.monotonic()
            if asked is not None and time.monotonic() - asked > GIVE_UP_WAIT:
                return False

    def _Write(self) -> None:
        while True:
            with self._ready:
                while not self._queue and not self._closing:
                    self._ready.wait()
                if not self._queue:
                    return
                text = self._queue.popleft()
            try:
                self.target.write(text)
                self.target.flush()
            except (OSError, ValueError):
                # A reader gone (a closed pipe) takes nothing more; the run goes on.
                with self._ready:
                    self.dropped += 1 + len(self._queue)
                    self._queue.clear()
                    self.target = None
                return


@contextlib.contextmanager
def UnblockedOutput(stop_requested=None):
    """Within it, sys.stdout and sys.stderr are QueuedStreams in front of the real ones
    (or of none, when one is closed); on leaving, everything queued is written, the
    real streams are put back, and a line on stderr says how many writes were dropped
    when a queue overflowed or its reader went away. ``stop_requested`` (the run's stop
    flag: a signal number or None): a signal while the queued writes still wait for a
    reader ends the process there, exit 128 + the signal, the run's files written and
    its arm at rest (at interpreter exit the same writes would block again)."""
    real = sys.stdout, sys.stderr
    queued = QueuedStream(real[0]), QueuedStream(real[1])
    sys.stdout, sys.stderr = queued
    try:
        yield queued
    finally:
        closed = all([stream.Close(stop_requested) for stream in queued])
        if not closed:
            signal_number = stop_requested()
            os._exit(128 + int(signal_number) if isinstance(signal_number, int) else 1)
        sys.stdout, sys.stderr = real
        dropped = sum(stream.dropped for stream in queued)
        if dropped and real[1] is not None:
            print(f"warning: {dropped} writes of the run's output were dropped: stdout or "
                  "stderr was not read for that long, or its reader went away",
                  file=real[1], flush=True)
