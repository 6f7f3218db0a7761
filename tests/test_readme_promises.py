"""Promises of README.md (and docs/real_cell.md) that had no test of their own, checked
as the README shows them: through the command line where it shows the command line.

Each test quotes the promise it checks. Every run here is short (the 7 mm gear flank on
the kinematic station, or a build that fails before anything runs)."""

import base64
import json
import re
import struct
import subprocess
import sys
import urllib.request

import numpy as np
import pytest

from drake_pathfollow.cli import main
from drake_pathfollow.models import GetRobotLimits, MakeRobotPlant, TcpFrame
from drake_pathfollow.path import SavePoints
from drake_pathfollow.analysis.run_log import RunLog
from drake_pathfollow.runs.run_on_robot import START_TOLERANCE, CheckAtStart, RunScenario
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.planning.start_pose import UnreachableError
from conftest import TRACKING_BOUND

CLI = [sys.executable, "-m", "drake_pathfollow.cli"]
# A start 2 mm beside the flank instead of 10 mm: the tool is on the path sooner, and the
# run (which only has to complete here) is 4.5 s of motion instead of 8.5 s.
NEAR_START = ["--start-offset", "0", "-0.002", "0"]


def _RobotPosition(robot: str, q) -> np.ndarray:
    """p_WE of the TCP for joint angles ``q`` on ``robot``'s model."""
    plant = MakeRobotPlant(robot)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    return plant.CalcRelativeTransform(context, plant.world_frame(),
                                       TcpFrame(plant)).translation()


# README, "Using it": "Options: `--speed` (m/s), `--robot irb120|irb1200`, ..."; and
# "`blade_sanding_irb1200` (the same job on a larger arm)". In closed loop, the whole
# contract start (10 mm beside the path): the path completes on the IRB 1200 within the
# contract's tracking bound.
def test_simulate_with_robot_irb1200_completes_a_short_path(kinematic_gear_flank, tmp_path,
                                                           capsys):
    assert main(["simulate", str(kinematic_gear_flank), "--robot", "irb1200",
                 "--out", str(tmp_path)]) == 0, capsys.readouterr()
    assert "done: path completed" in capsys.readouterr().out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["path_completed"] is True, metrics["reasons"]
    assert metrics["initial_offset_m"] == pytest.approx(0.010, abs=0.5e-3)
    assert metrics["tracking_cross_track_max_m"] <= TRACKING_BOUND
    assert metrics["limit_events"] == 0
    # metrics.json does not name the robot; the log shows which arm moved: the logged
    # TCP positions are the IRB 1200's forward kinematics of the logged joint angles
    # (the IRB 120's puts the tool 14 cm away), and the joints stayed in its limits.
    log = RunLog.LoadNpz(tmp_path / "log.npz")
    samples = range(0, len(log.t), 100)
    for robot, matches in (("irb1200", True), ("irb120", False)):
        error = max(np.linalg.norm(_RobotPosition(robot, log.q[k]) - log.p_WE[k])
                    for k in samples)
        assert (error < 1e-9) == matches, (robot, error)
    plant = MakeRobotPlant("irb1200")
    limits = GetRobotLimits(plant, plant.GetJointByName("joint_1").model_instance())
    assert np.all(log.q >= limits.position_lower) and np.all(log.q <= limits.position_upper)
    assert np.all(np.abs(log.v) <= limits.velocity)


def _RecordedAnimation(html: str) -> tuple[set[bytes], float]:
    """The paths the recording in meshcat.html animates and the time its last frame
    shows, s: Meshcat embeds its commands as base64 msgpack; the recording is the
    `set_animation` command (keyframes numbered at `fps`)."""
    commands = [base64.b64decode(blob) for blob in re.findall(
        r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)]
    animations = [c for c in commands if b"\xadset_animation" in c[:32]]
    assert len(animations) == 1, f"{len(animations)} set_animation commands"
    animation = animations[0]
    paths = set(re.findall(rb"/drake/[\w/]+", animation))
    (fps,) = {struct.unpack(">d", m)[0]
              for m in re.findall(rb"\xa3fps\xcb(.{8})", animation, re.S)}
    frames = [int.from_bytes(m.group(1) or m.group(2) or m.group(3), "big")
              for m in re.finditer(rb"\xa4time(?:\xcd(..)|\xcc(.)|([\x00-\x7f]))",
                                   animation, re.S)]
    return paths, max(frames) / fps


# README, "Using it": "`.venv/bin/drake-pathfollow simulate
# models/scenarios/blade_sanding.yaml --meshcat   # live view on localhost`"; and in the
# outputs' table: "`meshcat.html` | an interactive 3D recording of the run; open it in
# any browser". With --meshcat the URL is printed, serves the viewer while the run goes,
# and meshcat.html is still written with the whole run in it.
def test_meshcat_prints_the_live_view_and_still_writes_the_recording(kinematic_gear_flank,
                                                                    tmp_path):
    process = subprocess.Popen(
        [*CLI, "simulate", str(kinematic_gear_flank), *NEAR_START, "--meshcat",
         "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        for line in process.stdout:
            lines.append(line)
            match = re.match(r"live view: (http://localhost:\d+)\s*$", line)
            if match:
                break
        assert match, "".join(lines)
        # The live view serves while the run goes (no proxy for localhost).
        opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
        with opener.open(match.group(1), timeout=10) as response:
            assert response.status == 200
            assert "meshcat" in response.read().decode(errors="replace").lower()
        out, err = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, err
    assert "done: path completed" in out
    assert str(tmp_path / "meshcat.html") in out
    html = (tmp_path / "meshcat.html").read_text()
    assert "<html" in html[:2000].lower()
    paths, last_frame = _RecordedAnimation(html)
    # The arm (every link), tool and workpiece are in the recording, and it covers the
    # whole run (keyframes at 64 fps).
    assert {f"/drake/station/abb_irb120/link_{i}".encode() for i in range(1, 7)} <= paths
    assert b"/drake/station/sanding_tool/sanding_tool" in paths
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert last_frame == pytest.approx(metrics["run_duration_s"], abs=0.05)


# A gently curved 40 mm stroke on a plane 0.12 m up, in the IRB 120's reach, and a 0.6 m
# stroke on the same plane from the same start that leaves its reach (0.58 m) on the way.
def _Stroke(tmp_path, x_end: float, name: str):
    x = np.linspace(0.34, x_end, 21)
    points = np.column_stack([x, -0.05 + 0.1 * (x - 0.34) ** 2 / 0.04, np.full_like(x, 0.12)])
    if x_end > 0.4:
        points[:, 1] = -0.05  # straight: where it leaves the reach is plain
    filename = tmp_path / name
    SavePoints(filename, points, np.tile([0.0, 0.0, 1.0], (len(x), 1)))
    return filename


def _Numbers(text: str) -> list[float]:
    return [float(value) for value in text.split(",")]


# README, "Using it": "A start pose or a path the arm cannot reach fails before any
# motion, naming the point." Exit 2, the point's coordinates in the message, and nothing
# written into --out: no log.csv, no log.npz, no metrics.json (nothing ran). The same
# for `run`, which never waits for the robot then.
@pytest.mark.parametrize("command", ["simulate", "run"])
def test_an_unreachable_start_fails_before_any_motion_naming_the_point(command, tmp_path,
                                                                       capsys):
    stroke = _Stroke(tmp_path, 0.38, "stroke.csv")
    out = tmp_path / "out"
    extra = ["--listen", "127.0.0.1:0", "--connect-timeout", "30"] if command == "run" else []
    code = main([command, "--points", str(stroke), "--start-offset", "1", "0", "0",
                 "--out", str(out), *extra])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "the start pose is out of reach" in err
    # The point named: the path start (0.34, -0.05, 0.12) plus the 1 m offset along X_W.
    match = re.search(r"tool at \[([^\]]+)\] m", err)
    assert match, err
    np.testing.assert_allclose(_Numbers(match.group(1)), [1.34, -0.05, 0.12], atol=1e-4)
    assert not out.exists() or not any(out.iterdir()), list(out.iterdir())


@pytest.mark.parametrize("command", ["simulate", "run"])
def test_an_unreachable_path_point_fails_before_any_motion_naming_it(command, tmp_path,
                                                                    capsys):
    stroke = _Stroke(tmp_path, 0.94, "long.csv")
    out = tmp_path / "out"
    extra = ["--listen", "127.0.0.1:0", "--connect-timeout", "30"] if command == "run" else []
    code = main([command, "--points", str(stroke), "--speed", "0.02", "--out", str(out),
                 *extra])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    # The start is in reach: what fails is a point further along, named by its distance
    # along the path and its coordinates, on the path and past the arm's reach.
    assert "the start pose" not in err
    match = re.search(r"path is out of reach at .*\(([0-9.]+) m along it\), "
                      r"point \[([^\]]+)\] m in W", err)
    assert match, err
    along = float(match.group(1))
    point = _Numbers(match.group(2))
    assert 0.0 < along < 0.6
    np.testing.assert_allclose(point, [0.34 + along, -0.05, 0.12], atol=1e-3)
    # Over half a metre from the shoulder (0.29 m above the base): the IRB 120 reaches
    # 0.58 m to its wrist centre, with the tool held down onto the plane less.
    assert np.linalg.norm(np.subtract(point, [0.0, 0.0, 0.29])) > 0.5
    assert not out.exists() or not any(out.iterdir()), list(out.iterdir())


def test_run_on_robot_checks_the_reach_before_it_moves(kinematic_gear_flank, tmp_path):
    # The same through the library: RunScenario raises before it has touched the station
    # (the simulated arm would start at its home pose) and writes nothing: its output
    # folder is not even made (a refused run leaves the folder as it was).
    scenario = LoadScenario(filename=kinematic_gear_flank)
    scenario.start_offset = [1.0, 0.0, 0.0]
    with pytest.raises(UnreachableError, match=r"start pose is out of reach: tool at \["):
        RunScenario(scenario, out_dir=tmp_path / "out", realtime=False)
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def simulate_and_run(kinematic_gear_flank, tmp_path_factory):
    """The same short scenario through `drake-pathfollow simulate` and through the run
    sequence of `run` (RunScenario) on the simulated station: the two output folders."""
    simulate_out = tmp_path_factory.mktemp("simulate")
    assert main(["simulate", str(kinematic_gear_flank), *NEAR_START,
                 "--out", str(simulate_out)]) == 0
    scenario = LoadScenario(filename=kinematic_gear_flank)
    scenario.start_offset = [0.0, -0.002, 0.0]
    run_out = tmp_path_factory.mktemp("run")
    result = RunScenario(scenario, out_dir=run_out, realtime=False, save_figures=True)
    assert result.metrics["path_completed"], result.metrics["reasons"]
    return simulate_out, run_out


def _Files(folder) -> set[str]:
    return {f.name for f in folder.iterdir() if f.stat().st_size > 0}


# README, "Using it": "`run` waits for the robot (...), moves the arm in joint space from
# wherever it is to the start pose (...), follows the path, stops at the end and holds,
# and writes the same outputs as `simulate` but `meshcat.html`." (`drake-pathfollow run
# --help` says the same.) The same files, log columns and metrics keys otherwise.
def test_run_writes_the_outputs_of_simulate_but_meshcat_html(simulate_and_run, capsys):
    capsys.readouterr()
    simulate_out, run_out = simulate_and_run
    assert "meshcat.html" in _Files(simulate_out)
    assert _Files(run_out) == _Files(simulate_out) - {"meshcat.html"}
    # The same log columns and the same metrics, not only the same file names.
    header = (simulate_out / "log.csv").read_text().splitlines()[0]
    assert (run_out / "log.csv").read_text().splitlines()[0] == header
    with np.load(simulate_out / "log.npz") as simulated, np.load(run_out / "log.npz") as ran:
        assert sorted(ran.files) == sorted(simulated.files)
    simulated = json.loads((simulate_out / "metrics.json").read_text())
    ran = json.loads((run_out / "metrics.json").read_text())
    assert set(ran) == set(simulated)


# docs/real_cell.md, section 1 (the run): "The path starts only once every joint is
# within 0.01 rad of the start pose." (run_on_robot.START_TOLERANCE, which CheckAtStart
# applies by default.) 0.0099 rad off passes, 0.0101 rad off fails, on any joint, either
# way, and the message names that joint.
def test_the_start_tolerance_is_0_01_rad():
    assert START_TOLERANCE == 0.01


@pytest.mark.parametrize("joint", range(6))
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_check_at_start_passes_within_0_01_rad_and_names_the_joint_beyond(joint, sign):
    q_start = np.deg2rad([10.0, -20.0, 30.0, -40.0, 50.0, -60.0])
    q = q_start.copy()
    q[joint] += sign * 0.0099
    CheckAtStart(q, q_start)
    # Every joint 0.0099 rad off at once is still within the tolerance.
    CheckAtStart(q_start + sign * 0.0099, q_start)
    q[joint] = q_start[joint] + sign * 0.0101
    with pytest.raises(RuntimeError,
                       match=rf"joint {joint + 1} is 0\.58 deg from it after the move"):
        CheckAtStart(q, q_start)
    # The worst joint is named, also when the others are just inside.
    q_all = q_start + sign * 0.0099
    q_all[joint] = q_start[joint] + sign * 0.0101
    with pytest.raises(RuntimeError, match=rf"joint {joint + 1} is"):
        CheckAtStart(q_all, q_start)


def _Readme() -> str:
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    return " ".join(text.split())


def test_comments_in_a_points_csv_are_skipped(tmp_path):
    """README: "`#` starts a comment, on a line of its own or after the values, and
    blank lines are skipped"."""
    from drake_pathfollow.path import LoadPoints

    assert ("`#` starts a comment, on a line of its own or after the values, and blank "
            "lines are skipped") in _Readme()
    scan = tmp_path / "scan.csv"
    scan.write_text("# exported by the scanner\nx,y,z\n0.30,0,0.1  # first\n\n"
                    "0.31,0,0.1\n0.32,0,0.1 # third\n0.33,0,0.1\n")
    points, normals = LoadPoints(scan)
    np.testing.assert_array_equal(points[:, 0], [0.30, 0.31, 0.32, 0.33])
    assert normals is None


def test_a_relative_path_file_is_read_from_the_scenario_folder(tmp_path, monkeypatch):
    """README: "A relative `path.file` is read relative to the folder of the scenario
    file (of its target, for a symlink), not to the folder the command runs in"."""
    import argparse

    from drake_pathfollow.cli import ScenarioFromArguments
    from drake_pathfollow.planning.scenario_path import ScenarioPoints

    assert ("A relative `path.file` is read relative to the folder of the scenario file "
            "(of its target, for a symlink), not to the folder the command runs in"
            ) in _Readme()
    jobs = tmp_path / "jobs"
    (jobs / "scans").mkdir(parents=True)
    x = np.linspace(0.34, 0.38, 21)
    SavePoints(jobs / "scans" / "stroke.csv",
               np.column_stack([x, np.full_like(x, -0.05), np.full_like(x, 0.12)]))
    (jobs / "job.yaml").write_text("workpiece: none\npath: {source: file, "
                                   "file: scans/stroke.csv}\n")
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "job.yaml").symlink_to(jobs / "job.yaml")
    monkeypatch.chdir(tmp_path / "elsewhere")
    args = argparse.Namespace(
        scenario=tmp_path / "elsewhere" / "job.yaml", points=None, points_frame=None,
        speed=None, robot=None, start_offset=None, travel=None, heading=None,
        direction_law=None, scheme=None)
    scenario, base_dir = ScenarioFromArguments(args)
    assert base_dir == jobs
    points, _ = ScenarioPoints(scenario, base_dir=base_dir)
    np.testing.assert_allclose(points[:, 0], x)
