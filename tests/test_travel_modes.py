"""The travel modes and heading policies (controller.travel, controller.heading; README,
"Travel modes"): the geometry of each by hand, and each in closed loop on a raster whose
4 mm U-turns reverse the path's direction, with the tool's heading and joint 6 measured
from the log."""

import dataclasses
import math

import numpy as np
import pytest

from drake_pathfollow.control.travel import (
    AlignmentRate, DesiredApproachAxisInPlane, DirectionTable, HeadingRate, PathLine,
    ReverseSign, TravelSettings)
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.path.simple_paths import raster
from drake_pathfollow.runs.simulate import SimulateScenario
from drake_pathfollow.planning.plan_run import PlanRun
from drake_pathfollow.scenario import LoadScenario, ScenarioReplace

# Three 60 mm passes 4 mm apart (U-turns of 2 mm radius) on a plane, in front of the
# IRB 120; the tool starts on the path.
RASTER = """
robot: irb120
workpiece: none
X_WP: {translation: [0.35, -0.06, 0.12]}
path:
  source: raster
  generator_args: {passes: 3, pass_spacing: 0.004, pass_length: 0.06}
  speed: SPEED
controller: {travel: TRAVEL, heading: HEADING, max_heading_rate: 1.2,
             max_heading_acceleration: 4.0, lead_angle: LEAD}
station: !SimEgmStation {}
"""


def RunRaster(travel, heading, *, speed=0.02, lead=0.0):
    scenario = LoadScenario(data=RASTER.replace("TRAVEL", travel).replace(
        "HEADING", heading).replace("SPEED", str(speed)).replace("LEAD", str(lead)))
    return SimulateScenario(scenario)


def Passes(result):
    """Sample masks of the middle half of each of the three passes (by the foot point's
    arc length), the logged unit tangent at the foot point, travel and approach axes."""
    log, path = result.log, result.built.path
    s = np.asarray(log.sbar_c) * path.speed
    # Each pass is 60 mm, each U-turn π·2 mm.
    pass_start = [k * (0.06 + math.pi * 0.002) for k in range(3)]
    masks = [(s > start + 0.015) & (s < start + 0.045) for start in pass_start]
    tangent = path.velocity(np.asarray(log.sbar_c))
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    R = np.asarray(log.R_WE)
    return masks, tangent, R[:, :, 1], R[:, :, 2]


def SpinAboutApproachAxis(log) -> np.ndarray:
    """The measured tool's angular velocity about its approach axis +Z_E, rad/s, from
    consecutive logged rotations."""
    R = np.asarray(log.R_WE)
    dt = np.diff(np.asarray(log.t))
    # R_k^T R_{k+1} ≈ I + [ω_E]× dt for the small steps of a 4 ms tick.
    relative = np.einsum("kji,kjl->kil", R[:-1], R[1:])
    return (relative[:, 1, 0] - relative[:, 0, 1]) / 2 / dt


def JointSixRange(log) -> float:
    q6 = np.asarray(log.q)[:, 5]
    return float(np.degrees(q6.max() - q6.min()))


# --- geometry by hand -------------------------------------------------------------------

def test_the_lead_and_tilt_angles_tip_the_tool_in_the_path_frame():
    # Path along +X, normal +Z: x = X, z = Z, y = z × x = +Y.
    dP, n = np.array([0.02, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    lead, tilt = math.radians(10), math.radians(15)
    # The tool's axis (away from the surface) is −b_d.
    np.testing.assert_allclose(-DesiredApproachAxisInPlane(dP, n, 0.0, 0.0), [0, 0, 1])
    np.testing.assert_allclose(-DesiredApproachAxisInPlane(dP, n, lead, 0.0),
                               [math.sin(lead), 0.0, math.cos(lead)], atol=1e-15)
    np.testing.assert_allclose(-DesiredApproachAxisInPlane(dP, n, 0.0, tilt),
                               [0.0, -math.sin(tilt), math.cos(tilt)], atol=1e-15)
    both = -DesiredApproachAxisInPlane(dP, n, lead, tilt)
    np.testing.assert_allclose(both, [math.cos(tilt) * math.sin(lead), -math.sin(tilt),
                                      math.cos(tilt) * math.cos(lead)], atol=1e-15)
    assert np.linalg.norm(both) == pytest.approx(1.0, abs=1e-15)


def test_the_alignment_rate_turns_about_the_shortest_axis():
    b, target = np.array([0.0, 0.0, 1.0]), np.array([math.sin(0.3), 0.0, math.cos(0.3)])
    # Turning +Z onto the target is a rotation of 0.3 rad about +Y.
    np.testing.assert_allclose(AlignmentRate(b, target, 5.0), [0.0, 1.5, 0.0], atol=1e-14)
    np.testing.assert_array_equal(AlignmentRate(b, b, 5.0), np.zeros(3))


def test_reverse_switches_only_beyond_ninety_degrees_plus_the_hysteresis():
    a = np.array([1.0, 0.0, 0.0])
    hysteresis = math.radians(20)

    def At(degrees):
        return np.array([math.cos(math.radians(degrees)), math.sin(math.radians(degrees)),
                         0.0])
    # 100° is past 90° but within the hysteresis: keep; 115° is beyond 110°: switch.
    assert ReverseSign(a, At(100), 1.0, hysteresis) == 1.0
    assert ReverseSign(a, At(115), 1.0, hysteresis) == -1.0
    # With the sign already reversed, −target is what the heading is measured against.
    assert ReverseSign(a, At(80), -1.0, hysteresis) == -1.0
    assert ReverseSign(a, At(65), -1.0, hysteresis) == 1.0


def test_the_heading_rate_is_rate_and_acceleration_limited():
    settings = TravelSettings(heading="follow", heading_gain=2.0, max_heading_rate=0.5,
                              max_heading_acceleration=2.0)
    # 2·1 rad error + 0.1 feed-forward, capped at 0.5 rad/s, then by 2 rad/s² · 4 ms
    # from the previous 0.49.
    assert HeadingRate(1.0, 0.1, 0.49, settings, 0.004) == pytest.approx(0.498)
    assert HeadingRate(1.0, 0.1, 0.5, settings, 0.004) == pytest.approx(0.5)
    assert HeadingRate(-0.01, 0.0, 0.0, settings, 0.004) == pytest.approx(-0.008)
    assert HeadingRate(-0.001, 0.0, 0.0, settings, 0.004) == pytest.approx(-0.002)


def test_the_path_line_stays_along_the_passes_through_a_u_turn():
    points, normals = raster(passes=3, pass_spacing=0.004, pass_length=0.06)
    path = DesiredPath.from_points(points, speed=0.02, normals=normals)
    line = PathLine(path, window=0.03)
    s = np.linspace(0.0, path.duration, 400)
    # Everywhere, U-turn apexes included, the line is along ±X (a U-turn of 2 mm radius
    # is 6.3 mm of path against 2·(30 − 3.1) mm of pass in the window).
    worst = max(math.degrees(math.acos(min(abs(line(x)[0]), 1.0))) for x in s)
    assert worst <= 5.0
    # The tangent itself turns through 180° there.
    tangent = path.velocity(s)
    assert np.min(tangent[:, 0] / np.linalg.norm(tangent, axis=1)) < -0.99


def test_the_path_line_of_a_circle_is_its_tangent():
    # Averaged symmetrically about s̄ on a circle, the tangent's line tensor has the
    # tangent at s̄ for its dominant axis.
    angle = np.linspace(0.0, 2 * math.pi, 400)
    points = 0.1 * np.column_stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)])
    path = DesiredPath.from_points(points, speed=0.02)
    line = PathLine(path, window=0.03)
    for sbar in np.linspace(0.2 * path.duration, 0.8 * path.duration, 7):
        t = path.velocity(sbar) / np.linalg.norm(path.velocity(sbar))
        assert abs(line(sbar) @ t) >= math.cos(1e-3)


def test_the_direction_table_interpolates_between_its_rows_and_clamps_at_its_ends():
    # Rows at uneven s̄ (the table's bisection route) and at even s̄ (its index route):
    # between rows k and k+1 at fraction f the vector is unit((1 − f) v_k + f v_k+1).
    vectors = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    for sbar in ([0.0, 0.1, 0.4], [0.0, 0.2, 0.4]):
        table = DirectionTable(sbar, vectors)
        for s, expected in ((-1.0, [1, 0, 0]), (0.0, [1, 0, 0]), (sbar[1], [0, 1, 0]),
                            (0.4, [0, 0, 1]), (5.0, [0, 0, 1])):
            np.testing.assert_allclose(table(s), expected, atol=1e-15)
        s = sbar[1] + 0.25 * (sbar[2] - sbar[1])
        np.testing.assert_allclose(table(s), np.array([0.0, 0.75, 0.25]) / math.hypot(
            0.75, 0.25), atol=1e-15)
        np.testing.assert_array_equal(table(s), table.OnFloats(s))


def test_the_direction_table_with_rates_is_the_hermite_spline_of_its_rows():
    # A unit vector turning at w about Z, v(s̄) = (cos w s̄, sin w s̄, 0), rows at uneven
    # s̄ with their exact rates. Each component's cubic Hermite spline is within
    # h⁴ max|v⁽⁴⁾| / 384 = h⁴ w⁴ / 384 of v on an interval of length h; renormalising
    # the result at most doubles that (the renormalised linear table is off by 5e-5).
    w = 3.0
    sbar = np.cumsum([0.0, 0.05, 0.02, 0.05, 0.035, 0.05, 0.01, 0.04])
    vectors = np.column_stack([np.cos(w * sbar), np.sin(w * sbar), np.zeros_like(sbar)])
    rates = w * np.column_stack([-np.sin(w * sbar), np.cos(w * sbar), np.zeros_like(sbar)])
    table = DirectionTable(sbar, vectors, rates)
    for k in range(len(sbar) - 1):
        h = sbar[k + 1] - sbar[k]
        for s in np.linspace(sbar[k], sbar[k + 1], 9):
            exact = [math.cos(w * s), math.sin(w * s), 0.0]
            assert np.linalg.norm(table(s) - exact) <= 2 * h ** 4 * w ** 4 / 384 + 1e-15
    # The ends clamp.
    np.testing.assert_allclose(table(-1.0), vectors[0], atol=1e-15)
    np.testing.assert_allclose(table(9.0), vectors[-1], atol=1e-15)
    # Its rate is continuous across a row and is the row's rate there: one-sided
    # differences over eps agree with it to eps·max|v''|/2 = eps w² / 2 (the linear
    # table's differ by 0.006-0.011 at these rows).
    eps = 1e-7
    for k in range(1, len(sbar) - 1):
        after = (table(sbar[k] + eps) - table(sbar[k])) / eps
        before = (table(sbar[k]) - table(sbar[k] - eps)) / eps
        for one_sided in (after, before):
            np.testing.assert_allclose(one_sided, rates[k], atol=eps * w ** 2 / 2 + 1e-7)
    with pytest.raises(ValueError, match="rates must be finite and of the vectors' shape"):
        DirectionTable(sbar, vectors, rates[:-1])


# --- closed loop on the raster ----------------------------------------------------------

@pytest.fixture(scope="module")
def raster_runs():
    return {(travel, heading): RunRaster(travel, heading)
            for travel, heading in (("tool_axis", "hold"), ("tool_plane", "hold"),
                                    ("tool_plane", "follow"), ("tool_plane", "reverse"))}


@pytest.mark.parametrize("mode", [("tool_axis", "hold"), ("tool_plane", "hold"),
                                  ("tool_plane", "follow"), ("tool_plane", "reverse")])
def test_every_mode_follows_the_raster_to_the_contract(raster_runs, mode):
    m = raster_runs[mode].metrics
    assert m["path_completed"], m["reasons"]
    # DESIGN.md §6's contract (tests/test_closed_loop.py).
    assert m["cross_track_rms_m"] <= 0.1e-3, mode
    assert m["tracking_cross_track_max_m"] <= 0.3e-3, mode
    assert m["limit_events"] == 0, mode


def AssertMiddlePassBackwards(result):
    """The travel axis along the tangent on the outer passes, against it on the middle
    one (the tool did not turn round at the U-turns). Returns the travel axes a_W."""
    masks, tangent, a, _ = Passes(result)
    dots = [np.einsum("ij,ij->i", a[mask], tangent[mask]) for mask in masks]
    assert np.min(dots[0]) >= 0.99 and np.min(dots[2]) >= 0.99
    assert np.max(dots[1]) <= -0.99
    return a


def test_tool_axis_turns_the_tool_round_at_every_u_turn(raster_runs):
    # eq. 12 literally: the travel axis is on the tangent, so the tool (and with it
    # joint 6) turns by 180° at each U-turn.
    result = raster_runs[("tool_axis", "hold")]
    masks, tangent, a, _ = Passes(result)
    for mask in masks:
        assert np.min(np.einsum("ij,ij->i", a[mask], tangent[mask])) >= math.cos(0.05)
    assert JointSixRange(result.log) >= 170.0


def test_hold_keeps_the_heading_and_joint_6_still(raster_runs):
    # The planner solved the heading with joint 6 at its start angle; the controller
    # steers onto it, so the tool travels along −Y_E on the middle pass.
    result = raster_runs[("tool_plane", "hold")]
    AssertMiddlePassBackwards(result)
    # Joint 6 moves only by the heading loop's error about its plan (rate-limited at
    # max_heading_rate, the logged direction error stays under 0.01 rad).
    assert np.nanmax(np.abs(np.asarray(result.log.errors)[:, 4])) <= 0.01
    assert JointSixRange(result.log) <= 2.0


def test_follow_turns_the_heading_onto_the_tangent_within_its_rate(raster_runs):
    result = raster_runs[("tool_plane", "follow")]
    masks, tangent, a, _ = Passes(result)
    # The heading turns 180° at 1.2 rad/s (2.6 s + 0.3 s of ramp of the rate at
    # 4 rad/s²) from each U-turn's start: 3.2 s later, at 1 mm before the pass's end, it
    # is back on the tangent.
    s = np.asarray(result.log.sbar_c) * result.built.path.speed
    for k in range(3):
        end = k * (0.06 + math.pi * 0.002) + 0.059
        i = int(np.argmin(np.abs(s - end)))
        assert a[i] @ tangent[i] >= math.cos(math.radians(5)), k
    # Never faster than max_heading_rate (1.2 rad/s) about the approach axis: the
    # plane asks no other turn; 2 % for the differences of the measured rotation.
    assert np.max(np.abs(SpinAboutApproachAxis(result.log))) <= 1.2 * 1.02
    assert JointSixRange(result.log) >= 150.0


def test_reverse_travels_the_middle_pass_backwards_without_turning_round(raster_runs):
    # The paper's Fig. 5: on the middle pass the tool travels along −Y_E.
    result = raster_runs[("tool_plane", "reverse")]
    a = AssertMiddlePassBackwards(result)
    # Through the U-turns the path's line stays within 5° of ±X
    # (test_the_path_line_stays_along_the_passes_through_a_u_turn): so does the heading,
    # and joint 6 moves by no more.
    yaw = np.degrees(np.arctan2(a[:, 1], a[:, 0]))
    assert np.max(np.abs(yaw - yaw[0])) <= 10.0
    assert JointSixRange(result.log) <= 10.0


def test_the_lead_angle_tips_the_tool_towards_the_travel_direction():
    lead = 0.17
    result = RunRaster("tool_plane", "reverse", lead=lead)
    assert result.metrics["path_completed"], result.metrics["reasons"]
    masks, tangent, _, b = Passes(result)
    normal = np.array([0.0, 0.0, 1.0])
    for mask in masks:
        tool_axis = -b[mask]
        # The angle from the normal is the lead, and it leans along the travel (on the
        # middle pass, the other way in the world): within the approach loop's steady
        # error, a tenth of a degree.
        angle = np.arccos(np.clip(tool_axis @ normal, -1.0, 1.0))
        np.testing.assert_allclose(angle, lead, atol=2e-3)
        lean = np.einsum("ij,ij->i", tool_axis, tangent[mask])
        np.testing.assert_allclose(lean, math.sin(lead), atol=2e-3)


def test_tool_axis_refuses_a_lead_angle():
    with pytest.raises(ValueError, match="lead_angle needs controller.travel tool_plane"):
        LoadScenario(data=RASTER.replace("TRAVEL", "tool_axis").replace(
            "HEADING", "hold").replace("SPEED", "0.02").replace("LEAD", "0.1"))


# --- the latency lead in tool_plane -----------------------------------------------------

CIRCLE = """
robot: irb120
workpiece: none
X_WP: {translation: [0.35, -0.06, 0.12]}
path:
  source: helix
  generator_args: {radius: 0.02, pitch: 0.0001, turns: 0.9}
  use_normals: false
  speed: 0.05
controller: {beta_s: -4.0, latency_compensation: LATENCY, max_acceleration: 1.0,
             max_jerk: 20.0}
station: !SimEgmStation {}
"""


def test_the_latency_lead_keeps_the_tool_on_a_circle_at_50_mm_s():
    # Translating along the measured tangent, a command executed L after the
    # measurement heads off by Ω L (Ω = v / R), a sideways velocity v² L / R that the
    # converging path balances at e = v² L / (R |β_s|): 0.56 mm here with the station's
    # L = 18 ms (8 ms delay + 6 ms lag + the 4 ms cycle). With the lead (the tangent
    # where the foot point will be when the twist acts, L − T/2 on average over the
    # tick it is held) only the lag's second-order share is left: (Ωτ)³/3 of the turn.
    v, R, beta, L = 0.05, 0.02, 4.0, 0.018
    predicted = v * v * L / (R * beta)
    errors = {}
    for latency in (0.0, -1.0):
        result = SimulateScenario(LoadScenario(data=CIRCLE.replace("LATENCY", str(latency))))
        m = result.metrics
        assert m["path_completed"], m["reasons"]
        errors[latency] = m["tracking_cross_track_rms_m"]
    assert errors[0.0] == pytest.approx(predicted, rel=0.3)
    assert errors[-1.0] <= 0.1 * predicted


def test_the_saddle_bends_keep_their_speed_in_the_defaults():
    # Two 4.5 mm bends over a saddle at 10 mm/s (models/scenarios/saddle_bends.yaml): a
    # tool that need not yaw with the path keeps v through them (tool_axis: the wrist
    # yaws at v/r = 2.2 rad/s there and the speed plan drops to 3.8 mm/s).
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "saddle_bends.yaml")
    m = SimulateScenario(scenario).metrics
    v = m["speed_target_mps"]
    assert m["path_completed"], m["reasons"]
    assert m["speed_drops"] == []
    assert abs(m["speed_mean_mps"] - v) <= 0.01 * v
    assert m["speed_std_mps"] <= 0.01 * v
    axis = ScenarioReplace(scenario, controller=dataclasses.replace(
        scenario.controller, travel="tool_axis"))
    assert PlanRun(axis).speed_limit.minimum <= 0.5 * v
