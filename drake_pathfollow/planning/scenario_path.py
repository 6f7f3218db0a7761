"""The desired path a scenario asks for, in the world frame."""

from pathlib import Path

import numpy as np
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.path.points_io import LoadPointsAndLines
from drake_pathfollow.path.validation import NamingRows, RowNames
from drake_pathfollow.scenario import PoseFromConfig, Scenario


def ScenarioPoints(scenario: Scenario, *, base_dir: str | Path | None = None):
    """(points_W, normals_W or None) of the scenario's path, in the world frame W.

    Generated paths are expressed in the workpiece frame P and placed with ``X_WP``; a
    file's points are world-frame unless ``path.in_workpiece_frame``. A relative file
    name is taken relative to ``base_dir`` (the scenario file's folder) when given.
    """
    points, normals, _ = _PointsAndRows(scenario, base_dir)
    return points, normals


def MakeDesiredPath(scenario: Scenario, *, base_dir: str | Path | None = None) -> DesiredPath:
    """The scenario's desired path P̄(s̄) in W at the scenario's speed.

    For a points file, what DesiredPath.from_points refuses or warns about names the
    file and the rows as the user sees them (validation.NamingRows): a CSV's lines,
    an .npy's rows (from 0).
    """
    points, normals, rows = _PointsAndRows(scenario, base_dir)
    if rows is None:
        return DesiredPath.from_points(points, scenario.path.speed, normals=normals,
                                       tolerance=scenario.path.tolerance)
    with NamingRows(rows):
        try:
            return DesiredPath.from_points(points, scenario.path.speed, normals=normals,
                                           tolerance=scenario.path.tolerance)
        except ValueError as error:
            # The few messages that do not name the file yet (the tolerance's) do now.
            prefix = f"{rows.filename}: "
            if str(error).startswith(prefix):
                raise
            raise ValueError(f"{prefix}{error}") from error


def _PointsAndRows(scenario, base_dir):
    """(points_W, normals_W or None, validation.RowNames of the file or None)."""
    config = scenario.path
    rows = None
    if config.source == "file":
        filename = Path(config.file)
        if not filename.is_absolute() and base_dir is not None:
            filename = Path(base_dir) / filename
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
                f"path.generator_args {sorted(kwargs)} do not fit generator "
                f"'{config.source}': {e}") from e
        except ValueError as e:
            # The generator names the argument; the user needs to know it is one of
            # path.generator_args.
            raise ValueError(f"path.generator_args of generator '{config.source}': {e}"
                             ) from e
        in_workpiece_frame = True
    points = np.asarray(points, dtype=float)
    if not config.use_normals:
        normals = None
    if in_workpiece_frame:
        X_WP = PoseFromConfig(scenario.X_WP)
        points = (X_WP.rotation().matrix() @ points.T).T + X_WP.translation()
        if normals is not None:
            normals = (X_WP.rotation().matrix() @ np.asarray(normals, dtype=float).T).T
    return points, normals, rows


def _IntIfWhole(value):
    # YAML maps of floats carry counts (passes, points) as floats; generators want ints.
    return int(value) if float(value).is_integer() and abs(value) < 2**31 else value
