"""A study's inputs: the points files its cases read (part of each case's id), the spec
file read with the scenario loader's protections, its --out checked before anything runs,
and an interrupted sweep that still writes the table of the cases it finished
(drake_pathfollow.studies, runs.sweep)."""

import csv
import dataclasses
import hashlib
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drake_pathfollow.path import SavePoints
from drake_pathfollow.runs import sweep
from drake_pathfollow.scenario import MAX_SCENARIO_FILE_BYTES
from drake_pathfollow.studies.engine import CaseContent, CaseId, RunStudy
from drake_pathfollow.studies.spec import LoadStudySpec, SpecError

CLI = [sys.executable, "-m", "drake_pathfollow.cli"]
# An address space an alias bomb's expansion (gigabytes) cannot fit in, but the CLI can.
_MEMORY_LIMIT = 2 << 30
FINGERPRINT = "test-fingerprint"


def Stroke(filename, y=-0.05):
    """A 40 mm stroke in reach of the IRB 120 (as tests/test_bad_inputs.py's)."""
    x = np.linspace(0.34, 0.38, 21)
    SavePoints(filename, np.column_stack([x, np.full_like(x, y), np.full_like(x, 0.12)]))
    return filename


def _Spec(folder: Path, text: str, name: str = "spec.yaml") -> Path:
    (folder / name).write_text(text)
    return folder / name


def _LimitMemory():
    resource.setrlimit(resource.RLIMIT_AS, (_MEMORY_LIMIT, _MEMORY_LIMIT))


def SweepRefused(*arguments, timeout=60):
    """Runs ``drake-pathfollow sweep`` in its own process; its one error line, once it
    exited 2 without a traceback."""
    try:
        result = subprocess.run([*CLI, "sweep", *map(str, arguments)], capture_output=True,
                                text=True, timeout=timeout, preexec_fn=_LimitMemory,
                                check=False)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"sweep {arguments} did not end within {timeout} s")
    assert "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.splitlines()
    assert result.returncode == 2 and len(lines) == 1, (result.returncode, result.stderr)
    return lines[0]


# 1. The points file a case reads is part of the case.

FILE_SPEC = """\
set: {workpiece: none, path.source: file, path.file: scan.csv}
grid: {path.speed: [0.02]}
"""


def test_a_case_that_reads_a_points_file_changes_id_when_its_bytes_change(tmp_path):
    scan = Stroke(tmp_path / "scan.csv")
    spec = _Spec(tmp_path, FILE_SPEC)
    (before,) = LoadStudySpec(spec).cases
    assert before.input_files == {
        str(scan): hashlib.sha256(scan.read_bytes()).hexdigest()}
    # Same name, same size class, other points: the old code loaded the old result.
    Stroke(scan, y=-0.06)
    (after,) = LoadStudySpec(spec).cases
    assert after.scenario_yaml == before.scenario_yaml
    assert CaseId(after) != CaseId(before)
    # The same bytes again: the same id (the cache still works).
    Stroke(scan, y=-0.05)
    assert CaseId(LoadStudySpec(spec).cases[0]) == CaseId(before)


def test_the_base_scenarios_points_file_is_hashed_where_the_scenario_loader_finds_it(
        tmp_path):
    # The base scenario's relative path.file is the scenario's folder's, not the spec's.
    (tmp_path / "cell").mkdir()
    scan = Stroke(tmp_path / "cell" / "scan.csv")
    Stroke(tmp_path / "scan.csv", y=-0.06)  # a decoy where the spec is
    (tmp_path / "cell" / "base.yaml").write_text(
        "workpiece: none\npath: {source: file, file: scan.csv, speed: 0.02}\n")
    spec = _Spec(tmp_path, "scenario: cell/base.yaml\ngrid: {path.speed: [0.02, 0.03]}\n")
    cases = LoadStudySpec(spec).cases
    digest = hashlib.sha256(scan.read_bytes()).hexdigest()
    assert [c.input_files for c in cases] == [{str(scan.resolve()): digest}] * 2
    ids = [CaseId(c) for c in cases]
    Stroke(scan, y=-0.04)
    assert not set(ids) & {CaseId(c) for c in LoadStudySpec(spec).cases}


def test_a_generated_path_reads_no_file(tmp_path):
    spec = _Spec(tmp_path, "grid: {path.speed: [0.02]}\n")
    assert LoadStudySpec(spec).cases[0].input_files == {}


def test_the_worker_refuses_a_file_changed_since_the_study_was_loaded(tmp_path):
    scan = Stroke(tmp_path / "scan.csv")
    (case,) = LoadStudySpec(_Spec(tmp_path, FILE_SPEC)).cases
    case.CheckInputFiles()
    Stroke(scan, y=-0.06)
    with pytest.raises(ValueError, match=r"scan\.csv: the file changed since the study "
                                         "was loaded"):
        sweep.RunScenarioCase(case)


@dataclasses.dataclass
class Reader:
    """A case that reads one input on the client (``key``; None: none)."""

    index: int
    key: str | None
    received: bytes | None = None

    def InputKeys(self):
        return [] if self.key is None else [self.key]

    def ReadInput(self, key):
        READS.append(key)
        return None if key == "unreadable" else f"bytes of {key}".encode()

    def WithInputs(self, inputs):
        return dataclasses.replace(self, received=inputs[self.key])


READS = []


def RunReader(case: Reader) -> dict:
    return {"metrics": {"received": None if case.received is None
                        else case.received.decode()}}


def test_each_input_a_case_reads_is_sent_once_to_the_worker_that_runs_it(tmp_path):
    from distributed import Client, LocalCluster

    READS.clear()
    cases = [Reader(0, "a"), Reader(1, "a"), Reader(2, "b"), Reader(3, None),
             Reader(4, "unreadable")]
    with LocalCluster(n_workers=1, processes=False, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        result = RunStudy(cases, RunReader, tmp_path, scheduler=client, progress=False,
                          fingerprint=FINGERPRINT)
    assert [r["result"]["metrics"]["received"] for r in result.records] == [
        "bytes of a", "bytes of a", "bytes of b", None, None]
    # Read once each, however many cases read it.
    assert sorted(READS) == ["a", "b", "unreadable"]


def test_a_worker_without_the_clients_points_file_runs_its_case_from_the_bytes_sent(
        tmp_path, monkeypatch):
    # A worker on another machine has nothing at the client's path (the old code
    # documented "at the same absolute path on the workers"): here the file is gone once
    # the client has read it, and the case runs from the copy the worker was sent.
    from distributed import Client, LocalCluster

    from drake_pathfollow.studies.spec import INPUT_COPIES_DIR, ScenarioCase

    scan = Stroke(tmp_path / "scan.csv")
    original = scan.read_bytes()
    read = ScenarioCase.ReadInput

    def ReadThenRemove(case, key):
        content = read(case, key)
        if scan.exists():
            scan.rename(tmp_path / "elsewhere.csv")
        return content

    monkeypatch.setattr(ScenarioCase, "ReadInput", ReadThenRemove)
    # Smoothed over less than the points' spacing supports, for a warning that names
    # the file in the run.
    with pytest.warns(UserWarning, match="path.smoothing 1 mm is less than"):
        study = LoadStudySpec(_Spec(tmp_path, FILE_SPEC.replace(
            "path.file: scan.csv}", "path.file: scan.csv, path.smoothing: 0.001}")))
    with LocalCluster(n_workers=1, processes=False, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        result, _ = sweep.RunSweep(study, tmp_path / "out", scheduler=client,
                                   progress=False, fingerprint=FINGERPRINT)
    assert not scan.exists()
    (record,) = result.records
    assert record["error"] is None and record["result"]["error"] is None, record
    assert record["result"]["metrics"]["path_completed"] is True
    # The record names the client's file; the worker read its copy of the same bytes.
    assert record["case"]["input_files"] == {str(scan): hashlib.sha256(original).hexdigest()}
    # The run's warnings are in the result, naming the client's file, not the copy.
    warned = record["result"]["warnings"]
    assert any(w.startswith(f"{scan}: path.smoothing 1 mm is less than") for w in warned)
    assert not any(INPUT_COPIES_DIR in w for w in warned), warned
    (case,) = study.cases
    copy = Path(case.WithInputs({case.InputKeys()[0]: original}).local_files[str(scan)])
    assert copy.name == "scan.csv" and copy.read_bytes() == original
    # Bytes that are not those sent are refused on the worker, not run.
    with pytest.raises(ValueError, match="not those sent"):
        case.WithInputs({case.InputKeys()[0]: original + b"\n"})


# 2, 3. The spec file is read as a scenario file is.

def test_an_alias_in_a_spec_is_refused_with_its_line(tmp_path):
    # A harmless one; the old loader expanded it (and a nested one until memory ran out).
    spec = _Spec(tmp_path, "set: {start_offset: &v [0.0, 0.0, 0.01]}\n"
                           "grid: {X_WP.rpy: [*v]}\n")
    with pytest.raises(SpecError, match=r"spec\.yaml line 2: YAML aliases \(\*v\) are not "
                                        "accepted in a study spec"):
        LoadStudySpec(spec)


def test_a_billion_laughs_spec_is_refused_before_it_expands(tmp_path):
    names = "abcdefghi"
    lines = ["grid:", "  initial_joints:", f"    - &{names[0]} [{','.join(['1'] * 10)}]"]
    for previous, name in zip(names, names[1:]):
        lines.append(f"    - &{name} [{','.join([f'*{previous}'] * 10)}]")
    spec = _Spec(tmp_path, "\n".join(lines) + "\n")
    assert spec.stat().st_size < 600
    error = SweepRefused(spec, "--out", tmp_path / "out", timeout=30)
    assert "spec.yaml line 4" in error and "alias" in error


def test_a_fifo_spec_is_refused_not_waited_on(tmp_path):
    spec = tmp_path / "spec.yaml"
    os.mkfifo(spec)
    error = SweepRefused(spec, "--out", tmp_path / "out", timeout=30)
    assert str(spec) in error and "must be a regular file" in error


def test_a_binary_spec_is_one_line_not_a_decode_traceback(tmp_path):
    spec = tmp_path / "spec.yaml"
    spec.write_bytes(b"\xff\xfe\x00grid")
    with pytest.raises(SpecError, match=r"spec\.yaml: not UTF-8 text \(byte 0\): a study "
                                        "spec is a YAML file"):
        LoadStudySpec(spec)


def test_a_spec_larger_than_a_scenario_may_be_is_refused_unread(tmp_path):
    spec = tmp_path / "spec.yaml"
    with open(spec, "wb") as f:
        f.truncate(MAX_SCENARIO_FILE_BYTES + 1)  # sparse: no disk used
    with pytest.raises(SpecError, match=f"spec\\.yaml: .*{MAX_SCENARIO_FILE_BYTES} bytes"):
        LoadStudySpec(spec)


def test_a_key_given_twice_in_a_spec_is_refused_with_its_line(tmp_path):
    spec = _Spec(tmp_path, "scenario: helix\ngrid: {path.speed: [0.01]}\n"
                           "grid: {path.speed: [0.02]}\n")
    with pytest.raises(SpecError, match=r"spec\.yaml line 3: the key 'grid' is given twice "
                                        r"in one mapping \(first on line 2\)"):
        LoadStudySpec(spec)
    spec = _Spec(tmp_path, "grid:\n  path.speed: [0.01]\n  path.speed: [0.02]\n")
    with pytest.raises(SpecError, match=r"line 3: the key 'path\.speed' is given twice"):
        LoadStudySpec(spec)


def test_an_empty_spec_says_so(tmp_path):
    spec = _Spec(tmp_path, "# nothing yet\n")
    with pytest.raises(SpecError, match=r"spec\.yaml: the spec file is empty"):
        LoadStudySpec(spec)


def test_a_spec_reads_exponent_numbers_as_a_scenario_does(tmp_path):
    # YAML 1.2's 1e-2, a float in a scenario file, was the string '1e-2' in a spec.
    spec = _Spec(tmp_path, "grid: {path.speed: [1e-2, 2e-2]}\n")
    assert [c.overrides["path.speed"] for c in LoadStudySpec(spec).cases] == [0.01, 0.02]


# 6. --out is checked before anything runs.

def test_an_out_that_is_a_file_is_refused_with_one_line(tmp_path, capsys):
    from drake_pathfollow.cli import main

    spec = _Spec(tmp_path, "grid: {path.speed: [0.02]}\n")
    afile = tmp_path / "afile"
    afile.write_text("keep me\n")
    assert main(["sweep", str(spec), "--out", str(afile)]) == 2
    error = capsys.readouterr().err
    assert error == f"drake-pathfollow sweep: --out {afile}: exists and is not a folder\n"
    assert afile.read_text() == "keep me\n"
    assert main(["sweep", str(spec), "--out", str(afile / "study")]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "cannot create the folder" in error
    (tmp_path / "study").mkdir()
    (tmp_path / "study" / "cases").write_text("not a folder\n")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "study")]) == 2
    assert "cases there is not a folder" in capsys.readouterr().err


# 7. An interrupted sweep keeps what it finished, and says it in a line.

METRICS = {"path_completed": True, "cross_track_rms_m": 1e-4,
           "tracking_cross_track_rms_m": 2e-4, "speed_mean_mps": 0.02,
           "speed_target_mps": 0.02}


def test_an_interrupted_sweep_writes_the_table_of_the_cases_it_finished(tmp_path):
    spec = LoadStudySpec(_Spec(tmp_path, "grid: {path.speed: [0.02, 0.03]}\n"))
    out = tmp_path / "out"
    (out / "cases").mkdir(parents=True)
    first = spec.cases[0]
    # The first case finished in an earlier run; the second is still to run.
    record = {"case_id": CaseId(first), "label": first.label, "case": CaseContent(first),
              "fingerprint": FINGERPRINT, "result": {"metrics": METRICS, "error": None},
              "error": None, "wall_s": 1.0, "worker": "test"}
    (out / "cases" / f"{CaseId(first)}.json").write_text(json.dumps(record))

    def CtrlC(progress):
        raise KeyboardInterrupt  # as Ctrl-C arrives while the study waits

    with pytest.raises(KeyboardInterrupt) as interrupted:
        sweep.RunSweep(spec, out, progress=CtrlC, fingerprint=FINGERPRINT)
    assert isinstance(interrupted.value, sweep.SweepInterrupted)
    assert [r["case_id"] for r in interrupted.value.records] == [CaseId(first)]
    with open(out / "study.csv") as stream:
        rows = list(csv.DictReader(stream))
    assert [(r["label"], float(r["cross_track_rms_m"])) for r in rows] == [
        (first.label, METRICS["cross_track_rms_m"])]
    assert "interrupted: 1 of them finished" in (out / "study.md").read_text()
    assert {out / "study.csv", out / "study.md", out / "study.json"} <= set(
        interrupted.value.files)


@dataclasses.dataclass
class Nap:
    index: int
    seconds: float
    folder: str


def RunNap(case: Nap) -> dict:
    (Path(case.folder) / f"started_{case.index}").touch()
    time.sleep(case.seconds)
    return {"metrics": {"index": case.index}}


def test_an_interrupted_study_cancels_the_cases_not_started(tmp_path):
    from distributed import Client, LocalCluster

    marks = tmp_path / "marks"
    marks.mkdir()
    cases = [Nap(0, 0.0, str(marks)), Nap(1, 1.0, str(marks)), Nap(2, 1.0, str(marks)),
             Nap(3, 1.0, str(marks))]

    def CtrlC(progress):
        if progress.record is not None:
            raise KeyboardInterrupt

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=":0") as cluster, Client(cluster) as client:
        with pytest.raises(KeyboardInterrupt):
            RunStudy(cases, RunNap, tmp_path / "study", scheduler=client, progress=CtrlC,
                     fingerprint=FINGERPRINT)
        # One thread: case 1 may have started before the interruption; 2 and 3 are
        # cancelled, never run (the old code left them queued: they ran after it).
        time.sleep(3.5)
        started = sorted(p.name for p in marks.iterdir())
        assert started in (["started_0"], ["started_0", "started_1"]), started


def test_the_study_table_shows_list_metrics_in_their_unit_and_reasons_below(tmp_path):
    from drake_pathfollow.studies.table import WriteStudyTable

    never = "never converged: the cross-track error was still 0.0013 m > 0.0005 m"
    records = [
        {"case_id": "a", "label": "speed=0.02", "case": {"overrides": {"path.speed": 0.02}},
         "result": {"metrics": {"joint_range_rad": [0.0946, 0.5], "cross_track_rms_m": None,
                                "speed_mean_mps": None,
                                "reasons": {"cross_track_rms_m": never,
                                            "speed_mean_mps": never}}}},
        {"case_id": "b", "label": "speed=0.008", "case": {"overrides": {"path.speed": 0.008}},
         "result": {"metrics": {"joint_range_rad": [0.1, 0.2], "cross_track_rms_m": 1e-6,
                                "speed_mean_mps": 0.008}}}]
    WriteStudyTable(tmp_path, records, ["path.speed"])
    text = (tmp_path / "study.md").read_text()
    # joint_range_rad's column is in mrad: its lists too (it showed radians).
    assert "[94.6, 500]" in text and "[100, 200]" in text
    # The reason once, below the table, naming both metrics it empties; not in a cell.
    table = [line for line in text.splitlines() if line.startswith("|")]
    assert not any(never in line for line in table)
    assert (f"- speed=0.02: cross_track_rms_m, speed_mean_mps: {never}"
            in text.splitlines())
    # The csv keeps every value as it was.
    assert "reasons" in (tmp_path / "study.csv").read_text().splitlines()[0]
