"""EgmLagModel and JointLimitEnforcer against hand-computed answers."""

import math

import numpy as np
import pytest

from drake_pathfollow.egm.egm_lag import (
    DelayCycles,
    EgmLagModel,
    JointLimitEnforcer,
    LagBetweenCycles,
    ServoReferenceFromState,
    ServoReferencesOverCycle,
)

PERIOD = 0.004


def _step_response(model, steps, q_ref, v_ref=None):
    v_ref = np.zeros_like(q_ref) if v_ref is None else v_ref
    return np.array([model.step(q_ref, v_ref)[0] for _ in range(steps)])


def test_step_response_hand_computed_samples():
    # T = 4 ms, D = 8 ms (2 cycles), tau = 6 ms: a = exp(-2/3). Reset at t_0 = 0; step
    # k = 1, 2, ... samples the reference at t_k and returns the command at t_k.
    model = EgmLagModel(1, PERIOD, 0.008, 0.006)
    model.reset([0.0])
    samples = [model.step([1.0], [0.0]) for _ in range(6)]
    y = np.array([q[0] for q, _ in samples])
    v = np.array([v[0] for _, v in samples])
    # The step sampled at t_1 = 4 ms moves the command from t_1 + D = 12 ms on as
    # 1 - exp(-(t - 12 ms)/tau): at 16, 20, 24 ms 1 - exp(-4/6) = 0.486582880967408,
    # 1 - exp(-8/6) = 0.7364028618842733, 1 - exp(-12/6) = 0.8646647167633873.
    expected = [0.0, 0.0, 0.0, 0.486582880967408, 0.7364028618842733, 0.8646647167633873]
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-15)
    # Its speed exp(-(t - 12 ms)/tau) / tau: exp(-2/3) / 0.006 = 85.5695...
    np.testing.assert_allclose(v[3:], np.exp(-np.array([4, 8, 12]) / 6) / 0.006,
                               rtol=1e-14)
    assert v[3] == pytest.approx(85.5695, abs=1e-4)
    np.testing.assert_array_equal(v[:3], 0.0)


@pytest.mark.parametrize("delay_cycles", [0, 1, 3, 5])
def test_delay_is_exact_in_cycles(delay_cycles):
    model = EgmLagModel(2, PERIOD, delay_cycles * PERIOD, 0.010)
    model.reset([0.5, -0.5])
    y = _step_response(model, delay_cycles + 3, np.array([1.5, -1.5]))
    # Unmoved at the cycle that samples the step and the n delayed ones; moved after.
    np.testing.assert_array_equal(y[: delay_cycles + 1], [[0.5, -0.5]] * (delay_cycles + 1))
    a = math.exp(-PERIOD / 0.010)
    np.testing.assert_allclose(y[delay_cycles + 1], [0.5 + (1 - a), -0.5 - (1 - a)],
                               atol=1e-15)


def test_steady_state_and_rest():
    model = EgmLagModel(3, PERIOD, 0.012, 0.006)
    q = np.array([0.1, -0.2, 0.3])
    model.reset(q)
    # At rest: stays exactly where it was.
    np.testing.assert_array_equal(_step_response(model, 10, q)[-1], q)
    target = np.array([1.0, 2.0, -3.0])
    y = _step_response(model, 400, target)
    # a^(400-4) ~ exp(-264) underflows: the output equals the target to rounding.
    np.testing.assert_allclose(y[-1], target, atol=1e-14)


@pytest.mark.parametrize("delay, tau", [(0.008, 0.006), (0.012, 0.010)])
def test_ramp_with_speed_reference_lags_by_delay_plus_time_constant(delay, tau):
    rate = 0.5
    model = EgmLagModel(1, PERIOD, delay, tau)
    model.reset([0.0])
    times = np.arange(1, 501) * PERIOD
    samples = [model.step([rate * t], [rate]) for t in times]
    q = np.array([s[0][0] for s in samples])
    v = np.array([s[1][0] for s in samples])
    # The speed-interpolated ramp is u(t) = rate (t - D) exactly; its lag is
    # rate (t - D - tau) once the start transient has died (at t = 2 s it is
    # exp(-2 / 0.01) ~ 1e-87).
    assert times[-1] - q[-1] / rate == pytest.approx(delay + tau, abs=1e-12)
    assert v[-1] == pytest.approx(rate, abs=1e-12)


def test_ramp_of_positions_alone_lags_by_half_a_cycle_more():
    rate, delay, tau = 0.5, 0.008, 0.006
    model = EgmLagModel(1, PERIOD, delay, tau)
    model.reset([0.0])
    times = np.arange(1, 501) * PERIOD
    q = np.array([model.step([rate * t], [0.0])[0][0] for t in times])
    # Staircase input: y_{k+1} = a y_k + (1 - a) rate (t_k - D) with y_k = rate (t_k - L)
    # gives L (1 - a) = T + (1 - a) D, i.e. L = D + T / (1 - a); T / (1 - a) expands to
    # tau + T/2 + T^2 / (12 tau) + ...: delay + tau plus the hold's half cycle.
    a = math.exp(-PERIOD / tau)
    lag = delay + PERIOD / (1 - a)
    assert times[-1] - q[-1] / rate == pytest.approx(lag, abs=1e-12)
    assert abs(lag - (delay + tau + PERIOD / 2)) < PERIOD * PERIOD / tau


def test_reset_moving_continues_the_ramp_exactly():
    q0, rate, delay, tau = 0.3, -0.7, 0.008, 0.006
    model = EgmLagModel(1, PERIOD, delay, tau)
    model.reset([q0], [rate])
    for k in range(1, 6):
        # The steady ramp's references lead the command by D + tau.
        q, v = model.step([q0 + rate * (k * PERIOD + delay + tau)], [rate])
        assert q[0] == pytest.approx(q0 + rate * k * PERIOD, abs=1e-14)
        assert v[0] == pytest.approx(rate, abs=1e-12)


def test_evaluate_is_continuous_and_its_derivative_agrees():
    model = EgmLagModel(1, PERIOD, 0.004, 0.006)
    model.reset([0.0])
    for _ in range(3):
        model.step([1.0], [2.0])
    q_end, v_end = model.evaluate(PERIOD)
    q_next, v_next = model.step([1.0], [2.0])
    np.testing.assert_allclose(q_end, q_next, atol=1e-15)
    np.testing.assert_allclose(v_end, v_next, atol=1e-12)
    # Central difference: error ~ h^2 (third derivative) / 6, with h = 1e-6 s and a
    # third derivative ~ 1e5 that is ~1e-8, against a speed ~ 1e2.
    h, tau = 1e-6, 0.006
    command, held = np.array([0.2, 0.0]), np.array([1.0, 3.0])

    def At(s):
        return LagBetweenCycles(command, held, s, tau)

    numeric = (At(0.002 + h) - At(0.002 - h)) / (2 * h)
    np.testing.assert_allclose(At(0.002)[1], numeric[0], rtol=1e-7)
    # The ODE itself: tau y' = c + d s - y.
    q, v = At(0.002)
    assert tau * v == pytest.approx(1.0 + 3.0 * 0.002 - q, abs=1e-12)


def test_servo_reference_lands_semi_implicit_euler_on_the_command():
    tau, h = 0.006, 0.001
    model = EgmLagModel(1, PERIOD, 0.004, tau)
    model.reset([0.0])
    model.step([1.0], [0.0])  # t_1: samples the step; the delay line now holds it.
    # A plant stepping at t_1 + j h (j = 4 is t_2, where the speed jumps) sees the
    # cycle's state before that cycle's update: elapsed 4 h = T, then h, 2 h, 3 h.
    q, v = 0.0, 0.0
    for j in range(4, 12):
        elapsed = PERIOD if j % 4 == 0 else (j % 4) * h
        position, speed, acceleration = model.servo_reference(elapsed, h)
        assert position[0] == pytest.approx(q, abs=1e-14)
        assert speed[0] == pytest.approx(v, abs=1e-11)
        v = v + h * acceleration[0]
        q = q + h * v
        if j % 4 == 0:
            model.step([1.0], [0.0])
        # Semi-implicit Euler lands on the command y(t + h) = 1 - exp(-(t + h - t_2)/tau).
        assert q == pytest.approx(1 - math.exp(-(j - 3) * h / tau), abs=1e-14)
    # Without delay the next reference is unknown: a ramp whose speed is its slope is
    # continued, so in its steady state the acceleration is zero.
    ramp = EgmLagModel(1, PERIOD, 0.0, tau)
    ramp.reset([0.0], [0.5])
    ramp.step([0.5 * (PERIOD + tau)], [0.5])
    _, speed, acceleration = ramp.servo_reference(PERIOD, h)
    assert speed[0] == pytest.approx(0.5, abs=1e-12)
    assert acceleration[0] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("delay", [0.0, 0.004, 0.008])
def test_the_cycle_table_is_the_servo_reference_at_each_plant_step(delay):
    # The table the dynamic station's filter makes once a cycle (its servo asks a row a
    # plant step) against ServoReferenceFromState asked at each step, elapsed 0 … T
    # (the step at the next cycle's time reads this cycle's state): the same sums of
    # the same terms, so equal to the last bit; the last row's "after" is the next
    # cycle's lag (the delay line's next reference, or the ramp continued without one).
    rng = np.random.default_rng(7)
    model = EgmLagModel(6, PERIOD, delay, 0.006)
    model.reset(rng.normal(size=6), rng.normal(size=6))
    for _ in range(3):
        model.step(rng.normal(size=6), rng.normal(size=6))
    state, h = model.get_state(), 0.001
    table = ServoReferencesOverCycle(state, h, num_joints=6, period=PERIOD,
                                     time_constant=0.006)
    assert table.shape == (5, 18)
    for k in range(5):
        np.testing.assert_array_equal(table[k], np.concatenate(ServoReferenceFromState(
            state, k * h, h, num_joints=6, period=PERIOD, time_constant=0.006)))
    with pytest.raises(ValueError, match="whole number of steps"):
        ServoReferencesOverCycle(state, 0.0015, num_joints=6, period=PERIOD,
                                 time_constant=0.006)


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="whole number of EGM cycles"):
        EgmLagModel(6, PERIOD, 0.010, 0.006)
    with pytest.raises(ValueError, match="time_constant"):
        EgmLagModel(6, PERIOD, 0.008, 0.0)
    with pytest.raises(ValueError, match="delay"):
        DelayCycles(-0.004, PERIOD)
    assert DelayCycles(0.012, PERIOD) == 3
    model = EgmLagModel(2, PERIOD, 0.008, 0.006)
    with pytest.raises(ValueError, match=r"q_ref\[1\]"):
        model.step([0.0, float("nan")], [0.0, 0.0])
    with pytest.raises(ValueError, match="2 entries"):
        model.reset([0.0, 0.0, 0.0])


def test_state_round_trip_continues_identically():
    model = EgmLagModel(2, PERIOD, 0.008, 0.006)
    model.reset([0.0, 0.0])
    for k in range(3):
        model.step([k, -k], [1.0, -1.0])
    copy = EgmLagModel(2, PERIOD, 0.008, 0.006)
    copy.set_state(model.get_state())
    assert model.get_state().size == model.state_size == 2 * 2 * 4
    for k in range(5):
        np.testing.assert_array_equal(np.concatenate(model.step([k, 1], [0, 0])),
                                      np.concatenate(copy.step([k, 1], [0, 0])))
    with pytest.raises(ValueError, match="16 entries"):
        copy.set_state(np.zeros(3))


def test_limit_enforcer_clamps_and_flags():
    enforcer = JointLimitEnforcer([-1.0, -2.0], [1.0, 2.0], [3.0, 4.0])
    result = enforcer.clamp([1.5, -1.0], [-5.0, 1.0])
    np.testing.assert_array_equal(result.position, [1.0, -1.0])
    np.testing.assert_array_equal(result.velocity, [-3.0, 1.0])
    np.testing.assert_array_equal(result.position_clamped, [True, False])
    np.testing.assert_array_equal(result.velocity_clamped, [True, False])
    assert result.any_clamped
    inside = enforcer.clamp([0.5, 0.5], [1.0, -1.0])
    assert not inside.any_clamped


def test_limit_enforcer_limits_the_step_per_cycle():
    enforcer = JointLimitEnforcer([-1.0, -2.0], [1.0, 2.0], [3.0, 4.0])
    # Max step per 4 ms cycle: 3 * 0.004 = 0.012 rad and 4 * 0.004 = 0.016 rad.
    result = enforcer.clamp([0.5, 0.01], [0.0, 0.0], q_previous=[0.0, 0.0],
                            period=PERIOD)
    np.testing.assert_allclose(result.position, [0.012, 0.01], atol=1e-15)
    np.testing.assert_array_equal(result.step_clamped, [True, False])
    np.testing.assert_array_equal(result.position_clamped, [False, False])
    # Beyond the limit and far away: both flags; the result stays inside the limits.
    result = enforcer.clamp([5.0, 0.0], [0.0, 0.0], q_previous=[0.995, 0.0],
                            period=PERIOD)
    np.testing.assert_allclose(result.position, [1.0, 0.0], atol=1e-15)
    np.testing.assert_array_equal(result.position_clamped, [True, False])
    np.testing.assert_array_equal(result.step_clamped, [False, False])


def test_limit_enforcer_keeps_the_interpolated_reference_inside():
    enforcer = JointLimitEnforcer([-1.0, -2.0], [1.0, 2.0], [3.0, 4.0])
    # 0.996 + 2 * 0.004 = 1.004 > 1: the speed is cut to (1 - 0.996) / 0.004 = 1 rad/s.
    result = enforcer.clamp([0.996, 1.0], [2.0, -2.0], period=PERIOD)
    np.testing.assert_allclose(result.velocity, [1.0, -2.0], atol=1e-12)
    np.testing.assert_array_equal(result.position_clamped, [True, False])
    np.testing.assert_array_equal(result.velocity_clamped, [False, False])
    with pytest.raises(ValueError, match="period"):
        enforcer.clamp([0.0, 0.0], [0.0, 0.0], q_previous=[0.0, 0.0])


def test_limit_enforcer_refuses_bad_limits():
    with pytest.raises(ValueError, match="joint 1: lower limit"):
        JointLimitEnforcer([-1.0, 2.0], [1.0, 1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="joint 0: velocity_max"):
        JointLimitEnforcer([-1.0], [1.0], [0.0])
    with pytest.raises(ValueError, match="same size"):
        JointLimitEnforcer([-1.0], [1.0, 2.0], [1.0])


def test_module_needs_no_drake():
    # The EGM controller emulator runs the same model in a process without Drake.
    import subprocess
    import sys

    code = ("import sys, drake_pathfollow.egm.egm_lag; "
            "sys.exit('pydrake' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
