"""The plan warns of a station lag too long for a bend at the planned speed
(plan_run.WarnLagInBends): ω·τ = v κ τ above 1, by hand on a circle (travel QA: a
100 ms time constant in a 1.5 mm U-turn at 62 mm/s, ωτ = 4, left the path by 22 mm, and
nothing said why)."""

import math
import warnings

import numpy as np
import pytest

from drake_pathfollow.path import DesiredPath
from drake_pathfollow.planning.plan_run import WarnLagInBends

RADIUS = 0.005
SPEED = 0.05


def _Circle():
    angle = np.linspace(0.0, 1.5 * math.pi, 400)
    points = np.column_stack([0.4 + RADIUS * np.cos(angle), RADIUS * np.sin(angle),
                              np.full_like(angle, 0.1)])
    return DesiredPath.from_points(points, SPEED)


def _Said(path, speed_limit, tau):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        WarnLagInBends(path, speed_limit, tau)
    return [str(w.message) for w in caught]


def test_a_lag_too_long_for_the_bend_at_the_planned_speed_is_warned():
    path = _Circle()
    # v/R = 10 rad/s: ωτ = 2 at τ = 0.2 s, 0.5 at 0.05 s.
    (said,) = _Said(path, None, 0.2)
    assert "station.time_constant (0.2 s) is long for the bend" in said
    assert "radius 5 mm" in said and "omega*tau = 2 > 1" in said, said
    assert "omega*tau is 1 at 25 mm/s there" in said, said
    assert _Said(path, None, 0.05) == []
    # Planned at a fifth of the speed there (ωτ = 0.4), the same lag is within the bound.
    assert _Said(path, lambda sbar: 0.2 * SPEED, 0.2) == []
    # No first-order lag (the robot's station): nothing to say.
    assert _Said(path, None, 0.0) == []


def test_the_bend_is_where_the_curvature_is():
    path = _Circle()
    with pytest.warns(UserWarning, match=r"at [0-9.]+ mm of path \(radius 5 mm\)"):
        WarnLagInBends(path, None, 1.0)
