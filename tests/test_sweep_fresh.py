"""A fresh sweep replaces the earlier results, interrupted or not, and a study folder's
stamp (study_spec.json) that cannot be read is named as such (runs.sweep,
studies.engine)."""

import dataclasses
import json
import os
import signal
import time
from pathlib import Path

import pytest

from drake_pathfollow.runs import sweep
from drake_pathfollow.studies import engine
from drake_pathfollow.studies.engine import CaseId, RunStudy
from drake_pathfollow.studies.spec import LoadStudySpec

from tests.test_sweep_qa5 import _Seed

FINGERPRINT = "test-fingerprint"
SPEC_TEXT = "grid: {path.speed: [0.02, 0.03]}\n"


def _Spec(folder: Path, text: str = SPEC_TEXT, name: str = "spec.yaml") -> Path:
    (folder / name).write_text(text)
    return folder / name


def _CtrlCAtStart(*args, **kwargs):
    raise KeyboardInterrupt  # as Ctrl-C arrives while the cluster starts


def _Finished(out: Path, spec_file: Path) -> Path:
    """A study folder of spec_file with every case finished, and its table."""
    _Seed(out, spec_file)
    assert sweep.main([str(spec_file), "--out", str(out)]) == 0
    assert (out / "study.md").is_file() and (out / "study_path_speed.png").is_file()
    return out


# 1. --fresh: the earlier results no longer count once it starts.

def test_a_fresh_sweep_interrupted_leaves_no_earlier_result_to_load(tmp_path, monkeypatch,
                                                                     capsys):
    # Audit D4: interrupted before its cases finished, a --fresh run left the earlier
    # records in cases/ (and their table), and the next run said "0 run, 6 loaded".
    spec = _Spec(tmp_path)
    out = _Finished(tmp_path / "out", spec)
    before = {p.name: p.read_bytes() for p in (out / "cases").glob("*.json")}
    table = (out / "study.md").read_bytes()
    assert len(before) == 2
    capsys.readouterr()

    monkeypatch.setattr(engine, "_StartClient", _CtrlCAtStart)
    assert sweep.main([str(spec), "--out", str(out), "--fresh"]) == 130
    error = capsys.readouterr().err
    replaced = sorted(out.glob("replaced-*"))
    assert len(replaced) == 1 and replaced[0].is_dir(), sorted(out.iterdir())
    assert str(replaced[0]) in error
    # Nothing of the earlier run where a run, or the user, takes it for this one's.
    assert list((out / "cases").glob("*.json")) == []
    assert not any(p.exists() for p in sweep.StudyTableFiles(out))
    # Moved, not lost.
    assert {p.name: p.read_bytes() for p in (replaced[0] / "cases").glob("*.json")} == before
    assert (replaced[0] / "study.md").read_bytes() == table
    assert (replaced[0] / "study_path_speed.png").is_file()

    # The next plain run has every case to run: none is loaded (it was "2 loaded").
    with pytest.raises(KeyboardInterrupt) as interrupted:
        sweep.RunSweep(LoadStudySpec(spec), out, progress=False)
    assert interrupted.value.records == []


@dataclasses.dataclass
class Tagged:
    index: int


# What the runs of a case return, changed between the study's runs to tell them apart
# (an in-process cluster: the workers see the module's dict).
RUN = {"tag": "earlier"}


def RunTagged(case: Tagged) -> dict:
    return {"metrics": {"index": case.index, "tag": RUN["tag"]}}


def test_a_fresh_study_keeps_the_cases_it_finished_and_the_next_run_runs_the_rest(
        tmp_path, monkeypatch):
    from distributed import Client, LocalCluster

    cases = [Tagged(k) for k in range(3)]
    ids = [CaseId(case) for case in cases]
    out = tmp_path / "study"

    def CtrlCAfterOne(progress):
        if progress.record is not None:
            raise KeyboardInterrupt

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=":0") as cluster, Client(cluster) as client:
        first = RunStudy(cases, RunTagged, out, scheduler=client, progress=False,
                         fingerprint=FINGERPRINT)
        assert first.ran == 3
        monkeypatch.setitem(RUN, "tag", "fresh")
        with pytest.raises(KeyboardInterrupt):
            RunStudy(cases, RunTagged, out, scheduler=client, progress=CtrlCAfterOne,
                     fresh=True, fingerprint=FINGERPRINT)
        kept = {p.stem for p in (out / "cases").glob("*.json")}
        assert len(kept) == 1 and kept <= set(ids), kept
        monkeypatch.setitem(RUN, "tag", "after")
        after = RunStudy(cases, RunTagged, out, scheduler=client, progress=False,
                         fingerprint=FINGERPRINT)
    # The one case the fresh run finished is loaded; the other two run again (they
    # were loaded from the earlier run before).
    assert after.skipped_ids == sorted(kept, key=ids.index) and after.ran == 2
    tags = {r["case_id"]: r["result"]["metrics"]["tag"] for r in after.records}
    assert tags == {i: "fresh" if i in kept else "after" for i in ids}
    # The earlier run's records are kept beside, whole.
    (replaced,) = out.glob("replaced-*")
    earlier = {p.stem: json.loads(p.read_text())["result"]["metrics"]["tag"]
               for p in (replaced / "cases").glob("*.json")}
    assert earlier == {i: "earlier" for i in ids}


def test_ctrl_c_while_the_earlier_results_move_waits_until_they_all_moved(tmp_path):
    out = _Finished(tmp_path / "out", _Spec(tmp_path))
    moved = []
    with pytest.raises(KeyboardInterrupt):
        with sweep._SignalsHeld():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)  # where Python's own handler would have raised
            moved.append(engine.SetAsideRecords(out, also=sweep.StudyTableFiles(out)))
    assert moved and moved[0] is not None
    assert not any(p.exists() for p in sweep.StudyTableFiles(out))
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_fresh_study_of_an_empty_folder_moves_nothing(tmp_path):
    assert engine.SetAsideRecords(tmp_path / "new") is None
    (tmp_path / "new" / "cases").mkdir(parents=True)
    assert engine.SetAsideRecords(tmp_path / "new") is None
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == ["cases"]


# 2. A stamp that cannot be read is named, with a way out.

def test_an_unreadable_stamp_is_rewritten_when_every_record_is_of_this_spec(tmp_path,
                                                                           capsys):
    # Audit D6: '[1,2' in study_spec.json refused the folder as "the study of another
    # spec (?)", with no word of the file.
    spec = _Spec(tmp_path)
    out = _Finished(tmp_path / "out", spec)
    (out / sweep.STAMP).write_text("[1,2\n")
    capsys.readouterr()
    assert sweep.main([str(spec), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    warning = [line for line in captured.err.splitlines() if line.startswith("warning:")]
    assert len(warning) == 1, captured.err
    assert str(out / sweep.STAMP) in warning[0] and "unreadable" in warning[0]
    assert "not JSON: Expecting ',' delimiter: line 2 column 1" in warning[0]
    # The finished cases kept and loaded, the stamp this spec's again.
    assert "2 cases: 0 run, 2 loaded" in captured.out
    stamp = json.loads((out / sweep.STAMP).read_text())
    assert stamp["specs"] == [str(spec.resolve())]


def test_an_unreadable_stamp_beside_another_specs_records_is_refused_naming_it(
        tmp_path, monkeypatch, capsys):
    spec = _Spec(tmp_path)
    other = _Spec(tmp_path, "grid: {path.speed: [0.05]}\n", "other.yaml")
    out = _Finished(tmp_path / "out", spec)
    _Seed(out, other)
    (other_id,) = [CaseId(case) for case in LoadStudySpec(other).cases]
    (out / sweep.STAMP).write_text("[1,2\n")
    capsys.readouterr()
    assert sweep.main([str(spec), "--out", str(out)]) == 2
    error = capsys.readouterr().err.splitlines()
    assert len(error) == 1, error
    assert str(out / sweep.STAMP) in error[0] and "unreadable" in error[0]
    assert "Expecting ',' delimiter" in error[0] and "--fresh" in error[0]
    assert "another spec" not in error[0]
    assert (out / sweep.STAMP).read_text() == "[1,2\n"  # refused: nothing changed
    # The way out it names: --fresh sets every record there aside, the other spec's too.
    monkeypatch.setattr(engine, "_StartClient", _CtrlCAtStart)
    assert sweep.main([str(spec), "--out", str(out), "--fresh"]) == 130
    (replaced,) = out.glob("replaced-*")
    assert (replaced / "cases" / f"{other_id}.json").is_file()
    assert list((out / "cases").glob("*.json")) == []
    assert json.loads((out / sweep.STAMP).read_text())["specs"] == [str(spec.resolve())]
