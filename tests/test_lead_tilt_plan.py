"""The planned joint path on a 3 mm U-turn with lead and tilt reproduces the path: its q'
is the derivative of the joint path the reach check solves, and the cubic Hermite spline
the speed plan runs on (RefinedJointPath) keeps the TCP on the path at unit speed per
metre, oriented as the travel mode says, at Toppra's knots and between them.

Through samples 1 mm apart with q' from the tool's rotation differenced over 2 mm (and,
with the wrist held, joint 6 given a rate while it stands still) the spline's TCP speed
per metre was 0.42-2.35 on this raster's U-turns with a 10° lead (travel QA item 2)."""

import math

import numpy as np
import pytest
from pydrake.math import RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable

from drake_pathfollow.control.path_orientation import ToolOrientationsAlongPath
from drake_pathfollow.control.travel import DesiredApproachAxisInPlane, TravelSettings
from drake_pathfollow.models import HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.planning import joint_speed_limit
from drake_pathfollow.planning.joint_speed_limit import JointPathDerivatives
from drake_pathfollow.planning.start_pose import (
    CheckPathReachable, HoldsWrist, SolveStartPositions, UnreachableError)
from drake_pathfollow.planning.toppra_speed import GRID_SPACING, _Grid

TRAVEL_E, APPROACH_E = [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]
SPEED = 0.008
# The planner's spacing of the reach check's samples along the path (plan_run), m.
SPACING = 1e-3
# The speed plan's contract: the TCP's speed per metre of the planned joint path within
# 1e-3 of 1 at every knot (as without lead or tilt).
SPEED_TOLERANCE = 1e-3
LEAD = TILT = math.radians(10.0)

SETTINGS = {
    "hold_lead": TravelSettings(mode="tool_plane", heading="hold", lead_angle=LEAD),
    "hold_tilt": TravelSettings(mode="tool_plane", heading="hold", tilt_angle=TILT),
    "follow_lead_tilt": TravelSettings(mode="tool_plane", heading="follow",
                                       lead_angle=LEAD, tilt_angle=TILT),
    "reverse_lead": TravelSettings(mode="tool_plane", heading="reverse", lead_angle=LEAD),
}


def _UTurn() -> DesiredPath:
    """The QA's 3 mm raster in small: 8 mm along +x, a semicircle of radius 1.5 mm
    (points every 0.125 mm, as the raster's), 8 mm back, the tool pressing down."""
    x0, x1, y0, z, r = 0.326, 0.334, -0.066, 0.12, 1.5e-3
    out = np.linspace(x0, x1, 17)[:-1]
    angles = np.linspace(-math.pi / 2, math.pi / 2, 39)
    back = np.linspace(x1, x0, 17)[1:]
    points = np.vstack([
        np.column_stack([out, np.full_like(out, y0), np.full_like(out, z)]),
        np.column_stack([x1 + r * np.cos(angles), y0 + r + r * np.sin(angles),
                         np.full_like(angles, z)]),
        np.column_stack([back, np.full_like(back, y0 + 2 * r), np.full_like(back, z)])])
    return DesiredPath.from_points(points, SPEED)


@pytest.fixture(scope="module")
def arm():
    plant = MakeRobotPlant("irb120", "sanding_tool")
    return plant, TcpFrame(plant), _UTurn()


@pytest.fixture(scope="module")
def reach_checks(arm):
    """The reach check's joint path every SPACING for each travel setting, as plan_run
    solves it."""
    plant, frame_E, path = arm
    count = int(np.ceil(path.length / SPACING)) + 1
    sbar = np.linspace(0.0, path.duration, count)
    solved = {}
    for name, travel in SETTINGS.items():
        q0 = SolveStartPositions(plant, frame_E, path, [0.0, 0.0, 0.0],
                                 HomePositions("irb120"), TRAVEL_E, APPROACH_E,
                                 travel=travel)
        solved[name] = (sbar, CheckPathReachable(plant, frame_E, path, q0, TRAVEL_E,
                                                 APPROACH_E, num_samples=count,
                                                 travel=travel))
    return solved


def _Jacobian(plant, context, frame_E, q):
    plant.SetPositions(context, q)
    world = plant.world_frame()
    return plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E,
                                             np.zeros(3), world, world)


def _Pose(plant, context, frame_E, q):
    plant.SetPositions(context, q)
    return plant.CalcRelativeTransform(context, plant.world_frame(), frame_E)


def _SolvedNear(plant, context, frame_E, q, p_WE, R_target, held):
    """The reach check's task solved to 1e-13 from a nearby q by Gauss-Newton: the full
    pose, or with the wrist held the position and the approach axis, joint 6 still."""
    q = np.array(q, dtype=float)
    b_E = np.asarray(APPROACH_E, dtype=float)
    for _ in range(12):
        J = _Jacobian(plant, context, frame_E, q)
        X = _Pose(plant, context, frame_E, q)
        error_p = p_WE - X.translation()
        if held:
            b, b_target = X.rotation().matrix() @ b_E, R_target @ b_E
            P = np.eye(3) - np.outer(b, b)
            rows = np.vstack([P @ J[:3, :-1], J[3:, :-1]])
            q[:-1] += np.linalg.lstsq(rows, np.concatenate([np.cross(b, b_target),
                                                            error_p]), rcond=None)[0]
        else:
            turn = RotationMatrix(R_target @ X.rotation().matrix().T).ToAngleAxis()
            q += np.linalg.lstsq(J, np.concatenate([turn.axis() * turn.angle(), error_p]),
                                 rcond=None)[0]
    return q


@pytest.mark.parametrize("name", list(SETTINGS))
def test_the_joint_rates_are_the_derivative_of_the_solved_joint_path(arm, reach_checks,
                                                                     name):
    # q' at each sample against a central difference of the same task solved 1 µm either
    # side (its error ~δ²|q'''| is under 1e-6 of |q'| here). The old q' differenced the
    # tool's rotation over the 2 mm between neighbouring samples and, with the wrist
    # held, gave joint 6 a rate (−42 rad/m) though the held wrist keeps it still.
    plant, frame_E, path = arm
    travel = SETTINGS[name]
    sbar, q = reach_checks[name]
    dq_ds, _ = JointPathDerivatives(plant, frame_E, path, sbar, q, TRAVEL_E, APPROACH_E,
                                    travel=travel)
    context = plant.CreateDefaultContext()
    held = HoldsWrist(travel)
    h = 1e-6 / SPEED
    # The samples round the U-turn (8 to 12.7 mm of path) and a few beyond.
    for i in range(7, 15):
        points = [sbar[i] - h, sbar[i] + h]
        if held:
            targets = [_ApproachFrame(path, s, travel) for s in points]
        else:
            targets = [R.matrix() for R in ToolOrientationsAlongPath(
                path, points, TRAVEL_E, APPROACH_E, travel)]
        ends = [_SolvedNear(plant, context, frame_E, q[i], path.position(s), R, held)
                for s, R in zip(points, targets)]
        expected = (ends[1] - ends[0]) / (2e-6)
        scale = np.abs(expected).max()
        np.testing.assert_allclose(dq_ds[i], expected, rtol=0, atol=1e-4 * scale,
                                   err_msg=f"{name}: q' at {sbar[i] * SPEED * 1e3:.1f} mm")


def _ApproachFrame(path, sbar, travel) -> np.ndarray:
    """A rotation whose approach axis (its z, APPROACH_E) is the travel mode's b_d."""
    b = DesiredApproachAxisInPlane(path.velocity(sbar), path.normal(sbar),
                                   travel.lead_angle, travel.tilt_angle)
    x = np.cross([0.0, 1.0, 0.0], b)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(b, x), b])


def _RefinedJointPath(*args, **kwargs):
    # Not an import at the top: the derivative test above runs without it.
    return joint_speed_limit.RefinedJointPath(*args, **kwargs)


def _Hermite(s, q, dq, x):
    """The cubic Hermite spline through (s, q, q') (Toppra's joint path) and its
    derivative at x."""
    i = min(max(int(np.searchsorted(s, x, side="right")) - 1, 0), len(s) - 2)
    h = s[i + 1] - s[i]
    f = (x - s[i]) / h
    f2, f3 = f * f, f * f * f
    value = ((2 * f3 - 3 * f2 + 1) * q[i] + (f3 - 2 * f2 + f) * h * dq[i]
             + (-2 * f3 + 3 * f2) * q[i + 1] + (f3 - f2) * h * dq[i + 1])
    rate = ((6 * f2 - 6 * f) * (q[i] - q[i + 1]) / h + (3 * f2 - 4 * f + 1) * dq[i]
            + (3 * f2 - 2 * f) * dq[i + 1])
    return value, rate


@pytest.mark.parametrize("name", list(SETTINGS))
def test_the_planned_joint_path_reproduces_the_u_turn(arm, reach_checks, name):
    plant, frame_E, path = arm
    travel = SETTINGS[name]
    sbar, q = reach_checks[name]
    joint_path = _RefinedJointPath(plant, frame_E, path, sbar, q, TRAVEL_E, APPROACH_E,
                                   travel=travel)
    s = joint_path.sbar * SPEED
    # Toppra's knots on this joint path, and three more points in each of their
    # intervals.
    knots = _Grid(s, GRID_SPACING)
    between = (knots[:-1, None] + np.diff(knots)[:, None] * np.array([0.25, 0.5, 0.75]))
    context = plant.CreateDefaultContext()
    held = HoldsWrist(travel)
    checked = np.concatenate([knots, between.ravel()])
    targets = ToolOrientationsAlongPath(path, np.sort(checked) / SPEED, TRAVEL_E,
                                        APPROACH_E, travel)
    speeds = []
    for x, R_target in zip(np.sort(checked), targets):
        value, rate = _Hermite(s, joint_path.q, joint_path.dq_ds, x)
        J = _Jacobian(plant, context, frame_E, value)
        X = _Pose(plant, context, frame_E, value)
        tangent = path.velocity(x / SPEED)
        tangent /= np.linalg.norm(tangent)
        speeds.append(np.linalg.norm(J[3:] @ rate))
        where = f"{name} at {x * 1e3:.3f} mm"
        # Along the tangent at unit speed per metre (the plan's contract)...
        assert np.linalg.norm(J[3:] @ rate - tangent) <= SPEED_TOLERANCE, where
        # ...on the path to the reach check's 1e-5 m...
        assert np.linalg.norm(X.translation() - path.position(x / SPEED)) <= 1e-5, where
        # ...and oriented as the travel mode says to its 1e-4 rad (with the wrist held
        # the approach axis; the heading is the arm's).
        if held:
            b = X.rotation().matrix()[:, 2]
            b_target = DesiredApproachAxisInPlane(path.velocity(x / SPEED),
                                                  path.normal(x / SPEED),
                                                  travel.lead_angle, travel.tilt_angle)
            assert math.acos(min(1.0, b @ b_target)) <= 1e-4, where
        else:
            angle = X.rotation().InvertAndCompose(R_target).ToAngleAxis().angle()
            assert angle <= 1e-4, where
    # With the wrist held joint 6 stays at its start angle along the whole joint path.
    if held:
        np.testing.assert_array_equal(joint_path.dq_ds[:, 5], 0.0)
        np.testing.assert_allclose(joint_path.q[:, 5], q[0, 5], rtol=0, atol=1e-12)
    assert abs(min(speeds) - 1.0) <= SPEED_TOLERANCE
    assert abs(max(speeds) - 1.0) <= SPEED_TOLERANCE


def test_a_joint_path_the_spline_cannot_follow_is_refused_naming_where(
        arm, reach_checks, monkeypatch):
    # Where the spline is still off the path between samples the finest spacing apart
    # the joints turn too fast for any plan there (a wrist singularity): refused, naming
    # the place, the joint and its rate. Here the finest spacing is raised to 0.3 mm,
    # coarser than this U-turn needs.
    plant, frame_E, path = arm
    sbar, q = reach_checks["hold_lead"]
    monkeypatch.setattr(joint_speed_limit, "MIN_SAMPLE_SPACING", 3e-4)
    with pytest.raises(UnreachableError, match=r"the joint path cannot be planned at "
                                               r"s̄ = .* mm along the path\): joint \d "
                                               r"turns at \d+ rad/m there"):
        _RefinedJointPath(plant, frame_E, path, sbar, q, TRAVEL_E, APPROACH_E,
                          travel=SETTINGS["hold_lead"])
