"""PlanRun without a diagram: the start pose, the reach along the path, the limits the
chain plans with, the move's limits, the speed limit and the latency, for both station
kinds; and the station profile the plan takes them from."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform

from drake_pathfollow.models import ArmLimits, MakeRobotPlant
from drake_pathfollow.planning.plan_run import (
    JOINT_LIMIT_SPACING, REACH_CHECK_SAMPLES, PathSpeedLimit, PlanRun)
from drake_pathfollow.control.path_orientation import ToolOrientationOnPath
from drake_pathfollow.planning.start_pose import UnreachableError
from drake_pathfollow.scenario import EgmStation, LoadScenario, ScenarioReplace
from drake_pathfollow.station.profile import StationProfileOf
from drake_pathfollow.systems.joint_move import MOVE_FRACTION

# One blade pass; the hand-written speed caps (speed_planner caps) with the joints'
# speed limit off unless a test is about it: Toppra and the joints' bound solve the IK
# every millimetre.
SHORT = """
path: {source: blade_raster, generator_args: {passes: 1}, speed: 0.01}
controller: {speed_planner: caps, joint_speed_limit: JOINTS, heading: HEADING}
start_offset: [0.0, -0.005, 0.002]
"""


def Short(joints=False, heading="follow", **changes):
    # follow: the reach check alone samples the path sparsely (hold needs it densely,
    # see test_the_held_wrist_plans_the_heading_with_joint_6_still).
    scenario = LoadScenario(data=SHORT.replace("JOINTS", str(joints).lower()).replace(
        "HEADING", heading))
    return ScenarioReplace(scenario, **changes) if changes else scenario


def ToolPose(plan, q) -> RigidTransform:
    context = plan.plant.CreateDefaultContext()
    plan.plant.SetPositions(context, q)
    return plan.frame_E.CalcPoseInWorld(context)


def test_the_start_pose_puts_the_tool_at_the_path_start_plus_the_offset():
    scenario = Short()
    plan = PlanRun(scenario)
    X_WE = ToolPose(plan, plan.q_start)
    p_expected = plan.path.position(0.0) + np.array(scenario.start_offset)
    # SolveToolPose accepts 10 times its tolerances (1e-6 m, 1e-5 rad by default).
    assert np.linalg.norm(X_WE.translation() - p_expected) <= 1e-5
    R_expected = ToolOrientationOnPath(plan.path, 0.0, scenario.controller.travel_axis_E,
                                       scenario.controller.approach_axis_E)
    angle = X_WE.rotation().InvertAndCompose(R_expected).ToAngleAxis().angle()
    assert angle <= 1e-4


def test_the_reach_check_solves_the_path_at_its_samples():
    plan = PlanRun(Short())
    assert plan.q_along_path.shape == (REACH_CHECK_SAMPLES, 6)
    for q, sbar in zip(plan.q_along_path,
                       np.linspace(0.0, plan.path.duration, REACH_CHECK_SAMPLES)):
        # CheckPathReachable solves to 1e-5 m and accepts 10 times that.
        assert np.linalg.norm(ToolPose(plan, q).translation()
                              - plan.path.position(sbar)) <= 1e-4
    unchecked = PlanRun(Short(), check_reachable=False)
    assert unchecked.q_along_path.shape == (0, 6)
    np.testing.assert_array_equal(unchecked.q_start, plan.q_start)


def test_the_held_wrist_plans_the_heading_with_joint_6_still():
    # tool_plane with hold: the approach axis alone is the task; the planner solves the
    # heading along the path with joint 6 at its start angle, every millimetre.
    plan = PlanRun(Short(heading="hold"))
    expected = max(REACH_CHECK_SAMPLES,
                   math.ceil(plan.path.length / JOINT_LIMIT_SPACING) + 1)
    assert plan.q_along_path.shape == (expected, 6)
    np.testing.assert_array_equal(plan.q_along_path[:, 5], plan.q_start[5])
    sbar, heading, rates = plan.heading_table
    assert heading.shape == rates.shape == (expected, 3)
    for k in range(0, expected, 25):
        X_WE = ToolPose(plan, plan.q_along_path[k])
        R = X_WE.rotation().matrix()
        # The table is the solved pose's travel axis, the approach axis on −n (the IK
        # accepts 10 times its 1e-4 rad), the tool on the path (10 × 1e-5 m).
        np.testing.assert_allclose(heading[k], R[:, 1], atol=1e-12)
        # Its rate per s̄ is the heading's along the joint path: a central difference
        # over the joint path's q ± eps·q'(s)·v (its error O(eps²), roundoff 1e-16/eps).
        eps = 1e-6
        step = eps * plan.joint_path.dq_ds[k] * plan.path.speed
        ahead = ToolPose(plan, plan.joint_path.q[k] + step).rotation().matrix()[:, 1]
        behind = ToolPose(plan, plan.joint_path.q[k] - step).rotation().matrix()[:, 1]
        np.testing.assert_allclose(rates[k], (ahead - behind) / (2 * eps), atol=1e-7)
        assert R[:, 2] @ -plan.path.normal(sbar[k]) >= math.cos(1e-3)
        assert np.linalg.norm(X_WE.translation() - plan.path.position(sbar[k])) <= 1e-4


def test_toppra_plans_the_speed_on_the_joint_path_every_millimetre():
    scenario = Short()
    scenario.controller.speed_planner = "toppra"
    plan = PlanRun(scenario)
    expected = max(REACH_CHECK_SAMPLES,
                   math.ceil(plan.path.length / JOINT_LIMIT_SPACING) + 1)
    assert plan.q_along_path.shape == (expected, 6)
    assert isinstance(plan.speed_limit, PathSpeedLimit)
    # One blade pass at 10 mm/s is well within the arm: no drop, and the limit is the
    # asked speed (as a function of s̄, the controllers' argument), to the tolerance of
    # Toppra's LP solves.
    assert plan.speed_limit.drops == []
    for sbar in np.linspace(0.0, plan.path.duration, 9):
        assert plan.speed_limit(sbar) == pytest.approx(plan.path.speed, rel=1e-7)
    assert plan.speed_limit.fastest_constant_speed > plan.path.speed


def test_a_toppra_failure_falls_back_to_the_caps_and_says_so(monkeypatch):
    from drake_pathfollow.control.curvature_speed_limit import CurvatureSpeedLimit
    from drake_pathfollow.planning import plan_run

    def Failing(*args, **kwargs):
        raise RuntimeError("ToppraSpeedLimit: Toppra finds no parameterization")
    monkeypatch.setattr(plan_run, "ToppraSpeedLimit", Failing)
    scenario = Short()
    scenario.controller.speed_planner = "toppra"
    with pytest.warns(UserWarning, match="no parameterization; the hand-written speed "
                                         "caps are used instead"):
        plan = PlanRun(scenario)
    assert isinstance(plan.speed_limit, CurvatureSpeedLimit)


def test_a_held_wrist_out_of_reach_says_the_wrist_could_turn(monkeypatch):
    # Where no pose keeps joint 6 at its start angle but one with the wrist turning
    # exists, the message names the hold and what to change, not the arm's reach.
    from drake_pathfollow.planning import start_pose
    solve = start_pose.SolveToolAxisPose
    calls = {"held": 0}

    def HeldFailsAfterTen(*args, fixed_joint, **kwargs):
        if fixed_joint is not None:
            calls["held"] += 1
            if calls["held"] > 10:
                return None
        return solve(*args, fixed_joint=fixed_joint, **kwargs)
    monkeypatch.setattr(start_pose, "SolveToolAxisPose", HeldFailsAfterTen)
    with pytest.raises(UnreachableError, match=r"with joint 6 held at its start angle .*"
                                               r"\(controller.heading hold\); the arm "
                                               r"reaches it with the wrist turning"):
        PlanRun(Short(heading="hold"))


def test_the_joints_speed_limit_samples_the_path_every_millimetre():
    plan = PlanRun(Short(joints=True))
    expected = max(REACH_CHECK_SAMPLES,
                   math.ceil(plan.path.length / JOINT_LIMIT_SPACING) + 1)
    assert plan.q_along_path.shape == (expected, 6)
    assert plan.speed_limit is not None


def test_an_unreachable_start_fails_in_planning_naming_the_point():
    with pytest.raises(UnreachableError, match="start pose is out of reach: tool at"):
        PlanRun(Short(start_offset=[2.0, 0.0, 0.0]))


def test_the_simulated_station_plans_with_the_model_limits():
    scenario = Short()
    plan = PlanRun(scenario)
    model = ArmLimits(MakeRobotPlant(scenario.robot, scenario.tool))
    for name in ("position_lower", "position_upper", "velocity", "acceleration"):
        np.testing.assert_array_equal(getattr(plan.limits, name), getattr(model, name))
        np.testing.assert_array_equal(getattr(plan.model_limits, name),
                                      getattr(model, name))
    np.testing.assert_array_equal(plan.move_limits.velocity, MOVE_FRACTION * model.velocity)
    np.testing.assert_array_equal(plan.move_limits.acceleration,
                                  MOVE_FRACTION * model.acceleration)
    # The latency: the one-cycle transport delay plus the controller's delay and lag.
    station = scenario.station
    assert plan.latency == pytest.approx(station.delay + station.time_constant
                                         + station.egm_period, abs=1e-15)
    assert plan.period == station.egm_period


def test_the_egm_station_caps_the_joint_speeds_it_plans_with():
    cap = 0.5
    scenario = Short(station=EgmStation(max_joint_speed=cap))
    plan = PlanRun(scenario)
    model = ArmLimits(MakeRobotPlant(scenario.robot, scenario.tool))
    np.testing.assert_array_equal(plan.limits.velocity, np.minimum(model.velocity, cap))
    assert np.any(model.velocity > cap)  # the cap binds on some joint
    np.testing.assert_array_equal(plan.limits.acceleration, model.acceleration)
    np.testing.assert_array_equal(plan.move_limits.velocity,
                                  np.minimum(MOVE_FRACTION * model.velocity, cap))
    # On the robot the chain compensates one cycle: the rest is the robot's own.
    assert plan.latency == scenario.station.egm_period


def test_a_given_latency_is_kept():
    scenario = Short()
    scenario.controller.latency_compensation = 0.018
    assert PlanRun(scenario).latency == 0.018


def test_without_the_curvature_limit_the_speed_is_constant():
    scenario = Short()
    scenario.controller.curvature_speed_limit = False
    assert PlanRun(scenario).speed_limit is None


@pytest.mark.parametrize("station, expected", [
    ("!SimEgmStation {}", dict(joint_speed_cap=math.inf, hold="follow_measurement",
                               max_step_periods=1, bookkeeping_fraction=0.75,
                               robot_driven=False)),
    # Up to the abort (1 s = 250 cycles): the supervisor brakes over the whole gap.
    ("!EgmStation {max_missed_cycles: 7, max_joint_speed: 1.0}",
     dict(joint_speed_cap=1.0, hold="follow_command", max_step_periods=251,
          bookkeeping_fraction=0.55, robot_driven=True)),
])
def test_station_profiles(station, expected):
    profile = StationProfileOf(LoadScenario(data=f"station: {station}"))
    for name, value in expected.items():
        assert getattr(profile, name) == value, name
    assert profile.period == 0.004


# A 3-pass raster with 4 mm U-turns, the tool led and tilted, its heading held: joint 4
# turns the tool through each U-turn, and q'' of the joint path flips sign from knot to
# knot there (found by a new user's tuning, where the plan said "up to 11 mm/s constant"
# and then dropped to 9.7 mm/s, blaming the tool speed).
RASTER_LED = """
path: {source: raster, generator_args: {passes: 3, pass_spacing: 0.008, pass_length: 0.08},
       speed: 0.02}
controller: {travel: tool_plane, heading: hold, lead_angle: 0.1, tilt_angle: 0.05,
             max_acceleration: 0.2, max_jerk: 5.0}
X_WP: {translation: [0.35, -0.06, 0.12], rpy: [0.0, 0.0, 0.0]}
workpiece: none
start_offset: [0.0, 0.008, 0.0]
"""


def test_a_drop_names_what_binds_and_the_fastest_constant_speed_runs_without_one():
    # Asked at 30 mm/s: with q'' taken on both sides of each joint-path sample the
    # raster's fastest constant speed is 9.01 mm/s and its 8.95 mm/s dip at 20 mm/s no
    # longer under 0.99 of it; at 30 the braking dip is 7.9 mm/s.
    plan = PlanRun(LoadScenario(data=RASTER_LED.replace("speed: 0.02", "speed: 0.03")),
                   check_reachable=False)
    toppra = plan.speed_limit.toppra
    constant = toppra.fastest_constant_speed
    # The path is beyond the arm at 20 mm/s somewhere, so there are drops.
    assert constant < plan.path.speed and toppra.drops
    grid, v = toppra.table()
    knots = toppra._knots
    velocity, acceleration = 0.8 * plan.limits.velocity, 0.8 * plan.limits.acceleration
    _, v_raw = toppra.raw_table()
    u = np.diff(v_raw ** 2) / (2 * np.diff(grid))
    for drop in toppra.drops:
        # s is the TCP's arc length, so the tool's speed is ṡ: it cannot bind below the
        # asked speed (it was named where nothing bound).
        assert not drop.cause.startswith("tool speed")
        named = drop.cause.split(",")[0]
        joint, kind = named.split(" ", 1)
        assert kind in ("velocity", "acceleration"), drop.cause
        j = int(joint.split("_")[1]) - 1
        # The named joint reaches its (margin's) limit somewhere in the drop's stretch.
        inside = np.flatnonzero((grid >= drop.s_start) & (grid <= drop.s_end))
        if kind == "velocity":
            use = np.abs(knots.dq[inside, j]) * v_raw[inside] / velocity[j]
        else:
            use = np.array([max(abs(knots.d2q[i, j] * v_raw[i] ** 2 + knots.dq[i, j] * u[k])
                                for k in (i - 1, i) if 0 <= k < len(u))
                            for i in inside]) / acceleration[j]
        assert use.max() >= 0.98, (drop.Describe(), use.max())
        # A drop below the fastest constant speed is braking from the asked speed...
        assert (drop.v_minimum < 0.99 * constant) == ("braking" in drop.cause), drop.Describe()
    assert any("braking" in drop.cause for drop in toppra.drops)
    # ... which a run asked at the fastest constant speed does not do: no drop at all.
    at_constant = LoadScenario(data=RASTER_LED.replace("speed: 0.02", f"speed: {constant!r}"))
    toppra = PlanRun(at_constant, check_reachable=False).speed_limit.toppra
    assert toppra.drops == []


def test_each_u_turn_is_its_own_drop_however_fast_the_asked_speed():
    # A 4-pass 2 mm raster asked at 200 mm/s: the limit is below the asked speed from
    # the first U-turn to the last, with its three dips in the turns. They were one drop,
    # where and why said for one of them.
    raster = LoadScenario(data="""
path: {source: raster, generator_args: {passes: 4, pass_spacing: 0.002, pass_length: 0.04},
       speed: 0.2}
controller: {max_acceleration: 1.0, max_jerk: 20.0, max_angular_speed: 7.0}
X_WP: {translation: [0.35, -0.06, 0.12], rpy: [0.0, 0.0, 0.0]}
workpiece: none
""")
    plan = PlanRun(raster, check_reachable=False)
    drops = plan.speed_limit.drops
    # The U-turns' middles: each pass, then half a 2 mm semicircle (π mm).
    turn = 0.04 + np.pi * 1e-3 / 2
    middles = [turn + k * (0.04 + np.pi * 1e-3) for k in range(3)]
    assert len(drops) == 3, [d.Describe() for d in drops]
    for drop, middle in zip(drops, middles):
        assert drop.s_start < middle < drop.s_end
        assert drop.s_at_minimum == pytest.approx(middle, abs=3e-3)
    assert all(a.s_end <= b.s_start for a, b in zip(drops, drops[1:]))


def test_the_cap_names_the_nearest_drop_for_a_peak_between_two():
    # Two dips of one stretch below the asked speed are two drops with a gap between:
    # a peak in the gap was in neither, and the cap line fell back to "the joints".
    import types

    from drake_pathfollow.planning.toppra_speed import SpeedDrop

    drops = [SpeedDrop(0.010, 0.020, 0.015, 0.005, "tool angular speed", 0.04),
             SpeedDrop(0.0205, 0.030, 0.025, 0.006, "joint_4 acceleration", 0.04)]
    limit = PathSpeedLimit(types.SimpleNamespace(drops=drops), 0.04)
    assert limit.DropAt(0.0202 / 0.04) is None
    assert limit.NearestDrop(0.0204 / 0.04) is drops[1]
    assert limit.NearestDrop(0.0201 / 0.04) is drops[0]
    assert limit.NearestDrop(0.012 / 0.04) is drops[0]
    assert PathSpeedLimit(types.SimpleNamespace(drops=[]), 0.04).NearestDrop(0.5) is None


# A 30 mm pass on the IRB 120 (as tests/test_push_disturbance.py's).
_PASS = ("workpiece: none, X_WP: {translation: [0.35, -0.06, 0.12]}, "
         "path: {source: raster, generator_args: {passes: 1, pass_length: 0.03}, "
         "speed: %s}")


def _SpeedWarnings(speed):
    import warnings

    from drake_pathfollow.planning.plan_run import PlanRun

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        PlanRun(LoadScenario(data="{%s}" % (_PASS % speed)))
    return [str(w.message) for w in caught if "path.speed (--speed)" in str(w.message)]


def test_a_speed_in_mm_per_s_taken_as_m_per_s_is_warned():
    # --speed 10 (meant as 10 mm/s) ran the path at 10 m/s, capped, with exit 0 and no
    # word of the unit.
    (line,) = _SpeedWarnings(10)
    assert line.startswith("<scenario text>: path.speed (--speed) 10 m/s is ")
    assert "times what the run can reach" in line
    assert line.endswith("is it in mm/s? (10 mm/s is 0.01 m/s: --speed 0.01)")


@pytest.mark.parametrize("speed", [0.01, 0.1])
def test_a_speed_the_run_can_come_near_is_not_warned(speed):
    assert _SpeedWarnings(speed) == []
