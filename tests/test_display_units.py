"""The display unit of a metrics key, from its SI suffix (analysis.display_units)."""

import pytest

from drake_pathfollow.analysis.display_units import DisplayUnit, Header


@pytest.mark.parametrize("key, scale, unit", [
    ("cross_track_rms_m", 1e3, "mm"),
    ("overshoot_m", 1e3, "mm"),
    ("speed_mean_mps", 1e3, "mm/s"),
    ("robot_speed_error_40ms_max_mps", 1e3, "mm/s"),
    ("orientation_error_max_rad", 1e3, "mrad"),
    ("converged_at_s", 1, "s"),
    ("convergence_time_s", 1, "s"),
    ("duration_s", 1, "s"),
    ("robot_speed_mean_percent", 1, "%"),
    # A joint speed, not a time (a new user's study.md said "(s)").
    ("joint_speed_max_rad_s", 1, "rad/s"),
    ("joint_speed_limit_rad_s", 1, "rad/s"),
])
def test_a_suffix_gives_the_unit(key, scale, unit):
    assert DisplayUnit(key) == (scale, unit)
    assert DisplayUnit(key).scale == scale and DisplayUnit(key).unit == unit


@pytest.mark.parametrize("key", [
    "tick_compute_p50_s", "tick_compute_p99_s", "egm_cycle_p999_s", "egm_cycle_max_s",
    "egm_response_p50_s", "egm_response_max_s", "robot_gap_max_s",
])
def test_per_tick_timings_are_shown_in_ms(key):
    assert DisplayUnit(key) == (1e3, "ms")


@pytest.mark.parametrize("key", [
    "ik_alpha_min", "ik_failed_ticks", "limit_events", "path_completed",
    "realtime_factor", "egm_ticks", "robot_gaps_12ms", "made_up_metric_xyz", "m", "s",
])
def test_a_key_without_a_known_suffix_has_no_unit(key):
    assert DisplayUnit(key) == (1, "")


def test_the_ms_rule_only_applies_to_seconds():
    # A timing word in a length or a speed key changes nothing.
    assert DisplayUnit("cycle_length_m") == (1e3, "mm")
    assert DisplayUnit("tick_speed_mps") == (1e3, "mm/s")


def test_header_is_name_and_unit():
    assert Header("cross_track_rms_m", "rms") == "rms (mm)"
    assert Header("speed_max_overall_mps", "speed max, whole run") == \
        "speed max, whole run (mm/s)"
    assert Header("tick_compute_p50_s", "tick p50") == "tick p50 (ms)"
    assert Header("converged_at_s", "converged") == "converged (s)"
    assert Header("ik_alpha_min", "ik α min") == "ik α min"
    assert Header("realtime_factor", "RTF") == "RTF"
