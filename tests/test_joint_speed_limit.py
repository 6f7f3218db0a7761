"""The joints' speed limit along the path: the bound by hand, and q'(s) on a path the
arm follows with joint 1 alone; the curvature speed limit's turn-rate and angular
acceleration caps by hand on a circle and a clothoid."""

import numpy as np
import pytest
from scipy import special

from drake_pathfollow.control.curvature_speed_limit import CurvatureSpeedLimit
from drake_pathfollow.planning.joint_speed_limit import JointPathDerivatives, JointSpeedBound
from drake_pathfollow.models import GetRobotLimits, HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.planning.start_pose import CheckPathReachable, SolveStartPositions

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


def test_curvature_limit_caps_the_turn_rate_on_a_circle():
    # A quarter circle of radius R = 50 mm in a level plane, the normal up: the tool
    # frame (tangent, −normal) turns about Z_W at w_s = 1/R = 20 rad/m, so at speed v it
    # turns at v/R. With 0.5 rad/s allowed and the 0.8 margin the cap is
    # v = 0.8 · 0.5 · R = 20 mm/s, below the path's 50 mm/s. The curvature is constant:
    # dw_s/ds = 0, the angular acceleration cap (huge anyway) does not bind.
    R = 0.05
    angle = np.linspace(0.0, np.pi / 2, 91)
    path = DesiredPath.from_points(
        np.column_stack([R * np.cos(angle), R * np.sin(angle), 0 * angle]), 0.05)
    limit = CurvatureSpeedLimit(path, max_angular_speed=0.5, max_angular_acceleration=1e4,
                                max_acceleration=0.05)
    sbar = np.linspace(0.0, path.duration, 401)
    v = np.array([limit(s) for s in sbar])
    # The spline through points 1° apart is a circle to ~1e-6 of its curvature inside,
    # ~1e-4 in its not-a-knot end intervals.
    inside = slice(20, -20)
    np.testing.assert_allclose(limit.rotation_per_metre(sbar)[inside], 1 / R, rtol=1e-5)
    np.testing.assert_allclose(v[inside], 0.8 * 0.5 * R, rtol=1e-5)
    np.testing.assert_allclose(v, 0.8 * 0.5 * R, rtol=1e-3)
    assert limit.minimum == pytest.approx(0.8 * 0.5 * R, rel=1e-3)


def test_curvature_limit_caps_the_angular_acceleration_on_a_clothoid():
    # A clothoid κ(s) = c s, c = 100 /m², over 0.1 m (κ from 0 to 10 /m): the tool frame
    # turns at v κ and its angular acceleration at constant v is v² dκ/ds = v² c. With
    # 0.5 rad/s² allowed and the 0.8 margin, v ≤ sqrt(0.8 · 0.5 / c) = 63.2 mm/s,
    # everywhere the same, below the path's 100 mm/s. The turn-rate cap (100 rad/s:
    # 0.8 · 100 / 10 = 8 m/s at the tightest point) does not bind.
    c, length = 100.0, 0.1
    scale = np.sqrt(np.pi / c)  # x + i y = scale (C + i S)(s / scale), Fresnel integrals
    fresnel_s, fresnel_c = special.fresnel(np.linspace(0.0, length, 201) / scale)
    points = np.column_stack([scale * fresnel_c, scale * fresnel_s, 0 * fresnel_c])
    path = DesiredPath.from_points(points, 0.1)
    limit = CurvatureSpeedLimit(path, max_angular_speed=100.0, max_angular_acceleration=0.5,
                                max_acceleration=0.05)
    sbar = np.linspace(0.0, path.duration, 401)
    v = np.array([limit(s) for s in sbar])
    arc = sbar * path.speed
    # Away from the two end millimetres (where the one-sided difference of w_s halves
    # dw_s/ds and the tangential acceleration limit takes over the cap): w_s = c s to the
    # spline's ~1e-6 /m, and the cap by hand.
    inside = (arc > 1e-3) & (arc < length - 1e-3)
    np.testing.assert_allclose(limit.rotation_per_metre(sbar)[inside], c * arc[inside],
                               rtol=0, atol=1e-4)
    cap = np.sqrt(0.8 * 0.5 / c)
    np.testing.assert_allclose(v[inside], cap, rtol=1e-4)
    # In the end millimetres the limit only has to be reachable from the cap: v² grows
    # by at most 2 · 0.05 m/s² · 1 mm.
    assert np.all(v ** 2 <= (cap * (1 + 1e-4)) ** 2 + 2 * 0.05 * 1e-3)
