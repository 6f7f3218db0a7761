"""The plan's reach walk (CheckPathReachable) does not refuse paths the arm follows
(QA8 travel defects 1 and 2).

1. One solve per sample, seeded from the previous sample after an undamped polish:
   the flat 1.9-turn spiral was refused at 179.8 mm with the joints far from their
   limits (the solver failed from that seed and not from one 10⁻⁶ rad away), the 1 m
   arc at 0.58 m round the base at 57 mm (the polish moved an almost stretched arm by
   0.39 rad); both said no reason.
2. tool_axis and heading follow refused the same spiral (684° of winding, joint 6 has
   800°) with "joint 6 would have to reach -403°", which started a turn over it runs.

The paths are the QA's (/tmp/qa8_travel/make_paths.py), written as its CSV files were
(9 decimals)."""

import math
import warnings

import numpy as np
import pytest

from drake_pathfollow.models import HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.path.points_io import SavePoints
from drake_pathfollow.planning import start_pose
from drake_pathfollow.planning.plan_run import JOINT_LIMIT_SPACING, PlanRun
from drake_pathfollow.planning.scenario_path import MakeDesiredPath
from drake_pathfollow.scenario import LoadScenario, TravelSettingsOf

# The QA's fast_plane / fast_axis scenarios (benchmarks/closed_loop.py's FAST settings).
SCENARIO = """
robot: irb120
tool: sanding_tool
workpiece: none
path: {{source: file, file: {file}, speed: {speed}}}
controller:
  travel: {travel}
  heading: {heading}
  beta_s: -10.0
  max_acceleration: 1.0
  max_jerk: 20.0
  max_angular_speed: 7.0
  command_angular_acceleration: 30.0
station: !SimEgmStation {{}}
start_offset: [0.0, 0.0, 0.0]
"""


def _Spiral():
    """spiral_1p9turn: 1.9 turns, r 10 -> 30 mm about (0.38, 0, 0.15), normals +Z."""
    turns = 1.9
    th = np.linspace(0, turns * 2 * np.pi, 3000)
    r = 0.010 + (0.02 / (turns * 2 * np.pi)) * th
    return np.c_[0.38 + r * np.cos(th), r * np.sin(th), np.full(len(th), 0.15)]


def _Arc():
    """long_arc_r580_z100: 1 m of arc at 0.58 m round the base, z 0.10, normals +Z."""
    radius = 0.58
    th = np.linspace(-0.5 / radius, 0.5 / radius, 2000)
    return np.c_[radius * np.cos(th), radius * np.sin(th), np.full(len(th), 0.10)]


def _Scenario(tmp_path, points, speed, travel="tool_plane", heading="hold", extra=""):
    file = tmp_path / "points.csv"
    SavePoints(file, np.round(points, 9), np.tile([0.0, 0.0, 1.0], (len(points), 1)))
    return LoadScenario(data=SCENARIO.format(file=file, speed=speed, travel=travel,
                                             heading=heading) + extra)


def _Walk(scenario):
    """The start and CheckPathReachable as PlanRun runs them (samples every mm)."""
    plant = MakeRobotPlant(scenario.robot, scenario.tool)
    frame_E = TcpFrame(plant)
    path = MakeDesiredPath(scenario)
    c = scenario.controller
    travel = TravelSettingsOf(c)
    q0 = start_pose.SolveStartPositions(plant, frame_E, path, scenario.start_offset,
                                        HomePositions(scenario.robot), c.travel_axis_E,
                                        c.approach_axis_E, travel=travel)
    samples = int(np.ceil(path.length / JOINT_LIMIT_SPACING)) + 1
    return plant, frame_E, path, q0, start_pose.CheckPathReachable(
        plant, frame_E, path, q0, c.travel_axis_E, c.approach_axis_E,
        num_samples=samples, travel=travel)


def _AssertContinuous(q_along_path, bound=0.05):
    """No joint jumps by more than ``bound`` rad between samples 1 mm apart."""
    step = np.max(np.abs(np.diff(q_along_path, axis=0)))
    assert step < bound, step


# --- 1: the walk ---------------------------------------------------------------------------
def test_the_1p9_turn_spiral_is_walked_with_the_wrist_held(tmp_path):
    _, _, path, _, q = _Walk(_Scenario(tmp_path, _Spiral(), 0.05))
    assert len(q) == int(np.ceil(path.length / JOINT_LIMIT_SPACING)) + 1
    _AssertContinuous(q)


def test_the_long_arc_at_the_edge_of_reach_is_walked_with_the_wrist_held(tmp_path):
    # (The walk only: its wrist centre 0.580006 m from the shoulder, 1.3 µm past the
    # stretched arm's 0.5800064 m, every sample ends 1.26 µm off, and RefinedJointPath,
    # which solves its mid-points to 1e-10 m, still refuses the plan after the walk.)
    _, _, _, q0, q = _Walk(_Scenario(tmp_path, _Arc(), 0.1))
    _AssertContinuous(q)
    # Every point is the start turned about joint 1: joints 2-5 stay near the start's.
    assert np.max(np.abs(q[:, 1:5] - q0[1:5])) < math.radians(2.0)


def test_a_failed_solve_is_retried_before_the_sample_is_refused(tmp_path, monkeypatch):
    """A solver that fails from the first seed it is given at one sample (as SNOPT
    did from the polished seed at the spiral's 179.8 mm) does not refuse the path."""
    points = _Spiral()[:300]
    scenario = _Scenario(tmp_path, points, 0.05)
    solve = start_pose.SolveToolAxisPose
    calls = {"n": 0}

    def Flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 10:
            return None
        return solve(*args, **kwargs)

    monkeypatch.setattr(start_pose, "SolveToolAxisPose", Flaky)
    _, _, _, _, q = _Walk(scenario)
    assert calls["n"] > 10
    _AssertContinuous(q)


def test_the_polish_does_not_throw_a_stretched_arm_off_its_branch():
    """At the arc's stretched pose (J2 90°, J3 -77°), a target 0.1 mm farther out: the
    undamped Gauss-Newton step moved q by 0.39 rad there; the polish moves it by at most
    POLISH_MAX_STEP and never away from the target."""
    plant = MakeRobotPlant("irb120", "sanding_tool")
    frame_E = TcpFrame(plant)
    context = plant.CreateDefaultContext()
    q = np.radians([-43.88, 90.30, -76.95, 0.03, 76.65, 0.0])
    plant.SetPositions(context, q)
    X = plant.CalcRelativeTransform(context, plant.world_frame(), frame_E)
    p = X.translation()
    radial = np.array([p[0], p[1], 0.0]) / np.linalg.norm(p[:2])
    for target in (p + 1e-4 * radial, p + 1e-4 * np.array([0.0, 0.0, 1.0])):
        polished = start_pose._Polished(plant, context, frame_E, q, target, X.rotation(),
                                        [0.0, 0.0, 1.0])
        assert np.max(np.abs(polished - q)) <= 0.02 + 1e-12, np.degrees(polished - q)
        plant.SetPositions(context, polished)
        after = plant.CalcRelativeTransform(context, plant.world_frame(), frame_E)
        assert np.linalg.norm(after.translation() - target) <= 1e-4 + 1e-12


# --- 2: joint 6's winding ------------------------------------------------------------------
@pytest.mark.parametrize("travel, heading", [("tool_axis", "hold"),
                                             ("tool_plane", "follow")])
def test_the_spiral_starts_with_joint_6_a_turn_over_where_it_winds(tmp_path, travel,
                                                                    heading):
    scenario = _Scenario(tmp_path, _Spiral(), 0.05, travel, heading)
    with pytest.warns(UserWarning, match=r"start pose: joint 6 starts at 370° rather "
                                         r"than 10° \(the same tool pose, \+1 turn\)"):
        plan = PlanRun(scenario)
    assert math.degrees(plan.q_start[5]) == pytest.approx(369.5, abs=1.0)
    q6 = plan.q_along_path[:, 5]
    assert plan.q_along_path[0, 5] == pytest.approx(plan.q_start[5], abs=1e-3)
    lower, upper = plan.plant.GetPositionLowerLimits(), plan.plant.GetPositionUpperLimits()
    assert lower[5] <= q6.min() and q6.max() <= upper[5]
    # The whole winding, within the limits.
    assert np.ptp(q6) > math.radians(680)


def test_initial_joints_with_joint_6_unwound_say_where_to_start_it(tmp_path):
    scenario = _Scenario(tmp_path, _Spiral(), 0.05, "tool_axis", "hold",
                         "initial_joints: [0.0, 0.546288, 0.315730, 0.0, 0.708778, "
                         "0.165880]\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(start_pose.UnreachableError) as error:
            PlanRun(scenario)
    message = str(error.value)
    assert "joint 6 would have to reach -403° (limits [-400°, 400°])" in message, message
    assert ("started with joint 6 near +370° (initial_joints) it stays within its limits"
            in message), message


# --- a refusal with no limit to blame ------------------------------------------------------
def test_a_sample_no_seed_reaches_says_there_is_no_continuous_solution(tmp_path,
                                                                       monkeypatch):
    """Where the walk's every retry fails and no joint limit is to blame, the refusal
    says so (it said nothing after "against the surface")."""
    scenario = _Scenario(tmp_path, _Spiral()[:200], 0.05, "tool_axis", "hold")
    step = start_pose._Walk.Step
    calls = {"n": 0}

    def FailingFromTheFifth(self, *args, **kwargs):
        calls["n"] += 1
        return None if calls["n"] >= 5 else step(self, *args, **kwargs)

    monkeypatch.setattr(start_pose._Walk, "Step", FailingFromTheFifth)
    with pytest.raises(start_pose.UnreachableError) as error:
        _Walk(scenario)
    message = str(error.value)
    assert message.startswith("the path is out of reach at s̄ = "), message
    assert ("against the surface; no continuous joint solution from the previous point "
            "(the arm would have to flip its wrist/elbow here") in message, message
    assert "would have to reach" not in message


def test_a_winding_that_fits_the_range_but_not_from_any_start_says_so():
    # The shipped helix at 2.2 turns, its heading following the tangent: joint 6 winds
    # 780° of its 800°, from a start the tool pose leaves at -17° plus whole turns. Said
    # as "780° of its 800° range ... more than it can turn", a contradiction (a new
    # user's hands): it fits only from a start in a 20° window that no whole turn of the
    # start reaches.
    import re

    from drake_pathfollow.models import ShippedScenarioFile

    scenario = LoadScenario(filename=ShippedScenarioFile("helix"))
    scenario.path.generator_args = {**scenario.path.generator_args, "turns": 2.2}
    scenario.path.speed = 0.02
    scenario.controller.heading = "follow"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(start_pose.UnreachableError) as error:
            PlanRun(scenario)
    message = str(error.value)
    found = re.search(r"goes from (-?\d+)° to (-?\d+)° \((\d+)° of its (\d+)° range\) from "
                      r"its start angle (-?\d+)°: that fits only from a start between "
                      r"(-?\d+)° and (-?\d+)°, and the start pose leaves joint 6 at "
                      r"(-?\d+)° plus whole turns, none in there", message)
    assert found, message
    least, most, span, range_, first, a, b, start = map(int, found.groups())
    assert span < range_ and first == start
    # The window is the range less the span, where the start would have to be.
    assert abs((b - a) - (range_ - span)) <= 2
    assert not any(a <= first + 360 * k <= b for k in range(-3, 4))


def test_a_path_the_other_wrist_follows_is_walked_from_it(tmp_path):
    # A 60° arc round a vertical cylinder on its robot-facing side: from the start
    # solved nearest home, joint 4 heads for -161° (limit -160°) and the path was
    # refused; the same tool pose with the wrist flipped follows it whole (a new user's
    # hands, run from initial_joints to "path completed").
    angle = np.radians(np.linspace(150.0, 210.0, 13))
    radial = np.column_stack([np.cos(angle), np.sin(angle), np.zeros(len(angle))])
    points = np.array([0.45, 0.0, 0.30]) + 0.05 * radial
    SavePoints(tmp_path / "arc.csv", points, radial)
    scenario = LoadScenario(data="workpiece: none\npath: {source: file, file: arc.csv, "
                                 "speed: 0.02}\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        plan = PlanRun(scenario, base_dir=tmp_path)
    said = [str(w.message) for w in caught if "wrist starts flipped" in str(w.message)]
    assert len(said) == 1 and "from the other, joint 4 would have to reach" in said[0], [
        str(w.message) for w in caught]
    lower, upper = plan.plant.GetPositionLowerLimits(), plan.plant.GetPositionUpperLimits()
    assert np.all(plan.q_along_path >= lower) and np.all(plan.q_along_path <= upper)
    # Of the flips as near, joint 6 nearest its middle: +160°, not -200° (the spindle a
    # turn from home; a new user's hands).
    assert abs(plan.q_start[5]) < math.pi
    # The same tool pose as the start solved nearest home: the flip changes joints 4-6.
    plant = plan.plant
    context = plant.CreateDefaultContext()
    frame_E = TcpFrame(plant)
    plant.SetPositions(context, plan.q_start)
    X_start = plant.CalcRelativeTransform(context, plant.world_frame(), frame_E)
    np.testing.assert_allclose(X_start.translation(),
                               plan.path.position(0.0) + scenario.start_offset, atol=1e-6)
