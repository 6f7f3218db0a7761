"""The involute spur gear and its chamfering paths, in the workpiece frame P: origin on
the gear axis at the bottom face, the top face at z = face_width.

The radii and the involute come in closed form (ISO 53 full-depth profile, zero
backlash); :func:`gear_flank` and :func:`gear_tooth` are paths along the top edge, and
:func:`gear_outline` is the sharp outline the workpiece mesh is built from
(:mod:`drake_pathfollow.workpieces`).
"""

import math

import numpy as np

from drake_pathfollow.path.argument_checks import integer, point_count, positive
from drake_pathfollow.path.points_io import MAXIMUM_COORDINATE
from drake_pathfollow.path.path_pieces import (
    Piece,
    arc_piece,
    chain_piece,
    join_with_fillets,
    line_piece,
    mirror_piece,
    sample_pieces,
)


def base_radius(*, module: float = 0.004, teeth: int = 20,
                pressure_angle_deg: float = 20.0) -> float:
    """Base circle radius r_b = (m z / 2) cos α, m."""
    module = positive("module", module)
    teeth = integer("teeth", teeth, 6)
    alpha = math.radians(positive("pressure_angle_deg", pressure_angle_deg))
    if alpha >= math.pi / 4:
        raise ValueError(f"pressure_angle_deg must be < 45, got {pressure_angle_deg}")
    tip = module * (teeth / 2 + 1)
    if tip > MAXIMUM_COORDINATE:
        # The tooth keeps its size (about 2 modules deep) whatever the teeth: a gear
        # this large puts it kilometres from P, where round-off breaks the path.
        raise ValueError(
            f"module {module:g} m and teeth {teeth} make a gear of tip radius {tip:.3g} m, "
            f"more than the {MAXIMUM_COORDINATE:g} m a cell spans (module x (teeth/2 + 1) "
            "is the tip radius)")
    return module * teeth / 2 * math.cos(alpha)


def gear_radii(*, module: float = 0.004, teeth: int = 20,
               pressure_angle_deg: float = 20.0) -> dict[str, float]:
    """Standard full-depth radii (ISO 53 profile), m: pitch r_p = m z / 2, base
    r_b = r_p cos α, tip r_a = r_p + m, root r_f = r_p - 1.25 m."""
    r_b = base_radius(module=module, teeth=teeth, pressure_angle_deg=pressure_angle_deg)
    r_p = module * teeth / 2
    return {"pitch": r_p, "base": r_b, "tip": r_p + module, "root": r_p - 1.25 * module}


def involute_roll_angle_range(*, module: float = 0.004, teeth: int = 20,
                              pressure_angle_deg: float = 20.0) -> tuple[float, float]:
    """Roll angles (t_start, t_tip), rad, of the flank: it starts on the base circle
    (t = 0), or on the root circle when that lies outside the base circle, and ends on
    the tip circle; a point at roll angle t is at radius r_b sqrt(1 + t²)."""
    r = gear_radii(module=module, teeth=teeth, pressure_angle_deg=pressure_angle_deg)
    start = math.sqrt((r["root"] / r["base"]) ** 2 - 1) if r["root"] > r["base"] else 0.0
    return start, math.sqrt((r["tip"] / r["base"]) ** 2 - 1)


def involute_xy(t, r_b: float) -> np.ndarray:
    """Involute of the circle of radius r_b starting at (r_b, 0): (K, 2), m."""
    t = np.asarray(t, float)
    return r_b * np.column_stack([np.cos(t) + t * np.sin(t), np.sin(t) - t * np.cos(t)])


def _involute_piece(r_b: float, t_start: float, t_end: float) -> Piece:
    """The involute by arc length from roll angle t_start: s(t) = r_b (t² - t_start²)/2.
    Its derivative is r_b t (cos t, sin t), so the unit tangent is (cos t, sin t)."""
    s0 = r_b * t_start**2 / 2
    length = r_b * t_end**2 / 2 - s0

    def roll(s):
        return np.sqrt(2 * (np.asarray(s, float) + s0) / r_b)

    return Piece(length, lambda s: involute_xy(roll(s), r_b),
                 lambda s: np.column_stack([np.cos(roll(s)), np.sin(roll(s))]))


def _rotate_xy(xy: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return xy @ np.array([[c, s], [-s, c]])


def _tooth_pieces(module, teeth, pressure_angle_deg):
    """Sharp-cornered profile of the tooth whose first flank is the involute starting at
    polar angle 0, from the middle of the gap before it to the middle of the gap after
    it, counterclockwise. Returns the pieces, corner flags (True where the profile turns
    a corner) and the tooth centre angle."""
    r = gear_radii(module=module, teeth=teeth, pressure_angle_deg=pressure_angle_deg)
    t_start, t_tip = involute_roll_angle_range(module=module, teeth=teeth,
                                               pressure_angle_deg=pressure_angle_deg)
    alpha = math.radians(pressure_angle_deg)
    # Zero-backlash tooth: half its angular thickness at the pitch circle is π/(2z);
    # the flank reaches the pitch circle at polar angle inv α = tan α - α.
    center = math.tan(alpha) - alpha + math.pi / (2 * teeth)
    tip_angle = t_tip - math.atan(t_tip)
    if tip_angle >= center:
        raise ValueError(f"teeth ({teeth}) with pressure_angle_deg {pressure_angle_deg} "
                         "gives pointed teeth (no tip land)")
    flank = _involute_piece(r["base"], t_start, t_tip)
    gap_start = center - math.pi / teeth
    flank_base_angle = t_start - math.atan(t_start)
    pieces = [arc_piece((0, 0), r["root"], gap_start, flank_base_angle)]
    corners = [True]
    if r["root"] < r["base"]:
        # The involute starts radially on the base circle: a radial line below it joins
        # tangentially, no corner.
        pieces.append(line_piece((r["root"], 0.0), (r["base"], 0.0)))
        corners.append(False)
    pieces += [flank, arc_piece((0, 0), r["tip"], tip_angle, 2 * center - tip_angle)]
    corners += [True, True]
    mirrored = [mirror_piece(p, center) for p in reversed(pieces[:-1])]
    pieces += mirrored
    corners += list(reversed(corners[:-2])) + [False]
    return pieces, corners[: len(pieces)], center


def _gear_point_spacing(point_spacing, module) -> float:
    # A module-relative default keeps ~14 points on a flank of any size gear.
    if point_spacing is None:
        return positive("module", module) / 8
    return positive("point_spacing", point_spacing)


def _GearSizes(module, teeth, point_spacing) -> str:
    # The arguments a tooth's size and its number of points come from, for messages.
    return (f"module {float(module):g} m, teeth {int(teeth)} and point_spacing "
            f"{point_spacing:g} m")


def gear_flank(*, module: float = 0.004, teeth: int = 20,
               pressure_angle_deg: float = 20.0, face_width: float = 0.02,
               point_spacing: float | None = None):
    """One involute flank of a spur gear on its top face, from base (or root) to tip.

    The gear axis is +Z_P through P's origin, the bottom face at z = 0 and the top face at
    z = face_width. The flank is the involute x = r_b (cos t + t sin t),
    y = r_b (sin t - t cos t) for t in :func:`involute_roll_angle_range`, whose arc
    length from the base circle is s = r_b t²/2; points are uniform in s. The normals are
    the top-face normal +Z_P: the path is meant for chamfering the top edge, where the
    tool faces the top face (the flank's in-plane normal is (sin t, -cos t, 0)).

    Args:
        module: gear module, m (pitch radius = module · teeth / 2).
        teeth: number of teeth (≥ 6).
        pressure_angle_deg: pressure angle, degrees (0 < α < 45).
        face_width: gear thickness along Z_P, m.
        point_spacing: largest arc length between control points, m; default
            module / 8 (0.5 mm for the default 4 mm module).
    """
    face_width = positive("face_width", face_width)
    point_spacing = _gear_point_spacing(point_spacing, module)
    r_b = base_radius(module=module, teeth=teeth, pressure_angle_deg=pressure_angle_deg)
    t_start, t_tip = involute_roll_angle_range(module=module, teeth=teeth,
                                               pressure_angle_deg=pressure_angle_deg)
    flank = _involute_piece(r_b, t_start, t_tip)
    point_count(flank.length / point_spacing + 1, _GearSizes(module, teeth, point_spacing))
    xy = sample_pieces([flank], point_spacing)
    points = np.column_stack([xy, np.full(len(xy), face_width)])
    normals = np.tile([0.0, 0.0, 1.0], (len(xy), 1))
    return points, normals


def gear_tooth(*, module: float = 0.004, teeth: int = 20,
               pressure_angle_deg: float = 20.0, face_width: float = 0.02,
               point_spacing: float | None = None, fillet_radius: float | None = None):
    """A whole tooth outline on the top face: root arc, flank, tip land, other flank,
    root arc, as one path from the middle of one gap to the middle of the next.

    The tooth is the one whose first flank is :func:`gear_flank`. Corners (root circle
    to flank, flank to tip land) are rounded with quadratic blends tangent to both sides
    at the tangent points of a circular fillet of radius ``fillet_radius``, so a cubic
    spline through the points does not overshoot; the path cuts those corners by a
    fraction of the fillet radius and otherwise lies on the exact tooth outline. Normals
    are +Z_P, as in :func:`gear_flank`.

    Args:
        module, teeth, pressure_angle_deg, face_width, point_spacing: as in
            :func:`gear_flank`.
        fillet_radius: corner rounding radius, m, at least twice point_spacing;
            default module / 4 (1 mm for the default 4 mm module; ISO 53 allows a
            root fillet of 0.38 module).
    """
    face_width = positive("face_width", face_width)
    point_spacing = _gear_point_spacing(point_spacing, module)
    fillet_radius = (positive("module", module) / 4 if fillet_radius is None
                     else positive("fillet_radius", fillet_radius))
    base_radius(module=module, teeth=teeth, pressure_angle_deg=pressure_angle_deg)
    if point_spacing > fillet_radius / 2:
        raise ValueError(f"point_spacing {point_spacing} m must be at most half of "
                         f"fillet_radius ({fillet_radius} m) to resolve the fillets")
    pieces, corners, _ = _tooth_pieces(module, teeth, pressure_angle_deg)
    # Pieces that join without a corner (radial line into involute) become one, so a
    # fillet may reach across a short radial line into the involute.
    chains, chain = [], [pieces[0]]
    for piece, corner in zip(pieces[1:], corners[:-1]):
        if corner:
            chains.append(chain_piece(chain))
            chain = []
        chain.append(piece)
    chains.append(chain_piece(chain))
    rounded = join_with_fillets(chains, [True] * (len(chains) - 1) + [False], fillet_radius)
    point_count(sum(piece.length for piece in rounded) / point_spacing + 1,
                _GearSizes(module, teeth, point_spacing))
    xy = sample_pieces(rounded, point_spacing)
    points = np.column_stack([xy, np.full(len(xy), face_width)])
    return points, np.tile([0.0, 0.0, 1.0], (len(xy), 1))


def gear_outline(*, module: float = 0.004, teeth: int = 20,
                 pressure_angle_deg: float = 20.0, point_spacing: float | None = None):
    """The closed, sharp-cornered outline of the whole gear, counterclockwise, (K, 2) m,
    without the repeated first point. Its involute vertices are exactly the
    :func:`gear_flank` points of the same arguments (tooth 0) and their rotations."""
    point_spacing = _gear_point_spacing(point_spacing, module)
    pieces, _, _ = _tooth_pieces(module, teeth, pressure_angle_deg)
    tooth = []
    for piece in pieces:
        xy = sample_pieces([piece], point_spacing)
        tooth.append(xy[:-1])  # the next piece starts where this one ends
    tooth = np.concatenate(tooth)
    return np.concatenate([_rotate_xy(tooth, 2 * math.pi * k / teeth)
                           for k in range(teeth)])
