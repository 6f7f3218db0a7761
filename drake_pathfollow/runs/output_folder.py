"""A run's output folder: checked before any work, locked while a run writes there, and
cleared of an earlier run's outputs only once motion is about to start."""

import os
import shutil
import tempfile
from pathlib import Path

from drake_pathfollow.analysis.figures import FIGURE_NAMES
from drake_pathfollow.analysis.run_log import TEMPORARY_PREFIX
from drake_pathfollow.scenario import Scenario, ScenarioPointsFile

# Every file a run writes into its output folder (simulate and run): what
# PendingOutputs.Clear removes as a new run starts, so that none of an earlier run's is
# left beside the new one's. Nothing else in the folder is touched.
OUTPUT_FILES = ("metrics.json", "log.npz", "log.csv", "meshcat.html", *FIGURE_NAMES)


def CheckOutputFolder(out: str | Path, *, name: str = "output folder",
                      inputs=()) -> None:
    """Checks, before any work and without changing anything, that ``out`` can take a
    run's outputs: a folder (or one that can be created: its nearest existing parent a
    folder) where files can be written, with no folder at an output's name and none of
    ``inputs`` ((what, path) pairs: the points file, the scenario file) at one: the run
    would overwrite it (new-user QA: ``--points log.csv --out .`` replaced the scan with
    the run's log). Raises ValueError naming ``name`` (e.g. "--out") and the folder when
    it cannot be used."""
    if str(out).strip() == "":
        raise ValueError(f"{name} is empty: name the folder for the outputs (e.g. out/run)")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{name} {out}: exists and is not a folder")
    existing = out
    while not (existing.exists() or existing.is_symlink()):
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{name} {out}: cannot create the folder ({existing} is not a "
                         "folder)")
    try:
        # A write, not os.access: root passes os.access on a read-only mount. (A probe
        # removed at once: the folder is left as it was.)
        with tempfile.NamedTemporaryFile(dir=existing, prefix=".drake-pathfollow-probe-"):
            pass
    except OSError as e:
        what = "write there" if existing == out else "create the folder"
        raise ValueError(f"{name} {out}: cannot {what} ({e.strerror})") from None
    if existing == out:
        for filename in OUTPUT_FILES:
            target = out / filename
            if target.is_dir() and not target.is_symlink():
                raise ValueError(f"{name} {out}: {filename} there is a folder, not an "
                                 "output of this tool; move it away or choose another "
                                 "--out")
            for what, path in inputs:
                if path is not None and target.exists() and Path(path).exists() and (
                        os.path.samefile(target, path)):
                    raise ValueError(
                        f"{name} {out}: {filename} there is the run's {what} ({path}), "
                        "which the run would overwrite: choose another --out, or rename "
                        "the file")


def RunInputs(scenario: Scenario, base_dir=None, path=None) -> list:
    """The files a run reads that an output could overwrite, as CheckOutputFolder's
    ``inputs``: the points file of a file-sourced path (none when ``path`` is given)."""
    if path is not None:
        return []
    return [("points file", ScenarioPointsFile(scenario, base_dir))]


# Where PendingOutputs keeps an earlier run's log.csv while a new run is made ready.
_PREVIOUS_LOG_CSV = f"{TEMPORARY_PREFIX}previous.log.csv"


class PendingOutputs:
    """The output folder of a run that may still be refused before it moves (the
    scenario, the points file, the plan, the robot's connection): the earlier run's
    outputs are kept until :meth:`Clear`, called once motion is about to start.

    Made (CheckOutputFolder's checks, then the folder created if need be) before the
    loop is built: the recorder then opens a new log.csv, so the earlier run's log.csv
    is first set aside (renamed to a temporary name in the folder). :meth:`Restore`
    (also on leaving a ``with`` block without Clear) puts the folder back as it was:
    the earlier log.csv back in place (or the new, empty one removed when there was
    none), and the folder removed again if it was made here and is empty. A process
    killed in between leaves the earlier log.csv at the temporary name, which the next
    run's Clear removes with the other leftovers.

    A run about to start calls Clear (the earlier outputs removed, their names
    returned); one refused calls Restore (``with`` does it on an exception)."""

    def __init__(self, out: str | Path, *, name: str = "output folder"):
        self.out = Path(out)
        self.name = name
        self._done = False
        CheckOutputFolder(self.out, name=name)
        # The folders made here, deepest first (removed again by Restore when empty).
        self._created = []
        missing = self.out
        while not (missing.exists() or missing.is_symlink()):
            self._created.append(missing)
            missing = missing.parent
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ValueError(f"{name} {self.out}: cannot create the folder "
                             f"({e.strerror})") from None
        self._lock = _LockFolder(self.out, name)
        log_csv = self.out / "log.csv"
        self._set_aside = None
        if log_csv.is_symlink() or log_csv.exists():
            aside = self.out / _PREVIOUS_LOG_CSV
            try:
                os.replace(log_csv, aside)
            except OSError as e:
                raise ValueError(f"{name} {self.out}: cannot move the earlier run's "
                                 f"log.csv aside ({e.strerror})") from None
            self._set_aside = aside

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        if not self._done:
            self.Restore()

    def Clear(self) -> list[str]:
        """Motion is about to start: removes the OUTPUT_FILES an earlier run left (the
        log.csv set aside included; not the new run's log.csv) and the partial files of
        a killed run, nothing else. Returns the names removed (OUTPUT_FILES's order,
        then the leftovers); raises ValueError naming the file that cannot be removed.
        Once Clear or Restore has been called, it does nothing (returns [])."""
        if self._done:
            return []
        self._done = True
        removed = []
        for filename in OUTPUT_FILES:
            if filename == "log.csv":
                if self._set_aside is not None:
                    _Remove(self._set_aside, self.name, self.out, "log.csv")
                    removed.append(filename)
                continue
            target = self.out / filename
            if not (target.is_symlink() or target.exists()):
                continue
            _Remove(target, self.name, self.out, filename)
            removed.append(filename)
        removed += _RemoveLeftovers(self.out, self.name)
        return removed

    def Restore(self) -> None:
        """The run was refused before it moved: the folder as it was (never raises).
        Once Clear or Restore has been called, it does nothing."""
        if self._done:
            return
        self._done = True
        log_csv = self.out / "log.csv"
        try:
            if self._set_aside is not None:
                os.replace(self._set_aside, log_csv)
            elif log_csv.is_file() and not log_csv.is_symlink():
                # The new run's: its header at most.
                log_csv.unlink()
        except OSError:
            pass
        for folder in self._created:
            try:
                folder.rmdir()
            except OSError:
                break


# A run holds its output folder locked (flock on the folder itself, no file left
# behind) while it may write there: a second run into the same --out removed the
# first's log.csv mid-run and overwrote all it had written, neither saying a word (a
# new user's hands). The lock goes with the process, however it ends.
def _LockFolder(out: Path, name: str):
    """The open, locked descriptor of ``out`` (kept open while the run may write);
    ValueError when another run holds it. Where locks are not supported (another OS, a
    file system without them), None: the run goes on unlocked."""
    try:
        import fcntl
    except ImportError:
        return None
    try:
        descriptor = os.open(out, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(descriptor)
        raise ValueError(f"{name} {out}: another run is writing there (simulate or run "
                         "into the same folder): wait for it to end, or give another "
                         "--out") from None
    except OSError:
        os.close(descriptor)
        return None
    return _HeldLock(descriptor)


class _HeldLock:
    """An open descriptor whose lock lasts as long as this object."""

    def __init__(self, descriptor: int):
        self._descriptor = descriptor

    def __del__(self):
        try:
            os.close(self._descriptor)
        except OSError:
            pass


def _Remove(target: Path, name: str, out: Path, filename: str) -> None:
    if target.is_dir() and not target.is_symlink():
        raise ValueError(f"{name} {out}: {filename} there is a folder, not an output "
                         "of this tool; move it away or choose another --out")
    try:
        target.unlink()
    except OSError as e:
        raise ValueError(f"{name} {out}: cannot remove the earlier run's {filename} "
                         f"({e.strerror})") from None


def _RemoveLeftovers(out: Path, name: str) -> list[str]:
    # What a run killed while writing its outputs left at temporary names (AtomicOutput,
    # the figures' folder): this tool's by their prefix, and never a whole output.
    removed = []
    for leftover in sorted(out.glob(f"{TEMPORARY_PREFIX}*")):
        try:
            if leftover.is_dir() and not leftover.is_symlink():
                shutil.rmtree(leftover)
            else:
                leftover.unlink()
        except OSError as e:
            raise ValueError(f"{name} {out}: cannot remove the partial file {leftover.name} "
                             f"an earlier run left ({e.strerror})") from None
        removed.append(leftover.name)
    return removed


def PrepareOutputFolder(out: str | Path, *, name: str = "output folder") -> list[str]:
    """Makes ``out`` ready for a run's outputs at once: creates it, checks that files can
    be written there, and removes the OUTPUT_FILES an earlier run left (and nothing
    else). Returns the names removed; raises ValueError naming ``name`` (e.g. "--out")
    and the folder when it cannot be used.

    This clears the folder before anything is known to run: a run that may still be
    refused (inputs, plan, connection) keeps the earlier outputs with PendingOutputs,
    and clears them (PendingOutputs.Clear) only once motion is about to start."""
    return PendingOutputs(out, name=name).Clear()
