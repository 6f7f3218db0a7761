"""Paths of simple shapes with closed forms: a helix, a path over a step (its vertical
stretch) and a plain serpentine raster, each testing one thing a workpiece path can ask
of the path library and the controller (length, a vertical face, close passes).
"""

import math

import numpy as np

from drake_pathfollow.path.argument_checks import finite, integer, point_count, positive
from drake_pathfollow.path.path_pieces import (
    arc_piece,
    join_with_fillets,
    line_piece,
    pieces_at,
    resample_by_length,
    sample_pieces,
    serpentine_pieces,
    unit_vectors,
)


def helix_length(*, radius: float = 0.04, pitch: float = 0.02, turns: float = 2.0) -> float:
    """Closed-form length of the helix: turns · sqrt((2π r)² + pitch²), m."""
    radius = positive("radius", radius)
    pitch = positive("pitch", pitch)
    turns = positive("turns", turns)
    return turns * math.hypot(2 * math.pi * radius, pitch)


def helix(*, radius: float = 0.04, pitch: float = 0.02, turns: float = 2.0,
          num_points: int | None = None, point_spacing: float = 0.003,
          start_angle_deg: float = 0.0):
    """A right-handed helix on the cylinder of the given radius about +Z_P, rising from
    z = 0: p(φ) = (r cos φ, r sin φ, pitch φ / 2π), φ from the start angle over
    ``turns`` turns. Normals are radial outward (r cos φ, r sin φ, 0)/r. Points are
    uniform in φ, hence in arc length.

    Args:
        radius: cylinder radius, m.
        pitch: rise per turn, m.
        turns: number of turns (any positive number).
        num_points: number of control points (≥ 4); default: from point_spacing.
        point_spacing: largest distance between control points when num_points is
            not given, m.
        start_angle_deg: polar angle of the first point, degrees.
    """
    length = helix_length(radius=radius, pitch=pitch, turns=turns)
    # Within a turn first: a start angle of 1e300 deg absorbed every φ step in its
    # round-off (170 equal points, "zero total length", a new user's fuzz).
    start = math.radians(math.fmod(finite("start_angle_deg", start_angle_deg), 360.0))
    if num_points is None:
        point_spacing = positive("point_spacing", point_spacing)
        count = point_count(
            length / point_spacing + 1,
            f"turns {turns:g}, radius {radius:g} m, pitch {pitch:g} m and point_spacing "
            f"{point_spacing:g} m")
    else:
        count = integer("num_points", num_points, 4)
        point_count(count, f"num_points {count}")
    phi = start + np.linspace(0.0, 2 * math.pi * float(turns), count)
    radial = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(count)])
    points = float(radius) * radial
    points[:, 2] = float(pitch) * (phi - start) / (2 * math.pi)
    return points, radial


def vertical_stretch(*, top_length: float = 0.06, drop: float = 0.05,
                     bottom_length: float = 0.06, bend_radius: float = 0.01,
                     point_spacing: float = 0.003, y: float = 0.0):
    """A path over a step: along its top face, down its vertical face (travel along
    -Z_P), then along the lower face, in the plane y = const, with rounded bends.

    The step's vertical face is the plane x = 0 facing -X_P (toward a robot standing at
    -X_P), its top face at z = drop for x > 0, its lower face z = 0 for x < 0. The path
    runs from x = top_length on the top face toward -X_P, round the convex edge (radius
    bend_radius), straight down, round the concave corner (the same radius) and on to
    x = -bottom_length. Normals: +Z_P on the top and bottom faces, -X_P on the vertical
    face, rotating with the bends (outward of the convex round, toward the centre of
    the concave fillet).

    Args:
        top_length, bottom_length: extent of the top / lower face run from the vertical
            face, m (must exceed bend_radius).
        drop: height of the vertical face, m (must exceed 2 bend_radius).
        bend_radius: radius of both bends, m.
        point_spacing: largest distance between control points, m.
        y: the plane of the path, m.
    """
    top_length = positive("top_length", top_length)
    drop = positive("drop", drop)
    bottom_length = positive("bottom_length", bottom_length)
    r = positive("bend_radius", bend_radius)
    point_spacing = positive("point_spacing", point_spacing)
    y = finite("y", y)
    if top_length <= r:
        raise ValueError(f"top_length ({top_length} m) must exceed bend_radius ({r} m)")
    if bottom_length <= r:
        raise ValueError(f"bottom_length ({bottom_length} m) must exceed bend_radius "
                         f"({r} m)")
    if drop <= 2 * r:
        raise ValueError(f"drop ({drop} m) must exceed 2 bend_radius ({2 * r} m)")
    if point_spacing > r / 2:
        raise ValueError(f"point_spacing {point_spacing} m must be at most half of "
                         f"bend_radius ({r} m) to resolve the bends")
    point_count((top_length + drop + bottom_length) / point_spacing + 1,
                f"top_length {top_length:g} m, drop {drop:g} m, bottom_length "
                f"{bottom_length:g} m and point_spacing {point_spacing:g} m")
    # Planar pieces in the (x, z) plane.
    pieces = [
        line_piece((top_length, drop), (r, drop)),
        arc_piece((r, drop - r), r, math.pi / 2, math.pi),
        line_piece((0.0, drop - r), (0.0, r)),
        arc_piece((-r, r), r, 0.0, -math.pi / 2),
        line_piece((-r, 0.0), (-bottom_length, 0.0)),
    ]
    xz = sample_pieces(pieces, point_spacing)
    points = np.column_stack([xz[:, 0], np.full(len(xz), y), xz[:, 1]])
    normals = np.zeros_like(points)
    x, z = xz[:, 0], xz[:, 1]
    top, convex = x >= r, (x < r) & (x > 0) & (z > drop - r)
    face = (x <= 0) & (z <= drop - r) & (z >= r)
    normals[top] = [0.0, 0.0, 1.0]
    normals[face] = [-1.0, 0.0, 0.0]
    normals[convex] = unit_vectors(np.column_stack(
        [x[convex] - r, np.zeros(convex.sum()), z[convex] - (drop - r)]))
    concave = (x < 0) & (z < r) & (x > -r)
    normals[concave] = unit_vectors(np.column_stack(
        [-r - x[concave], np.zeros(concave.sum()), r - z[concave]]))
    bottom = ~(top | convex | face | concave)
    normals[bottom] = [0.0, 0.0, 1.0]
    return points, normals


def raster(*, passes: int = 5, pass_spacing: float = 0.002, pass_length: float = 0.04,
           point_spacing: float = 0.0005, curvature: float = 0.0):
    """A serpentine raster with passes close together, to test that projection never
    snaps to a neighbouring pass.

    Passes run along X_P (alternating direction), centred on P's origin, at y values
    ``pass_spacing`` apart, joined by semicircular U-turns of diameter pass_spacing
    beyond the pass ends. The surface is the plane z = 0 (curvature 0) or the gently
    curved cylinder z = (1/κ)(1 - sqrt(1 - (κ x)²)) of radius 1/|κ| with its axis along
    Y_P, touching z = 0 along the Y_P axis (κ > 0: a trough, κ < 0: a bump); normals
    point to the +Z_P side.

    Args:
        passes: number of passes (≥ 1).
        pass_spacing: distance between passes, m.
        pass_length: length of each straight pass along X_P, m.
        point_spacing: largest distance between control points, m (at most a quarter
            of pass_spacing so the U-turns are resolved).
        curvature: κ, 1/m, of the surface across the passes (|κ| x must stay < 1 over
            the path); 0 for a plane; negative curves down (a convex bump).
    """
    passes = integer("passes", passes, 1)
    pass_spacing = positive("pass_spacing", pass_spacing)
    pass_length = positive("pass_length", pass_length)
    point_spacing = positive("point_spacing", point_spacing)
    kappa = finite("curvature", curvature)
    if passes > 1 and point_spacing > pass_spacing / 4:
        raise ValueError(f"point_spacing {point_spacing} m must be at most a quarter of "
                         f"pass_spacing ({pass_spacing} m) to resolve the U-turns")
    half = pass_length / 2
    reach = half + pass_spacing / 2
    if abs(kappa) * reach >= 0.5:
        raise ValueError(f"curvature {kappa} 1/m is too large for a path reaching "
                         f"{reach} m from the axis (needs |curvature| x < 0.5)")
    # Before the pieces: one a pass, so passes 1e9 alone would take minutes.
    point_count((passes * pass_length + (passes - 1) * math.pi * pass_spacing / 2)
                / point_spacing + 1,
                f"passes {passes}, pass_length {pass_length:g} m, pass_spacing "
                f"{pass_spacing:g} m and point_spacing {point_spacing:g} m")
    half_width = (passes - 1) * pass_spacing / 2
    pieces = serpentine_pieces(-half, half, np.linspace(-half_width, half_width, passes))
    total = sum(piece.length for piece in pieces)

    def on_surface(s):
        xy = pieces_at(pieces, np.atleast_1d(s))
        x = xy[:, 0]
        if kappa == 0:
            z = np.zeros_like(x)
            normals = np.tile([0.0, 0.0, 1.0], (len(x), 1))
        else:
            root = np.sqrt(1 - (kappa * x) ** 2)
            z = (1 - root) / kappa
            # Gradient dz/dx = κ x / sqrt(1 - (κ x)²); normal (-dz/dx, 0, 1) normalised.
            normals = unit_vectors(np.column_stack([-kappa * x / root, np.zeros_like(x),
                                                    np.ones_like(x)]))
        return np.column_stack([xy, z]), normals

    s = resample_by_length(lambda s: on_surface(s)[0], total, point_spacing,
                           dense_step=point_spacing / 50)
    return on_surface(s)


def saddle_bends(*, leg_length: float = 0.03, bend_radius: float = 0.0045,
                 bend_angle: float = 1.5708, saddle_radius: float = 0.15,
                 point_spacing: float = 0.0005):
    """A path over a saddle with two tight bends: three straight legs in the XY plane of
    P (along +X_P, then turned left by ``bend_angle``, then back to +X_P), joined by
    circular-blend fillets of radius ``bend_radius``, lifted onto the saddle
    z = (x² − y²) / (2 R) (R = ``saddle_radius``), normals from its gradient.

    The shape a new user tries first with ``simulate --points``: a turn of a few
    millimetres, where a tool that must yaw with the path slows down (its wrist turns at
    v / r) and a tool that translates within its plane need not.

    Args:
        leg_length: length of each of the three legs before filleting, m.
        bend_radius: fillet radius of the two bends, m.
        bend_angle: turn at each bend, rad, in (0, π/2·1.5].
        saddle_radius: R of the saddle surface, m (> the path's reach).
        point_spacing: largest distance between control points, m.
    """
    leg_length = positive("leg_length", leg_length)
    bend_radius = positive("bend_radius", bend_radius)
    bend_angle = positive("bend_angle", bend_angle)
    saddle_radius = positive("saddle_radius", saddle_radius)
    point_spacing = positive("point_spacing", point_spacing)
    if bend_angle > 0.75 * math.pi:
        raise ValueError(f"bend_angle {bend_angle} rad must be at most 3π/4")
    if point_spacing > bend_radius / 4:
        raise ValueError(f"point_spacing {point_spacing} m must be at most a quarter of "
                         f"bend_radius ({bend_radius} m) to resolve the bends")
    # The legs are at least the path's length; sampled at half the spacing below.
    point_count(3 * leg_length / (point_spacing / 2) + 1,
                f"leg_length {leg_length:g} m and point_spacing {point_spacing:g} m")
    c, s = math.cos(bend_angle), math.sin(bend_angle)
    corners = np.array([[0.0, 0.0], [leg_length, 0.0],
                        [leg_length * (1 + c), leg_length * s],
                        [leg_length * (2 + c), leg_length * s]])
    corners -= corners.mean(axis=0)
    reach = float(np.max(np.linalg.norm(corners, axis=1)))
    if reach >= 0.5 * saddle_radius:
        raise ValueError(f"saddle_radius {saddle_radius} m must exceed twice the path's "
                         f"reach ({reach:.4f} m)")
    pieces = join_with_fillets([line_piece(corners[i], corners[i + 1]) for i in range(3)],
                               [True, True, False], bend_radius)
    xy = sample_pieces(pieces, point_spacing / 2)

    def on_surface(xy):
        x, y = xy[:, 0], xy[:, 1]
        z = (x * x - y * y) / (2 * saddle_radius)
        normals = unit_vectors(np.column_stack([-x / saddle_radius, y / saddle_radius,
                                                np.ones_like(x)]))
        return np.column_stack([x, y, z]), normals

    points, _ = on_surface(xy)
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0),
                                                             axis=1))])
    count = max(4, math.ceil(length[-1] / point_spacing) + 1)
    uniform = np.linspace(0.0, length[-1], count)
    xy = np.column_stack([np.interp(uniform, length, xy[:, 0]),
                          np.interp(uniform, length, xy[:, 1])])
    return on_surface(xy)
