"""The path speed's limit from Drake's Toppra on the joint path q(s): by hand on a line in
joint space, an arc of joint 1 alone and a bump in joint 6's q''; the asked speed on a TCP
line the arm follows easily; the smoothing's acceleration and jerk; bad arguments."""

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.trajectories import PiecewisePolynomial

from drake_pathfollow.models import ArmLimits, HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.planning.joint_speed_limit import JointPathDerivatives
from drake_pathfollow.planning.start_pose import CheckPathReachable, SolveStartPositions
from drake_pathfollow.planning.toppra_speed import (
    SmoothSpeedLimit, ToppraProfile, ToppraSpeedLimit)

TRAVEL_E, APPROACH_E = [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]
MARGIN = 0.8


@pytest.fixture(scope="module")
def arm():
    plant = MakeRobotPlant("irb120")
    return plant, TcpFrame(plant), ArmLimits(plant)


def _TcpVelocityPerUnit(plant, frame_E, q, dq):
    """[ω; v] of the TCP in W per unit of s at each row of q, q'."""
    context = plant.CreateDefaultContext()
    out = []
    for qi, dqi in zip(q, dq):
        plant.SetPositions(context, qi)
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E,
                                              np.zeros(3), plant.world_frame(),
                                              plant.world_frame())
        out.append(J @ dqi)
    return np.array(out)


def _Line(q0, d, length, count):
    s = np.linspace(0.0, length, count)
    return s, q0 + np.outer(s, d), np.tile(d, (count, 1))


def test_line_in_joint_space_is_limited_by_joint_2_then_by_the_tcp_cap(arm):
    plant, frame_E, limits = arm
    q0 = HomePositions("irb120")
    # q' = d: joint 2 has the smallest q̇max/|d_j| (4.36 rad/s per 1 rad/m, the others
    # at 14.5 or more), q'' = 0: v = 0.8·4.36 = 3.49 m/s by joint 2's speed alone.
    d = np.array([0.2, 1.0, 0.3, 0.3, 0.3, 0.3])
    s, q, dq = _Line(q0, d, 0.1, 101)
    expected = MARGIN * np.min(limits.velocity / np.abs(d))
    assert np.argmin(limits.velocity / np.abs(d)) == 1
    # The TCP moves under a metre per unit s here (joint 2 at the arm's reach), so a
    # 10 m/s cap does not bind; the smoothing has nothing to remove from a constant.
    limit = ToppraSpeedLimit(plant, frame_E, s, q, dq, velocity_limit=limits.velocity,
                             acceleration_limit=limits.acceleration, speed=10.0,
                             max_acceleration=1.0, max_jerk=10.0)
    assert limit.fastest_constant_speed == pytest.approx(expected, rel=1e-12)
    grid, v = limit.table()
    # The line is exact in the Hermite spline, Toppra's bound is exact at each knot:
    # only its LP's tolerance (1e-9) is left.
    np.testing.assert_allclose(v, expected, rtol=1e-7)
    assert limit.minimum == pytest.approx(expected, rel=1e-7)
    assert [drop.cause for drop in limit.drops] == ["joint_2 velocity"]

    # Four times steeper in joint space, a 0.5 m/s TCP cap below the joints' 0.87 m/s:
    # the TCP moves |p'| > 1 m per unit s, so the limit is the cap, 0.5/|p'(s)|, which
    # varies slowly; the smoothing over T = 2a/j = 2e-4 s takes at most 3/4 aT of it.
    d4 = 4.0 * d
    s, q, dq = _Line(q0, d4, 0.1, 101)
    cap = 0.5
    limit = ToppraSpeedLimit(plant, frame_E, s, q, dq, velocity_limit=limits.velocity,
                             acceleration_limit=limits.acceleration, speed=cap,
                             max_acceleration=1.0, max_jerk=1e4)
    grid, v = limit.table()
    q_grid = q0 + np.outer(grid, d4)
    p_speed = np.linalg.norm(_TcpVelocityPerUnit(plant, frame_E, q_grid,
                                                 np.tile(d4, (len(grid), 1)))[:, 3:], axis=1)
    assert p_speed.min() > 1.0
    assert MARGIN * np.min(limits.velocity / np.abs(d4)) > cap / p_speed.min()
    # (The ends start and stop at the lower of their knot's and its neighbour's bound.)
    np.testing.assert_allclose((v * p_speed)[1:-1], cap, rtol=1e-7, atol=0.75 * 1.0 * 2e-4)
    assert np.all(v * p_speed <= cap * (1 + 1e-9))
    assert all(drop.cause == "tool speed" for drop in limit.drops)


def test_a_tcp_line_at_8_mm_per_s_keeps_the_asked_speed(arm):
    plant, frame_E, limits = arm
    # 80 mm across the front of the arm, the tool pressing down.
    points = np.column_stack([np.full(9, 0.35), np.linspace(-0.04, 0.04, 9),
                              np.full(9, 0.15)])
    path = DesiredPath.from_points(points, 0.008, normals=np.tile([0.0, 0.0, 1.0], (9, 1)))
    q0 = SolveStartPositions(plant, frame_E, path, [0.0, 0.0, 0.0],
                             HomePositions("irb120"), TRAVEL_E, APPROACH_E)
    count = int(np.ceil(path.length / 1e-3)) + 1
    sbar = np.linspace(0.0, path.duration, count)
    q = CheckPathReachable(plant, frame_E, path, q0, TRAVEL_E, APPROACH_E,
                           num_samples=count)
    dq_ds, _ = JointPathDerivatives(plant, frame_E, path, sbar, q, TRAVEL_E, APPROACH_E)
    limit = ToppraSpeedLimit(plant, frame_E, sbar * path.speed, q, dq_ds,
                             velocity_limit=limits.velocity,
                             acceleration_limit=limits.acceleration, speed=path.speed,
                             max_acceleration=0.05, max_jerk=1.0)
    assert limit.drops == []
    # The joints allow far more than 8 mm/s on a straight line...
    assert limit.fastest_constant_speed > 10 * path.speed
    # ...and the TCP moves |p'| = 1 along it, up to the spline's and the IK's 1e-4.
    _, v = limit.table()
    np.testing.assert_allclose(v, path.speed, rtol=1e-3)
    assert limit(0.5 * path.length) == pytest.approx(path.speed, rel=1e-3)


@pytest.fixture(scope="module")
def arc_about_joint_1(arm):
    plant, frame_E, limits = arm
    q0 = HomePositions("irb120")
    # The TCP's distance from joint 1's axis: its translational Jacobian column.
    e1 = np.eye(6)[0]
    r = float(np.linalg.norm(_TcpVelocityPerUnit(plant, frame_E, [q0], [e1])[0, 3:]))
    length = 0.2
    s, q, dq = _Line(q0, e1 / r, length, 201)
    return plant, frame_E, limits, r, s, q, dq


def test_arc_about_joint_1_by_hand(arc_about_joint_1):
    plant, frame_E, limits, r, s, q, dq = arc_about_joint_1
    speed = 5.0  # above the joint's 0.8 r q̇1max
    v_joint = MARGIN * r * limits.velocity[0]
    assert v_joint < speed
    limit = ToppraSpeedLimit(plant, frame_E, s, q, dq, velocity_limit=limits.velocity,
                             acceleration_limit=limits.acceleration, speed=speed,
                             max_acceleration=0.5, max_jerk=10.0)
    # The ends free: no ramp, joint 1's speed all along (LP tolerance).
    grid, v = limit.table()
    np.testing.assert_allclose(v, v_joint, rtol=1e-7)
    assert [(drop.cause, drop.s_start, drop.s_end) for drop in limit.drops] == [
        ("joint_1 velocity", 0.0, s[-1])]

    # Toppra from rest to rest: q̈1 = s̈/r ≤ 0.8 q̈1max, so s̈ ≤ A = 0.8 q̈1max r, and
    # v = min(v_joint, √(2 A s), √(2 A (L − s))) (exact in its discretization: each
    # knot's x = ṡ² grows by 2 A Δs).
    path = PiecewisePolynomial.CubicHermite(s, q.T, dq.T)
    A = MARGIN * limits.acceleration[0] * r
    velocity = MARGIN * np.asarray(limits.velocity)
    acceleration = MARGIN * np.asarray(limits.acceleration)
    v_raw, _ = ToppraProfile(path, plant, frame_E, s, velocity=velocity,
                             acceleration=acceleration, speed=speed, start=0.0, end=0.0)
    length = s[-1]
    by_hand = np.minimum(v_joint, np.sqrt(2 * A * np.minimum(s, length - s)))
    np.testing.assert_allclose(v_raw, by_hand, rtol=1e-6, atol=1e-6)
    # The smoothing with the run's a = 0.5 m/s² < A: the acceleration passes make it
    # √(2 a s) at the ends (by hand); the erosion and the mean (T = 2a/j) take at most
    # 3aT/4 = 1.5 a²/j more; never above Toppra's.
    a, j = 0.5, 10.0
    smoothed = SmoothSpeedLimit(s, v_raw, a, j)
    reachable = np.minimum(v_joint, np.sqrt(2 * a * np.minimum(s, length - s)))
    assert np.all(smoothed <= v_raw * (1 + 1e-12))
    assert np.all(smoothed >= reachable - 1.5 * a * a / j - 1e-9)
    # Where the acceleration passes bind, they are what binds.
    assert np.all(smoothed <= reachable * (1 + 1e-9) + 1e-12)


@pytest.fixture(scope="module")
def bump_in_joint_6(arm):
    plant, frame_E, limits = arm
    # A slow line in joint space (every joint's speed bound far above 0.1 m/s, the TCP
    # at 0.05 m per unit s) plus a Gaussian bump A·g(s) in joint 6, g of width w: its
    # |q6''| = A g''(s) is largest, A/w², at the centre, where q6' = 0, so there only
    # q6'' v² ≤ 0.8 q̈6max binds (s̈ no help): v_min = √(0.8 q̈6max w²/A) = 40 mm/s. A
    # constant speed at v_min is feasible everywhere, so Toppra is at least that.
    q0 = HomePositions("irb120")
    d = np.array([0.05, 0.1, 0.1, 0.1, 0.1, 0.0])
    length, centre, w = 0.3, 0.15, 2e-3
    v_min = 0.04
    A = MARGIN * limits.acceleration[5] * w * w / v_min ** 2
    s = np.linspace(0.0, length, 1501)  # 0.2 mm: q'' of the Hermite spline to (h/w)²
    g = np.exp(-0.5 * ((s - centre) / w) ** 2)
    q = q0 + np.outer(s, d)
    q[:, 5] += A * g
    dq = np.tile(d, (len(s), 1))
    dq[:, 5] += -A * g * (s - centre) / w ** 2
    return plant, frame_E, limits, s, q, dq, centre, v_min


def test_a_drop_is_found_located_and_named(bump_in_joint_6):
    plant, frame_E, limits, s, q, dq, centre, v_min = bump_in_joint_6
    limit = ToppraSpeedLimit(plant, frame_E, s, q, dq, velocity_limit=limits.velocity,
                             acceleration_limit=limits.acceleration, speed=0.1,
                             max_acceleration=0.05, max_jerk=1.0)
    (drop,) = limit.drops
    grid, _ = limit.table()
    step = np.diff(grid).max()
    assert abs(drop.s_at_minimum - centre) <= step
    # The spline's q'' to (h/w)² = 1 % at the centre, so v_min to half of it.
    assert drop.v_minimum == pytest.approx(v_min, rel=5e-3)
    assert limit.minimum == pytest.approx(drop.v_minimum)
    assert drop.cause == "joint_6 acceleration"
    assert drop.s_start < centre < drop.s_end
    assert drop.Describe().startswith(f"speed {drop.v_minimum * 1e3:.1f} mm/s (asked 100)")
    assert drop.Describe().endswith(": joint_6 acceleration")
    # Never above Toppra's own profile.
    _, v_raw = limit.raw_table()
    assert np.all(limit.table()[1] <= v_raw * (1 + 1e-12))


def test_the_smoothed_limit_keeps_acceleration_and_jerk(bump_in_joint_6):
    plant, frame_E, limits, s, q, dq, centre, v_min = bump_in_joint_6
    a, j = 0.05, 1.0
    limit = ToppraSpeedLimit(plant, frame_E, s, q, dq, velocity_limit=limits.velocity,
                             acceleration_limit=limits.acceleration, speed=0.1,
                             max_acceleration=a, max_jerk=j)
    grid, v = limit.table()
    _, v_raw = limit.raw_table()
    # Toppra itself brakes with joint 6 far harder than the run's 0.05 m/s².
    t_raw = np.concatenate([[0.0], np.cumsum(2 * np.diff(grid) / (v_raw[:-1] + v_raw[1:]))])
    assert np.max(np.abs(np.diff(v_raw) / np.diff(t_raw))) > 10 * a
    # Along the limit, linear in time between grid points: dv/dt per interval, jerk
    # between neighbouring intervals. The passes run on a time grid 40 times finer
    # than their window and are interpolated back, which leaves a percent.
    t = np.concatenate([[0.0], np.cumsum(2 * np.diff(grid) / (v[:-1] + v[1:]))])
    acceleration = np.diff(v) / np.diff(t)
    jerk = np.diff(acceleration) / (0.5 * (np.diff(t)[:-1] + np.diff(t)[1:]))
    assert np.max(np.abs(acceleration)) <= a * (1 + 1e-2)
    assert np.max(np.abs(jerk)) <= j * (1 + 5e-2)
    # It does slow down for the drop, and keeps its minimum.
    assert limit.minimum == pytest.approx(v_raw.min(), rel=1e-6)


def test_bad_arguments_are_named(arm):
    plant, frame_E, limits = arm
    s, q, dq = _Line(HomePositions("irb120"), np.full(6, 0.1), 0.1, 11)
    kwargs = dict(velocity_limit=limits.velocity, acceleration_limit=limits.acceleration,
                  speed=0.1, max_acceleration=0.05, max_jerk=1.0)
    cases = [
        ((s, q[:, :5], None), {}, "q must be"),
        ((s, q, dq[:-1]), {}, "dq_ds must have"),
        ((s[::-1], q, None), {}, "s must be strictly increasing"),
        ((s, np.where(np.arange(11)[:, None] == 3, np.nan, q), None), {}, r"q\[3, 0\]"),
        ((s, q, None), {"velocity_limit": np.r_[limits.velocity[:5], 0.0]},
         r"velocity_limit\[5\] must be > 0"),
        ((s, q, None), {"acceleration_limit": -np.asarray(limits.acceleration)},
         r"acceleration_limit\[0\] must be > 0"),
        ((s, q, None), {"speed": 0.0}, "speed must be"),
        ((s, q, None), {"max_jerk": np.inf}, "max_jerk must be"),
    ]
    for (s_arg, q_arg, dq_arg), override, message in cases:
        with pytest.raises(ValueError, match=message) as error:
            ToppraSpeedLimit(plant, frame_E, s_arg, q_arg, dq_arg, **{**kwargs, **override})
        assert "\n" not in str(error.value)
