"""The drake-pathfollow command line, end to end on short runs."""

import json
from pathlib import Path

import numpy as np
import pytest

from drake_pathfollow.cli import main
from drake_pathfollow.path import SavePoints

EXPECTED_FILES = ["metrics.json", "log.npz", "log.csv", "meshcat.html", "path_3d.png",
                  "path_top.png", "cross_track.png", "speed.png", "orientation_error.png",
                  "ik_alpha.png"]


# kinematic_gear_flank (the 7 mm gear flank on the kinematic station): tests/conftest.py.


def test_simulate_writes_every_output(kinematic_gear_flank, tmp_path, capsys):
    assert main(["simulate", str(kinematic_gear_flank), "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "path completed" in printed
    for name in EXPECTED_FILES:
        assert (tmp_path / name).stat().st_size > 0, name
        assert str(tmp_path / name) in printed
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["path_completed"] is True
    # The CSV streamed during the run has a header and one row per logged tick.
    rows = (tmp_path / "log.csv").read_text().splitlines()
    assert rows[0].startswith("t,q_0,")
    assert len(rows) - 1 == metrics["samples"]
    assert "<html" in (tmp_path / "meshcat.html").read_text()[:2000].lower()


def test_simulate_a_baseline(kinematic_gear_flank, tmp_path, capsys):
    # The same scenario with the controller swapped: every output, figures included (the
    # baselines log NaN for the (θ, ψ) angles they do not have).
    assert main(["simulate", str(kinematic_gear_flank), "--scheme", "vector_field",
                 "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    for name in EXPECTED_FILES:
        assert (tmp_path / name).stat().st_size > 0, name
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["path_completed"] is True
    # The vector field keeps the tool at v (its field is normalised), 1 % for the lag.
    assert metrics["speed_max_overall_mps"] <= 1.01 * metrics["speed_target_mps"]


def test_simulate_points_file(tmp_path, capsys):
    # A gently curved 40 mm stroke on a plane 0.12 m up, in reach, with its normals.
    x = np.linspace(0.34, 0.38, 21)
    points = np.column_stack([x, -0.05 + 0.1 * (x - 0.34) ** 2 / 0.04, np.full_like(x, 0.12)])
    normals = np.tile([0.0, 0.0, 1.0], (len(x), 1))
    SavePoints(tmp_path / "stroke.csv", points, normals)
    code = main(["simulate", "--points", str(tmp_path / "stroke.csv"), "--speed", "0.02",
                 "--start-offset", "0", "0.005", "0", "--out", str(tmp_path / "out")])
    assert code == 0, capsys.readouterr()
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["speed_target_mps"] == 0.02
    assert metrics["initial_offset_m"] == pytest.approx(0.005, abs=1e-4)


def test_unreachable_path_fails_early(tmp_path, capsys):
    x = np.linspace(1.2, 1.3, 11)  # twice the IRB 120's reach
    SavePoints(tmp_path / "far.csv", np.column_stack([x, 0 * x, 0 * x + 0.1]))
    code = main(["simulate", "--points", str(tmp_path / "far.csv"), "--out",
                 str(tmp_path / "out")])
    assert code == 2
    assert "out of reach" in capsys.readouterr().err
    assert not (tmp_path / "out" / "log.npz").exists()


def test_broken_scenario_and_points(tmp_path, capsys):
    broken = tmp_path / "broken.yaml"
    broken.write_text("path: {speed: 0.01, sped: 2}\n")
    assert main(["simulate", str(broken)]) == 2
    assert "unknown key 'path.sped'" in capsys.readouterr().err
    (tmp_path / "bad.csv").write_text("x,y,z\n0,0,0\n0.1,0,nope\n")
    assert main(["simulate", "--points", str(tmp_path / "bad.csv")]) == 2
    assert "line 3" in capsys.readouterr().err
    assert main(["simulate", str(tmp_path / "missing.yaml")]) == 2
    assert "no such scenario file" in capsys.readouterr().err


def test_simulate_refuses_the_egm_station(tmp_path, capsys):
    scenario = tmp_path / "egm.yaml"
    scenario.write_text("station: !EgmStation {listen_port: 6599}\n")
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "out")]) == 2
    assert "use `drake-pathfollow run`" in capsys.readouterr().err


def _ScenarioArguments(scenario):
    import argparse
    from pathlib import Path

    return argparse.Namespace(
        scenario=Path(scenario), points=None, speed=None, robot=None, start_offset=None,
        travel=None, heading=None, direction_law=None, scheme=None)


@pytest.mark.parametrize("name", ["helix", "helix.yaml"])
def test_a_shipped_scenario_is_found_by_its_name(name, tmp_path, monkeypatch):
    from drake_pathfollow.cli import ScenarioFromArguments
    from drake_pathfollow.models import ModelsDirectory
    from drake_pathfollow.scenario import LoadScenario

    monkeypatch.chdir(tmp_path)  # no file of that name here
    scenario, base_dir = ScenarioFromArguments(_ScenarioArguments(name))
    shipped = ModelsDirectory() / "scenarios" / "helix.yaml"
    assert scenario == LoadScenario(filename=shipped)
    assert base_dir == shipped.resolve().parent


def test_a_file_of_that_name_comes_before_the_shipped_scenario(tmp_path, monkeypatch):
    from drake_pathfollow.cli import ScenarioFromArguments

    monkeypatch.chdir(tmp_path)
    (tmp_path / "helix").write_text("path:\n  speed: 0.003\n")
    scenario, base_dir = ScenarioFromArguments(_ScenarioArguments("helix"))
    assert scenario.path.speed == 0.003 and base_dir == tmp_path.resolve()


@pytest.mark.parametrize("name", ["nosuch", "elsewhere/helix"])
def test_an_unknown_scenario_name_lists_the_shipped_ones(name, tmp_path, monkeypatch):
    from drake_pathfollow.cli import ScenarioFromArguments
    from drake_pathfollow.scenario import ScenarioError

    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError, match=rf"^{name}: no such scenario file, nor a "
                       r"shipped scenario of that name \(blade_sanding, .*helix"):
        ScenarioFromArguments(_ScenarioArguments(name))


def test_a_warning_is_one_line_for_the_user(tmp_path):
    import subprocess
    import sys

    # A duplicate point (dropped with a warning), then out of reach: refused early.
    x = np.array([1.2, 1.22, 1.22, 1.24, 1.26, 1.3])
    SavePoints(tmp_path / "far.csv", np.column_stack([x, 0 * x, 0 * x + 0.1]))
    run = subprocess.run([sys.executable, "-m", "drake_pathfollow.cli", "simulate",
                          "--points", str(tmp_path / "far.csv"), "--out",
                          str(tmp_path / "out")], capture_output=True, text=True,
                         timeout=300, check=False)
    assert run.returncode == 2, run.stderr
    warned = [line for line in run.stderr.splitlines() if "dropped" in line]
    assert len(warned) == 1 and warned[0].startswith("warning: "), run.stderr
    assert "UserWarning" not in run.stderr and "return " not in run.stderr, run.stderr


def test_the_summary_says_why_a_run_could_not_be_judged(capsys):
    from drake_pathfollow.cli import PrintSummary

    reason = ("never converged: the cross-track error was still 0.152 m > 0.0005 m at "
              "t = 4.1 s, the last sample before the ramp-out")
    PrintSummary({"path_completed": True, "cross_track_rms_m": None,
                  "reasons": {"cross_track_rms_m": reason}, "realtime_factor": 1.0}, [])
    out = capsys.readouterr().out
    assert f"  warning: the tracking could not be judged: {reason}" in out.splitlines()
    PrintSummary({"path_completed": True, "cross_track_rms_m": 1e-6,
                  "tracking_cross_track_rms_m": 1e-6, "realtime_factor": 1.0}, [])
    out = capsys.readouterr().out
    assert "warning" not in out and "(" not in out
    # Judged overall but with no window once on the path (a fast, short run): its n/a
    # comes with the reason.
    reason = "the steady window is shorter than the settle time"
    PrintSummary({"path_completed": True, "cross_track_rms_m": 2e-4,
                  "reasons": {"tracking_cross_track_rms_m": reason},
                  "realtime_factor": 1.0}, [])
    assert (f"  once on the path: cross-track rms n/a, max n/a ({reason})"
            in capsys.readouterr().out.splitlines())


@pytest.mark.parametrize("options, said", [
    (dict(travel="tool_axis", heading="follow"), "--heading follow is for travel tool_plane"),
    (dict(travel="tool_plane", direction_law="theta_psi"),
     "--direction-law theta_psi is for travel tool_axis")])
def test_an_option_the_travel_mode_does_not_use_is_said(options, said, tmp_path,
                                                        monkeypatch):
    from drake_pathfollow.cli import ScenarioFromArguments

    monkeypatch.chdir(tmp_path)
    arguments = _ScenarioArguments("helix")
    for name, value in options.items():
        setattr(arguments, name, value)
    with pytest.warns(UserWarning, match=said):
        ScenarioFromArguments(arguments)


def test_the_summary_warns_of_a_robot_clock_that_disagrees_often(capsys):
    from drake_pathfollow.cli import PrintSummary

    base = {"path_completed": True, "cross_track_rms_m": 1e-6, "realtime_factor": 1.0,
            "egm_ticks": 2685, "egm_late_cycles": 0, "egm_lost_cycles": 0,
            "egm_holds": 0, "egm_clamped_cycles": 0}
    PrintSummary(dict(base, egm_tm_disagreements=2682), [])
    assert "header.tm disagreed with its seqnos and arrival times on 2682 of 2685" in (
        capsys.readouterr().out)
    # A few (late datagrams now and then) are not worth a line: 1 % of the messages.
    PrintSummary(dict(base, egm_tm_disagreements=26), [])
    assert "warning" not in capsys.readouterr().out


def test_a_terminal_gone_does_not_end_a_run_with_an_error():
    # After SIGHUP (an ssh session dropped) every print raises EIO: the run must still
    # bring the arm to rest and write its outputs, so the writes are dropped instead.
    from drake_pathfollow.cli import _Tolerant

    class Gone:
        encoding = "utf-8"

        def write(self, text):
            raise OSError(5, "Input/output error")

        def flush(self):
            raise OSError(5, "Input/output error")

    stream = _Tolerant(Gone())
    assert stream.write("t 1.00 s path 10 %\n") == len("t 1.00 s path 10 %\n")
    stream.flush()
    print("done: path completed", file=stream, flush=True)
    assert stream.encoding == "utf-8"


def test_the_summary_says_how_often_the_tool_left_the_path(capsys):
    from drake_pathfollow.cli import PrintSummary

    PrintSummary({"path_completed": True, "cross_track_rms_m": 1e-6,
                  "tracking_cross_track_rms_m": 1e-6, "excursions": 2,
                  "excursion_max_m": 0.0344, "recovery_time_max_s": 0.77,
                  "realtime_factor": 1.0}, [])
    assert ("  left the path 2 time(s) after arriving: up to 34.400 mm off, back within "
            "0.77 s") in capsys.readouterr().out.splitlines()
    PrintSummary({"path_completed": True, "cross_track_rms_m": 1e-6, "excursions": 0,
                  "realtime_factor": 1.0}, [])
    assert "left the path" not in capsys.readouterr().out


def test_the_summary_says_why_a_path_is_not_completed(capsys):
    from drake_pathfollow.cli import PrintSummary

    reason = "the tool stopped 0.00175 m from the path's end point (tolerance 0.0005 m)"
    PrintSummary({"path_completed": False, "cross_track_rms_m": 1e-6,
                  "reasons": {"path_completed": reason}, "ik_alpha_min": 0.873505709552871,
                  "realtime_factor": 1.0}, [])
    lines = capsys.readouterr().out.splitlines()
    assert lines[:2] == ["done: path NOT completed", f"  because {reason}"]
    assert "  ik alpha min 0.874, realtime factor 1.00" in lines


@pytest.mark.parametrize("missing", ["workpieces/blade.obj", "workpieces/blade.sdf",
                                     "abb_irb120/irb120.urdf"])
def test_a_missing_model_file_is_one_line_naming_it(missing, tmp_path, monkeypatch,
                                                     capsys):
    import shutil

    import drake_pathfollow.models as models

    # An installation without that file (the real models stay as they are).
    broken = tmp_path / "models"
    shutil.copytree(models.ModelsDirectory(), broken)
    (broken / missing).unlink()
    monkeypatch.setattr(models, "ModelsDirectory", lambda: broken)
    # Drake's "RuntimeError: URI 'package://…' resolved to '…' which does not exist",
    # a traceback from the plan, exit 1.
    assert main(["simulate", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [
        f"error: {broken / missing}: model file missing (package://drake_pathfollow/"
        f"{missing}): the drake_pathfollow installation is incomplete; restore the file, "
        "or reinstall (pip install .)"], err


@pytest.mark.parametrize("speed, said", [
    # argparse's own: "invalid float value: '10mm/s'".
    ("10mm/s", "the speed is a number of m/s, without its unit: --speed 0.01 for 10mm/s"),
    ("0.5 m/s", "--speed 0.5 for 0.5 m/s"),
    ("fast", "the speed is a number of m/s (0.01 for 10 mm/s), got 'fast'"),
])
def test_a_speed_with_its_unit_says_the_speed_is_in_metres_per_second(speed, said,
                                                                      capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", "--speed", speed])
    assert exit_.value.code == 2
    assert said in capsys.readouterr().err


def test_a_fourth_start_offset_value_is_said_as_one(tmp_path, capsys):
    # It was read as the scenario: "error: 0: no such scenario file ...".
    code = main(["simulate", "--start-offset", "0", "0.01", "0", "0", "--out",
                 str(tmp_path / "out")])
    assert code == 2
    assert capsys.readouterr().err.splitlines() == [
        "error: --start-offset takes exactly 3 values (DX DY DZ, m in W), and the one "
        "after them (0) was read as the scenario file; give 3: --start-offset 0 0.01 0"]


def test_a_ctrl_c_while_the_command_imports_is_one_line_not_a_traceback(monkeypatch,
                                                                         capsys):
    # New-user QA: Ctrl-C in the first half second printed a KeyboardInterrupt
    # traceback (the console script imported the command before any handler existed).
    import importlib
    import tomllib

    from drake_pathfollow import console

    project = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml")
                            .read_text())
    assert project["project"]["scripts"]["drake-pathfollow"] == (
        "drake_pathfollow.console:main")

    def Interrupted(name):
        raise KeyboardInterrupt

    monkeypatch.setattr(importlib, "import_module", Interrupted)
    assert console.main() == 130
    assert capsys.readouterr().err == (
        "interrupted: SIGINT while the command was starting: nothing was run\n")


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "0"])
def test_a_connect_timeout_that_never_ends_or_has_ended_is_refused(value, capsys):
    # New-user audit: nan and inf waited for ever (the process had to be killed), -1
    # failed at once "within -1 s".
    with pytest.raises(SystemExit) as exited:
        main(["run", "gear_flank", "--connect-timeout", value])
    assert exited.value.code == 2
    assert (f"--connect-timeout: must be a finite number of seconds > 0, got '{value}'"
            in capsys.readouterr().err)


def test_a_start_out_of_reach_without_normals_says_to_give_them(tmp_path, capsys):
    # New-user audit: a vertical line without normals (the default normal +X_W there:
    # the tool pointing back at the arm) was refused with "move the workpiece or the
    # offset" only; the same line with normals facing the arm runs.
    z = np.linspace(0.10, 0.14, 41)
    line = np.column_stack([np.full_like(z, 0.35), np.zeros_like(z), z])
    bare = tmp_path / "vertical.csv"
    np.savetxt(bare, line, delimiter=",", header="x,y,z", comments="")
    assert main(["simulate", "--points", str(bare), "--speed", "0.02",
                 "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "the start pose is out of reach" in err
    assert ("the path has no normals, so the tool approaches against the default one "
            "(+Z_W, or +X_W where the path starts vertical): give the surface's outward "
            "normals") in err


def test_an_infinite_speed_is_refused_as_not_finite(capsys):
    # New-user audit: "must be > 0 m/s, got inf" (inf is > 0).
    assert main(["simulate", "helix", "--speed", "inf"]) == 2
    assert "path.speed must be a finite number > 0 m/s, got inf" in capsys.readouterr().err


def test_a_shipped_scenario_taken_for_a_missing_file_is_said(tmp_path, monkeypatch, capsys):
    # New-user audit: `simulate blade_sanding.yaml` in a folder without that file ran the
    # shipped scenario without a word. A bare name (`simulate helix`) is the shipped one,
    # as the README lists them.
    monkeypatch.chdir(tmp_path)
    # A start offset it refuses: the run ends right after the scenario is read.
    assert main(["simulate", "helix.yaml", "--start-offset", "0", "0", "100"]) == 2
    captured = capsys.readouterr()
    assert (f"scenario: no file helix.yaml in {tmp_path}: the shipped scenario"
            in captured.out)
    assert "start_offset" in captured.err
    assert main(["simulate", "helix", "--start-offset", "0", "0", "100"]) == 2
    assert "scenario: no file" not in capsys.readouterr().out


def test_a_points_file_beside_a_generated_source_is_warned_and_home_expanded(tmp_path):
    from drake_pathfollow.scenario import (
        LoadScenario, ScenarioPointsFile, ScenarioWarning)

    with pytest.warns(ScenarioWarning, match=r"path\.file \(scan\.csv\) is not read: "
                                             r"path\.source is 'helix'"):
        LoadScenario(data="path: {source: helix, file: scan.csv}")
    scenario = LoadScenario(data="path: {source: file, file: ~/scan.csv}")
    assert ScenarioPointsFile(scenario, tmp_path) == Path.home() / "scan.csv"


def test_version_names_the_package_its_code_and_drake(capsys):
    # A bug report needs them (a new user's hands: --version was a usage error).
    from importlib.metadata import version

    from drake_pathfollow.cli import main
    from drake_pathfollow.studies.engine import PackageFingerprint

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"drake-pathfollow {version('drake_pathfollow')} "
                          f"(code {PackageFingerprint()}; drake {version('drake')}, Python ")


def test_a_run_on_the_robot_stops_on_ctrl_z_and_ignores_the_terminal_stops():
    # A suspended PC leaves the controller running on at its last speed: SIGTSTP stops
    # the run (test_cli_run), SIGTTOU and SIGTTIN (a background run at its terminal) are
    # ignored while it runs; a simulation may be suspended as any program.
    import signal as signals

    from drake_pathfollow.cli import StopFlag
    from drake_pathfollow.runs.stop_signals import (
        ROBOT_IGNORED_SIGNALS, ROBOT_STOP_SIGNALS, STOP_SIGNALS)

    assert signals.SIGTSTP in ROBOT_STOP_SIGNALS and signals.SIGTSTP not in STOP_SIGNALS
    assert {signals.SIGTTOU, signals.SIGTTIN} <= set(ROBOT_IGNORED_SIGNALS)
    before = {n: signals.getsignal(n) for n in (signals.SIGTTOU, signals.SIGTTIN)}
    with StopFlag(signals=ROBOT_STOP_SIGNALS, ignored=ROBOT_IGNORED_SIGNALS) as stop:
        for number in before:
            assert signals.getsignal(number) == signals.SIG_IGN
        signals.raise_signal(signals.SIGTTIN)  # ignored: the test goes on
        assert stop() is None
    assert {n: signals.getsignal(n) for n in before} == before
