"""A number written with its unit is refused saying what to write, in SI."""

import math

import pytest

from drake_pathfollow.scenario import LoadScenario, ScenarioError
from drake_pathfollow.spelled_units import SpelledWithUnit


@pytest.mark.parametrize("text, si_value, si_unit", [
    ("5 mm", 5e-3, "m"),
    ("5mm", 5e-3, "m"),
    ("-2.5 cm", -2.5e-2, "m"),
    ("30 µm", 30e-6, "m"),
    ("1e3 um", 1e-3, "m"),
    ("8 mm/s", 8e-3, "m/s"),
    ("6 m/min", 0.1, "m/s"),
    ("180 deg", math.pi, "rad"),
    ("90°", math.pi / 2, "rad"),
    ("4 ms", 4e-3, "s"),
    ("250 Hz", 250.0, "Hz"),
    ("1.5 kN", 1500.0, "N"),
])
def test_number_with_unit_read_in_si(text, si_value, si_unit):
    spelled = SpelledWithUnit(text)
    assert spelled is not None
    assert spelled.si_value == pytest.approx(si_value, rel=1e-12)
    assert spelled.si_unit == si_unit


@pytest.mark.parametrize("text", [
    "fast", "mm", "5", "5 furlongs", "5 mm mm", "nan mm", "", "3 nm", "1e999 mm"])
def test_not_a_number_with_a_known_unit(text):
    # "3 nm" is left unread on purpose: nanometres or newton metres.
    assert SpelledWithUnit(text) is None


def test_unit_of_another_quantity_is_not_read_when_one_is_asked():
    assert SpelledWithUnit("10 mm", si_units=("m/s",)) is None
    assert SpelledWithUnit("10 mm/s", si_units=("m/s",)).si_value == pytest.approx(0.01)


@pytest.mark.parametrize("text, message", [
    ("path: {smoothing: 5 mm}",
     "'path.smoothing' must be a number, got '5 mm': write 0.005 (m) for 5 mm"),
    ("path: {speed: 8 mm/s}",
     "'path.speed' must be a number, got '8 mm/s': write 0.008 (m/s) for 8 mm/s"),
    ("start_offset: [0, 10 mm, 0]",
     "'start_offset[1]' must be a number, got '10 mm': write 0.01 (m) for 10 mm"),
    ("station: !SimEgmStation {egm_period: 4 ms}",
     "'station.egm_period' must be a number, got '4 ms': write 0.004 (s) for 4 ms"),
])
def test_scenario_value_with_unit_says_what_to_write(text, message):
    with pytest.raises(ScenarioError) as error:
        LoadScenario(data=text)
    assert message in str(error.value)
    assert "SI numbers without units" in str(error.value)


def test_scenario_word_gets_no_unit_advice():
    with pytest.raises(ScenarioError) as error:
        LoadScenario(data="path: {speed: fast}")
    assert str(error.value).endswith("got 'fast'")
