"""The figures of a run: path and tool trace, cross-track error, speed, orientation, α.

Drawn with matplotlib's object API on an Agg canvas (no pyplot, no display, no global
backend switch), so the figures can be made from tests, notebooks and headless runs
alike. Lengths are plotted in mm and angles in degrees, as in the paper's figures; the
data stay in SI units.
"""

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from drake_pathfollow.analysis.metrics import (
    CROSS_TRACK_COLUMN, DEFAULT_CONVERGE_THRESHOLD, DIRECTION_ERROR_COLUMN, ROLL_ERROR_COLUMN,
    TrackingSignals)
from drake_pathfollow.analysis.run_log import RunLog

FIGURE_NAMES = ("path_3d.png", "path_top.png", "cross_track.png", "speed.png",
                "orientation_error.png", "ik_alpha.png")

_MM = 1e3
_DPI = 120
# Samples of P̄ drawn per control point, and at least this many in all: enough for the
# spline to look smooth between the control points.
_PATH_SAMPLES_PER_POINT = 20
_PATH_SAMPLES_MINIMUM = 400
# A log-scale cross-track plot cannot show 0: errors below 1 nm are drawn at 1 nm.
_CROSS_TRACK_FLOOR = 1e-9

_PATH_STYLE = dict(color="tab:blue", linewidth=1.5, label="desired path P̄")
_TRACE_STYLE = dict(color="tab:red", linewidth=1.0, label="tool trace p_WE")
_STEADY_STYLE = dict(color="tab:green", alpha=0.12, label="steady window")


def SaveFigures(log: RunLog, path, out_dir, *, metrics=None, title="") -> list[Path]:
    """Writes FIGURE_NAMES into out_dir (created if needed); returns the paths written.

    Args:
        log: the run's RunLog.
        path: the DesiredPath it followed.
        out_dir: directory for the PNG files.
        metrics: ComputeMetrics' dict of the same run, optional: its steady window is
            shaded and its headline numbers go into the titles.
        title: prefix of every figure title (e.g. the scenario name).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    signals = TrackingSignals(log, path)
    t = np.asarray(log.t, dtype=float)
    prefix = f"{title}: " if title else ""
    metrics = metrics or {}
    sbar = np.linspace(0.0, path.duration,
                       max(_PATH_SAMPLES_MINIMUM,
                           _PATH_SAMPLES_PER_POINT * len(path.control_points)))
    path_points = path.position(sbar) * _MM
    trace = np.asarray(log.p_WE, dtype=float) * _MM
    control_points = path.control_points * _MM
    drawers = (
        lambda figure: _DrawPath3d(figure, path_points, control_points, trace),
        lambda figure: _DrawPathTop(figure, path_points, control_points, trace),
        lambda figure: _DrawCrossTrack(figure, t, signals, log, metrics),
        lambda figure: _DrawSpeed(figure, t, signals, log, path, metrics),
        lambda figure: _DrawOrientation(figure, t, log, metrics),
        lambda figure: _DrawAlpha(figure, t, log, metrics),
    )
    written = []
    for name, draw in zip(FIGURE_NAMES, drawers):
        figure = Figure(figsize=(7.0, 5.0), dpi=_DPI)
        FigureCanvasAgg(figure)
        headline = draw(figure)
        figure.suptitle(prefix + headline)
        figure.tight_layout()
        filename = out_dir / name
        figure.savefig(filename)
        written.append(filename)
    return written


def _DrawPath3d(figure, path_points, control_points, trace):
    axes = figure.add_subplot(projection="3d")
    axes.plot(*path_points.T, **_PATH_STYLE)
    axes.scatter(*control_points.T, s=12, color="black", label="control points")
    axes.plot(*trace.T, **_TRACE_STYLE)
    axes.scatter(*trace[0], s=40, marker="o", color="tab:orange", label="tool start")
    axes.scatter(*path_points[-1], s=60, marker="*", color="tab:purple", label="path end")
    axes.set_xlabel("x_W (mm)")
    axes.set_ylabel("y_W (mm)")
    axes.set_zlabel("z_W (mm)")
    # Equal scale on the three axes, or a shallow path looks like a steep one; but an
    # axis spanning under a fifth of the largest is stretched to a fifth, so that a flat
    # path's height (and the tool's approach to it) stays readable.
    everything = np.vstack([path_points, trace])
    span = np.ptp(everything, axis=0)
    shown = np.maximum(span, 0.2 * max(span.max(), 1e-9))
    axes.set_box_aspect(shown.copy())  # matplotlib scales the array it is given in place
    # The stretched axis shows the span it is drawn at, round ticks and all: its data
    # alone (a flat part's micrometres of rounding) would be ticked in 0.00025 mm steps
    # under an offset ("+1.2e2") that sits on the axis label.
    middle = 0.5 * (everything.min(axis=0) + everything.max(axis=0))
    for set_limits, centre, half in zip((axes.set_xlim, axes.set_ylim, axes.set_zlim),
                                        middle, 0.525 * shown):  # 5 % margin
        set_limits(centre - half, centre + half)
    for axis in (axes.xaxis, axes.yaxis, axes.zaxis):
        axis.set_major_locator(MaxNLocator(5))
        axis.get_major_formatter().set_useOffset(False)
    axes.legend(loc="upper left", fontsize="small")
    return "desired path and tool trace"


def _DrawPathTop(figure, path_points, control_points, trace):
    axes = figure.add_subplot()
    axes.plot(path_points[:, 0], path_points[:, 1], **_PATH_STYLE)
    axes.plot(control_points[:, 0], control_points[:, 1], "k.", markersize=4,
              label="control points")
    axes.plot(trace[:, 0], trace[:, 1], **_TRACE_STYLE)
    axes.plot(*path_points[0, :2], "s", markersize=10, markerfacecolor="none",
              color="tab:blue", label="path start")
    axes.plot(*trace[0, :2], "o", color="tab:orange", label="tool start")
    axes.plot(*path_points[-1, :2], "*", markersize=12, color="tab:purple", label="path end")
    axes.set_xlabel("x_W (mm)")
    axes.set_ylabel("y_W (mm)")
    axes.set_aspect("equal", adjustable="datalim")
    axes.grid(True, alpha=0.3)
    axes.legend(loc=_LegendLocation(axes), fontsize="small")
    return "top view (x–y)"


# Beyond this many plotted points matplotlib's "best" legend placement (a search over
# every point) takes seconds and warns; a fixed corner then.
_BEST_LEGEND_POINTS = 100_000


def _LegendLocation(axes) -> str:
    points = sum(len(line.get_xdata()) for line in axes.get_lines())
    return "best" if points <= _BEST_LEGEND_POINTS else "upper right"


def _ShadeSteadyWindow(axes, metrics):
    window = metrics.get("steady_window_s")
    if window:
        axes.axvspan(window[0], window[1], **_STEADY_STYLE)
    ramp_out = metrics.get("ramp_out_start_s")
    if ramp_out is not None:
        axes.axvline(ramp_out, color="tab:green", linestyle="--", linewidth=0.8,
                     label="ramp-out start")


def _DrawCrossTrack(figure, t, signals, log, metrics):
    axes = figure.add_subplot()
    _ShadeSteadyWindow(axes, metrics)
    axes.semilogy(t, np.maximum(signals.cross_track, _CROSS_TRACK_FLOOR) * _MM,
                  color="tab:red", label="|p_WE − P̄(s̄)|, exact projection")
    logged = np.asarray(log.errors, dtype=float)[:, CROSS_TRACK_COLUMN]
    axes.semilogy(t, np.maximum(logged, _CROSS_TRACK_FLOOR) * _MM, color="tab:gray",
                  linestyle="--", linewidth=0.8, label="controller's |p_DC|")
    threshold = metrics.get("converge_threshold_m", DEFAULT_CONVERGE_THRESHOLD)
    axes.axhline(threshold * _MM, color="black", linestyle=":", label="convergence threshold")
    axes.set_xlabel("time (s)")
    axes.set_ylabel("cross-track error (mm, log scale)")
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(loc=_LegendLocation(axes), fontsize="small")
    rms, peak = metrics.get("cross_track_rms_m"), metrics.get("cross_track_max_m")
    if rms is not None and peak is not None:
        return f"cross-track error (steady rms {rms * _MM:.4g} mm, max {peak * _MM:.4g} mm)"
    return "cross-track error"


def _DrawSpeed(figure, t, signals, log, path, metrics):
    axes = figure.add_subplot()
    _ShadeSteadyWindow(axes, metrics)
    axes.plot(t, signals.speed * _MM, color="tab:red", label="measured TCP speed")
    axes.plot(t, np.asarray(log.speed_command, dtype=float) * _MM, color="tab:blue",
              linestyle="--", label="commanded speed")
    axes.axhline(path.speed * _MM, color="black", linestyle=":", label="target v")
    axes.set_xlabel("time (s)")
    axes.set_ylabel("speed (mm/s)")
    axes.grid(True, alpha=0.3)
    axes.legend(loc=_LegendLocation(axes), fontsize="small")
    mean, std = metrics.get("speed_mean_mps"), metrics.get("speed_std_mps")
    if mean is not None and std is not None:
        return f"tool speed (steady {mean * _MM:.4g} ± {std * _MM:.2g} mm/s)"
    return "tool speed"


def _DrawOrientation(figure, t, log, metrics):
    axes = figure.add_subplot()
    _ShadeSteadyWindow(axes, metrics)
    errors = np.degrees(np.asarray(log.errors, dtype=float))
    axes.plot(t, errors[:, DIRECTION_ERROR_COLUMN], color="tab:red",
              label="direction error (travel axis vs tangent)")
    axes.plot(t, errors[:, ROLL_ERROR_COLUMN], color="tab:blue",
              label="roll error (approach axis vs normal)")
    axes.set_xlabel("time (s)")
    axes.set_ylabel("angle (deg)")
    axes.grid(True, alpha=0.3)
    axes.legend(loc=_LegendLocation(axes), fontsize="small")
    peak = metrics.get("orientation_error_max_rad")
    if peak is not None:
        return f"orientation errors (steady max direction error {np.degrees(peak):.3g}°)"
    return "orientation errors"


def _DrawAlpha(figure, t, log, metrics):
    axes = figure.add_subplot()
    axes.plot(t, np.asarray(log.alpha, dtype=float), color="tab:purple")
    axes.set_ylim(-0.05, 1.05)
    axes.set_xlabel("time (s)")
    axes.set_ylabel("α (1 = full commanded speed)")
    axes.grid(True, alpha=0.3)
    lowest = metrics.get("ik_alpha_min")
    if lowest is not None:
        return f"differential IK speed scaling α (min {lowest:.3g})"
    return "differential IK speed scaling α"
