"""Before motion, the plan checks the tool is on the right side of the surface, and that the
start does not skip the start of the path (QA6_cell 1 and 3; planning/tool_side_check.py).

QA6_cell: normals exported into the part on a back face, or controller.approach_axis_E
[0, 0, -1], ran to "path completed" with the flange 115 mm inside the blade and no
warning; a start offset along the path (start_offset [0.020, 0, 0], or the shipped
[0, -0.010, 0] with the part turned to the arm's side) skipped the first 20 / 10 mm.
The tests that go through PlanRun import only what today's code has, so on it they fail
for what the plan does (no error, no warning), not for an import.
"""

import math
import re
import warnings

import numpy as np
import pytest

from drake_pathfollow.models import ModelsDirectory, ShippedScenarioNames
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.path.generators import GENERATORS
from drake_pathfollow.path.points_io import SavePoints
from drake_pathfollow.planning.plan_run import PlanRun
from drake_pathfollow.scenario import LoadScenario, ScenarioError

# The QA's cases: the default blade job with X_WP / path / offsets changed.
_BLADE = """
robot: irb120
workpiece: {workpiece}
X_WP: {{translation: {translation}, rpy: {rpy}}}
path: {path}
start_offset: {start_offset}
{extra}
"""
_RASTER = "{source: blade_raster, generator_args: {passes: 3}, speed: 0.008}"
# The blade's back face turned to look away from the robot (outward normal +X_W).
_BACK_FACE = dict(translation="[0.40, -0.06, 0.20]", rpy="[0, 1.5708, 0]")
_DEFAULT_PLACE = dict(translation="[0.35, -0.06, 0.10]", rpy="[0, 0, 0]")


def _Scenario(tmp_path, *, workpiece="blade", place=_DEFAULT_PLACE, path=_RASTER,
              start_offset="[0.0, -0.010, 0.0]", extra=""):
    filename = tmp_path / "case.yaml"
    filename.write_text(_BLADE.format(workpiece=workpiece, path=path,
                                      start_offset=start_offset, extra=extra, **place))
    return LoadScenario(filename=filename), tmp_path


def _InwardScan(tmp_path) -> str:
    """The blade raster in P with its normals negated (a scan exported inward), as a
    path config read in the workpiece frame."""
    points, normals = GENERATORS["blade_raster"](passes=3)
    SavePoints(tmp_path / "scan_in.csv", points, -np.asarray(normals))
    return "{source: file, file: scan_in.csv, in_workpiece_frame: true, speed: 0.008}"


def _Plan(scenario, base_dir):
    """PlanRun's warnings (text) and its plan."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        plan = PlanRun(scenario, base_dir=base_dir)
    return [str(w.message) for w in caught], plan


# --- 1a: the approach axis against the tool's geometry -------------------------------

def test_an_approach_axis_pointing_back_to_the_flange_is_refused(tmp_path):
    # QA6_cell backface_app.yaml: outward normals, approach_axis_E [0, 0, -1]: the
    # sanding tool's flange is 115 mm from the TCP along -Z_E, so +Z_E points away from it.
    scenario, base = _Scenario(tmp_path, place=_BACK_FACE,
                               extra="controller: {approach_axis_E: [0, 0, -1]}")
    with pytest.raises(ScenarioError, match=re.escape(
            "controller.approach_axis_E [0, 0, -1] points from the TCP back towards the "
            "flange (tool sanding_tool: the flange is at [0, 0, -115] mm from the TCP in "
            "E)")) as error:
        PlanRun(scenario, base_dir=base)
    assert "[0, 0, 1] for this tool" in str(error.value)
    assert str(error.value).startswith(f"{tmp_path / 'case.yaml'}: ")


# --- 1b: with a workpiece model, the tool's side of the path outside the part --------

@pytest.mark.parametrize("place", [_BACK_FACE, _DEFAULT_PLACE], ids=["back_face", "upward"])
def test_normals_into_the_part_are_refused_before_motion(tmp_path, place):
    # back_face: QA6_cell backface_in.yaml ("path completed" through the part);
    # upward: the default placement, where the same data gave "the start pose is out of
    # reach ... move the workpiece or the offset", blaming the placement.
    scenario, base = _Scenario(tmp_path, place=place, path=_InwardScan(tmp_path))
    with pytest.raises(ScenarioError, match="the tool would run inside the workpiece") as e:
        PlanRun(scenario, base_dir=base)
    message = str(e.value)
    # Every sample's point 3 mm on the tool's side lies in the 14 mm blade.
    assert re.search(r": (\d+) of \1 points 3 mm from the path on the tool's side", message)
    assert "normals point into the material? They must point out of it" in message
    # The normals are the points file's: it is named first (new-user audit: the
    # scenario file was blamed).
    assert message.startswith(f"{scenario.path.file} (path.file, read by "), message


def test_a_path_dipping_into_the_part_over_a_stretch_is_warned_naming_it(tmp_path):
    from drake_pathfollow.planning.scenario_path import MakeDesiredPath
    from drake_pathfollow.planning.tool_side_check import (
        TOOL_SIDE_CLEARANCE, TOOL_SIDE_SPACING, CheckToolSide)
    from drake_pathfollow.scenario import TravelSettingsOf

    # The middle pass (a third of the path) 5 mm into the blade, normals outward: its
    # points TOOL_SIDE_CLEARANCE = 3 mm out lie 2 mm inside; under half the path, so a
    # warning. (Flipped normals there are refused by the points' own check now.)
    points, normals = GENERATORS["blade_raster"](passes=3)
    points = np.array(points)
    middle = np.flatnonzero(np.isclose(points[:, 1], 0.0, atol=1e-9))
    depth = TOOL_SIDE_CLEARANCE + 2e-3
    points[middle] -= depth * np.asarray(normals)[middle]
    SavePoints(tmp_path / "dip.csv", points, normals)
    scenario, _ = _Scenario(tmp_path, path="{source: file, file: dip.csv, "
                            "in_workpiece_frame: true, speed: 0.008}")
    path = MakeDesiredPath(scenario, base_dir=tmp_path)
    with pytest.warns(UserWarning, match="the tool would run inside the workpiece") as said:
        CheckToolSide(scenario, path, TravelSettingsOf(scenario.controller))
    first, last = map(float, re.search(r"the first stretch from ([0-9.]+) to ([0-9.]+) mm along",
                                       str(said[0].message)).groups())
    # The dipped pass's ends along the path; the spline leaves the surface within one
    # control point spacing outside them, and the samples are TOOL_SIDE_SPACING apart at
    # most.
    along = path.control_sbar * path.speed * 1e3
    spacing = np.max(np.diff(along))
    start, end = along[middle[0]], along[middle[-1]]
    margin = spacing + TOOL_SIDE_SPACING * 1e3
    assert start - margin <= first <= start + margin, (first, start)
    assert end - margin <= last <= end + margin, (last, end)


def test_the_upside_down_part_and_the_shipped_jobs_pass_the_side_check(tmp_path):
    from drake_pathfollow.planning.scenario_path import MakeDesiredPath
    from drake_pathfollow.planning.tool_side_check import CheckToolSide
    from drake_pathfollow.path.projection import StartFootPoint
    from drake_pathfollow.scenario import TravelSettingsOf

    # QA6_cell upside75.yaml, the part machined from below (what held): the tool presses
    # up, on the part's outer side.
    upside, _ = _Scenario(tmp_path, place=dict(translation="[0.30, -0.06, 0.75]",
                                               rpy="[3.14159, 0, 0]"))
    shipped = ModelsDirectory() / "scenarios"
    scenarios = [upside] + [LoadScenario(filename=shipped / f"{name}.yaml")
                            for name in ShippedScenarioNames()]
    for scenario in scenarios:
        path = MakeDesiredPath(scenario)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            CheckToolSide(scenario, path, TravelSettingsOf(scenario.controller))
        p_start = path.position(0.0) + np.asarray(scenario.start_offset)
        # Every shipped start lies beside (or before) its path's start.
        assert StartFootPoint(path, p_start, 0.004) * path.speed <= 1e-3


def test_the_inside_test_is_the_mesh_not_its_convex_hull():
    from drake_pathfollow.planning.tool_side_check import PointsInsideMesh, WorkpieceMesh

    vertices, triangles = WorkpieceMesh("gear")
    # A ring at mid-height just inside the tips' circle: in the teeth and in the gaps
    # between them, all inside the gear's convex hull (its chords between tips lie
    # further out).
    tip = np.max(np.linalg.norm(vertices[:, :2], axis=1))
    angle = np.linspace(0.0, 2 * math.pi, 720, endpoint=False)
    radius = 0.97 * tip
    ring = np.column_stack([radius * np.cos(angle), radius * np.sin(angle),
                            np.full_like(angle, 0.5 * np.max(vertices[:, 2]))])
    inside = PointsInsideMesh(ring, vertices, triangles)
    assert 0 < np.count_nonzero(inside) < len(ring)
    # Outside the mesh's extent, and the axis (the gear is solid there).
    assert not PointsInsideMesh([[0, 0, 1.5 * np.max(vertices[:, 2])]], vertices,
                                triangles).any()
    assert PointsInsideMesh([[0, 0, 0.01]], vertices, triangles).all()


# --- 1c: without a workpiece model, a warning when the tool presses upward ----------

def test_the_tool_pressing_upward_without_a_model_is_warned(tmp_path):
    # The upside-down blade with no workpiece model: legitimate, so a warning only.
    scenario, base = _Scenario(tmp_path, workpiece="none",
                               place=dict(translation="[0.30, -0.06, 0.75]",
                                          rpy="[3.14159, 0, 0]"))
    said, _ = _Plan(scenario, base)
    upward = [s for s in said if "the tool presses upward (+Z_W)" in s]
    assert len(upward) == 1, said
    assert "normals into the material?" in upward[0]


# --- 2: a start that lies along the path -------------------------------------------

@pytest.mark.parametrize("place, start_offset", [
    (_DEFAULT_PLACE, "[0.020, 0.0, 0.0]"),  # QA6_cell along20.yaml
    (dict(translation="[0.0, -0.40, 0.10]", rpy="[0, 0, -1.5708]"),
     "[0.0, -0.010, 0.0]"),  # QA6_cell side.yaml: the shipped offset, the part turned
], ids=["along20", "side"])
def test_a_start_along_the_path_is_warned_with_how_much_is_skipped(tmp_path, place,
                                                                   start_offset):
    scenario, base = _Scenario(tmp_path, place=place, start_offset=start_offset)
    said, plan = _Plan(scenario, base)
    starts = [s for s in said if "projects" in s and "along the path" in s]
    assert len(starts) == 1, said
    along = float(re.search(r"projects ([0-9.]+) mm along the path", starts[0]).group(1))
    assert f"the first {along:.1f} mm will not be followed" in starts[0]
    assert "give start_offset across the path" in starts[0]
    # The foot point of the start by a global projection (its own search), to the
    # message's 0.05 mm rounding.
    p_start = plan.path.position(0.0) + np.asarray(scenario.start_offset)
    expected = plan.path.project(p_start).sbar * plan.path.speed * 1e3
    assert abs(along - expected) <= 0.05 + 1e-9, (along, expected)


def test_the_start_foot_point_walks_from_the_start_and_does_not_wrap_a_loop():
    from drake_pathfollow.path.projection import StartFootPoint

    radius = 0.05
    angle = np.linspace(0.0, 2 * math.pi, 73)
    points = np.column_stack([0.4 + radius * np.cos(angle), radius * np.sin(angle),
                              np.full_like(angle, 0.1)])
    points[-1] = points[0]
    loop = DesiredPath.from_points(points, 0.01)
    assert loop.closed
    # 20 mm of arc ahead of the start, and 20 mm behind it (before the seam): the run's
    # foot point starts at s̄ = 0 and never wraps, so behind the start is at the start,
    # not 20 mm before the end.
    for arc, expected in ((0.02, 0.02), (-0.02, 0.0)):
        p = np.array([0.4 + radius * math.cos(arc / radius),
                      radius * math.sin(arc / radius), 0.1])
        along = StartFootPoint(loop, p, 0.004) * loop.speed
        assert abs(along - expected) < 1e-6, (arc, along)


def test_a_start_more_off_the_path_than_along_it_is_not_warned():
    # The metrics' rule (StartSkipCounts): a start 10 mm off a line, 3.4 mm along it,
    # is a start beside the path (QA7: the README's example offset on a leaning scan),
    # not a skip; 20 mm along, 0.45 mm off, is.
    import warnings

    from drake_pathfollow.planning.tool_side_check import WarnStartAlongPath
    from drake_pathfollow.scenario import Scenario

    points = np.column_stack([np.linspace(0.3, 0.4, 11), np.zeros(11), np.full(11, 0.1)])
    path = DesiredPath.from_points(points, 0.01)
    scenario = Scenario()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        WarnStartAlongPath(scenario, path, np.array([0.3034, 0.0, 0.11]), 0.004, "test")
    with pytest.warns(UserWarning, match=r"projects 20\.0 mm along the path, 0\.4 mm off"):
        WarnStartAlongPath(scenario, path, np.array([0.32, 0.0, 0.10045]), 0.004, "test")


def test_a_path_through_the_part_is_refused(tmp_path):
    # New-user audit: the blade raster 5 mm inside the blade, normals outward, was only
    # warned ("a stretch inside"), then "path completed". All of it 5 mm in: the points
    # 3 mm out on the tool's side lie 2 mm inside, and so do those on the other side.
    from drake_pathfollow.planning.tool_side_check import TOOL_SIDE_CLEARANCE

    points, normals = GENERATORS["blade_raster"](passes=3)
    points = np.asarray(points) - (TOOL_SIDE_CLEARANCE + 2e-3) * np.asarray(normals)
    SavePoints(tmp_path / "inside.csv", points, normals)
    scenario, base = _Scenario(tmp_path, path="{source: file, file: inside.csv, "
                               "in_workpiece_frame: true, speed: 0.008}")
    with pytest.raises(ScenarioError, match="the path runs through the workpiece") as e:
        PlanRun(scenario, base_dir=base)
    assert "is the path for another part, X_WP off" in str(e.value)


# --- the start itself on the tool's side (a new user's seventh round) ------------------

def test_a_start_inside_the_part_is_refused_before_motion(tmp_path):
    # start_offset [0, 0, -0.01] on the blade: the start lay inside the blade and the run
    # went 30 mm through it, "path completed"; on the robot the move to the start would
    # have driven the tool into the part.
    scenario, base_dir = _Scenario(tmp_path, start_offset="[0.0, 0.0, -0.010]")
    with pytest.raises(ScenarioError, match=r"start: the tool starts inside the workpiece "
                                            r"blade at X_WP .*10\.0 mm from the path's "
                                            r"start"):
        _Plan(scenario, base_dir)


def test_every_shipped_start_is_outside_its_part():
    # (The IRB 1200 blade job starts 10 mm beside its path on a 1.7 % slope: 0.17 mm
    # into the curved surface, a pad touching it, within START_INTO_MATERIAL.)
    from drake_pathfollow.planning.tool_side_check import START_INTO_MATERIAL

    assert START_INTO_MATERIAL >= 0.01 * 0.017 * 2
    shipped = ModelsDirectory() / "scenarios"
    for name in ShippedScenarioNames():
        scenario = LoadScenario(filename=shipped / f"{name}.yaml")
        said, _ = _Plan(scenario, shipped)
        assert not [line for line in said if line.startswith("start: the start")], said


def test_a_start_into_the_material_without_a_model_is_warned(tmp_path):
    # A wall whose normals point -X (its material on +X), started 10 mm on +X of its
    # first point: into the material, and no model to tell.
    y = np.linspace(-0.04, 0.04, 17)
    points = np.column_stack([np.full(len(y), 0.45), y, np.full(len(y), 0.3)])
    normals = np.tile([-1.0, 0.0, 0.0], (len(y), 1))
    SavePoints(tmp_path / "wall.csv", points, normals)
    scenario, base_dir = _Scenario(
        tmp_path, workpiece="none", start_offset="[0.010, 0.0, 0.0]",
        path="{source: file, file: wall.csv, speed: 0.01}")
    said, _ = _Plan(scenario, base_dir)
    lines = [line for line in said if line.startswith("start: the start")]
    assert len(lines) == 1 and "lies 10.0 mm into the material" in lines[0], said
    # Beside the first point, on its tool's side: nothing said.
    scenario, base_dir = _Scenario(
        tmp_path, workpiece="none", start_offset="[-0.010, 0.0, 0.0]",
        path="{source: file, file: wall.csv, speed: 0.01}")
    said, _ = _Plan(scenario, base_dir)
    assert not [line for line in said if line.startswith("start: the start")], said
