"""Small input defects of the fourth QA: a scenario warning said once by the CLI, a
custom controller's port sizes checked at build, pushes bounded by the arm's effort
limits, and the push check after loading naming the scenario file."""

import argparse
import re
import warnings

import numpy as np
import pytest

from drake_pathfollow import cli
from drake_pathfollow.controllers.path_controller import ERROR_NAMES
from drake_pathfollow.diagram import BuildPathFollowingDiagram
from drake_pathfollow.planning.plan_run import PlanRun
from drake_pathfollow.scenario import LoadScenario, ScenarioError, ScenarioWarning

from test_custom_controller import StraightProportional, _Path, _Scenario

# A 30 mm pass at 10 mm/s, the tool started on it (as test_push_disturbance).
BASE = ("workpiece: none, X_WP: {translation: [0.35, -0.06, 0.12]}, "
        "path: {source: raster, generator_args: {passes: 1, pass_length: 0.03}, "
        "speed: 0.01}")
# beta_s -60 on the default station: 60·(1.5·4 + 8) ms + atan(60·6 ms) = 1.19 rad of
# phase, past the 1 rad the gain check warns from and below the π/2 it refuses at.
WARNED_GAIN = "{controller: {beta_s: -60.0}}"


def _ScenarioWarnings(caught, key):
    return [str(w.message) for w in caught
            if issubclass(w.category, ScenarioWarning) and key in str(w.message)]


def test_cli_says_a_scenario_warning_once_with_its_file_and_key(tmp_path):
    scenario_file = tmp_path / "fast_gain.yaml"
    scenario_file.write_text(WARNED_GAIN)
    parser = argparse.ArgumentParser()
    cli._AddRunOptions(parser)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cli.ScenarioFromArguments(parser.parse_args([str(scenario_file)]))
    said = _ScenarioWarnings(caught, "controller.beta_s")
    assert len(said) == 1, said
    assert said[0].startswith(f"{scenario_file}: controller.beta_s (60 1/s) leaves")


def test_simulate_command_says_a_scenario_warning_once(tmp_path):
    scenario_file = tmp_path / "fast_gain.yaml"
    scenario_file.write_text(WARNED_GAIN)
    # --out on a file: the command stops (exit 2) once the scenario is checked.
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = cli.main(["simulate", str(scenario_file), "--speed", "0.008",
                         "--out", str(not_a_folder)])
    assert code == 2
    said = _ScenarioWarnings(caught, "controller.beta_s")
    assert len(said) == 1, said
    assert said[0].startswith(f"{scenario_file}: ")


class _WrongPorts(StraightProportional):
    """StraightProportional whose accessor ``accessor`` returns a vector port of ``size``."""

    def __init__(self, accessor, direction, size, **kwargs):
        super().__init__(**kwargs)
        if direction == "output":
            port = self.DeclareVectorOutputPort(
                "wrong", size, lambda context, output: output.SetFromVector(np.zeros(size)))
        else:
            port = self.DeclareVectorInputPort("wrong", size)
        setattr(self, accessor, lambda: port)


@pytest.mark.parametrize("accessor, direction, size, needed", [
    ("get_errors_output_port", "output", 4, len(ERROR_NAMES)),
    ("get_V_WE_desired_output_port", "output", 3, 6),
    ("get_speed_command_output_port", "output", 2, 1),
    ("get_p_DC_W_input_port", "input", 2, 3),
])
def test_custom_controller_ports_of_the_wrong_size_refused_at_build(
        accessor, direction, size, needed):
    def Make(scenario, plan):
        control = scenario.controller
        return _WrongPorts(accessor, direction, size, speed=plan.path.speed,
                           max_acceleration=control.max_acceleration,
                           max_jerk=control.max_jerk, period=plan.period,
                           offset=plan.station.bookkeeping_fraction * plan.period)

    with pytest.raises(ValueError, match=(
            rf"_WrongPorts\.{accessor}\(\) \(the {direction} port 'wrong'\) has size "
            rf"{size}, MakeController's contract needs {needed}")):
        BuildPathFollowingDiagram(_Scenario(), path=_Path(), check_reachable=False,
                                  make_controller=Make)


def _PushScenario(force, frame="world", duration=0.1):
    return LoadScenario(data="{%s, disturbances: {pushes: [{at: 1.5, force: %s, "
                             "duration: %g, frame: %s}]}}"
                             % (BASE, force, duration, frame))


def test_push_beyond_the_effort_limits_refused_naming_the_joint_and_the_bound():
    scenario = _PushScenario("[1e9, 0, 0]")
    with pytest.raises(ScenarioError) as raised:
        BuildPathFollowingDiagram(scenario, check_reachable=False)
    message = str(raised.value)
    assert re.search(r"disturbances.pushes\[0\].force \(\[1e\+09, 0, 0\] N in world\) "
                     r"needs joint \d to resist .* N m .*beyond its effort limit", message)
    # The bound said is the one enforced: the force of the largest magnitude the arm
    # holds in that direction (|Jᵀ F| within the effort limits where it loads the arm
    # least) is built; 1 % more is refused.
    most = float(re.search(r"bear at most (\S+) N in that direction", message).group(1))
    from drake_pathfollow.systems.disturbances import PushLoadAt

    plan = PlanRun(scenario, check_reachable=False)
    ratios = [PushLoadAt(plan.plant, plan.frame_E, q, [most, 0, 0], pulse_peak=1.0).ratio
              for q in plan.q_along_path]
    # "%.3g" rounds the bound by at most half a unit of its third digit.
    assert min(ratios) == pytest.approx(1.0, abs=5e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)  # it moves the tool far
        BuildPathFollowingDiagram(_PushScenario(f"[{0.99 * most}, 0, 0]"),
                                  check_reachable=False)
    with pytest.raises(ScenarioError, match=r"pushes\[0\].force .* beyond its effort"):
        BuildPathFollowingDiagram(_PushScenario(f"[{1.01 * most}, 0, 0]"),
                                  check_reachable=False)


def test_a_push_the_arm_holds_is_built_without_a_warning():
    # README: 20 N for 0.1 s moves the IRB 120's tool 34 mm; the run's foot point follows
    # the tool (it never re-acquires) and the run completes, so nothing to warn of.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        BuildPathFollowingDiagram(_PushScenario("[0, 20, 0]", frame="path"),
                                  check_reachable=False)
    assert not _ScenarioWarnings(caught, "disturbances.pushes")


def test_push_after_the_run_names_the_scenario_file(tmp_path):
    scenario_file = tmp_path / "late_push.yaml"
    scenario_file.write_text("{%s, disturbances: {pushes: [{at: 100.0, force: [0, 1, 0]}]}}"
                             % BASE)
    scenario = LoadScenario(filename=scenario_file)
    with pytest.raises(ScenarioError, match=(
            rf"^{re.escape(str(scenario_file))}: disturbances.pushes\[0\]: at \+ duration "
            r"\(100.1 s\) must be within the run")):
        BuildPathFollowingDiagram(scenario, check_reachable=False)
