"""Tests of the path generators against their closed forms."""

import math
import re
import warnings

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from drake_pathfollow.path.blade import blade_raster, blade_surface, naca_digits
from drake_pathfollow.path.gear import (
    base_radius, gear_flank, gear_outline, gear_radii, gear_tooth, involute_roll_angle_range,
    involute_xy)
from drake_pathfollow.path.generators import GENERATORS
from drake_pathfollow.path.simple_paths import helix, helix_length, raster, vertical_stretch

# The scenario's default workpiece pose (translation only) and the tool length.
p_WP_default = np.array([0.35, -0.06, 0.10])
TOOL_LENGTH = 0.15
IRB120_REACH = 0.58


def _distance_to_polyline(queries: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance from each query to the two polyline segments at its nearest vertex (an
    upper bound of the distance to the polyline)."""
    _, nearest = cKDTree(polyline).query(queries)
    best = np.full(len(queries), np.inf)
    for offset in (-1, 0):
        i = np.clip(nearest + offset, 0, len(polyline) - 2)
        a, b = polyline[i], polyline[i + 1]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", queries - a, ab)
                    / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(queries - a - t[:, None] * ab, axis=1))
    return best


def _menger_curvature(points: np.ndarray) -> np.ndarray:
    a, b, c = points[:-2], points[1:-1], points[2:]
    cross = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    return 2 * cross / (np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - b, axis=1)
                        * np.linalg.norm(c - a, axis=1))


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_normals_unit_and_orthogonal_to_tangent(name):
    points, normals = GENERATORS[name]()
    assert points.shape == normals.shape and points.shape[1] == 3
    assert len(points) >= 4
    assert np.all(np.isfinite(points)) and np.all(np.isfinite(normals))
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    chord = points[2:] - points[:-2]
    spacing = np.linalg.norm(np.diff(points, axis=0), axis=1)
    tangent = chord / np.linalg.norm(chord, axis=1, keepdims=True)
    # A central difference is parallel to the tangent up to O(h²) on a smooth piece;
    # where the curvature jumps from 0 to κ (line into arc) it tilts by about h κ / 4
    # toward the centre of the arc. Only the tilt along the normal counts, so the
    # tolerance is h κ_n / 2 with κ_n the curvature component along the normal,
    # estimated by second differences of the points (plus rounding).
    second_difference = points[2:] - 2 * points[1:-1] + points[:-2]
    kappa_normal = np.abs(np.einsum("ij,ij->i", normals[1:-1], second_difference)) \
        / (spacing[1:] * spacing[:-1])
    tolerance = spacing.max() * kappa_normal.max() / 2 + 1e-12
    assert np.max(np.abs(np.einsum("ij,ij->i", normals[1:-1], tangent))) <= tolerance
    # Points are spaced like scanner data, uniformly along each path.
    assert spacing.max() <= 1.02 * np.median(spacing)


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_fits_the_irb120_workspace(name):
    points, normals = GENERATORS[name]()
    p_WC = points + p_WP_default
    p_WTool = p_WC + TOOL_LENGTH * normals
    assert np.max(np.linalg.norm(p_WC, axis=1)) < IRB120_REACH
    assert np.max(np.linalg.norm(p_WTool, axis=1)) < IRB120_REACH


@pytest.mark.parametrize("side", ["upper", "lower"])
def test_blade_normals_match_finite_differences(side):
    rng = np.random.default_rng(7)
    u, w = rng.uniform(0.05, 0.95, 50), rng.uniform(0.02, 0.98, 50)
    _, normals = blade_surface(u, w, side=side)
    delta = 1e-5
    S_u = blade_surface(u + delta, w, side=side)[0] - blade_surface(u - delta, w,
                                                                    side=side)[0]
    S_w = blade_surface(u, w + delta, side=side)[0] - blade_surface(u, w - delta,
                                                                    side=side)[0]
    expected = np.cross(S_u, S_w)
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    if side == "lower":
        expected = -expected
    # Central differences: relative error O(δ² S'''/S') ~ 1e-9 away from the nose; the
    # camber line's second derivative jumps at the max-camber chord point, which a
    # difference straddling it sees as an O(δ) error: 1e-5 relative.
    np.testing.assert_allclose(normals, expected, atol=1e-4)
    assert np.all(normals[:, 2] > 0) if side == "upper" else np.all(normals[:, 2] < 0)


def test_naca_closed_form_thickness():
    m, p, t = naca_digits("2412")
    assert (m, p, t) == (0.02, 0.4, 0.12)
    assert naca_digits(2412.0) == naca_digits((2, 4, 1, 2)) == (m, p, t)
    assert naca_digits(12) == (0.0, 0.0, 0.12)
    # Symmetric 0012: at x = 0.3 the half-thickness is 5 t (0.2969 √0.3 - ...) per the
    # NACA formula; upper and lower are mirror images about the chord line.
    x = 0.3
    yt = 5 * 0.12 * (0.2969 * math.sqrt(x) - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3
                     - 0.1036 * x**4)
    chord = 0.1
    upper, _ = blade_surface(x, 0.5, naca="0012", chord=chord, twist_deg=0.0,
                             twist_axis_fraction=0.0)
    lower, _ = blade_surface(x, 0.5, side="lower", naca="0012", chord=chord,
                             twist_deg=0.0, twist_axis_fraction=0.0)
    np.testing.assert_allclose(upper, [x * chord, 0.0, yt * chord], atol=1e-15)
    np.testing.assert_allclose(lower, [x * chord, 0.0, -yt * chord], atol=1e-15)
    # The closed trailing edge: upper and lower meet.
    te_u, _ = blade_surface(1.0, 0.3, side="upper")
    te_l, _ = blade_surface(1.0, 0.3, side="lower")
    np.testing.assert_allclose(te_u, te_l, atol=1e-9)


def test_blade_twist_turns_the_section_about_the_axis():
    twist_deg = 6.0
    root, _ = blade_surface(0.0, 0.0, twist_deg=twist_deg)  # leading edge, y = -span/2
    tip, _ = blade_surface(0.0, 1.0, twist_deg=twist_deg)
    # The leading edge is on the chord line, 0.06 m ahead of the mid-chord axis: turned
    # by ±3 deg about +Y_P it sits at z = ±0.06 sin 3°.
    np.testing.assert_allclose(tip[2], 0.06 * math.sin(math.radians(3.0)), atol=1e-15)
    np.testing.assert_allclose(root[2], -0.06 * math.sin(math.radians(3.0)), atol=1e-15)


def test_blade_raster_passes_alternate_at_the_spacing():
    pass_spacing, passes = 0.03, 3
    points, normals = blade_raster(passes=passes, pass_spacing=pass_spacing)
    y_expected = (np.arange(passes) - (passes - 1) / 2) * pass_spacing
    direction = []
    for k, y in enumerate(y_expected):
        on_pass = np.abs(points[:, 1] - y) < 1e-12
        # Straight pass from u 0.25 to 0.75 of the 0.12 m chord: 0.06 m at ~3 mm.
        assert on_pass.sum() >= 0.06 / 0.003 - 2
        index = np.flatnonzero(on_pass)
        # One contiguous run per pass.
        assert np.all(np.diff(index) == 1)
        direction.append(np.sign(points[index[-1], 0] - points[index[0], 0]))
    assert direction == [1.0, -1.0, 1.0]
    # The path is 3D: z follows the airfoil (NACA 2412 upper surface between u = 0.125
    # and 0.875 spans several millimetres of height).
    assert np.ptp(points[:, 2]) > 0.004
    assert np.all(normals[:, 2] > 0.9)
    # Starts at A (leading-edge side, first pass) and ends at F (trailing-edge side).
    assert points[0, 1] == pytest.approx(y_expected[0])
    assert points[-1, 1] == pytest.approx(y_expected[-1])
    assert points[0, 0] < points[-1, 0]


def test_raster_passes_at_requested_spacing():
    for curvature in (0.0, 5.0):
        pass_spacing, pass_length, passes = 0.002, 0.04, 5
        points, normals = raster(pass_spacing=pass_spacing, pass_length=pass_length,
                                 passes=passes, curvature=curvature)
        straight = np.abs(points[:, 0]) <= pass_length / 2
        ys = np.unique(np.round(points[straight, 1], 12))
        np.testing.assert_allclose(np.diff(ys), pass_spacing, atol=1e-12)
        assert len(ys) == passes
        # U-turns stay between the passes they join: nowhere is the path closer than
        # pass_spacing to a non-adjacent pass (checked on y).
        assert np.all(np.abs(points[:, 1]) <= (passes - 1) * pass_spacing / 2 + 1e-12)
        # On the surface z = (1 - sqrt(1 - (κ x)²)) / κ.
        x = points[:, 0]
        z = (0.0 * x if curvature == 0 else
             (1 - np.sqrt(1 - (curvature * x) ** 2)) / curvature)
        np.testing.assert_allclose(points[:, 2], z, atol=1e-15)


def test_helix_closed_form():
    radius, pitch, turns = 0.04, 0.02, 2.0
    points, normals = helix(radius=radius, pitch=pitch, turns=turns, num_points=301)
    assert len(points) == 301
    np.testing.assert_allclose(np.hypot(points[:, 0], points[:, 1]), radius, atol=1e-15)
    phi = np.unwrap(np.arctan2(points[:, 1], points[:, 0]))
    np.testing.assert_allclose(points[:, 2], pitch * phi / (2 * math.pi), atol=1e-15)
    assert phi[-1] == pytest.approx(2 * math.pi * turns, abs=1e-12)
    np.testing.assert_allclose(normals[:, :2] * radius, points[:, :2], atol=1e-15)
    np.testing.assert_allclose(normals[:, 2], 0.0)
    length = helix_length(radius=radius, pitch=pitch, turns=turns)
    assert length == pytest.approx(turns * math.sqrt((2 * math.pi * radius) ** 2
                                                     + pitch**2), rel=1e-15)
    # The chords are shorter than the arcs by the factor 1 - (h κ)²/24 (h chord, κ the
    # helix curvature r / (r² + c²), c = pitch / 2π).
    polyline = np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1))
    c = pitch / (2 * math.pi)
    h = length / 300
    kappa = radius / (radius**2 + c**2)
    assert 0 < length - polyline <= 1.01 * length * (h * kappa) ** 2 / 24


@pytest.mark.parametrize("start_angle_deg", [1.0e300, -7.2e5 - 30.0, 720.0 + 30.0])
def test_a_helix_start_angle_of_many_turns_is_taken_within_one(start_angle_deg):
    # A new user's fuzz: 1e300 deg absorbed every step of φ in its round-off, and the
    # run was refused as "points: zero total length". Whole turns are nothing.
    points, normals = helix(start_angle_deg=start_angle_deg)
    reference, _ = helix(start_angle_deg=math.fmod(start_angle_deg, 360.0))
    np.testing.assert_allclose(points, reference, atol=1e-12)
    assert np.linalg.norm(np.diff(points, axis=0), axis=1).min() > 0


def test_involute_flank_closed_form():
    module, teeth, alpha = 0.004, 20, 20.0
    r = gear_radii(module=module, teeth=teeth, pressure_angle_deg=alpha)
    r_b = base_radius(module=module, teeth=teeth, pressure_angle_deg=alpha)
    assert r_b == pytest.approx(0.040 * math.cos(math.radians(20.0)), rel=1e-15)
    t_start, t_tip = involute_roll_angle_range(module=module, teeth=teeth,
                                               pressure_angle_deg=alpha)
    assert t_start == 0.0  # root circle 35 mm lies inside the 37.6 mm base circle
    assert r_b * math.hypot(1, t_tip) == pytest.approx(r["tip"], rel=1e-15)
    points, normals = gear_flank(module=module, teeth=teeth, pressure_angle_deg=alpha,
                                 face_width=0.02)
    radius = np.hypot(points[:, 0], points[:, 1])
    t = np.sqrt((radius / r_b) ** 2 - 1)
    np.testing.assert_allclose(points[:, :2], involute_xy(t, r_b), atol=1e-15)
    np.testing.assert_allclose(
        points[:, 0], r_b * (np.cos(t) + t * np.sin(t)), atol=1e-15)
    np.testing.assert_allclose(
        points[:, 1], r_b * (np.sin(t) - t * np.cos(t)), atol=1e-15)
    assert radius[0] == pytest.approx(r_b, rel=1e-12)
    assert radius[-1] == pytest.approx(r["tip"], rel=1e-12)
    assert np.all((radius >= r_b * (1 - 1e-12)) & (radius <= r["tip"] * (1 + 1e-12)))
    # Uniform in arc length s = r_b t²/2.
    s = r_b * t**2 / 2
    np.testing.assert_allclose(np.diff(s), s[-1] / (len(s) - 1), rtol=1e-9)
    assert s[-1] == pytest.approx(r_b * t_tip**2 / 2, rel=1e-12)
    np.testing.assert_allclose(points[:, 2], 0.02)
    np.testing.assert_allclose(normals, np.tile([0, 0, 1.0], (len(points), 1)))


def test_involute_flank_starts_on_root_circle_outside_base_circle():
    # 50 teeth: root radius 97.5 mm > base radius 94.0 mm.
    kwargs = dict(module=0.004, teeth=50, pressure_angle_deg=20.0)
    r = gear_radii(**kwargs)
    assert r["root"] > r["base"]
    t_start, _ = involute_roll_angle_range(**kwargs)
    assert r["base"] * math.hypot(1, t_start) == pytest.approx(r["root"], rel=1e-15)
    points, _ = gear_flank(**kwargs)
    assert np.hypot(*points[0, :2]) == pytest.approx(r["root"], rel=1e-12)


def test_gear_tooth_follows_the_outline_and_rounds_corners():
    fillet_radius = 0.001
    points, normals = gear_tooth(fillet_radius=fillet_radius)
    # A fine outline: its chords are within (25 µm)² / (8 · 35 mm) = 2e-9 m of the arcs.
    outline = gear_outline(point_spacing=0.000025)
    outline3 = np.column_stack([outline, np.full(len(outline), 0.02)])
    distance = _distance_to_polyline(points, np.vstack([outline3, outline3[:1]]))
    # The blend cuts a corner of turn Δ by at most d sin(Δ/2) / 2, d = ρ tan(Δ/2); the
    # sharpest corners are the 90° root corners: 0.354 ρ.
    assert distance.max() <= 0.354 * fillet_radius
    # Away from the corners the path is the outline itself (to the fine outline's
    # chords).
    assert np.median(distance) < 1e-8
    radius = np.hypot(points[:, 0], points[:, 1])
    r = gear_radii()
    assert np.all((radius >= r["root"] - 1e-12) & (radius <= r["tip"] + 1e-12))
    # Gap middle to gap middle: one tooth pitch 2π/z apart in polar angle.
    angle = np.unwrap(np.arctan2(points[:, 1], points[:, 0]))
    assert angle[-1] - angle[0] == pytest.approx(2 * math.pi / 20, abs=1e-12)


def test_vertical_stretch_travels_down_the_face():
    drop, r = 0.05, 0.01
    points, normals = vertical_stretch(drop=drop, bend_radius=r)
    on_face = (np.abs(points[:, 0]) < 1e-15) & (points[:, 2] <= drop - r) \
        & (points[:, 2] >= r)
    # The face is drop - 2r = 30 mm at ≤ 3 mm spacing.
    assert on_face.sum() >= 0.03 / 0.003 - 1
    np.testing.assert_allclose(normals[on_face], np.tile([-1.0, 0, 0], (on_face.sum(), 1)))
    assert np.all(np.diff(points[on_face, 2]) < 0)  # downward
    # The bends are circular arcs of bend_radius about their centres.
    x, z = points[:, 0], points[:, 2]
    convex = (x > 0) & (x < r) & (z > drop - r)
    np.testing.assert_allclose(np.hypot(x[convex] - r, z[convex] - (drop - r)), r,
                               atol=1e-15)
    concave = (x < 0) & (x > -r) & (z < r)
    np.testing.assert_allclose(np.hypot(x[concave] + r, z[concave] - r), r, atol=1e-15)
    assert convex.sum() >= 4 and concave.sum() >= 4


@pytest.mark.parametrize("name", ["blade_raster", "gear_tooth", "vertical_stretch",
                                  "raster", "helix"])
def test_cubic_spline_through_points_does_not_overshoot(name):
    generator = GENERATORS[name]
    points, _ = generator()
    spacing = np.linalg.norm(np.diff(points, axis=0), axis=1)
    h = spacing.max()
    fine, _ = generator(point_spacing=h / 10)
    phi = np.concatenate([[0.0], np.cumsum(spacing)])
    spline = CubicSpline(phi, points)
    dense = spline(np.linspace(0.0, phi[-1], 20 * len(points)))
    deviation = _distance_to_polyline(dense, fine)
    # A spline that follows the curve stays within the sagitta h² κ / 8 of a chord on the
    # sharpest bend (κ from the fine points), plus the fine polyline's own sagitta.
    kappa = _menger_curvature(fine).max()
    assert deviation.max() <= h**2 * kappa / 8 + (h / 10) ** 2 * kappa / 8


def test_registry_accepts_float_arguments_from_yaml():
    points, _ = GENERATORS["blade_raster"](passes=3.0, naca=2412.0)
    assert len(points) > 4
    points, _ = GENERATORS["gear_flank"](teeth=20.0)
    points_int, _ = gear_flank(teeth=20)
    np.testing.assert_array_equal(points, points_int)
    for name in ("blade_raster", "gear_flank", "gear_tooth", "helix", "vertical_stretch"):
        assert name in GENERATORS


@pytest.mark.parametrize("function, kwargs, field", [
    (blade_raster, dict(passes=0), "passes"),
    (blade_raster, dict(passes=2.5), "passes"),
    (blade_raster, dict(pass_spacing=-0.01), "pass_spacing"),
    (blade_raster, dict(pass_spacing=0.07), "chord_start"),
    (blade_raster, dict(passes=9), "passes"),
    (blade_raster, dict(chord_start=0.8, chord_end=0.2), "chord_end"),
    (blade_raster, dict(chord_start=-0.1), "chord_start"),
    (blade_raster, dict(point_spacing=0.0), "point_spacing"),
    (blade_raster, dict(point_spacing=0.01), "point_spacing"),
    (blade_raster, dict(naca="24x2"), "naca"),
    (blade_raster, dict(naca="2400"), "naca"),
    (blade_raster, dict(chord=float("nan")), "chord"),
    (blade_raster, dict(twist_deg=float("inf")), "twist_deg"),
    (blade_surface, dict(u=1.5, w=0.5), "u"),
    (blade_surface, dict(u=0.5, w=0.5, side="top"), "side"),
    (gear_flank, dict(module=0.0), "module"),
    (gear_flank, dict(teeth=3), "teeth"),
    (gear_flank, dict(pressure_angle_deg=50.0), "pressure_angle_deg"),
    (gear_flank, dict(face_width=-0.01), "face_width"),
    (gear_tooth, dict(fillet_radius=0.0), "fillet_radius"),
    (gear_tooth, dict(point_spacing=0.001), "point_spacing"),
    (helix, dict(radius=0.0), "radius"),
    (helix, dict(pitch=-0.02), "pitch"),
    (helix, dict(turns=0.0), "turns"),
    (helix, dict(num_points=2), "num_points"),
    (vertical_stretch, dict(bend_radius=0.03), "drop"),
    (vertical_stretch, dict(top_length=0.005), "top_length"),
    (raster, dict(pass_spacing=0.0), "pass_spacing"),
    (raster, dict(curvature=100.0), "curvature"),
])
def test_bad_arguments_raise_naming_the_argument(function, kwargs, field):
    with pytest.raises(ValueError, match=field):
        function(**kwargs)


@pytest.mark.parametrize("teeth", [12, 41, 60])
def test_gear_tooth_for_other_tooth_counts(teeth):
    # 41 teeth: the radial line below the base circle is 0.06 mm, shorter than the
    # fillet, which then reaches into the involute; 60: root circle outside the base.
    points, _ = gear_tooth(teeth=teeth)
    r = gear_radii(teeth=teeth)
    radius = np.hypot(points[:, 0], points[:, 1])
    assert np.all(radius >= r["root"] * (1 - 1e-12))
    assert np.all(radius <= r["tip"] * (1 + 1e-12))
    angle = np.unwrap(np.arctan2(points[:, 1], points[:, 0]))
    assert angle[-1] - angle[0] == pytest.approx(2 * math.pi / teeth, abs=1e-12)
    spacing = np.linalg.norm(np.diff(points, axis=0), axis=1)
    h = spacing.max()
    fine, _ = gear_tooth(teeth=teeth, point_spacing=h / 10)
    phi = np.concatenate([[0.0], np.cumsum(spacing)])
    dense = CubicSpline(phi, points)(np.linspace(0.0, phi[-1], 20 * len(points)))
    kappa = _menger_curvature(fine).max()
    # As in test_cubic_spline_through_points_does_not_overshoot.
    assert _distance_to_polyline(dense, fine).max() <= 1.01 * h**2 * kappa / 8


@pytest.mark.parametrize("name, kwargs, named", [
    # numpy's MemoryError before; turns 1e4 (840 000 points) built for over ten minutes.
    ("helix", dict(turns=1e9), "turns 1e+09"),
    ("helix", dict(turns=1e4), "turns 10000"),
    ("helix", dict(point_spacing=1e-12), "point_spacing 1e-12 m"),
    ("helix", dict(num_points=1e9), "num_points 1000000000"),
    ("raster", dict(pass_length=1e9), "pass_length 1e+09 m"),
    ("blade_raster", dict(chord=1e9, span=1e9), "chord 1e+09 m"),
    ("vertical_stretch", dict(top_length=1e9), "top_length 1e+09 m"),
    ("saddle_bends", dict(leg_length=1e9, saddle_radius=1e12), "leg_length 1e+09 m"),
    ("gear_flank", dict(point_spacing=1e-12), "point_spacing 1e-12 m"),
    ("gear_tooth", dict(point_spacing=1e-12, fillet_radius=0.001), "point_spacing 1e-12"),
])
def test_a_path_of_more_points_than_a_points_file_holds_is_refused_first(name, kwargs,
                                                                        named):
    from drake_pathfollow.path.argument_checks import MAX_GENERATED_POINTS

    message = (f"{re.escape(named)}.* make .* control points, more than the "
               f"{MAX_GENERATED_POINTS:,}")
    with pytest.raises(ValueError, match=message):
        GENERATORS[name](**kwargs)


@pytest.mark.parametrize("kwargs, message", [
    # numpy's overflow warning, then a cusp of the path.
    (dict(twist_deg=1e300), r"twist_deg must be within ±90"),
    (dict(twist_deg=-90.0), r"twist_deg must be within ±90"),
])
def test_a_blade_twist_that_no_blade_has_is_refused(kwargs, message):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=message):
            blade_raster(**kwargs)


def test_a_gear_larger_than_a_cell_is_refused_naming_module_and_teeth():
    # The tooth keeps its size: at 2000 km from P its path failed on round-off.
    with pytest.raises(ValueError, match=r"module 0.004 m and teeth 1000000000 make a "
                                         r"gear of tip radius 2e\+06 m"):
        gear_tooth(teeth=1e9)
