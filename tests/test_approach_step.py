"""braking.ApproachStep, the rest-to-rest way a kRobotNotRunning stop's command takes to
the arm: it arrives, within the acceleration limit on both the speeds and the position
steps, close to the time-optimal bang-bang (or trapezoid) time."""

import math

import numpy as np
import pytest

from drake_pathfollow.control.braking import ApproachStep

H = 0.004
A = np.array([15.0, 15.0, 15.0, 20.0, 20.0, 25.0])
TOP = np.array([1.2, 1.2, 1.2, 1.2, 1.2, 1.2])


def Run(q, v, target, cycles=2000):
    qs, vs = [np.asarray(q, float) - np.asarray(v, float) * H, np.asarray(q, float)], [v]
    for k in range(cycles):
        q, v = ApproachStep(q, v, target, A, TOP, H)
        qs.append(np.asarray(q))
        vs.append(np.asarray(v))
        if np.array_equal(q, target) and not np.any(v):
            return np.array(qs), np.array(vs), k + 1
    raise AssertionError(f"not there after {cycles} cycles: {q} {v}")


def test_it_arrives_within_the_limits_from_any_start():
    rng = np.random.default_rng(7)
    for _ in range(300):
        target = rng.uniform(-0.2, 0.2, 6) * rng.choice([1.0, 1e-2, 1e-4], 6)
        v0 = rng.uniform(-0.3, 0.3, 6) * rng.integers(0, 2)
        qs, vs, _ = Run(np.zeros(6), v0, target)
        # A step (and a speed) changes by at most a·h² (a·h); to round-off.
        assert np.all(np.abs(np.diff(qs, n=2, axis=0)) <= A * H * H * (1 + 1e-9))
        assert np.all(np.abs(np.diff(vs, axis=0)) <= A * H * (1 + 1e-9))
        assert np.all(np.abs(vs) <= TOP * (1 + 1e-12))
        # The speeds are the steps' (what a robot following speedRef does agrees).
        np.testing.assert_allclose(vs[1:], np.diff(qs, axis=0)[1:] / H, atol=1e-12)


@pytest.mark.parametrize("distance", [1e-4, 0.01, 0.088, 0.5])
def test_rest_to_rest_takes_about_the_time_optimal_time(distance):
    target = np.full(6, distance)
    _, _, cycles = Run(np.zeros(6), np.zeros(6), target)
    a, top = A[0], TOP[0]
    # Bang-bang 2·sqrt(D/a), or accelerate, cruise at the cap, brake: D/top + top/a.
    optimal = (2 * math.sqrt(distance / a) if distance <= top ** 2 / a
               else distance / top + top / a)
    assert optimal <= cycles * H <= optimal + 3 * H, (cycles * H, optimal)


def test_at_the_target_at_rest_it_stays():
    q, v = ApproachStep(np.ones(6), np.zeros(6), np.ones(6), A, TOP, H)
    assert q == [1.0] * 6 and v == [0.0] * 6
