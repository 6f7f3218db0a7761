"""The joints' speed limit along the path: the bound by hand, and q'(s) on a path the
arm follows with joint 1 alone."""

import numpy as np
import pytest

from drake_pathfollow.control.curvature_speed_limit import CurvatureSpeedLimit
from drake_pathfollow.control.joint_speed_limit import JointPathDerivatives, JointSpeedBound
from drake_pathfollow.models import GetRobotLimits, HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.start_pose import CheckPathReachable, SolveStartPositions

TRAVEL_E, APPROACH_E = [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]


def test_bound_by_hand():
    # Two samples, two joints with limits (2 rad/s, 10 rad/s²) and (4, 40), margin 0.5.
    # Sample 0: q' = (4, 1) rad/m, q'' = (0, 0): v ≤ 0.5·2/4 = 0.25 m/s by joint 1's speed.
    # Sample 1: q' = (0, 0), q'' = (10, 500) rad/m²: v ≤ sqrt(0.5·40/500) = 0.2 m/s by
    # joint 2's acceleration (joint 1 allows sqrt(0.5)).
    v = JointSpeedBound([[4.0, 1.0], [0.0, 0.0]], [[0.0, 0.0], [10.0, 500.0]],
                        [2.0, 4.0], [10.0, 40.0], margin=0.5)
    np.testing.assert_allclose(v, [0.25, 0.2], rtol=1e-15)
    # Nothing moves: no bound.
    assert JointSpeedBound([[0.0, 0.0]], [[0.0, 0.0]], [1, 1], [1, 1])[0] == np.inf
    with pytest.raises(ValueError, match="margin must be in"):
        JointSpeedBound([[1.0]], [[1.0]], [1.0], [1.0], margin=0.0)


@pytest.fixture(scope="module")
def circle_about_joint_1():
    # A 60° arc of radius r about the base's vertical axis (joint 1's), the surface
    # normal up: the tool pose turns about that axis with the arc, so the arm follows
    # it with joint 1 alone, q(s) = q(0) + (s/r) e_1: q' = (1/r, 0, ..., 0), q'' = 0.
    r, height = 0.35, 0.15
    angles = np.linspace(-np.pi / 6, np.pi / 6, 61)
    points = np.column_stack([r * np.cos(angles), r * np.sin(angles),
                              np.full(len(angles), height)])
    path = DesiredPath.from_points(points, 0.01, normals=np.tile([0.0, 0.0, 1.0],
                                                                 (len(angles), 1)))
    plant = MakeRobotPlant("irb120")
    frame_E = TcpFrame(plant)
    limits = GetRobotLimits(plant, plant.GetJointByName("joint_1").model_instance())
    q0 = SolveStartPositions(plant, frame_E, path, [0.0, 0.0, 0.0], HomePositions("irb120"),
                             TRAVEL_E, APPROACH_E)
    sbar = np.linspace(0.0, path.duration, 101)
    q = CheckPathReachable(plant, frame_E, path, q0, TRAVEL_E, APPROACH_E,
                           num_samples=len(sbar))
    return r, path, plant, frame_E, limits, sbar, q


def test_joint_1_alone_follows_an_arc_about_its_axis(circle_about_joint_1):
    r, path, plant, frame_E, limits, sbar, q = circle_about_joint_1
    # The IK agrees: the other joints stay put (to its 1e-4 rad orientation tolerance).
    assert np.ptp(q[:, 1:], axis=0).max() < 1e-3
    dq_ds, d2q_ds2 = JointPathDerivatives(plant, frame_E, path, sbar, q, TRAVEL_E,
                                          APPROACH_E)
    # The spline through 61 points of the arc is a circle to ~1e-7 relative (its
    # tangent and the frames' turn rate), the Jacobian is exact: 1e-4 of 1/r is ample,
    # but for the end samples, where the not-a-knot spline's end intervals and the
    # one-sided difference of the frames leave ~1e-3 of it.
    np.testing.assert_allclose(dq_ds[:, 0], 1.0 / r, rtol=1e-4)
    np.testing.assert_allclose(dq_ds[1:-1, 1:], 0.0, atol=1e-4 / r)
    np.testing.assert_allclose(dq_ds[[0, -1], 1:], 0.0, atol=2e-3 / r)
    # q' is constant, so q'' is only the difference of those errors over a sample.
    ds = path.length / (len(sbar) - 1)
    assert np.abs(d2q_ds2[2:-2]).max() <= 2 * (1e-4 / r) / ds
    assert np.abs(d2q_ds2).max() <= 2 * (2e-3 / r) / ds
    # The bound: joint 1's speed, 0.8 q̇_max r (1.22 m/s for the IRB 120's 250 °/s).
    v = JointSpeedBound(dq_ds, d2q_ds2, limits.velocity, limits.acceleration)
    np.testing.assert_allclose(v, 0.8 * limits.velocity[0] * r, rtol=1e-4)


def test_caps_lower_the_curvature_limit_and_stay_reachable(circle_about_joint_1):
    r, path, *_ = circle_about_joint_1
    plain = CurvatureSpeedLimit(path, max_angular_speed=10.0, max_angular_acceleration=100.0,
                                max_acceleration=0.05)
    assert plain.minimum == pytest.approx(path.speed)
    # A cap of 4 mm/s over the middle third: the limit is 4 mm/s there and climbs back to
    # v outside it no faster than the 0.05 m/s² tangential acceleration allows.
    sbar = np.linspace(0.0, path.duration, 301)
    third = (sbar > path.duration / 3) & (sbar < 2 * path.duration / 3)
    capped = CurvatureSpeedLimit(path, max_angular_speed=10.0,
                                 max_angular_acceleration=100.0, max_acceleration=0.05,
                                 caps=[(sbar, np.where(third, 0.004, np.inf))])
    assert capped(path.duration / 2) == pytest.approx(0.004)
    # On the limit's own grid (0.5 mm; between its nodes v is interpolated linearly).
    s = np.linspace(0.0, path.duration, int(np.ceil(path.length / 0.5e-3)) + 1)
    v = np.array([capped(x) for x in s])
    ds = np.diff(s) * path.speed
    assert np.all(np.abs(np.diff(v ** 2)) <= 2 * 0.05 * ds * (1 + 1e-6) + 1e-12)
    assert capped(0.0) == pytest.approx(path.speed)
