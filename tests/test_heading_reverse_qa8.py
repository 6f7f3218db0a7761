"""The reverse heading on paths whose tangent has no dominant line (travel QA 8): a 90°
zigzag, a spiral, rectangles, an s-curve and the helix scenario, at the planner
(path_orientation, PathLine) and one closed-loop run.

Before: PathLine took the main eigenvector of the tangent tensor averaged over ±30 mm
whatever its eigenvalues, so where they were nearly equal (a 90° zigzag, a spiral, a
rectangle's corner) the line swung as the window slid; the start heading was the first
tangent, not the line; and at a rectangle's 90° corners the line kept turning the same
way round. At 50 mm/s the zigzag's plan said 0.093 mm/s and the run took 23.7 s for a
1.8 s path, J6 swinging ±30° on every leg (hold: 49.9 mm/s, J6 0.2°)."""

import math

import numpy as np
import pytest

from drake_pathfollow.control.path_orientation import (
    HeadingSpeedCap,
    ToolOrientationsAlongPath,
)
from drake_pathfollow.control.travel import (
    HeadingTarget,
    PathLine,
    SignedAngleAbout,
    TravelSettings,
)
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.runs.simulate import SimulateScenario
from drake_pathfollow.scenario import LoadScenario

TRAVEL_E, APPROACH_E = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
SPEED = 0.05
CENTRE = np.array([0.38, 0.0, 0.15])  # in front of the IRB 120, as the QA's paths
REVERSE = TravelSettings(heading="reverse")


def _Planar(pieces, start=(0.0, 0.0), heading=0.0, ds=5e-4) -> np.ndarray:
    """A plane curve of pieces ("L", length) and ("A", radius, signed angle), (n, 2) m."""
    p, h = np.array(start, dtype=float), heading
    points = [p.copy()]
    for piece in pieces:
        if piece[0] == "L":
            n = max(2, math.ceil(piece[1] / ds))
            for k in range(1, n + 1):
                points.append(p + k / n * piece[1] * np.array([math.cos(h), math.sin(h)]))
        else:
            radius, angle = piece[1], piece[2]
            sign = math.copysign(1.0, angle)
            centre = p + radius * sign * np.array([-math.sin(h), math.cos(h)])
            n = max(2, math.ceil(radius * abs(angle) / ds))
            for k in range(1, n + 1):
                hk = h + angle * k / n
                points.append(centre - radius * sign * np.array([-math.sin(hk),
                                                                 math.cos(hk)]))
            h += angle
        p = points[-1].copy()
    return np.array(points)


def _Path(xy, speed=SPEED) -> DesiredPath:
    xy = xy - xy.mean(axis=0)
    points = np.column_stack([CENTRE[0] + xy[:, 0], CENTRE[1] + xy[:, 1],
                              np.full(len(xy), CENTRE[2])])
    return DesiredPath.from_points(points, speed=speed,
                                   normals=np.tile([0.0, 0.0, 1.0], (len(points), 1)))


def _Zigzag90() -> np.ndarray:
    """The QA's zigzag_90: five 15 mm legs at ±45° with 90° turns filleted at 2 mm."""
    turn = math.pi / 2
    pieces, sign = [("L", 0.0075)], 1.0
    for _ in range(5):
        pieces += [("A", 0.002, sign * turn), ("L", 0.015)]
        sign = -sign
    pieces[-1] = ("L", 0.0075)
    return _Planar(pieces, heading=-turn / 2)


def _Spiral() -> np.ndarray:
    """The QA's spiral_1p1turn: 1.1 turns, radius 10 → 30 mm."""
    theta = np.linspace(0.0, 1.1 * 2 * math.pi, 3000)
    radius = 0.010 + 0.02 / (1.1 * 2 * math.pi) * theta
    return np.column_stack([radius * np.cos(theta), radius * np.sin(theta)])


def _Rectangle(long_side, short_side, corner=0.005) -> np.ndarray:
    """A closed rounded rectangle starting halfway along a long side (the QA's loop_rect
    is 60 × 40 mm with 5 mm corners)."""
    straight_long, straight_short = long_side - 2 * corner, short_side - 2 * corner
    quarter = ("A", corner, math.pi / 2)
    pieces = [("L", straight_long / 2), quarter, ("L", straight_short), quarter,
              ("L", straight_long), quarter, ("L", straight_short), quarter,
              ("L", straight_long / 2)]
    xy = _Planar(pieces)
    xy[-1] = xy[0]
    return xy


def _SCurve() -> np.ndarray:
    """The QA's s_curve_r3: 20 mm straight, 180° left and 180° right of 3 mm radius,
    20 mm straight."""
    return _Planar([("L", 0.02), ("A", 0.003, math.pi), ("A", 0.003, -math.pi),
                    ("L", 0.02)])


def _Headings(path, travel=REVERSE, count=2000):
    """The planned travel axis's azimuth in W along the path, unwrapped, rad."""
    sbar = np.linspace(0.0, path.duration, count)
    rotations = ToolOrientationsAlongPath(path, sbar, TRAVEL_E, APPROACH_E, travel)
    a = np.array([R.matrix() @ TRAVEL_E for R in rotations])
    return np.unwrap(np.arctan2(a[:, 1], a[:, 0]))


def _SlowestHeadingSpeed(path, travel=REVERSE) -> float:
    """The lowest speed HeadingSpeedCap leaves anywhere on the path, m/s."""
    return float(np.min(HeadingSpeedCap(path, travel)[1]))


@pytest.mark.parametrize("shape", ["zigzag_90", "spiral_1p1turn", "loop_rect_60x40"])
def test_reverse_keeps_a_steady_line_where_no_direction_dominates(shape):
    # Before: the zigzag's planned heading turned 77° (Σ 378°) and the plan allowed
    # 0.09 mm/s; the spiral 377° and 0.08 mm/s; the rectangle 277° and 2.0 mm/s.
    xy = {"zigzag_90": _Zigzag90, "spiral_1p1turn": _Spiral,
          "loop_rect_60x40": lambda: _Rectangle(0.06, 0.04)}[shape]()
    path = _Path(xy)
    headings = _Headings(path)
    assert math.degrees(np.ptp(headings)) <= 15.0
    # No slower than hold there (hold is not slowed for its heading at all).
    assert _SlowestHeadingSpeed(path) >= SPEED


def test_reverse_on_the_s_curve_is_not_slowed_on_its_straights():
    # Before: 13.2 mm/s from 4 mm on (the line wobbled as the bends entered the window).
    assert _SlowestHeadingSpeed(_Path(_SCurve())) >= SPEED


@pytest.mark.parametrize("shape", ["zigzag_90", "spiral_1p1turn", "helix"])
def test_the_start_heading_is_the_reverse_target_there(shape):
    # The start pose is solved with ToolOrientationsAlongPath at s̄ = 0: it was the first
    # tangent (−45° on the zigzag, 45° off its line; 21° off on the helix), and the plan
    # crept (0.1 mm/s on the zigzag, 0.57 mm/s over the helix's first 6.7 mm) while the
    # heading turned onto the line.
    if shape == "helix":
        angle = np.linspace(0.0, 2 * math.pi, 400)
        points = np.column_stack([0.35 + 0.04 * np.cos(angle), 0.04 * np.sin(angle),
                                  0.1 + 0.02 * angle / (2 * math.pi)])
        path = DesiredPath.from_points(points, speed=0.01,
                                       normals=np.tile([0.0, 0.0, 1.0], (400, 1)))
    else:
        path = _Path(_Zigzag90() if shape == "zigzag_90" else _Spiral())
    R = ToolOrientationsAlongPath(path, [0.0], TRAVEL_E, APPROACH_E, REVERSE)[0].matrix()
    a, b = R @ TRAVEL_E, R @ APPROACH_E
    target = HeadingTarget(PathLine(path, REVERSE.reverse_window)(0.0), b)
    assert abs(SignedAngleAbout(b, a, target)) <= math.radians(0.5)
    # …so nothing slows the plan at the start.
    grid, cap = HeadingSpeedCap(path, REVERSE)
    assert np.min(cap[grid * path.speed <= 0.01]) >= path.speed


def test_reverse_on_a_rectangle_of_long_sides_turns_back_and_forth_and_does_not_wind():
    # 160 × 120 mm: each side dominates the ±30 mm window, so the line turns a quarter
    # turn at each corner. The two sides' lines are perpendicular there, +line and
    # −line equally near (a tie): the line turns back towards the one it came from, so
    # the heading alternates between two directions 90° apart. Before, it turned the
    # same way at every corner, winding joint 6 by three quarter turns a lap.
    path = _Path(_Rectangle(0.16, 0.12))
    headings = _Headings(path)
    assert math.degrees(np.ptp(headings)) <= 100.0
    # It does turn: each side's line in turn (the long sides' at the start and the end,
    # the short sides' in between).
    sbar = np.linspace(0.0, path.duration, len(headings))
    s = sbar * path.speed
    perimeter = path.length
    for where, expected in ((0.04, 0.0), (0.08 + 0.06, 90.0), (perimeter - 0.04, 0.0)):
        k = int(np.argmin(np.abs(s - where)))
        off = (math.degrees(headings[k] - headings[0]) - expected + 90.0) % 180.0 - 90.0
        assert abs(off) <= 10.0, (where, math.degrees(headings[k] - headings[0]))


def test_the_path_line_still_stays_along_raster_passes_and_follows_a_wide_circle():
    # What reverse is for (README): unchanged by the above.
    from drake_pathfollow.path.simple_paths import raster
    points, normals = raster(passes=3, pass_spacing=0.004, pass_length=0.06)
    path = DesiredPath.from_points(points, speed=0.02, normals=normals)
    line = PathLine(path, window=0.03)
    s = np.linspace(0.0, path.duration, 400)
    assert max(math.degrees(math.acos(min(abs(line(x)[0]), 1.0))) for x in s) <= 5.0
    angle = np.linspace(0.0, 2 * math.pi, 400)
    circle = DesiredPath.from_points(
        0.1 * np.column_stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)]),
        speed=0.02)
    line = PathLine(circle, window=0.03)
    for sbar in np.linspace(0.2 * circle.duration, 0.8 * circle.duration, 7):
        t = circle.velocity(sbar) / np.linalg.norm(circle.velocity(sbar))
        assert abs(line(sbar) @ t) >= math.cos(math.radians(1.0))


ZIGZAG_RUN = """
robot: irb120
tool: sanding_tool
workpiece: none
path: {{source: file, file: {file}, speed: 0.05}}
controller: {{travel: tool_plane, heading: {heading}, beta_s: -10.0, max_acceleration: 1.0,
             max_jerk: 20.0, max_angular_speed: 7.0, command_angular_acceleration: 30.0}}
station: !SimEgmStation {{}}
"""


def test_a_reverse_run_of_the_90_degree_zigzag_takes_as_long_as_hold(tmp_path):
    # The QA's case (fast_plane_50.yaml with zigzag_90.csv, --heading reverse): 23.7 s
    # for a path of 1.8 s at 50 mm/s, joint 6 over 77° (Σ|Δq6| 382°).
    xy = _Zigzag90()
    xy = xy - xy.mean(axis=0)
    points = np.column_stack([CENTRE[0] + xy[:, 0], CENTRE[1] + xy[:, 1],
                              np.full(len(xy), CENTRE[2])])
    csv = tmp_path / "zigzag_90.csv"
    np.savetxt(csv, points, delimiter=",", header="x,y,z", comments="", fmt="%.9f")
    result = SimulateScenario(LoadScenario(data=ZIGZAG_RUN.format(file=csv,
                                                                  heading="reverse")))
    metrics = result.metrics
    assert metrics["path_completed"]
    # The run's time on the path (its log), against the path's at 50 mm/s: the ramps
    # from and to rest add a few tenths of a second.
    log = result.log
    moving = np.asarray(log.phase) == 1
    run_time = float(np.ptp(np.asarray(log.t)[moving]))
    assert run_time <= result.built.path.length / SPEED + 0.5
    q6 = np.asarray(result.log.q)[:, 5]
    assert math.degrees(np.ptp(q6)) <= 10.0
