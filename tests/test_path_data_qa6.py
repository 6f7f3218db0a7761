"""Path data from a user's own cell (QA6): a flipped normal in a scan, a gap in it, the
frame of a points file given on the command line, a start that skips the path's start,
and a dry run lifted off a tilted part along the path's normals."""

import argparse
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from drake_pathfollow.analysis.metrics import ComputeMetrics
from drake_pathfollow.analysis.run_log import RunLog
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.path.generators import GENERATORS
from drake_pathfollow.path.points_io import SavePoints
from drake_pathfollow.planning.scenario_path import MakeDesiredPath, ScenarioPoints
from drake_pathfollow.scenario import LoadScenario, PoseFromConfig

# The blade raster's placement in the QA's scans (the shipped blade_sanding's X_WP).
BLADE_W = np.array([0.35, -0.06, 0.10])
# QA6's tilt90.yaml: the blade's face vertical, its outward normal along -X_W.
TILT90 = """
robot: irb120
workpiece: blade
X_WP: {translation: [0.40, -0.06, 0.20], rpy: [0, -1.5708, 0]}
path: {source: blade_raster, generator_args: {passes: 3}, speed: 0.008}
start_offset: [0.0, -0.010, 0.0]
"""


def BladeScan():
    """The 3-pass blade raster in W (translated by BLADE_W), unit outward normals: the
    QA's scan_out.csv."""
    points, normals = GENERATORS["blade_raster"](passes=3)
    return points + BLADE_W, normals


def Build(filename, speed=0.008):
    scenario = LoadScenario(data=f"workpiece: none\npath: {{source: file, file: {filename}, "
                                 f"speed: {speed}}}\n")
    return MakeDesiredPath(scenario)


# --- defect 4: a flipped normal -------------------------------------------------------
def test_one_flipped_normal_in_a_scan_is_refused_naming_both_lines(tmp_path):
    # Row 40 (CSV line 42 after the header) exported inward: before, "the path is out of
    # reach at 0.1179 m ... joint 4 would have to reach -189°", the normal not named.
    points, normals = BladeScan()
    normals[40] *= -1
    SavePoints(tmp_path / "flip1.csv", points, normals)
    with pytest.raises(ValueError) as error:
        Build(tmp_path / "flip1.csv")
    message = str(error.value)
    assert "\n" not in message
    assert message.startswith(f"{tmp_path / 'flip1.csv'}: normals: the normals at lines 41 "
                              "and 42 point against each other (180° apart, more than "
                              "120°); 2 such pairs, the last lines 42 and 43: a flipped "
                              "normal?"), message
    # An .npy names its rows from 0.
    np.save(tmp_path / "flip1.npy", np.hstack([points, normals]))
    with pytest.raises(ValueError, match=r"flip1\.npy: normals: the normals at rows 39 and "
                                         r"40 \(0-based\) point against each other"):
        Build(tmp_path / "flip1.npy")


def test_a_flipped_pass_is_refused_naming_where_it_starts_and_ends(tmp_path):
    points, normals = BladeScan()
    middle = np.flatnonzero(np.isclose(points[:, 1], BLADE_W[1], atol=1e-9))
    normals[middle[0]:middle[-1] + 1] *= -1  # rows 37..56: CSV lines 39..58
    assert (middle[0], middle[-1]) == (37, 56)
    SavePoints(tmp_path / "pass.csv", points, normals)
    with pytest.raises(ValueError, match=r"pass\.csv: normals: the normals at lines 38 and "
                                         r"39 point against each other \(180° apart.*; 2 "
                                         r"such pairs, the last lines 58 and 59: a flipped"):
        Build(tmp_path / "pass.csv")


def test_a_sharp_edge_between_two_faces_passes_and_a_flip_across_it_does_not():
    # A path along the ridge between two faces at 90°: the normal turns from +Z to +X
    # at once between two points (a real edge) and must pass; +Z then -Z (a flip, 180°)
    # is refused.
    y = np.linspace(0.0, 0.03, 11)
    points = np.column_stack([np.full(11, 0.4), y, np.full(11, 0.2)])
    edge = np.tile([0.0, 0.0, 1.0], (11, 1))
    edge[6:] = [1.0, 0.0, 0.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DesiredPath.from_points(points, 0.01, normals=edge)
    flip = np.tile([0.0, 0.0, 1.0], (11, 1))
    flip[6:] = [0.0, 0.0, -1.0]
    with pytest.raises(ValueError, match=r"normals: the normals at control points 5 and 6 "
                                         r"point against each other \(180° apart"):
        DesiredPath.from_points(points, 0.01, normals=flip)
    # The bound: 121° refused, 119° passes (turned about the path's tangent, +Y).
    for degrees, refused in ((119.0, False), (121.0, True)):
        angle = math.radians(degrees)
        turned = edge.copy()
        turned[6:] = [math.sin(angle), 0.0, math.cos(angle)]
        if refused:
            with pytest.raises(ValueError, match=r"\(121° apart, more than 120°\)"):
                DesiredPath.from_points(points, 0.01, normals=turned)
        else:
            DesiredPath.from_points(points, 0.01, normals=turned)


# --- defect 8: a gap ------------------------------------------------------------------
def test_a_gap_in_a_scan_is_warned_with_its_lines_and_how_far_the_spline_bulges(tmp_path):
    # The blade scan without its first U-turn (rows 21..36): a 30 mm chord between CSV
    # lines 22 and 23, against 2.98 mm everywhere else.
    points, normals = BladeScan()
    first = np.flatnonzero(np.isclose(points[:, 1], BLADE_W[1] - 0.03, atol=1e-9))
    middle = np.flatnonzero(np.isclose(points[:, 1], BLADE_W[1], atol=1e-9))
    keep = np.r_[0:first[-1] + 1, middle[0]:len(points)]
    SavePoints(tmp_path / "gap.csv", points[keep], normals[keep])
    with pytest.warns(UserWarning) as caught:
        path = Build(tmp_path / "gap.csv")
    messages = [str(w.message) for w in caught if "gap" in str(w.message)]
    assert len(messages) == 1, [str(w.message) for w in caught]
    match = re.fullmatch(
        rf"{re.escape(str(tmp_path / 'gap.csv'))}: points: a gap of 30\.0 mm between lines "
        r"22 and 23, 10\.1 times the median spacing 2\.98 mm \(the spline leaves the chord "
        r"there by up to (\d+\.\d) mm\): is a stretch of the data missing\? .*", messages[0])
    assert match, messages[0]
    # The bulge said is the built path's own, off the chord between the two points (to
    # the message's 0.1 mm).
    a, b = path.control_points[20], path.control_points[21]
    sbar = np.linspace(path.control_sbar[20], path.control_sbar[21], 2001)
    offset = path.position(sbar) - a
    along = np.clip(offset @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    bulge = np.max(np.linalg.norm(offset - along[:, None] * (b - a), axis=1))
    assert float(match.group(1)) == pytest.approx(bulge * 1e3, abs=0.051)
    assert bulge > 5e-3  # the QA measured 7.1 mm
    # Not a gap: a sparse CAD polyline's even 20 mm chords, nor a 2 mm step (20 times
    # the median) in a 0.1 mm scan, under the 5 mm floor.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        x = np.linspace(0.0, 0.2, 11)
        DesiredPath.from_points(np.column_stack([0.3 + x, 0.1 * x, np.full(11, 0.2)]), 0.01)
        x = np.concatenate([np.arange(0, 50) * 1e-4, 6.9e-3 + np.arange(0, 50) * 1e-4])
        DesiredPath.from_points(np.column_stack([0.3 + x, np.zeros(100), np.full(100, 0.2)]),
                                0.01)


# --- defect 6b: the frame of a points file --------------------------------------------
def Arguments(scenario=None, points=None, points_frame=None):
    return argparse.Namespace(
        scenario=None if scenario is None else Path(scenario),
        points=None if points is None else Path(points), points_frame=points_frame,
        speed=None, robot=None, start_offset=None, travel=None, heading=None,
        direction_law=None, scheme=None)


@pytest.fixture
def part_frame_scan(tmp_path):
    """(scenario file saying in_workpiece_frame: true, a points file in P, X_WP)."""
    points, normals = GENERATORS["blade_raster"](passes=3)
    SavePoints(tmp_path / "scan_P.csv", points, normals)
    scenario = tmp_path / "pframe.yaml"
    scenario.write_text(
        "workpiece: blade\n"
        "X_WP: {translation: [0.35, -0.06, 0.10], rpy: [0, 0, 1.5708]}\n"
        "path: {source: file, file: scan_P.csv, in_workpiece_frame: true, speed: 0.008}\n"
        "start_offset: [0.0, -0.010, 0.0]\n")
    return scenario, tmp_path / "scan_P.csv", points


def test_points_on_the_command_line_keep_the_scenarios_workpiece_frame(part_frame_scan):
    from drake_pathfollow.cli import ScenarioFromArguments

    scenario_file, points_file, points_P = part_frame_scan
    # Before, --points set in_workpiece_frame false without a word: the path landed at
    # the robot's base ("start pose is out of reach: tool at [-0.0304, -0.04, 0.0087]").
    scenario, base_dir = ScenarioFromArguments(Arguments(scenario_file, points_file))
    assert scenario.path.in_workpiece_frame is True
    X_WP = PoseFromConfig(scenario.X_WP)
    points_W, _ = ScenarioPoints(scenario, base_dir=base_dir)
    np.testing.assert_allclose(points_W, (X_WP @ points_P.T).T, atol=1e-12)
    # --points-frame says it explicitly, either way, with or without --points.
    for frame, expected in (("world", False), ("workpiece", True)):
        for points in (points_file, None):
            scenario, _ = ScenarioFromArguments(Arguments(scenario_file, points, frame))
            assert scenario.path.in_workpiece_frame is expected, (frame, points)
    # Without a scenario: world, as before.
    scenario, _ = ScenarioFromArguments(Arguments(None, points_file))
    assert scenario.path.in_workpiece_frame is False


def test_the_run_says_which_frame_the_points_were_read_in(part_frame_scan, tmp_path,
                                                           capsys):
    from drake_pathfollow.cli import main

    scenario_file, points_file, _ = part_frame_scan
    # In W the part-frame path lies at the robot's base: refused before motion, after
    # the line that says why.
    code = main(["simulate", str(scenario_file), "--points", str(points_file),
                 "--points-frame", "world", "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert code == 2
    assert (f"points: {points_file} read in the world frame W (X_WP not applied; "
            "--points-frame workpiece for P)") in out, out
    from drake_pathfollow.cli import PointsFrameLine, ScenarioFromArguments

    # Without a scenario there is no part model: said (new-user audit).
    alone, _ = ScenarioFromArguments(Arguments(None, points_file))
    assert PointsFrameLine(alone).endswith(
        "; workpiece none: no part model to check the tool's side against (a scenario "
        "with `workpiece:` gives one)")
    scenario, _ = ScenarioFromArguments(Arguments(scenario_file, points_file))
    assert PointsFrameLine(scenario) == (
        f"points: {points_file} read in the workpiece frame P (placed by X_WP translation "
        "[0.35, -0.06, 0.1], rpy [0.0, 0.0, 1.5708]; --points-frame world for W)")


def test_points_frame_on_a_generated_path_is_warned(tmp_path):
    from drake_pathfollow.cli import ScenarioFromArguments

    scenario_file = tmp_path / "tilt90.yaml"
    scenario_file.write_text(TILT90)
    with pytest.warns(UserWarning, match=r"--points-frame world is for a points file .*"
                                         r"generated \(blade_raster\)"):
        scenario, _ = ScenarioFromArguments(Arguments(scenario_file, None, "world"))
    assert scenario.path.source == "blade_raster"


# --- defect 3: a start along the path -------------------------------------------------
SPEED = 0.008
TICK = 0.004


@pytest.fixture
def line():
    # 0.1 m along +X_W, 11 points.
    x = np.linspace(0.0, 0.1, 11)
    return DesiredPath.from_points(np.column_stack([0.35 + x, np.full(11, -0.06),
                                                    np.full(11, 0.1)]), SPEED)


def LineLog(path, sbar_c, p_WE, finished):
    count = len(sbar_c)
    t = np.arange(count) * TICK
    return RunLog(t=t, q=np.zeros((count, 6)), v=np.zeros((count, 6)), p_WE=p_WE,
                  R_WE=np.tile(np.eye(3), (count, 1, 1)), sbar_c=sbar_c,
                  p_DC_W=p_WE - path.position(sbar_c), errors=np.zeros((count, 5)),
                  speed_command=np.full(count, SPEED), V_WE_desired=np.zeros((count, 6)),
                  alpha=np.ones(count), ik_status=np.zeros(count),
                  q_command=np.zeros((count, 6)), v_command=np.zeros((count, 6)),
                  limit_status=np.zeros((count, 6)), finished=finished,
                  tick_compute_s=np.full(10, 1e-3), simulated_s=float(t[-1]),
                  wall_s=float(t[-1]))


def RunFrom(path, ahead, beside):
    """A log of a run started ``ahead`` m along the path and ``beside`` m off it (along
    +Z_W): the run's foot point starts at s̄ = 0 and slides 4 mm a tick to the tool (as
    QA6's along20 logged: 4, 8, 12, 16, 20 mm), the tool comes onto the path over 0.5 s
    and follows it to the end at v, and stops there."""
    slide = np.minimum(np.arange(0, 40) * 4e-3, ahead)
    slide = slide[:int(np.searchsorted(slide, ahead)) + 1]
    cruise = np.arange(0.0, path.length - ahead + 1e-12, SPEED * TICK) + ahead
    arc = np.concatenate([slide, cruise, np.full(100, path.length)])
    off = np.concatenate([np.full(len(slide), beside),
                          beside * np.clip(1.0 - np.arange(len(cruise)) * TICK / 0.5, 0, 1),
                          np.zeros(100)])
    tool_arc = np.concatenate([np.full(len(slide), ahead), arc[len(slide):]])
    p_WE = path.position(tool_arc / SPEED) + off[:, None] * np.array([0.0, 0.0, 1.0])
    finished = (arc >= path.length).astype(float)
    return LineLog(path, arc / SPEED, p_WE, finished)


def test_a_start_along_the_path_counts_its_first_stretch_as_skipped(line):
    # QA6's along20: the start 20 mm along the first pass, 0.45 mm off it. Before:
    # path_completed true, path_skipped_m 0.0, "done: path completed".
    metrics = ComputeMetrics(RunFrom(line, 0.020, 0.45e-3), line, stopping_distance=0.0)
    assert metrics["start_skipped_m"] == pytest.approx(0.020, abs=1e-9)
    assert metrics["path_skipped_m"] == pytest.approx(0.020, abs=1e-9)
    assert metrics["path_completed"] is False
    # The tool's offset from where its foot point comes to rest, not from the one still
    # sliding in the first row (QA6: 12 mm said, the tool 0.45 mm from the path).
    assert metrics["initial_offset_m"] == pytest.approx(0.45e-3, abs=1e-6)
    assert ("the tool started 20.0 mm along the path (its foot point at the start, s̄ = "
            "2.500 s): the first 20.0 mm of path were not followed") in (
        metrics["reasons"]["path_completed"])
    # The summary says it where it says why the path was not completed.
    from drake_pathfollow.cli import PrintSummary
    import contextlib
    import io

    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        PrintSummary(metrics, [])
    assert "done: path NOT completed\n  because the tool started 20.0 mm along" in (
        text.getvalue())


def test_a_start_beside_or_behind_the_path_start_skips_nothing(line):
    # 10 mm across the start (the shipped start_offset), or behind it: nothing skipped,
    # completed; and a start 0.4 mm along is within end_tolerance (0.5 mm), as an end is.
    for ahead, beside in ((0.0, 0.010), (0.0004, 0.003)):
        metrics = ComputeMetrics(RunFrom(line, ahead, beside), line, stopping_distance=0.0)
        assert metrics["path_skipped_m"] == 0.0, ahead
        assert metrics["path_completed"] is True, metrics["reasons"]
        assert metrics["start_skipped_m"] == pytest.approx(ahead, abs=1e-9)


# --- defect 5: a dry run lifted off a tilted part -------------------------------------
LIFT = 0.020


def Lifted(text, lift=LIFT, **path_fields):
    scenario = LoadScenario(data=text)
    for key, value in path_fields.items():
        setattr(scenario.path, key, value)
    unlifted = MakeDesiredPath(scenario)
    # scenario.py's field (the lead adds it); until then an attribute, read by getattr.
    scenario.path.lift = lift
    return unlifted, MakeDesiredPath(scenario), scenario


def AssertOffAlongNormals(unlifted, lifted, lift, *, tolerance, normals=None):
    """Every control point of ``lifted`` is its unlifted one + lift·n̂ (n̂ the given
    ``normals`` normalised, or without them the unlifted path's normal there), and
    every point of the lifted path is ``lift`` off the unlifted one along the unlifted
    path's normal, within ``tolerance``."""
    n = (unlifted.normal(unlifted.control_sbar) if normals is None
         else normals / np.linalg.norm(normals, axis=1)[:, None])
    np.testing.assert_allclose(lifted.control_points, unlifted.control_points + lift * n,
                               rtol=0, atol=1e-15)
    sbar = np.linspace(0.0, lifted.duration, 3001)
    p = lifted.position(sbar)
    foot = unlifted.project(p, sbar_hint=sbar * lifted.speed / unlifted.speed
                            * unlifted.length / lifted.length, reacquire_distance=math.inf)
    offset = p - unlifted.position(foot.sbar)
    along = np.sum(offset * unlifted.normal(foot.sbar), axis=1)
    np.testing.assert_allclose(along, lift, atol=tolerance)
    np.testing.assert_allclose(np.linalg.norm(offset, axis=1), lift, atol=tolerance)


def test_a_lifted_path_is_20_mm_off_a_vertical_face_along_its_normals():
    # QA6's tilt90: +0.020 in X_WP's z slid the path 20 mm along the vertical face
    # (x unchanged: 0 mm off it). Lifted along the normals, it is 20 mm off, towards -X_W.
    unlifted, lifted, scenario = Lifted(TILT90)
    scenario.path.lift = 0.0
    _, normals = ScenarioPoints(scenario)
    # The blade's outward normal at the start is 4.7° from +Z_P, on the vertical face
    # 4.7° from -X_W: the lift is 19.93 mm off the face in -X_W.
    lift = lifted.position(0.0) - unlifted.position(0.0)
    np.testing.assert_allclose(lift, LIFT * normals[0], rtol=0, atol=1e-15)
    assert lift[0] < -LIFT * math.cos(math.radians(5.0))
    # Between the control points the spline through the lifted points differs from the
    # offset of the unlifted one by what a cubic's interpolation error changes with the
    # normal's turn (1.3° a point at most, 3 mm apart): far below a micrometre; 1 µm.
    AssertOffAlongNormals(unlifted, lifted, LIFT, tolerance=1e-6, normals=normals)


def test_a_lifted_points_file_with_and_without_normals(tmp_path):
    # A scan in W of the tilted blade with its normals, and the same without them
    # (the default normal, +Z_W's part across the path): each lifted along its own.
    scenario = LoadScenario(data=TILT90)
    points, normals = ScenarioPoints(scenario)
    SavePoints(tmp_path / "scan.csv", points, normals)
    text = f"workpiece: none\npath: {{source: file, file: {tmp_path / 'scan.csv'}}}\n"
    unlifted, lifted, _ = Lifted(text)
    AssertOffAlongNormals(unlifted, lifted, LIFT, tolerance=1e-6, normals=normals)
    # Without normals, a flat path is lifted straight up.
    flat = np.column_stack([0.35 + np.linspace(0, 0.05, 20),
                            -0.06 + 0.01 * np.sin(np.linspace(0, 3, 20)), np.full(20, 0.1)])
    SavePoints(tmp_path / "flat.csv", flat)
    text = f"workpiece: none\npath: {{source: file, file: {tmp_path / 'flat.csv'}}}\n"
    unlifted, lifted, _ = Lifted(text)
    np.testing.assert_allclose(lifted.control_points, flat + [0.0, 0.0, LIFT], atol=1e-12)
    AssertOffAlongNormals(unlifted, lifted, LIFT, tolerance=1e-9)


def test_a_lifted_loop_stays_a_loop(tmp_path):
    # A circle whose scan repeats its first point with a slightly different normal
    # (DesiredPath takes the first's for both): lifted, its last point is still its first.
    angle = np.linspace(0.0, 2 * np.pi, 41)
    points = np.column_stack([0.4 + 0.05 * np.cos(angle), 0.05 * np.sin(angle),
                              np.full(41, 0.2)])
    points[-1] = points[0]
    normals = np.tile([0.0, 0.0, 1.0], (41, 1))
    normals[-1] = [0.01, 0.0, 1.0]
    SavePoints(tmp_path / "loop.csv", points, normals)
    unlifted, lifted, _ = Lifted(f"workpiece: none\npath: {{source: file, file: "
                                 f"{tmp_path / 'loop.csv'}}}\n")
    assert unlifted.closed and lifted.closed
    np.testing.assert_allclose(lifted.control_points, points + [0.0, 0.0, LIFT], atol=1e-15)


def test_a_lift_out_of_range_is_refused_naming_the_key():
    scenario = LoadScenario(data=TILT90)
    for lift in (-0.001, 0.25, "0.02"):
        scenario.path.lift = lift
        with pytest.raises(ValueError, match=r"^path\.lift must be a number in \[0, 0\.2\] "
                                             r"m .*got"):
            MakeDesiredPath(scenario)


def test_a_start_more_off_the_path_than_along_it_is_not_a_skip(line):
    # QA7: the README's --start-offset 0 0.01 0 on a scan leaning 20 deg from X puts the
    # start 3.4 mm along the path, 10 mm off it; a tool 5 mm above a rising surface,
    # 0.8 mm along. A tool started beside the path converges over the first stretch
    # anyway: not a skip, completed; start_skipped_m still says how far along it lay.
    for ahead, beside in ((0.0034, 0.010), (0.0008, 0.005)):
        metrics = ComputeMetrics(RunFrom(line, ahead, beside), line, stopping_distance=0.0)
        assert metrics["start_skipped_m"] == pytest.approx(ahead, abs=1e-9)
        assert metrics["path_skipped_m"] == 0.0, ahead
        assert metrics["path_completed"] is True, metrics["reasons"]
    # More along than off: a skip (the rule the plan's warning shares).
    from drake_pathfollow.analysis.metrics import StartSkipCounts

    assert StartSkipCounts(0.020, 0.45e-3) and not StartSkipCounts(0.0034, 0.010)
    assert not StartSkipCounts(0.4e-3, 0.0) and StartSkipCounts(0.6e-3, 0.0)


def test_a_start_past_the_path_end_skips_the_whole_path_however_far(line):
    # New-user audit (2026-12-18): a 30 mm line started 70 mm past its end was "path
    # completed" (its foot point at the end, 30 mm along, "more off the path than along
    # it"), while 10 mm past the end was not. The tool goes straight to the end point:
    # none of the path is followed, whatever the distance.
    from drake_pathfollow.analysis.metrics import StartSkipCounts

    for off in (0.010, 0.070, 1.0):
        assert StartSkipCounts(0.030, off, length=0.030)
    # Beside the path's middle, more off than along: converging, as before; and a foot
    # point within the tolerance of the start is on it, whatever the length.
    assert not StartSkipCounts(0.015, 0.040, length=0.030)
    assert not StartSkipCounts(0.4e-3, 0.010, length=0.4e-3)
    metrics = ComputeMetrics(RunFrom(line, line.length, 0.070), line, stopping_distance=0.0)
    assert metrics["start_skipped_m"] == pytest.approx(line.length, abs=1e-9)
    assert metrics["path_skipped_m"] == pytest.approx(line.length, abs=1e-9)
    assert metrics["path_completed"] is False
    assert "put the tool at or past the path's end: none of it was followed" in (
        metrics["reasons"]["path_completed"])
