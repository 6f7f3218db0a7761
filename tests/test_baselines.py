"""The baselines (drake_pathfollow.controllers): the vector field against its closed form,
each controller against hand-computed twists on a straight path, and the scheme swap in
the diagram."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_pathfollow.controllers import (ClosestPointController, GuidingVectorField,
                                          GuidingVectorFieldController,
                                          TimeTrackingController)
from drake_pathfollow.controllers.make_path_controller import MakePathController
from drake_pathfollow.controllers.tool_orientation import DesiredToolRotation, RotationVector
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.scenario import (CONTROLLER_SCHEMES, LoadScenario, ScenarioError)

SPEED = 0.01
GAIN = 2.0
A_E = np.array([0.0, 1.0, 0.0])
B_E = np.array([0.0, 0.0, 1.0])
# Travel axis +Y_E along +X_W, approach axis +Z_E along −Z_W: the path's orientation on a
# line along +X_W without normals (their default +Z_W, the tool pointing down).
R_WE_ALONG_X = RotationMatrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))


@pytest.fixture(scope="module")
def line_path():
    # 0.1 m along +X_W at 10 mm/s: P̄(s̄) = (0.01 s̄, 0, 0), s̄ in [0, 10] s.
    points = np.column_stack([np.linspace(0.0, 0.1, 11), np.zeros(11), np.zeros(11)])
    return DesiredPath.from_points(points, SPEED)


def test_vector_field_closed_form():
    f = np.array([1.0, 0.0, 0.0])
    # Beside the path: pulled back at κ|φ|, w keeps pace.
    chi_p, chi_w = GuidingVectorField([0.0, 0.01, 0.0], f, 200.0)
    np.testing.assert_allclose(chi_p, [1.0, -2.0, 0.0], atol=1e-15)
    assert chi_w == pytest.approx(1.0, abs=1e-15)
    # Ahead of the virtual point: the tool slows, w runs on.
    chi_p, chi_w = GuidingVectorField([0.002, 0.0, 0.0], f, 200.0)
    np.testing.assert_allclose(chi_p, [0.6, 0.0, 0.0], atol=1e-15)
    assert chi_w == pytest.approx(1.4, abs=1e-15)


def test_vector_field_never_vanishes():
    # With u = κφ = a f + b (b ⊥ f): |χ|² = |f − u|² + (1 + u·f)² = 2 + 2a² + |b|² ≥ 2.
    rng = np.random.default_rng(3)
    for _ in range(200):
        f = rng.normal(size=3)
        f /= np.linalg.norm(f)
        phi = rng.normal(scale=0.02, size=3)
        kappa = rng.uniform(1.0, 500.0)
        chi_p, chi_w = GuidingVectorField(phi, f, kappa)
        u = kappa * phi
        a = u @ f
        b = u - a * f
        assert chi_p @ chi_p + chi_w ** 2 == pytest.approx(2 + 2 * a * a + b @ b, rel=1e-12)
    # At the one place χ_p vanishes (κφ = f), χ_w = 2.
    chi_p, chi_w = GuidingVectorField([0.005, 0.0, 0.0], [1.0, 0.0, 0.0], 200.0)
    assert np.linalg.norm(chi_p) == pytest.approx(0.0, abs=1e-15)
    assert chi_w == pytest.approx(2.0, abs=1e-15)


def test_desired_rotation_and_rotation_vector(line_path):
    np.testing.assert_allclose(DesiredToolRotation(line_path, 3.0, A_E, B_E),
                               R_WE_ALONG_X.matrix(), atol=1e-12)
    R = RollPitchYaw(0.0, 0.0, 0.3).ToRotationMatrix().matrix()
    np.testing.assert_allclose(RotationVector(R), [0.0, 0.0, 0.3], atol=1e-12)


def _make(cls, **overrides):
    args = dict(gain=GAIN, orientation_gain=4.0, speed=SPEED, max_acceleration=0.05,
                max_jerk=1.0, max_angular_speed=10.0)
    args.update(overrides)
    return cls(**args)


def _fix(controller, context, path, p_WE, R_WE=R_WE_ALONG_X, reference=None):
    projection = path.project(np.asarray(p_WE, dtype=float))
    controller.get_desired_path_input_port().FixValue(context, path)
    controller.get_X_WE_measured_input_port().FixValue(context, RigidTransform(R_WE, p_WE))
    controller.get_sbar_c_input_port().FixValue(context, [projection.sbar])
    controller.get_p_DC_W_input_port().FixValue(context, projection.offset)
    # Long after the start: the ramp-in is over, the speed is v.
    controller.SetStartTime(context, -100.0)
    if reference is not None:
        controller.SetReference(context, reference)


def _twist(controller, context):
    V = controller.get_V_WE_desired_output_port().Eval(context)
    return V[:3], V[3:]


def test_time_tracking_by_hand(line_path):
    controller = _make(TimeTrackingController)
    context = controller.CreateDefaultContext()
    # Reference at s̄ = 3 s, p_d = (0.03, 0, 0); the tool 1 mm behind and 2 mm beside it.
    _fix(controller, context, line_path, [0.029, 0.002, 0.0], reference=3.0)
    w, v = _twist(controller, context)
    # v = ṗ_d + K (p_d − p) = (0.01, 0, 0) + 2 (0.001, −0.002, 0).
    np.testing.assert_allclose(v, [0.012, -0.004, 0.0], atol=1e-12)
    np.testing.assert_allclose(w, 0.0, atol=1e-9)
    errors = controller.get_errors_output_port().Eval(context)
    assert errors[2] == pytest.approx(np.sqrt(5e-6), rel=1e-9)
    # The reference runs on the clock: σ advances by T v(t)/v = T, whatever the tool does.
    state = controller.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0).value()
    assert state[2] == pytest.approx(3.0 + controller.period, abs=1e-12)


def test_closest_point_by_hand(line_path):
    controller = _make(ClosestPointController)
    context = controller.CreateDefaultContext()
    # 2 mm beside and 1 mm above the foot point at s̄ = 3.1 s.
    _fix(controller, context, line_path, [0.031, 0.002, 0.001])
    w, v = _twist(controller, context)
    # v = v T − K p_DC: tangential speed kept, correction along the normal added.
    np.testing.assert_allclose(v, [0.01, -0.004, -0.002], atol=1e-11)
    assert np.linalg.norm(v) > SPEED
    np.testing.assert_allclose(w, 0.0, atol=1e-9)
    # Its parameter is the projector's: its own reference does not move.
    state = controller.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0).value()
    assert state[2] == 0.0


def test_vector_field_by_hand(line_path):
    controller = _make(GuidingVectorFieldController)
    context = controller.CreateDefaultContext()
    # The virtual point at w = 3 s, p = f(w) + (0.001, 0.002, 0); κ = K / v = 200 /m.
    _fix(controller, context, line_path, [0.031, 0.002, 0.0], reference=3.0)
    w, v = _twist(controller, context)
    chi_p = np.array([1.0 - 0.2, -0.4, 0.0])
    chi_w = 1.0 + 0.2
    np.testing.assert_allclose(v, SPEED * chi_p / np.linalg.norm(chi_p), atol=1e-12)
    np.testing.assert_allclose(w, 0.0, atol=1e-9)
    # w advances at v χ_w / |χ_p| in metres, / v in s̄.
    state = controller.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0).value()
    assert state[2] == pytest.approx(
        3.0 + controller.period * chi_w / np.linalg.norm(chi_p), rel=1e-12)


@pytest.mark.parametrize("cls", [TimeTrackingController, ClosestPointController,
                                 GuidingVectorFieldController])
def test_orientation_feedback(line_path, cls):
    controller = _make(cls)
    context = controller.CreateDefaultContext()
    # The tool yawed 0.1 rad about +Z_W off the path's orientation: ω = −k · 0.1 ẑ.
    R_WE = RollPitchYaw(0.0, 0.0, 0.1).ToRotationMatrix() @ R_WE_ALONG_X
    _fix(controller, context, line_path, [0.03, 0.0, 0.0], R_WE=R_WE, reference=3.0)
    w, _ = _twist(controller, context)
    np.testing.assert_allclose(w, [0.0, 0.0, -0.4], atol=1e-9)
    errors = controller.get_errors_output_port().Eval(context)
    assert errors[4] == pytest.approx(0.1, abs=1e-12)
    assert np.isnan(errors[0]) and np.isnan(errors[1])


def test_time_tracking_finishes_at_the_end_once_the_tool_is_there(line_path):
    controller = _make(TimeTrackingController)
    context = controller.CreateDefaultContext()
    end = line_path.duration
    _fix(controller, context, line_path, [0.1 - 0.002, 0.0, 0.0], reference=end)
    # Reference at rest at the end, tool 2 mm short: feedback alone, not finished; from
    # rest it ramps at max_acceleration · T = 0.2 mm/s a tick onto GAIN · 2 mm (the tool
    # held where it is).
    for k in range(1, 31):
        _, v = _twist(controller, context)
        np.testing.assert_allclose(v, [min(k * 0.05 * controller.period, GAIN * 0.002),
                                       0.0, 0.0], atol=1e-12)
        assert controller.get_finished_output_port().Eval(context)[0] == 0.0
        context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
    _fix(controller, context, line_path, [0.1 - 0.00005, 0.0, 0.0], reference=end)
    assert controller.get_finished_output_port().Eval(context)[0] == 1.0
    np.testing.assert_allclose(controller.get_V_WE_desired_output_port().Eval(context), 0.0)


def test_bad_gains_are_refused():
    with pytest.raises(ValueError, match="gain must be > 0"):
        _make(ClosestPointController, gain=0.0)
    with pytest.raises(ValueError, match="latency must be >= 0"):
        _make(TimeTrackingController, latency=-1.0)


def test_scheme_is_checked_and_swaps_the_controller():
    with pytest.raises(ScenarioError, match="controller.scheme 'pid'"):
        LoadScenario(data="controller: {scheme: pid}")
    classes = {}
    for scheme in CONTROLLER_SCHEMES:
        scenario = LoadScenario(data=f"controller: {{scheme: {scheme}}}")
        controller = MakePathController(scenario.controller, speed=SPEED)
        classes[scheme] = type(controller).__name__
        assert controller.speed_profile.speed == SPEED
    assert classes == {"converging_path": "ConvergingPathController",
                       "time_tracking": "TimeTrackingController",
                       "closest_point": "ClosestPointController",
                       "vector_field": "GuidingVectorFieldController"}


def test_angular_velocity_changes_by_at_most_the_angular_acceleration_per_tick(line_path):
    # The orientation feedback asks ω = (0, 0, −0.4) rad/s at once; at 10 rad/s² the
    # command moves there by 10 · 0.004 = 0.04 rad/s per tick, along the same axis.
    controller = _make(ClosestPointController, max_angular_acceleration=10.0)
    context = controller.CreateDefaultContext()
    R_WE = RollPitchYaw(0.0, 0.0, 0.1).ToRotationMatrix() @ R_WE_ALONG_X
    _fix(controller, context, line_path, [0.03, 0.0, 0.0], R_WE=R_WE)
    for tick in range(1, 4):
        w, v = _twist(controller, context)
        np.testing.assert_allclose(w, [0.0, 0.0, -0.04 * tick], atol=1e-12)
        # The translation is not limited.
        np.testing.assert_allclose(v, [SPEED, 0.0, 0.0], atol=1e-12)
        context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
    with pytest.raises(ValueError, match="max_angular_acceleration must be > 0"):
        _make(ClosestPointController, max_angular_acceleration=0.0)
