"""The controllers at the path's ends: the foot point held while the projection is
clamped at an end (nothing fed forward moves with it), and a finish that needs the tool
at the end point, not only its foot point (issue #12).

Straight paths along +X_W with hand-computed answers, a loop, and the shipped gear flank
in the closed loop."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from drake_pathfollow.analysis.metrics import DEFAULT_END_POSITION_TOLERANCE
from drake_pathfollow.controllers import (ClosestPointController, ConvergingPathController,
                                          GuidingVectorFieldController)
from drake_pathfollow.controllers.path_controller import END_POSITION_TOLERANCE
from drake_pathfollow.controllers.tool_orientation import DesiredToolRotation
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.runs.simulate import SimulateScenario
from drake_pathfollow.scenario import LoadScenario

SPEED = 0.01
BETA_S = -2.0
K1 = 4.0
A_E = np.array([0.0, 1.0, 0.0])
B_E = np.array([0.0, 0.0, 1.0])
# Travel axis +Y_E along +X_W, approach axis +Z_E along −Z_W: the path's orientation on a
# line along +X_W without normals (their default +Z_W, the tool pointing down).
R_WE_ALONG_X = RotationMatrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))
# The distance from the end point within which the controllers finish: half the
# contract's (within which a run counts as completed), so that finished is completed.
TOLERANCE = END_POSITION_TOLERANCE
assert TOLERANCE == 0.5 * DEFAULT_END_POSITION_TOLERANCE


@pytest.fixture(scope="module")
def line_path():
    # 0.1 m along +X_W at 10 mm/s: P̄(s̄) = (0.01 s̄, 0, 0), s̄ in [0, 10] s.
    points = np.column_stack([np.linspace(0.0, 0.1, 11), np.zeros(11), np.zeros(11)])
    return DesiredPath.from_points(points, SPEED)


def _Converging(**overrides):
    args = dict(beta_s=BETA_S, k1=K1, k2=K1, k_roll=5.0, speed=SPEED,
                max_acceleration=0.05, max_jerk=1.0, max_angular_speed=10.0,
                direction_law="sphere")
    args.update(overrides)
    return ConvergingPathController(**args)


def _Baseline(cls):
    return cls(gain=abs(BETA_S), orientation_gain=K1, speed=SPEED, max_acceleration=0.05,
               max_jerk=1.0, max_angular_speed=10.0)


def _Fix(controller, context, path, p_WE, R_WE=R_WE_ALONG_X, sbar_c=None):
    """Fixes the inputs for the tool at p_WE: its foot point by the exact projection
    (clamped to the path's ends), or at ``sbar_c``."""
    p_WE = np.asarray(p_WE, dtype=float)
    if sbar_c is None:
        sbar_c = path.project(p_WE).sbar
    controller.get_desired_path_input_port().FixValue(context, path)
    controller.get_X_WE_measured_input_port().FixValue(context, RigidTransform(R_WE, p_WE))
    controller.get_sbar_c_input_port().FixValue(context, [sbar_c])
    controller.get_p_DC_W_input_port().FixValue(context, p_WE - path.position(sbar_c))
    return sbar_c


def _Started(controller, context, *, long_ago=True, reference=None):
    # Long ago: the ramp-in is over, the profiled speed is v (until the end).
    controller.SetStartTime(context, -100.0 if long_ago else context.get_time())
    if reference is not None:
        controller.SetReference(context, reference)


def _Finished(controller, context) -> float:
    return controller.get_finished_output_port().Eval(context)[0]


def _Tilted(p_DC, max_tilt):
    """The converging tangent on the line (P̄' = v X̂, surface normal +Z_W): the
    paper's P̄' + β_s p_DC, or with its lean out of the surface capped by LimitTilt's
    saturation c·tanh(|β_s| p_n / c) of the normal part, c = v tan(max_tilt)."""
    p_DC = np.asarray(p_DC, dtype=float)
    t = np.array([SPEED, 0.0, 0.0]) + BETA_S * p_DC
    if max_tilt < math.pi / 2:
        c = SPEED * math.tan(max_tilt)
        t[2] = -c * math.tanh(abs(BETA_S) * p_DC[2] / c)
    return t


@pytest.mark.parametrize("max_tilt", [math.pi / 2, 0.3])
def test_the_direction_feed_forward_is_the_commanded_directions_rate_before_the_start(
        line_path, max_tilt):
    # The tool 5 mm behind the start, 2 mm beside and 3 mm above the line, travelling
    # along +X_W at v: its foot point is held at s̄ = 0 (the tool is before the start's
    # normal plane) and p_DC = p − P̄(0) grows with ṗ. The commanded direction
    # d = t/|t| turns at ḋ; the sphere law's ω is d × ḋ + k1 a × d (⊥ a). The interior
    # formula's ṡ̄_c = ṗ·P̄'/|P̄'|² = 1 makes ṫ = β_s(ṗ − P̄') = 0 here, as if the foot
    # point ran along with the tool.
    controller = _Converging(max_tilt=max_tilt)
    context = controller.CreateDefaultContext()
    p_WE = np.array([-0.005, 0.002, 0.003])
    p_dot = np.array([SPEED, 0.0, 0.0])
    assert _Fix(controller, context, line_path, p_WE) == 0.0
    _Started(controller, context)
    # ḋ by central differences of d along the motion, each foot point projected anew.
    delta = 1e-4  # s

    def Direction(p):
        sbar = line_path.project(p).sbar
        assert sbar == 0.0  # held at the start all along
        t = _Tilted(p - line_path.position(sbar), max_tilt)
        return t / np.linalg.norm(t)

    d = Direction(p_WE)
    step = delta * p_dot
    d_dot = (Direction(p_WE + step) - Direction(p_WE - step)) / (2 * delta)
    a = np.array([1.0, 0.0, 0.0])
    w = np.cross(d, d_dot) + K1 * np.cross(a, d)
    w -= a * (a @ w)
    # The difference is off by δ²/6 |d'''|, with |d'''| ≲ 6 (|ṗ|β_s/|t|)³ ≈ 6 (0.02 /
    # 0.02)³ /s³: 1e-8 rad/s; 1e-7 leaves room for rounding (ε/δ ≈ 2e-12 rad/s).
    V = controller.get_V_WE_desired_output_port().Eval(context)
    np.testing.assert_allclose(V[:3], w, rtol=0, atol=1e-7)
    assert np.linalg.norm(np.cross(d, d_dot)) > 0.1  # not a vanishing feed-forward


def test_nothing_turns_with_a_held_foot_point(line_path):
    # Normals that twist about the line at 20 rad/m: the desired roll turns at
    # 20 · 0.01 = 0.2 rad/s as the foot point moves at ṡ̄ = 1. The tool 5 mm behind the
    # start on the line's axis, aligned with the path's frame at s̄ = 0, travelling at v
    # along it: the foot point is held, the converging tangent (0.02, 0, 0) stays along
    # the travel axis (ṫ = β_s ṗ ∥ a), no roll error: the whole ω is zero. With the
    # interior ṡ̄_c = 1 the roll was fed forward at 0.2 rad/s.
    x = np.linspace(0.0, 0.1, 11)
    points = np.column_stack([x, np.zeros(11), np.zeros(11)])
    normals = np.column_stack([np.zeros(11), np.sin(20.0 * x), np.cos(20.0 * x)])
    path = DesiredPath.from_points(points, SPEED, normals=normals)
    R_WE = RotationMatrix(DesiredToolRotation(path, 0.0, A_E, B_E))
    for max_tilt in (math.pi / 2, 0.3):
        controller = _Converging(max_tilt=max_tilt)
        context = controller.CreateDefaultContext()
        assert _Fix(controller, context, path, [-0.005, 0.0, 0.0], R_WE) == 0.0
        _Started(controller, context)
        V = controller.get_V_WE_desired_output_port().Eval(context)
        # Rounding only: R_WE from the path's frame, its roll error ~1e-16 rad.
        np.testing.assert_allclose(V[:3], 0.0, atol=1e-12)
        np.testing.assert_allclose(V[3:], [SPEED, 0.0, 0.0], atol=1e-12)


def _RampedReturn(v_previous, v_law, step):
    """The return's command by hand: the law's v, reached from the previous tick's by
    at most ``step`` (max_acceleration · T) a tick."""
    change = np.asarray(v_law) - v_previous
    norm = np.linalg.norm(change)
    return v_previous + (change if norm <= step else change * (step / norm))


@pytest.mark.parametrize("offset", [[0.004, 0.0, 0.0], [0.0, 0.004, 0.0],
                                    [0.003, 0.003, 0.001]],
                         ids=["past", "beside", "past_beside_above"])
def test_a_tool_away_from_the_end_point_is_brought_back_and_only_then_finishes(
        line_path, offset):
    # The foot point at the end (the tool past it, or beside it), the speed profile at
    # rest there. The tool is brought back along the converging path with the path at
    # rest: v = β_s p_DC (|β_s| · 4 mm < v), no turn, ramped from rest at the
    # controller's max_acceleration. Integrated tick by tick, the flag stays 0 while the
    # tool is farther than the contract's tolerance from the end point, turns 1 at the
    # first tick within it, and stays latched, with no motion.
    controller = _Converging()
    context = controller.CreateDefaultContext()
    end = line_path.position(line_path.duration)
    p_WE = end + np.asarray(offset)
    _Fix(controller, context, line_path, p_WE)
    _Started(controller, context)
    T = controller.period
    step = 0.05 * T
    flags = []
    v = np.zeros(3)
    for _ in range(400):
        assert _Fix(controller, context, line_path, p_WE) == line_path.duration
        V = controller.get_V_WE_desired_output_port().Eval(context)
        flag = _Finished(controller, context)
        distance = np.linalg.norm(p_WE - end)
        if not flags or flags[-1] == 0.0:
            assert flag == float(distance <= TOLERANCE), distance
        else:
            assert flag == 1.0
        if flag == 0.0:
            v = _RampedReturn(v, BETA_S * (p_WE - end), step)
            np.testing.assert_allclose(V, np.concatenate([np.zeros(3), v]), atol=1e-15)
        else:
            np.testing.assert_array_equal(V, np.zeros(6))
        flags.append(flag)
        context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
        p_WE = p_WE + T * V[3:]
    # From d0 = 4.4 mm at most: the ramp reaches the law's |β_s| d0 within
    # |β_s| d0 / max_acceleration (0.18 s, 44 ticks), and from there exp(−2 t) reaches
    # 2 mm within ln(2.2)/2 = 0.39 s (99 ticks).
    first = flags.index(1.0)
    d0 = np.linalg.norm(offset)
    ticks = (abs(BETA_S) * d0 / 0.05 + math.log(d0 / TOLERANCE) / abs(BETA_S)) / T
    assert 0 < first <= math.ceil(ticks) + 1
    assert np.linalg.norm(p_WE - end) <= TOLERANCE


def test_the_return_to_the_end_point_is_at_most_the_path_speed(line_path):
    # 30 mm past the end: β_s p_DC would be 60 mm/s; the return ramps from rest at
    # max_acceleration · T = 0.2 mm/s a tick up to v (50 ticks), and stays there.
    controller = _Converging()
    context = controller.CreateDefaultContext()
    _Fix(controller, context, line_path, [0.13, 0.0, 0.0])
    _Started(controller, context)
    for k in range(1, 71):
        np.testing.assert_allclose(
            controller.get_V_WE_desired_output_port().Eval(context),
            [0.0, 0.0, 0.0, -min(k * 0.05 * controller.period, SPEED), 0.0, 0.0],
            atol=1e-15)
        assert _Finished(controller, context) == 0.0
        context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))


@pytest.mark.parametrize("cls", [ClosestPointController, GuidingVectorFieldController])
def test_the_baselines_finish_only_with_the_tool_at_the_end_point(line_path, cls):
    # Their reference (the foot point; the field's parameter w) at rest at the end, the
    # tool 3 mm past it: they close in on the end point at gain · distance, and finish
    # once within the tolerance.
    controller = _Baseline(cls)
    context = controller.CreateDefaultContext()
    end = line_path.position(line_path.duration)
    for distance, finished in ((3e-3, 0.0), (TOLERANCE * 1.01, 0.0),
                               (TOLERANCE * 0.99, 1.0)):
        _Fix(controller, context, line_path, end + [distance, 0.0, 0.0])
        _Started(controller, context, reference=line_path.duration)
        assert _Finished(controller, context) == finished, distance
        # From rest the command ramps at max_acceleration · T a tick onto the law's
        # (the tool held where it is).
        v = np.zeros(3)
        law = [0.0, 0.0, 0.0] if finished else [-abs(BETA_S) * distance, 0.0, 0.0]
        for _ in range(40):
            V = controller.get_V_WE_desired_output_port().Eval(context)
            v = v if finished else _RampedReturn(v, law, 0.05 * controller.period)
            np.testing.assert_allclose(V[3:], v, atol=1e-15)
            context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
        np.testing.assert_allclose(v, law, atol=1e-15)


def test_the_closest_point_feed_forward_is_held_with_the_foot_point():
    # A quarter circle of 20 mm radius in the XY plane at 10 mm/s: the path's frame turns
    # at v/r = 0.5 rad/s about +Z_W. The tool 5 mm before the start along the start
    # tangent's back-extension, oriented as the path at s̄ = 0: the foot point is held at
    # the start, so the orientation feed-forward (ω_d(σ)·σ̇ with σ̇ the foot point's
    # rate) is zero, and with no error the whole ω is zero. At σ̇ = v(t)/v it was
    # 0.5 rad/s.
    theta = np.linspace(0.0, np.pi / 2, 13)
    path = DesiredPath.from_points(
        np.column_stack([0.02 * np.cos(theta), 0.02 * np.sin(theta), np.zeros(13)]), SPEED)
    controller = _Baseline(ClosestPointController)
    context = controller.CreateDefaultContext()
    start_tangent = path.velocity(0.0) / np.linalg.norm(path.velocity(0.0))
    p_WE = path.position(0.0) - 0.005 * start_tangent
    R_WE = RotationMatrix(DesiredToolRotation(path, 0.0, A_E, B_E))
    assert _Fix(controller, context, path, p_WE, R_WE) == 0.0
    _Started(controller, context)
    V = controller.get_V_WE_desired_output_port().Eval(context)
    # Rounding only: R_WE from the path's frame at s̄ = 0.
    np.testing.assert_allclose(V[:3], 0.0, atol=1e-9)


class _Loop:
    """A path that says it is closed, otherwise the path itself: for a DesiredPath
    without the ``closed`` property."""

    closed = True

    def __init__(self, path):
        self._path = path

    def __getattr__(self, name):
        if name == "_path":  # not yet set (copy.deepcopy builds one without __init__)
            raise AttributeError(name)
        return getattr(self._path, name)


@pytest.fixture(scope="module")
def loop():
    # A circle of 20 mm radius at 10 mm/s, starting and ending at (0.02, 0, 0).
    theta = np.linspace(0.0, 2.0 * np.pi, 25)
    path = DesiredPath.from_points(
        np.column_stack([0.02 * np.cos(theta), 0.02 * np.sin(theta), np.zeros(25)]), SPEED)
    return path if getattr(path, "closed", False) else _Loop(path)


@pytest.mark.parametrize("make", [_Converging, lambda: _Baseline(ClosestPointController)],
                         ids=["converging_path", "closest_point"])
def test_a_loop_finishes_after_the_whole_loop_at_its_end_point(loop, make):
    controller = make()
    context = controller.CreateDefaultContext()
    start = loop.position(0.0)
    np.testing.assert_allclose(loop.position(loop.duration), start, atol=1e-12)
    R_WE = RotationMatrix(DesiredToolRotation(loop, 0.0, A_E, B_E))
    # At t = 0 the tool sits on the end point (the start), foot point at s̄ = 0: not
    # finished, for as long as the ramp has not moved it (ticks at rest included).
    _Fix(controller, context, loop, start, R_WE, sbar_c=0.0)
    _Started(controller, context, long_ago=False)
    for _ in range(3):
        assert _Finished(controller, context) == 0.0
        context.SetDiscreteState(controller.EvalUniquePeriodicDiscreteUpdate(context))
    # The foot point has come round to s̄ = duration, the tool 3 mm outside the circle:
    # not finished (the foot point alone said so).
    _Fix(controller, context, loop, start + [0.003, 0.0, 0.0], R_WE, sbar_c=loop.duration)
    _Started(controller, context)
    assert _Finished(controller, context) == 0.0
    # ... and at the end point (within the convergence threshold), it is.
    _Fix(controller, context, loop, start + [0.0002, 0.0, 0.0], R_WE, sbar_c=loop.duration)
    assert _Finished(controller, context) == 1.0


@pytest.fixture(scope="module")
def gear_flank_run():
    # The shipped single flank: the tool starts 10 mm beside the start, before it, so
    # the foot point is held at s̄ = 0 for its first 0.34 s. travel tool_axis: the
    # direction law turns the tool onto t with ṫ fed forward, which is what is checked
    # (tool_plane translates along t at once and leaves the held start sooner).
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "gear_flank.yaml")
    scenario.controller.travel = "tool_axis"
    return SimulateScenario(scenario)


def test_the_gear_flank_feed_forward_is_the_rate_of_the_commanded_direction(
        gear_flank_run):
    # Over the first 1.5 s of the closed loop (the held foot point, its release, the
    # approach), the controller's tangent rate for the tool's measured motion
    # (CalcTangent at ṗ from the logged positions) against the rate of the commanded
    # direction d = t/|t| over the logged ticks. The central difference (d_{k+1} −
    # d_{k−1})/2h is the mean of ḋ over [t_{k−1}, t_{k+1}], off ḋ(t_k) by at most
    # h·sup|d̈| there, also across the release where ḋ jumps; ṗ likewise by h·sup|p̈|,
    # which reaches ḋ through |∂ḋ/∂ṗ| ≤ (|β_s| + |P̄'' − β_s P̄'| |P̄'| / |den|) / |t|
    # (|β_s| / |t| while held). sup|d̈|, sup|p̈|: the largest second differences around
    # the tick. With the interior ṡ̄_c while held the error was 40 times the bound.
    result = gear_flank_run
    log, path, controller = result.log, result.built.path, result.built.controller
    beta_s = result.built.scenario.controller.beta_s
    t = np.asarray(log.t)
    count = int(np.searchsorted(t, 1.5)) + 3
    t = t[:count]
    h = t[1] - t[0]
    np.testing.assert_allclose(np.diff(t), h, rtol=1e-9)
    sbar_c = np.asarray(log.sbar_c).ravel()[:count]
    p_DC = np.asarray(log.p_DC_W)[:count]
    p_WE = np.asarray(log.p_WE)[:count]
    assert np.count_nonzero(sbar_c == 0.0) * h > 0.3  # held for over 0.3 s
    p_dot = np.gradient(p_WE, t, axis=0)
    d = np.zeros((count, 3))
    d_dot = np.zeros((count, 3))
    gain = np.zeros(count)
    for k in range(count):
        tangent, _ = controller.CalcTangent(path, sbar_c[k], p_DC[k], p_dot[k])
        norm = np.linalg.norm(tangent.t)
        d[k] = tangent.t / norm
        d_dot[k] = (tangent.t_dot - d[k] * (d[k] @ tangent.t_dot)) / norm
        dP, ddP = path.velocity(sbar_c[k]), path.acceleration(sbar_c[k])
        sensitivity = 0.0
        if tangent.sbar_c_dot != 0.0:
            sensitivity = (np.linalg.norm(ddP - beta_s * dP) * np.linalg.norm(dP)
                           / abs(dP @ dP - p_DC[k] @ ddP))
        gain[k] = (abs(beta_s) + sensitivity) / norm
    numeric = (d[2:] - d[:-2]) / (2 * h)  # at ticks 1 .. count − 2
    d_second = np.linalg.norm(d[2:] - 2 * d[1:-1] + d[:-2], axis=1) / h**2
    p_second = np.linalg.norm(p_WE[2:] - 2 * p_WE[1:-1] + p_WE[:-2], axis=1) / h**2
    ticks = np.arange(2, count - 2)
    around = [ticks - 2, ticks - 1, ticks]  # second differences at k − 1, k, k + 1
    bound = h * (np.max(d_second[around], axis=0)
                 + gain[ticks] * np.max(p_second[around], axis=0))
    error = np.linalg.norm(d_dot[ticks] - numeric[ticks - 1], axis=1)
    worst = int(np.argmax(error / bound))
    assert np.all(error <= bound), (
        f"t = {t[ticks[worst]]:.3f} s: |ḋ − Δd/2h| = {error[worst]:.3g} rad/s > "
        f"{bound[worst]:.3g}")
    # The feed-forward matters here: the direction turns at up to 0.2 rad/s.
    assert np.max(np.linalg.norm(numeric, axis=1)) > 0.15


def test_a_start_offset_longer_than_the_path_ends_at_the_end_point(tmp_path):
    # A 3 mm line and the tool 5 mm above its start: the foot point reaches the end long
    # before the tool reaches the path. The run is completed only once the tool has come
    # back to the end point, within the convergence threshold (it was called completed
    # 1.94 mm above it, when the finish allowed 2 mm).
    points = np.column_stack([np.full(5, 0.40), np.linspace(0.0, 0.003, 5),
                              np.full(5, 0.12)])
    np.savetxt(tmp_path / "short.csv", points, delimiter=",", header="x,y,z", comments="")
    scenario = LoadScenario(data=f"""
path: {{source: file, file: {tmp_path / 'short.csv'}, speed: 0.005}}
workpiece: none
start_offset: [0.0, 0.0, 0.005]
""")
    result = SimulateScenario(scenario, save_figures=False)
    metrics = result.metrics
    assert metrics["path_completed"] is True
    assert metrics["final_position_error_m"] <= 0.5e-3
