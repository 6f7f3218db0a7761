"""The follow and reverse headings in the speed plan (README, "Travel modes"): where the
heading's target turns faster than max_heading_rate allows at the asked speed, the plan
slows the path to the speed at which it does not (a drop with cause "heading rate"), and
the heading the planner carries along the path (the controller's filter) stays on its
target instead of lagging it by up to 180°; a heading_gain far above the planner's grid
step leaves the plan to Toppra.

Travel QA item 5: on a spiral at 20 mm/s the follow heading pointed backwards (heading
error 3.142 rad), on the blade with a 10° lead at 50 mm/s it was up to 2.6 rad behind, and
the plan said nothing. Item 6: heading_gain 60 on an s-curve of 3 mm bends made Toppra
find no parameterization (the planner's Euler step of the filter, k·dt = 1.5, overshot at
every grid point) and the run fell back to the hand-written caps."""

import math
import warnings

import numpy as np

from drake_pathfollow.control.path_orientation import ToolOrientationsAlongPath
from drake_pathfollow.control.travel import (
    HeadingTarget, SignedAngleAbout, TravelSettings)
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.planning.plan_run import PlanRun
from drake_pathfollow.scenario import LoadScenario

TRAVEL_E, APPROACH_E = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
# The bends' radius, m, and the speed asked, m/s: the tangent turns at v/R = 6.7 rad/s.
RADIUS = 3e-3
SPEED = 0.02
# The speed plan lets the heading's target turn at this fraction of max_heading_rate
# (path_orientation.HEADING_RATE_MARGIN: the rest is the filter's to catch up with).
MARGIN = 0.8

SCENARIO = """
robot: irb120
workpiece: none
path: {{source: raster, generator_args: {{passes: 2, pass_spacing: 0.006,
        pass_length: 0.01}}, speed: {speed}}}
controller: {{travel: tool_plane, heading: {heading}, max_heading_rate: {rate},
             max_heading_acceleration: {acceleration}, heading_gain: {gain}}}
station: !SimEgmStation {{}}
"""

# The QA's cases/scurve_3_f_v20_hg60.yaml.
ZIGZAG = """
robot: irb120
tool: sanding_tool
workpiece: none
path: {{source: file, file: {file}, speed: 0.02}}
controller: {{travel: tool_plane, heading: follow, max_heading_rate: 5.0,
             max_heading_acceleration: 50.0, heading_gain: 60}}
station: !SimEgmStation {{}}
"""


def _SCurve(speed=SPEED) -> DesiredPath:
    """The QA's s-curve in small: 5 mm along +x, four semicircles of radius RADIUS
    bulging to +x and −x in turn (the tangent turning left, right, left, right), 5 mm on
    along +x, in the plane z = 0.12 m in front of the IRB 120 (points every 0.1 mm)."""
    x, y, z = 0.33, -0.07, 0.12
    points = [np.column_stack([np.linspace(x - 5e-3, x, 51)[:-1], np.full(50, y),
                               np.full(50, z)])]
    angles = np.linspace(-math.pi / 2, math.pi / 2, 95)[:-1]
    for k in range(4):
        bulge = 1.0 if k % 2 == 0 else -1.0
        centre = y + (2 * k + 1) * RADIUS
        points.append(np.column_stack([x + bulge * RADIUS * np.cos(angles),
                                       centre + RADIUS * np.sin(angles),
                                       np.full_like(angles, z)]))
    end = y + 8 * RADIUS
    points.append(np.column_stack([np.linspace(x, x + 5e-3, 51), np.full(51, end),
                                   np.full(51, z)]))
    return DesiredPath.from_points(np.vstack(points), speed)


def _PlannedLag(path, travel, count=4000) -> np.ndarray:
    """The planned heading's signed angle from its target (the tangent within the tool's
    plane) at ``count`` points along the path, rad."""
    sbar = np.linspace(0.0, path.duration, count)
    rotations = ToolOrientationsAlongPath(path, sbar, TRAVEL_E, APPROACH_E, travel)
    lags = []
    for s, R in zip(sbar, rotations):
        b = R.matrix() @ APPROACH_E
        a = R.matrix() @ TRAVEL_E
        lags.append(SignedAngleAbout(b, a, HeadingTarget(path.velocity(s), b)))
    return np.array(lags)


def test_the_planned_follow_heading_stays_on_a_tangent_turning_faster_than_its_rate():
    # At 20 mm/s the 3 mm bends turn the tangent at 6.7 rad/s, the heading at most
    # 0.5 rad/s: carried at the asked speed it fell behind by up to π.
    travel = TravelSettings(heading="follow")
    lags = _PlannedLag(_SCurve(), travel)
    # At the speed the plan allows, the target turns at MARGIN·max_heading_rate; where a
    # bend starts its rate steps from 0 to that, which the filter's rate reaches at
    # max_heading_acceleration, falling behind by (MARGIN·ω)²/(2α) = 0.04 rad; where
    # the bend reverses it steps by twice that rate: 4·0.04 rad. Then it catches up.
    step = MARGIN * travel.max_heading_rate
    bound = (2 * step) ** 2 / (2 * travel.max_heading_acceleration)
    assert np.max(np.abs(lags)) <= bound


def test_the_speed_plan_slows_a_follow_turn_to_the_heading_rate_and_says_so():
    scenario = LoadScenario(data=SCENARIO.format(speed=SPEED, heading="follow", rate=0.5,
                                                 acceleration=2.0, gain=2.0))
    path = _SCurve()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no fallback to the caps, no lag warning
        plan = PlanRun(scenario, path=path)
    limit = plan.speed_limit
    heading_drops = [d for d in limit.drops if "heading rate" in d.cause]
    assert heading_drops, [d.Describe() for d in limit.drops]
    # In a bend the target turns at v/R: the plan holds v to MARGIN·ω·R (1.2 mm/s), no
    # higher (1 % for the path's polygon of points 0.1 mm apart against the circle).
    cap = MARGIN * 0.5 * RADIUS
    for drop in heading_drops:
        assert drop.v_minimum <= cap * 1.01
    s_bend = np.linspace(0.0, path.duration, 2000)
    in_bends = [s for s in s_bend
                if 6e-3 <= s * SPEED <= path.length - 6e-3]
    assert max(limit(s) for s in in_bends) <= cap * 1.01 + 1e-9
    # The plan says how far the heading lags: within the bound of the test above.
    lag, _ = plan.heading_lag
    assert lag <= (2 * cap / RADIUS) ** 2 / (2 * 2.0)

    # The line of a U-turn between passes closer than reverse_window stays along the
    # passes (PathLine): reverse is not slowed there, and its heading does not lag.
    scenario = LoadScenario(data=SCENARIO.format(speed=SPEED, heading="reverse",
                                                 rate=0.5, acceleration=2.0, gain=2.0))
    plan = PlanRun(scenario)
    assert not [d for d in plan.speed_limit.drops if "heading rate" in d.cause]
    lag, _ = plan.heading_lag
    # The line's turn through the U-turn at the asked speed, fed forward: ~1e-3 rad.
    assert lag <= 0.01


def _ZigzagPoints() -> np.ndarray:
    """The QA's scurve_3.csv: 30 mm legs joined by four 90° bends of radius RADIUS
    turning left and right in turn, centred on (0.35, −0.06, 0.12) m (points every
    0.5 mm on the legs, 0.125 mm on the bends), (n, 3) m."""
    def Line(a, b, ds=5e-4):
        return np.linspace(a, b, max(2, int(np.ceil(np.linalg.norm(b - a) / ds)) + 1))

    parts = [Line(np.zeros(2), np.array([0.03, 0.0]))]
    p, heading, sign = np.array([0.03, 0.0]), 0.0, 1.0
    for _ in range(4):
        centre = p + RADIUS * np.array([-math.sin(heading), math.cos(heading)]) * sign
        a0 = heading - sign * math.pi / 2
        angles = np.linspace(a0, a0 + sign * math.pi / 2,
                             int(np.ceil(math.pi / 2 * RADIUS / 1.25e-4)) + 1)
        arc = centre + RADIUS * np.column_stack([np.cos(angles), np.sin(angles)])
        parts.append(arc[1:])
        heading += sign * math.pi / 2
        p = arc[-1]
        q = p + 0.03 * np.array([math.cos(heading), math.sin(heading)])
        parts.append(Line(p, q)[1:])
        p, sign = q, -sign
    xy = np.vstack(parts)
    xy -= (xy.min(axis=0) + xy.max(axis=0)) / 2
    return np.column_stack([0.35 + xy[:, 0], -0.06 + xy[:, 1], np.full(len(xy), 0.12)])


def test_a_high_heading_gain_leaves_the_speed_plan_to_toppra(tmp_path):
    # heading_gain 60 against the planner's 0.5 mm grid at 20 mm/s (25 ms a step,
    # k·dt = 1.5): the Euler step of the filter overshot its target at every grid
    # point, and Toppra found no parameterization of that zig-zag down to a 0.014 mm
    # grid. Run with the exact gain of sub-steps it converges without overshoot.
    csv = tmp_path / "zigzag.csv"
    np.savetxt(csv, _ZigzagPoints(), delimiter=",", header="x,y,z", comments="",
               fmt="%.9f")
    scenario = LoadScenario(data=ZIGZAG.format(file=csv))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "…the hand-written speed caps are used instead"
        plan = PlanRun(scenario)
    assert hasattr(plan.speed_limit, "toppra")
    # …and it follows its target (the heading's lag is what the plan lowers the speed
    # for: path_orientation.HEADING_LAG_TOLERANCE, 0.05 rad).
    assert plan.heading_lag[0] <= 0.05
