"""Tests of the workpiece meshes and models: closed, parseable, and carrying the paths."""

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from scipy.spatial import cKDTree

from drake_pathfollow.path.blade import blade_raster, blade_surface
from drake_pathfollow.path.gear import gear_flank, gear_outline
from drake_pathfollow.workpieces import (
    ALUMINIUM_DENSITY, MODELS_DIRECTORY, STEEL_DENSITY, BladeMesh, GearMesh, ReadObj,
    WriteAllWorkpieces)

MODELS = Path(__file__).resolve().parent.parent / "models"
# The OBJ files hold 9 decimals: each coordinate is rounded by at most 5e-10 m.
OBJ_ROUNDING = math.sqrt(3) * 5e-10


def _point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray,
                             c: np.ndarray) -> np.ndarray:
    """Distances from points p (K, 3) to triangles (a, b, c) (K, 3 each)."""
    ab, ac = b - a, c - a
    normal = np.cross(ab, ac)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    height = np.einsum("ij,ij->i", p - a, normal)
    q = p - height[:, None] * normal
    # Barycentric coordinates of the foot q.
    d00, d01, d11 = (np.einsum("ij,ij->i", x, y) for x, y in ((ab, ab), (ab, ac),
                                                               (ac, ac)))
    d20, d21 = np.einsum("ij,ij->i", q - a, ab), np.einsum("ij,ij->i", q - a, ac)
    denominator = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / denominator
    w = (d00 * d21 - d01 * d20) / denominator
    inside = (v >= 0) & (w >= 0) & (v + w <= 1)
    edge = np.full(len(p), np.inf)
    for s0, s1 in ((a, b), (b, c), (c, a)):
        e = s1 - s0
        t = np.clip(np.einsum("ij,ij->i", p - s0, e) / np.einsum("ij,ij->i", e, e), 0, 1)
        edge = np.minimum(edge, np.linalg.norm(p - s0 - t[:, None] * e, axis=1))
    return np.where(inside, np.abs(height), edge)


def _distance_to_mesh(points, vertices, triangles):
    corners = vertices[triangles]
    longest = np.max(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2))
    tree = cKDTree(corners.mean(axis=1))
    distance = np.empty(len(points))
    for k, p in enumerate(points):
        # Any triangle within `longest` of p has its centroid within 2 longest.
        candidates = np.array(tree.query_ball_point(p, 2 * longest))
        t = corners[candidates]
        distance[k] = _point_triangle_distance(np.tile(p, (len(t), 1)), t[:, 0], t[:, 1],
                                               t[:, 2]).min()
    return distance


def _menger_curvature(points: np.ndarray) -> np.ndarray:
    a, b, c = points[:-2], points[1:-1], points[2:]
    cross = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    return 2 * cross / (np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - b, axis=1)
                        * np.linalg.norm(c - a, axis=1))


def _check_closed_and_oriented(vertices, triangles):
    directed = Counter()
    for a, b, c in triangles:
        directed.update([(a, b), (b, c), (c, a)])
    # Closed: every edge in exactly two triangles. Consistently oriented: they run along
    # it in opposite directions, so each directed edge occurs once and its reverse too.
    assert all(n == 1 for n in directed.values())
    assert all(directed[(b, a)] == 1 for a, b in directed)
    corners = vertices[triangles]
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    assert np.min(np.linalg.norm(cross, axis=1)) > 0  # no degenerate triangles
    # Divergence theorem: the signed volume is positive for outward orientation.
    return np.sum(np.einsum("ij,ij->i", corners[:, 0], cross)) / 6


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    return WriteAllWorkpieces(tmp_path_factory.mktemp("workpieces"))


def test_committed_models_are_what_the_module_writes(regenerated):
    for path in regenerated:
        committed = MODELS_DIRECTORY / path.name
        assert committed.read_text() == path.read_text(), (
            f"{committed} is stale: run python -m drake_pathfollow.workpieces")


@pytest.mark.parametrize("name, density", [("blade", ALUMINIUM_DENSITY),
                                           ("gear", STEEL_DENSITY)])
def test_sdf_parses_with_one_workpiece_link(name, density):
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(MODELS / "package.xml"))
    (model,) = parser.AddModels(str(MODELS / "workpieces" / f"{name}.sdf"))
    plant.Finalize()
    body = plant.GetBodyByName("workpiece", model)
    assert body.default_spatial_inertia().IsPhysicallyValid()
    vertices, triangles = ReadObj(MODELS / "workpieces" / f"{name}.obj")
    volume = _check_closed_and_oriented(vertices, triangles)
    # Drake's mass equals density times the divergence-theorem volume of the mesh.
    assert body.default_mass() == pytest.approx(density * volume, rel=1e-5)


def test_blade_mesh_closed_with_the_sections_volume():
    vertices, triangles = BladeMesh()
    volume = _check_closed_and_oriented(vertices, triangles)
    # Twist turns sections without changing their area: volume = section area x span.
    u = (1 - np.cos(np.linspace(0, math.pi, 4001))) / 2
    upper, _ = blade_surface(u, 0.5, side="upper")
    lower, _ = blade_surface(u[::-1], 0.5, side="lower")
    loop = np.concatenate([upper, lower[1:-1]])[:, [0, 2]]
    area = 0.5 * abs(np.sum(loop[:, 0] * np.roll(loop[:, 1], -1)
                            - loop[:, 1] * np.roll(loop[:, 0], -1)))
    # The 81-station mesh misses the sagittas of its chords: relative h² κ / 12 ~ 1e-3.
    assert volume == pytest.approx(area * 0.12, rel=2e-3)
    assert volume < area * 0.12  # chords cut inside a convex-ish section


@pytest.mark.parametrize("teeth", [12, 20, 60])
def test_gear_mesh_closed_with_the_outline_volume(teeth):
    vertices, triangles = GearMesh(teeth=teeth)
    volume = _check_closed_and_oriented(vertices, triangles)
    outline = gear_outline(teeth=teeth)
    area = 0.5 * np.sum(outline[:, 0] * np.roll(outline[:, 1], -1)
                        - outline[:, 1] * np.roll(outline[:, 0], -1))
    assert volume == pytest.approx(area * 0.02, rel=1e-12)
    # Module 4 mm: between the root and tip discs.
    r_root, r_tip = 0.002 * teeth - 0.005, 0.002 * teeth + 0.004
    assert math.pi * r_root**2 * 0.02 < volume < math.pi * r_tip**2 * 0.02


def test_blade_path_lies_on_the_mesh_upper_surface():
    vertices, triangles = ReadObj(MODELS / "workpieces" / "blade.obj")
    points, normals = blade_raster()
    distance = _distance_to_mesh(points, vertices, triangles)
    # Linear interpolation on a triangle with a chordwise leg a and a spanwise leg b
    # of a height field z(x, y) errs by at most z_xx a²/8 + |z_xy| a b/4 + z_yy b²/8
    # (each term is the largest error of its quadratic on that triangle). Here
    # z_xx ≤ κ (1 + z_x²)^(3/2) with κ the section curvature (Menger curvature of
    # dense section points), z_xy = twist rate γ' (z ≈ z_s(x) - γ(y) x), and
    # z_yy ≈ γ'² |x| (a point at |x| from the twist axis traces a helix).
    u = np.linspace(0.1, 0.9, 2001)
    kappa_section = slope = 0.0
    for w in (0.0, 0.5, 1.0):
        section, _ = blade_surface(u, w)
        kappa_section = max(kappa_section, _menger_curvature(section).max())
        slope = max(slope, np.max(np.abs(np.diff(section[:, 2])
                                         / np.diff(section[:, 0]))))
    z_xx = kappa_section * (1 + slope**2) ** 1.5
    twist_rate = math.radians(4.0) / 0.12
    z_yy = twist_rate**2 * 0.06
    corners = vertices[triangles]
    near = cKDTree(corners.mean(axis=1)).query_ball_point(points, 0.01)
    near = np.unique(np.concatenate([np.array(n, dtype=int) for n in near]))
    edges = (corners[near] - np.roll(corners[near], 1, axis=1)).reshape(-1, 3)
    chordwise = np.abs(edges[:, 1]) < 1e-9
    a = np.max(np.linalg.norm(edges[chordwise], axis=1))
    b = np.max(np.abs(edges[:, 1]))
    bound = z_xx * a**2 / 8 + twist_rate * a * b / 4 + z_yy * b**2 / 8 + OBJ_ROUNDING
    assert distance.max() <= bound
    print(f"blade path to mesh: max {distance.max():.3e} m, bound {bound:.3e} m")
    # ... and on the upper surface: the mesh point below is the nearest, and every
    # path point is above the chord line region's lower surface by the thickness.
    assert np.all(normals[:, 2] > 0.9)
    lower_points, _ = blade_surface(np.full(50, 0.5), np.linspace(0, 1, 50),
                                    side="lower")
    assert points[:, 2].min() > lower_points[:, 2].max()


def test_gear_flank_lies_on_the_top_face_outline():
    vertices, triangles = ReadObj(MODELS / "workpieces" / "gear.obj")
    face_width = vertices[:, 2].max()
    assert face_width == pytest.approx(0.02, abs=OBJ_ROUNDING)
    points, _ = gear_flank()
    # Outline edges on the top face: edges with both ends at z = top shared by a cap
    # triangle and a wall triangle (whose normal is horizontal).
    corners = vertices[triangles]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    wall = np.abs(normal[:, 2]) < 1e-6 * np.linalg.norm(normal, axis=1)
    segments = []
    for t in triangles[wall]:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            if vertices[a, 2] == face_width and vertices[b, 2] == face_width:
                segments.append((vertices[a], vertices[b]))
    segments = np.array(segments)
    assert len(segments) == len(gear_outline())
    for p in points:
        a, b = segments[:, 0], segments[:, 1]
        e = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, e) / np.einsum("ij,ij->i", e, e), 0, 1)
        distance = np.linalg.norm(p - a - t[:, None] * e, axis=1).min()
        # The flank points are outline vertices (same formula), up to the OBJ decimals.
        assert distance <= OBJ_ROUNDING


def test_the_module_takes_help_and_writes_an_installed_packages_models_nowhere(
        tmp_path, monkeypatch, capsys):
    # A new user's hands: `python -m drake_pathfollow.workpieces --help` rewrote the four
    # model files, inside site-packages for a wheel.
    from drake_pathfollow import workpieces

    with pytest.raises(SystemExit) as exit_:
        workpieces.main(["--help"])
    assert exit_.value.code == 0 and "--out DIR" in capsys.readouterr().out
    installed = tmp_path / "lib" / "site-packages" / "drake_pathfollow" / "_models" / "w"
    monkeypatch.setattr(workpieces, "MODELS_DIRECTORY", installed)
    with pytest.raises(SystemExit) as exit_:
        workpieces.main([])
    assert exit_.value.code == 2 and "give --out DIR" in capsys.readouterr().err
    assert not installed.exists()
    assert workpieces.main(["--out", str(tmp_path / "mine")]) == 0
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == [
        "blade.obj", "blade.sdf", "gear.obj", "gear.sdf"]
