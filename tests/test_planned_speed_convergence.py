"""The converging path is the path's as the plan runs it (beyond the paper, whose speed is
v everywhere): where the speed plan allows less than the asked speed v, the tangent is
t = k P̄' + β_s p_DC with k = v_plan / v, so the tool leans onto the path at the rate β_s
sets whatever was asked; and the speed profile's ramps are those of the speed the run
reaches (new-user QA8: the helix with heading follow, which the arm runs at 16 mm/s,
asked at 0.15 m/s converged with a time constant of 4.6 s instead of 1/|β_s|, asked at
0.5 m/s stayed 3.2-3.8 mm off the path to its end, and both said "path completed")."""

import dataclasses
import math

import numpy as np
import pytest

from drake_pathfollow.control.converging_path import (
    CalcConvergingTangent, ConvergingTangentOnFloats, LimitTiltOnFloats)
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.runs.simulate import SimulateScenario
from drake_pathfollow.scenario import LoadScenario


def test_the_tangent_of_the_path_as_the_plan_runs_it_by_hand():
    p_DC, dP, ddP = (0.0, 0.002, 0.0), (0.01, 0.0, 0.0), (0.0, -0.5, 0.0)
    p_dot, beta_s, k = (0.004, -0.001, 0.0), -6.0, 0.25
    t, t_dot, sbar_c_dot = ConvergingTangentOnFloats(p_DC, dP, ddP, p_dot, beta_s, k)
    # ṡ̄_c = ṗ·P̄' / (|P̄'|² − p_DC·P̄''): 4e-5 / (1e-4 + 1e-3).
    assert sbar_c_dot == pytest.approx(4e-5 / 1.1e-3, rel=1e-12)
    # t = k P̄' + β_s p_DC.
    np.testing.assert_allclose(t, (0.0025, -0.012, 0.0), rtol=0, atol=1e-15)
    # ṫ = k P̄'' ṡ̄_c + β_s (ṗ − P̄' ṡ̄_c).
    expected = (np.array(ddP) * k * sbar_c_dot
                + beta_s * (np.array(p_dot) - np.array(dP) * sbar_c_dot))
    np.testing.assert_allclose(t_dot, expected, rtol=0, atol=1e-15)
    # k = 1 is the paper's tangent, P̄' + β_s p_DC.
    paper = CalcConvergingTangent(p_DC, dP, ddP, p_dot, beta_s)
    np.testing.assert_allclose(paper.t, (0.01, -0.012, 0.0), rtol=0, atol=1e-15)


def test_the_tilt_cap_is_of_the_speed_the_plan_runs():
    # A tool 5 mm above a path along X (normal +Z): the cap's c = k v tan(max_tilt), so
    # the descent leans at most max_tilt from the path run at k v.
    dP, ddP, normal = (0.01, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    p_DC, p_dot, beta_s, max_tilt = (0.0, 0.0, 0.005), (0.0, 0.0, 0.0), -6.0, math.radians(30)
    for k in (1.0, 0.2):
        t, t_dot, sbar_c_dot = ConvergingTangentOnFloats(p_DC, dP, ddP, p_dot, beta_s, k)
        t, _ = LimitTiltOnFloats(t, t_dot, sbar_c_dot, p_DC, dP, ddP, p_dot, beta_s,
                                 normal, (0.0, 0.0, 0.0), max_tilt, k)
        c = k * 0.01 * math.tan(max_tilt)
        # t = k P̄' − c tanh(|β_s| p_n / c) n̂.
        np.testing.assert_allclose(
            t, (k * 0.01, 0.0, -c * math.tanh(6.0 * 0.005 / c)), rtol=0, atol=1e-15)
        assert math.atan2(-t[2], t[0]) <= max_tilt + 1e-12


def RunHelix(speed):
    scenario = LoadScenario(
        filename=ModelsDirectory() / "scenarios" / "helix.yaml")
    scenario.path.speed = speed
    scenario.controller.heading = "follow"
    scenario.station = dataclasses.replace(scenario.station, kinematic=True)
    return SimulateScenario(scenario).metrics


@pytest.fixture(scope="module")
def helix_runs():
    # With heading follow the arm runs this helix at 16 mm/s at most (its heading rate):
    # asked at that speed, at 10 times it, and at 0.5 m/s.
    return {speed: RunHelix(speed) for speed in (0.016, 0.16, 0.5)}


@pytest.mark.parametrize("speed", [0.16, 0.5])
def test_a_speed_beyond_the_plan_converges_as_the_speed_it_runs(helix_runs, speed):
    reached, asked = helix_runs[0.016], helix_runs[speed]
    assert reached["speed_planned_max_mps"] < 0.0165
    assert asked["speed_planned_max_mps"] == pytest.approx(
        reached["speed_planned_max_mps"], rel=0.02)
    assert asked["path_completed"], asked["reasons"]
    # The converging path's time constant is 1/|β_s| in either: the arrival within a
    # tick or two of each other (the ramps from rest differ by the profile's speed).
    assert asked["converged_at_s"] is not None, asked["reasons"]
    assert asked["converged_at_s"] == pytest.approx(reached["converged_at_s"], abs=0.05)
    # Tracked, to DESIGN.md §6's contract, as when asked what it reaches.
    assert asked["cross_track_rms_m"] <= 0.1e-3
    assert asked["tracking_cross_track_max_m"] <= 0.3e-3
    # The stop judged is the one of the speed run, v T / 2 at 16 mm/s (mm), not the
    # asked speed's (0.34 m at 0.15 m/s, longer than the 252 mm path).
    assert asked["stopping_distance_m"] == pytest.approx(
        reached["stopping_distance_m"], rel=0.05)
    assert asked["stopping_distance_m"] < 0.01
