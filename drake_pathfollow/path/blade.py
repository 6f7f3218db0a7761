"""The blade and its sanding path: a NACA 4-digit section, extruded along the span and
twisted, in the workpiece frame P (origin on the twist axis at mid-span, the upper
surface facing +Z_P).

:func:`blade_surface` is the closed-form surface the workpiece mesh is also built from
(:mod:`drake_pathfollow.workpieces`); :func:`blade_raster` is the serpentine path over
it (the paper's Fig. 5).
"""

import math
from collections.abc import Sequence

import numpy as np

from drake_pathfollow.path.argument_checks import (
    finite,
    fraction_range,
    integer,
    point_count,
    positive,
)
from drake_pathfollow.path.path_pieces import (
    pieces_at,
    resample_by_length,
    serpentine_pieces,
    unit_vectors,
)


# The largest twist between the blade's ends, degrees: a real blade twists by tens of
# degrees root to tip; at 90° the end sections stand on their edge (their upper surface
# faces sideways), and beyond it the tool would have to work it from below. Unbounded,
# 1e300 printed numpy's overflow warning and then blamed a cusp of the path.
MAX_TWIST_DEG = 90.0


def naca_digits(naca) -> tuple[float, float, float]:
    """(max camber m, its chord position p, thickness t) as chord fractions of a NACA
    4-digit designation: "2412", 2412 or 2412.0, or the four digits (2, 4, 1, 2)."""
    if isinstance(naca, str):
        text = naca.strip()
    elif isinstance(naca, (Sequence, np.ndarray)) and len(naca) == 4:
        try:
            text = "".join(str(integer("naca", d, 0)) for d in naca)
        except ValueError:
            raise ValueError(f"naca digits must be four integers 0-9, got {naca!r}") from None
    else:
        text = str(integer("naca", naca, 0)).zfill(4)
    if len(text) != 4 or not text.isdigit():
        raise ValueError(f"naca must be a NACA 4-digit designation such as '2412', "
                         f"got {naca!r}")
    m, p, t = int(text[0]) / 100, int(text[1]) / 10, int(text[2:]) / 100
    if t <= 0:
        raise ValueError(f"naca '{text}' has zero thickness")
    if m > 0 and p == 0:
        raise ValueError(f"naca '{text}' is cambered but puts the camber at the nose (p=0)")
    return m, p, t


def _naca_section(x: np.ndarray, m: float, p: float, t: float, upper: bool):
    """Section point (X, Z) and its derivative d(X, Z)/dx, chord fractions, for chord
    fraction x in [0, 1] (closed trailing edge thickness formula, coefficient -0.1036).

    Returns X, Z, dX, dZ; at x = 0 the derivative is infinite and (dX, dZ) is replaced by
    the limit tangent direction (perpendicular to the camber line at the nose)."""
    x = np.asarray(x, float)
    sqrt_x = np.sqrt(x)
    yt = 5 * t * (0.2969 * sqrt_x - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3
                  - 0.1036 * x**4)
    with np.errstate(divide="ignore"):
        dyt = 5 * t * (0.2969 / (2 * sqrt_x) - 0.1260 - 0.7032 * x + 0.8529 * x**2
                       - 0.4144 * x**3)
    if m > 0:
        front = x < p
        yc = np.where(front, m / p**2 * (2 * p * x - x**2),
                      m / (1 - p) ** 2 * (1 - 2 * p + 2 * p * x - x**2))
        dyc = np.where(front, 2 * m / p**2 * (p - x), 2 * m / (1 - p) ** 2 * (p - x))
        ddyc = np.where(front, -2 * m / p**2, -2 * m / (1 - p) ** 2)
    else:
        yc = dyc = ddyc = np.zeros_like(x)
    theta = np.arctan(dyc)
    dtheta = ddyc / (1 + dyc**2)
    sign = 1.0 if upper else -1.0
    X = x - sign * yt * np.sin(theta)
    Z = yc + sign * yt * np.cos(theta)
    nose = x == 0
    with np.errstate(invalid="ignore"):
        dX = 1 - sign * (dyt * np.sin(theta) + yt * np.cos(theta) * dtheta)
        dZ = dyc + sign * (dyt * np.cos(theta) - yt * np.sin(theta) * dtheta)
    dX = np.where(nose, -sign * np.sin(theta), dX)
    dZ = np.where(nose, sign * np.cos(theta), dZ)
    return X, Z, dX, dZ


def blade_surface(u, w, *, side: str = "upper", naca="2412", chord: float = 0.12,
                  span: float = 0.12, twist_deg: float = 4.0,
                  twist_axis_fraction: float = 0.5):
    """Points and outward unit normals of the blade surface, in the workpiece frame P.

    The blade is a NACA 4-digit section with its chord along +X_P (leading edge at
    -X_P), extruded along +Y_P and twisted linearly about the spanwise axis through the
    chord point ``twist_axis_fraction``. P's origin is that axis point on the chord line
    at mid-span; the upper surface faces +Z_P.

    Args:
        u: chord fraction in [0, 1] (0 leading edge, 1 trailing edge), array-like.
        w: span fraction in [0, 1] (y = (w - 1/2) span), broadcast against ``u``.
        side: "upper" or "lower" surface.
        naca: NACA 4-digit designation, "2412" or 2412 or the four digits.
        chord: chord length, m.
        span: span (extrusion length along Y_P), m.
        twist_deg: twist between the two ends, degrees; the section at y is turned by
            twist_deg (w - 1/2) about +Y_P (positive lifts the leading edge at +Y_P).
        twist_axis_fraction: chord fraction of the twist axis, in [0, 1].

    Returns:
        points (..., 3) in m and unit outward normals (..., 3), from the closed-form
        section and its analytic derivatives (normal = ∂S/∂u × ∂S/∂w). The trailing
        edge is closed (thickness coefficient -0.1036). A cambered section has a slight
        crease at u = p, where the two camber-line arcs meet with a jump in curvature
        (0.3 mrad for 2412); there the normal is the one of the aft arc.
    """
    if side not in ("upper", "lower"):
        raise ValueError(f"side must be 'upper' or 'lower', got {side!r}")
    m, p, t = naca_digits(naca)
    chord = positive("chord", chord)
    span = positive("span", span)
    twist_deg = finite("twist_deg", twist_deg)
    if not abs(twist_deg) < MAX_TWIST_DEG:
        raise ValueError(
            f"twist_deg must be within ±{MAX_TWIST_DEG:g} (degrees between the blade's "
            f"two ends), got {twist_deg:g}: at {MAX_TWIST_DEG:g}° the sections at the "
            "ends stand on their edge, and the upper surface no longer faces the tool")
    twist = math.radians(twist_deg)
    axis = finite("twist_axis_fraction", twist_axis_fraction)
    if not 0 <= axis <= 1:
        raise ValueError(f"twist_axis_fraction must be in [0, 1], got {axis}")
    u, w = np.broadcast_arrays(np.asarray(u, float), np.asarray(w, float))
    if np.any(~np.isfinite(u)) or np.any((u < 0) | (u > 1)):
        raise ValueError("u must be chord fractions in [0, 1]")
    if np.any(~np.isfinite(w)) or np.any((w < 0) | (w > 1)):
        raise ValueError("w must be span fractions in [0, 1]")
    X, Z, dX, dZ = _naca_section(u, m, p, t, upper=(side == "upper"))
    dx, zs = chord * (X - axis), chord * Z
    gamma = twist * (w - 0.5)
    c, s = np.cos(gamma), np.sin(gamma)
    points = np.stack([c * dx + s * zs, (w - 0.5) * span, -s * dx + c * zs], axis=-1)
    # ∂S/∂u = R_y(γ) (chord dX, 0, chord dZ); ∂S/∂w = twist ∂R_y/∂γ (dx, 0, zs) + span Y.
    S_u = np.stack([c * dX + s * dZ, np.zeros_like(u), -s * dX + c * dZ], axis=-1)
    S_w = np.stack([twist * (-s * dx + c * zs), np.full_like(u, span),
                    twist * (-c * dx - s * zs)], axis=-1)
    normals = unit_vectors(np.cross(S_u, S_w))
    if side == "lower":
        normals = -normals
    return points, normals


def blade_raster(*, passes: int = 3, pass_spacing: float = 0.03,
                 chord_start: float = 0.25, chord_end: float = 0.75,
                 point_spacing: float = 0.003, naca="2412", chord: float = 0.12,
                 span: float = 0.12, twist_deg: float = 4.0,
                 twist_axis_fraction: float = 0.5):
    """A serpentine sanding path over the blade's upper surface (the paper's Fig. 5).

    Passes run along the chord (z follows the airfoil), A→B toward the trailing edge,
    C→D back, E→F forward again, at spanwise positions ``pass_spacing`` apart centred on
    mid-span. Consecutive passes are joined beyond the pass ends by U-turns that are
    semicircles of radius pass_spacing/2 in the (chord, span) plane, mapped onto the
    surface, so the whole path lies on the surface. Points are spaced uniformly in 3D arc
    length; normals come from the analytic surface derivatives.

    Args:
        passes: number of chordwise passes (≥ 1).
        pass_spacing: spanwise distance between passes, m; also the U-turn diameter.
        chord_start, chord_end: chord fractions where the straight passes start and
            end; the U-turns reach pass_spacing/2 beyond them and must stay on the
            chord.
        point_spacing: distance between consecutive control points, m.
        naca, chord, span, twist_deg, twist_axis_fraction: the blade, as in
            :func:`blade_surface`.
    """
    passes = integer("passes", passes, 1)
    pass_spacing = positive("pass_spacing", pass_spacing)
    lo, hi = fraction_range("chord_start", chord_start, "chord_end", chord_end)
    point_spacing = positive("point_spacing", point_spacing)
    chord = positive("chord", chord)
    span = positive("span", span)
    surface = {"naca": naca, "chord": chord, "span": span, "twist_deg": twist_deg,
               "twist_axis_fraction": twist_axis_fraction}
    blade_surface(0.5, 0.5, **surface)  # validates the blade arguments
    radius = pass_spacing / 2
    if passes > 1 and not (lo * chord - radius > 0 and hi * chord + radius < chord):
        raise ValueError(
            f"chord_start {lo} / chord_end {hi} with pass_spacing {pass_spacing} m "
            f"put the U-turns off the {chord} m chord")
    half_width = (passes - 1) * pass_spacing / 2
    if half_width >= span / 2:
        raise ValueError(f"passes ({passes}) x pass_spacing ({pass_spacing} m) does not "
                         f"fit on the span ({span} m)")
    if point_spacing > radius / 2 and passes > 1:
        raise ValueError(f"point_spacing {point_spacing} m must be at most a quarter of "
                         f"pass_spacing ({pass_spacing} m) to resolve the U-turns")
    # Before the pieces (one a pass), in the planform: the surface adds a few per cent.
    point_count((passes * (hi - lo) * chord + (passes - 1) * math.pi * radius)
                / point_spacing + 1,
                f"passes {passes}, chord {chord:g} m, chord_start {lo:g} to chord_end "
                f"{hi:g}, pass_spacing {pass_spacing:g} m and point_spacing "
                f"{point_spacing:g} m")
    y_passes = np.linspace(-half_width, half_width, passes)
    pieces = serpentine_pieces(lo * chord, hi * chord, y_passes)
    planform_length = sum(piece.length for piece in pieces)

    def on_surface(planform_s):
        ab = pieces_at(pieces, np.atleast_1d(planform_s))
        u = np.clip(ab[:, 0] / chord, 0.0, 1.0)
        w = np.clip(ab[:, 1] / span + 0.5, 0.0, 1.0)
        return blade_surface(u, w, **surface)

    s = resample_by_length(lambda s: on_surface(s)[0], planform_length, point_spacing,
                           dense_step=point_spacing / 50)
    return on_surface(s)
