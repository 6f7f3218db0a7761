"""The path's edge cases (issue #12): closed loops, hairpins and cusps, paths that cross
themselves, and the default normal where the tangent passes through vertical."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform

import drake_pathfollow.path.desired_path as desired_path
from drake_pathfollow.path import DesiredPath, SavePoints
from drake_pathfollow.path.blade import blade_raster
from drake_pathfollow.path.generators import GENERATORS
from drake_pathfollow.path.projection import DEFAULT_REACQUIRE_DISTANCE, WINDOW_MAXIMUM
from drake_pathfollow.path.self_crossing import CROSSING_DISTANCE, FindSelfCrossings
from drake_pathfollow.path.validation import MAXIMUM_TURN_DEGREES
from drake_pathfollow.planning.plan_run import PlanRun
from drake_pathfollow.planning.start_pose import UnreachableError
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.systems.projector import Projector

SPEED = 0.01  # m/s
MM = 1e-3
# Where the shipped workpieces sit in front of the IRB 120.
CENTRE = np.array([0.35, -0.06, 0.12])


def Circle(radius=0.015, count=41, turns=1.0):
    """A horizontal circle about CENTRE, counterclockwise from +X: for one turn the last
    point is the first up to the rounding of cos/sin(2π)."""
    angle = np.linspace(0.0, 2 * np.pi * turns, count)
    return CENTRE + radius * np.column_stack([np.cos(angle), np.sin(angle),
                                              np.zeros(count)])


# --- closed paths ----------------------------------------------------------------------
def test_a_loop_is_closed_and_periodic_through_its_seam():
    loop = DesiredPath.from_points(Circle(), SPEED)
    assert loop.closed
    assert not DesiredPath.from_points(Circle(turns=0.75), SPEED).closed
    # Periodic splines: position, tangent and curvature agree at both ends of s̄ up to
    # rounding (a not-a-knot spline leaves them apart by its end conditions' error,
    # 7e-4 of v in the tangent for these 41 points).
    np.testing.assert_array_equal(loop.position(0.0), loop.position(loop.duration))
    np.testing.assert_allclose(loop.velocity(0.0), loop.velocity(loop.duration),
                               rtol=0, atol=1e-12 * SPEED)
    curvature_scale = SPEED ** 2 / 0.015
    np.testing.assert_allclose(loop.acceleration(0.0), loop.acceleration(loop.duration),
                               rtol=0, atol=1e-9 * curvature_scale)


def test_the_first_projection_of_a_loop_is_its_start():
    loop = DesiredPath.from_points(Circle(), SPEED)
    start = loop.position(0.0)
    # The scenarios' kind of start offset: 5 mm behind the start along the tangent
    # (+Y_W there) and 2 mm above, within the re-acquire distance.
    offset = np.array([0.0, -0.005, 0.002])
    assert np.linalg.norm(offset) < DEFAULT_REACQUIRE_DISTANCE
    assert loop.project(start).sbar == 0.0
    assert loop.project(start + offset).sbar == 0.0
    # The Projector's first projection (no hint yet) is that one.
    projector = Projector()
    context = projector.CreateDefaultContext()
    projector.get_desired_path_input_port().FixValue(context, AbstractValue.Make(loop))
    projector.get_X_WE_measured_input_port().FixValue(
        context, AbstractValue.Make(RigidTransform(start + offset)))
    assert projector.get_sbar_c_output_port().Eval(context)[0] == 0.0


def test_a_hinted_projection_never_jumps_across_the_seam():
    loop = DesiredPath.from_points(Circle(), SPEED)
    end = loop.duration
    # 1.5 s = 15 mm round the loop from the seam: farther than the re-acquire distance
    # from the windowed foot point, so the global search runs.
    behind_the_start = loop.position(end - 1.5)
    past_the_end = loop.position(1.5)
    assert (np.linalg.norm(behind_the_start - loop.position(0.0))
            > DEFAULT_REACQUIRE_DISTANCE)
    # The window is at most WINDOW_MAXIMUM of path (arc length) either side of the hint.
    window = WINDOW_MAXIMUM / SPEED
    from_start = loop.project(behind_the_start, sbar_hint=0.05)
    assert 0.0 <= from_start.sbar <= 0.05 + window
    from_end = loop.project(past_the_end, sbar_hint=end - 0.05)
    assert end - 0.05 - window <= from_end.sbar <= end
    # Past the seam the foot point stays at the end: the run ends after the whole loop.
    assert loop.project(loop.position(0.1), sbar_hint=end - 0.01).sbar == end
    # A re-acquire that does not cross the seam is still taken.
    elsewhere = loop.project(loop.position(3.0), sbar_hint=0.05)
    assert elsewhere.sbar == pytest.approx(3.0, abs=1e-9)


# --- hairpins and cusps ----------------------------------------------------------------
def Hairpin():
    """Out along +Y and straight back: y = −10, −5, 0, 5, 0, −5 mm, x rising by 1 mm."""
    y = np.array([-10, -5, 0, 5, 0, -5.0]) * MM
    return np.column_stack([np.linspace(0.0, 1.0, 6) * MM, y, np.zeros(6)])


def NarrowHairpin():
    """Up along +Y and back 0.1 mm beside the way up."""
    y = np.array([-10, -5, 0, 5, 0, -5.0]) * MM
    x = np.array([0, 0, 0, 0, 0.1, 0.1]) * MM
    return np.column_stack([x, y, np.zeros(6)])


def Cusp():
    """The semicubical parabola (t², t³) with a point at its cusp t = 0 (index 4)."""
    t = np.linspace(-1.0, 1.0, 9)
    return np.column_stack([0.01 * t ** 2, 0.01 * t ** 3, np.zeros(9)])


def Corner(turn_degrees, spacing=5 * MM):
    """Straight in along +X, a corner at control point 3, straight out."""
    turn = math.radians(turn_degrees)
    before, after = np.array([1.0, 0, 0]), np.array([math.cos(turn), math.sin(turn), 0])
    return np.array([k * spacing * before for k in (-3, -2, -1, 0)]
                    + [k * spacing * after for k in (1, 2, 3)])


@pytest.fixture
def quadrature_intervals(monkeypatch):
    """Counts the Gauss–Legendre rules from_points evaluates, and stops it (as a test
    failure) beyond 1e6 of them: 17 times what the finest shipped path (the raster)
    needs at the default tolerance, 5.7e4."""
    integrate = desired_path._Integrate
    counter = {"intervals": 0}

    def Counting(sigma, segment, *args):
        counter["intervals"] += len(segment)
        if counter["intervals"] > 1_000_000:
            raise AssertionError("from_points integrated more than 1e6 intervals")
        return integrate(sigma, segment, *args)

    monkeypatch.setattr(desired_path, "_Integrate", Counting)
    return counter


@pytest.mark.parametrize("points, index, turn", [
    (Hairpin(), 3, 175), (NarrowHairpin(), 3, 179), (Cusp(), 4, 152)],
    ids=["hairpin", "0.1 mm hairpin", "cusp"])
def test_hairpins_and_cusps_are_refused_before_any_arc_length(points, index, turn,
                                                               quadrature_intervals):
    with pytest.raises(ValueError, match=(
            rf"^points: the path reverses at control point {index} \(turn of {turn}°\): "
            r"a hairpin or cusp cannot be followed at constant speed; split the path "
            r"there$")):
        DesiredPath.from_points(points, SPEED)
    assert quadrature_intervals["intervals"] == 0


def test_sharp_corners_up_to_the_bound_are_followed_and_beyond_it_refused():
    # validation.MAXIMUM_TURN_DEGREES = 150°: a right angle at one point, the blade
    # raster's U-turns and a corner just inside the bound build; just beyond it, not.
    DesiredPath.from_points(Corner(90.0), SPEED)
    DesiredPath.from_points(blade_raster(passes=3)[0], SPEED)
    DesiredPath.from_points(Corner(MAXIMUM_TURN_DEGREES - 1.0), SPEED)
    with pytest.raises(ValueError, match=r"reverses at control point 3 \(turn of 151°\)"):
        DesiredPath.from_points(Corner(MAXIMUM_TURN_DEGREES + 1.0), SPEED)


def test_the_quadrature_has_a_work_budget_that_names_the_control_points(monkeypatch):
    monkeypatch.setattr(desired_path, "_MAXIMUM_QUADRATURE_INTERVALS", 100)
    # The work concentrates where |σ'| varies fastest: next to the corner, point 3.
    with pytest.raises(ValueError, match=(
            r"^points: the arc length between control points (2 and 3|3 and 4) needs "
            r"more than 100 quadrature intervals in all")):
        DesiredPath.from_points(Corner(90.0), SPEED)


# --- paths that cross themselves -------------------------------------------------------
def FigureEight(count=120):
    """x = 30 mm sin a, y = 15 mm sin 2a about CENTRE, open (a ∈ [0.3, 0.3 + 2π)): it
    crosses itself at CENTRE, at a = π (and a = 2π, past its end)."""
    angle = np.linspace(0.0, 2 * np.pi, count + 1)[:-1] + 0.3
    return CENTRE + np.column_stack([0.03 * np.sin(angle), 0.015 * np.sin(2 * angle),
                                     np.zeros(count)]), angle


def test_a_figure_eight_crosses_itself_and_the_shipped_paths_do_not():
    points, angle = FigureEight()
    path = DesiredPath.from_points(points, SPEED)
    crossings = FindSelfCrossings(path)
    assert len(crossings) == 1
    crossing = crossings[0]
    # Both passes lie on the same spline: they meet to rounding, at the curve's own
    # crossing up to the spline's interpolation error (~1e-6 m at this spacing).
    assert crossing.distance < 1e-12
    np.testing.assert_allclose(crossing.point, CENTRE, atol=1e-5)
    # The passes through CENTRE: a = π (after the start at 0.3) and a = 2π.
    expected = sorted(int(np.argmin(np.abs(angle - a))) for a in (np.pi, 2 * np.pi))
    assert [crossing.control_point_first, crossing.control_point_second] == expected
    for name, generator in GENERATORS.items():
        shipped = DesiredPath.from_points(generator()[0], SPEED)
        assert FindSelfCrossings(shipped) == [], name
    # A loop is not a crossing at its seam.
    assert FindSelfCrossings(DesiredPath.from_points(Circle(), SPEED)) == []
    assert CROSSING_DISTANCE < 2 * MM  # the rasters' pass spacing


def _Cycloid(tmp_path, loops):
    """A prolate cycloid x = 4 mm t − 12 mm sin t, y = −12 mm cos t, t ∈ [−π, π] per
    loop, crossing itself where 4 t* = 12 sin t* on each: (scenario, t)."""
    t = np.linspace(-np.pi * loops, np.pi * loops, 80 * loops + 1)
    xy = np.column_stack([0.004 * t - 0.012 * np.sin(t), -0.012 * np.cos(t)])
    points = CENTRE + np.column_stack([xy - xy.mean(axis=0), np.zeros(len(t))])
    SavePoints(tmp_path / "loop.csv", points)
    return LoadScenario(data=f"""
robot: irb120
workpiece: none
path: {{source: file, file: {tmp_path / 'loop.csv'}, speed: 0.01}}
start_offset: [0.0, 0.0, 0.002]
"""), t


def test_a_path_with_a_loop_out_of_reach_says_where_it_crosses_itself(tmp_path):
    # With tool_axis the tool turns with the tangent, a full turn round each loop. With
    # tool_plane's hold (the default) the wrist does not turn: it plans.
    scenario, t = _Cycloid(tmp_path, 1)
    t_star = 2.279  # root of t = 3 sin t, to 1e-3
    assert abs(t_star - 3 * math.sin(t_star)) < 5e-3
    held = PlanRun(scenario)
    assert np.ptp(held.q_along_path[:, 5]) == 0.0
    # One loop (361° of joint 6) fits the IRB 120's 800° when joint 6 starts a turn
    # over: the plan starts it there and says so (QA8: it was refused for -403°).
    scenario.controller.travel = "tool_axis"
    with pytest.warns(UserWarning, match=r"start pose: joint 6 starts at -?\d+° rather than "
                                         r"-?\d+° \(the same tool pose, [+-]1 turn\)"):
        wound = PlanRun(scenario)
    q6 = np.degrees(wound.q_along_path[:, 5])
    assert q6.min() >= -400.0 and q6.max() <= 400.0 and np.ptp(q6) > 350.0
    # Three loops (over 1080°) fit in no start: refused, naming where the path crosses
    # itself and that joint 6 winds a turn per loop.
    scenario, t = _Cycloid(tmp_path, 3)
    scenario.controller.travel = "tool_axis"
    with pytest.raises(UnreachableError) as error:
        PlanRun(scenario)
    message = str(error.value)
    assert "the path is out of reach at" in message
    assert "joint 6 would have to reach" in message
    assert "; the path crosses itself at [" in message
    assert "joint 6 winds by 360° per loop" in message
    assert "of its 800° range) from its start angle" in message

def test_the_default_normal_turns_with_the_tangent_through_vertical():
    # A semicircle of radius 20 mm in the XZ plane, from its bottom (tangent +X) over
    # its side (tangent +Z, vertical) to its top (tangent −X). In the path's plane the
    # normal is the tangent turned by 90°, so between neighbouring samples it turns by
    # exactly the tangent's angle (the curvature × the spacing) — and today's
    # Z − (Z·t)t flips by 180° at the side.
    angle = np.linspace(-np.pi / 2, np.pi / 2, 33)
    points = CENTRE + 0.02 * np.column_stack([np.cos(angle), np.zeros(33), np.sin(angle)])
    path = DesiredPath.from_points(points, SPEED)
    sbar = np.linspace(0.0, path.duration, 2001)
    normal = path.normal(sbar)
    tangent = path.velocity(sbar)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]

    def Angles(vectors):
        return np.arccos(np.clip(np.sum(vectors[1:] * vectors[:-1], axis=1), -1.0, 1.0))

    # arccos near 1 resolves angles to ~1e-8 rad.
    assert np.all(Angles(normal) <= Angles(tangent) + 1e-7)
    np.testing.assert_allclose(normal[:, 1], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.sum(normal * tangent, axis=1), 0.0, atol=1e-14)
    # Towards the centre all the way (up at the bottom, down at the top), within the
    # spline's deviation from the circle (its end tangents tilt by ~2e-4 rad).
    inward = CENTRE - path.position(sbar)
    inward /= np.linalg.norm(inward, axis=1)[:, None]
    assert np.min(np.sum(normal * inward, axis=1)) > math.cos(1e-3)
    # Away from vertical it is ±(Z − (Z·t)t), as before: + before the side, − after.
    up = np.array([0, 0, 1.0]) - tangent[:, 2:3] * tangent
    up /= np.linalg.norm(up, axis=1)[:, None]
    far = np.hypot(tangent[:, 0], tangent[:, 1]) >= math.sin(math.radians(10.0))
    side = np.flatnonzero(tangent[:, 2] > 0.99)[0]
    index = np.arange(len(sbar))
    before, after = far & (index < side), far & (index > side)
    # (Equal to rounding: within a sample of the 10° cone, P̄'s sample spacing, the
    # in-plane rotation-minimising frame carries the same vector.)
    np.testing.assert_allclose(normal[before], up[before], rtol=0, atol=1e-15)
    np.testing.assert_allclose(normal[after], -up[after], rtol=0, atol=1e-15)


def test_a_closed_path_is_followed_once_all_the_way_round(tmp_path):
    # A 30 mm circle through the CLI, on the kinematic station: the run must go round the
    # whole loop (it reported "path completed" at t = 0.25 s without moving before).
    from drake_pathfollow.cli import main

    SavePoints(tmp_path / "circle.csv", Circle(radius=0.015, count=41))
    (tmp_path / "scenario.yaml").write_text(
        "path: {source: file, file: circle.csv, speed: 0.01, in_workpiece_frame: false}\n"
        "workpiece: none\n"
        # 3 mm behind the start, against the loop's direction: nearer its end.
        "start_offset: [0.0, -0.003, 0.0]\n"
        "station: !SimEgmStation {kinematic: true}\n")
    out = tmp_path / "out"
    assert main(["simulate", str(tmp_path / "scenario.yaml"), "--out", str(out)]) == 0
    log = np.load(out / "log.npz")
    loop = DesiredPath.from_points(Circle(radius=0.015, count=41), SPEED)
    # The foot point ran from the start to the end of the loop without a jump: at most
    # one tick of travel (plus the approach's convergence) between rows.
    sbar = log["sbar_c"].ravel()
    assert sbar[0] < 0.05 * loop.duration and sbar[-1] == pytest.approx(loop.duration)
    assert np.max(np.abs(np.diff(sbar))) < 0.05 * loop.duration
    # The tool went round: it passed the point opposite the start (2r away from it).
    start = loop.position(0.0)
    assert np.max(np.linalg.norm(log["p_WE"] - start, axis=1)) > 2 * 0.015 - 1e-3
    # The run took at least the loop's duration at speed v.
    moving = log["t"][log["speed_command"].ravel() > 0]
    assert moving[-1] - moving[0] >= loop.duration


@pytest.mark.parametrize("toward_the_next_pass", [0.003, 0.0035])
def test_a_run_starts_at_the_path_start_beside_a_raster(toward_the_next_pass):
    # The shipped 4 mm raster; the tool 3 (3.5) mm beside the start, towards the second
    # pass, whose nearest point is 1 (0.5) mm away: a global first projection put the
    # foot point there, 166 of 253 mm along, and the run skipped two passes while saying
    # "path completed". A run follows an open path from its start.
    from drake_pathfollow.diagram import BuildPathFollowingDiagram
    from drake_pathfollow.models import ModelsDirectory
    from pydrake.systems.analysis import Simulator

    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "raster_4mm.yaml")
    scenario.start_offset = [0.0, toward_the_next_pass, 0.0]
    scenario.station.kinematic = True
    built = BuildPathFollowingDiagram(scenario, check_reachable=False)
    # The second pass is nearer than the start: what a global search would take.
    p_start = built.path.position(0.0) + np.array(scenario.start_offset)
    assert built.path.project(p_start).sbar * built.path.speed > 0.1
    simulator = Simulator(built.diagram)
    built.SetInitialConditions(simulator.get_mutable_context())
    simulator.Initialize()
    projector_context = built.projector.GetMyContextFromRoot(simulator.get_context())
    sbar_c = built.projector.get_sbar_c_output_port().Eval(projector_context)[0]
    # The foot point of a tool beside the start is the start, to the start pose's own
    # accuracy (start_pose accepts its IK within 10 × 1e-6 m).
    assert sbar_c * built.path.speed < 1e-5
    distance = built.projector.get_distance_output_port().Eval(projector_context)[0]
    assert distance == pytest.approx(toward_the_next_pass, abs=1e-5)
