"""RunRecorder: samples every signal of the loop each control tick and streams it to CSV
as the run goes."""

import dataclasses
import errno
import os
import time
import weakref
from array import array
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from drake_pathfollow.analysis.run_log import SIGNALS, RunLog

# Signals that arrive on vector input ports of the same name (p_WE and R_WE come from
# the abstract X_WE_measured port, t from the context).
_VECTOR_INPUTS = [name for name in SIGNALS if name not in ("t", "p_WE", "R_WE")]

# What a row was recorded in (the ``phase`` column of log.csv and key of log.npz): the
# joint move to the start pose (``run``), then the path. The metrics are the path's.
PHASE_APPROACH = 0
PHASE_PATH = 1
# Bytes of formatted rows gathered before they are written to log.csv (besides every
# flush_period): the 64 kB the stream used to buffer.
_WRITE_SIZE = 1 << 16


@dataclasses.dataclass
class RecordedRunLog(RunLog):
    """A RunLog with each row's phase (PHASE_APPROACH or PHASE_PATH), which SaveNpz
    saves with it (RunLog.LoadNpz reads such a file and leaves the phase out)."""

    phase: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))


def CsvHeader(widths: dict[str, int]) -> list[str]:
    """Column names: a signal of width 1 keeps its name, wider ones get name_0, name_1..."""
    columns = []
    for name, width in widths.items():
        columns += [name] if width == 1 else [f"{name}_{i}" for i in range(width)]
    return columns


class RunRecorder(LeafSystem):
    """Records the loop's signals at every control tick.

    .. pydrake_system::

        name: RunRecorder
        input_ports:
        - X_WE_measured
        - q
        - v
        - sbar_c
        - p_DC_W
        - errors
        - speed_command
        - V_WE_desired
        - alpha
        - ik_status
        - q_command
        - v_command
        - limit_status
        - finished

    A periodic publish at the control period (at ``offset``, the control chain's tick)
    records one row: the measurement the station sampled at the start of the cycle and
    the projection and command computed on it (cached: recording costs no second
    computation). Drake runs a time's publish events before its discrete updates, so
    the diff IK's signals (alpha, ik_status, q_command, v_command) are those of its
    previous update, the commands the station is following at that time. (The builder
    connects q_command and v_command to the references sent: the move's while a real
    arm is first brought to the start pose, when the chain idles and its own signals
    are NaN or zero.)

    With a ``csv_filename``, rows are appended to that file as the run goes and written
    every ``flush_period`` wall seconds (or 64 kB), so an interrupted run keeps what it
    logged. Each row also has its phase (:meth:`SetPhase`), the CSV's last column.

    A log that cannot be written never decides what the arm does: a write that fails
    (OSError: a full disk, an I/O error) does not leave the tick. The file is cut back
    to its last whole row and closed, the rows go on being recorded in memory (log.npz
    is made of them), :attr:`write_error` says what failed, and ``on_write_error`` (a
    callable taking that line; :meth:`SetOnWriteError`) is called once, so that the
    run can stop as for a signal.
    """

    def __init__(self, *, period: float, offset: float, limit_status_size: int,
                 csv_filename: str | Path | None = None, flush_period: float = 0.5,
                 on_write_error=None):
        super().__init__()
        self._widths = {name: SIGNALS[name][0] for name in SIGNALS}
        self._widths["limit_status"] = limit_status_size
        self._X_WE_port = self.DeclareAbstractInputPort(
            "X_WE_measured", AbstractValue.Make(RigidTransform()))
        self._ports = {name: self.DeclareVectorInputPort(name, self._widths[name])
                       for name in _VECTOR_INPUTS}
        # What each block of a row comes from, in the row's order: a port, or the name
        # of a signal read off the context or the pose.
        self._sources = [self._ports.get(name, name) for name in self._widths]
        # One row of the CSV, formatted at once (%.9g: 9 significant digits, as the
        # columns have always been written).
        self._csv_row_format = ",".join(["%.9g"] * sum(self._widths.values())) + ",%d\n"
        self._row_width = sum(self._widths.values())
        # The rows end to end as doubles: 8 bytes a value. (A list of rows of Python
        # floats took ~2.3 kB a row, 0.6 MB/s of a real-time run at 4 ms.)
        self._data = array("d")
        # Wall clock (time.monotonic) of each row: in a real-time run, the cycle times.
        self._wall_times = array("d")
        # log.csv: the file's descriptor (None: no file, or no more writes), the rows
        # formatted since the last write and their length, the bytes of whole rows in
        # the file, and why it stopped (one line; None while it streams).
        self._csv_filename = None if csv_filename is None else Path(csv_filename)
        self._csv_fd = None
        self._csv_close = None
        self._pending = []
        self._pending_size = 0
        self._csv_size = 0
        self._write_error = None
        self._csv_removed = False
        self._on_write_error = on_write_error
        # Off while a real arm is first brought to the start pose (the log is the path's).
        self._recording = True
        self._phase = PHASE_PATH
        # Index of the first row of the path phase (None: none yet); rows before it
        # are the approach's.
        self._first_path_row = None
        self._flush_period = flush_period
        self._last_flush = time.monotonic()
        if csv_filename is not None:
            # Unbuffered: the recorder writes whole rows itself, so that a write that
            # fails (a full disk) is cut back to the last whole row it put there.
            self._csv_fd = os.open(
                csv_filename, os.O_WRONLY | os.O_CREAT | os.O_TRUNC
                | getattr(os, "O_CLOEXEC", 0), 0o666)
            # A recorder dropped without Close does not keep the file open.
            self._csv_close = weakref.finalize(self, os.close, self._csv_fd)
            self._Queue(",".join(CsvHeader(self._widths) + ["phase"]) + "\n")
        self.DeclarePeriodicPublishEvent(period, offset, self._Record)
        # ForcedPublish records a row on demand (e.g. the state a run ended in).
        self.DeclareForcedPublishEvent(self._Record)

    def get_X_WE_measured_input_port(self):
        return self._X_WE_port

    def get_signal_input_port(self, name: str):
        return self._ports[name]

    def wall_times(self) -> np.ndarray:
        """time.monotonic() at each recorded row, s."""
        return np.array(self._wall_times)

    def num_rows(self, phase: int | None = PHASE_PATH) -> int:
        """Rows recorded in ``phase`` (None: all)."""
        start, stop = self._RowRange(phase)
        return stop - start

    def first_time(self) -> float:
        """Simulated time of the first row of the path, s."""
        return float(self._data[self._RowRange(PHASE_PATH)[0] * self._row_width])

    def SetRecording(self, recording: bool) -> None:
        """Pauses (False) or resumes (True) recording."""
        self._recording = bool(recording)

    def SetPhase(self, phase: int) -> None:
        """What the next rows are: PHASE_APPROACH, then PHASE_PATH (for good)."""
        if phase not in (PHASE_APPROACH, PHASE_PATH) or (
                phase == PHASE_APPROACH and self._first_path_row is not None):
            raise ValueError(f"RunRecorder: phase {phase} cannot follow the path's rows")
        self._phase = phase

    def _RowRange(self, phase: int | None) -> tuple[int, int]:
        """[start, stop) of the rows of ``phase`` (None: all)."""
        rows = len(self._data) // self._row_width
        first = rows if self._first_path_row is None else self._first_path_row
        if phase is None:
            return 0, rows
        return (first, rows) if phase == PHASE_PATH else (0, first)

    def _Record(self, context):
        if not self._recording:
            return
        # The pose by reference (Eval would copy it).
        X_WE = self._X_WE_port.EvalAbstract(context).get_value()
        # One flat list of floats per row (numpy's concatenate of sixteen small arrays
        # cost more than the reads).
        row = []
        for source in self._sources:
            if not isinstance(source, str):
                row += source.Eval(context).tolist()
            elif source == "t":
                row.append(context.get_time())
            elif source == "p_WE":
                row += X_WE.translation().tolist()
            else:
                row += X_WE.rotation().matrix().ravel().tolist()
        if self._phase == PHASE_PATH and self._first_path_row is None:
            self._first_path_row = len(self._data) // self._row_width
        self._data.extend(row)
        self._wall_times.append(time.monotonic())
        if self._csv_fd is not None:
            self._Queue(self._csv_row_format % (*row, self._phase))
            now = time.monotonic()
            if (self._pending_size >= _WRITE_SIZE
                    or now - self._last_flush > self._flush_period):
                self._WritePending()
                self._last_flush = now

    @property
    def csv_filename(self) -> Path | None:
        """Where the rows are streamed (None: nowhere)."""
        return self._csv_filename

    @property
    def write_error(self) -> str | None:
        """None while log.csv streams (or without one); once a write to it failed, the
        line saying so (the file, the error, the time): the rows are then only kept in
        memory, for log.npz."""
        return self._write_error

    @property
    def csv_removed(self) -> bool:
        """Whether log.csv was found removed (unlinked) when the stream was closed:
        what was written went to a file no folder holds."""
        return self._csv_removed

    def SetOnWriteError(self, on_write_error) -> None:
        """Sets the callable (taking the write_error line) called once, inside the tick,
        when log.csv cannot be written; e.g. the EGM loop's RequestStop, so that the run
        brings the arm to rest as for a signal. None: none."""
        self._on_write_error = on_write_error

    def _Queue(self, line: str) -> None:
        self._pending.append(line)
        self._pending_size += len(line)

    def _WritePending(self) -> None:
        """Writes the rows formatted since the last write. A failure (OSError: a full
        disk, an I/O error) never leaves this method: it ends the stream (_StopStream)."""
        data = "".join(self._pending).encode("ascii")
        self._pending, self._pending_size = [], 0
        view, written = memoryview(data), 0
        try:
            while written < len(data):
                count = os.write(self._csv_fd, view[written:])
                if count <= 0:
                    raise OSError(errno.EIO, "the write wrote nothing")
                written += count
        except OSError as e:
            # A short write before the error may end inside a row: cut back to the last
            # whole row, so that the file reads as a CSV up to where it stops.
            self._StopStream(e, self._csv_size + data.rfind(b"\n", 0, written) + 1)
            return
        self._csv_size += len(data)

    def _StopStream(self, error: OSError, whole_size: int) -> None:
        """Ends the CSV stream after ``error``: the file cut to its ``whole_size`` bytes
        of whole rows and closed, the failure said once (write_error, on_write_error).
        The recorder goes on recording in memory."""
        try:
            os.ftruncate(self._csv_fd, whole_size)
        except OSError:
            pass  # the file then ends inside a row; what it holds is still the run's
        self._CloseFile()
        rows = len(self._data) // self._row_width
        t = self._data[(rows - 1) * self._row_width] if rows else 0.0
        self._write_error = (
            f"{self._csv_filename}: cannot write ({error.strerror or error}) at "
            f"t = {t:.3f} s; it ends on its last whole row there, and the rows go on "
            "being kept in memory for log.npz")
        if self._on_write_error is not None:
            try:
                self._on_write_error(self._write_error)
            except Exception as e:  # noqa: BLE001 — a tick must not break on it
                self._write_error += f" (its on_write_error failed: {e})"

    def _CloseFile(self) -> None:
        fd, self._csv_fd = self._csv_fd, None
        self._csv_close.detach()
        try:
            os.close(fd)
        except OSError:
            pass  # nothing is buffered here: every byte was written, or said lost

    def Close(self) -> None:
        """Writes the rows not yet written and closes the CSV stream (safe to call
        twice). Never raises for the file: a write that fails is write_error, and a file
        removed while it was written is csv_removed."""
        if self._csv_fd is None:
            return
        if self._pending:
            self._WritePending()
        if self._csv_fd is None:
            return
        try:
            self._csv_removed = os.fstat(self._csv_fd).st_nlink == 0
        except OSError:
            self._csv_removed = False
        self._CloseFile()

    def MakeRunLog(self, *, simulated_s: float, wall_s: float, travel_axis_E,
                   approach_axis_E, tick_compute_s=(),
                   phase: int | None = PHASE_PATH) -> RecordedRunLog:
        """The rows recorded so far in ``phase`` (default the path's, which the metrics
        are of; None: all) as a :class:`RecordedRunLog`."""
        start, stop = self._RowRange(phase)
        w = self._row_width
        data = np.array(self._data[start * w:stop * w], dtype=float).reshape(-1, w)
        columns, offset = {}, 0
        for name, width in self._widths.items():
            block = data[:, offset:offset + width]
            columns[name] = block[:, 0] if width == 1 and name != "limit_status" else block
            offset += width
        K = data.shape[0]
        phases = np.full(K, PHASE_PATH if phase is None else phase, dtype=float)
        if phase is None:
            phases[:self.num_rows(PHASE_APPROACH)] = PHASE_APPROACH
        return RecordedRunLog(
            t=columns["t"], q=columns["q"], v=columns["v"], p_WE=columns["p_WE"],
            R_WE=columns["R_WE"].reshape(K, 3, 3), sbar_c=columns["sbar_c"],
            p_DC_W=columns["p_DC_W"], errors=columns["errors"],
            speed_command=columns["speed_command"], V_WE_desired=columns["V_WE_desired"],
            alpha=columns["alpha"], ik_status=columns["ik_status"],
            q_command=columns["q_command"], v_command=columns["v_command"],
            limit_status=columns["limit_status"], finished=columns["finished"],
            tick_compute_s=np.asarray(tick_compute_s, dtype=float), simulated_s=simulated_s,
            wall_s=wall_s, travel_axis_E=np.asarray(travel_axis_E, dtype=float),
            approach_axis_E=np.asarray(approach_axis_E, dtype=float), phase=phases)
