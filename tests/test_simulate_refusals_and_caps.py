"""What `drake-pathfollow simulate` leaves in --out and says on the terminal when it
refuses a run or caps its speed, each run in its own process as a user starts it: a run
refused before it moves leaves the earlier run's outputs; a speed the path cannot reach
is said, with what capped it (issue #12). None of it runs against the wall clock (the
signals and the live view are in test_simulate_outputs.py)."""

import json
import re

import numpy as np
import pytest

from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.path import SavePoints
from test_simulate_outputs import OUTPUTS, Simulate


def _PeakOfShortPath(length, v, ramp_time):
    """The speed profile's peak on a path shorter than its ramp-in plus stop (v T): the
    ramp-in and the stop (the ramp played backwards in distance) meet half way, where
    each has covered length / 2 = v T (x³ − x⁴/2); the speed there is v (3x² − 2x³)
    (control/speed_profile.py)."""
    from scipy.optimize import brentq

    x = brentq(lambda x: x ** 3 - x ** 4 / 2 - length / (2 * v * ramp_time), 0.0, 1.0)
    return v * x * x * (3 - 2 * x)


def test_a_run_refused_before_it_moves_leaves_the_earlier_runs_outputs(
        kinematic_gear_flank, tmp_path):
    # QA8: a run refused before any motion (here an unreachable path) removed the
    # earlier run's outputs first (what a cell diagnoses from); they now stay as they
    # were, and are removed only once a run is about to start (test_inputs_qa8.py).
    out = tmp_path / "out"
    first = Simulate(kinematic_gear_flank, "--out", out)
    assert first.returncode == 0, first.stderr
    assert all((out / name).is_file() for name in OUTPUTS)
    # The user's own files in the folder are not the tool's to remove.
    (out / "notes.txt").write_text("mine\n")
    (out / "photo.png").write_text("mine\n")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    x = np.linspace(1.2, 1.3, 11)  # twice the IRB 120's reach: fails before the run
    SavePoints(tmp_path / "far.csv", np.column_stack([x, 0 * x, 0 * x + 0.1]))
    second = Simulate("--points", tmp_path / "far.csv", "--out", out)
    assert second.returncode == 2 and "out of reach" in second.stderr, second.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert "removed the earlier run's" not in second.stdout


def test_an_out_folder_holding_the_input_at_an_outputs_name_is_refused(tmp_path):
    # New-user QA: `--points log.csv --out .` replaced the user's scan with the run's
    # log, exit 0.
    name = "log.csv"
    x = np.linspace(0.30, 0.36, 13)
    points = tmp_path / name
    SavePoints(points, np.column_stack([x, 0 * x, 0 * x + 0.15]))
    scan = points.read_bytes()
    run = Simulate("--points", points, "--speed", "0.01", "--out", tmp_path)
    assert run.returncode == 2, run.stderr
    assert f"{name} there is the run's points file" in run.stderr, run.stderr
    assert "Traceback" not in run.stderr
    assert points.read_bytes() == scan
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_a_scenario_file_at_an_outputs_name_in_out_is_refused(tmp_path):
    scenario = tmp_path / "metrics.json"
    scenario.write_text((ModelsDirectory() / "scenarios" / "gear_flank.yaml").read_text())
    run = Simulate(scenario, "--out", tmp_path)
    assert run.returncode == 2, run.stderr
    assert "metrics.json there is the run's scenario file" in run.stderr, run.stderr


def test_an_empty_out_is_refused(tmp_path):
    # An unset shell variable: Path("") is the current folder, which it would clear
    # (run in tmp_path: where the old code wrote them).
    import subprocess

    from test_simulate_outputs import CLI

    run = subprocess.run([*CLI, "simulate", "--out", ""], capture_output=True, text=True,
                         timeout=300, check=False, cwd=tmp_path)
    assert list(tmp_path.iterdir()) == []
    assert run.returncode == 2, run.stderr
    assert "--out: is empty: name the folder for the outputs" in run.stderr, run.stderr


def test_a_speed_the_path_cannot_reach_is_said_with_its_cap(tmp_path):
    # The 7 mm gear flank on the kinematic station, started on the path, at 10 m/s: the
    # profile ramps to the most the speed plan allows anywhere (v_max, below 10 m/s) at
    # max_acceleration 0.05 m/s², in 1.5 v_max / a, longer than the path: the ramp-in and
    # the stop meet at a few mm/s. It used to end "path completed" at a few mm/s, the
    # reason only inside metrics.json.
    from drake_pathfollow.control.speed_profile import SpeedProfile
    from drake_pathfollow.planning.plan_run import PlanRun
    from drake_pathfollow.planning.scenario_path import MakeDesiredPath
    from drake_pathfollow.scenario import LoadScenario

    text = (ModelsDirectory() / "scenarios" / "gear_flank.yaml").read_text()
    text = text.replace("station: !SimEgmStation", "station: !SimEgmStation\n  kinematic: true")
    scenario = tmp_path / "flank.yaml"
    scenario.write_text(text)
    result = Simulate(scenario, "--speed", "10", "--start-offset", "0", "0", "0",
                      "--out", tmp_path / "out")
    assert result.returncode == 0, result.stderr
    loaded = LoadScenario(filename=scenario)
    loaded.path.speed = 10.0
    loaded.start_offset = [0.0, 0.0, 0.0]
    length = MakeDesiredPath(loaded).length
    v_max = min(10.0, PlanRun(loaded).speed_limit.maximum)
    assert v_max < 10.0
    profile = SpeedProfile(v_max, 0.05, 1.0)
    assert profile.ramp_time == pytest.approx(1.5 * v_max / 0.05)
    peak = _PeakOfShortPath(length, v_max, profile.ramp_time)
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    # The preview integrates the command in 4 ms steps over a ~4 s run: first order,
    # 4 ms / 4 s = 1e-3.
    assert metrics["speed_planned_max_mps"] == pytest.approx(peak, rel=1e-3)
    # Said before the run starts, in 3 significant digits (half a unit of the third:
    # at most 0.17 % of 3.x), with the cap that holds it.
    before = result.stdout.split("\nt ")[0]
    said = re.search(r"speed: 10 m/s asked, capped to ([\d.]+) mm/s by the speed profile "
                     r"\(controller\.max_acceleration 0\.05 m/s², max_jerk 1 m/s³\)", before)
    assert said, before
    assert float(said.group(1)) * 1e-3 == pytest.approx(peak, rel=2e-3)
    # And in the summary, the arm's own peak (speed_max_overall_mps): on the kinematic
    # station the command delayed and lagged, flat at the peak, plus the loop's
    # corrections and the differences of the sampled pose: within 1 % of the command (as
    # tests/test_cli.py bounds the speed).
    ran = metrics["speed_max_overall_mps"]
    assert ran == pytest.approx(peak, rel=0.01)
    assert (f"speed: 10 m/s asked, planned up to {float(said.group(1)):.3g} mm/s, capped "
            "by the speed profile") in result.stdout, result.stdout
    assert f"; the tool ran at up to {ran * 1e3:.3g} mm/s\n" in result.stdout


def test_the_speed_cap_names_the_tool_angular_speed_when_that_binds():
    # The helix with tool_plane travel turns the tool with the normal all along: at a
    # 0.05 rad/s angular cap the plan's limit, not the joints, holds 50 mm/s down. The
    # cap line blamed "the joints' limits" whatever the drop it quoted said.
    from drake_pathfollow.diagram import BuildPathFollowingDiagram
    from drake_pathfollow.runs.speed_report import PlanSpeed
    from drake_pathfollow.scenario import LoadScenario

    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "helix.yaml")
    scenario.path.speed = 0.05
    scenario.controller.max_angular_speed = 0.05
    planned = PlanSpeed(BuildPathFollowingDiagram(scenario, check_reachable=False), scenario)
    assert planned.peak < 0.5 * scenario.path.speed
    assert planned.cap.startswith(
        "the speed plan's limit along the path (controller.speed_planner toppra: the "
        "tool's angular speed within 80 % of controller.max_angular_speed 0.05 rad/s)")
    assert planned.cap.endswith("tool angular speed") and "joint" not in planned.cap


def test_a_ramp_that_meets_the_plans_limit_is_the_cap_said(capsys):
    # New-user audit: the vertical stretch at 50 mm/s, its first drop from 22.7 mm, was
    # "capped to 46.8 mm/s by the speed profile ...: reaching 50 mm/s and stopping again
    # takes 75.0 mm of path, the path is 161.4 mm", a reason that explains no cap (the
    # path is long enough): the ramp from rest met the plan's limit falling into the drop.
    from drake_pathfollow.diagram import BuildPathFollowingDiagram
    from drake_pathfollow.runs.speed_report import PlanSpeed
    from drake_pathfollow.scenario import LoadScenario

    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "vertical_stretch.yaml")
    scenario.path.speed = 0.05
    planned = PlanSpeed(BuildPathFollowingDiagram(scenario, check_reachable=False), scenario)
    assert planned.peak < scenario.path.speed
    assert " ramping up from rest meeting the speed plan's limit " in planned.cap, planned.cap
    assert "towards its drop: speed " in planned.cap
    assert "stopping again takes" not in planned.cap


def test_a_slow_speed_plan_is_given_its_time_and_a_run_out_of_time_says_so(tmp_path,
                                                                        monkeypatch):
    # The helix at 50 mm/s under a 0.05 rad/s angular cap: the plan runs far below v,
    # longer than the path's own duration at v. The time limit takes the plan's
    # duration (a valid slow plan was cut off halfway, "path NOT completed", no reason).
    from drake_pathfollow.diagram import BuildPathFollowingDiagram
    from drake_pathfollow.runs import simulate, speed_report
    from drake_pathfollow.scenario import LoadScenario

    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "helix.yaml")
    scenario.path.speed = 0.05
    scenario.controller.max_angular_speed = 0.05
    built = BuildPathFollowingDiagram(scenario, check_reachable=False)
    planned = speed_report.PlanSpeed(built, scenario)
    nominal = simulate.TimeLimit(built, scenario, 0.0)
    # The replay: at most the limit's lowest speed over the whole path, so at least
    # length / peak long.
    assert planned.duration >= built.path.length / planned.peak
    limit = simulate.TimeLimit(built, scenario, 0.0, planned=planned)
    assert limit == pytest.approx(planned.duration + scenario.time_margin)
    assert limit > nominal
    # A run whose time runs out ends with that said, not silently.
    monkeypatch.setattr(simulate, "TimeLimit",
                        lambda built, scenario, start_time, held=0.0, planned=None: 0.5)
    short = LoadScenario(filename=ModelsDirectory() / "scenarios" / "gear_flank.yaml")
    with pytest.raises(simulate.SimulationError, match="time limit: the path was not done"):
        simulate.SimulateScenario(short, save_figures=False)




def test_a_rate_too_slow_to_converge_within_the_margin_still_ends_the_run(tmp_path):
    # New-user audit: beta_s -1e-6 allowed 3/|beta_s| = 3e6 s for the approach, the
    # time limit 35 days of simulated time; the warning before the run promised "still
    # off it when the run ends". The allowance is at most time_margin, so the run ends.
    from drake_pathfollow.diagram import BuildPathFollowingDiagram
    from drake_pathfollow.planning.plan_run import ConvergenceAllowance
    from drake_pathfollow.runs import simulate
    from drake_pathfollow.scenario import LoadScenario, PushConfig

    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "gear_flank.yaml")
    scenario.start_offset = [0.0, 0.0, 0.005]
    plan = BuildPathFollowingDiagram(scenario, check_reachable=False).plan
    # The default rate keeps its three time constants.
    rate = abs(scenario.controller.beta_s)
    assert ConvergenceAllowance(scenario) == pytest.approx(3.0 / rate)
    assert plan.approach_time == pytest.approx(
        plan.start_distance / scenario.path.speed + 3.0 / rate)
    scenario.controller.beta_s = -1e-6
    scenario.time_margin = 0.5
    scenario.disturbances.pushes = [PushConfig(at=0.5, force=[0.0, 1.0, 0.0],
                                               duration=0.05)]
    built = BuildPathFollowingDiagram(scenario, check_reachable=False)
    assert ConvergenceAllowance(scenario) == scenario.time_margin
    approach = built.plan.start_distance / scenario.path.speed
    assert built.plan.approach_time == pytest.approx(approach + scenario.time_margin)
    ramp = built.controller.speed_profile.ramp_time
    # The path and its ramps, the approach, time_margin for its convergence, for the
    # push and on its own.
    assert simulate.TimeLimit(built, scenario, 0.0) == pytest.approx(
        built.path.duration + 2 * ramp + approach + 3 * scenario.time_margin)
    # And the run ends there, the path not done (the tool never converges).
    with pytest.raises(simulate.SimulationError, match="time limit: the path was not done"):
        simulate.SimulateScenario(scenario, save_figures=False)


def test_the_ramp_and_stop_said_are_of_the_asked_speed():
    # Fourth new-user round: the helix asked at 1 m/s said "reaching 1 m/s and stopping
    # again takes 9.741 m of path": 1 m/s times the ramp time of the controller's profile,
    # which is of the plan's capped speed. At 1 m/s the ramp takes 1.5 v / a = 30 s, so
    # ramp and stop take v T = 30 m.
    from drake_pathfollow.control.speed_profile import SpeedProfile
    from drake_pathfollow.diagram import BuildPathFollowingDiagram
    from drake_pathfollow.runs.speed_report import PlanSpeed
    from drake_pathfollow.scenario import LoadScenario

    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "helix.yaml")
    scenario.path.speed = 1.0
    c = scenario.controller
    planned = PlanSpeed(BuildPathFollowingDiagram(scenario, check_reachable=False), scenario)
    ramp = SpeedProfile(1.0, c.max_acceleration, c.max_jerk).ramp_time
    assert ramp == pytest.approx(max(1.5 / c.max_acceleration, (6.0 / c.max_jerk) ** 0.5))
    assert f"reaching 1 m/s and stopping again takes {ramp:.4g} m of path" in planned.cap, (
        planned.cap)


def test_the_speed_drops_are_in_metrics_as_numbers_too():
    # metrics.json had only sentences with mm and mm/s in them (a new user's hands): each
    # drop is also there in SI numbers, the same stretch as its sentence.
    import re

    from drake_pathfollow.diagram import BuildPathFollowingDiagram
    from drake_pathfollow.models import ShippedScenarioFile
    from drake_pathfollow.runs.speed_report import PlanSpeed
    from drake_pathfollow.scenario import LoadScenario

    scenario = LoadScenario(filename=ShippedScenarioFile("vertical_stretch"))
    scenario.path.speed = 0.05
    built = BuildPathFollowingDiagram(scenario, check_reachable=False)
    planned = PlanSpeed(built, scenario)
    assert planned.drops and len(planned.drops) == len(planned.drop_stretches)
    for sentence, stretch in zip(planned.drops, planned.drop_stretches):
        low, start, end, at = map(float, re.match(
            r"speed ([\d.]+) mm/s \(asked [\d.]+\) from ([\d.]+) to ([\d.]+) mm of path, "
            r"lowest at ([\d.]+) mm", sentence).groups())
        assert stretch["lowest_mps"] * 1e3 == pytest.approx(low, abs=0.05)
        assert stretch["from_m"] * 1e3 == pytest.approx(start, abs=0.05)
        assert stretch["to_m"] * 1e3 == pytest.approx(end, abs=0.05)
        assert stretch["lowest_at_m"] * 1e3 == pytest.approx(at, abs=0.05)
        assert stretch["asked_mps"] == 0.05 and stretch["cause"] in sentence
