"""Every bad input is refused before any work, with one line naming the file, key or
option and exit code 2 (issue #12): scenario files that are not regular files, too large,
or YAML alias bombs; points files that are missing, folders, devices, FIFOs or too large;
an --out that cannot take the outputs; scenario values of the wrong shape, not finite or
out of range. The command line is run as a user runs it (its own process); the value
checks of LoadScenario are called directly."""

import itertools
import os
import re
import resource
import subprocess
import sys

import numpy as np
import pytest

from drake_pathfollow.path import SavePoints
from drake_pathfollow.path.points_io import MAX_POINTS_FILE_BYTES
from drake_pathfollow.scenario import (
    MAX_SCENARIO_FILE_BYTES,
    LoadScenario,
    ScenarioError,
)

CLI = [sys.executable, "-m", "drake_pathfollow.cli"]
# An address space the alias bomb's expansion (gigabytes) cannot fit in, but the CLI (and
# pydrake) can: a run that expands it fails fast instead of swapping the machine.
_MEMORY_LIMIT = 2 << 30


def _LimitMemory():
    resource.setrlimit(resource.RLIMIT_AS, (_MEMORY_LIMIT, _MEMORY_LIMIT))


def Refused(*arguments, timeout=60):
    """Runs ``drake-pathfollow simulate`` with ``arguments``; its stderr once it exited 2
    with one error line and no traceback."""
    try:
        result = subprocess.run([*CLI, "simulate", *map(str, arguments)],
                                capture_output=True, text=True, timeout=timeout,
                                preexec_fn=_LimitMemory, check=False)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"simulate {arguments} did not end within {timeout} s")
    err = result.stderr
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert result.returncode == 2 and len(errors) == 1, (result.returncode, err)
    assert "path:" not in result.stdout, "the run started: " + result.stdout
    return errors[0]


def Stroke(filename):
    """A 40 mm stroke in reach of the IRB 120 (as tests/test_cli.py's)."""
    x = np.linspace(0.34, 0.38, 21)
    SavePoints(filename, np.column_stack([x, np.full_like(x, -0.05), np.full_like(x, 0.12)]))
    return filename


def BillionLaughs(levels=9, width=9):
    """A scenario whose aliases expand to width**levels numbers (9**9 = 387 million, a
    few GB as Python lists) from a few hundred bytes; initial_joints passes the key check
    (a list) and time_margin makes the loader print the whole expansion."""
    names = "abcdefghijklmnop"[:levels]
    lines = ["initial_joints:", f"- &{names[0]} [{','.join(['0'] * width)}]"]
    for previous, name in itertools.pairwise(names):
        lines.append(f"- &{name} [{','.join([f'*{previous}'] * width)}]")
    lines.append(f"time_margin: *{names[-1]}")
    return "\n".join(lines) + "\n"


# Scenario files.

def test_an_alias_bomb_is_refused_before_it_expands(tmp_path):
    scenario = tmp_path / "laughs.yaml"
    scenario.write_text(BillionLaughs())
    assert scenario.stat().st_size < 400
    error = Refused(scenario, timeout=30)
    assert "laughs.yaml line 3" in error and "alias" in error


def test_an_alias_is_refused_even_a_harmless_one():
    # The documented choice: no aliases at all in a scenario (none is needed).
    with pytest.raises(ScenarioError, match=r"line 2: YAML aliases \(\*v\)"):
        LoadScenario(data="start_offset: &v [0.0, 0.0, 0.0]\nX_WP: {rpy: *v}\n")


def test_a_scenario_larger_than_the_cap_is_refused_unread(tmp_path):
    scenario = tmp_path / "huge.yaml"
    with open(scenario, "wb") as f:
        f.truncate(MAX_SCENARIO_FILE_BYTES + 1)  # sparse: no disk used
    error = Refused(scenario)
    assert "huge.yaml" in error and f"{MAX_SCENARIO_FILE_BYTES} bytes" in error


@pytest.mark.parametrize("kind", ["folder", "fifo", "device"])
def test_a_scenario_that_is_not_a_regular_file_is_refused(tmp_path, kind):
    scenario = tmp_path / "scenario.yaml"
    if kind == "folder":
        scenario.mkdir()
    elif kind == "fifo":
        os.mkfifo(scenario)  # today's check, is_file(), says "no such file" of it
    else:
        scenario.symlink_to("/dev/zero")
    error = Refused(scenario, timeout=30)
    assert str(scenario) in error and "must be a regular file" in error


# Points files.

def test_a_missing_points_file_is_named(tmp_path):
    error = Refused("--points", tmp_path / "missing.csv", "--out", tmp_path / "out")
    assert "--points" in error and "missing.csv: no such points file" in error


def test_a_missing_points_file_of_a_scenario_is_named(tmp_path):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text("workpiece: none\npath: {source: file, file: scan.csv}\n")
    error = Refused(scenario, "--out", tmp_path / "out")
    assert "scenario.yaml: path.file" in error and "no such points file" in error
    assert str(tmp_path / "scan.csv") in error


@pytest.mark.parametrize("kind", ["folder", "fifo", "device"])
def test_a_points_file_that_is_not_a_regular_file_is_refused(tmp_path, kind):
    # A folder named x.csv: IsADirectoryError today; a FIFO blocks the run for ever; a
    # link to /dev/zero named in a scenario is read until the memory runs out.
    points = tmp_path / "x.csv"
    if kind == "folder":
        points.mkdir()
    elif kind == "fifo":
        os.mkfifo(points)
    else:
        points.symlink_to("/dev/zero")
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text("workpiece: none\npath: {source: file, file: x.csv}\n")
    for arguments in (["--points", points], [scenario]):
        error = Refused(*arguments, "--out", tmp_path / "out", timeout=30)
        assert str(points) in error and "must be a regular file" in error


def test_a_points_file_larger_than_the_cap_is_refused_unread(tmp_path):
    points = tmp_path / "scan.csv"
    with open(points, "wb") as f:
        f.truncate(MAX_POINTS_FILE_BYTES + 1)
    error = Refused("--points", points, "--out", tmp_path / "out")
    assert "scan.csv" in error and f"{MAX_POINTS_FILE_BYTES} bytes" in error


def test_a_points_file_that_is_not_text_is_named(tmp_path):
    points = tmp_path / "scan.csv"
    points.write_bytes(b"x,y,z\n0.3,0,0.1\n\xff\xfe\n")
    error = Refused("--points", points, "--out", tmp_path / "out")
    assert "scan.csv: not UTF-8 text" in error


# --out.

def test_a_text_file_named_npy_is_said_to_be_no_npy_file(tmp_path):
    # numpy's advice was to load it with allow_pickle.
    fake = tmp_path / "fake.npy"
    fake.write_text("x,y,z\n0.34,-0.05,0.12\n0.35,-0.05,0.12\n")
    error = Refused("--points", fake, "--out", tmp_path / "out")
    assert error.startswith(f"error: {fake}: not a .npy array file") and (
        "a text file" in error and "pickle" not in error), error


def test_an_out_that_is_a_file_is_refused_before_any_work(tmp_path):
    taken = tmp_path / "taken"
    taken.write_text("mine\n")
    error = Refused("--points", Stroke(tmp_path / "stroke.csv"), "--out", taken)
    assert f"--out {taken}: exists and is not a folder" in error
    assert taken.read_text() == "mine\n"


def test_an_out_where_nothing_can_be_written_is_refused_before_any_work(tmp_path):
    # /proc takes no files, not even root's (a chmod'ed folder would not stop root).
    error = Refused("--points", Stroke(tmp_path / "stroke.csv"), "--out", "/proc")
    assert "--out /proc: cannot write there" in error
    error = Refused("--points", tmp_path / "stroke.csv", "--out", "/proc/no/such/run")
    assert "--out /proc/no/such/run: cannot create the folder" in error


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_an_out_in_a_read_only_folder_is_refused(tmp_path):
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        error = Refused("--points", Stroke(tmp_path / "stroke.csv"), "--out", folder)
    finally:
        folder.chmod(0o755)
    assert f"--out {folder}: cannot write there" in error


# Scenario values, through the command line: the key and the file named, before the run.

@pytest.mark.parametrize("text, message", [
    ("start_offset: 0.01", "'start_offset' must be a list of numbers, got 0.01"),
    ("controller: {max_jerk: .inf}", "'controller.max_jerk' must be a finite number"),
    ("station: !SimEgmStation {servo_kp: -400}", "station.servo_kp must be > 0"),
    # Third new-user round: a mapping or a number for the list of pushes was a KeyError
    # traceback (no words for "a list of PushConfig").
    ("disturbances: {pushes: {at: 1.0}}", "'disturbances.pushes' must be a list of "
     "mappings, one a line ('- {at, force, duration, frame}'), got {'at': 1.0}"),
    ("disturbances: {pushes: 5}", "'disturbances.pushes' must be a list of mappings"),
])
def test_a_bad_value_names_the_key_and_the_file(tmp_path, text, message):
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(text + "\n")
    error = Refused(scenario, "--out", tmp_path / "out")
    assert f"{scenario}: " in error and message in error


@pytest.mark.parametrize("text, message", [
    # Refused as the plant was built: "error: tool 'grinder' is not one of
    # ('sanding_tool',)", no file.
    ("tool: grinder", "tool 'grinder' is not one of sanding_tool"),
    # "error: Maximum allowed dimension exceeded", from numpy.
    ("station: !SimEgmStation {plant_time_step: 1.0e-300}",
     "station.plant_time_step must be >= 1e-05 s, got 1e-300"),
    # "must be below 0 1/s" of every gain, with a 300-digit phase.
    ("station: !SimEgmStation {egm_period: 1.0e300}",
     "station.egm_period must be in [0.001, 0.2] s, got 1e+300"),
    ("station: !EgmStation {egm_period: 1.0e300}",
     "station.egm_period must be in [0.001, 0.2] s, got 1e+300"),
    ("station: !EgmStation {abort_timeout: 1.0e6}",
     "station.abort_timeout must be in (0, 60] s"),
    # The path was blamed: "reverses at control point 5".
    ("X_WP: {translation: [1.0e300, 0, 0]}",
     "X_WP.translation is in metres, and 1e+300 m is more than the 10 m a cell spans"),
    ("X_WP: {translation: [350, -60, 100]}", "is it in mm? (350 mm is 0.35 m)"),
    ("start_offset: [0, 10.5, 0]", "start_offset is in metres, and 10.5 m"),
    # Drake's "YAML root was a <class 'list'> but should have been a dict".
    ("- robot: irb120", "a scenario must be a mapping of scenario fields"),
    ("irb120", "top level is a string"),
])
def test_a_value_named_with_its_file_and_its_cause(tmp_path, text, message):
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(text + "\n")
    error = Refused(scenario, "--out", tmp_path / "out")
    assert error.startswith(f"error: {scenario}: ") and message in error, error


@pytest.mark.parametrize("arguments, named", [
    # numpy's MemoryError and a traceback, exit 1.
    ("source: helix, generator_args: {turns: 1.0e9}", "turns 1e+09"),
    # Refused, but naming no file.
    ("source: blade_raster, generator_args: {passes: -1}", "passes must be >= 1"),
    ("source: blade_raster, generator_args: {passes: 1.0e9}", "passes (1000000000)"),
    ("source: blade_raster, generator_args: {twist_deg: 1.0e300}",
     "twist_deg must be within ±90"),
])
def test_generator_arguments_name_the_file_the_generator_and_the_argument(
        tmp_path, arguments, named):
    scenario = tmp_path / "generated.yaml"
    scenario.write_text("path: {%s}\n" % arguments)
    error = Refused(scenario, "--out", tmp_path / "out")
    generator = arguments.split(",")[0].split()[-1]
    assert error.startswith(f"error: {scenario}: path.generator_args of generator "
                            f"'{generator}': ") and named in error, error


# Scenario values, by LoadScenario.

@pytest.mark.parametrize("text, message", [
    # Not a list where a vector is expected (Drake: "'float' object is not iterable").
    ("start_offset: 0.01", "'start_offset' must be a list of numbers"),
    ("X_WP: {rpy: 0}", "'X_WP.rpy' must be a list of numbers"),
    ("start_offset: [0, zero, 0]", r"'start_offset\[1\]' must be a number"),
    ("path: 0.01", "'path' must be a mapping"),
    ("station: 3", "'station' must be !SimEgmStation {...} or !EgmStation {...}"),
    # Not finite: accepted by the key check and the range checks today.
    ("controller: {max_jerk: .inf}", "'controller.max_jerk' must be a finite number"),
    ("controller: {k1: .inf}", "'controller.k1' must be a finite number"),
    ("controller: {beta_s: -.inf}", "'controller.beta_s' must be a finite number"),
    ("time_margin: .inf", "'time_margin' must be a finite number"),
    ("path: {generator_args: {passes: .inf}}", "'path.generator_args.passes' must be a"),
    ("station: !EgmStation {abort_timeout: .inf}", "'station.abort_timeout' must be a fin"),
    ("path: {speed: 1e999}", "'path.speed' must be a finite number"),
    # Out of range: accepted today, the run then diverges or fails deep inside.
    ("station: !SimEgmStation {servo_kp: -400}", "station.servo_kp must be > 0"),
    ("station: !SimEgmStation {servo_kd: -40}", "station.servo_kd must be > 0"),
    ("station: !SimEgmStation {servo_ki: -1}", "station.servo_ki must be >= 0"),
    # Routh-Hurwitz of s³ + kd s² + kp s + ki: ki < kp kd = 16000.
    ("station: !SimEgmStation {servo_ki: 16000}", "servo_ki .* must be < servo_kp"),
    # Explicit plant step h = 1 ms: kp h² + 2 kd h = 4.08 >= 4.
    ("station: !SimEgmStation {servo_kp: 4.0e+6}", "too large for plant_time_step"),
    ("station: !SimEgmStation {egm_period: 0.0045}", "must be a whole number of plant"),
    ("controller: {latency_compensation: 5.0}", "latency_compensation must be <= 1"),
    ("disturbances: {noise_seed: -1}", "noise_seed must be an integer in"),
    ("station: !EgmStation {max_datagram_bytes: 100000}", "max_datagram_bytes must be in"),
])
def test_bad_values_name_the_key(text, message):
    with pytest.raises(ScenarioError, match=message.replace("{", r"\{").replace("}", r"\}")):
        LoadScenario(data=text)


@pytest.mark.parametrize("text, key, value", [
    # YAML 1.1 reads an exponent without a point as a string; YAML 1.2 and people as a
    # number.
    ("path: {speed: 1e-2}", ("path", "speed"), 0.01),
    ("controller: {k1: 1E+1}", ("controller", "k1"), 10.0),
    ("disturbances: {stall_at: 2E0}", ("disturbances", "stall_at"), 2.0),
    # ... and one with a point whose exponent has no sign (1.1 wants 1.0e+6).
    ("controller: {max_jerk: 1.0e6}", ("controller", "max_jerk"), 1e6),
    ("controller: {max_jerk: .5e1}", ("controller", "max_jerk"), 5.0),
])
def test_exponents_are_numbers(text, key, value):
    scenario = LoadScenario(data=text)
    for name in key:
        scenario = getattr(scenario, name)
    assert scenario == value


@pytest.mark.parametrize("text, field", [
    # A new user's hands: each of these was accepted, and planned a path at 1e-288
    # mm/s (run for minutes at 0 %), hung the planner, overflowed it with a traceback,
    # or, for the move to the start, took its TCP cap away (250 meant as mm/s).
    ("controller: {max_angular_speed: 1.0e-300}", "controller.max_angular_speed"),
    ("controller: {max_angular_acceleration: 1.0e-300}",
     "controller.max_angular_acceleration"),
    ("controller: {max_acceleration: 1.0e-300}", "controller.max_acceleration"),
    ("controller: {max_acceleration: 1.0e300}", "controller.max_acceleration"),
    ("controller: {max_jerk: 1.0e-300}", "controller.max_jerk"),
    ("controller: {max_heading_rate: 1.0e-300}", "controller.max_heading_rate"),
    ("controller: {max_heading_acceleration: 1.0e-300}",
     "controller.max_heading_acceleration"),
    ("controller: {heading_gain: 1.0e-300}", "controller.heading_gain"),
    ("controller: {max_tilt_angle: 1.0e-300}", "controller.max_tilt_angle"),
    ("station: !SimEgmStation {max_move_tcp_speed: 250}", "station.max_move_tcp_speed"),
])
def test_limits_far_outside_any_arms_are_refused_naming_the_field(text, field):
    with pytest.raises(ScenarioError, match=re.escape(field)):
        LoadScenario(data=text)


def test_a_heading_that_cannot_turn_a_bend_at_the_slowest_speed_is_refused_quickly():
    # Within its bounds, a heading rate of 1e-3 rad/s turns the raster's U-turn at
    # 0.011 mm/s: refused before any simulation, naming the fields, in seconds (the
    # planner ran for ever below it).
    from drake_pathfollow.planning.plan_run import PlanRun

    scenario = LoadScenario(data="""
path: {source: blade_raster, generator_args: {passes: 2}, speed: 0.02}
controller: {travel: tool_plane, heading: follow, max_heading_rate: 1.0e-3}
""")
    with pytest.raises(ScenarioError, match=(
            r"the heading \(follow\) could follow the path's turn at .* mm/s, below the "
            r"0.1 mm/s a run may go: controller.max_heading_rate \(0.001 rad/s\)")):
        PlanRun(scenario)


@pytest.mark.parametrize("change, said", [
    (lambda s: setattr(s.path, "speed", -0.01), "path.speed must be > 0 m/s, got -0.01"),
    (lambda s: setattr(s, "start_offset", [0.0, 0.005]),
     "start_offset must be 3 finite numbers, got [0.0, 0.005]"),
    (lambda s: setattr(s.path, "speed", "0.02"),
     "path.speed must be > 0 m/s, got '0.02' (a str, not a number)"),
])
def test_a_scenario_changed_after_loading_is_checked_again_by_the_run(change, said):
    # A new user's hands, in the Python API: a path speed of -0.01 set after
    # LoadScenario was blamed on the points file, a start_offset of two numbers was a
    # numpy broadcast error.
    from drake_pathfollow.runs.simulate import SimulateScenario
    from drake_pathfollow.scenario import ScenarioError

    scenario = LoadScenario(data="path: {source: helix}")
    change(scenario)
    with pytest.raises(ScenarioError) as refused:
        SimulateScenario(scenario, save_figures=False)
    assert str(refused.value) == "the scenario as given to the run: " + said


def test_a_points_file_of_more_points_than_a_path_is_built_through_is_refused(tmp_path):
    # A new user's hands: the cap was 64 MB, not the README's 500 000 points, and an
    # .npy of 10^6 points (24 MB) was accepted: 180 s and 4.6 GB to build its path.
    from drake_pathfollow.path import LoadPoints
    from drake_pathfollow.path.points_io import MAX_POINTS

    s = np.linspace(0.0, 0.2, MAX_POINTS + 1)
    points = np.column_stack([0.4 + 0 * s, s, 0.1 + 0 * s])
    big = tmp_path / "scan.npy"
    np.save(big, points)
    with pytest.raises(ValueError, match=r"scan.npy: 500,001 points, more than the "
                                         r"500,000 a path is built through"):
        LoadPoints(big)
    np.save(big, points[:MAX_POINTS])
    assert len(LoadPoints(big)[0]) == MAX_POINTS


def test_a_scenario_loaded_in_python_reads_its_points_file_from_its_own_folder(
        tmp_path, monkeypatch):
    # As the command line does: a relative path.file is the scenario file's folder's,
    # not the working folder's (a new user's hands: LoadScenario then SimulateScenario
    # read scan.csv from the working folder; a file of that name there was run silently).
    from drake_pathfollow.planning.scenario_path import MakeDesiredPath
    from drake_pathfollow.scenario import ScenarioReplace

    def Line(folder, length):
        y = np.linspace(0.0, length, 11)
        rows = "\n".join(f"0.35,{float(v)!r},0.15" for v in y)
        (folder / "scan.csv").write_text("x,y,z\n" + rows + "\n")

    job, elsewhere = tmp_path / "job", tmp_path / "elsewhere"
    job.mkdir()
    elsewhere.mkdir()
    Line(job, 0.1)
    Line(elsewhere, 0.5)
    (job / "scan.yaml").write_text("path: {source: file, file: scan.csv, speed: 0.01}\n")
    monkeypatch.chdir(elsewhere)
    scenario = LoadScenario(filename=job / "scan.yaml")
    assert MakeDesiredPath(scenario).length == pytest.approx(0.1, abs=1e-9)
    # Kept by a changed copy, and by a relative name for the scenario file.
    monkeypatch.chdir(tmp_path)
    copy = ScenarioReplace(LoadScenario(filename="job/scan.yaml"), time_margin=5.0)
    monkeypatch.chdir(elsewhere)
    assert MakeDesiredPath(copy).length == pytest.approx(0.1, abs=1e-9)
    # A scenario from text has no folder: the working folder's file, as before.
    text = LoadScenario(data="path: {source: file, file: scan.csv, speed: 0.01}\n")
    assert MakeDesiredPath(text).length == pytest.approx(0.5, abs=1e-9)
