"""The sweep defects QA5 found (/tmp/briefs/QA5_sweep_report.md): records of workers
running other code, scheduler addresses that are not a scheduler's, a cluster with no
workers, huge grids, signals other than Ctrl-C, figure colours, two studies in one
folder, fields that do nothing, samples drawn twice (drake_pathfollow.studies,
runs.sweep)."""

import csv
import dataclasses
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from drake_pathfollow.runs import sweep
from drake_pathfollow.studies import engine
from drake_pathfollow.studies.engine import CaseContent, CaseId, CaseKey, RunStudy
from drake_pathfollow.studies.spec import LoadStudySpec, SpecError

from tests.test_study_inputs import METRICS, SweepRefused

CLI = [sys.executable, "-m", "drake_pathfollow.cli"]
REPO = Path(__file__).resolve().parent.parent


@dataclasses.dataclass
class Number:
    x: float


def Square(case: Number) -> dict:
    return {"metrics": {"square": case.x * case.x}}


def _Spec(folder: Path, text: str, name: str = "spec.yaml") -> Path:
    (folder / name).write_text(text)
    return folder / name


# 1. The fingerprint of a record is the code that ran it.

def test_a_record_carries_the_fingerprint_of_the_workers_code(tmp_path, monkeypatch):
    from distributed import Client, LocalCluster

    # In-process workers: "other code" is what the worker's fingerprint says it is.
    monkeypatch.setattr(engine, "_RunningCode", lambda run_case: "worker-code",
                        raising=False)
    cases = [Number(2.0)]
    with LocalCluster(n_workers=1, processes=False, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        first = RunStudy(cases, Square, tmp_path, scheduler=client, progress=False)
        assert first.records[0]["fingerprint"] == "worker-code"
        # The client's code did not make it: it is run again, not loaded as current.
        again = RunStudy(cases, Square, tmp_path, scheduler=client, progress=False)
        assert (again.ran, again.skipped, again.stale) == (1, 0, 1)


PRELOAD = """\
import drake_pathfollow.studies.engine as engine
engine._RunningCode = lambda run_case: "other-version"
"""


def test_workers_running_other_code_are_refused_at_start_by_name(tmp_path):
    from distributed import LocalCluster

    preload = tmp_path / "other_version.py"
    preload.write_text(PRELOAD)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=":0", preload=[str(preload)]) as cluster:
        address = cluster.scheduler_address
        with pytest.raises(ConnectionError) as refused:
            RunStudy([Number(1.0)], Square, tmp_path / "study", scheduler=address,
                     progress=False)
        worker = next(iter(cluster.scheduler_info["workers"]))
    message = str(refused.value)
    assert "other code" in message and worker in message and "other-version" in message
    assert "\n" not in message
    assert not list((tmp_path / "study" / "cases").glob("*.json"))


# 2. An address that is not a scheduler's: one line, a bounded wait.

def test_a_malformed_scheduler_address_is_one_line_exit_2(tmp_path):
    spec = _Spec(tmp_path, "grid: {path.speed: [0.02]}\n")
    for address in ("127.0.0.1:8791x", "http://127.0.0.1:8792"):
        line = SweepRefused(spec, "--out", tmp_path / "out", "--scheduler", address,
                            timeout=30)
        assert "--scheduler" in line and address in line, line


def _Listener(reply: bytes | None):
    """A TCP server on a free port that accepts and answers ``reply`` (None: never
    answers); (address, stop)."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    server.settimeout(0.2)
    held, stopped = [], threading.Event()

    def Serve():
        while not stopped.is_set():
            try:
                connection, _ = server.accept()
            except OSError:
                continue
            held.append(connection)
            if reply is not None:
                connection.sendall(reply)

    thread = threading.Thread(target=Serve, daemon=True)
    thread.start()

    def Stop():
        stopped.set()
        thread.join(2)
        for connection in held:
            connection.close()
        server.close()

    return f"tcp://127.0.0.1:{server.getsockname()[1]}", Stop


@pytest.mark.parametrize("reply", [None, b"HTTP/1.1 400 Bad Request\r\n\r\n" * 4],
                         ids=["silent", "http"])
def test_a_service_that_is_not_a_scheduler_is_one_error_in_bounded_time(
        tmp_path, monkeypatch, reply):
    monkeypatch.setattr(engine, "CONNECT_TIMEOUT_S", 3.0, raising=False)
    address, stop = _Listener(reply)
    outcome = {}

    def Run():
        try:
            RunStudy([Number(1.0)], Square, tmp_path, scheduler=address, progress=False)
        except BaseException as e:  # noqa: BLE001 — what the test looks at
            outcome["error"] = e

    try:
        thread = threading.Thread(target=Run, daemon=True)
        thread.start()
        # The deadline (3 s) and the thread's join margin (2 s), with room for a loaded
        # machine; the old code waited for ever on a silent port.
        thread.join(15)
        assert not thread.is_alive(), f"no answer from {address} after 15 s"
    finally:
        stop()
    error = outcome.get("error")
    assert isinstance(error, ConnectionError), repr(error)
    assert address in str(error) and "\n" not in str(error)
    if reply is not None:
        # Not "MemoryError: Unable to allocate 3.07 EiB" (Dask's reading of the reply).
        assert "answered, but not as a Dask scheduler" in str(error), str(error)
        assert "EiB" not in str(error)


# 3. No workers: said, and said again.

def test_a_cluster_with_no_workers_says_so_and_goes_on_when_one_joins(tmp_path, monkeypatch):
    from distributed import Client, LocalCluster

    monkeypatch.setattr(engine, "WORKER_CHECK_S", 0.2, raising=False)
    monkeypatch.setattr(engine, "NO_WORKERS_REPEAT_S", 0.5, raising=False)
    lines = []
    with LocalCluster(n_workers=0, processes=False, dashboard_address=":0") as cluster, \
            Client(cluster) as client:

        def JoinLater():
            deadline = time.monotonic() + 10
            while len(lines) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
            cluster.scale(1)

        threading.Thread(target=JoinLater, daemon=True).start()
        result = RunStudy([Number(3.0)], Square, tmp_path, scheduler=client,
                          progress=False, notice=lines.append)
    assert result.records[0]["result"] == {"metrics": {"square": 9.0}}
    assert len(lines) >= 2, lines  # at first, then again while none came
    assert "0 workers; waiting" in lines[0] and cluster.scheduler_address in lines[0]


# 4. Huge grids: counted first, capped; the repeat check is linear.

HUGE = "grid:\n" + "".join(
    f"  {field}: [{', '.join(str(v) for v in values)}]\n" for field, values in [
        ("path.speed", [0.01 + 0.001 * i for i in range(10)]),
        ("controller.beta_s", [-1.0 - 0.5 * i for i in range(10)]),
        ("controller.k_roll", [4.0 + i for i in range(10)]),
        ("controller.k1", [4.0 + i for i in range(10)]),
        ("controller.k2", [4.0 + i for i in range(10)]),
        ("disturbances.noise_seed", list(range(10)))])


def test_a_grid_of_a_million_cases_is_refused_before_it_is_made(tmp_path):
    spec = _Spec(tmp_path, HUGE)
    # In its own process first: the old code made the cases for hours.
    line = SweepRefused(spec, "--out", tmp_path / "out", timeout=30)
    assert "1000000 cases" in line and "--max-cases" in line
    # Counted from the grid's lengths, not by making the cases (16 ms each: 4 h; the
    # subprocess's timeout above is the guard against that).
    with pytest.raises(SpecError, match=r"1000000 cases .*--max-cases"):
        LoadStudySpec(spec)


def test_a_case_given_twice_among_many_is_named(tmp_path):
    # (ids.count per id was quadratic: 6.5 s for 2 x 10^4 ids, 15 s for 3 x 10^4; the
    # check counts them once now. Speed is a benchmark's to say, not a test's: this
    # one checks the repeat is still found among 30 001.)
    cases = [Number(float(i)) for i in range(30000)] + [Number(7.0)]
    with pytest.raises(ValueError, match="cases given twice"):
        RunStudy(cases, Square, tmp_path, progress=False, fingerprint="f")


def _RestoreSigint():
    # A command started in the background of a non-interactive shell (CI's own runner
    # may be) inherits SIGINT ignored, and Python then keeps it ignored: the SIGINT these
    # tests send would go unheard. A user's terminal gives the sweep the default.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _SweepProcess(*arguments):
    return subprocess.Popen([*CLI, "sweep", *map(str, arguments)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_RestoreSigint)


def _ReadUntil(stream, text: str, timeout: float) -> list[str]:
    lines, found = [], threading.Event()

    def Read():
        for line in stream:
            lines.append(line)
            if text in line:
                found.set()
                return

    threading.Thread(target=Read, daemon=True).start()
    assert found.wait(timeout), f"no line with {text!r} within {timeout} s: {lines}"
    return lines


@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM],
                         ids=["SIGINT", "SIGTERM"])
def test_a_signal_while_the_cases_are_made_is_one_line(tmp_path, signal_number):
    # 3000 cases: a minute of making them, the count said first.
    spec = _Spec(tmp_path, "grid:\n  path.speed: [%s]\n  controller.k_roll: [%s]\n" % (
        ", ".join(str(0.01 + 0.0001 * i) for i in range(60)),
        ", ".join(str(4.0 + 0.1 * i) for i in range(50))))
    process = _SweepProcess(spec, "--out", tmp_path / "out")
    try:
        _ReadUntil(process.stdout, "3000 cases", 30)
        time.sleep(0.5)
        process.send_signal(signal_number)
        # A bound against a signal left unheard (the study would then go on to run its
        # 3000 cases), not a speed claim: 20 s was passed once on a loaded machine.
        _, stderr = process.communicate(timeout=45)
    finally:
        process.kill()
    assert process.returncode == 128 + signal_number, (process.returncode, stderr)
    lines = stderr.strip().splitlines()
    assert "Traceback" not in stderr and len(lines) == 1, stderr


# 5. SIGTERM midway: the table of the finished cases, one line, 143.

def test_sigterm_midway_writes_the_table_of_the_finished_cases(tmp_path):
    spec = _Spec(tmp_path, "set: {path.generator_args.passes: 1}\n"
                           "grid: {path.speed: [0.03, 0.031, 0.032, 0.033]}\n")
    out = tmp_path / "out"
    process = _SweepProcess(spec, "--out", out, "--workers", "1")
    try:
        _ReadUntil(process.stderr, "1/4 cases", 60)
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=30)
    finally:
        process.kill()
    assert process.returncode == 143, (process.returncode, stderr)
    assert "Traceback" not in stderr
    assert "stopped by SIGTERM" in stderr.strip().splitlines()[-1], stderr
    with open(out / "study.csv") as stream:
        rows = list(csv.DictReader(stream))
    finished = list((out / "cases").glob("*.json"))
    assert 1 <= len(rows) == len(finished) < 4


# 6. Figures: a colour per group in every panel, every group in the legend.

def _Record(case_id, overrides, metrics):
    return {"case_id": case_id, "label": case_id, "case": {"overrides": overrides},
            "result": {"metrics": metrics, "error": None}, "error": None, "wall_s": 1.0}


def test_a_group_has_one_colour_in_every_panel_and_is_in_the_legend(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.colors import to_hex
    from matplotlib.figure import Figure

    from drake_pathfollow.studies.table import SaveStudyFigures

    records = []
    for beta in (-1.0, -4.0):
        for speed in (0.01, 0.02):
            metrics = dict(METRICS, speed_target_mps=speed, speed_mean_mps=speed)
            if beta == -1.0:  # no steady window: no tracking value (as in QA5's study)
                metrics["tracking_cross_track_rms_m"] = None
                metrics.pop("path_completed")
            records.append(_Record(f"b{beta}s{speed}", {"path.speed": speed,
                                                        "controller.beta_s": beta},
                                   metrics))
    figures = []
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: figures.append(self))
    SaveStudyFigures(tmp_path, records, ["path.speed", "controller.beta_s"])
    figure = figures[0]  # against path.speed, a line per beta_s
    legend = figure.axes[0].get_legend()
    colour_of = {text.get_text(): to_hex(handle.get_color())
                 for text, handle in zip(legend.get_texts(), legend.legend_handles)}
    assert set(colour_of) == {"beta_s=-1", "beta_s=-4"}
    for axis in figure.axes:
        for line in axis.get_lines():
            assert to_hex(line.get_color()) == colour_of[line.get_label()], (
                axis.get_ylabel(), line.get_label())


# 7. One study per folder; its figures only.

def _Seed(out: Path, spec_file: Path):
    """Records of every case of the spec, as this code would make them: the sweep then
    runs nothing."""
    study = LoadStudySpec(spec_file)
    fingerprint = engine.CodeFingerprint(sweep.RunScenarioCase)
    (out / "cases").mkdir(parents=True, exist_ok=True)
    for case in study.cases:
        record = {"case_id": CaseId(case), "label": case.label, "case": CaseContent(case),
                  "key": CaseKey(case),
                  "fingerprint": fingerprint,
                  "result": {"metrics": dict(METRICS, speed_target_mps=case.overrides[
                      "path.speed"]), "error": None}, "error": None, "wall_s": 1.0,
                  "worker": "test"}
        (out / "cases" / f"{CaseId(case)}.json").write_text(json.dumps(record))


def test_another_specs_study_is_refused_in_a_study_folder(tmp_path, capsys):
    out = tmp_path / "out"
    first = _Spec(tmp_path, "grid: {path.speed: [0.02, 0.03]}\n", "first.yaml")
    second = _Spec(tmp_path, "grid: {path.speed: [0.02, 0.04]}\n", "second.yaml")
    _Seed(out, first)
    _Seed(out, second)
    assert sweep.main([str(first), "--out", str(out)]) == 0
    capsys.readouterr()
    assert sweep.main([str(second), "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "--out" in error[0] and "first.yaml" in error[0], error
    # The same spec, edited, is the same study.
    first.write_text("grid: {path.speed: [0.02, 0.04]}\n")
    assert sweep.main([str(first), "--out", str(out)]) == 0


def test_a_spec_copied_to_another_folder_is_the_same_study_and_so_is_its_original(
        tmp_path, capsys):
    # New-user QA: the same spec copied elsewhere ran every case again ("4 run, 0
    # loaded", the case ids holding the spec's folder), and the folder then refused the
    # original, edited.
    out = tmp_path / "out"
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
    text = "grid: {path.speed: [0.02, 0.03]}\n"
    original = _Spec(tmp_path / "a", text)
    copy = _Spec(tmp_path / "b", text)
    assert ([CaseId(c) for c in LoadStudySpec(copy).cases]
            == [CaseId(c) for c in LoadStudySpec(original).cases])
    _Seed(out, original)
    assert sweep.main([str(original), "--out", str(out)]) == 0
    capsys.readouterr()
    assert sweep.main([str(copy), "--out", str(out)]) == 0
    assert "2 cases: 0 run, 2 loaded" in capsys.readouterr().out
    # The original, edited after its copy ran there, is still this folder's study.
    original.write_text("grid: {path.speed: [0.02, 0.03, 0.04]}\n")
    _Seed(out, original)
    assert sweep.main([str(original), "--out", str(out)]) == 0
    assert "3 cases: 0 run, 3 loaded" in capsys.readouterr().out


def test_a_figure_of_a_field_no_longer_swept_is_removed(tmp_path):
    out = tmp_path / "out"
    spec = _Spec(tmp_path, "grid: {path.speed: [0.02, 0.03], controller.k_roll: [4.0, 8.0]}\n")
    _Seed(out, spec)
    assert sweep.main([str(spec), "--out", str(out)]) == 0
    assert (out / "study_controller_k_roll.png").exists()
    spec.write_text("grid: {path.speed: [0.02, 0.03]}\n")
    _Seed(out, spec)
    assert sweep.main([str(spec), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.glob("study_*.png")) == ["study_path_speed.png"]


# 8. Fields that do nothing.

def test_a_field_with_no_effect_is_warned_and_the_example_sweeps_none(tmp_path):
    spec = _Spec(tmp_path, "set: {controller.travel: tool_plane}\n"
                           "grid: {controller.k1: [4.0, 16.0], path.speed: [0.02]}\n"
                           "samples: {count: 2, fields: {disturbances.noise_seed: "
                           "{choices: [0, 1]}}}\n")
    warnings = LoadStudySpec(spec).warnings
    assert any("controller.k1" in w and "tool_plane" in w for w in warnings), warnings
    assert any("noise_seed" in w and "noise" in w for w in warnings), warnings
    assert not any("path.speed" in w for w in warnings)
    # The example, its commented samples in use: every field it sweeps acts.
    text = (REPO / "models" / "studies" / "sweep_example.yaml").read_text()
    head, tail = text.split("\n# samples:")
    text = head + "\nsamples:" + tail.replace("\n#   ", "\n  ")
    example = LoadStudySpec(_Spec(tmp_path, text, "example.yaml"))
    assert len(example.swept_fields) > 2
    assert example.warnings == [], example.warnings


# 9. Samples drawn twice are run once.

def test_samples_drawn_twice_are_one_case(tmp_path):
    spec = _Spec(tmp_path, "samples:\n  count: 7\n  seed: 0\n  fields:\n"
                           "    disturbances.noise_seed: {choices: [0, 1]}\n"
                           "    disturbances.measurement_noise_position: "
                           "{choices: [0.0, 0.0001]}\n")
    study = LoadStudySpec(spec)
    contents = [json.dumps(c.overrides, sort_keys=True) for c in study.cases]
    assert len(set(contents)) == len(contents) <= 4
    assert study.merged == 7 - len(contents)
    assert study.merged and any("draw the same case" in w for w in study.warnings)


def test_many_samples_of_a_few_choices_say_their_repeats_in_a_few_lines(tmp_path):
    # A new user's hands: 5000 samples of two choices printed a warning per case, each
    # listing every repeat: 29 kB.
    spec = _Spec(tmp_path, "samples:\n  count: 5000\n  seed: 1\n  fields:\n"
                           "    disturbances.noise_seed: {choices: [0, 1, 2, 3, 4, 5, 6, 7]}\n")
    study = LoadStudySpec(spec)
    assert len(study.cases) == 8 and study.merged == 5000 - 8
    repeats = [w for w in study.warnings if "draw" in w]
    assert len(repeats) == 5 + 1, repeats
    assert "and 3 more cases drawn more than once (4992 samples in all are repeats" in (
        repeats[-1])
    # The line for the rest lists no indices.
    assert len(repeats[-1]) < 300, repeats[-1]


def test_a_sample_count_beyond_the_case_cap_is_refused_before_drawing(tmp_path):
    # A new user's hands: count 10^8 drew for minutes (killed at 180 s) before its cases
    # were counted; 10^6 took 20 s and 777 MB to be refused.
    spec = _Spec(tmp_path, "samples:\n  count: 100000000\n  seed: 1\n  fields:\n"
                           "    controller.k_roll: {low: 4.0, high: 8.0}\n")
    with pytest.raises(SpecError, match=r"samples.count 100000000 is more than 10000 "
                                        r"cases: draw fewer, or allow them with "
                                        r"--max-cases N"):
        LoadStudySpec(spec)


def test_a_run_case_sent_by_value_runs_on_a_worker_without_its_file():
    # A function defined in __main__ (a benchmark run with -m) reaches a worker by value:
    # its source is in linecache under a name no file has ("<dynamic-code>"). Its worker
    # read that "file" for the fingerprint, and `make results` failed every case.
    import linecache

    source = 'def RunByValue(case):\n    return {"value": case}\n'
    name = "<dynamic-code>"
    linecache.cache[name] = (len(source), None, source.splitlines(True), name)
    namespace = {"__name__": "not_importable_here"}
    exec(compile(source, name, "exec"), namespace)
    run_case = namespace["RunByValue"]
    outcome = engine.RunOne(run_case, 2.0)
    assert outcome["error"] is None and outcome["result"] == {"value": 2.0}
    # What the worker ran with is the package's code, the client's own.
    assert outcome["code"] == engine.PackageFingerprint()
    assert engine.CodeFingerprint(run_case) == engine.CodeFingerprint(None)


def test_a_cluster_without_workers_is_given_up_after_the_worker_wait(tmp_path, monkeypatch):
    from distributed import Client, LocalCluster

    monkeypatch.setattr(engine, "WORKER_CHECK_S", 0.2, raising=False)
    lines = []
    with LocalCluster(n_workers=1, processes=False, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        # One case done with the worker there: it is kept and handed back.
        RunStudy([Number(2.0)], Square, tmp_path, scheduler=client, progress=False,
                 fingerprint="f")
        cluster.scale(0)
        deadline = time.monotonic() + 20
        while engine._WorkerCount(client) and time.monotonic() < deadline:
            time.sleep(0.05)
        start = time.monotonic()
        with pytest.raises(engine.NoWorkers, match=r"no workers for .*worker wait 0\.6 s"
                           r".*: 1 of 2 cases not run") as raised:
            RunStudy([Number(2.0), Number(3.0)], Square, tmp_path, scheduler=client,
                     progress=False, notice=lines.append, worker_wait=0.6,
                     fingerprint="f")
        waited = time.monotonic() - start
        # Its case was cancelled on the cluster, not left queued there.
        assert not client.processing() or not any(client.processing().values())
    assert [r["case"]["x"] for r in raised.value.records] == [2.0]
    # It waited the worker wait (from the submission), not for ever; the bound is the
    # test's guard against waiting for ever, not a speed claim.
    assert waited >= 0.6 and waited < 15, waited
    assert "0 workers; waiting" in lines[0]


def test_sweep_worker_wait_writes_the_finished_cases_and_exits_2(tmp_path, monkeypatch,
                                                                    capsys):
    records = [{"case_id": "a", "label": "x", "case": {}, "result": None, "error": None}]

    def NoWorkersAtAll(*args, **kwargs):
        assert kwargs["worker_wait"] == 1.5
        raise engine.NoWorkers("scheduler tcp://h:1 has had no workers for 2 s (worker "
                               "wait 1.5 s): 3 of 4 cases not run", records)

    written = []
    monkeypatch.setattr(engine, "RunStudy", NoWorkersAtAll)
    monkeypatch.setattr(sweep, "_WriteTable",
                        lambda study, out, recs: written.append(recs) or [out / "study.md"])
    spec = _Spec(tmp_path, "grid:\n  path.speed: [0.004, 0.006]\n")
    code = sweep.main([str(spec), "--out", str(tmp_path / "out"), "--worker-wait", "1.5"])
    err = capsys.readouterr().err
    assert code == 2
    assert written == [records]
    assert "no workers for 2 s" in err and "study.md" in err and "run again" in err


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_sweep_refuses_a_worker_wait_that_is_not_a_time(tmp_path, capsys, value):
    spec = _Spec(tmp_path, "grid:\n  path.speed: [0.004, 0.006]\n")
    assert sweep.main([str(spec), "--out", str(tmp_path / "out"), "--worker-wait",
                       value]) == 2
    assert "--worker-wait must be a number of seconds > 0" in capsys.readouterr().err


def test_no_scheduler_at_the_address_is_said_at_once(tmp_path):
    # New-user audit: a refused connection on this machine waited Dask's full 20 s, and
    # a host name with no address was "Timed out trying to connect".
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    for address, said in ((f"tcp://127.0.0.1:{port}", "nothing listens there"),
                          ("tcp://nosuchhost.invalid:8786", "has no address")):
        start = time.monotonic()
        with pytest.raises(ConnectionError, match=said):
            RunStudy([Number(1.0)], Square, tmp_path / "study", scheduler=address,
                     progress=False)
        assert time.monotonic() - start < 10.0
        # Nothing ran, nothing is left (an empty cases/ was).
        assert not (tmp_path / "study").exists()


def test_a_study_the_scheduler_refused_leaves_no_folder_behind(tmp_path, capsys):
    # Third new-user round: through the command the folder was made and stamped before
    # the cluster was asked, and stayed, study_spec.json in it, claiming the study.
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    spec = _Spec(tmp_path, "grid:\n  path.speed: [0.004, 0.006]\n")
    out = tmp_path / "new"
    assert sweep.main([str(spec), "--out", str(out), "--scheduler",
                       f"tcp://127.0.0.1:{port}"]) == 2
    assert "nothing listens there" in capsys.readouterr().err
    assert not out.exists()
    # A folder that was there keeps what it held, and gets no stamp of this study.
    kept = tmp_path / "kept"
    (kept / "notes").mkdir(parents=True)
    assert sweep.main([str(spec), "--out", str(kept), "--scheduler",
                       f"tcp://127.0.0.1:{port}"]) == 2
    assert sorted(p.name for p in kept.iterdir()) == ["notes"]


@pytest.mark.parametrize("travel, inert", [("tool_axis", True), ("tool_plane", False)])
def test_a_heading_swept_under_tool_axis_is_said_to_change_nothing(tmp_path, travel, inert):
    # New-user audit: hold, follow and reverse under tool_axis gave three identical
    # cases without a word, where `simulate --heading` warns.
    spec = _Spec(tmp_path, f"set: {{controller.travel: {travel}}}\n"
                           "grid: {controller.heading: [hold, follow, reverse]}\n")
    study = LoadStudySpec(spec)
    said = [w for w in study.warnings
            if "controller.heading has no effect in any case of this study" in w]
    assert bool(said) is inert, study.warnings
    if inert:
        assert "controller.travel tool_axis does not use it" in said[0]


def test_the_shipped_example_is_found_by_name_and_an_unknown_name_is_said(tmp_path, capsys):
    # Third new-user round: from a wheel the README's benchmarks/sweep_example.yaml did
    # not exist. The example ships in models/studies, and sweep takes its name.
    from drake_pathfollow.models import ShippedStudyFile, ShippedStudyNames

    assert "sweep_example" in ShippedStudyNames()
    assert ShippedStudyFile("sweep_example") == ShippedStudyFile("sweep_example.yaml")
    assert ShippedStudyFile("models/studies/sweep_example") is None  # a path, not a name
    study = LoadStudySpec(ShippedStudyFile("sweep_example"))
    assert len(study.cases) == 6
    assert sweep.main(["no_such_study", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert ("no_such_study: no such study spec file, nor a shipped study of that name "
            "(sweep_example)") in err
    assert not (tmp_path / "out").exists()
