"""Runs a study's cases on Dask, one task per case, each result kept as it finishes.

:func:`RunStudy` takes any picklable cases and an importable top-level function
``run_case(case) -> dict`` (a benchmark passes its own). The tasks go to a ``LocalCluster``
on this machine (one single-threaded worker process per core) or to an existing cluster
(``scheduler="tcp://host:8786"``: ``dask scheduler`` there, ``dask worker tcp://...`` on
every machine with the package installed). Results stream in as they finish
(``distributed.as_completed``), each written at once to ``out_dir/cases/<case_id>.json``.

The cache: ``case_id`` is a readable label plus a hash of the case's content, and every
record carries the :func:`CodeFingerprint` of the code that produced it (the package's
sources and models, the module of ``run_case``, the Drake, NumPy and Python versions). A
study run again loads the records of the same case and fingerprint instead of running
them; a record from other code is run again (and overwritten), as is a case whose
``run_case`` raised or whose worker died. ``fresh=True`` ignores every record.
"""

import dataclasses
import hashlib
import inspect
import json
import logging
import math
import os
import platform
import re
import signal
import socket
import sys
import threading
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

_CASES_DIR = "cases"
_LABEL_CHARS = 48


def CaseContent(case: Any):
    """The case as plain JSON data: a dataclass's fields, else the object itself."""
    content = dataclasses.asdict(case) if dataclasses.is_dataclass(case) else case
    return json.loads(json.dumps(content, sort_keys=True, default=_Json))


def CaseLabel(case: Any) -> str:
    """A case's ``label`` attribute, else its fields as "name=value, ..."."""
    label = getattr(case, "label", None)
    if isinstance(label, str) and label:
        return label
    content = CaseContent(case)
    if isinstance(content, dict):
        return ", ".join(f"{key}={value}" for key, value in content.items())
    return str(content)


def CaseId(case: Any, label: str | None = None) -> str:
    """``<label as a file name>-<12 hex digits of the content's SHA-256>``: stable across
    runs and machines, different for any change of the case."""
    text = json.dumps(CaseContent(case), sort_keys=True)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    slug = re.sub(r"[^A-Za-z0-9.=+-]+", "_", label or CaseLabel(case)).strip("_")
    return f"{slug[:_LABEL_CHARS]}-{digest}" if slug else digest


def CodeFingerprint(run_case: Callable | None = None) -> str:
    """A hash of the code results depend on: every file of the drake_pathfollow package
    and of its models folder, the source file of ``run_case``, and the Python, Drake and
    NumPy versions."""
    from importlib.metadata import PackageNotFoundError, version

    from drake_pathfollow.models import ModelsDirectory

    package = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    files = sorted(package.rglob("*.py"))
    files += sorted(p for p in ModelsDirectory().rglob("*") if p.is_file())
    source = inspect.getsourcefile(run_case) if run_case is not None else None
    if source:
        files.append(Path(source).resolve())
    for path in files:
        digest.update(path.name.encode())
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    try:
        drake_version = version("drake")
    except PackageNotFoundError:  # a Drake built from source
        drake_version = ""
    versions = (platform.python_version(), drake_version, np.__version__)
    digest.update(repr(versions).encode())
    return digest.hexdigest()[:16]


@dataclass
class StudyProgress:
    """What a progress callback is told after each case."""

    done: int  # cases finished in this study (run or loaded)
    total: int
    failed: int
    skipped: int  # loaded from the cache
    eta_s: float | None  # None until a case has run
    record: dict | None = None  # the case just finished (None: the loaded ones)


@dataclass
class StudyResult:
    """The records of a study, in the order of its cases.

    A record is ``{"case_id", "label", "case", "fingerprint", "result", "error", "wall_s",
    "worker", "cached"}``: ``result`` is what ``run_case`` returned (None if it raised),
    ``error`` the text of what it raised (or of the worker's death).
    """

    records: list[dict]
    ran: int
    skipped: int
    stale: int  # records found from other code, run again
    wall_s: float
    out_dir: Path
    failed: int = 0
    skipped_ids: list[str] = field(default_factory=list)


def Failed(record: dict) -> bool:
    """A case whose run_case raised, or returned a result with an error."""
    return bool(record.get("error")) or bool((record.get("result") or {}).get("error"))


def _Json(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return str(value)


def RunOne(run_case: Callable, case: Any) -> dict:
    """The task a worker runs: ``run_case(case)``, with what it raised as text."""
    start = time.perf_counter()
    try:
        result, error = run_case(case), None
        if not isinstance(result, dict):
            result, error = None, (f"run_case returned {type(result).__name__}, not a "
                                   "dict")
    except Exception as e:  # noqa: BLE001 — a case that raises is a result; the study goes on
        result, error = None, f"{type(e).__name__}: {e}\n{traceback.format_exc()}"
    return {"result": result, "error": error, "wall_s": time.perf_counter() - start,
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


def _WriteRecord(path: Path, record: dict) -> None:
    # Written whole or not at all: an interrupted study leaves no half record behind.
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(json.dumps(record, indent=1, sort_keys=True, default=_Json))
    os.replace(temporary, path)


def _LoadRecord(path: Path, content, fingerprint: str) -> tuple[dict | None, bool]:
    """(the record if it can be reused, whether one from other code was there)."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None, False
    if record.get("case") != content or record.get("error"):
        return None, False
    if record.get("fingerprint") != fingerprint:
        return None, True
    return record, False


class ProgressBar:
    """A one-line bar on a terminal ("[#####.....] 5/12 cases, 2 failed, eta 40 s"),
    redrawn in place; a line per case when the stream is not a terminal."""

    def __init__(self, stream=None, width: int = 30):
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def __call__(self, p: StudyProgress) -> None:
        filled = int(round(self.width * p.done / p.total)) if p.total else self.width
        eta = "eta ?" if p.eta_s is None else f"eta {p.eta_s:.0f} s"
        line = (f"[{'#' * filled}{'.' * (self.width - filled)}] {p.done}/{p.total} cases, "
                f"{p.failed} failed, {eta}")
        if p.skipped:
            line += f" ({p.skipped} loaded)"
        if p.record is not None and not self.tty:
            line += f"  {p.record['label']}"
        if self.tty:
            end = "\n" if p.done == p.total else ""
            self.stream.write(f"\r{line}\x1b[K{end}")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _StartClient(scheduler, workers: int):
    """(client, cluster or None). ``scheduler``: None (a LocalCluster of ``workers``
    processes), an address, or a distributed.Client to use as it is."""
    from distributed import Client, LocalCluster

    if isinstance(scheduler, Client):
        return scheduler, None, False
    if scheduler is not None:
        try:
            return Client(scheduler, timeout="20s"), None, True
        except (OSError, TimeoutError) as e:
            raise ConnectionError(f"no Dask scheduler answers at {scheduler} ({e}); start "
                                  "one with `dask scheduler`") from e
    # One single-threaded process per worker: Drake's simulator holds the GIL, and each
    # process builds its own diagram. No dashboard (the scheduler's HTTP server, which
    # starts anyway, on a free port: 8787 may be another cluster's), no log lines but
    # errors.
    # Ctrl-C is the client's to handle: the workers ignore it (_worker_setup).
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR,
                           preload=["drake_pathfollow.studies._worker_setup"])
    return Client(cluster), cluster, True


# The loggers Dask fills with tracebacks when Ctrl-C stops a study: the client's wait
# interrupted (tornado.application: "Exception in callback ... sync.<locals>.cancel"),
# then the shutdown of a cluster whose connections are cut.
_DASK_LOGGERS = ("distributed", "tornado.application", "asyncio")


class _QuietOnInterrupt:
    """While a study waits on Dask: Ctrl-C first sets Dask's and tornado's loggers to
    CRITICAL (each of them: ``distributed.client`` has a level of its own), then raises
    KeyboardInterrupt as Python's own handler does; :meth:`Restore` puts back the levels
    and the handler. Only in the main thread, and only over Python's default handler."""

    def __init__(self):
        self._levels: dict[logging.Logger, int] = {}
        self._previous = None
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            self._previous = signal.signal(signal.SIGINT, self._Interrupted)

    def _Interrupted(self, signum, frame):
        self.Quiet()
        raise KeyboardInterrupt

    def Quiet(self) -> None:
        if self._levels:
            return
        names = {*_DASK_LOGGERS, *(
            name for name in logging.root.manager.loggerDict
            if any(name.startswith(prefix + ".") for prefix in _DASK_LOGGERS))}
        for logger in map(logging.getLogger, sorted(names)):
            self._levels[logger] = logger.level
            logger.setLevel(logging.CRITICAL)

    def Restore(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
        for logger, level in self._levels.items():
            logger.setLevel(level)
        self._levels.clear()


def RunStudy(cases: list, run_case: Callable[[Any], dict], out_dir: str | Path,
             scheduler=None, workers: int | None = None,
             progress: bool | Callable[[StudyProgress], None] = True, *,
             fresh: bool = False, fingerprint: str | None = None,
             on_record: Callable[[dict], None] | None = None) -> StudyResult:
    """Runs ``run_case(case)`` for every case on Dask, keeping each result in
    ``out_dir/cases/<case_id>.json`` as it finishes, and loading those already there.

    Args:
        cases: picklable case objects (dataclasses hash by their fields); their order is
            the order of submission (a Dask scheduler runs earlier tasks first) and of
            the records returned.
        run_case: an importable top-level function (workers import it, or get it by
            value when it lives in ``__main__``) returning a JSON-able dict.
        out_dir: the study's folder; the records go to its ``cases/`` folder.
        scheduler: None for a LocalCluster here; ``"tcp://host:8786"`` for a running
            cluster; or a ``distributed.Client`` (left open).
        workers: processes of the LocalCluster (default ``os.cpu_count()``; never more
            than the cases to run). Not used with ``scheduler``.
        progress: True for a :class:`ProgressBar` on stderr, False for none, or a
            callable taking a :class:`StudyProgress`.
        fresh: run every case, ignoring the records there.
        fingerprint: the code version records must carry to be reused (default:
            :func:`CodeFingerprint` of ``run_case``).
        on_record: called with each record as it comes (run or loaded), in the client.

    Returns:
        The :class:`StudyResult`, records in the order of ``cases``.
    """
    if scheduler is not None and workers is not None:
        raise ValueError("RunStudy: workers sets the size of a local cluster; with "
                         f"scheduler {scheduler!r} the cluster's own workers run the cases")
    if workers is not None and workers < 1:
        raise ValueError(f"RunStudy: workers must be >= 1, got {workers}")
    start = time.perf_counter()
    out_dir = Path(out_dir)
    cases_dir = out_dir / _CASES_DIR
    cases_dir.mkdir(parents=True, exist_ok=True)
    fingerprint = fingerprint or CodeFingerprint(run_case)
    report = (ProgressBar() if progress is True else progress) or (lambda p: None)

    labels = [CaseLabel(case) for case in cases]
    ids = [CaseId(case, label) for case, label in zip(cases, labels)]
    repeated = {i for i in ids if ids.count(i) > 1}
    if repeated:
        raise ValueError(f"RunStudy: cases given twice (same content): {sorted(repeated)}")
    contents = [CaseContent(case) for case in cases]
    records: list[dict | None] = [None] * len(cases)
    stale = 0
    for k, case_id in enumerate(ids):
        if fresh:
            continue
        record, other_code = _LoadRecord(cases_dir / f"{case_id}.json", contents[k],
                                         fingerprint)
        stale += other_code
        if record is not None:
            record["cached"] = True
            records[k] = record
    pending = [k for k, record in enumerate(records) if record is None]
    skipped_ids = [ids[k] for k, record in enumerate(records) if record is not None]
    failed = sum(Failed(r) for r in records if r is not None)
    done = len(cases) - len(pending)
    for record in records:
        if record is not None and on_record is not None:
            on_record(record)
    if done:
        report(StudyProgress(done, len(cases), failed, done, None if pending else 0.0))

    if pending:
        from distributed import as_completed

        client, cluster, owned = _StartClient(
            scheduler, min(workers or os.cpu_count() or 1, len(pending)))
        futures = {}
        quiet = _QuietOnInterrupt()
        try:
            run_start = time.perf_counter()
            tag = uuid.uuid4().hex[:8]
            for k in pending:
                future = client.submit(RunOne, run_case, cases[k], pure=False,
                                       key=f"case-{ids[k]}-{tag}")
                futures[future] = k
            finished = 0
            for future in as_completed(futures):
                k = futures[future]
                try:
                    outcome = future.result()
                except Exception as e:  # noqa: BLE001 — a worker lost (KilledWorker), a pickle error
                    outcome = {"result": None, "error": f"{type(e).__name__}: {e}",
                               "wall_s": None, "worker": None}
                record = {"case_id": ids[k], "label": labels[k], "case": contents[k],
                          "fingerprint": fingerprint, **outcome}
                # As it will be read back: a result run now equals one loaded later.
                record = json.loads(json.dumps(record, sort_keys=True, default=_Json))
                _WriteRecord(cases_dir / f"{ids[k]}.json", record)
                record["cached"] = False
                records[k] = record
                finished += 1
                done += 1
                failed += Failed(record)
                elapsed = time.perf_counter() - run_start
                eta = elapsed / finished * (len(pending) - finished)
                if on_record is not None:
                    on_record(record)
                report(StudyProgress(done, len(cases), failed, len(skipped_ids),
                                     eta if math.isfinite(eta) else None, record))
        except KeyboardInterrupt:
            # Ctrl-C reaches the workers of a local cluster too (they ignore it, see
            # _worker_setup): the cases not finished are cancelled, not left queued on a
            # shared cluster, and the shutdown's complaints are not shown: the
            # interruption is the one thing to say (the caller says it).
            quiet.Quiet()
            unfinished = [f for f in futures if not f.done()]
            if unfinished:
                try:
                    client.cancel(unfinished)
                except Exception:  # noqa: BLE001 — a client already closing
                    pass
            raise
        finally:
            try:
                if owned:
                    client.close()
                if cluster is not None:
                    cluster.close()
            finally:
                quiet.Restore()
    return StudyResult(records=records, ran=len(pending), skipped=len(skipped_ids),
                       stale=stale, wall_s=time.perf_counter() - start, out_dir=out_dir,
                       failed=failed, skipped_ids=skipped_ids)
