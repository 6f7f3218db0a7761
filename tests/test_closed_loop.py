"""The closed loop on the simulated IRB 120 with the ABB-like lag (DESIGN.md §6): the
paper's two experiments (the blade raster at 8 mm/s; a gear tooth and a single flank at
2 mm/s) and a helix, each from a start 10 mm beside the path.

Each scenario runs once per module (about half a minute of simulated motion each, in the
dynamic station with the 8 ms + 6 ms controller lag) and its metrics are checked against
the issue's contract. The thresholds are the contract's, not this code's results."""

from pathlib import Path

import numpy as np
import pytest

from drake_pathfollow.controllers.path_controller import ERROR_NAMES
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.runs.simulate import SimulateScenario, SimulationError
from drake_pathfollow.systems.differential_ik import DifferentialIKStatus

SCENARIOS = ModelsDirectory() / "scenarios"
ROLL = ERROR_NAMES.index("roll_error")
DIRECTION = ERROR_NAMES.index("direction_error")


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
    # Once the approach has settled (3/|β_s| after the 0.5 mm crossing) the tool must
    # stay within 0.3 mm.
    assert m["tracking_cross_track_max_m"] <= 0.3e-3, name
    assert abs(m["speed_mean_mps"] - v) <= 0.01 * v, name
    assert m["speed_std_mps"] <= 0.02 * v, name
    assert m["overshoot_m"] <= 0.2e-3, name
    assert m["final_position_error_m"] <= 0.5e-3, name
    assert m["limit_events"] == 0, name


def test_the_blade_raster_in_the_defaults_keeps_the_wrist_still(contract_run):
    # Issue #11: with travel tool_plane and heading hold (the defaults) the tool no longer
    # turns round at the U-turns (tool_axis: joint 6 over 193°), and the contract's
    # tracking holds to 0.01 mm.
    name, result = contract_run
    if name != "blade_sanding":
        pytest.skip("the blade raster's bound")
    m = result.metrics
    assert result.built.scenario.controller.travel == "tool_plane"
    assert np.degrees(m["joint_range_rad"][5]) <= 20.0
    assert m["tracking_cross_track_rms_m"] <= 0.01e-3


def test_contract_cross_track_max_from_the_log(contract_run):
    # The steady window opens at the first sample after which the error stays under
    # 0.5 mm; from one sample to the next the error changes by at most the tool's
    # displacement, so the window's max lies within the largest step of the threshold
    # (a window opened late, or an error taken from anything but the measured TCP,
    # fails).
    name, result = contract_run
    m, log = result.metrics, result.log
    t = np.asarray(log.t)
    p_WE = np.asarray(log.p_WE)
    largest_step = np.max(np.linalg.norm(np.diff(p_WE, axis=0), axis=1))
    start, end = m["steady_window_s"]
    steady = (t >= start) & (t < end)
    feet = result.built.path.project(p_WE[steady],
                                     sbar_hint=np.asarray(log.sbar_c).ravel()[steady])
    # Both are the exact (Newton-refined, ~1e-9 m) foot points of the same positions.
    assert np.max(feet.distance) == pytest.approx(m["cross_track_max_m"], abs=1e-9), name
    threshold = m["converge_threshold_m"]
    assert threshold - largest_step <= m["cross_track_max_m"], name
    assert m["cross_track_max_m"] <= threshold, name


def test_contract_runs_never_scale_or_fail_the_diff_ik(contract_run):
    # Each contract path is planned within 80 % of every joint's speed and acceleration
    # limit (joint_speed_limit) and of the tool's angular caps (curvature_speed_limit),
    # and the command's angular acceleration is capped (command_angular_acceleration):
    # no limit binds, so the diff IK solves every tick (none failed, braked or took the
    # closest twist) and keeps the whole twist, α = 1 to the LP's round-off.
    name, result = contract_run
    m, log = result.metrics, result.log
    status = np.asarray(log.ik_status).ravel()
    assert m["ik_failed_ticks"] == 0, name
    assert np.all(status == DifferentialIKStatus.kSolutionFound), name
    # The metric is the log's α column over the ticks the station did not hold (none).
    assert m["station_hold_ticks"] == 0, name
    assert m["ik_alpha_min"] == float(np.min(log.alpha)), name
    assert m["ik_alpha_min"] >= 1.0 - 1e-9, name


def _RollRate(path):
    """The rate at which the path's desired tool frame turns about its tangent T at
    ṡ̄ = 1, rad/s: ω·T = (dn/ds̄)·(T × n) for the frame (T, −n, T × −n)."""
    sbar = np.linspace(0.0, path.duration, 20001)
    tangent = path.velocity(sbar)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    normal = path.normal(sbar)
    return np.einsum("ij,ij->i", np.gradient(normal, sbar, axis=0),
                     np.cross(tangent, normal))


def test_contract_orientation_and_roll_errors(contract_run):
    name, result = contract_run
    m, log, scenario = result.metrics, result.log, result.built.scenario
    t = np.asarray(log.t)
    start, end = m["steady_window_s"]
    steady = (t >= start) & (t < end)
    errors = np.asarray(log.errors)[steady]
    # The metrics are the log's errors columns over the steady window.
    assert m["orientation_error_max_rad"] == np.max(np.abs(errors[:, DIRECTION])), name
    assert m["roll_error_max_rad"] == np.max(np.abs(errors[:, ROLL])), name
    # In the steady window |p_DC| ≤ 0.5 mm, so the converging tangent the travel axis
    # steers onto leans at most atan(|β_s|·0.5 mm / v) off the path (0.12 rad on the
    # blade, 0.98 on the flank). The direction loop must hold the travel axis closer to
    # the tangent than the tangent is to the path, or the tool would be heading across
    # the path rather than along the converging path onto it.
    v = m["speed_target_mps"]
    lean = np.arctan(abs(scenario.controller.beta_s) * m["converge_threshold_m"] / v)
    assert m["orientation_error_max_rad"] <= lean, name
    # Where the surface normal turns about the path (the blade's camber, the helix's
    # tilted tangent), the tool must roll at ω_roll. A proportional roll loop alone lags
    # by ω_roll / k_roll in steady state; the feed-forward leaves only the latency's
    # share, L·|ω̇_roll| / k_roll with L = 18 ms and ω_roll changing over ≥ 0.7 s on these
    # paths (≤ 3 % of it). A tenth allows for the coupling with the direction loop.
    roll_rate = np.max(np.abs(_RollRate(result.built.path)))
    if roll_rate > 1e-3:
        assert name in ("blade_sanding", "helix")
        assert m["roll_error_max_rad"] <= 0.1 * roll_rate / scenario.controller.k_roll, name
    else:
        # The gear's top face is flat: the path asks no roll at all.
        assert name in ("gear_chamfer", "gear_flank")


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


def test_vertical_stretch_in_the_defaults():
    result = Run("vertical_stretch")
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["tracking_cross_track_max_m"] <= 0.3e-3
    # Over the 90° edges (10 mm radius) the approach axis swings at v/r = 0.8 rad/s at
    # 8 mm/s, under 80 % of max_angular_speed (1.2 rad/s); the held wrist's turn about
    # the approach axis on top is the joints' to bound, not the cap's (FreeSpinAxis), so
    # the plan runs the whole stretch at v. Everywhere the tool runs at the plan's
    # speed: within 1 % of v of the command a station latency before, and its mean
    # within 1 % of v of the command's mean over the steady window.
    assert m["speed_drops"] == []
    assert m["speed_fastest_constant_mps"] >= m["speed_target_mps"]
    assert m["speed_on_command_fraction"] >= 0.99
    v = m["speed_target_mps"]
    t = np.asarray(result.log.t)
    start, end = m["steady_window_s"]
    commanded = np.asarray(result.log.speed_command).ravel()[(t >= start) & (t < end)]
    assert abs(m["speed_mean_mps"] - np.mean(commanded)) <= 0.01 * v
    assert m["speed_max_mps"] <= 1.01 * v


def test_vertical_stretch_above_its_speed_keeps_the_joints_off_their_limits():
    # Asked at 25 mm/s the plan lowers the speed over the bends, keeping every joint
    # within 80 % of its limits there (the rest is the feedback's). Round the upper
    # bend the held wrist's heading turns at up to 190 rad/m, on plan rows 0.25 mm
    # apart: a heading table interpolated linearly fed that turn forward as a staircase
    # stepping every 4 ticks, kicking joints 4 and 6 onto their acceleration limits
    # (joint 4 at its 20 rad/s² on 14 ticks) and the diff IK scaled the twist to α 0.69.
    # With the table's Hermite rates no tick reaches a joint's limit and none is scaled.
    scenario = LoadScenario(filename=SCENARIOS / "vertical_stretch.yaml")
    scenario.path.speed = 0.025
    scenario.start_offset = [0.0, 0.0, 0.0]
    result = SimulateScenario(scenario)
    m = result.metrics
    assert m["path_completed"], m["reasons"]
    assert m["tracking_cross_track_max_m"] <= 0.3e-3
    assert m["ik_alpha_min"] == 1.0
    t = np.asarray(result.log.t)
    v_command = np.asarray(result.log.v_command)
    q_ddot = np.abs(np.diff(v_command, axis=0)) / np.diff(t)[:, None]
    limit = result.built.limits.acceleration
    assert np.all(q_ddot.max(axis=0) < 0.99 * limit), (q_ddot.max(axis=0), limit)


def test_paper_law_stops_cleanly_at_the_vertical_stretch(tmp_path: Path):
    scenario = LoadScenario(filename=SCENARIOS / "vertical_stretch.yaml")
    # The direction laws turn the tool's travel axis: tool_axis (tool_plane translates
    # along the tangent itself and has no such singularity).
    scenario.controller.travel = "tool_axis"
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
