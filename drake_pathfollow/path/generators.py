"""The path generators by name: the test paths over workpiece surfaces a scenario can ask
for, and what every generator returns.

Every generator returns ``(points, normals)``: (N, 3) float arrays, metres, expressed in
the workpiece frame P (origin at the workpiece reference point, +Z_P up, the surface the
tool faces on top). ``normals[k]`` is the unit outward normal of the surface at
``points[k]``; the tool approaches against it. The generators play the part of a scanner:
points are spaced a few millimetres apart along the path, and the path between them is
meant to be interpolated by a cubic spline (DESIGN.md §2), so every corner is rounded
with a radius well above the point spacing.

Sizes fit an ABB IRB 120 (reach 0.58 m) with the workpiece at about (0.35, -0.06, 0.10) m
from the robot base. The scenario names a generator through ``PathConfig.source`` and
passes ``generator_args``, all floats, so integer arguments accept integral floats.
:data:`GENERATORS` maps the names to the functions, which live with their workpiece:
:mod:`drake_pathfollow.path.blade`, :mod:`drake_pathfollow.path.gear` and
:mod:`drake_pathfollow.path.simple_paths`.
"""

from collections.abc import Callable

from drake_pathfollow.path.blade import blade_raster
from drake_pathfollow.path.gear import gear_flank, gear_tooth
from drake_pathfollow.path.simple_paths import helix, raster, saddle_bends, vertical_stretch

GENERATORS: dict[str, Callable] = {
    "blade_raster": blade_raster,
    "gear_flank": gear_flank,
    "gear_tooth": gear_tooth,
    "helix": helix,
    "vertical_stretch": vertical_stretch,
    "raster": raster,
    "saddle_bends": saddle_bends,
}
"""Generator name (``PathConfig.source``) -> function taking keyword arguments only."""
