"""CheckScenario's bounds from the loop's maths: a gain whose first-order correction has
no phase margin against the station's lag is refused, one with little warned; the
latency compensation against the station's own; the simulated controller's delay in
whole EGM cycles and its lag against a real controller's; measurement noise that fools
the projector. Every shipped scenario passes clean."""

import warnings
from pathlib import Path

import pytest

from drake_pathfollow.scenario import (
    LoadScenario, LoopPhase, ScenarioError, ScenarioWarning, StationLoopLag)

SCENARIOS = Path(__file__).resolve().parent.parent / "models" / "scenarios"
# The QA's 46 mm raster, 3 mm beside its start.
BASE = ("workpiece: none, X_WP: {translation: [0.35, -0.06, 0.12]}, "
        "path: {source: raster, generator_args: {passes: 2, pass_spacing: 0.004, "
        "pass_length: 0.02}, speed: 0.01}, start_offset: [0, 0.003, 0]")


def _Load(extra):
    return LoadScenario(data="{%s, %s}" % (BASE, extra))


def _Warnings(extra):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _Load(extra)
    return [str(w.message) for w in caught if issubclass(w.category, ScenarioWarning)]


@pytest.mark.parametrize("extra, message", [
    # |beta_s|·T = 4: the QA's run never completed.
    ("controller: {beta_s: -1000.0}",
     r"controller.beta_s \(1000 1/s in magnitude\) must be below 80.2 1/s .*station.delay"),
    ("controller: {k_roll: 10000.0}", r"controller.k_roll .* must be below 80.2 1/s"),
    ("controller: {travel: tool_axis, k1: 100.0}", r"controller.k1 .* must be below"),
    ("controller: {travel: tool_axis, k2: 100.0}", r"controller.k2 .* must be below"),
    ("controller: {latency_compensation: 0.2}",
     r"controller.latency_compensation \(0.2 s\) must be at most twice the station's own "
     r"latency .*0.018 s"),
    ("controller: {latency_compensation: 1.0}", r"controller.latency_compensation \(1 s\)"),
    ("station: !SimEgmStation {delay: 0.5}",
     r"station.delay \+ time_constant \(0.506 s\) must be <= 0.2 s"),
    ("station: !SimEgmStation {time_constant: 10.0}",
     r"station.delay \+ time_constant \(10.008 s\) must be <= 0.2 s"),
    # QA item 11: an unlabelled ValueError at build before.
    ("station: !SimEgmStation {egm_period: 0.1, plant_time_step: 0.001}",
     r"station.delay \(0.008 s\) must be a whole number of station.egm_period \(0.1 s\)"),
    ("station: !SimEgmStation {delay: 0.006}",
     r"station.delay \(0.006 s\) must be a whole number of station.egm_period"),
])
def test_refused_naming_key_and_bound(extra, message):
    with pytest.raises(ScenarioError, match=message):
        _Load(extra)


@pytest.mark.parametrize("extra, message", [
    ("controller: {beta_s: -1.0e-6}",
     r"controller.beta_s .* converges in 3/\|beta_s\| = 3e\+06 s, longer than time_margin"),
    ("controller: {travel: tool_axis, k1: 1.0e-6, k2: 1.0e-6}",
     r"controller.k1 \(1e-06 1/s\) is below a tenth of \|controller.beta_s\|"),
    ("station: !SimEgmStation {delay: 0.0, time_constant: 1.0e-6}",
     r"station.time_constant \(1e-06 s\) is below half the EGM cycle"),
    ("controller: {scheme: closest_point, lead_angle: 0.17, heading: follow}",
     r"controller.lead_angle \(0.17\), controller.heading \('follow'\) are not applied by "
     r"controller.scheme closest_point: the baselines track the tool_axis orientation"),
    # The finish's mean of 12 σ² / (0.25 mm)² measurements: 192 at 1 mm, 19200 at 1 cm.
    ("disturbances: {measurement_noise_position: 0.01}",
     r"disturbances.measurement_noise_position \(0.01 m\) is at least the 0.0005 m.*the "
     r"mean of 19200 measurements at the end point \(76.8 s at egm_period 0.004 s\)"),
    ("disturbances: {measurement_noise_position: 0.001}",
     r"disturbances.measurement_noise_position \(0.001 m\) is at least the 0.0005 m.*the "
     r"mean of 192 measurements at the end point \(0.8 s"),
    ("controller: {latency_compensation: 0.03}",
     r"controller.latency_compensation \(0.03 s\) differs from the station's own"),
    ("controller: {beta_s: -70.0}", r"controller.beta_s \(70 1/s\) leaves .* phase margin"),
])
def test_warned_naming_key_and_why(extra, message):
    caught = _Warnings(extra)
    assert caught, f"no warning for {extra}"
    assert any(__import__("re").search(message, text) for text in caught), caught


def test_the_bound_is_the_phase_at_the_gain_of_the_station_lag():
    scenario = _Load("station: !SimEgmStation {}")
    delay, time_constant, _ = StationLoopLag(scenario)
    # The held command's half cycle, the transport cycle and the controller's delay.
    assert delay == pytest.approx(1.5 * 0.004 + 0.008)
    assert time_constant == 0.006
    # Just inside and just outside the quoted 80.2 1/s.
    assert LoopPhase(80.1, delay, time_constant) < 1.5707963 < LoopPhase(80.3, delay,
                                                                        time_constant)
    # Accepted (with the warning that it overshoots), and refused just beyond.
    with pytest.warns(ScenarioWarning, match="phase margin of 0 deg"):
        _Load("controller: {beta_s: -80.0}")
    with pytest.raises(ScenarioError, match="beta_s"):
        _Load("controller: {beta_s: -80.5}")


@pytest.mark.parametrize("filename", sorted(SCENARIOS.glob("*.yaml")),
                         ids=lambda p: p.name)
def test_shipped_scenarios_pass_without_warnings(filename):
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)
        LoadScenario(filename=filename)


def test_latency_compensation_off_and_the_stations_own_are_not_warned():
    for value in (0.0, -1.0, 0.018):
        assert _Warnings(f"controller: {{latency_compensation: {value}}}") == []


def test_robot_station_bounds_use_the_least_lag_abb_documents():
    # 1.5 cycles + 10 ms: 16 ms; |beta_s| = 100 loses 1.6 rad.
    with pytest.raises(ScenarioError, match=r"controller.beta_s .*the 10 ms ABB documents"):
        _Load("station: !EgmStation {listen_port: 0}, controller: {beta_s: -100.0}")
    _Load("station: !EgmStation {listen_port: 0}")


@pytest.mark.parametrize("latency", [0.0, 0.002, 0.013])
def test_a_lead_below_the_least_robot_lag_does_not_loosen_the_bound(latency):
    # latency_compensation 0 (the paper's model, no lead) is a choice, not the cell's
    # lag: beta_s -150 went through to a real arm with it (the bound took a 6 ms lag).
    with pytest.raises(ScenarioError, match=r"controller.beta_s .*the 10 ms ABB documents"):
        _Load("station: !EgmStation {listen_port: 0}, controller: {beta_s: -150.0, "
              f"latency_compensation: {latency}}}")
