"""The speed plan of the led blade with heading hold keeps every joint within its margin
(0.8 of its acceleration limit) along the limit the controller follows, not only along
Toppra's profile at its knots.

Travel QA item 4: with a 10° lead and heading hold at 50 mm/s the run drove joint 4 to
100 % of its acceleration limit and the diff IK failed inside the plan's drops. The
plan itself used 0.87 of the limit at its knots and 0.9 between them: the joint path (a
cubic Hermite spline, C¹) has q'' stepping at its samples, of which Toppra bounds one
side, and the smoothing that makes the limit followable (SmoothSpeedLimit) ramps the
speed at up to max_acceleration where joint 4 turns at 100 rad/m (q' s̈ = 4.4 rad/s²,
0.22 of its limit), which Toppra's profile did not have there."""

import warnings

import numpy as np
import pytest
from pydrake.trajectories import PiecewisePolynomial

from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.planning.plan_run import PlanRun
from drake_pathfollow.scenario import LoadScenario

# The joints' share of their limits the plan is for (ToppraSpeedLimit's margin), and
# what its tolerances let pass (its _USE_TOLERANCE; the LPs' own are ~1e-6).
MARGIN = 0.8
TOLERANCE = 0.01


@pytest.fixture(scope="module")
def led_blade_plan():
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "blade_sanding.yaml")
    scenario.path.speed = 0.05
    scenario.controller.lead_angle = 0.1745
    scenario.controller.heading = "hold"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return PlanRun(scenario)


def _Use(plan, s):
    """|q''ṡ² + q's̈| / limit of each joint at the arc lengths ``s`` (m) along the
    limit the controller follows, q'' on both sides of each point, (len(s), 6)."""
    joint_path = plan.joint_path
    spline = PiecewisePolynomial.CubicHermite(joint_path.sbar * plan.path.speed,
                                              joint_path.q.T, joint_path.dq_ds.T)
    grid, v = plan.speed_limit.toppra.table()
    speed = np.interp(s, grid, v)
    # The limit is linear between its knots: ṡ dṡ/ds on either side of each point.
    h = 1e-7
    slopes = [(np.interp(s + h, grid, v) - speed) / h, (speed - np.interp(s - h, grid, v)) / h]
    use = np.zeros((len(s), 6))
    for side in (-1e-9, 1e-9):
        d1 = np.array([spline.EvalDerivative(x + side, 1)[:, 0] for x in s])
        d2 = np.array([spline.EvalDerivative(x + side, 2)[:, 0] for x in s])
        for slope in slopes:
            q_ddot = d2 * speed[:, None] ** 2 + d1 * (speed * slope)[:, None]
            use = np.maximum(use, np.abs(q_ddot) / plan.limits.acceleration)
    return use


def test_the_led_blade_plan_keeps_joint_accelerations_within_its_margin(led_blade_plan):
    plan = led_blade_plan
    grid, _ = plan.speed_limit.toppra.table()
    use = _Use(plan, grid[1:-1])
    worst = np.unravel_index(np.argmax(use), use.shape)
    assert use[worst] <= MARGIN * (1 + TOLERANCE), (
        f"joint {worst[1] + 1} at {grid[1 + worst[0]] * 1e3:.2f} mm: {use[worst]:.3f}")
