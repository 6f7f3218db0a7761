"""The figures of a synthetic run: every file is written, is a drawn PNG image, and plots
the run's data (each figure's lines against the log and the hand-computed errors)."""

from typing import ClassVar

import numpy as np
import pytest
from matplotlib import image
from matplotlib.colors import to_rgb

from drake_pathfollow.analysis import figures
from drake_pathfollow.analysis.figures import FIGURE_NAMES, SaveFigures
from drake_pathfollow.analysis.metrics import ComputeMetrics
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.analysis.run_log import RunLog

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def MakeArcRun():
    """A quarter circle of radius 0.1 m at v = 50 mm/s, approached from 5 mm above."""
    angles = np.linspace(0.0, np.pi / 2, 9)
    points = np.column_stack([0.4 + 0.1 * np.cos(angles), 0.1 * np.sin(angles),
                              np.full(len(angles), 0.3)])
    path = DesiredPath.from_points(points, 0.05)
    t = np.arange(0.0, path.duration + 0.3, 0.004)
    sbar = np.minimum(t, path.duration)
    offset = 5e-3 * np.exp(-4.0 * t) + 0.1e-3 * np.sin(2 * np.pi * 3 * t)
    p_WE = path.position(sbar) + offset[:, None] * np.array([0.0, 0.0, 1.0])
    count = len(t)
    errors = np.zeros((count, 5))
    # The offset is along +Z_W, perpendicular to the arc's plane z = 0.3 m, so the foot
    # point of p_WE is P̄(s̄) itself and the exact cross-track error is |offset|.
    errors[:, 2] = np.abs(offset)
    errors[:, 3] = 0.01 * np.exp(-3.0 * t)
    errors[:, 4] = 0.2 * np.exp(-5.0 * t)
    alpha = np.ones(count)
    alpha[200:260] = 0.8
    log = RunLog(
        t=t, q=np.zeros((count, 6)), v=np.zeros((count, 6)), p_WE=p_WE,
        R_WE=np.tile(np.eye(3), (count, 1, 1)), sbar_c=sbar,
        p_DC_W=p_WE - path.position(sbar), errors=errors,
        speed_command=np.where(t < path.duration, 0.05, 0.0),
        V_WE_desired=np.zeros((count, 6)), alpha=alpha, ik_status=np.zeros(count),
        q_command=np.zeros((count, 6)), v_command=np.zeros((count, 6)),
        limit_status=np.zeros((count, 6)), finished=(t > path.duration).astype(float),
        tick_compute_s=np.full(count, 1e-3), simulated_s=float(t[-1]), wall_s=1.0)
    return log, path


@pytest.mark.parametrize("with_metrics", [False, True])
def test_save_figures_writes_every_png(tmp_path, with_metrics):
    log, path = MakeArcRun()
    metrics = ComputeMetrics(log, path, stopping_distance=0.01) if with_metrics else None
    written = SaveFigures(log, path, tmp_path / "figures", metrics=metrics, title="arc")
    assert [p.name for p in written] == list(FIGURE_NAMES)
    for filename in written:
        data = filename.read_bytes()
        assert data.startswith(PNG_SIGNATURE), filename
        # A blank 840×600 canvas compresses to ~3 kB; a drawn figure is several times that.
        assert len(data) > 10_000, filename


class _RecordedFigure(figures.Figure):
    """matplotlib's Figure, remembering every instance made (the figures module makes
    one per PNG, in FIGURE_NAMES order) in the list ``made`` the test sets."""

    made: ClassVar[list] = []

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _RecordedFigure.made.append(self)


def _Lines(figure):
    (axes,) = figure.axes
    return {line.get_label(): line for line in axes.get_lines()}


def test_figures_plot_the_run(tmp_path, monkeypatch):
    log, path = MakeArcRun()
    monkeypatch.setattr(_RecordedFigure, "made", [])
    monkeypatch.setattr(figures, "Figure", _RecordedFigure)
    metrics = ComputeMetrics(log, path, stopping_distance=0.01)
    written = SaveFigures(log, path, tmp_path, metrics=metrics, title="arc")
    assert len(_RecordedFigure.made) == len(FIGURE_NAMES)
    made = dict(zip(FIGURE_NAMES, _RecordedFigure.made))
    t = log.t
    mm = 1e3

    # The images: 7 × 5 in at 120 dpi, not blank, and the colour of the measured data's
    # line is on the canvas (a 1 pt = 1.7 px line across the axes covers hundreds of
    # pixels; 100 of its colour within 0.06 leave room for antialiasing and overlaps).
    measured_line = {"path_3d.png": "tool trace p_WE", "path_top.png": "tool trace p_WE",
                     "cross_track.png": "|p_WE − P̄(s̄)|, exact projection",
                     "speed.png": "measured TCP speed",
                     "orientation_error.png": "direction error (travel axis vs tangent)",
                     "ik_alpha.png": None}  # its only line
    for filename, (name, figure) in zip(written, made.items()):
        pixels = image.imread(filename)[..., :3]
        assert pixels.shape == (600, 840, 3), name
        assert np.ptp(pixels) > 0.5, name  # not a uniform canvas
        drawn = np.mean(np.max(np.abs(pixels - 1.0), axis=-1) > 0.02)
        assert drawn > 0.02, name  # more than 2 % of it is not background white
        lines = figure.axes[0].get_lines()
        line = (_Lines(figure)[measured_line[name]] if measured_line[name] else lines[0])
        colour = np.array(to_rgb(line.get_color()))
        assert np.sum(np.all(np.abs(pixels - colour) < 0.06, axis=-1)) >= 100, name

    # Path views: the trace is p_WE in mm; the desired path runs from P̄(0) to P̄(end)
    # on the quarter circle of radius 100 mm about (400, 0) mm (the spline through 9 of
    # its points stays within 0.01 mm of it).
    trace = log.p_WE * mm
    top = _Lines(made["path_top.png"])
    np.testing.assert_array_equal(top["tool trace p_WE"].get_xydata(), trace[:, :2])
    desired = top["desired path P̄"].get_xydata()
    np.testing.assert_allclose(desired[[0, -1]], [path.position(0.0)[:2] * mm,
                                                  path.position(path.duration)[:2] * mm],
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(desired - [400.0, 0.0], axis=1), 100.0,
                               atol=1e-2)
    lines_3d = _Lines(made["path_3d.png"])
    np.testing.assert_array_equal(np.array(lines_3d["tool trace p_WE"].get_data_3d()).T,
                                  trace)

    # Cross-track: by hand |offset| (see MakeArcRun), in mm, from the exact projection
    # (Newton to ~1e-9 m) and from the logged controller column alike.
    offset = 5e-3 * np.exp(-4.0 * t) + 0.1e-3 * np.sin(2 * np.pi * 3 * t)
    cross = _Lines(made["cross_track.png"])
    exact = cross["|p_WE − P̄(s̄)|, exact projection"]
    np.testing.assert_array_equal(exact.get_xdata(), t)
    np.testing.assert_allclose(exact.get_ydata(), np.maximum(np.abs(offset), 1e-9) * mm,
                               rtol=0, atol=1e-9 * mm)
    np.testing.assert_allclose(cross["controller's |p_DC|"].get_ydata(),
                               np.maximum(np.abs(offset), 1e-9) * mm, rtol=0, atol=1e-15)

    # Speed: commanded as logged; measured is |ṗ| = sqrt(|P̄'|² + ż²), |P̄'| = v (to the
    # path's 1e-6) before the end and 0 after it. Central differences at h = 4 ms err by
    # |p'''| h²/6 ≲ 1 m/s³ · 1.6e-5 s² / 6 ≈ 3e-6 m/s; the two samples either side of the
    # kink at the path end and the one-sided end samples are left out.
    speed = _Lines(made["speed.png"])
    np.testing.assert_array_equal(speed["commanded speed"].get_ydata(),
                                  log.speed_command * mm)
    z_dot = -20e-3 * np.exp(-4.0 * t) + 0.1e-3 * 6 * np.pi * np.cos(6 * np.pi * t)
    along = np.where(t < path.duration, path.speed, 0.0)
    smooth = np.abs(t - path.duration) > 0.009
    smooth[[0, -1]] = False
    measured = speed["measured TCP speed"].get_ydata()
    np.testing.assert_allclose(measured[smooth],
                               np.sqrt(along ** 2 + z_dot ** 2)[smooth] * mm,
                               rtol=0, atol=1e-5 * mm)
    assert speed["target v"].get_ydata()[0] == pytest.approx(path.speed * mm)

    # Orientation errors in degrees and α, as logged, against time.
    orientation = _Lines(made["orientation_error.png"])
    np.testing.assert_allclose(
        orientation["direction error (travel axis vs tangent)"].get_ydata(),
        np.degrees(log.errors[:, 4]), rtol=1e-15)
    np.testing.assert_allclose(
        orientation["roll error (approach axis vs normal)"].get_ydata(),
        np.degrees(log.errors[:, 3]), rtol=1e-15)
    (alpha_line,) = made["ik_alpha.png"].axes[0].get_lines()
    np.testing.assert_array_equal(alpha_line.get_xdata(), t)
    np.testing.assert_array_equal(alpha_line.get_ydata(), log.alpha)


def test_the_3d_view_shows_all_of_a_flat_path_at_round_ticks():
    # A flat 20 x 8 mm path 120 mm up (z varies by 1 µm of rounding): every axis spans at
    # least a fifth of the largest span (4 mm for z), all the data inside the limits.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from drake_pathfollow.analysis.figures import _DrawPath3d

    s = np.linspace(0.0, 1.0, 50)
    path = np.column_stack([375 + 20 * s, -60 + 8 * s ** 2, 120 + 1e-3 * s])
    figure = plt.figure()
    try:
        _DrawPath3d(figure, path, path[::5], path + 0.1)
        axes = figure.axes[0]
        everything = np.vstack([path, path + 0.1])
        for limits, low, high in zip((axes.get_xlim(), axes.get_ylim(), axes.get_zlim()),
                                     everything.min(axis=0), everything.max(axis=0)):
            assert limits[0] < low and high < limits[1]
            assert limits[1] - limits[0] >= 0.2 * 20.1
    finally:
        plt.close(figure)
