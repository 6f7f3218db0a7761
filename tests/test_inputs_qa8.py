"""QA8 (a new user's report), items 2, 4, 7 and 11.

2. A run refused before it moves (a bad points file, a scenario value refused as the loop
   is built, an unreachable path) leaves its --out folder as it was: before, the earlier
   run's outputs were removed first (10 files to 0, or to one empty log.csv).
4. ``--points`` with normals on a scenario whose path.use_normals is false (helix): the
   file's normals orient the tool, and one line says so (they were dropped silently).
7. CSV mistakes: semicolons (with decimal commas), tabs or spaces between the values
   say "values must be comma-separated" (not "header must be 'x,y,z'"); a trailing
   comma is an empty last column; a header with units of metres (``X [m]``, ``x (m)``)
   is read, one in millimetres refused saying the file must be in metres.
11. No "Meshcat listening for connections" line without --meshcat; the "points:" line
   names a scenario's path.file by its absolute path, as it does for --points.
"""

import argparse
import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.path import LoadPoints, SavePoints
from drake_pathfollow.runs.output_folder import OUTPUT_FILES

CLI = [sys.executable, "-m", "drake_pathfollow.cli"]


def Simulate(*arguments, cwd=None, timeout=300):
    return subprocess.run([*CLI, "simulate", *map(str, arguments)], capture_output=True,
                          text=True, timeout=timeout, check=False, cwd=cwd)


def EarlierRun(folder: Path) -> dict[str, str]:
    """A folder as a finished run leaves it (every output, here small stand-ins) and a
    file of the user's; returns each file's digest."""
    folder.mkdir(parents=True)
    for name in OUTPUT_FILES:
        (folder / name).write_text(f"the earlier run's {name}\n")
    (folder / "notes.txt").write_text("mine\n")
    return Digests(folder)


def Digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.iterdir())}


def ThreePoints(tmp_path: Path) -> Path:
    filename = tmp_path / "three.csv"
    SavePoints(filename, np.array([[0.3, 0.0, 0.12], [0.31, 0.0, 0.12], [0.32, 0.0, 0.12]]))
    return filename


# --- item 2: a run refused before it moves keeps the earlier run's outputs -----------
def test_a_bad_points_file_leaves_the_earlier_runs_outputs(tmp_path):
    out = tmp_path / "out"
    before = EarlierRun(out)
    result = Simulate("--points", ThreePoints(tmp_path), "--out", out)
    assert result.returncode == 2 and "need at least 4 points" in result.stderr, \
        result.stderr
    # Before: "--out ...: removed the earlier run's metrics.json, ..." and 0 files left.
    assert "removed the earlier run's" not in result.stdout, result.stdout
    assert Digests(out) == before


def test_an_unreachable_path_leaves_the_earlier_runs_outputs(tmp_path):
    from drake_pathfollow.cli import main

    out = tmp_path / "out"
    before = EarlierRun(out)
    x = np.linspace(1.2, 1.3, 11)  # twice the IRB 120's reach: the plan refuses it
    SavePoints(tmp_path / "far.csv", np.column_stack([x, 0 * x, 0 * x + 0.1]))
    assert main(["simulate", "--points", str(tmp_path / "far.csv"), "--out", str(out)]) == 2
    assert Digests(out) == before


def test_a_scenario_value_refused_as_the_loop_is_built_leaves_the_outputs(tmp_path):
    # A push after the run's end is refused while the loop is built (the recorder has
    # opened its log.csv by then): the earlier log.csv comes back, nothing else changes;
    # without an earlier log.csv none is left (before: one empty log.csv).
    from drake_pathfollow.cli import main

    scenario = tmp_path / "push.yaml"
    scenario.write_text(
        (ModelsDirectory() / "scenarios" / "gear_flank.yaml").read_text()
        + "disturbances:\n  pushes: [{at: 500.0, force: [0, 20, 0], duration: 0.1}]\n")
    out = tmp_path / "out"
    before = EarlierRun(out)
    assert main(["simulate", str(scenario), "--out", str(out)]) == 2
    assert Digests(out) == before
    (out / "log.csv").unlink()
    before = Digests(out)
    assert main(["simulate", str(scenario), "--out", str(out)]) == 2
    assert Digests(out) == before


def test_a_refused_run_does_not_create_its_out_folder(tmp_path):
    from drake_pathfollow.cli import main

    out = tmp_path / "new" / "out"
    assert main(["simulate", "--points", str(ThreePoints(tmp_path)), "--out",
                 str(out)]) == 2
    assert not (tmp_path / "new").exists()


def test_a_run_that_starts_replaces_the_earlier_outputs_and_says_so(
        kinematic_gear_flank, tmp_path):
    out = tmp_path / "out"
    EarlierRun(out)
    result = Simulate(kinematic_gear_flank, "--out", out)
    assert result.returncode == 0, result.stderr
    assert (f"--out {out}: removed the earlier run's metrics.json, log.npz, log.csv, "
            "meshcat.html") in result.stdout, result.stdout
    assert sorted(p.name for p in out.iterdir()) == sorted([*OUTPUT_FILES, "notes.txt"])
    for name in OUTPUT_FILES:
        assert (out / name).read_bytes() != f"the earlier run's {name}\n".encode(), name
    assert (out / "log.csv").read_text().startswith("t,")


def test_pending_outputs_restore_and_clear(tmp_path):
    # What `run` needs between building its loop and the robot's connection: the
    # earlier log.csv set aside while a new one is opened, put back if the run is
    # refused, removed with the other outputs once it starts.
    from drake_pathfollow.runs.output_folder import PendingOutputs

    out = tmp_path / "out"
    before = EarlierRun(out)
    with PendingOutputs(out, name="--out"):
        assert not (out / "log.csv").exists()
        (out / "log.csv").write_text("t,phase\n")  # the new run's recorder
    assert Digests(out) == before
    with pytest.raises(RuntimeError), PendingOutputs(out, name="--out"):
        (out / "log.csv").write_text("t,phase\n")
        raise RuntimeError("no robot within 2 s")
    assert Digests(out) == before
    pending = PendingOutputs(out, name="--out")
    (out / "log.csv").write_text("t,phase\n")
    removed = pending.Clear()
    assert removed == list(OUTPUT_FILES)
    assert sorted(p.name for p in out.iterdir()) == ["log.csv", "notes.txt"]
    assert (out / "log.csv").read_text() == "t,phase\n"
    # Once cleared, the new run's log.csv is kept whatever follows.
    assert pending.Clear() == []
    pending.Restore()
    assert (out / "log.csv").read_text() == "t,phase\n"
    # A folder made for a refused run is removed again.
    with PendingOutputs(tmp_path / "a" / "b"):
        (tmp_path / "a" / "b" / "log.csv").write_text("t,phase\n")
    assert not (tmp_path / "a").exists()


def test_a_second_run_into_a_folder_in_use_is_refused_and_leaves_it_alone(tmp_path):
    # A new user's hands: a second simulate into the same --out removed the first's
    # log.csv mid-run and then overwrote all it had written; neither said a word.
    from drake_pathfollow.runs.output_folder import PendingOutputs

    out = tmp_path / "out"
    first = PendingOutputs(out, name="--out")
    (out / "log.csv").write_text("t,phase\n0.0,1\n")  # the first run's, being written
    with pytest.raises(ValueError, match=r"^--out .*out: another run is writing there"):
        PendingOutputs(out, name="--out")
    assert (out / "log.csv").read_text() == "t,phase\n0.0,1\n"
    first.Clear()
    with pytest.raises(ValueError, match="another run is writing there"):
        PendingOutputs(out, name="--out")
    # Once the first run is over (its PendingOutputs gone: the process, or the run's
    # function, ended), the folder is free; nothing of the lock is left in it.
    del first
    second = PendingOutputs(out, name="--out")
    second.Restore()
    assert sorted(p.name for p in out.iterdir()) == ["log.csv"]


# --- item 4: --points' normals on a scenario with path.use_normals false -------------
def Arguments(scenario, points):
    return argparse.Namespace(
        scenario=None if scenario is None else Path(scenario),
        points=None if points is None else Path(points), speed=None, robot=None,
        start_offset=None, travel=None, heading=None, direction_law=None, scheme=None)


def test_points_with_normals_orient_the_tool_on_a_use_normals_false_scenario(tmp_path):
    from drake_pathfollow.cli import ScenarioFromArguments
    from drake_pathfollow.path.generators import GENERATORS
    from drake_pathfollow.planning.scenario_path import ScenarioPoints

    points, normals = GENERATORS["blade_raster"](passes=1)
    SavePoints(tmp_path / "scan.csv", points, normals)
    args = Arguments("helix", tmp_path / "scan.csv")
    scenario, base_dir = ScenarioFromArguments(args)
    assert scenario.path.use_normals is True
    _, normals_W = ScenarioPoints(scenario, base_dir=base_dir)
    np.testing.assert_allclose(normals_W, normals)
    assert args.normals_line == (
        f"points: the normals in {tmp_path / 'scan.csv'} orient the tool (--points "
        "replaces the scenario's path, and its path.use_normals false with it)")
    # A file without normals: nothing to say.
    SavePoints(tmp_path / "bare.csv", points)
    args = Arguments("helix", tmp_path / "bare.csv")
    ScenarioFromArguments(args)
    assert args.normals_line is None


# --- item 7: CSV mistakes ------------------------------------------------------------
@pytest.mark.parametrize("text, line, found", [
    ("0.300000\t0.000000\t0.120000\n0.31\t0\t0.12\n", 1, "tabs"),
    ("0,3;0,0;0,12\n0,31;0;0,12\n", 1, "semicolons, with decimal commas"),
    ("0.3;0.0;0.12\n", 1, "semicolons"),
    ("x;y;z\n0,3;0;0,12\n", 1, "semicolons"),
    ("0.3 0.0 0.12\n", 1, "spaces"),
    ("# scan\nx,y,z\n0.3\t0\t0.12\n", 3, "tabs"),
    ("0.3\t0\t0.12\t0\t0\t1\n", 1, "tabs"),
])
def test_values_not_separated_by_commas_are_named(tmp_path, text, line, found):
    filename = tmp_path / "scan.csv"
    filename.write_text(text)
    with pytest.raises(ValueError) as error:
        LoadPoints(filename)
    assert str(error.value).startswith(
        f"{filename} line {line}: values must be comma-separated (found {found})"), \
        str(error.value)
    if "decimal commas" in found:
        assert "'.' as the decimal point" in str(error.value)


@pytest.mark.parametrize("text", ["0,400,-0,075,0,120\n0,410,-0,075,0,120\n",
                                  "0,4,-0,075,0,12\n"])
def test_decimal_commas_between_commas_are_named(tmp_path, text):
    # A new user's European spreadsheet: read as six numbers, "0,400,-0,075,0,120" was
    # refused as millimetres ("divide by 1000") or as a path of zero length.
    filename = tmp_path / "scan.csv"
    filename.write_text(text)
    with pytest.raises(ValueError, match=(
            r"line 1: .* looks like three numbers written with decimal commas \(0\.4\d*, "
            r"-0\.075, 0\.12\d*\): .*'\.' as the decimal point")):
        LoadPoints(filename)
    # Six numbers with decimal points, and integers without a leading zero, are six.
    filename.write_text("0.4,0,0.12,0,0,1\n0.41,0,0.12,0,-0,1\n")
    points, normals = LoadPoints(filename)
    assert normals is not None


def test_a_trailing_comma_is_an_empty_last_column(tmp_path):
    filename = tmp_path / "scan.csv"
    filename.write_text("x,y,z,\n0.3,0,0.12,\n0.31,0,0.12,\n")
    points, normals = LoadPoints(filename)
    np.testing.assert_array_equal(points, [[0.3, 0, 0.12], [0.31, 0, 0.12]])
    assert normals is None
    filename.write_text("0.3,0,0.12,0,0,1,\n")
    points, normals = LoadPoints(filename)
    np.testing.assert_array_equal(normals, [[0, 0, 1]])


@pytest.mark.parametrize("header", ["X [m], Y [m], Z [m]", "x (m),y (m),z (m)",
                                    "x[m],y[m],z[m],nx,ny,nz",
                                    "X [m],Y [m],Z [m],nx [-],ny [-],nz [-]"])
def test_a_header_with_units_of_metres_is_read(tmp_path, header):
    filename = tmp_path / "scan.csv"
    width = len(header.split(","))
    row = "0.3,0,0.12" + (",0,0,1" if width == 6 else "")
    filename.write_text(f"{header}\n{row}\n")
    points, normals = LoadPoints(filename)
    np.testing.assert_array_equal(points, [[0.3, 0, 0.12]])
    assert (normals is None) == (width == 3)


def test_a_header_in_millimetres_is_refused_saying_metres(tmp_path):
    filename = tmp_path / "scan.csv"
    filename.write_text("x [mm],y [mm],z [mm]\n300,0,120\n")
    with pytest.raises(ValueError, match=(
            r"scan\.csv line 1, column 1: the header says 'x \[mm\]', the file must be "
            r"in metres \(divide the values by 1000\)")):
        LoadPoints(filename)


# --- item 11: what the terminal says -------------------------------------------------
def test_no_meshcat_line_without_meshcat_and_the_points_file_by_its_absolute_path(
        tmp_path):
    (tmp_path / "scans").mkdir()
    (tmp_path / "yaml").mkdir()
    ThreePoints(tmp_path / "scans")
    (tmp_path / "yaml" / "scan.yaml").write_text(
        "path: {source: file, file: ../scans/three.csv}\n")
    result = Simulate(Path("yaml") / "scan.yaml", "--out", tmp_path / "out", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    # Refused after the Meshcat was made: its log line was printed before.
    assert "Meshcat listening" not in result.stdout + result.stderr, result.stderr
    shown = tmp_path.resolve() / "scans" / "three.csv"
    assert f"points: {shown} read in the world frame W" in result.stdout, result.stdout


def test_the_meshcat_line_stays_for_a_live_view():
    code = ("from drake_pathfollow.cli import _StartMeshcat\n"
            "_StartMeshcat(live=True)\n_StartMeshcat(live=False)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    assert (result.stdout + result.stderr).count("Meshcat listening") == 1, result.stderr
