"""The desired path a scenario asks for, in the world frame."""

import contextlib
import dataclasses
import warnings
from pathlib import Path

import numpy as np
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.path.points_io import LoadPointsAndLines
from drake_pathfollow.path.smoothing import (
    MIN_SPACING_POINTS, OUTLIER_FACTOR, MedianSpacing, SmoothPoints)
from drake_pathfollow.path.validation import (
    CheckGivenNormals, IsClosed, NamingRows, RowNames)
from drake_pathfollow.scenario import (
    MAX_PATH_LIFT, PoseFromConfig, Scenario, ScenarioErrorPrefix, ScenarioPointsFile)


def PathLift(scenario: Scenario) -> float:
    """The scenario's path.lift, m (CheckScenario keeps it in [0, MAX_PATH_LIFT]; checked
    again for a scenario made in code)."""
    lift = scenario.path.lift
    if (isinstance(lift, bool) or not isinstance(lift, (int, float, np.integer, np.floating))
            or not 0.0 <= float(lift) <= MAX_PATH_LIFT):
        raise ValueError(f"path.lift must be a number in [0, {MAX_PATH_LIFT:g}] m (the "
                         f"path's offset along its normals, off the part), got {lift!r}")
    return float(lift)


def ScenarioPoints(scenario: Scenario, *, base_dir: str | Path | None = None):
    """(points_W, normals_W or None) of the scenario's path, in the world frame W.

    Generated paths are expressed in the workpiece frame P and placed with ``X_WP``; a
    file's points are world-frame unless ``path.in_workpiece_frame``. A relative file
    name is taken relative to ``base_dir`` (the scenario file's folder) when given.
    With ``path.lift`` > 0 the points are lifted off the part (LiftPoints).
    """
    points, normals, rows, _ = _SmoothedPointsAndRows(scenario, base_dir)
    lift = PathLift(scenario)
    if lift > 0:
        points = LiftPoints(points, normals, lift, scenario=scenario, rows=rows)
    return points, normals


def LiftPoints(points, normals, lift, *, scenario=None, rows=None):
    """Each control point moved ``lift`` (m) along its unit surface normal, off the
    material: p_i + lift n̂_i (DESIGN.md §2's control points, before any spline).

    The normals are the given ones (they point out of the material, as the generators'
    and CAD's do), or, without any (none in the file, or path.use_normals false), the
    normals the unlifted path gets (DesiredPath.normal: +Z_W's part across the path),
    taken at each point's s̄. An exact repeat of the point before it gets that point's
    normal (DesiredPath drops it). The lifted path is the surface's offset by ``lift``
    along the normal at every control point, on any part pose and from any source: a dry
    run that clears the part by exactly ``lift``, whose tool keeps the orientation of
    the real run.

    Args:
        points: (N, 3) control points in W, m.
        normals: (N, 3) normals in W (any length > 0) or None.
        lift: m, ≥ 0.
        scenario: for the path's speed and tolerance when the normals are computed.
        rows: validation.RowNames of a points file, to name its rows in messages.
    """
    points = np.asarray(points, dtype=float)
    if normals is None:
        speed = scenario.path.speed if scenario is not None else 1.0
        tolerance = scenario.path.tolerance if scenario is not None else 1e-6
        # Its warnings (a gap, a repeat) are the lifted path's too, said as that is built.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            path = _FromPoints(points, None, speed, tolerance, rows)
        kept = path.control_indices
        unit = np.empty_like(points)
        # Each input row takes the normal of the last kept row at or before it.
        owner = np.searchsorted(kept, np.arange(len(points)), side="right") - 1
        unit[:] = path.normal(path.control_sbar)[owner]
    else:
        normals = np.asarray(normals, dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = normals / np.linalg.norm(normals, axis=1)[:, None]
        # A zero normal is refused by the path's checks, which name its row.
        unit = np.where(np.isfinite(unit), unit, 0.0)
    lifted = points + lift * unit
    if IsClosed(points):
        # A loop stays one: its last point is its first, lifted along the first's normal
        # (as DesiredPath takes the first's normal for both).
        lifted[-1] = lifted[0]
    return lifted


def MakeDesiredPath(scenario: Scenario, *, base_dir: str | Path | None = None) -> DesiredPath:
    """The scenario's desired path P̄(s̄) in W at the scenario's speed.

    For a points file, what DesiredPath.from_points refuses or warns about names the
    file and the rows as the user sees them (validation.NamingRows): a CSV's lines,
    an .npy's rows (from 0).
    """
    points, normals, rows, smoothing = _SmoothedPointsAndRows(scenario, base_dir)
    lift = PathLift(scenario)
    if lift == 0:
        path = _FromPoints(points, normals, scenario.path.speed, scenario.path.tolerance,
                           rows)
        path.smoothing = smoothing
        return path
    lifted = LiftPoints(points, normals, lift, scenario=scenario, rows=rows)
    try:
        path = _FromPoints(lifted, normals, scenario.path.speed, scenario.path.tolerance,
                           rows)
        path.smoothing = (None if smoothing is None
                          else dataclasses.replace(smoothing, lift=lift))
        return path
    except ValueError as error:
        # A fault of the data itself is said as it would be without the lift (its
        # message raised here); else the lift made the path fail, and the message says so.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _FromPoints(points, normals, scenario.path.speed, scenario.path.tolerance,
                        rows)
        raise ValueError(f"{error} (with path.lift {lift:g} m: the path offset by "
                         f"{lift:g} m along its normals reverses where the part curves "
                         f"tighter than that; a smaller lift)") from error


def _FromPoints(points, normals, speed, tolerance, rows):
    """DesiredPath.from_points, naming the file's rows in its messages when from a file."""
    if rows is None:
        return DesiredPath.from_points(points, speed, normals=normals, tolerance=tolerance)
    with NamingRows(rows):
        try:
            return DesiredPath.from_points(points, speed, normals=normals,
                                           tolerance=tolerance)
        except ValueError as error:
            # The few messages that do not name the file yet (the tolerance's) do now.
            prefix = f"{rows.filename}: "
            if str(error).startswith(prefix):
                raise
            raise ValueError(f"{prefix}{error}") from error


def _SmoothedPointsAndRows(scenario, base_dir):
    """_PointsAndRows, the points (and normals) smoothed over ``path.smoothing``
    (path.smoothing.SmoothPoints), and its SmoothingReport (None without smoothing).

    Points that are not finite, or too few for a path, are left as they are: the path's
    own checks refuse them, naming their rows."""
    points, normals, rows = _PointsAndRows(scenario, base_dir)
    length = float(scenario.path.smoothing)
    if length == 0.0 or len(points) < 4 or not np.all(np.isfinite(points)):
        return points, normals, rows, None
    where = f"{rows.filename}: " if rows is not None else ScenarioErrorPrefix(scenario)
    if normals is not None:
        if not np.all(np.isfinite(normals)):
            return points, normals, rows, None
        # A zero or a flipped normal is the data's fault, named by its rows as given:
        # averaged with its neighbours it would no longer be seen.
        with NamingRows(rows) if rows is not None else contextlib.nullcontext():
            CheckGivenNormals(normals)
    smoothed, smoothed_normals, report = SmoothPoints(points, normals, length,
                                                      closed=IsClosed(points))
    if report.length > length:
        # SmoothPoints widened it to the least the points support.
        warnings.warn(
            f"{where}path.smoothing {length * 1e3:.3g} mm is less than "
            f"{MIN_SPACING_POINTS:g} of the points' spacings (a median "
            f"{MedianSpacing(points) * 1e3:.3g} mm apart), over which nothing is "
            f"averaged: they are smoothed over {report.length * 1e3:.3g} mm", stacklevel=2)
    if rows is not None:
        report = dataclasses.replace(report, farthest=rows.Name([report.farthest_index]))
    if report.outliers:
        farthest = report.farthest or f"point {report.farthest_index}"
        warnings.warn(
            f"{where}path.smoothing left {report.outliers} point(s) out as outliers (more "
            f"than {OUTLIER_FACTOR:g} times as far from their neighbours' running median "
            f"as the points around: dust, a reflection?); the farthest point, {farthest}, "
            f"is {report.deviation_max * 1e3:.3g} mm from the path", stacklevel=2)
    return smoothed, smoothed_normals, rows, report


def _PointsAndRows(scenario, base_dir):
    """(points_W, normals_W or None, validation.RowNames of the file or None)."""
    config = scenario.path
    rows = None
    if config.source == "file":
        filename = ScenarioPointsFile(scenario, base_dir)
        points, normals, lines = LoadPointsAndLines(filename)
        rows = RowNames(filename, lines)
        in_workpiece_frame = config.in_workpiece_frame
    else:
        # Imported here: the generators are only needed for generated paths.
        from drake_pathfollow.path.generators import GENERATORS

        generator = GENERATORS[config.source]
        kwargs = {key: _IntIfWhole(value) for key, value in config.generator_args.items()}
        try:
            points, normals = generator(**kwargs)
        except TypeError as e:
            raise ValueError(
                f"{ScenarioErrorPrefix(scenario)}path.generator_args {sorted(kwargs)} do "
                f"not fit generator '{config.source}': {e}") from e
        except ValueError as e:
            # The generator names the argument; the user needs to know it is one of
            # path.generator_args, and of which file.
            raise ValueError(f"{ScenarioErrorPrefix(scenario)}path.generator_args of "
                             f"generator '{config.source}': {e}") from e
        in_workpiece_frame = True
        _CheckGeneratedSize(scenario, np.asarray(points, dtype=float))
    points = np.asarray(points, dtype=float)
    if not config.use_normals:
        normals = None
    if in_workpiece_frame:
        X_WP = PoseFromConfig(scenario.X_WP)
        points = (X_WP.rotation().matrix() @ points.T).T + X_WP.translation()
        if normals is not None:
            normals = (X_WP.rotation().matrix() @ np.asarray(normals, dtype=float).T).T
    return points, normals, rows


def _CheckGeneratedSize(scenario, points_P) -> None:
    """A generated path within MAXIMUM_COORDINATE of the workpiece's origin, as a points
    file's must be: arguments that place it farther (a helix of radius 1e6) make a path
    whose coordinates swallow its own spacing in round-off."""
    from drake_pathfollow.path.points_io import MAXIMUM_COORDINATE

    largest = float(np.max(np.abs(points_P))) if points_P.size else 0.0
    if not largest <= MAXIMUM_COORDINATE:
        config = scenario.path
        raise ValueError(
            f"{ScenarioErrorPrefix(scenario)}path.generator_args of generator "
            f"'{config.source}' ({_Arguments(config.generator_args)}) make a path "
            f"reaching {largest:.3g} m from the workpiece's origin, more than the "
            f"{MAXIMUM_COORDINATE:g} m a cell spans")


def _Arguments(arguments) -> str:
    return ", ".join(f"{key} {value:g}" for key, value in arguments.items()) or "defaults"


def _IntIfWhole(value):
    # YAML maps of floats carry counts (passes, points) as floats; generators want ints.
    return int(value) if float(value).is_integer() and abs(value) < 2**31 else value
