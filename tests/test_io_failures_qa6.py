"""QA6 (scale, failing I/O): a log or an output that cannot be written.

- A log.csv write that fails (a full disk) never breaks the control tick: on `run` that
  left the arm with its last moving command (defect 1). The stream stops on its last
  whole row, the rows go on being kept for log.npz, and a callback lets the run stop the arm.
- `simulate` ends a run whose outputs cannot all be written with one line per error
  naming the files, exit 1, the summary printed and the other outputs kept; a log.csv
  removed during the run is not listed as written (defects 2 and 6).
- Each output is written at a temporary name and renamed into place: a full disk leaves
  no torn log.npz under its name (defect 3).
- Dense scans: the joint path's refusal names the wrist only with joint 5 near 0, the
  path's "speed error still" refusal names no limit it did not reach and says to
  decimate, and a large points file is said before its long build (defect 5).

The disk that fills is RLIMIT_FSIZE (a write past the limit fails with EFBIG, "File too
large", as ENOSPC does on a full disk), or a monkeypatched write; no mount is needed.
"""

import errno
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from drake_pathfollow.analysis.run_log import SIGNALS
from drake_pathfollow.diagram import BuildPathFollowingDiagram
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.runs.simulate import CollectRun
from drake_pathfollow.runs.output_folder import PrepareOutputFolder
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.systems.run_recorder import RunRecorder

FIGURES = ["path_3d.png", "path_top.png", "cross_track.png", "speed.png",
           "orientation_error.png", "ik_alpha.png"]
# A 30 mm pass at 10 mm/s, the tool started on it (tests/test_small_logging.py's).
SCENARIO = ("{workpiece: none, X_WP: {translation: [0.35, -0.06, 0.12]}, path: {source: "
            "raster, generator_args: {passes: 1, pass_length: 0.03}, speed: 0.01}}")
PERIOD = 0.004
# What an output is called while it is written (run_log.TEMPORARY_PREFIX).
TEMPORARY_PREFIX = ".drake-pathfollow-partial-"
# The last 8 bytes of a PNG written to its end (its IEND chunk's CRC).
PNG_END = b"IEND\xaeB`\x82"


class FileSizeLimit:
    """RLIMIT_FSIZE in this process for a ``with`` block: a write that would take a file
    past ``limit`` bytes fails (EFBIG; SIGXFSZ ignored), the way a disk that fills does."""

    def __init__(self, limit: int):
        self._limit = limit

    def __enter__(self):
        self._handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        self._previous = resource.getrlimit(resource.RLIMIT_FSIZE)
        resource.setrlimit(resource.RLIMIT_FSIZE, (self._limit, self._previous[1]))
        return self

    def __exit__(self, *exc_info):
        resource.setrlimit(resource.RLIMIT_FSIZE, self._previous)
        signal.signal(signal.SIGXFSZ, self._handler)


def RecorderAlone(csv_filename, **options):
    """A RunRecorder with every input fixed (a distinct value each), simulated alone: a
    row every PERIOD, as in the loop."""
    recorder = RunRecorder(period=PERIOD, offset=PERIOD / 2, limit_status_size=24,
                           csv_filename=csv_filename, **options)
    simulator = Simulator(recorder)
    context = simulator.get_mutable_context()
    recorder.get_X_WE_measured_input_port().FixValue(
        context, RigidTransform([0.3, -0.1, 0.2]))
    for k, name in enumerate(n for n in SIGNALS if n not in ("t", "p_WE", "R_WE")):
        width = 24 if name == "limit_status" else SIGNALS[name][0]
        recorder.get_signal_input_port(name).FixValue(
            context, k + np.arange(width) / 7.0)
    simulator.Initialize()
    return recorder, simulator


def CsvRows(filename):
    """The CSV's lines split at commas; the file ends with a newline (whole rows)."""
    text = filename.read_text()
    assert text.endswith("\n"), text[-200:]
    return [line.split(",") for line in text.splitlines()]


def test_a_log_csv_that_cannot_be_written_does_not_break_the_tick(tmp_path):
    # Today the OSError left RunRecorder._Record inside Simulator.AdvanceTo: on `run` the
    # tick broke before the robot was answered, the arm kept its last moving command.
    recorder, simulator = RecorderAlone(tmp_path / "log.csv")
    simulator.AdvanceTo(100 * PERIOD)
    written = (tmp_path / "log.csv").stat().st_size
    # Room for a few rows more: the next write of the stream (64 kB, or 0.5 s) fails.
    with FileSizeLimit(written + 3000):
        simulator.AdvanceTo(400 * PERIOD)  # no OSError out of the tick
        recorder.Close()  # nor out of Close
    assert recorder.write_error is not None
    assert str(tmp_path / "log.csv") in recorder.write_error
    assert os.strerror(errno.EFBIG) in recorder.write_error
    # Every row is kept (log.npz is made of them), at every tick.
    log = recorder.MakeRunLog(simulated_s=1.6, wall_s=1.0, travel_axis_E=[0, 1, 0],
                              approach_axis_E=[0, 0, 1])
    np.testing.assert_allclose(log.t, PERIOD / 2 + PERIOD * np.arange(400), rtol=0,
                               atol=1e-12)
    # log.csv stops on a whole row within the limit: a CSV up to there, every row as
    # wide as the header, each the recorded row at its time.
    rows = CsvRows(tmp_path / "log.csv")
    assert (tmp_path / "log.csv").stat().st_size <= written + 3000
    assert {len(row) for row in rows} == {len(rows[0])} and len(rows) > 1
    times = np.array([float(row[0]) for row in rows[1:]])
    np.testing.assert_allclose(times, log.t[:len(times)], rtol=5e-9, atol=0)


def test_a_failed_write_calls_on_write_error_once_and_cuts_back_to_a_whole_row(
        tmp_path, monkeypatch):
    # The run's stop callback (`run`: the EGM loop's RequestStop) is called inside the
    # tick, once; a short write before the error (a disk with a few bytes left) does not
    # leave half a row at the file's end.
    calls = []
    recorder, simulator = RecorderAlone(tmp_path / "log.csv", on_write_error=calls.append)
    simulator.AdvanceTo(100 * PERIOD)
    write = os.write
    state = {"left": 1500}

    def NearlyFull(fd, data):
        if fd != recorder._csv_fd:
            return write(fd, data)
        if state["left"] <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        count = write(fd, bytes(data[:state["left"]]))
        state["left"] -= count
        return count

    monkeypatch.setattr(os, "write", NearlyFull)
    simulator.AdvanceTo(400 * PERIOD)
    recorder.Close()
    monkeypatch.undo()
    assert calls == [recorder.write_error]
    assert os.strerror(errno.ENOSPC) in calls[0] and "t = " in calls[0]
    rows = CsvRows(tmp_path / "log.csv")
    assert {len(row) for row in rows} == {len(rows[0])}
    assert recorder.num_rows() == 400


def _BuiltRun(tmp_path, ticks=25):
    """The 30 mm pass built and run for ``ticks`` control ticks, streaming log.csv."""
    scenario = LoadScenario(data=SCENARIO)
    built = BuildPathFollowingDiagram(scenario, check_reachable=False,
                                      csv_filename=tmp_path / "log.csv")
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    built.SetInitialConditions(context)
    simulator.Initialize()
    simulator.AdvanceTo(ticks * PERIOD)
    return scenario, built, simulator, context


def test_a_log_csv_removed_during_the_run_is_not_listed_as_written(tmp_path):
    # QA6: `rm log.csv` mid-run; the summary's outputs listed it, and it was not there.
    out = tmp_path / "out"
    out.mkdir()
    scenario, built, simulator, context = _BuiltRun(out)
    (out / "log.csv").unlink()
    simulator.AdvanceTo(50 * PERIOD)
    result = CollectRun(built, scenario, context, out=out, meshcat=None, wall_s=0.0,
                        error=None, save_figures=False)
    assert out / "log.csv" not in result.files
    assert {f.name for f in result.files} == {"metrics.json", "log.npz"}
    assert len(result.output_warnings) == 1
    assert "log.csv was removed during the run" in result.output_warnings[0]
    with np.load(out / "log.npz") as saved:
        assert len(saved["t"]) == built.recorder.num_rows()


def test_an_output_folder_removed_during_the_run_is_one_line_not_a_traceback(tmp_path):
    # QA6: the --out folder removed mid-run; CollectRun raised FileNotFoundError on
    # log.npz and nothing was said of the run.
    out = tmp_path / "out"
    out.mkdir()
    scenario, built, simulator, context = _BuiltRun(out)
    shutil.rmtree(out)
    simulator.AdvanceTo(50 * PERIOD)
    result = CollectRun(built, scenario, context, out=out, meshcat=None, wall_s=0.0,
                        error=None, save_figures=False)
    assert result.files == [] and result.output_warnings
    assert result.write_failures == [
        (f"{out}: cannot write metrics.json, log.npz ({os.strerror(errno.ENOENT)}: the "
         "folder was removed during the run)")]
    # The run itself is judged as ever (the summary is printed from it).
    assert result.metrics["samples"] == built.recorder.num_rows()


def test_a_full_disk_leaves_no_torn_log_npz_and_metrics_json_is_written_first(
        tmp_path, monkeypatch):
    # QA6: an 8 MB disk filled while log.npz was written: a torn log.npz (BadZipFile)
    # carried the output's name, and metrics.json (2 kB) was never written.
    out = tmp_path / "out"
    out.mkdir()
    scenario, built, _, context = _BuiltRun(out)
    order = []
    savez = np.savez_compressed

    def FillsTheDisk(file, **arrays):
        order.append(sorted(p.name for p in out.iterdir()))
        savez(file, **arrays)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np, "savez_compressed", FillsTheDisk)
    result = CollectRun(built, scenario, context, out=out, meshcat=None, wall_s=0.0,
                        error=None, save_figures=False)
    # metrics.json was there before log.npz was begun, and stays.
    assert "metrics.json" in order[0]
    assert json.loads((out / "metrics.json").read_text())["samples"] == 25
    # No log.npz (nor its partial file) is left, and one line says why.
    assert sorted(p.name for p in out.iterdir()) == ["log.csv", "metrics.json"]
    assert result.write_failures == [
        f"{out}: cannot write log.npz ({os.strerror(errno.ENOSPC)})"]
    assert out / "log.npz" not in result.files


def test_the_next_run_removes_what_a_killed_run_left_at_a_temporary_name(tmp_path):
    # A run killed while it wrote an output leaves the partial file at its temporary
    # name, never at the output's: the next run into the folder removes it and says so.
    (tmp_path / f"{TEMPORARY_PREFIX}log.npz.abc123").write_bytes(b"PK\x03\x04 torn")
    (tmp_path / f"{TEMPORARY_PREFIX}figures.xyz").mkdir()
    (tmp_path / f"{TEMPORARY_PREFIX}figures.xyz" / "speed.png").write_bytes(b"\x89PNG")
    (tmp_path / "notes.txt").write_text("mine\n")
    removed = PrepareOutputFolder(tmp_path, name="--out")
    assert sorted(removed) == [f"{TEMPORARY_PREFIX}figures.xyz",
                               f"{TEMPORARY_PREFIX}log.npz.abc123"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_simulate_on_a_disk_that_fills_ends_with_one_line_per_error_and_keeps_the_rest(
        kinematic_gear_flank, tmp_path):
    # QA6's 2 MB tmpfs, as a file size limit: log.csv (about 0.9 MB for this run) fills
    # it mid-run, log.npz and meshcat.html are larger than it. Today: a traceback from
    # RunRecorder.Close, exit 1, no metrics.json, no summary.
    limit = 200_000
    out = tmp_path / "out"
    # The limit set in the child, which then becomes the CLI (an ignored SIGXFSZ and the
    # limit survive exec; no preexec_fn, unsafe in a process with threads).
    limited = ("import os, resource, signal, sys; "
               "signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
               f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit})); "
               "os.execv(sys.executable, [sys.executable, '-m', 'drake_pathfollow.cli', "
               "*sys.argv[1:]])")
    run = subprocess.run([sys.executable, "-c", limited, "simulate",
                          str(kinematic_gear_flank), "--out", str(out)],
                         capture_output=True, text=True, timeout=300, check=False)
    assert run.returncode == 1, run.stderr
    assert "Traceback" not in run.stderr, run.stderr
    # The summary is printed, from the rows kept in memory.
    assert "done: path completed" in run.stdout, run.stdout
    errors = [line for line in run.stderr.splitlines() if line.startswith("error: ")]
    # The stream's failure, as it happened (also said during the run).
    csv_line = f"error: {out / 'log.csv'}: cannot write ({os.strerror(errno.EFBIG)}) at t = "
    assert [line for line in errors if line.startswith(csv_line)], run.stderr
    assert "warning: " + csv_line[len("error: "):] in run.stdout
    # Every output is whole or absent, an absent one named in an error line; no
    # partial file is left.
    names = {p.name for p in out.iterdir()}
    assert not [name for name in names if name.startswith(TEMPORARY_PREFIX)], names
    assert json.loads((out / "metrics.json").read_text())["path_completed"] is True
    failed = [line for line in errors if line.startswith(f"error: {out}: cannot write ")]
    assert len(failed) == 1 and failed[0].endswith(f"({os.strerror(errno.EFBIG)})")
    for name in ["log.npz", "meshcat.html", *FIGURES]:
        if name in names:
            assert (out / name).stat().st_size <= limit
            if name.endswith(".png"):
                assert (out / name).read_bytes().endswith(PNG_END), name
            assert f"  {out / name}" in run.stdout.splitlines(), name
        else:
            assert name in failed[0], (name, failed)
    # (meshcat.html, megabytes, cannot fit.)
    assert "meshcat.html" not in names
    # log.csv: whole rows within the limit, and not listed among the outputs.
    rows = CsvRows(out / "log.csv")
    assert {len(row) for row in rows} == {len(rows[0])}
    assert f"  {out / 'log.csv'}" not in run.stdout.splitlines()


def test_an_oserror_out_of_a_run_is_one_line_naming_the_file(capsys):
    from drake_pathfollow.cli import _RunAndReport

    def Run():
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "/mnt/out/log.csv")

    assert _RunAndReport(Run) == 1
    assert capsys.readouterr().err == (
        f"error: /mnt/out/log.csv: {os.strerror(errno.ENOSPC)}\n")


# --- dense scans (defect 5) -------------------------------------------------------------

def _SCurve(count, length, digits=None):
    """QA6's cases/mkdense.py S curve (its amplitude scaled with ``length``), written
    with ``digits`` significant digits as a CSV of %.9g would hold it."""
    u = np.linspace(0.0, 1.0, count)
    points = np.column_stack([0.37 + 0.07 * length * np.sin(2 * np.pi * u),
                              -0.07 + length * u, np.full(count, 0.10)])
    if digits is not None:
        points = np.vectorize(lambda x: float(f"{x:.{digits}g}"))(points)
    return points


@pytest.mark.parametrize("joint_5_deg, wrist", [(31.5, False), (3.0, True)])
def test_a_joint_path_refusal_names_the_wrist_only_with_joint_5_near_0(joint_5_deg, wrist):
    # QA6: 1e5 points 1.5 µm apart, 9 digits: refused with joint 5 at 31.5° as "the
    # wrist at or near its singularity ... move the workpiece"; the same points as .npy
    # planned. The cause there was the spline's wiggle through the rounded points.
    from drake_pathfollow.planning import joint_speed_limit

    points = _SCurve(2000, 3e-3, digits=9)
    path = DesiredPath.from_points(points, 0.005, tolerance=1e-3)
    a, b = 0.0031, 0.0039
    q = np.radians([10.0, 20.0, 30.0, 0.0, joint_5_deg, 0.0])
    samples = {a: q, b: q + 1e-6}
    rates = {a: np.full(6, 3.0), b: np.full(6, 3.0)}
    message = joint_speed_limit._TooFast(path, a, b, samples, rates)
    assert message.startswith("the joint path cannot be planned at s̄ = 0.0031..0.0039 s")
    assert f"joint 5 at {joint_5_deg:.1f}°" in message
    assert ("singularity" in message and "far from" not in message) is wrist
    if wrist:
        # Near the singularity the wrist multiplies the turns, and these rounded points
        # wiggle the spline too: both said, and the fix is the points' (new-user audit:
        # "lower the lead/tilt angles ... or move the workpiece" alone, for 10 µm points
        # written to 1 nm, which smoothing made run).
        assert "(the wrist near its singularity multiplies the tool's turns by " \
            "1/sin|q5| = 19.1), and the path's curvature ripples there" in message, message
        assert "smooth them (path.smoothing" in message
        assert "move the workpiece" not in message
        # The same near the singularity on points written exactly: the wrist alone.
        exact = joint_speed_limit._TooFast(
            DesiredPath.from_points(_SCurve(2000, 3e-3), 0.005, tolerance=1e-3), a, b,
            samples, rates)
        assert "(the wrist at or near its singularity); lower the lead/tilt" in exact
    else:
        # The spacing of the points there (the points' own, to the message's 3 digits).
        spacings = np.linalg.norm(np.diff(points, axis=0), axis=1) * 1e6
        assert "far from the wrist singularity" in message
        said = float(re.search(r"control points ([0-9.]+) µm apart", message)[1])
        assert spacings.min() * (1 - 5e-3) <= said <= spacings.max() * (1 + 5e-3)
        assert "smooth them (path.smoothing" in message and "or decimate them" in message


def test_a_speed_error_the_segment_bound_stops_names_no_limit_it_did_not_reach(
        monkeypatch):
    # QA6: 1e6 points 0.15 µm apart, 9 digits: "speed error still 4.45e-06 with 2469297
    # segments ...; the limit is 7999992 segments", a limit not reached and no word on
    # what to do. The same at 2000 points, the bound scaled from 8 to 1 segment a
    # point (and the path's own bound, 2**20, below it, as beyond 2**17 points).
    from drake_pathfollow.path import desired_path

    monkeypatch.setattr(desired_path, "_SEGMENTS_PER_CONTROL_SEGMENT", 1)
    monkeypatch.setattr(desired_path, "_MAXIMUM_SEGMENTS", 1024)
    points = _SCurve(2000, 3e-4, digits=9)
    with pytest.raises(ValueError) as refused:
        DesiredPath.from_points(points, 0.005, tolerance=1e-6)
    message = str(refused.value)
    assert "the limit is" not in message
    assert message.startswith("tolerance 1e-06 is out of reach for these points: the "
                              "speed error is still ")
    assert "with 1999 segments" in message
    spacing = np.median(np.linalg.norm(np.diff(points, axis=0), axis=1))
    assert f"the points are a median {spacing * 1e6:.3g} µm apart" in message
    assert "smooth it (path.smoothing" in message and "decimate it" in message
    assert "loosen path.tolerance" in message


def test_a_large_points_file_is_said_before_its_long_build(tmp_path, capsys):
    # QA6: 2e6 points were silent for 6 minutes between "points: ... read" and the path
    # line. Here 200,001 points in millimetres: the line, then the refusal on loading.
    from drake_pathfollow.cli import main

    points = tmp_path / "scan.csv"
    points.write_text("x,y,z\n" + "370,0,100\n" * 200_001)
    code = main(["simulate", "--points", str(points), "--out", str(tmp_path / "out")])
    printed = capsys.readouterr()
    assert code == 2, printed.err
    said = [line for line in printed.out.splitlines() if "building the path" in line]
    assert said == [(f"points: about 200,002 points in {points}: building the path "
                     "through them takes a while (a million took 40-180 s and up to "
                     "4.6 GB of memory on a 2-core machine); a scan this dense is "
                     "quicker decimated")]
    # A small file says nothing of it.
    small = tmp_path / "small.csv"
    small.write_text("x,y,z\n" + "370,0,100\n" * 10)
    main(["simulate", "--points", str(small), "--out", str(tmp_path / "out2")])
    assert "building the path" not in capsys.readouterr().out


def test_a_long_run_is_drawn_less_often_so_its_recording_stays_small():
    from drake_pathfollow.station.make_station import (
        MESHCAT_MAX_FRAMES, MESHCAT_RATE, MESHCAT_SLOWEST_RATE, MeshcatPublishPeriod)

    # The blade job (35 s) at Drake's 64 frames/s, as before.
    assert MeshcatPublishPeriod(35.0) == pytest.approx(1.0 / MESHCAT_RATE)
    # QA6's 20-minute raster (1259 s): 80 565 frames at 64/s made an 85 MB
    # meshcat.html; now at most MESHCAT_MAX_FRAMES.
    period = MeshcatPublishPeriod(1259.0)
    assert 1259.0 / period == pytest.approx(MESHCAT_MAX_FRAMES)
    # An 8-hour shift: no slower than the slowest rate.
    assert MeshcatPublishPeriod(8 * 3600.0) == pytest.approx(1.0 / MESHCAT_SLOWEST_RATE)


def test_the_station_draws_at_the_period_it_is_given(monkeypatch):
    from pydrake.geometry import Meshcat

    from drake_pathfollow.station import make_station

    added = []
    real = make_station.MeshcatVisualizer.AddToBuilder

    class Recording:
        @staticmethod
        def AddToBuilder(builder, query_object, meshcat, params):
            added.append(params.publish_period)
            return real(builder, query_object, meshcat, params)

    monkeypatch.setattr(make_station, "MeshcatVisualizer", Recording)
    make_station.MakeStation(LoadScenario(data=SCENARIO), Meshcat(), meshcat_period=0.125)
    assert added == [0.125]


def test_a_log_csv_cut_at_its_write_error_is_named_among_what_was_written(tmp_path):
    # A full disk stopped a run on the robot, and its line said "nothing was written in
    # ..." beside a log.csv of 1762 whole rows, the run's only record (an independent
    # robot side).
    from drake_pathfollow.runs.simulate import _Outputs

    outputs = _Outputs(tmp_path)
    assert outputs.DescribeWritten() == "nothing was written"
    outputs.partial = "log.csv"
    assert outputs.DescribeWritten() == "log.csv (up to its write error) is"
    outputs.files.append(tmp_path / "metrics.json")
    assert outputs.DescribeWritten() == (
        "log.csv (up to its write error) and metrics.json are")
