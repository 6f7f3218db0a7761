"""Values that can only be a unit mistake are refused in one line naming the key, the unit
and the likely intent (new-user QA8: X_WP.rpy [0, 0, 90] ran the part turned by 90 rad;
path.speed 30 ran 67 s with the tool 4.6 mm off the path and exit 0;
measurement_noise_position 0.1 ran to its time limit)."""

import math

import pytest

from drake_pathfollow.scenario import LoadScenario, ScenarioError


@pytest.mark.parametrize("text, expected", [
    ("X_WP: {rpy: [0, 0, 90]}", "is it in degrees? (90° is 1.5708 rad)"),
    ("X_WP: {rpy: [-180, 0, 0]}", "is it in degrees? (-180° is -3.1416 rad)"),
    ("path: {speed: 30}", "is it in mm/s? (30 mm/s is 0.03 m/s)"),
    ("disturbances: {measurement_noise_position: 0.1}", "is it in mm? (0.1 mm is 0.0001 m)"),
    # Third new-user round: 3 ran as 172 deg of noise a reading, unsaid.
    ("disturbances: {measurement_noise_rotation: 3.0}", "is it in degrees? (3 deg is 0.05236 rad)"),
    ("disturbances: {measurement_noise_rotation: 0.5}", "(28.6 deg) is more than the 0.1 rad"),
])
def test_a_unit_mistake_is_refused_with_its_likely_intent(text, expected):
    with pytest.raises(ScenarioError) as error:
        LoadScenario(data=text)
    assert expected in str(error.value)


@pytest.mark.parametrize("text", [
    # A turn each way is a pose (and -π..π, or 0..2π, are both written).
    f"X_WP: {{rpy: [{2 * math.pi}, {-2 * math.pi}, 3.5]}}",
    # The arms' TCP speeds are a few m/s; a speed the arm cannot give is capped by the plan.
    "path: {speed: 6.0}",
    # Noise of a few mm is a (bad) sensor, not a unit mistake.
    "disturbances: {measurement_noise_position: 0.005}",
    "disturbances: {measurement_noise_rotation: 0.05}",
])
def test_large_but_meaningful_values_pass(text):
    LoadScenario(data=text)
