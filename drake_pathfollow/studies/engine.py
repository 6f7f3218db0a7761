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
``run_case`` raised or whose worker died. ``fresh=True`` first moves the records there
aside (:func:`SetAsideRecords`: into ``out_dir/replaced-<time>/``), so that what is in
``cases/`` afterwards is only what the fresh run finished.
"""

import collections
import dataclasses
import functools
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
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from drake_pathfollow.studies.case_process import CanFork, RunInChild

_CASES_DIR = "cases"
_REPLACED_PREFIX = "replaced-"
_LABEL_CHARS = 48


def CaseContent(case: Any):
    """The case as plain JSON data: a dataclass's fields, else the object itself."""
    content = dataclasses.asdict(case) if dataclasses.is_dataclass(case) else case
    return json.loads(json.dumps(content, sort_keys=True, default=_Json))


def CaseKey(case: Any):
    """What identifies a case's result, as plain JSON data: the case's own ``Key()``
    where it has one (what its result depends on, e.g. without the folder its files
    were found in: a spec copied elsewhere is the same study), else CaseContent."""
    key = getattr(case, "Key", None)
    if not callable(key):
        return CaseContent(case)
    return json.loads(json.dumps(key(), sort_keys=True, default=_Json))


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
    text = json.dumps(CaseKey(case), sort_keys=True)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    slug = re.sub(r"[^A-Za-z0-9.=+-]+", "_", label or CaseLabel(case)).strip("_")
    return f"{slug[:_LABEL_CHARS]}-{digest}" if slug else digest


def PackageFingerprint() -> str:
    """A hash of the code a worker runs a case with: every file of the drake_pathfollow
    package and of its models folder, and the Python, Drake and NumPy versions (what a
    worker can check of itself: the run_case it is sent may have no file there)."""
    from importlib.metadata import PackageNotFoundError, version

    from drake_pathfollow.models import ModelsDirectory

    package = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    files = sorted(package.rglob("*.py"))
    files += sorted(p for p in ModelsDirectory().rglob("*") if p.is_file())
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


def CodeFingerprint(run_case: Callable | None = None) -> str:
    """A hash of the code results depend on: PackageFingerprint and the source file of
    ``run_case`` (where it has one: a function sent to a worker by value has none
    there)."""
    digest = hashlib.sha256(PackageFingerprint().encode())
    source = inspect.getsourcefile(run_case) if run_case is not None else None
    if source and Path(source).is_file():
        digest.update(hashlib.sha256(Path(source).read_bytes()).digest())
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
    replaced: Path | None = None  # where a fresh run moved the earlier results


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


@functools.lru_cache(maxsize=1)
def _WorkerPackageFingerprint() -> str:
    return PackageFingerprint()


def _RunningCode(run_case: Callable) -> str:
    # Once per worker process: the files are read when the worker first runs a case of
    # the study, as the code it has imported is the code it runs. The package's only: a
    # run_case sent by value (a benchmark's, defined in __main__) has no source file on
    # the worker ("<dynamic-code>": make results failed every case on it), and the
    # client hashes its source into the study's fingerprint itself.
    return _WorkerPackageFingerprint()


def RunOne(run_case: Callable, case: Any, inputs: dict | None = None,
           isolated: bool = True) -> dict:
    """The task a worker runs: ``run_case(case)`` (the case given ``inputs``, the bytes
    the client sent with it: ``case.WithInputs(inputs)``), with what it raised as text,
    and the :func:`CodeFingerprint` of the code that ran it (the worker's, not the
    client's: a worker with another version of the package must not make records the
    client reuses as its own). ``isolated``: in a forked child (case_process: pydrake's
    Python systems are never freed, and a worker's memory grew with every case)."""
    start = time.perf_counter()
    code = _RunningCode(run_case)
    try:
        if inputs:
            case = case.WithInputs(inputs)
        if isolated and CanFork():
            result, error = RunInChild(run_case, case)
        else:
            result, error = run_case(case), None
        if error is None and not isinstance(result, dict):
            result, error = None, (f"run_case returned {type(result).__name__}, not a "
                                   "dict")
    except Exception as e:  # noqa: BLE001 — a case that raises is a result; the study goes on
        result, error = None, f"{type(e).__name__}: {e}\n{traceback.format_exc()}"
    return {"result": result, "error": error, "wall_s": time.perf_counter() - start,
            "worker": f"{socket.gethostname()}:{os.getpid()}", "code": code}


def _Input(content: bytes) -> bytes:
    return content


def _SendInputs(client, cases: list, pending: list[int], tag: str) -> dict[int, dict]:
    """The inputs of each pending case that has any (``InputKeys``), as futures of data
    on the cluster: each distinct input read once (``ReadInput``) and sent once, however
    many cases read it; a worker that needs it fetches it from the cluster, not from its
    own disk. An input the case cannot read (None) is not sent.

    Sent as a task that returns it, not by ``client.scatter``: a scatter to a cluster
    that has no workers yet blocks (then fails), where a task waits for the workers as
    the cases do (RunStudy says "0 workers; waiting")."""
    futures, per_case = {}, {}
    for k in pending:
        keys = getattr(cases[k], "InputKeys", None)
        if not callable(keys):
            continue
        inputs = {}
        for key in keys():
            if key not in futures:
                content = cases[k].ReadInput(key)
                with warnings.catch_warnings():
                    # "Sending large graph": the input is sent once, as it must be.
                    warnings.simplefilter("ignore", UserWarning)
                    futures[key] = (None if content is None else client.submit(
                        _Input, content, pure=False, key=f"input-{key}-{tag}"))
            if futures[key] is not None:
                inputs[key] = futures[key]
        if inputs:
            per_case[k] = inputs
    return per_case


def _WriteRecord(path: Path, record: dict) -> None:
    # Written whole or not at all: an interrupted study leaves no half record behind.
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(json.dumps(record, indent=1, sort_keys=True, default=_Json))
    os.replace(temporary, path)


def SetAsideRecords(out_dir: str | Path, also=()) -> Path | None:
    """Moves a study's earlier results out of the way of a fresh run: ``out_dir/cases``
    (renamed at once, the one step that decides whether its records count) and then the
    existing files of ``also`` (its tables) into a new ``out_dir/replaced-<local time>/``,
    leaving an empty ``cases/``. Returns that folder, or None when ``cases/`` held no
    record and ``also`` no file (nothing is moved then).

    Moved, not deleted: ``fresh`` only said to run every case again, and the earlier
    results may be all there is of them. A fresh run interrupted then leaves in
    ``cases/`` only the cases it finished, and the run after it runs the rest (the
    earlier records overwritten one by one as cases finished made an interrupted fresh
    run's folder look finished, with the old results). The moves after the rename are
    separate: a caller that must not be stopped between them holds its signals."""
    out_dir = Path(out_dir)
    cases_dir = out_dir / _CASES_DIR
    has_records = cases_dir.is_dir() and any(
        not p.name.startswith(".") for p in cases_dir.glob("*.json"))
    files = [Path(f) for f in also if Path(f).is_file()]
    if not has_records and not files:
        return None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    replaced = out_dir / f"{_REPLACED_PREFIX}{stamp}"
    n = 1
    while True:
        try:
            replaced.mkdir()
            break
        except FileExistsError:  # two fresh runs in one second
            n += 1
            replaced = out_dir / f"{_REPLACED_PREFIX}{stamp}-{n}"
    if has_records:
        os.rename(cases_dir, replaced / _CASES_DIR)
    cases_dir.mkdir(exist_ok=True)
    for path in files:
        os.replace(path, replaced / path.name)
    return replaced


def _LoadRecord(path: Path, content, key, fingerprint: str) -> tuple[dict | None, bool]:
    """(the record if it can be reused: of this case's content or key, whether one
    from other code was there)."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None, False
    if (record.get("case") != content and record.get("key") != key) or record.get(
            "error"):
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


# The forms of a scheduler's address: [tcp:// or tls://]host[:port] (Dask's default port
# 8786 without one); host a name, an IPv4 address or [an IPv6 one].
_ADDRESS = re.compile(r"^(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://)?"
                      r"(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+)(?::(?P<port>[^:]*))?$")
_SCHEMES = ("tcp", "tls")
# How long connecting to a scheduler may take in all (the handshake too: a port where
# something else listens may accept and never answer).
CONNECT_TIMEOUT_S = 20.0


def CheckSchedulerAddress(address: str) -> str:
    """The address of a Dask scheduler as Dask takes it (``tcp://host:port``); ValueError
    naming it when it is not of the form ``[tcp://]host[:port]``."""
    match = _ADDRESS.match(address.strip()) if isinstance(address, str) else None
    if match is None:
        raise ValueError(f"scheduler address {address!r}: not of the form "
                         "tcp://host:port (e.g. tcp://127.0.0.1:8786)")
    scheme = (match["scheme"] or "tcp").lower()
    if scheme not in _SCHEMES:
        raise ValueError(f"scheduler address {address!r}: scheme '{scheme}://' is not a "
                         "Dask scheduler's (tcp:// or tls://; an http:// address is its "
                         "dashboard, not the scheduler)")
    port = match["port"]
    if port is None:
        port = "8786"
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"scheduler address {address!r}: port {port!r} is not a number "
                         "from 1 to 65535")
    return f"{scheme}://{match['host']}:{int(port)}"


def RemoveMade(made: list[Path]) -> None:
    """Takes away what a study made before anything ran, ``made`` in the order made:
    the folders only while empty, the files (a stamp) as they are; nothing that ran."""
    for path in reversed(made):
        try:
            if path.is_dir():
                if not any(path.iterdir()):
                    path.rmdir()
            else:
                path.unlink(missing_ok=True)
        except OSError:
            pass


def _ProbeScheduler(address: str, timeout_s: float) -> None:
    """ConnectionError at once for a scheduler address whose host has no address or
    where nothing listens (the connection refused); Dask itself retries those until its
    timeout, 20 s, and names an unknown host "Timed out trying to connect". Anything
    else (an answer, a silence) is Dask's to judge."""
    host, port = address.split("://", 1)[1].rsplit(":", 1)
    host = host.strip("[]")
    try:
        socket.getaddrinfo(host, int(port), type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise ConnectionError(f"scheduler {address}: the host {host!r} has no address "
                              f"({e.strerror or e}); is the name right?") from None
    try:
        with socket.create_connection((host, int(port)), timeout=min(timeout_s, 5.0)):
            pass
    except ConnectionRefusedError:
        raise ConnectionError(f"scheduler {address}: nothing listens there (connection "
                              "refused); start one with `dask scheduler`, or give its "
                              "port (8786 unless set)") from None
    except OSError:
        pass


def _Connect(address: str, timeout_s: float):
    """A Client of the scheduler at ``address``, within ``timeout_s`` in all;
    ConnectionError naming the address otherwise (whatever Dask raised: a service
    that is not a scheduler answers with bytes Dask reads as a frame of exabytes)."""
    from distributed import Client

    _ProbeScheduler(address, timeout_s)
    outcome = {}

    def Open():
        try:
            outcome["client"] = Client(address, timeout=f"{timeout_s}s")
        except BaseException as e:  # noqa: BLE001 — reported in the caller's thread
            outcome["error"] = e

    thread = threading.Thread(target=Open, name="drake-pathfollow-connect", daemon=True)
    thread.start()
    thread.join(timeout_s + 2.0)
    if thread.is_alive():
        raise ConnectionError(
            f"scheduler {address}: no Dask scheduler answered within {timeout_s:.0f} s "
            "(is it the scheduler's port, not its dashboard's?); start one with "
            "`dask scheduler`")
    if "error" in outcome:
        e = outcome["error"]
        if isinstance(e, (MemoryError, OverflowError)):
            # Dask read another protocol's bytes as a frame's length: "Unable to
            # allocate 3.07 EiB" is no cause a user can act on (a new user's hands).
            why = ("something answered, but not as a Dask scheduler: another service "
                   "on that port (an HTTP server, the scheduler's dashboard?)")
        else:
            why = f"{type(e).__name__}: {' '.join(str(e).split())[:200] or '-'}"
        raise ConnectionError(f"scheduler {address}: no Dask scheduler answers there "
                              f"({why}); start one with `dask scheduler`") from None
    return outcome["client"]


def _CheckWorkersCode(client, address: str, run_case: Callable, code: str) -> None:
    """ConnectionError naming the workers of ``client`` whose code is not ``code``."""
    try:
        theirs = client.run(_RunningCode, run_case)
    except Exception as e:  # noqa: BLE001 — a worker that cannot even import run_case
        raise ConnectionError(f"scheduler {address}: its workers cannot run "
                              f"{getattr(run_case, '__qualname__', run_case)} "
                              f"({type(e).__name__}: {e})") from None
    other = {worker: fp for worker, fp in theirs.items() if fp != code}
    if other:
        listed = ", ".join(f"{worker} ({fp})" for worker, fp in sorted(other.items()))
        raise ConnectionError(f"scheduler {address}: workers run other code than this "
                              f"client's ({code}): {listed}; install the same version "
                              "of the package on every machine")


def _StartClient(scheduler, workers: int, run_case: Callable | None = None,
                 code: str | None = None):
    """(client, cluster or None, owned). ``scheduler``: None (a LocalCluster of
    ``workers`` processes), an address, or a distributed.Client to use as it is. For an
    address, the workers there must run ``code`` (the fingerprint of ``run_case``)."""
    from distributed import Client, LocalCluster

    if isinstance(scheduler, Client):
        return scheduler, None, False
    if scheduler is not None:
        try:
            address = CheckSchedulerAddress(scheduler)
        except ValueError as e:
            raise ConnectionError(str(e)) from None
        client = _Connect(address, CONNECT_TIMEOUT_S)
        if run_case is not None and code is not None:
            try:
                _CheckWorkersCode(client, address, run_case, code)
            except BaseException:
                client.close()
                raise
        return client, None, True
    # One single-threaded process per worker: Drake's simulator holds the GIL, and each
    # process builds its own diagram. No dashboard (the scheduler's HTTP server, which
    # starts anyway, on a free port: 8787 may be another cluster's), no log lines but
    # errors.
    # Ctrl-C is the client's to handle: the workers ignore it (_worker_setup).
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR,
                           preload=["drake_pathfollow.studies._worker_setup"])
    return Client(cluster), cluster, True


def _SchedulerName(client) -> str:
    try:
        return client.scheduler.address
    except Exception:  # noqa: BLE001 — only for a message
        return "the scheduler"


def _WorkerCount(client) -> int | None:
    try:
        return len(client.scheduler_info().get("workers", {}))
    except Exception:  # noqa: BLE001 — a scheduler gone: as_completed says it
        return None


def _SayOnStderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


# How often a study waiting for its cases looks at the cluster's worker count, and
# says again that there are none.
WORKER_CHECK_S = 2.0
NO_WORKERS_REPEAT_S = 30.0


class NoWorkers(TimeoutError):
    """The study's cluster had no workers for ``worker_wait`` seconds (RunStudy): its
    cases not finished were cancelled. ``records`` holds those that finished (run or
    loaded), in the order of the study's cases."""

    def __init__(self, message: str, records: list[dict]):
        super().__init__(message)
        self.records = records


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
             on_record: Callable[[dict], None] | None = None,
             notice: Callable[[str], None] | None = None,
             worker_wait: float | None = None,
             isolate_cases: bool = True) -> StudyResult:
    """Runs ``run_case(case)`` for every case on Dask, keeping each result in
    ``out_dir/cases/<case_id>.json`` as it finishes, and loading those already there.

    Args:
        cases: picklable case objects (dataclasses hash by their fields); their order is
            the order of submission (a Dask scheduler runs earlier tasks first) and of
            the records returned.
        run_case: an importable top-level function (workers import it, or get it by
            value when it lives in ``__main__``) returning a JSON-able dict.
            A case that reads files on the client's machine sends them with it: its
            ``InputKeys()`` name them (e.g. by their SHA-256), ``ReadInput(key)`` reads
            one in the client (bytes, or None: not sent), and the worker runs
            ``run_case(case.WithInputs({key: bytes}))``; each input goes to the cluster
            once however many cases read it (ScenarioCase does this for points files).
        out_dir: the study's folder; the records go to its ``cases/`` folder.
        scheduler: None for a LocalCluster here; ``"tcp://host:8786"`` for a running
            cluster; or a ``distributed.Client`` (left open).
        workers: processes of the LocalCluster (default ``os.cpu_count()``; never more
            than the cases to run). Not used with ``scheduler``.
        progress: True for a :class:`ProgressBar` on stderr, False for none, or a
            callable taking a :class:`StudyProgress`.
        fresh: run every case: the records there are moved aside first
            (:func:`SetAsideRecords`; the folder in ``StudyResult.replaced``).
        fingerprint: the code version records must carry to be reused (default:
            :func:`CodeFingerprint` of ``run_case``).
        on_record: called with each record as it comes (run or loaded), in the client.
        notice: called with a line to show the user while the study waits (a cluster
            with no workers); default: printed on stderr.
        worker_wait: seconds the cluster may have no workers before the study gives up
            (a batch job on a cluster whose workers never came, or all went); None:
            wait as long as it takes.
        isolate_cases: each case in a process forked from its worker's, which ends
            with it (case_process: pydrake's Python systems are never freed, and a
            worker's memory otherwise grows with every case it runs); False runs them
            in the worker's own process.

    Returns:
        The :class:`StudyResult`, records in the order of ``cases``.

    Raises:
        NoWorkers: ``worker_wait`` seconds without a worker; the records that finished
            are kept in ``cases/`` as always.
    """
    if worker_wait is not None and not worker_wait > 0:
        raise ValueError(f"RunStudy: worker_wait must be > 0 s, got {worker_wait}")
    if scheduler is not None and workers is not None:
        raise ValueError("RunStudy: workers sets the size of a local cluster; with "
                         f"scheduler {scheduler!r} the cluster's own workers run the cases")
    if workers is not None and workers < 1:
        raise ValueError(f"RunStudy: workers must be >= 1, got {workers}")
    start = time.perf_counter()
    out_dir = Path(out_dir)
    cases_dir = out_dir / _CASES_DIR
    made = [d for d in (out_dir, cases_dir) if not d.exists()]
    cases_dir.mkdir(parents=True, exist_ok=True)
    # Before anything runs: an interrupted fresh run must not leave the earlier records
    # where the next run loads them as its own.
    replaced = SetAsideRecords(out_dir) if fresh else None
    # What the workers must run (theirs is compared with it), and what records of this
    # study's code carry (the run_case's source too).
    code = PackageFingerprint()
    fingerprint = fingerprint or CodeFingerprint(run_case)
    report = (ProgressBar() if progress is True else progress) or (lambda p: None)
    notice = notice or _SayOnStderr

    labels = [CaseLabel(case) for case in cases]
    ids = [CaseId(case, label) for case, label in zip(cases, labels)]
    repeated = {i for i, n in collections.Counter(ids).items() if n > 1}
    if repeated:
        raise ValueError(f"RunStudy: cases given twice (same content): {sorted(repeated)}")
    contents = [CaseContent(case) for case in cases]
    keys = [CaseKey(case) for case in cases]
    records: list[dict | None] = [None] * len(cases)
    stale = 0
    for k, case_id in enumerate(ids):
        if fresh:
            continue
        record, other_code = _LoadRecord(cases_dir / f"{case_id}.json", contents[k],
                                         keys[k], fingerprint)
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

        try:
            client, cluster, owned = _StartClient(
                scheduler, min(workers or os.cpu_count() or 1, len(pending)), run_case,
                code)
        except ConnectionError:
            # Nothing ran: the folders this call made are taken away again, empty
            # (new-user audit: a refused --scheduler left an empty cases/ behind).
            RemoveMade(made)
            raise
        futures = {}
        quiet = _QuietOnInterrupt()
        try:
            run_start = time.perf_counter()
            tag = uuid.uuid4().hex[:8]
            inputs = _SendInputs(client, cases, pending, tag)
            for k in pending:
                future = client.submit(RunOne, run_case, cases[k], inputs.get(k),
                                       isolate_cases, pure=False,
                                       key=f"case-{ids[k]}-{tag}")
                futures[future] = k
            finished = 0
            waiting = as_completed(futures)
            checked = said = time.monotonic()
            no_workers = False
            # Since when the cluster has had no workers (None: it has some); taken as
            # from the submission until the first count says otherwise.
            none_since = checked
            while not waiting.is_empty():
                batch = waiting.next_batch(block=False)
                if not batch:
                    # Polled, not blocked on: a cluster with no workers (none yet, or
                    # all gone) would otherwise wait without a word.
                    time.sleep(0.05)
                    now = time.monotonic()
                    if now - checked >= WORKER_CHECK_S:
                        checked = now
                        count = _WorkerCount(client)
                        if count == 0 and (not no_workers or now - said >= NO_WORKERS_REPEAT_S):
                            name = _SchedulerName(client)
                            notice(f"scheduler {name} has 0 workers; waiting (start "
                                   f"`dask worker {name}`), {len(pending) - finished} "
                                   "cases to run")
                            said = now
                        no_workers = count == 0
                        none_since = (none_since or now) if no_workers else None
                        if (no_workers and worker_wait is not None
                                and now - none_since >= worker_wait):
                            unfinished = [f for f in futures if not f.done()]
                            client.cancel(unfinished)
                            raise NoWorkers(
                                f"scheduler {_SchedulerName(client)} has had no workers "
                                f"for {now - none_since:.0f} s (worker wait "
                                f"{worker_wait:g} s): {len(pending) - finished} of "
                                f"{len(cases)} cases not run",
                                [r for r in records if r is not None])
                    continue
                for future in batch:
                    k = futures[future]
                    try:
                        outcome = future.result()
                    except Exception as e:  # noqa: BLE001 — a worker lost (KilledWorker), a pickle error
                        outcome = {"result": None, "error": f"{type(e).__name__}: {e}",
                                   "wall_s": None, "worker": None, "code": code}
                    # The fingerprint of the code that ran the case: a worker running
                    # other code makes a record no later study of this code reuses.
                    ran_with = outcome.pop("code", None) or "unknown"
                    record = {"case_id": ids[k], "label": labels[k], "case": contents[k],
                              "key": keys[k],
                              "fingerprint": fingerprint if ran_with == code else ran_with,
                              **outcome}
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
                       failed=failed, skipped_ids=skipped_ids, replaced=replaced)
