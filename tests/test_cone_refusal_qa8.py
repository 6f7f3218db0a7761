"""A refusal naming a wrist joint says when the tool cones (QA8-travel: a 45° hole
chamfer and a 40°-tilted circle were refused naming joint 4 at -162°, with no word of
why): the cone's axis, half-angle and turn so far, the joint's winding, and what a whole
turn asks of it — by hand on a made-up cone, and on a chamfer whose answer is geometry."""

import math

import numpy as np
import pytest

from drake_pathfollow.path import SavePoints
from drake_pathfollow.planning.plan_run import PlanRun
from drake_pathfollow.planning.start_pose import UnreachableError, _ConeText
from drake_pathfollow.scenario import LoadScenario

RADIUS = 0.012


def _Chamfer(tmp_path, tilt_deg):
    """A 12 mm hole's edge 0.38 m in front of the IRB 120, 0.1 m up, its normals tilted
    ``tilt_deg`` from +Z towards the hole's axis."""
    theta = np.linspace(0.0, 2 * math.pi, 73)
    tilt = math.radians(tilt_deg)
    points = np.column_stack([0.38 + RADIUS * np.cos(theta), RADIUS * np.sin(theta),
                              np.full_like(theta, 0.10)])
    normals = np.column_stack([-math.sin(tilt) * np.cos(theta),
                               -math.sin(tilt) * np.sin(theta),
                               np.full_like(theta, math.cos(tilt))])
    SavePoints(tmp_path / "chamfer.csv", points, normals)
    return LoadScenario(data=f"""
robot: irb120
workpiece: none
path: {{source: file, file: {tmp_path / 'chamfer.csv'}, speed: 0.01, use_normals: true}}
""")


def test_a_cone_is_described_by_hand():
    # The approach axis 30° off an axis tilted in the x-z plane, turned 200° round it;
    # the joint winds 1.5° per degree of the turn: a whole turn asks 540°.
    c = np.array([math.sin(0.3), 0.0, -math.cos(0.3)])
    e1 = np.cross(c, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(c, e1)
    phi = np.radians(np.linspace(0.0, 200.0, 41))
    half = math.radians(30.0)
    axes = [math.cos(half) * c + math.sin(half) * (math.cos(p) * e1 + math.sin(p) * e2)
            for p in phi]
    q = np.zeros((41, 6))
    q[:, 3] = np.radians(1.5 * np.linspace(0.0, 200.0, 41))
    text = _ConeText(axes, q, 3, math.radians(320.0))
    assert f"30° off {np.round(c, 3).tolist()} in W" in text, text
    assert "turned 200° round it" in text and "(from 0° to 300°)" in text
    assert "winds joint 4 by about 540°, more than its 320° range" in text
    # A whole turn within the range: start the other way.
    assert "of its 600° range: start with joint 4 turned the other way" in _ConeText(
        axes, q, 3, math.radians(600.0))
    # No cone: a fixed axis, or one that turns less than 90°.
    assert _ConeText([c] * 10, q[:10], 3, 1.0) == ""
    assert _ConeText(axes[:17], q[:17], 3, 1.0) == ""  # 80°


def test_a_45_degree_chamfer_is_refused_saying_that_the_tool_cones(tmp_path):
    with pytest.raises(UnreachableError) as refused:
        PlanRun(_Chamfer(tmp_path, 45.0))
    message = str(refused.value)
    assert "joint 4 would have to reach" in message
    # The approach axis (into the surface) is 45° off straight down, and has turned by
    # the arc length walked over the radius.
    assert "the tool's axis cones here: 45° off [0.0, 0.0, -1.0] in W" in message, message
    along = float(message.split("s (")[1].split(" m along")[0])
    assert f"turned {math.degrees(along / RADIUS):.0f}° round it" in message, message
    assert "more than its 320° range" in message
    assert "tilt the tool less" in message


def test_the_same_chamfer_tilted_20_degrees_plans(tmp_path):
    # What the message offers: less tilt winds joint 4 less (here 105° for the whole
    # turn, within its range).
    plan = PlanRun(_Chamfer(tmp_path, 20.0))
    assert np.degrees(np.ptp(plan.q_along_path[:, 3])) < 320.0
