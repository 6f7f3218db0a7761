"""The scenario loader's reading of YAML (drake_pathfollow.yaml_input, shared with the
study spec): keys given twice, syntax errors in one line, an empty file; and the checks
of CheckScenario a run would otherwise make late, or never: the slowest path speed, the
generator's arguments, initial joints within the robot's limits."""

import math

import pytest

from drake_pathfollow.models import ArmLimits, MakeRobotPlant
from drake_pathfollow.scenario import LoadScenario, ScenarioError


def _File(tmp_path, text: str, name: str = "scenario.yaml"):
    (tmp_path / name).write_text(text)
    return tmp_path / name


# 3. Keys given twice.

@pytest.mark.parametrize("text, key, line, first", [
    ("robot: irb120\nrobot: irb1200\n", "robot", 2, 1),
    ("path:\n  speed: 0.01\n  source: helix\n  speed: 0.02\n", "speed", 4, 2),
    ("path: {speed: 0.01, speed: 0.02}\n", "speed", 1, 1),
    ("station: !SimEgmStation\n  delay: 0.01\n  delay: 0.02\n", "delay", 3, 2),
])
def test_a_key_given_twice_is_refused_with_its_line(tmp_path, text, key, line, first):
    # PyYAML keeps the last silently: the old loader ran the IRB 1200 of the first case.
    filename = _File(tmp_path, text)
    with pytest.raises(ScenarioError) as error:
        LoadScenario(filename=filename)
    assert str(error.value) == (
        f"{filename} line {line}: the key '{key}' is given twice in one mapping (first on "
        f"line {first}): YAML would keep only the last one silently; remove one")


# 4. A syntax error is one line.

def test_a_syntax_error_is_one_line_naming_the_file_and_the_line(tmp_path):
    filename = _File(tmp_path, "robot: irb120\npath: [\n  speed: 0.01\n")
    with pytest.raises(ScenarioError) as error:
        LoadScenario(filename=filename)
    message = str(error.value)
    assert "\n" not in message and message.startswith(f"{filename}: not valid YAML: ")
    # Where it broke (the end of the text: line 4 after three newlines) and what was open.
    assert message.endswith("line 4, column 1: expected ',' or ']', but got '<stream end>' "
                            "(while parsing a flow sequence started on line 2, column 7)")


# 5. An empty file.

@pytest.mark.parametrize("text", ["", "# only a comment\n", "\n\n   \n", "---\n"])
def test_an_empty_scenario_file_says_so(tmp_path, text):
    filename = _File(tmp_path, text)
    with pytest.raises(ScenarioError, match=f"^{filename}: the scenario file is empty"):
        LoadScenario(filename=filename)


def test_an_empty_scenario_file_exits_2_through_the_cli(tmp_path, capsys):
    from drake_pathfollow.cli import main

    filename = _File(tmp_path, "# to be written\n")
    assert main(["simulate", str(filename), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and f"{filename}: the scenario file is empty" in error


# 8a. The slowest path speed.

def test_a_path_speed_below_a_tenth_of_a_millimetre_per_second_is_refused():
    for speed in (1e-6, 1e-5, 9.99e-5):
        with pytest.raises(ScenarioError, match=r"path\.speed must be >= 0\.0001 m/s "
                                                r"\(0\.1 mm/s.*got " + f"{speed:g}$"):
            LoadScenario(data=f"path: {{speed: {speed!r}}}")
    # The bound itself is a speed a run may have.
    assert LoadScenario(data="path: {speed: 1.0e-4}").path.speed == 1e-4


# 8b. The generator's arguments, against its signature.

def test_an_argument_the_generator_does_not_take_is_named_at_load(tmp_path):
    filename = _File(tmp_path, "path: {source: helix, generator_args: {radius: 0.04, "
                               "pich: 0.02}, speed: 0.01}\n")
    with pytest.raises(ScenarioError) as error:
        LoadScenario(filename=filename)
    message = str(error.value)
    assert message.startswith(f"{filename}: ") and "path.generator_args.pich" in message
    assert "helix" in message and "pitch" in message  # what it does take


def test_a_fraction_for_a_count_is_named_at_load():
    with pytest.raises(ScenarioError, match=r"path\.generator_args\.passes must be a whole "
                                            r"number .*got 1\.5$"):
        LoadScenario(data="path: {source: blade_raster, generator_args: {passes: 1.5}}")
    assert LoadScenario(
        data="path: {source: blade_raster, generator_args: {passes: 2.0}}"
    ).path.generator_args == {"passes": 2.0}


# 8c. Initial joints within the robot's limits.

@pytest.mark.parametrize("robot, joint, value", [
    ("irb120", 0, 10.0), ("irb120", 2, -2.0), ("irb1200", 2, 1.5), ("irb1200", 5, -7.0)])
def test_initial_joints_outside_the_robots_limits_are_refused_naming_the_joint(
        robot, joint, value):
    q = [0.0, 0.0, 0.0, 0.0, 0.5, 0.0]
    q[joint] = value
    # The model's own limits (the one source of them), in degrees as the message says.
    limits = ArmLimits(MakeRobotPlant(robot))
    low, high = (math.degrees(limits.position_lower[joint]),
                 math.degrees(limits.position_upper[joint]))
    with pytest.raises(ScenarioError) as error:
        LoadScenario(data=f"robot: {robot}\ninitial_joints: {q}\n")
    assert f"initial_joints[{joint}] = {value:g} rad" in str(error.value)
    assert f"outside joint {joint + 1}'s limits [{low:.0f} deg, {high:.0f} deg]" in str(
        error.value)
    # At the limit itself: accepted.
    q[joint] = float(limits.position_upper[joint] if value > 0 else
                     limits.position_lower[joint])
    assert LoadScenario(data=f"robot: {robot}\ninitial_joints: {q}\n").initial_joints == q
