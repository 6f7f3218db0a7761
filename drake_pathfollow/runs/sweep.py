"""A study: one base scenario simulated with some fields swept, on Dask (the ``sweep``
command).

``drake-pathfollow sweep SPEC.yaml [--out DIR] [--scheduler ADDR] [--workers N] [--fresh]
[--max-cases N] [--worker-wait S]``
(or ``python -m drake_pathfollow.runs.sweep ...``) reads the spec
(:mod:`drake_pathfollow.studies.spec`), simulates every case on a local cluster or on the
cluster at ``--scheduler`` (:mod:`drake_pathfollow.studies.engine`), and writes into the
study folder ``cases/<case_id>.json`` (as each case finishes; a study run again loads
them), ``study.csv``, ``study.md``, ``study.json`` and ``study_<field>.png``
(:mod:`drake_pathfollow.studies.table`). ``--fresh`` first moves the earlier results
(``cases/`` and the tables) into ``replaced-<time>/`` there.
"""

import argparse
import hashlib
import json
import math
import signal
import sys
import tempfile
import warnings
from pathlib import Path

from drake_pathfollow.runs.stop_signals import STOP_SIGNALS
from drake_pathfollow.studies.spec import (
    MAX_CASES, LoadStudySpec, ScenarioCase, SpecError, StudySpec)

_PROGRAM = "drake-pathfollow sweep"


def RunScenarioCase(case: ScenarioCase) -> dict:
    """The run of one case in a worker: ``{"metrics": ..., "error": None, "warnings":
    [...]}``, or for a run that stopped early its metrics so far and the error text.
    Anything else raised is the engine's to record.

    The run's warnings are kept in the result, each once and naming the client's files
    (not the worker's copies of them), instead of printed by the worker as Python's raw
    UserWarning lines: the client has said those of the spec's checks already."""
    # Here, not at the top: the CLI builds its parser from this module, and the
    # simulation stack (pydrake's systems, matplotlib) is for the workers.
    from drake_pathfollow.runs.simulate import SimulateScenario, SimulationError

    # The bytes the case id was made from, not whatever the file holds now.
    case.CheckInputFiles()
    scenario = case.LoadScenario()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result = SimulateScenario(scenario, base_dir=case.base_dir, save_figures=False)
            outcome = {"metrics": result.metrics, "error": None}
        except SimulationError as e:
            outcome = {"metrics": e.metrics or {}, "error": str(e)}
    said = []
    for warning in caught:
        text = case.NamingOriginals(str(warning.message))
        if text not in said:
            said.append(text)
    outcome["warnings"] = said
    return outcome


def DefaultOutDir(spec_file: Path) -> Path:
    return Path("out") / "sweep" / Path(spec_file).stem


class SweepInterrupted(KeyboardInterrupt):
    """A sweep interrupted (Ctrl-C, or SIGTERM, SIGHUP, SIGQUIT) after the table of the
    cases finished so far was written: ``records`` (in the order of the study's cases),
    ``files`` written, ``signal_number`` the signal that stopped it, ``replaced`` the
    folder a fresh run moved the earlier results into (None: none)."""

    def __init__(self, records: list[dict], files: list[Path],
                 signal_number: int = signal.SIGINT, replaced: Path | None = None):
        super().__init__()
        self.records = records
        self.files = files
        self.signal_number = signal_number
        self.replaced = replaced


class Signalled(KeyboardInterrupt):
    """SIGTERM, SIGHUP or SIGQUIT, raised as Ctrl-C is so that a sweep stops the same way
    (its table written from the finished cases); ``signal_number`` for the exit code."""

    def __init__(self, signal_number: int):
        super().__init__()
        self.signal_number = signal_number


class _SignalHandlers:
    """While inside: ``_Handle`` handles the signals ``_Signals()`` names, the handlers
    before put back on the way out. Only in the main thread (elsewhere, nothing)."""

    def __init__(self):
        self._previous = {}

    def _Signals(self):
        raise NotImplementedError

    def _Handle(self, signal_number, frame):
        raise NotImplementedError

    def __enter__(self):
        import threading

        if threading.current_thread() is threading.main_thread():
            for signal_number in self._Signals():
                self._previous[signal_number] = signal.signal(signal_number, self._Handle)
        return self

    def __exit__(self, *exc_info):
        for signal_number, handler in self._previous.items():
            signal.signal(signal_number, handler)


class _StopSignals(_SignalHandlers):
    """While the command runs: the signals that stop ``simulate`` (STOP_SIGNALS, but
    SIGINT, which raises KeyboardInterrupt already) raise :class:`Signalled`."""

    def _Signals(self):
        return [number for number in STOP_SIGNALS if number != signal.SIGINT]

    def _Handle(self, signal_number, frame):
        raise Signalled(signal_number)


class _SignalsHeld(_SignalHandlers):
    """While a few files move: the stop signals (STOP_SIGNALS) that have a Python handler
    wait, and the first that came reaches its handler once the block is done (raising
    there as it would have)."""

    def __init__(self):
        super().__init__()
        self._caught = []

    def _Signals(self):
        return [number for number in STOP_SIGNALS if callable(signal.getsignal(number))]

    def _Handle(self, signal_number, frame):
        self._caught.append(signal_number)

    def __exit__(self, *exc_info):
        super().__exit__(*exc_info)
        if self._caught and exc_info[0] is None:
            self._previous[self._caught[0]](self._caught[0], None)


def StudyTableFiles(out_dir: Path) -> list[Path]:
    """The files of a study folder that show its results (_WriteTable's): study.csv,
    study.md, study.json and the study_<field>.png there."""
    out_dir = Path(out_dir)
    return ([out_dir / name for name in ("study.csv", "study.md", "study.json")]
            + sorted(out_dir.glob("study_*.png")))


def RunSweep(study: StudySpec, out_dir: str | Path, *, scheduler=None,
             workers: int | None = None, fresh: bool = False, progress=True,
             fingerprint: str | None = None, worker_wait: float | None = None):
    """Runs a loaded study and writes its table and figures; returns the StudyResult
    and the files written. ``fingerprint``, ``worker_wait``: see engine.RunStudy.

    ``fresh``: the earlier results (cases/ and the table, StudyTableFiles) are moved
    into ``replaced-<time>/`` first (engine.SetAsideRecords; ``result.replaced``), so
    that neither the next run nor the user takes them for this run's.

    Raises:
        SweepInterrupted: on KeyboardInterrupt, once the table of the cases finished
            so far (run or loaded) is written.
        engine.NoWorkers: the cluster without workers for ``worker_wait`` s, once that
            table is written (its ``files``; ``replaced`` as above).
    """
    from drake_pathfollow.studies.engine import CaseId, NoWorkers, RunStudy, SetAsideRecords

    out_dir = Path(out_dir)
    finished = {}
    replaced = None
    try:
        if fresh:
            # Whole or not at all: stopped between the moves, the old tables would stay
            # beside the fresh run's (or its empty) cases/ as if they were its.
            with _SignalsHeld():
                replaced = SetAsideRecords(out_dir, also=StudyTableFiles(out_dir))
        # A fresh run's records were just set aside with its tables (cases/ is empty):
        # RunStudy's own fresh would only look again.
        result = RunStudy(study.cases, RunScenarioCase, out_dir, scheduler=scheduler,
                          workers=workers, progress=progress, fresh=False,
                          fingerprint=fingerprint, worker_wait=worker_wait,
                          on_record=lambda record: finished.setdefault(record["case_id"],
                                                                       record))
    except KeyboardInterrupt as e:
        records = [finished[i] for i in map(CaseId, study.cases) if i in finished]
        files = _WriteTable(study, out_dir, records) if records else []
        raise SweepInterrupted(records, files, getattr(e, "signal_number", signal.SIGINT),
                               replaced) from None
    except NoWorkers as e:
        e.files = _WriteTable(study, out_dir, e.records) if e.records else []
        e.replaced = replaced
        raise
    result.replaced = replaced
    return result, _WriteTable(study, out_dir, result.records)


def _WriteTable(study: StudySpec, out_dir: Path, records: list[dict]) -> list[Path]:
    from drake_pathfollow.studies.table import SaveStudyFigures, WriteStudyTable

    done = "" if len(records) == len(study.cases) else (
        f" (interrupted: {len(records)} of them finished)")
    header = [f"Study `{study.filename}`: {len(study.cases)} cases{done} over "
              + (", ".join(f"`{name}`" for name in study.swept_fields) or "nothing")
              + ". Lengths in mm, speeds in mm/s, angles in mrad (swept fields as given); "
              "study.csv and study.json hold the SI values of metrics.json."]
    files = WriteStudyTable(out_dir, records, study.swept_fields, name=study.name,
                            header_lines=header)
    files += SaveStudyFigures(out_dir, records, study.swept_fields)
    # A figure of a field this study no longer sweeps (or no longer draws) would sit
    # beside the new table as if it were of it.
    for figure in sorted(out_dir.glob("study_*.png")):
        if figure not in files:
            figure.unlink(missing_ok=True)
    return files


STAMP = "study_spec.json"


def SpecStamp(spec_file: Path) -> dict:
    """What a study folder records of the spec whose study it holds: the spec's path,
    its name and the SHA-256 of its bytes."""
    spec_file = Path(spec_file)
    try:
        digest = hashlib.sha256(spec_file.read_bytes()).hexdigest()
    except OSError:
        digest = None
    return {"spec": str(spec_file.resolve()), "sha256": digest}


def _ReadStamp(path: Path) -> tuple[dict | None, str | None]:
    """(the stamp in a study folder, None when there is none or it is unreadable; what
    makes it unreadable, in a line, None when it is not)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None, None
    except OSError as e:
        return None, e.strerror or type(e).__name__
    except UnicodeDecodeError as e:
        return None, f"not UTF-8 text: {e}"
    try:
        held = json.loads(text)
    except ValueError as e:
        return None, f"not JSON: {e}"
    specs = held.get("specs", []) if isinstance(held, dict) else None
    if not isinstance(specs, list) or not (specs or held.get("spec")):
        return None, "not a study stamp: it names no spec"
    return held, None


def _OtherRecords(out: Path, study: StudySpec) -> list[str]:
    """The case records in ``out/cases`` that are of none of the study's cases (by their
    file's name, the case id a run loads them by)."""
    from drake_pathfollow.studies.engine import CaseId

    ids = {CaseId(case) for case in study.cases}
    return sorted(p.name for p in (out / "cases").glob("*.json")
                  if not p.name.startswith(".") and p.stem not in ids)


def CheckStudyOwner(out: Path, study: StudySpec, spec_file: Path, *,
                    fresh: bool = False) -> str | None:
    """ValueError naming ``--out`` when it holds the study of another spec (another path
    than every one that ran it there, and other bytes than the last one's: a spec edited
    in place, or copied, is the same study, and so is the original edited after its copy
    ran); else stamps the folder with this spec, adding its path to those that ran it.

    A stamp that cannot be read says nothing of whose study the folder holds: it is
    rewritten for this spec when nothing there can be taken for this study's but its own
    (every case record is of one of its cases, or ``fresh``: the results there are set
    aside), the line returned saying so; else ValueError naming the file, what is wrong
    with it and the way out (``--fresh``)."""
    stamp = {**SpecStamp(spec_file), "name": study.name}
    path = out / STAMP
    held, unreadable = _ReadStamp(path)
    specs = []
    note = None
    if unreadable is not None:
        what = f"--out {out}: {path} is unreadable ({unreadable})"
        other = [] if fresh else _OtherRecords(out, study)
        if other:
            records = "a case record" if len(other) == 1 else f"{len(other)} case records"
            raise ValueError(f"{what}, and its cases/ holds {records} of no case of "
                             f"{stamp['spec']} (e.g. {other[0]}): run with --fresh to "
                             "set the results there aside and start again, or choose "
                             "another --out")
        why = ("--fresh sets the results there aside" if fresh else
               "every case record there is of one of its cases")
        note = f"{what}; rewritten for {stamp['spec']} ({why})"
    elif held is not None:
        specs = [str(p) for p in held.get("specs", [])] or [str(held["spec"])]
        same = stamp["spec"] in specs or (
            held.get("sha256") and held.get("sha256") == stamp["sha256"])
        if not same:
            other = held.get("spec") or specs[-1]
            raise ValueError(f"--out {out}: holds the study of another spec ({other}), "
                             f"not of {stamp['spec']}: choose another --out, or remove "
                             f"{out} to reuse it")
    # No stamp: a new folder, or the study of an earlier version (taken as this spec's).
    stamp["specs"] = [p for p in specs if p != stamp["spec"]] + [stamp["spec"]]
    try:
        path.write_text(json.dumps(stamp, indent=1) + "\n")
    except OSError as e:  # a folder of that name, a file made read-only
        raise ValueError(f"--out {out}: cannot write {path} ({e.strerror})") from None
    return note


def CheckStudyFolder(out: Path) -> None:
    """Makes the study folder ``out`` and its cases/ ready before anything runs; raises
    ValueError naming ``--out`` when it cannot take the results (as ``simulate --out``
    says it; nothing there is removed)."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    cases = out / "cases"
    if cases.exists() and not cases.is_dir():
        raise ValueError(f"--out {out}: cases there is not a folder (the study's results "
                         "go into it); move it away or choose another --out")
    try:
        cases.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"--out {out}: cannot create the folder ({e.strerror})") from None
    for folder in (out, cases):
        try:
            # A write, not os.access: root passes os.access on a read-only mount.
            with tempfile.NamedTemporaryFile(dir=folder, prefix=".drake-pathfollow-probe-"):
                pass
        except OSError as e:
            raise ValueError(f"--out {folder}: cannot write there ({e.strerror})") from None


def AddSweepArguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``sweep``."""
    parser.add_argument("spec", type=Path, help="study spec (YAML): base scenario, grid, "
                        "samples (see drake_pathfollow/studies/spec.py); or the name of "
                        "a shipped one (models/studies: sweep_example)")
    parser.add_argument("--out", type=Path, default=None,
                        help="study folder (default: out/sweep/<spec name>); results of "
                             "cases already in its cases/ are loaded, not run again")
    parser.add_argument("--scheduler", default=None,
                        help="address of a running Dask scheduler (tcp://host:8786); "
                             "default: a local cluster on this machine")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes of the local cluster (default: one per core)")
    parser.add_argument("--fresh", action="store_true",
                        help="run every case again; the earlier results (OUT/cases, the "
                             "table and figures) are first moved to "
                             "OUT/replaced-<date>-<time>/")
    parser.add_argument("--worker-wait", type=float, default=None, metavar="S",
                        help="give up when the cluster has had no workers for S seconds "
                             "(the cases finished are kept, their table written; exit 2); "
                             "default: wait for workers as long as it takes")
    parser.add_argument("--max-cases", type=int, default=MAX_CASES, metavar="N",
                        help=f"the most cases the spec may make (default {MAX_CASES}); "
                             "a larger study is refused before its cases are made")


def RunSweepCommand(args: argparse.Namespace) -> int:
    """Runs ``sweep``: 0 when every case ran (a run that stopped early is a result), 1 when
    some case raised or lost its worker, 2 for a bad spec or option, a scheduler that
    does not answer or a cluster without workers for ``--worker-wait`` s, 128 + the
    signal's number interrupted (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP, 131 SIGQUIT). The
    finished cases are kept, their table written, whenever it stops early."""
    with _StopSignals():
        try:
            return _SweepCommand(args)
        except KeyboardInterrupt as e:
            # Before the study ran (its cases being made, a connection being opened).
            number = int(getattr(e, "signal_number", signal.SIGINT))
            what = ("interrupted" if number == signal.SIGINT else
                    f"stopped by {signal.Signals(number).name}")
            try:
                print(f"\n{_PROGRAM}: {what}", file=sys.stderr)
            except OSError:  # SIGHUP: the terminal may be gone
                pass
            return 128 + number


def _SweepCommand(args: argparse.Namespace) -> int:
    from drake_pathfollow.studies.engine import CheckSchedulerAddress, NoWorkers, RemoveMade

    if args.workers is not None and args.workers < 1:
        print(f"{_PROGRAM}: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    if args.workers is not None and args.scheduler is not None:
        print(f"{_PROGRAM}: --workers sets the size of the local cluster; with --scheduler "
              "the cluster's own workers run the cases", file=sys.stderr)
        return 2
    worker_wait = getattr(args, "worker_wait", None)
    if worker_wait is not None and not (math.isfinite(worker_wait) and worker_wait > 0):
        print(f"{_PROGRAM}: --worker-wait must be a number of seconds > 0, got "
              f"{worker_wait:g}", file=sys.stderr)
        return 2
    max_cases = getattr(args, "max_cases", MAX_CASES)
    if max_cases is not None and max_cases < 1:
        print(f"{_PROGRAM}: --max-cases must be >= 1, got {max_cases}", file=sys.stderr)
        return 2
    scheduler = args.scheduler
    if scheduler is not None:
        try:
            scheduler = CheckSchedulerAddress(scheduler)
        except ValueError as e:
            print(f"{_PROGRAM}: --scheduler: {e}", file=sys.stderr)
            return 2
    if not Path(args.spec).exists():
        from drake_pathfollow.models import ShippedStudyFile, ShippedStudyNames

        shipped = ShippedStudyFile(str(args.spec))
        if shipped is None:
            print(f"{_PROGRAM}: {args.spec}: no such study spec file, nor a shipped study "
                  f"of that name ({', '.join(ShippedStudyNames())})", file=sys.stderr)
            return 2
        args.spec = shipped
    out_dir = args.out if args.out is not None else DefaultOutDir(args.spec)
    try:
        study = LoadStudySpec(args.spec, max_cases=max_cases, on_count=lambda name, n: print(
            f"{name}: {n} cases -> {out_dir}", flush=True))
    except SpecError as e:
        print(f"{_PROGRAM}: {e}", file=sys.stderr)
        return 2
    for warning in study.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if study.merged:
        print(f"{study.merged} repeated samples merged: {len(study.cases)} distinct cases "
              "to run", file=sys.stderr)
    # What this command makes, to take away again if the cluster refuses the study
    # before any case ran (new-user audit: a refused --scheduler left study_spec.json
    # and an empty cases/ behind, a folder that then claimed the spec's study).
    made = [p for p in (out_dir, out_dir / "cases", out_dir / STAMP) if not p.exists()]
    try:
        CheckStudyFolder(out_dir)
        note = CheckStudyOwner(out_dir, study, args.spec, fresh=args.fresh)
    except ValueError as e:
        print(f"{_PROGRAM}: {e}", file=sys.stderr)
        return 2
    if note is not None:
        print(f"warning: {note}", file=sys.stderr)
    try:
        result, files = RunSweep(study, out_dir, scheduler=scheduler,
                                 workers=args.workers, fresh=args.fresh,
                                 worker_wait=worker_wait)
    except ConnectionError as e:
        RemoveMade(made)
        print(f"{_PROGRAM}: {e}", file=sys.stderr)
        return 2
    except NoWorkers as e:
        table = (f"; the table of the {len(e.records)} finished: "
                 + ", ".join(str(f) for f in e.files)) if e.files else ""
        print(f"{_PROGRAM}: {e}; the cases that finished are kept in "
              f"{out_dir / 'cases'} (run again to go on){table}"
              f"{_Replaced(getattr(e, 'replaced', None))}", file=sys.stderr)
        return 2
    except SweepInterrupted as e:
        files = e.files
        table = (f"; the table of the {len(e.records)} finished: "
                 + ", ".join(str(f) for f in files)) if files else ""
        what = ("interrupted" if e.signal_number == signal.SIGINT else
                f"stopped by {signal.Signals(e.signal_number).name}")
        try:
            print(f"\n{_PROGRAM}: {what}; the cases that finished are kept in "
                  f"{out_dir / 'cases'} (run again to go on){table}"
                  f"{_Replaced(e.replaced)}", file=sys.stderr)
        except OSError:  # SIGHUP: the terminal may be gone
            pass
        return 128 + int(e.signal_number)
    stale = f", {result.stale} earlier results from other code run again" if result.stale else ""
    print(f"{len(result.records)} cases: {result.ran} run, {result.skipped} loaded{stale}, "
          f"{result.failed} failed, {result.wall_s:.0f} s; wrote "
          + ", ".join(str(f) for f in files) + _Replaced(result.replaced))
    broken = [r for r in result.records if r.get("error")]
    for record in broken:
        print(f"  {record['label']}: {record['error'].splitlines()[0]}", file=sys.stderr)
    return 1 if broken else 0


def _Replaced(folder: Path | None) -> str:
    return (f"; the results from before --fresh were moved to {folder} (remove it when "
            "no longer wanted)") if folder is not None else ""


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog=_PROGRAM, description=__doc__.splitlines()[0])
    AddSweepArguments(parser)
    return RunSweepCommand(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
