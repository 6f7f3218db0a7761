"""The start pose solved from more than one seed, and out-of-reach messages that say why
(QA6_cell defects 2, 6a and 7).

One solve from the home pose with the whole orientation fixed refused start poses the
arm reaches: the default blade job with travel_axis_E [1, 0, 0] (joint 6 turned by
158°), tilt90 with the part 20 mm higher (the wrist flipped), blade_sanding on the IRB
1200 (only a pose with the wrist nearly straight), each "the start pose is out of
reach". A point in mm, 4 m from a 0.77 m arm, was a bare "out of reach"; initial_joints
at J5 = 0, 47 mm off the path, said nothing before motion."""

import re
import math
import warnings

import numpy as np
import pytest

from drake_pathfollow.control.path_orientation import ToolOrientationsAlongPath
from drake_pathfollow.models import HomePositions, MakeRobotPlant, ModelsDirectory, TcpFrame
from drake_pathfollow.path import DesiredPath, SavePoints
from drake_pathfollow.planning import start_pose
from drake_pathfollow.planning.plan_run import PlanRun
from drake_pathfollow.planning.scenario_path import MakeDesiredPath
from drake_pathfollow.scenario import LoadScenario, TravelSettingsOf

BLADE = "path: {source: blade_raster, generator_args: {passes: 3}, speed: 0.008}\n"
# QA6's tilt90_dry.yaml: the vertical face of tilt90.yaml (which completes) 20 mm higher.
TILT90_DRY = BLADE + """
X_WP: {translation: [0.40, -0.06, 0.22], rpy: [0, -1.5708, 0]}
start_offset: [0.0, -0.010, 0.0]
"""
# QA6's upside.yaml: the blade upside down at z = 0.45, genuinely out of reach (20
# random seeds, full pose and approach axis alone).
UPSIDE_DOWN = BLADE + """
X_WP: {translation: [0.35, -0.06, 0.45], rpy: [3.14159, 0, 0]}
start_offset: [0.0, -0.010, 0.0]
"""
# The IRB 120's dimensions (ABB product specification; the model's joint origins): the
# shoulder 0.29 m up, the upper arm 0.27 m, the forearm's 0.07 m offset and 0.302 m,
# joint 5 to the flange 0.072 m; the sanding tool's TCP 0.115 m past the flange.
IRB120_WRIST_REACH = 0.27 + math.hypot(0.07, 0.302)
IRB120_TOOL_REACH = IRB120_WRIST_REACH + 0.072 + 0.115
# SolveToolPose's acceptance (10 times 1e-6 m, 1e-5 rad), and the held wrist's polished
# axis pose (10⁻⁵ m and rad): what the start pose is asked to meet.
POSITION_TOLERANCE = 1e-5
ANGLE_TOLERANCE = 1e-4


def _Job(text="{}", robot=None):
    scenario = LoadScenario(data=text)
    if robot is not None:
        scenario.robot = robot
    plant = MakeRobotPlant(scenario.robot, scenario.tool)
    return scenario, plant, TcpFrame(plant), MakeDesiredPath(scenario)


def _Start(scenario, plant, frame_E, path):
    c = scenario.controller
    return start_pose.SolveStartPositions(
        plant, frame_E, path, scenario.start_offset, HomePositions(scenario.robot),
        c.travel_axis_E, c.approach_axis_E, travel=TravelSettingsOf(c))


def _AssertStartsOnThePath(scenario, plant, frame_E, path, q, *, full_pose):
    c = scenario.controller
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    assert np.all(q >= lower) and np.all(q <= upper), np.degrees(q)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    X_WE = plant.CalcRelativeTransform(context, plant.world_frame(), frame_E)
    p_expected = path.position(0.0) + np.asarray(scenario.start_offset)
    assert np.linalg.norm(X_WE.translation() - p_expected) <= POSITION_TOLERANCE
    R_expected = ToolOrientationsAlongPath(path, [0.0], c.travel_axis_E, c.approach_axis_E,
                                           TravelSettingsOf(c))[0]
    if full_pose:
        angle = X_WE.rotation().InvertAndCompose(R_expected).ToAngleAxis().angle()
    else:
        b_E = np.asarray(c.approach_axis_E)
        cosine = (X_WE.rotation().matrix() @ b_E) @ (R_expected.matrix() @ b_E)
        angle = math.acos(min(1.0, cosine))
    assert angle <= ANGLE_TOLERANCE


# --- defect 2: starts the arm reaches ---------------------------------------------------
def test_the_blade_job_with_the_travel_axis_along_x_starts():
    # Heading hold: the heading is the arm's; only the approach axis is asked.
    job = _Job("controller: {travel_axis_E: [1, 0, 0]}")
    q = _Start(*job)
    _AssertStartsOnThePath(*job, q, full_pose=False)
    # Deterministic: the same seeds, the same solver, the same start.
    np.testing.assert_array_equal(_Start(*job), q)


def test_a_full_pose_start_is_found_from_the_approach_axis_seed():
    # Heading follow asks for the travel axis along the path too: the full pose, seeded
    # from the approach axis's solution (joint 6 turned by about 158°, QA6's ikhome.py).
    job = _Job("controller: {travel_axis_E: [1, 0, 0], heading: follow}")
    q = _Start(*job)
    _AssertStartsOnThePath(*job, q, full_pose=True)


def test_the_vertical_face_lifted_20_mm_starts():
    job = _Job(TILT90_DRY)
    q = _Start(*job)
    _AssertStartsOnThePath(*job, q, full_pose=False)


def test_blade_sanding_on_the_irb1200_names_the_path_not_the_start():
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "blade_sanding.yaml")
    scenario.robot = "irb1200"
    # Its only start has the wrist nearly straight (J5 = ±3.9°, QA6's 1 of 20 random
    # seeds): said before motion.
    near_singular = r"start pose: .* joint 5 at -?\d\.\d°, within 5° of the wrist singularity"
    with (pytest.warns(UserWarning, match=near_singular),
          pytest.raises(start_pose.UnreachableError) as error):
        PlanRun(scenario)
    # The real limit, as QA6 found it with that start given as initial_joints: the walk
    # reaches the poses, the wrist through its singularity (joint 4 swinging 100° over
    # 4 mm), and the joint path's refinement refuses it there.
    assert re.match(r"the (path is out of reach|joint path cannot be planned) at s̄ = ",
                    str(error.value)), error.value


# --- refusals, and what they say ----------------------------------------------------------
def test_a_start_out_of_reach_says_what_was_asked_and_the_normals_hint():
    job = _Job(UPSIDE_DOWN)
    with pytest.raises(start_pose.UnreachableError) as error:
        _Start(*job)
    message = str(error.value)
    start = "the start pose is out of reach: tool at [0.3196, -0.04, "
    assert message.startswith(start), message
    assert "with the approach axis along [" in message and "(the heading free" in message
    assert "seeds; the arm reaches the point itself with the tool turned otherwise" in message
    # Upside down the tool presses upwards: the normals may be inward.
    assert "do the path's normals point into the material? they must point out" in message
    assert "\n" not in message


def test_a_start_past_the_reach_is_refused_without_solving(monkeypatch):
    job = _Job(BLADE + "start_offset: [1.0, 0.0, 0.0]")

    def NoSolve(*args, **kwargs):
        raise AssertionError("a start past the arm's reach was solved for")

    monkeypatch.setattr(start_pose, "SolveToolPose", NoSolve)
    monkeypatch.setattr(start_pose, "SolveToolAxisPose", NoSolve)
    with pytest.raises(start_pose.UnreachableError) as error:
        _Start(*job)
    message = str(error.value)
    p = job[3].position(0.0) + [1.0, 0.0, 0.0]
    assert f"{np.linalg.norm(p):.2f} m from the robot's base" in message, message
    assert f"the irb120 reaches about {IRB120_TOOL_REACH:.2f} m" in message
    # 1.7 reaches away: not the mm hint.
    assert "in mm" not in message


def test_a_path_in_mm_is_asked_about_its_units():
    # QA6's small_mm: a 2 mm chamfer in P written in mm, 4.2 m from the base.
    chamfer_mm = np.array([[-3.0, -3.0, 0.0], [-1.0, -3.0, 0.8], [1.0, -3.0, 1.6],
                           [3.0, -3.0, 2.4]])
    path = DesiredPath.from_points(chamfer_mm + [0.35, -0.06, 0.10], 0.002)
    plant = MakeRobotPlant("irb120")
    frame_E = TcpFrame(plant)
    with pytest.raises(start_pose.UnreachableError) as error:
        start_pose.SolveStartPositions(plant, frame_E, path, [0.0, 0.0, 0.0],
                                       HomePositions("irb120"), [0, 1, 0], [0, 0, 1])
    message = str(error.value)
    distance = np.linalg.norm(path.position(0.0))
    assert f", {distance:.2f} m from the robot's base" in message, message
    assert (f"the irb120 reaches about {IRB120_TOOL_REACH:.2f} m from its shoulder with "
            f"the tool ({IRB120_WRIST_REACH:.2f} m to its wrist)") in message
    assert "are the coordinates in mm? points files and scenarios are in metres" in message


def test_the_reach_comes_from_the_model():
    plant = MakeRobotPlant("irb120")
    reach = start_pose.ArmReachOf(plant, TcpFrame(plant))
    assert reach.robot == "irb120"
    # 721 joint-3 samples over 180°: the stretched arm's distance within 1e-6 m.
    assert reach.wrist_reach == pytest.approx(IRB120_WRIST_REACH, abs=1e-6)
    assert reach.reach == pytest.approx(IRB120_TOOL_REACH, abs=1e-6)
    # Joint 1 turns the shoulder (0.29 m up, on its axis): from it, not from the base.
    assert reach.ShoulderDistance([0.5, 0.0, 0.29]) == pytest.approx(0.5)
    assert reach.ShoulderDistance([0.0, -0.3, 0.69]) == pytest.approx(0.5)


def test_a_path_point_past_the_reach_says_so():
    # The start within reach, the path running on 11.5 m: its second reach-check sample
    # (of 24) at x = 0.85 m, 0.87 m from the shoulder.
    x = np.linspace(0.35, 0.35 + 23 * 0.5, 24)
    path = DesiredPath.from_points(np.column_stack([x, 0 * x, 0 * x + 0.1]), 0.01)
    plant = MakeRobotPlant("irb120")
    frame_E = TcpFrame(plant)
    q = start_pose.SolveStartPositions(plant, frame_E, path, [0.0, 0.0, 0.0],
                                       HomePositions("irb120"), [0, 1, 0], [0, 0, 1])
    with pytest.raises(start_pose.UnreachableError) as error:
        start_pose.CheckPathReachable(plant, frame_E, path, q, [0, 1, 0], [0, 0, 1])
    message = str(error.value)
    assert message.startswith("the path is out of reach at"), message
    assert f"the irb120 reaches about {IRB120_TOOL_REACH:.2f} m" in message


# --- defect 7: initial_joints said before motion ----------------------------------------
def _BladeAndJoints():
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "blade_sanding.yaml")
    plant = MakeRobotPlant(scenario.robot, scenario.tool)
    return scenario, plant, TcpFrame(plant), MakeDesiredPath(scenario)


def test_initial_joints_at_the_wrist_singularity_off_the_path_are_said():
    scenario, plant, frame_E, path = _BladeAndJoints()
    # QA6's j5zero.yaml: the shipped start's joints with J5 = 0.
    q = np.array([-0.3266, 0.4649, 0.6297, 0.1057, 0.0, 1.1479])
    texts = start_pose.InitialJointsWarnings(plant, frame_E, path, q, scenario.start_offset)
    assert len(texts) == 3 and all("\n" not in text for text in texts), texts
    # The foot point by brute force: the path every 0.05 mm.
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    p_WE = plant.CalcRelativeTransform(context, plant.world_frame(), frame_E).translation()
    sbar = np.linspace(0.0, path.duration, int(path.length / 5e-5) + 1)
    distances = np.linalg.norm(np.array([path.position(s) for s in sbar]) - p_WE, axis=1)
    k = int(np.argmin(distances))
    distance_mm, along_mm = distances[k] * 1e3, sbar[k] * path.speed * 1e3
    assert distance_mm > 40.0  # QA6: 47.1 mm, on the second pass
    numbers = texts[0].split(" m, ")[1]
    said_distance = float(numbers.split(" mm from the path")[0])
    said_along = float(numbers.split("nearest path point ")[1].split(" mm along")[0])
    # Printed to 0.1 mm; the brute-force foot point within 0.05 mm of path.
    assert said_distance == pytest.approx(distance_mm, abs=0.06)
    assert said_along == pytest.approx(along_mm, abs=0.1)
    assert texts[1].startswith("initial_joints: joint 5 at 0.0° is within 5° of 0, the "
                               "wrist singularity (joints 4 and 6 aligned)")
    assert texts[2].startswith("start_offset [0.0, -0.01, 0.0] is ignored: initial_joints")
    with pytest.warns(UserWarning) as record:
        start_pose.WarnInitialJoints(plant, frame_E, path, q, scenario.start_offset)
    assert [str(w.message) for w in record] == texts


def test_initial_joints_on_the_path_start_say_nothing():
    scenario, plant, frame_E, path = _BladeAndJoints()
    q = _Start(scenario, plant, frame_E, path)  # with the 10 mm start offset
    # 10 mm beside the path start is within the 20 mm said (the comparison's shifted
    # workpiece starts 5-10 mm off): only the ignored start_offset is said.
    texts = start_pose.InitialJointsWarnings(plant, frame_E, path, q, scenario.start_offset)
    assert len(texts) == 1 and "is ignored" in texts[0], texts
    q = start_pose.SolveStartPositions(
        plant, frame_E, path, [0.0, 0.0, 0.0], HomePositions(scenario.robot),
        scenario.controller.travel_axis_E, scenario.controller.approach_axis_E,
        travel=TravelSettingsOf(scenario.controller))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        start_pose.WarnInitialJoints(plant, frame_E, path, q, [0.0, 0.0, 0.0])


@pytest.mark.parametrize("robot, half_width, height", [("irb120", 0.09, 0.1),
                                                       ("irb1200", 0.105, 0.14)])
def test_a_point_in_the_robots_base_is_named_as_such(robot, half_width, height):
    # The URDFs' base_link collision boxes: half_width × half_width × height from z = 0.
    inside = start_pose.InsideFixedRobotBody
    assert inside(robot, [0.0, 0.0, 0.5 * height]) == "base_link"
    assert inside(robot, [half_width - 1e-3, half_width - 1e-3, height - 1e-3]) == "base_link"
    assert inside(robot, [half_width + 1e-3, 0.0, 0.5 * height]) is None
    assert inside(robot, [0.0, 0.0, -1e-3]) is None


def test_a_start_inside_the_base_says_so_not_that_the_arm_reaches_it(tmp_path):
    # Position-only IK puts the tool's origin inside the base box without a complaint:
    # "the arm reaches the point itself with the tool turned otherwise" was said for it.
    x = np.linspace(0.0, 0.05, 20)
    points = tmp_path / "base.csv"
    np.savetxt(points, np.column_stack([x, 0 * x, 0 * x + 0.05]), delimiter=",",
               header="x,y,z", comments="")
    scenario = LoadScenario(data=f"path: {{source: file, file: {points}, speed: 0.01}}\n")
    with pytest.raises(start_pose.UnreachableError) as error:
        PlanRun(scenario)
    message = str(error.value)
    assert "the point is inside the robot's base_link, which does not move" in message
    assert "reaches the point itself" not in message


def test_a_refusal_names_the_runs_own_travel_mode_and_the_hold_as_a_suggestion():
    # New-user audit: the blade on the IRB 1200 with tool_axis travel was refused with
    # "(controller.travel tool_plane with heading hold leaves the heading to the arm)",
    # a mode the run was not in.
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "blade_sanding.yaml")
    scenario.robot = "irb1200"
    scenario.controller.travel = "tool_axis"
    with pytest.raises(start_pose.UnreachableError) as error:
        PlanRun(scenario)
    message = str(error.value)
    assert ("not with the travel axis along the path (as controller.travel tool_axis "
            "asks): controller.travel tool_plane with controller.heading hold would leave "
            "the heading to the arm") in message, message


def test_a_flip_at_the_wrist_singularity_is_named_with_a_fix(tmp_path, capsys):
    # New-user audit: a 90° corner on a gently wavy surface, the tool straight down,
    # reaches joint 5 = ±1° at the corner: "the arm would have to flip its wrist/elbow
    # here ... joints [..., -0.0, -1.0, ...]° against [..., -141.0, 1.0, ...]°", with no
    # word of the singularity or of a fix.
    from drake_pathfollow.cli import main

    a = np.linspace(0.0, 0.04, 41)
    x = np.r_[0.31 + a, np.full(40, 0.35)]
    y = np.r_[np.full(41, -0.07), -0.07 + a[1:]]
    wave = 0.008 * np.cos(2 * np.pi * y / 0.12)
    z = 0.12 + wave * np.sin(2 * np.pi * x / 0.08)
    normals = np.column_stack([-wave * 2 * np.pi / 0.08 * np.cos(2 * np.pi * x / 0.08),
                               0.008 * 2 * np.pi / 0.12 * np.sin(2 * np.pi * x / 0.08)
                               * np.sin(2 * np.pi * y / 0.12), np.ones_like(x)])
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    SavePoints(tmp_path / "corner.csv", np.column_stack([x, y, z]), normals)
    assert main(["simulate", "--points", str(tmp_path / "corner.csv"), "--out",
                 str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "would have to flip its wrist/elbow here" in err, err
    assert ("joint 5 is within 5° of 0 (the wrist singularity, the tool's axis along joint "
            "4's): tilt the tool off it") in err, err
