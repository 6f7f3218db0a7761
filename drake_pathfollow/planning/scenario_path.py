"""The desired path a scenario asks for, in the world frame."""

from pathlib import Path

import numpy as np
from drake_pathfollow.path import DesiredPath, LoadPoints
from drake_pathfollow.scenario import PoseFromConfig, Scenario


def ScenarioPoints(scenario: Scenario, *, base_dir: str | Path | None = None):
    """(points_W, normals_W or None) of the scenario's path, in the world frame W.

    Generated paths are expressed in the workpiece frame P and placed with ``X_WP``; a
    file's points are world-frame unless ``path.in_workpiece_frame``. A relative file
    name is taken relative to ``base_dir`` (the scenario file's folder) when given.
    """
    config = scenario.path
    if config.source == "file":
        filename = Path(config.file)
        if not filename.is_absolute() and base_dir is not None:
            filename = Path(base_dir) / filename
        points, normals = LoadPoints(filename)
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
        in_workpiece_frame = True
    points = np.asarray(points, dtype=float)
    if not config.use_normals:
        normals = None
    if in_workpiece_frame:
        X_WP = PoseFromConfig(scenario.X_WP)
        points = (X_WP.rotation().matrix() @ points.T).T + X_WP.translation()
        if normals is not None:
            normals = (X_WP.rotation().matrix() @ np.asarray(normals, dtype=float).T).T
    return points, normals


def MakeDesiredPath(scenario: Scenario, *, base_dir: str | Path | None = None) -> DesiredPath:
    """The scenario's desired path P̄(s̄) in W at the scenario's speed."""
    points, normals = ScenarioPoints(scenario, base_dir=base_dir)
    return DesiredPath.from_points(points, scenario.path.speed, normals=normals,
                                   tolerance=scenario.path.tolerance)


def _IntIfWhole(value):
    # YAML maps of floats carry counts (passes, points) as floats; generators want ints.
    return int(value) if float(value).is_integer() and abs(value) < 2**31 else value
