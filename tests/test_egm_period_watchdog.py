"""CheckScenario on an !EgmStation's watchdog_timeout against its egm_period (the RAPID
\\SampleRate): the watchdog counts from the newest message, so below two cycles the
arm is held on every late message (QA: egm_period 0.012 with the default 12 ms watchdog
held 22 times on a 7.6 s path); below three it is warned of."""

import warnings

import pytest

from drake_pathfollow.scenario import LoadScenario, ScenarioError, ScenarioWarning


def _Load(tmp_path, **station):
    """LoadScenario (which runs CheckScenario) of a file cell.yaml with an !EgmStation of
    ``station``."""
    path = tmp_path / "cell.yaml"
    fields = ", ".join(f"{key}: {value}" for key, value in station.items())
    path.write_text(f"station: !EgmStation {{{fields}}}\n")
    return LoadScenario(filename=path)


def _WatchdogWarnings(tmp_path, **station):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _Load(tmp_path, **station)
    return [str(w.message) for w in caught if issubclass(w.category, ScenarioWarning)
            and "watchdog_timeout" in str(w.message)]


@pytest.mark.parametrize("egm_period, watchdog_timeout", [
    (0.012, 0.012), (0.024, 0.012), (0.05, 0.012), (0.004, 0.0079)])
def test_a_watchdog_below_two_cycles_is_refused(tmp_path, egm_period, watchdog_timeout):
    with pytest.raises(ScenarioError, match=(
            rf"cell.yaml: station.watchdog_timeout \({watchdog_timeout:g} s\) must be at "
            rf"least 2 x station.egm_period \({egm_period:g} s, the robot's "
            r"\\SampleRate\).*set watchdog_timeout: ")):
        _Load(tmp_path, egm_period=egm_period, watchdog_timeout=watchdog_timeout)


@pytest.mark.parametrize("egm_period, watchdog_timeout", [(0.012, 0.03), (0.004, 0.008)])
def test_a_watchdog_below_three_cycles_is_warned_of_and_three_are_quiet(
        tmp_path, egm_period, watchdog_timeout):
    said = _WatchdogWarnings(tmp_path, egm_period=egm_period,
                             watchdog_timeout=watchdog_timeout)
    assert len(said) == 1, said
    assert said[0].endswith("cell.yaml") or "cell.yaml: " in said[0], said
    assert (
        f"station.watchdog_timeout ({watchdog_timeout:g} s) is below 3 x "
        f"station.egm_period ({egm_period:g} s") in said[0], said
    assert f"set watchdog_timeout: {3 * egm_period:g}" in said[0]
    # Three cycles and more are quiet: the defaults (4 ms, 12 ms; 0.012 / 0.004 is not
    # quite 3 in floating point), and three cycles of this \SampleRate and more.
    for station in ({}, {"egm_period": egm_period, "watchdog_timeout": 3 * egm_period},
                    {"egm_period": egm_period, "watchdog_timeout": 8 * egm_period}):
        assert _WatchdogWarnings(tmp_path, **station) == [], station


