"""The path's start ramps the heading correction's limit in with the speed: no joint's
speed command steps at the first tick.

Independent robot side (2026-12-18): at the start of every blade run joint 6's speed
reference went from 0 to 3.9 deg/s in one 4 ms cycle (974 deg/s², 2.7 times the quarter
of the limits the move to the start keeps), every other joint below 0.02 deg/s: heading
hold's correction of the start's heading error, limited in rate only."""

import numpy as np
import pytest

from benchmarks.blade_loop import StartBladeLoop
from drake_pathfollow.control.travel import TravelSettings


@pytest.fixture(scope="module")
def start_of_the_blade():
    built, simulator = StartBladeLoop(kinematic=True)
    simulator.AdvanceTo(0.2)
    log = built.recorder.MakeRunLog(simulated_s=0.2, wall_s=1.0, travel_axis_E=np.zeros(3),
                                    approach_axis_E=np.zeros(3))
    return built, log


def test_the_start_ramps_the_turn_about_the_approach_axis(start_of_the_blade):
    built, log = start_of_the_blade
    period = float(np.diff(log.t[:2])[0])
    settings = TravelSettings()
    omega = log.V_WE_desired[:, :3]
    b_W = log.R_WE @ np.asarray(built.scenario.controller.approach_axis_E, dtype=float)
    spin = np.einsum("ij,ij->i", omega, b_W)
    # The correction's limit ramps in with the speed (smoothstep over the ramp): here it
    # changes by less than max_heading_acceleration a tick, the plan's own turn (fed
    # forward whole) a small part of it.
    # From rest: the first command's turn is a step from zero.
    steps = np.abs(np.diff(np.concatenate([[0.0], spin])))
    assert steps[0] <= 1.5 * settings.max_heading_acceleration * period, steps[:5]
    assert np.all(steps <= 1.5 * settings.max_heading_acceleration * period), steps.max()
    # Joint 6 follows: its command changes at most 2 rad/s² (974 deg/s², 17 rad/s²,
    # before), each joint's within a quarter of its acceleration limit.
    v = np.vstack([np.zeros(6), log.v_command])
    accelerations = np.abs(np.diff(v, axis=0)) / period
    assert np.all(accelerations <= 0.25 * built.limits.acceleration), accelerations.max(0)
