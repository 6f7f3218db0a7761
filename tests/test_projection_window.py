"""The projection window in arc length (issue #11): on a 2 mm raster the Projector's foot
point follows the tool tick by tick at 8, 100 and 200 mm/s and never jumps to a
neighbouring pass; the window's half-width is the rule's."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform

from drake_pathfollow.path import DesiredPath
from drake_pathfollow.path.simple_paths import raster
from drake_pathfollow.systems.projector import Projector

PERIOD = 0.004  # s, the control tick
LATENCY = 0.018  # s: the along-track lag (or lead) is at most LATENCY·v
CROSS_TRACK = 5e-4  # m, sideways and along the normal
PASS_SPACING = 0.002  # m
TURN_RADIUS = PASS_SPACING / 2  # m, the U-turns are semicircles of diameter pass_spacing
PASS_LENGTH = 0.01  # m
PASSES = 5
SPEEDS = [0.008, 0.1, 0.2]  # m/s


@pytest.fixture(scope="module")
def raster_points():
    return raster(passes=PASSES, pass_spacing=PASS_SPACING, pass_length=PASS_LENGTH)


def RasterPath(raster_points, speed):
    points, normals = raster_points
    return DesiredPath.from_points(points, speed, normals=normals)


class ProjectorLoop:
    """The Projector system run by hand: one projection and one hint update per tick."""

    def __init__(self, path, window=None):
        self.projector = Projector(period=PERIOD, window=window)
        self.context = self.projector.CreateDefaultContext()
        self.projector.get_desired_path_input_port().FixValue(
            self.context, AbstractValue.Make(path))

    def Tick(self, p_WE):
        """s̄_c of the tool at p_WE, then the periodic update (s̄_c becomes the hint)."""
        self.projector.get_X_WE_measured_input_port().FixValue(
            self.context, AbstractValue.Make(RigidTransform(p_WE)))
        sbar = self.projector.get_sbar_c_output_port().Eval(self.context)[0]
        self.context.SetDiscreteState(
            self.projector.EvalUniquePeriodicDiscreteUpdate(self.context))
        return sbar


def Tool(path, sbar, along, sideways, normal):
    """Tool position with a tracking error about P̄(s̄): `along` on the tangent (< 0 lags),
    `sideways` on n × t and `normal` on the surface normal n, m."""
    tangent = path.velocity(sbar) / path.speed
    n = path.normal(sbar)
    return path.position(sbar) + along * tangent + sideways * np.cross(n, tangent) + normal * n


def Bounds(speed):
    """(largest foot-point step per tick, largest arc-length error of the foot point), m.

    Step: the tick's travel v·T, plus at most one U-turn (π R of path): a tool that cuts a
    U-turn (its along-track error ≥ R) may have its foot point go from one end of the
    turn to the other.
    Error about the reference P̄(s̄): on a pass the foot point lies the along-track error
    a from it (|a| ≤ LATENCY·v); in a U-turn the offset a·t + b·(n × t) puts it
    R·atan(|a|/(R − |b|)) < π R / 2 along the turn from it; entering or leaving a turn,
    at most the sum of both.
    Landing on another pass than across the turn being taken moves the foot point a pass
    length (10 mm) or more: beyond both bounds at every speed here.
    """
    step = speed * PERIOD + math.pi * TURN_RADIUS
    error = LATENCY * speed + math.pi * TURN_RADIUS / 2
    assert step < PASS_LENGTH and error < PASS_LENGTH  # the bounds catch a pass jump
    return step, error


def CheckRun(path, errors):
    """Drives a ProjectorLoop along `errors` (rows: s̄ of the reference point, along,
    sideways, normal) and checks the bounds at every tick."""
    step_bound, error_bound = Bounds(path.speed)
    loop = ProjectorLoop(path)
    previous = None
    for sbar, along, sideways, normal in errors:
        sbar_c = loop.Tick(Tool(path, sbar, along, sideways, normal))
        error = abs(sbar_c - sbar) * path.speed
        assert error <= error_bound, (
            f"v = {path.speed} m/s, s̄ = {sbar:.4f} s: foot point {error * 1e3:.2f} mm of "
            f"path from the tool's reference point (bound {error_bound * 1e3:.2f} mm)")
        if previous is not None:
            step = abs(sbar_c - previous) * path.speed
            assert step <= step_bound, (
                f"v = {path.speed} m/s, s̄ = {sbar:.4f} s: foot point jumped "
                f"{step * 1e3:.2f} mm of path in one tick (bound {step_bound * 1e3:.2f} mm)")
        previous = sbar_c


@pytest.mark.parametrize("speed", SPEEDS)
def test_foot_point_never_jumps_to_a_neighbouring_pass(raster_points, speed):
    # Today's fixed window of 0.25 s of s̄ holds 25 mm of path at 100 mm/s (50 mm at
    # 200 mm/s): more than two passes and their turns, and where a tool cutting a U-turn
    # is nearer another pass its foot point jumps there. (At 8 mm/s it holds 2 mm and
    # does not jump; the same checks run there.)
    path = RasterPath(raster_points, speed)
    lag = LATENCY * speed
    # 1. The whole raster at the path speed, the tool lagging (or leading) by LATENCY·v,
    # or sweeping between both, with cross-track errors up to CROSS_TRACK swinging
    # sideways and along the normal.
    sbar = np.arange(0.0, path.duration, PERIOD)
    sideways = CROSS_TRACK * np.sin(2 * np.pi * sbar / 0.37)
    normal = CROSS_TRACK * np.cos(2 * np.pi * sbar / 0.23)
    for along in [-lag * np.ones_like(sbar), lag * np.ones_like(sbar),
                  lag * np.sin(2 * np.pi * sbar / 0.3)]:
        CheckRun(path, np.column_stack([sbar, along, sideways, normal]))
    # 2. 300 runs from random places on the raster: the tool starts on the path (the
    # first projection is global), its error ramps over 5 ticks to a random along-track
    # error within ±LATENCY·v and cross-track errors within ±CROSS_TRACK, then holds for
    # 10 ticks.
    rng = np.random.default_rng(20261216)
    ramp = np.concatenate([np.linspace(0.0, 1.0, 6), np.ones(10)])
    limits = np.array([lag, CROSS_TRACK, CROSS_TRACK])
    for _ in range(300):
        start = rng.uniform(0.0, path.duration - len(ramp) * PERIOD)
        error = rng.uniform(-1.0, 1.0, 3) * limits
        CheckRun(path, np.column_stack([start + PERIOD * np.arange(len(ramp)),
                                        ramp[:, None] * error]))


@pytest.mark.parametrize("speed, distance, expected", [
    # 3·v·T + 2·d, clamped to [1, 4] mm; T = 4 ms.
    (0.008, 2e-4, 1e-3),  # 0.096 + 0.4 = 0.496 mm: at least 1 mm
    (0.1, 2e-4, 1.6e-3),  # 1.2 + 0.4 mm
    (0.2, 2e-4, 2.8e-3),  # 2.4 + 0.4 mm
    (0.2, 1e-3, 4e-3),  # 2.4 + 2 = 4.4 mm: at most 4 mm
])
def test_window_half_width_is_the_rule(raster_points, speed, distance, expected):
    from drake_pathfollow.path.projection import WindowHalfWidth

    assert WindowHalfWidth(speed, PERIOD, distance) == pytest.approx(expected, rel=1e-12)
    # The Projector takes it from its period, the path speed and the last distance.
    path = RasterPath(raster_points, speed)
    loop = ProjectorLoop(path)
    assert loop.projector.Window(loop.context) is None  # the first projection is global
    middle = 0.5 * PASS_LENGTH / speed  # s̄ of the middle of the first pass
    p = Tool(path, middle, 0.0, 0.0, distance)
    loop.Tick(p)
    assert loop.projector.Window(loop.context) == pytest.approx(expected, rel=1e-9)
    # That window bounds the next foot point: the tool moved 4.5 mm on along its pass
    # (still 0.5 mm before its end), the foot point stops at the window's end.
    far = Tool(path, middle + 0.0045 / speed, 0.0, 0.0, distance)
    sbar_c = loop.Tick(far)
    # (To the projection's 1e-9 m: the foot points are exact to Newton's 1e-13 m.)
    assert (sbar_c - middle) * speed == pytest.approx(expected, abs=1e-9)


def test_window_is_in_metres(raster_points):
    path = RasterPath(raster_points, 0.1)
    hint = 0.5 * PASS_LENGTH / 0.1
    p = path.position(hint + 0.005 / 0.1)  # 5 mm on
    # A 2 mm window given in metres holds 2 mm of path (0.02 s of s̄ at 100 mm/s).
    foot = path.project(p, sbar_hint=hint, window=0.002)
    assert (foot.sbar - hint) * 0.1 == pytest.approx(0.002, abs=1e-9)
    # The Projector's window given in metres is used as it is.
    loop = ProjectorLoop(path, window=0.002)
    loop.Tick(path.position(hint))
    assert loop.projector.Window(loop.context) == 0.002
    assert (loop.Tick(p) - hint) * 0.1 == pytest.approx(0.002, abs=1e-9)
    with pytest.raises(ValueError, match=r"window must be a finite half-width > 0 m"):
        path.project(p, sbar_hint=hint, window=-0.001)
    with pytest.raises(ValueError, match=r"Projector: window must be a finite half-width"):
        Projector(window=0.0)


def test_a_run_begins_at_the_path_start_and_never_jumps_pass_however_far_off():
    # 7 passes 2 mm apart; the tool starts 10.4 mm across the passes from the start,
    # over the 6th pass: beyond the re-acquire distance (10 mm) from its foot point.
    # The global search took the pass under the tool (s = 376 of 439 mm: 86 % skipped,
    # "path completed"). A run starts at the start: the re-acquire waits until the tool
    # has once come within those 10 mm.
    from drake_pathfollow.path.projection import DEFAULT_REACQUIRE_DISTANCE

    points, normals = raster(passes=7, pass_spacing=PASS_SPACING, pass_length=0.06)
    path = DesiredPath.from_points(points, 0.008, normals=normals)
    loop = ProjectorLoop(path)
    start = path.position(0.0)
    across = np.cross(path.normal(0.0), path.velocity(0.0) / path.speed)
    # Which way the later passes lie.
    across *= np.sign((path.position(path.duration) - start) @ across)
    loop.projector.StartAtPathStart(loop.context, 0.0104)
    tool = start + 0.0104 * across
    assert np.linalg.norm(path.position(path.project(tool).sbar) - tool) < 1e-3
    # The tool closes in on the start: the foot point stays at the first pass.
    for distance in np.linspace(0.0104, 0.002, 20):
        sbar = loop.Tick(start + distance * across)
        assert sbar * path.speed < 2 * PASS_SPACING, (distance, sbar * path.speed)
    # Pushed back out beyond the re-acquire distance, over the 6th pass: the foot point
    # stays on the first pass, where the tool left it (a 15 mm push on the blade sent
    # it 100 mm along and back when the re-acquire ran after the first arrival).
    assert DEFAULT_REACQUIRE_DISTANCE < 0.0104
    for _ in range(5):
        sbar = loop.Tick(tool)
        assert sbar * path.speed < 2 * PASS_SPACING, sbar * path.speed


def test_the_metrics_project_as_the_run_does_a_start_and_a_push_beyond_10_mm():
    # The tool starts 10.4 mm across a 2 mm raster's passes from its start and comes
    # straight to it in 2 s, follows the first pass, is pushed 15 mm across the passes at
    # s = 20 mm and comes back. The metrics' re-projection re-acquired the pass under the
    # tool: an initial offset of 1.5 mm, an invented overshoot of 8.9 mm, a late
    # convergence, and a push "skipping" 200 mm of path.
    from drake_pathfollow.analysis.metrics import ComputeMetrics
    from drake_pathfollow.analysis.run_log import RunLog

    points, normals = raster(passes=7, pass_spacing=PASS_SPACING, pass_length=0.06)
    path = DesiredPath.from_points(points, 0.008, normals=normals)
    start = path.position(0.0)
    across = np.cross(path.normal(0.0), path.velocity(0.0) / path.speed)
    across *= np.sign((path.position(path.duration) - start) @ across)
    t = np.arange(0.0, 8.0, PERIOD)
    approach = t < 2.0
    sbar = np.where(approach, 0.0, (t - 2.0))  # then along the path at v
    p_WE = path.position(sbar) + np.where(approach, 1.0 - t / 2.0, 0.0)[:, None] * (
        0.0104 * across)
    pushed = (sbar * path.speed >= 0.02) & (sbar * path.speed < 0.025)
    p_WE[pushed] += 0.015 * across
    count = len(t)
    log = RunLog(t=t, q=np.zeros((count, 6)), v=np.zeros((count, 6)), p_WE=p_WE,
                 R_WE=np.tile(np.eye(3), (count, 1, 1)), sbar_c=np.zeros(count),
                 p_DC_W=np.zeros((count, 3)), errors=np.zeros((count, 5)),
                 speed_command=np.full(count, path.speed), V_WE_desired=np.zeros((count, 6)),
                 alpha=np.ones(count), ik_status=np.zeros(count),
                 q_command=np.zeros((count, 6)), v_command=np.zeros((count, 6)),
                 limit_status=np.zeros((count, 6)), finished=np.zeros(count),
                 tick_compute_s=np.zeros(1), simulated_s=float(t[-1]), wall_s=1.0)
    metrics = ComputeMetrics(log, path, stopping_distance=0.005)
    assert metrics["initial_offset_m"] == pytest.approx(0.0104, abs=1e-6)
    assert metrics["overshoot_m"] == pytest.approx(0.0, abs=1e-6)
    assert metrics["path_skipped_m"] == 0.0
    assert metrics["excursions"] == 1 and metrics["excursion_max_m"] == pytest.approx(
        0.015, abs=1e-6)
