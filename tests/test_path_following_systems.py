"""Systems-level tests of PathSource, Projector and ConvergingPathController: a context,
every input fixed with distinct values, outputs compared with hand-computed values."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from drake_pathfollow.controllers.converging_path_controller import (
    ERROR_NAMES, ConvergingPathController)
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.systems.path_source import PathSource
from drake_pathfollow.systems.projector import Projector

SPEED = 0.01


def LinePath() -> DesiredPath:
    """0.1 m along +X_W at 10 mm/s: P̄(s̄) = (0.01 s̄, 0, 0), s̄ in [0, 10] s."""
    points = np.column_stack([np.linspace(0.0, 0.1, 11), np.zeros(11), np.zeros(11)])
    return DesiredPath.from_points(points, SPEED)


@pytest.fixture(scope="module")
def line_path():
    return LinePath()


# Travel axis +Y_E along +X_W, approach axis +Z_E along −Z_W (pointing down):
# the columns of R_WE are X_E = +Y_W, Y_E = +X_W, Z_E = −Z_W.
R_WE_ALONG_X = RotationMatrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))


def test_path_source_outputs_the_path(line_path):
    source = PathSource(line_path)
    context = source.CreateDefaultContext()
    assert source.get_desired_path_output_port().Eval(context) is line_path
    with pytest.raises(TypeError, match="DesiredPath"):
        PathSource("not a path")


def MakeProjector(path, p_WE):
    """A Projector and its context, its inputs fixed at ``path`` and a tool at p_WE."""
    projector = Projector(period=0.004)
    context = projector.CreateDefaultContext()
    projector.get_desired_path_input_port().FixValue(context, path)
    projector.get_X_WE_measured_input_port().FixValue(
        context, RigidTransform(R_WE_ALONG_X, p_WE))
    return projector, context


def test_projector_by_hand(line_path):
    projector, context = MakeProjector(line_path, [0.031, 0.002, -0.001])
    # Foot point of (0.031, 0.002, −0.001) on the X axis: x = 0.031, s̄ = 3.1 s.
    assert projector.get_sbar_c_output_port().Eval(context)[0] == pytest.approx(3.1, abs=1e-9)
    np.testing.assert_allclose(projector.get_p_WD_output_port().Eval(context),
                               [0.031, 0.0, 0.0], atol=1e-11)
    np.testing.assert_allclose(projector.get_p_DC_W_output_port().Eval(context),
                               [0.0, 0.002, -0.001], atol=1e-11)
    assert projector.get_distance_output_port().Eval(context)[0] == pytest.approx(
        np.sqrt(5e-6), abs=1e-11)
    assert projector.get_segment_output_port().Eval(context)[0] == line_path.segment(3.1)
    # The periodic update stores s̄_c as the next hint.
    state = projector.EvalUniquePeriodicDiscreteUpdate(context)
    np.testing.assert_allclose(state.get_vector(0).value(), [3.1, 1.0], atol=1e-9)


def _controller(**overrides):
    args = dict(beta_s=-2.0, k1=4.0, k2=3.0, k_roll=5.0, speed=SPEED,
                max_acceleration=0.05, max_jerk=1.0, max_angular_speed=10.0,
                direction_law="theta_psi")
    args.update(overrides)
    return ConvergingPathController(**args)


def _fix_controller_inputs(controller, context, path, p_WE, R_WE=R_WE_ALONG_X):
    projection = path.project(np.asarray(p_WE))
    controller.get_desired_path_input_port().FixValue(context, path)
    controller.get_X_WE_measured_input_port().FixValue(context, RigidTransform(R_WE, p_WE))
    controller.get_sbar_c_input_port().FixValue(context, [projection.sbar])
    controller.get_p_DC_W_input_port().FixValue(context, projection.offset)
    # Long after the start: the ramp-in is over.
    controller.SetStartTime(context, -100.0)


def test_controller_on_the_path_travels_the_path_tangent(line_path):
    controller = _controller()
    context = controller.CreateDefaultContext()
    _fix_controller_inputs(controller, context, line_path, [0.03, 0.0, 0.0])
    # On the path, aligned with it: the converging tangent is the path tangent, no error,
    # nothing to turn, translation v along +X_W.
    np.testing.assert_allclose(controller.get_V_WE_desired_output_port().Eval(context),
                               [0, 0, 0, SPEED, 0, 0], atol=1e-12)
    np.testing.assert_allclose(controller.get_errors_output_port().Eval(context),
                               np.zeros(len(ERROR_NAMES)), atol=1e-12)
    assert controller.get_speed_command_output_port().Eval(context)[0] == pytest.approx(SPEED)
    assert controller.get_finished_output_port().Eval(context)[0] == 0.0


def test_controller_off_the_path_by_hand(line_path):
    controller = _controller()
    context = controller.CreateDefaultContext()
    _fix_controller_inputs(controller, context, line_path, [0.03, 0.0, 0.002])
    # p_DC = (0, 0, 2 mm): t = (0.01, 0, 0) − 2 (0, 0, 0.002) = (0.01, 0, −0.004).
    # a = +X_W: θ = 0, ψ = π/2; θ_d = 0, ψ_d = π/2 + atan(0.4); e2 = −atan(0.4).
    # Moving along the line, ṡ̄_c = 1 and ṫ = β_s(ṗ − P̄') = 0: no feed-forward, so
    # u2 = −k2 e2 and ω = a × (u2 ∂a/∂ψ) = (1,0,0) × (0,0,−u2) = (0, u2, 0).
    u2 = 3.0 * np.arctan(0.4)
    np.testing.assert_allclose(controller.get_V_WE_desired_output_port().Eval(context),
                               [0.0, u2, 0.0, SPEED, 0.0, 0.0], atol=1e-12)
    errors = controller.get_errors_output_port().Eval(context)
    np.testing.assert_allclose(errors, [0.0, -np.arctan(0.4), 0.002, 0.0, np.arctan(0.4)],
                               atol=1e-12)


def test_controller_off_the_path_with_the_sphere_law(line_path):
    controller = _controller(direction_law="sphere")
    context = controller.CreateDefaultContext()
    _fix_controller_inputs(controller, context, line_path, [0.03, 0.0, 0.002])
    # d = t/|t| = (0.01, 0, −0.004)/|t|; ω = k1 a × d = 4 (0, sin(atan 0.4), 0), and no
    # feed-forward (ṫ = 0 as above).
    np.testing.assert_allclose(controller.get_V_WE_desired_output_port().Eval(context),
                               [0.0, 4.0 * np.sin(np.arctan(0.4)), 0.0, SPEED, 0.0, 0.0],
                               atol=1e-12)
    errors = controller.get_errors_output_port().Eval(context)
    np.testing.assert_allclose(errors[[0, 4]], [np.arctan(0.4), np.arctan(0.4)], atol=1e-12)


def test_controller_leads_the_translation_by_the_latency(line_path):
    controller = _controller(latency=0.02)
    context = controller.CreateDefaultContext()
    _fix_controller_inputs(controller, context, line_path, [0.03, 0.0, 0.002])
    # ω = (0, u2, 0) as in the hand computation above turns a = +X_W towards −Z_W: the
    # translation follows a + 0.02 ω × a = (1, 0, −0.02 u2), normalised, at v.
    u2 = 3.0 * np.arctan(0.4)
    a_ahead = np.array([1.0, 0.0, -0.02 * u2])
    np.testing.assert_allclose(controller.get_V_WE_desired_output_port().Eval(context),
                               np.concatenate([[0.0, u2, 0.0],
                                               SPEED * a_ahead / np.linalg.norm(a_ahead)]),
                               atol=1e-12)


def test_controller_rolls_the_tool_onto_the_normal(line_path):
    controller = _controller()
    context = controller.CreateDefaultContext()
    # The tool rolled by +0.1 rad about its travel axis (+X_W): the approach axis is
    # R_x(0.1)(−Z) = (0, sin 0.1, −cos 0.1); it must roll back at k_roll · 0.1 rad/s.
    R = RotationMatrix.MakeXRotation(0.1) @ R_WE_ALONG_X
    _fix_controller_inputs(controller, context, line_path, [0.03, 0.0, 0.0], R)
    V = controller.get_V_WE_desired_output_port().Eval(context)
    np.testing.assert_allclose(V, [-5.0 * 0.1, 0, 0, SPEED, 0, 0], atol=1e-12)
    assert controller.get_errors_output_port().Eval(context)[3] == pytest.approx(-0.1)


def test_controller_caps_the_angular_speed(line_path):
    controller = _controller(max_angular_speed=0.5)
    context = controller.CreateDefaultContext()
    _fix_controller_inputs(controller, context, line_path, [0.03, 0.0, 0.002])
    V = controller.get_V_WE_desired_output_port().Eval(context)
    np.testing.assert_allclose(V[:3], [0.0, 0.5, 0.0], atol=1e-12)


def test_controller_ramps_in_and_stops_at_the_end(line_path):
    controller = _controller()
    context = controller.CreateDefaultContext()
    _fix_controller_inputs(controller, context, line_path, [0.03, 0.0, 0.0])
    profile = controller.speed_profile
    context.SetTime(profile.ramp_time)
    controller.SetStartTime(context, 0.5 * profile.ramp_time)  # started half a ramp ago
    # Smoothstep at x = 1/2: v/2.
    assert controller.get_speed_command_output_port().Eval(context)[0] == pytest.approx(
        SPEED / 2)
    # At the path end: at rest, finished, and latched by the update.
    _fix_controller_inputs(controller, context, line_path, [0.1, 0.0, 0.0])
    assert controller.get_speed_command_output_port().Eval(context)[0] == 0.0
    assert controller.get_finished_output_port().Eval(context)[0] == 1.0
    np.testing.assert_array_equal(controller.get_V_WE_desired_output_port().Eval(context),
                                  np.zeros(6))
    state = controller.EvalUniquePeriodicDiscreteUpdate(context)
    assert state.get_vector(0).value()[1] == 1.0


def test_controller_brings_its_turn_rate_to_rest_at_the_cap_when_it_finishes(line_path):
    # Finishing while the tool still turns at ω = (0, 0.2, 0) rad/s: no translation from
    # the first finished tick on, and ω back to rest at 10 rad/s², 0.04 rad/s per 4 ms
    # tick along the same axis (0.16, 0.12, 0.08, 0.04, 0), latched or not. A jump to
    # zero asked the joints to stop within one tick.
    controller = _controller(max_angular_acceleration=10.0, period=0.004)
    context = controller.CreateDefaultContext()
    _fix_controller_inputs(controller, context, line_path, [0.1, 0.0, 0.0])
    state = context.get_discrete_state(0).get_mutable_value()
    state[3:6] = [0.0, 0.2, 0.0]
    for expected in (0.16, 0.12, 0.08, 0.04, 0.0, 0.0):
        assert controller.get_finished_output_port().Eval(context)[0] == 1.0
        V = controller.get_V_WE_desired_output_port().Eval(context)
        np.testing.assert_allclose(V, [0.0, expected, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
        context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
        assert context.get_discrete_state(0).value()[1] == 1.0  # latched


def test_controller_ramps_its_speed_in_again_after_a_hold(line_path):
    # Mid-path at full speed; the station holds the arm for three ticks. Every held tick
    # puts the ramp back at its start, so the first command after the hold is at rest and
    # the k-th one after it is the ramp-in's value k ticks in, not
    # a step back to v. Without ramp_after_hold the hold changes nothing.
    T = 0.004
    for ramp_after_hold in (True, False):
        controller = _controller(period=T, ramp_after_hold=ramp_after_hold)
        context = controller.CreateDefaultContext()
        _fix_controller_inputs(controller, context, line_path, [0.05, 0.0, 0.0])
        controller.SetStartTime(context, -100.0)
        speed = controller.get_speed_command_output_port()
        assert speed.Eval(context)[0] == pytest.approx(SPEED)
        if not ramp_after_hold:
            assert not controller.has_hold_input_port()
            continue
        hold = controller.get_hold_input_port()
        hold.FixValue(context, [1.0])
        for _ in range(3):
            context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
            assert speed.Eval(context)[0] == 0.0
        hold.FixValue(context, [0.0])
        profile = controller.speed_profile
        remaining = 0.05
        for k in range(1, 40):
            context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
            assert speed.Eval(context)[0] == pytest.approx(profile(k * T, remaining),
                                                           abs=1e-15)
        assert 0.0 < speed.Eval(context)[0] < SPEED
    with pytest.raises(RuntimeError, match="no hold input"):
        _controller().get_hold_input_port()


def test_controller_rejects_bad_parameters():
    with pytest.raises(ValueError, match="beta_s must be < 0"):
        _controller(beta_s=0.5)
    with pytest.raises(ValueError, match="travel_axis_E must be a unit"):
        _controller(travel_axis_E=(0, 2, 0))
    with pytest.raises(ValueError, match="orthogonal"):
        _controller(travel_axis_E=(0, 0, 1))


def test_run_recorder_records_and_streams_a_row(tmp_path):
    from drake_pathfollow.analysis.run_log import SIGNALS
    from drake_pathfollow.systems.run_recorder import RunRecorder

    recorder = RunRecorder(period=0.004, offset=0.002, limit_status_size=24,
                           csv_filename=tmp_path / "log.csv")
    context = recorder.CreateDefaultContext()
    context.SetTime(0.006)
    X_WE = RigidTransform(R_WE_ALONG_X, [0.3, -0.1, 0.2])
    recorder.get_X_WE_measured_input_port().FixValue(context, X_WE)
    # Every signal a distinct value: its name's position in SIGNALS plus its index / 100.
    names = [n for n in SIGNALS if n not in ("t", "p_WE", "R_WE")]
    widths = {n: (24 if n == "limit_status" else SIGNALS[n][0]) for n in names}
    values = {n: list(SIGNALS).index(n) + np.arange(widths[n]) / 100 for n in names}
    for name in names:
        recorder.get_signal_input_port(name).FixValue(context, values[name])
    recorder.ForcedPublish(context)
    recorder.Close()
    log = recorder.MakeRunLog(simulated_s=0.006, wall_s=0.001, travel_axis_E=[0, 1, 0],
                              approach_axis_E=[0, 0, 1], tick_compute_s=[3e-4])
    assert log.t.tolist() == [0.006]
    np.testing.assert_array_equal(log.p_WE[0], [0.3, -0.1, 0.2])
    np.testing.assert_array_equal(log.R_WE[0], R_WE_ALONG_X.matrix())
    np.testing.assert_array_equal(log.travel_axis_W[0], [1.0, 0.0, 0.0])
    for name in names:
        np.testing.assert_array_equal(np.atleast_1d(getattr(log, name)[0]), values[name])
    # The CSV row is the same row, under a header naming every column.
    header, row = (tmp_path / "log.csv").read_text().splitlines()
    columns = header.split(",")
    assert columns[:2] == ["t", "q_0"] and "limit_status_23" in columns
    cells = dict(zip(columns, map(float, row.split(","))))
    assert cells["t"] == 0.006 and cells["p_WE_2"] == 0.2
    assert cells["speed_command"] == pytest.approx(values["speed_command"][0])


def test_run_recorder_keeps_a_row_in_8_bytes_a_value():
    # A real-time run records 250 rows a second for as long as it runs: kept as Python
    # lists of floats a row took ~2.3 kB (0.6 MB/s, 2 GB an hour).
    import tracemalloc

    from drake_pathfollow.analysis.run_log import SIGNALS
    from drake_pathfollow.systems.run_recorder import RunRecorder

    recorder = RunRecorder(period=0.004, offset=0.002, limit_status_size=24)
    context = recorder.CreateDefaultContext()
    recorder.get_X_WE_measured_input_port().FixValue(context, RigidTransform())
    names = [n for n in SIGNALS if n not in ("t", "p_WE", "R_WE")]
    widths = {n: (24 if n == "limit_status" else SIGNALS[n][0]) for n in names}
    for name in names:
        recorder.get_signal_input_port(name).FixValue(context, np.full(widths[name], 0.5))
    width = sum(widths.values()) + 1 + 3 + 9  # t, p_WE, R_WE
    rows = 5000
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for k in range(rows):
        context.SetTime(0.004 * k)
        recorder.ForcedPublish(context)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    # The values and the row's wall time as doubles, with room for the buffers' growth.
    assert grown <= 1.25 * 8 * (width + 1) * rows, grown / rows
    log = recorder.MakeRunLog(simulated_s=rows * 0.004, wall_s=1.0, travel_axis_E=[0, 1, 0],
                              approach_axis_E=[0, 0, 1])
    assert recorder.num_rows() == rows and recorder.first_time() == 0.0
    np.testing.assert_array_equal(log.t, 0.004 * np.arange(rows))
    assert np.all(log.q == 0.5)
