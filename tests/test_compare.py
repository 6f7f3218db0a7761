"""The comparison's claims on the shortest path (the 7 mm gear flank at 2 mm/s,
β_s = −6), checked against the numbers the maths gives, and its table helpers."""

import json

import numpy as np

import pytest

from benchmarks.compare import WriteMarkdown
from drake_pathfollow.runs.comparison import AddRatios, Case, MakeCaseScenario
from drake_pathfollow.runs.simulate import SimulateScenario

SPEED = 0.002  # the flank's path speed, m/s
GAIN = 6.0  # |β_s| of gear_flank.yaml: the baselines' convergence rate, 1/s


@pytest.fixture(scope="module")
def stall_results():
    return {controller: SimulateScenario(MakeCaseScenario(
        Case("gear_flank", "stall", controller)), save_figures=False)
        for controller in ("converging_path", "time_tracking")}


@pytest.fixture(scope="module")
def stall_runs(stall_results):
    return {controller: result.metrics for controller, result in stall_results.items()}


def test_after_a_stall_time_tracking_surges_and_the_converging_path_does_not(stall_runs):
    converging, tracking = stall_runs["converging_path"], stall_runs["time_tracking"]
    assert converging["path_completed"] and tracking["path_completed"]
    # The converging path's speed depends on where the tool is, not on the clock: after
    # 0.5 s held it resumes at v (1 % for the station's lag and rounding).
    assert converging["speed_max_mps"] <= 1.01 * SPEED
    # The time-parameterised reference went on by v·0.5 s = 1 mm: the tool is commanded
    # v + K·1 mm = 8 mm/s as it is released. The lag and the joints' acceleration limits
    # take the edge off; half the feedback term is the bound.
    assert tracking["speed_max_mps"] >= SPEED + 0.5 * GAIN * SPEED * 0.5


def test_after_a_stall_the_converging_path_ramps_its_speed_in_again(stall_results):
    # The stall holds the arm at rest; once released the commanded speed comes back along
    # the speed profile's ramp from rest (ramp_after_hold), never above it, rising to v
    # within the ramp time, instead of a step to v. The recorder logs the command a
    # quarter period before the controller's tick, hence one tick of slack.
    result = stall_results["converging_path"]
    log = result.log
    T = result.built.controller.period
    profile = result.built.controller.speed_profile
    held = np.flatnonzero(np.asarray(log.ik_status).ravel() == 5)
    assert len(held) >= 0.5 / T - 2  # the 0.5 s stall
    after = held[-1] + 1
    ticks = int(np.ceil(profile.ramp_time / T)) + 2
    command = np.asarray(log.speed_command).ravel()[after:after + ticks]
    bound = np.array([profile.ramp_in((k + 1) * T) for k in range(ticks)])
    assert np.all(command <= bound + 1e-12)
    assert np.all(np.diff(command) >= -1e-12)
    assert command[0] < 0.1 * SPEED and command[-1] == pytest.approx(SPEED)


def test_closest_point_arrives_along_the_normal_faster():
    metrics = {controller: SimulateScenario(MakeCaseScenario(
        Case("gear_flank", "start_off", controller)), save_figures=False).metrics
        for controller in ("converging_path", "closest_point")}
    converging, closest = metrics["converging_path"], metrics["closest_point"]
    # At d = 0.5 mm from the path the closest-point law moves towards it at K d = 3 mm/s;
    # the converging path, at v along t = P̄' + β_s p_DC, at v K d / √(v² + K² d²)
    # = 1.66 mm/s: a ratio of √(v² + K² d²) / v = 1.8. The lag blurs both; 1.4 is the bound.
    assert closest["arrival_normal_speed_mps"] > 1.4 * converging["arrival_normal_speed_mps"]
    # And on the way, the closest-point law's speed surges to about K·10 mm = 60 mm/s
    # while the converging path never exceeds v (1 % for the lag).
    assert converging["speed_max_overall_mps"] <= 1.01 * SPEED
    assert closest["speed_max_overall_mps"] > 10 * SPEED


def test_ratios_and_table(tmp_path):
    results = [
        {"case": {"path": "helix", "disturbance": "stall", "controller": c},
         "metrics": {"cross_track_rms_m": rms, "path_completed": True,
                     "arrival_normal_speed_mps": normal},
         "error": None}
        for c, rms, normal in (("converging_path", 2e-5, 1e-3), ("time_tracking", 5e-5, -1e-3),
                               ("vector_field", None, 2e-3))]
    AddRatios(results)
    assert results[0]["ratios"]["cross_track_rms_m"] == pytest.approx(1.0)
    assert results[1]["ratios"]["cross_track_rms_m"] == pytest.approx(2.5)
    # No ratio of values of opposite sign, nor of a missing value.
    assert results[1]["ratios"]["arrival_normal_speed_mps"] is None
    assert results[2]["ratios"]["cross_track_rms_m"] is None
    assert results[2]["ratios"]["arrival_normal_speed_mps"] == pytest.approx(2.0)
    environment = {"date": "today", "python": "3.11", "machine": "x86_64", "jobs": 2,
                   "wall_s": 1.0}
    WriteMarkdown(tmp_path / "compare.md", results, environment)
    text = (tmp_path / "compare.md").read_text()
    assert "| helix, 10 mm/s | time tracking | yes | 0.0500 (2.5×) |" in text
    json.dumps(results)  # the JSON file takes them as they are
