"""The plan warns where its joint path comes within 10° of a joint's limit (QA8-travel:
joint 6 a few degrees from its limit said nothing): by hand on joint paths made up for
it, and on the blade's own plan with the threshold raised."""

import math
import re
import warnings

import numpy as np
import pytest

from drake_pathfollow.control.travel import TravelSettings
from drake_pathfollow.models import ArmLimits, MakeRobotPlant, ModelsDirectory
from drake_pathfollow.planning import plan_run
from drake_pathfollow.planning.plan_run import WarnNearJointLimits
from drake_pathfollow.scenario import LoadScenario

LIMITS = ArmLimits(MakeRobotPlant("irb120"))


def _Warned(s, q, travel=None) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        WarnNearJointLimits(s, q, LIMITS, travel)
    return [str(w.message) for w in caught]


def _Path(last_joint_end):
    """101 samples over 50 mm: joints 1-5 mid-range, joint 6 from 0 to ``last_joint_end``."""
    s = np.linspace(0.0, 0.05, 101)
    q = np.tile((np.asarray(LIMITS.position_lower) + LIMITS.position_upper) / 2, (101, 1))
    q[:, 5] = np.linspace(0.0, last_joint_end, 101)
    return s, q


def test_a_joint_within_10_degrees_of_its_limit_is_named_with_where_and_how_close():
    upper = LIMITS.position_upper[5]
    assert math.degrees(upper) == pytest.approx(400.0)
    s, q = _Path(upper - math.radians(4.0))
    said = _Warned(s, q, TravelSettings(mode="tool_axis"))
    assert len(said) == 1, said
    # The closest sample is the last: 4.0° from +400° at 50.0 mm.
    assert said[0].startswith("joint path: joint 6 comes within 4.0° of its limit (+400°) "
                              "at 50.0 mm of path"), said[0]
    assert "tool_plane with heading: hold keeps joint 6 still" in said[0]
    # Towards the lower limit, the same; held with tool_plane and hold, no such hint.
    s, q = _Path(LIMITS.position_lower[5] + math.radians(7.5))
    said = _Warned(s, q, TravelSettings())
    assert re.match(r"joint path: joint 6 comes within 7\.5° of its limit \(-400°\)", said[0])
    assert "keeps joint 6 still" not in said[0]


def test_ten_degrees_or_more_from_every_limit_says_nothing():
    s, q = _Path(LIMITS.position_upper[5] - math.radians(10.001))
    assert _Warned(s, q) == []
    s, q = _Path(0.5)
    assert _Warned(s, q) == []


def test_the_plan_warns_of_its_own_joint_path(monkeypatch):
    # The blade's joint 3 stays 22.9° from its limit on the whole path (the closest of
    # any joint); with the threshold at 25° the plan names it, at its closest sample.
    monkeypatch.setattr(plan_run, "JOINT_LIMIT_MARGIN_WARNING", math.radians(25.0))
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "blade_sanding.yaml")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        plan = plan_run.PlanRun(scenario)
    said = [str(w.message) for w in caught if str(w.message).startswith("joint path:")]
    q = plan.joint_path.q
    lower, upper = np.asarray(LIMITS.position_lower), np.asarray(LIMITS.position_upper)
    margins = np.minimum(q - lower, upper - q).min(axis=0)
    close = np.flatnonzero(margins < math.radians(25.0))
    assert [int(m.group(1)) - 1 for m in map(re.compile(r"joint (\d)").search, said)] == \
        list(close), said
    assert f"within {math.degrees(margins[close[0]]):.1f}°" in said[0]
    # At the default 10° the shipped blade plans without it.
    monkeypatch.setattr(plan_run, "JOINT_LIMIT_MARGIN_WARNING", math.radians(10.0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        plan_run.PlanRun(scenario)
    assert not [w for w in caught if str(w.message).startswith("joint path:")]
