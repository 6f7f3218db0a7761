"""Planar curves made of pieces, evaluated by arc length: the building blocks the path
generators lay their paths out with.

A :class:`Piece` is a smooth planar curve of known length evaluated by its arc length:
lines, circular arcs and quadratic-blend fillets, chained, mirrored and joined with
rounded corners (the generated paths are interpolated by a cubic spline, so every corner
is rounded with a radius well above the point spacing). The samplers place points at a
uniform arc-length spacing along pieces, or along any 3D curve a parameter describes.
"""

import math
from collections.abc import Callable

import numpy as np


def unit_vectors(vectors: np.ndarray) -> np.ndarray:
    """The vectors (..., n) scaled to unit length along the last axis."""
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


class Piece:
    """A smooth planar curve piece of known length, evaluated by its arc length."""

    def __init__(self, length: float, evaluate: Callable[[np.ndarray], np.ndarray],
                 tangent: Callable[[np.ndarray], np.ndarray]):
        self.length = float(length)
        self.evaluate = evaluate  # s (K,) in [0, length] -> xy (K, 2)
        self.tangent = tangent  # s (K,) -> unit tangent (K, 2)


def line_piece(start, end) -> Piece:
    """The straight segment from ``start`` to ``end`` (xy, m)."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    length = float(np.linalg.norm(end - start))
    direction = (end - start) / length
    return Piece(length,
                 lambda s: start + np.outer(s, direction),
                 lambda s: np.tile(direction, (len(np.atleast_1d(s)), 1)))


def arc_piece(center, radius: float, angle_start: float, angle_end: float) -> Piece:
    """Circular arc; counterclockwise when angle_end > angle_start."""
    center = np.asarray(center, float)
    sign = 1.0 if angle_end > angle_start else -1.0
    length = radius * abs(angle_end - angle_start)

    def evaluate(s):
        angle = angle_start + sign * np.asarray(s) / radius
        return center + radius * np.column_stack([np.cos(angle), np.sin(angle)])

    def tangent(s):
        angle = angle_start + sign * np.asarray(s) / radius
        return sign * np.column_stack([-np.sin(angle), np.cos(angle)])

    return Piece(length, evaluate, tangent)


def _quadratic_blend_piece(a, tangent_a, b, tangent_b) -> Piece:
    """The quadratic Bezier a -> b whose control point is where the tangent lines at a
    and b meet: a G1 fillet that leaves along the incoming tangent and arrives along the
    outgoing one. Evaluated by arc length through a dense table (its curvature is
    bounded, so 2000 samples resolve it to well below a micrometre)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    # a + λ t_a = b - μ t_b.
    lam, _ = np.linalg.solve(np.column_stack([tangent_a, tangent_b]), b - a)
    corner = a + lam * np.asarray(tangent_a, float)
    q = np.linspace(0.0, 1.0, 2001)

    def bezier(q):
        q = q[:, None]
        return (1 - q) ** 2 * a + 2 * (1 - q) * q * corner + q**2 * b

    def bezier_tangent(q):
        q = q[:, None]
        return unit_vectors(2 * (1 - q) * (corner - a) + 2 * q * (b - corner))

    table = bezier(q)
    cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(table, axis=0),
                                                                 axis=1))])
    return Piece(cumulative[-1],
                 lambda s: bezier(np.interp(s, cumulative, q)),
                 lambda s: bezier_tangent(np.interp(s, cumulative, q)))


def join_with_fillets(pieces: list[Piece], fillet_at_end: list[bool],
                      fillet_radius: float) -> list[Piece]:
    """Rounds the corner after piece i when ``fillet_at_end[i]``.

    The blend starts and ends at the tangent length d = r tan(Δ/2) of a circular fillet of
    radius r for the turn angle Δ, so it deviates from that circle by a fraction of r.
    """
    trimmed_start = [0.0] * len(pieces)
    trimmed_end = [0.0] * len(pieces)
    blends: list[Piece | None] = [None] * len(pieces)
    for i, fillet in enumerate(fillet_at_end):
        if not fillet:
            continue
        before, after = pieces[i], pieces[i + 1]
        t_in = before.tangent(np.array([before.length]))[0]
        t_out = after.tangent(np.array([0.0]))[0]
        turn = math.acos(float(np.clip(t_in @ t_out, -1.0, 1.0)))
        d = fillet_radius * math.tan(turn / 2)
        if d + trimmed_start[i] >= before.length or d >= after.length:
            raise ValueError(
                f"fillet_radius {fillet_radius} m is too large for a corner of "
                f"{math.degrees(turn):.1f} deg between pieces {i} and {i + 1}")
        trimmed_end[i] = d
        trimmed_start[i + 1] = d
        a = before.evaluate(np.array([before.length - d]))[0]
        b = after.evaluate(np.array([d]))[0]
        blends[i] = _quadratic_blend_piece(
            a, before.tangent(np.array([before.length - d]))[0],
            b, after.tangent(np.array([d]))[0])
    result = []
    for i, piece in enumerate(pieces):
        s0, s1 = trimmed_start[i], piece.length - trimmed_end[i]
        result.append(Piece(s1 - s0,
                            lambda s, p=piece, s0=s0: p.evaluate(np.asarray(s) + s0),
                            lambda s, p=piece, s0=s0: p.tangent(np.asarray(s) + s0)))
        if blends[i] is not None:
            result.append(blends[i])
    return result


def sample_pieces(pieces: list[Piece], spacing: float) -> np.ndarray:
    """Points along consecutive pieces at one uniform arc-length spacing (≤ spacing),
    at least 4 of them."""
    total = sum(piece.length for piece in pieces)
    count = max(4, math.ceil(total / spacing) + 1)
    return pieces_at(pieces, np.linspace(0.0, total, count))


# The largest dense table resample_by_length measures a length on: the generators ask
# 50 samples per control point (the shipped paths 4 500 to 40 000), and their largest
# paths (argument_checks.MAX_GENERATED_POINTS) would ask 25 million, a few GB of the
# surface's temporaries. Four samples per point still measure a smooth curve's length
# to (κ h)²/24 of it between samples.
_MAX_DENSE_SAMPLES = 1 << 21


def resample_by_length(evaluate: Callable[[np.ndarray], np.ndarray], parameter_end: float,
                       spacing: float, dense_step: float) -> np.ndarray:
    """Parameter values λ in [0, parameter_end] at uniform 3D arc length ≤ spacing of
    the curve ``evaluate(λ) -> (K, 3)``; the length is measured on a dense table of at
    most _MAX_DENSE_SAMPLES."""
    count = parameter_end / dense_step + 1
    dense = np.linspace(0.0, parameter_end, math.ceil(min(count, _MAX_DENSE_SAMPLES)))
    points = evaluate(dense)
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0),
                                                             axis=1))])
    count = max(4, math.ceil(length[-1] / spacing) + 1)
    return np.interp(np.linspace(0.0, length[-1], count), length, dense)


def serpentine_pieces(x_start: float, x_end: float, y_passes: np.ndarray) -> list[Piece]:
    """Straight passes along x at the given y, alternating direction, joined by
    semicircular U-turns of radius half the pass spacing beyond the pass ends."""
    pieces = []
    for k, y in enumerate(y_passes):
        forward = k % 2 == 0
        a, b = (x_start, x_end) if forward else (x_end, x_start)
        pieces.append(line_piece((a, y), (b, y)))
        if k + 1 < len(y_passes):
            radius = abs(y_passes[k + 1] - y) / 2
            center = (b, (y + y_passes[k + 1]) / 2)
            up = y_passes[k + 1] > y
            if forward:  # turn at the +x end, from -90 deg to +90 deg (or back)
                angles = (-math.pi / 2, math.pi / 2) if up else (math.pi / 2, -math.pi / 2)
            else:  # turn at the -x end, through 180 deg
                angles = (-math.pi / 2, -3 * math.pi / 2) if up else (
                    math.pi / 2, 3 * math.pi / 2)
            pieces.append(arc_piece(center, radius, *angles))
    return pieces


def pieces_at(pieces: list[Piece], s: np.ndarray, what: str = "evaluate") -> np.ndarray:
    """The points (``what="evaluate"``) or unit tangents (``"tangent"``) at arc lengths
    ``s`` along the consecutive pieces."""
    lengths = np.array([p.length for p in pieces])
    starts = np.concatenate([[0.0], np.cumsum(lengths)])
    index = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(pieces) - 1)
    xy = np.empty((len(s), 2))
    for i, piece in enumerate(pieces):
        mask = index == i
        if np.any(mask):
            xy[mask] = getattr(piece, what)(np.clip(s[mask] - starts[i], 0.0, piece.length))
    return xy


def chain_piece(pieces: list[Piece]) -> Piece:
    """Consecutive pieces as one piece (for pieces joined without a corner)."""
    if len(pieces) == 1:
        return pieces[0]
    return Piece(
        sum(p.length for p in pieces),
        lambda s: pieces_at(pieces, np.atleast_1d(np.asarray(s, float))),
        lambda s: pieces_at(pieces, np.atleast_1d(np.asarray(s, float)), "tangent"))


def mirror_piece(piece: Piece, axis_angle: float) -> Piece:
    """The piece mirrored about the line through the origin at ``axis_angle``, run
    backwards (so a flank going out becomes the opposite flank coming in)."""
    c, s = math.cos(2 * axis_angle), math.sin(2 * axis_angle)
    reflection = np.array([[c, s], [s, -c]])
    L = piece.length
    return Piece(L, lambda q: piece.evaluate(L - np.asarray(q)) @ reflection.T,
                 lambda q: -(piece.tangent(L - np.asarray(q)) @ reflection.T))
