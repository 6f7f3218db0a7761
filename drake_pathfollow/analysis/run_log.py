"""The record of one run: every signal of the control loop, sampled at each control tick.

A :class:`RunLog` is what :mod:`drake_pathfollow.analysis` turns into metrics and figures
and what ``simulate`` saves as ``log.npz`` and ``log.csv``. Arrays share their first axis
(K samples, one per control tick); SI units, frames in monogram notation.
"""

import contextlib
import dataclasses
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# What a file being written is called until it is complete (AtomicOutput): hidden, and
# recognisably this tool's, so that a run killed while writing leaves nothing that
# carries an output's name (runs.output_folder.PrepareOutputFolder clears these too).
TEMPORARY_PREFIX = ".drake-pathfollow-partial-"


@contextlib.contextmanager
def AtomicOutput(filename: str | Path):
    """Yields a temporary path in ``filename``'s folder to write the file at; once the
    block ends without an exception, the file is synced and renamed to ``filename``
    (os.replace, atomic on one file system). On an exception the temporary file is
    removed and the exception goes on: a full disk or a kill leaves either the whole
    file or none under its name, never a torn one."""
    filename = Path(filename)
    handle, temporary = tempfile.mkstemp(dir=filename.parent,
                                         prefix=f"{TEMPORARY_PREFIX}{filename.name}.")
    os.close(handle)
    temporary = Path(temporary)
    try:
        yield temporary
        # Synced first: a rename that reaches the disk before the data would leave an
        # empty file under the output's name after a power cut.
        with open(temporary, "rb+") as file:
            os.fsync(file.fileno())
        # mkstemp makes it 0600; the outputs have always had the umask's mode.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        os.replace(temporary, filename)
    except BaseException:
        with contextlib.suppress(OSError):
            temporary.unlink()
        raise

# The per-sample fields, their widths, and what they mean. The CSV columns and the npz
# keys are these names (vectors as name_0, name_1, ...).
SIGNALS = {
    "t": (1, "simulated time, s"),
    "q": (6, "measured joint positions, rad"),
    "v": (6, "measured joint velocities, rad/s"),
    "p_WE": (3, "measured TCP position in W, m"),
    "R_WE": (9, "measured TCP orientation in W, row-major 3x3"),
    "sbar_c": (1, "foot point parameter s̄_c of the projection, s"),
    "p_DC_W": (3, "tool position minus its foot point, in W, m"),
    "errors": (5, "controller errors e1, e2 (rad), cross-track (m), roll, direction (rad)"),
    "speed_command": (1, "commanded tool speed, m/s"),
    "V_WE_desired": (6, "commanded TCP twist [ω; v] in W"),
    "alpha": (1, "differential IK speed scaling (1 = none)"),
    "ik_status": (1, "differential IK status code"),
    "q_command": (6, "joint position reference sent to the station, rad"),
    "v_command": (6, "joint speed reference sent to the station, rad/s"),
    "limit_status": (None, "station's joint-limit flags (width set by the station)"),
    "finished": (1, "1 once the controller has stopped at the path end"),
}


@dataclass
class RunLog:
    """All signals of a run, plus what the run knew about itself."""

    t: np.ndarray  # (K,)
    q: np.ndarray  # (K, 6)
    v: np.ndarray  # (K, 6)
    p_WE: np.ndarray  # (K, 3)
    R_WE: np.ndarray  # (K, 3, 3)
    sbar_c: np.ndarray  # (K,)
    p_DC_W: np.ndarray  # (K, 3)
    errors: np.ndarray  # (K, 5)
    speed_command: np.ndarray  # (K,)
    V_WE_desired: np.ndarray  # (K, 6)
    alpha: np.ndarray  # (K,)
    ik_status: np.ndarray  # (K,)
    q_command: np.ndarray  # (K, 6)
    v_command: np.ndarray  # (K, 6)
    limit_status: np.ndarray  # (K, n)
    finished: np.ndarray  # (K,)
    # Wall time of each control tick's projection + controller + diff IK, s (may be
    # shorter than K: ticks whose outputs were served from cache are not counted).
    tick_compute_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # Simulated seconds and the wall seconds they took.
    simulated_s: float = 0.0
    wall_s: float = 0.0
    # Unit vectors in E of the travel and approach axes the controller used.
    travel_axis_E: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    approach_axis_E: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))

    @property
    def travel_axis_W(self) -> np.ndarray:
        """Measured travel axis R_WE a_E at each sample, (K, 3)."""
        return self.R_WE @ self.travel_axis_E

    def SaveNpz(self, filename: str | Path) -> None:
        """Writes every field to ``filename`` (compressed npz), whole or not at all
        (AtomicOutput); OSError (naming the file) when it cannot be written."""
        filename = Path(filename)
        if filename.suffix != ".npz":
            filename = filename.with_name(filename.name + ".npz")  # as numpy names it
        arrays = {f.name: np.asarray(getattr(self, f.name))
                  for f in dataclasses.fields(self)}
        try:
            with AtomicOutput(filename) as temporary, open(temporary, "wb") as file:
                np.savez_compressed(file, **arrays)
        except OSError as e:
            # The temporary's name is no use to the user: the file's is.
            raise OSError(e.errno, e.strerror, str(filename)) from e

    @staticmethod
    def LoadNpz(filename: str | Path) -> "RunLog":
        with np.load(filename) as data:
            values = {}
            for f in dataclasses.fields(RunLog):
                value = data[f.name]
                values[f.name] = float(value) if value.ndim == 0 else value
        return RunLog(**values)
