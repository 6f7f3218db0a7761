"""The closed loop on the simulated IRB 120 with the ABB-like lag (DESIGN.md §6): the
paper's two experiments (the blade raster at 8 mm/s; a gear tooth and a single flank at
2 mm/s) and a helix, each from a start 10 mm beside the path.

Each scenario runs once per module (about half a minute of simulated motion each, in the
dynamic station with the 8 ms + 6 ms controller lag) and its metrics are checked against
the issue's contract. The thresholds are the contract's, not this code's results."""

from pathlib import Path

import pytest

from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.simulate import SimulateScenario, SimulationError

SCENARIOS = ModelsDirectory() / "scenarios"


def Run(name: str, **changes):
    scenario = LoadScenario(filename=SCENARIOS / f"{name}.yaml")
    for key, value in changes.items():
        setattr(scenario.controller, key, value)
    return SimulateScenario(scenario)


@pytest.fixture(scope="module",
                params=["blade_sanding", "gear_chamfer", "gear_flank", "helix"])
def contract_run(request):
    return request.param, Run(request.param)


def test_contract_metrics(contract_run):
    name, result = contract_run
    m = result.metrics
    v = m["speed_target_mps"]
    assert m["path_completed"], m["reasons"]
    assert m["initial_offset_m"] == pytest.approx(0.010, abs=0.5e-3), name
    assert m["cross_track_rms_m"] <= 0.1e-3, name
    # The steady window starts at the 0.5 mm crossing, so its max is that threshold; once
    # the approach has settled (3/|β_s| later) the tool must stay within 0.3 mm.
    assert m["cross_track_max_m"] <= 0.5e-3, name
    assert m["tracking_cross_track_max_m"] <= 0.3e-3, name
    assert abs(m["speed_mean_mps"] - v) <= 0.01 * v, name
    assert m["speed_std_mps"] <= 0.02 * v, name
    assert m["overshoot_m"] <= 0.2e-3, name
    # Reported, not bounded by the contract: from rest the acceleration limits scale the
    # first ticks down, and a tick whose direction could not be kept reports 0.
    assert 0.0 <= m["ik_alpha_min"] <= 1.0, name
    assert 0 <= m["ik_failed_ticks"] <= m["samples"], name
    assert m["final_position_error_m"] <= 0.5e-3, name
    assert m["limit_events"] == 0, name


def test_gear_tooth_at_5_mm_s_stops_at_its_end_without_a_surge():
    # 2.5 times the paper's speed. The tool still turns in the last fillet as it arrives;
    # zeroing ω there at once asked the joints to stop within one tick, and the diff IK's
    # fallback swept the tool 1.2 mm back along the path at 37 mm/s (7.4 v). The finish
    # now brings ω to rest at the angular acceleration cap. The measured TCP speed never
    # exceeds the commanded v by more than the lag's overshoot of a speed step (< 5 %).
    scenario = LoadScenario(filename=SCENARIOS / "gear_chamfer.yaml")
    scenario.path.speed = 0.005
    m = SimulateScenario(scenario).metrics
    assert m["path_completed"], m["reasons"]
    assert m["speed_max_overall_mps"] <= 1.05 * 0.005
    assert m["ik_failed_ticks"] == 0
    assert m["final_position_error_m"] <= 0.5e-3


def test_vertical_stretch_with_the_sphere_law():
    result = Run("vertical_stretch")
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["tracking_cross_track_max_m"] <= 0.3e-3
    assert abs(m["speed_mean_mps"] - m["speed_target_mps"]) <= 0.01 * m["speed_target_mps"]


def test_paper_law_stops_cleanly_at_the_vertical_stretch(tmp_path: Path):
    scenario = LoadScenario(filename=SCENARIOS / "vertical_stretch.yaml")
    scenario.controller.direction_law = "theta_psi"
    with pytest.raises(SimulationError, match="singular.*vertical.*sphere") as failure:
        SimulateScenario(scenario, out_dir=tmp_path, save_figures=False)
    # What it logged up to the vertical stretch is kept, with its metrics: on the top
    # part it followed the path like the sphere law.
    assert (tmp_path / "log.npz").is_file() and (tmp_path / "log.csv").is_file()
    m = failure.value.metrics
    assert not m["path_completed"]
    assert "singular" in m["error"]
    assert m["tracking_cross_track_max_m"] <= 0.3e-3
