"""`run` logs its move to the start pose: log.csv (as it goes) and log.npz hold the
approach's rows before the path's, told apart by their ``phase`` (0 approach, 1 path),
and metrics' ``samples`` counts them all; the metrics about the path (tracking, speed,
the start offset) are still the path's alone (DESIGN.md §6)."""

import csv
import json

import numpy as np
import pytest

from drake_pathfollow.analysis.run_log import RunLog
from drake_pathfollow.models import HomePositions, ModelsDirectory
from drake_pathfollow.runs.run_on_robot import RunScenario
from drake_pathfollow.scenario import LoadScenario

from test_run_end_on_robot import RUN_NOISE, LagRobot, Run


def _Csv(filename):
    with open(filename, newline="") as f:
        rows = list(csv.DictReader(f))
    return rows


def test_the_approach_is_logged_before_the_path_and_the_metrics_are_the_paths(tmp_path):
    # The 7 mm gear flank on the kinematic station, the arm starting at its home pose.
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "gear_flank.yaml")
    scenario.station.kinematic = True
    result = RunScenario(scenario, out_dir=tmp_path, realtime=False, save_figures=False)
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    rows = _Csv(tmp_path / "log.csv")
    phase = np.array([float(row["phase"]) for row in rows])
    approach = int(np.count_nonzero(phase == 0))
    # The approach first, then the path, every row of each.
    assert approach > 0 and np.all(phase[:approach] == 0) and np.all(phase[approach:] == 1)
    # The first row is the arm at home, where the move began.
    q_first = np.array([float(rows[0][f"q_{i}"]) for i in range(6)])
    np.testing.assert_allclose(q_first, HomePositions(scenario.robot), atol=1e-6)
    with np.load(tmp_path / "log.npz") as npz:
        np.testing.assert_array_equal(npz["phase"], phase)
        assert len(npz["t"]) == len(rows)
    # RunLog reads the file (all rows).
    assert len(RunLog.LoadNpz(tmp_path / "log.npz").t) == len(rows)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["samples"] == len(rows)
    # The path's metrics are of the path's rows: it starts 10 mm beside the path (the
    # start offset; from home the tool is much farther), and lasts as long as they do.
    path_t = np.array([float(row["t"]) for row in rows])[phase == 1]
    assert m["initial_offset_m"] == pytest.approx(0.010, abs=0.5e-3)
    assert m["run_duration_s"] == pytest.approx(path_t[-1] - path_t[0], abs=1e-6)
    assert len(result.log.t) == len(path_t)
    # (log.csv has 9 significant digits.)
    np.testing.assert_allclose(result.log.t, path_t, rtol=1e-8)


def test_a_robot_stopping_during_the_approach_leaves_the_approach_logged(tmp_path):
    # EGM motion stops (mciState STOPPED) 0.2 s into the move: the run ends before the
    # path, but what the move did is in the log.
    robot = LagRobot(HomePositions("irb120"), noise=RUN_NOISE)
    lines = []
    started = {}

    def Stopping(r):
        if any(line.startswith("moving to the start pose") for line in lines):
            started.setdefault("at", len(r.answers))
            return len(r.answers) - started["at"] > 50
        return False

    robot.Stop("mci_running", Stopping)
    result = Run(tmp_path, robot, lines)
    assert robot.stopped_at is not None, "the robot never stopped"
    assert isinstance(result, Exception), result
    out = tmp_path / "run"
    rows = _Csv(out / "log.csv")
    assert len(rows) > 50 and all(row["phase"] == "0" for row in rows)
    # The move was moving: its commanded speeds are in the log.
    v_command = np.array([[float(row[f"v_command_{i}"]) for i in range(6)] for row in rows])
    assert np.abs(v_command).max() > 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["samples"] == len(rows)
    # Shaped as every run's (new-user audit: ``reasons`` was a list and the contract's
    # keys were missing): each key null, its reason under ``reasons``.
    from drake_pathfollow.analysis.metrics import CONTRACT_KEYS
    assert isinstance(metrics["reasons"], dict)
    for key in CONTRACT_KEYS:
        assert key in metrics, key
        if key != "path_completed":
            assert metrics[key] is None, key
        assert metrics["reasons"][key] == "the run stopped before the path", key
    assert metrics["path_completed"] is False
    with np.load(out / "log.npz") as npz:
        assert len(npz["t"]) == len(rows) and np.all(npz["phase"] == 0)
