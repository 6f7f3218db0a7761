"""Workpiece models written from the same surface functions the path generators use.

The blade and gear meshes are built from :func:`blade_surface` of
:mod:`drake_pathfollow.path.blade` and :func:`gear_outline` of
:mod:`drake_pathfollow.path.gear`, in the workpiece frame P, so the paths of the
default generator arguments lie on the mesh (to the meshing error of the blade's curved
surface; exactly on the gear's top outline). Meshes are closed, consistently oriented
(counterclockwise seen from outside) triangle meshes in Wavefront OBJ; each SDFormat file
holds one model whose single link ``workpiece`` is the frame P.

``python -m drake_pathfollow.workpieces`` rewrites the committed files in
``models/workpieces/`` (of :func:`drake_pathfollow.models.ModelsDirectory`) of a source
checkout; ``--out DIR`` writes them elsewhere (an installed package's are not written
over).
"""

import math
from pathlib import Path

import numpy as np

from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.path.blade import blade_surface, naca_digits
from drake_pathfollow.path.gear import gear_outline, gear_radii

MODELS_DIRECTORY = ModelsDirectory() / "workpieces"

# Densities, kg/m³: an aluminium blade, a steel gear.
ALUMINIUM_DENSITY = 2700.0
STEEL_DENSITY = 7850.0


def BladeMesh(*, chord_samples: int = 81, span_samples: int = 25, naca="2412",
              chord: float = 0.12, span: float = 0.12, twist_deg: float = 4.0,
              twist_axis_fraction: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and triangles (T, 3) of the solid blade of
    :func:`blade_surface`: upper and lower surfaces sharing the leading- and
    trailing-edge vertices, closed by the two planar end caps.

    Chord stations are cosine-spaced (dense at both edges, where the section curves
    most); span stations are uniform.
    """
    if chord_samples < 4 or span_samples < 2:
        raise ValueError(f"chord_samples must be >= 4 and span_samples >= 2, got "
                         f"{chord_samples}, {span_samples}")
    surface = dict(naca=naca, chord=chord, span=span, twist_deg=twist_deg,
                   twist_axis_fraction=twist_axis_fraction)
    u = (1 - np.cos(np.linspace(0.0, math.pi, chord_samples))) / 2
    u[0], u[-1] = 0.0, 1.0
    m, p, _ = naca_digits(naca)
    if m > 0:
        # The two camber-line arcs meet at u = p with a jump in curvature, which gives
        # the surface a slight crease there (0.3 mrad for 2412): keep it on a vertex row.
        u = np.union1d(u, [p])
    w = np.linspace(0.0, 1.0, span_samples)
    U, W = np.meshgrid(u, w, indexing="ij")
    upper, _ = blade_surface(U, W, side="upper", **surface)
    lower, _ = blade_surface(U[1:-1], W[1:-1], side="lower", **surface)
    nu, nw = len(u), span_samples
    # Vertex indices: upper grid (nu x nw), then the interior chord rows of the lower grid.
    upper_index = np.arange(nu * nw).reshape(nu, nw)
    lower_index = np.empty((nu, nw), dtype=int)
    lower_index[0], lower_index[-1] = upper_index[0], upper_index[-1]
    lower_index[1:-1] = nu * nw + np.arange((nu - 2) * nw).reshape(nu - 2, nw)
    vertices = np.concatenate([upper.reshape(-1, 3), lower.reshape(-1, 3)])
    triangles = []
    for i in range(nu - 1):
        for j in range(nw - 1):
            a, b = upper_index[i, j], upper_index[i + 1, j]
            c, d = upper_index[i + 1, j + 1], upper_index[i, j + 1]
            # u runs along +X, w along +Y: counterclockwise seen from +Z (outside).
            triangles += [(a, b, c), (a, c, d)]
            a, b = lower_index[i, j], lower_index[i + 1, j]
            c, d = lower_index[i + 1, j + 1], lower_index[i, j + 1]
            triangles += [(a, c, b), (a, d, c)]
    for j, outward_y in ((0, -1.0), (nw - 1, 1.0)):
        # A ladder between the upper and lower rows of the end section; the first and
        # last rungs are triangles because the rows meet at the two edges.
        U_j, L_j = upper_index[:, j], lower_index[:, j]
        cap = [(U_j[0], U_j[1], L_j[1]), (U_j[-2], U_j[-1], L_j[-2])]
        for i in range(1, nu - 2):
            cap += [(U_j[i], U_j[i + 1], L_j[i + 1]), (U_j[i], L_j[i + 1], L_j[i])]
        cap = np.array(cap)
        normal = np.cross(vertices[cap[:, 1]] - vertices[cap[:, 0]],
                          vertices[cap[:, 2]] - vertices[cap[:, 0]])
        if np.sum(normal[:, 1]) * outward_y < 0:
            cap = cap[:, ::-1]
        triangles += [tuple(t) for t in cap]
    return vertices, np.array(triangles, dtype=int)


def GearMesh(*, module: float = 0.004, teeth: int = 20, pressure_angle_deg: float = 20.0,
             face_width: float = 0.02, point_spacing: float | None = None,
             inner_ring_samples: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of the solid spur gear: the outline of
    :func:`gear_outline` extruded from z = 0 to z = face_width, with caps.

    Each cap is a fan from the axis to a ring inside the root circle, zipped to the
    outline by polar angle (the outline's polar angle never decreases, so the zip gives
    triangles that neither overlap nor flip; checked below).
    """
    outline = gear_outline(module=module, teeth=teeth,
                           pressure_angle_deg=pressure_angle_deg,
                           point_spacing=point_spacing)
    K = len(outline)
    r_ring = 0.6 * gear_radii(module=module, teeth=teeth,
                              pressure_angle_deg=pressure_angle_deg)["root"]
    angle_outline = np.unwrap(np.arctan2(outline[:, 1], outline[:, 0]))
    ring_angle = angle_outline[0] + 2 * math.pi * np.arange(inner_ring_samples) \
        / inner_ring_samples + math.pi / inner_ring_samples
    ring = r_ring * np.column_stack([np.cos(ring_angle), np.sin(ring_angle)])
    # Per cap: outline (K), ring (M), centre (1).
    M = inner_ring_samples
    cap_triangles = [(K + M, K + j, K + (j + 1) % M) for j in range(M)]
    xy = np.concatenate([outline, ring, [[0.0, 0.0]]])

    def area(a, b, c):
        e1, e2 = xy[b] - xy[a], xy[c] - xy[a]
        return e1[0] * e2[1] - e1[1] * e2[0]

    # The zip: a bridge edge from ring vertex j to outline vertex i sweeps
    # counterclockwise, taking the next outline or ring vertex, whichever comes first by
    # polar angle, unless that triangle would be flipped (as over an outward radial edge
    # with the ring vertex behind it). It starts from the ring vertex just before
    # outline vertex 0 and ends there.
    outline_next = np.append(angle_outline[1:], angle_outline[0] + 2 * math.pi)
    ring_next = np.append(ring_angle, ring_angle[0] + 2 * math.pi)  # ring_next[j+1]
    i, j = 0, -1
    while i < K or j < M - 1:
        outer = (K + j % M, i, (i + 1) % K)
        inner = (K + j % M, i % K, K + (j + 1) % M)
        take_outer = j >= M - 1 or (i < K and outline_next[i] <= ring_next[j + 1])
        if take_outer and area(*outer) <= 0 and j < M - 1:
            take_outer = False
        elif not take_outer and area(*inner) <= 0 and i < K:
            take_outer = True
        if take_outer:
            cap_triangles.append(outer)
            i += 1
        else:
            cap_triangles.append(inner)
            j += 1
    cap = np.array(cap_triangles)
    areas = np.array([area(*t) for t in cap])
    shoelace = 0.5 * np.sum(outline[:, 0] * np.roll(outline[:, 1], -1)
                            - outline[:, 1] * np.roll(outline[:, 0], -1))
    # Positive triangles whose areas add up to the outline's area tile it exactly.
    if np.any(areas <= 0) or abs(0.5 * areas.sum() - shoelace) > 1e-9 * shoelace:
        raise ValueError("gear cap triangulation failed: increase inner_ring_samples")
    n = len(xy)
    vertices = np.concatenate([np.column_stack([xy, np.zeros(n)]),
                               np.column_stack([xy, np.full(n, float(face_width))])])
    top = cap + n
    bottom = cap[:, ::-1]
    walls = []
    for k in range(K):
        a, b = k, (k + 1) % K
        # Outline counterclockwise: e x Z points outward.
        walls += [(a, b, b + n), (a, b + n, a + n)]
    triangles = np.concatenate([bottom, top, np.array(walls)])
    return vertices, triangles


def WriteObj(filename, vertices: np.ndarray, triangles: np.ndarray, comment: str) -> None:
    """Writes a triangle mesh as Wavefront OBJ (metres, 1-based indices)."""
    lines = [f"# {line}" for line in comment.splitlines()]
    lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles]
    Path(filename).write_text("\n".join(lines) + "\n")


def ReadObj(filename) -> tuple[np.ndarray, np.ndarray]:
    """Reads the vertices and triangles of an OBJ written by :func:`WriteObj`."""
    vertices, triangles = [], []
    for line in Path(filename).read_text().splitlines():
        fields = line.split()
        if fields and fields[0] == "v":
            vertices.append([float(v) for v in fields[1:4]])
        elif fields and fields[0] == "f":
            triangles.append([int(v.split("/")[0]) - 1 for v in fields[1:4]])
    return np.array(vertices), np.array(triangles, dtype=int)


def WriteBladeMesh(filename, **blade_args) -> None:
    """Writes the solid blade of :func:`BladeMesh` (same keyword arguments) as OBJ."""
    vertices, triangles = BladeMesh(**blade_args)
    WriteObj(filename, vertices, triangles,
             "Twisted NACA blade, workpiece frame P, metres; written by "
             "drake_pathfollow.workpieces.\n" + repr(blade_args))


def WriteGearMesh(filename, **gear_args) -> None:
    """Writes the solid spur gear of :func:`GearMesh` (same keyword arguments) as OBJ."""
    vertices, triangles = GearMesh(**gear_args)
    WriteObj(filename, vertices, triangles,
             "Involute spur gear, workpiece frame P, metres; written by "
             "drake_pathfollow.workpieces.\n" + repr(gear_args))


def _sdf_text(model_name: str, mesh_name: str, mass: float, p_PScm: np.ndarray,
              I_Scm: np.ndarray, color: str) -> str:
    uri = f"package://drake_pathfollow/workpieces/{mesh_name}"
    x, y, z = np.round(p_PScm, 9) + 0.0  # no "-0.000000000" in the file
    return f"""<?xml version="1.0"?>
<!-- Written by `python -m drake_pathfollow.workpieces`; do not edit by hand.
     The link frame is the workpiece frame P of drake_pathfollow.path.generators.
     Mass properties come from the mesh volume (drake CalcSpatialInertia). Drake uses
     the convex hull of a non-convex mesh for point contact. -->
<sdf version="1.9">
  <model name="{model_name}">
    <link name="workpiece">
      <inertial>
        <pose>{x:.9f} {y:.9f} {z:.9f} 0 0 0</pose>
        <mass>{mass:.6f}</mass>
        <inertia>
          <ixx>{I_Scm[0, 0]:.9e}</ixx>
          <ixy>{I_Scm[0, 1]:.9e}</ixy>
          <ixz>{I_Scm[0, 2]:.9e}</ixz>
          <iyy>{I_Scm[1, 1]:.9e}</iyy>
          <iyz>{I_Scm[1, 2]:.9e}</iyz>
          <izz>{I_Scm[2, 2]:.9e}</izz>
        </inertia>
      </inertial>
      <visual name="visual">
        <geometry>
          <mesh><uri>{uri}</uri></mesh>
        </geometry>
        <material><diffuse>{color}</diffuse></material>
      </visual>
      <collision name="collision">
        <geometry>
          <mesh><uri>{uri}</uri></mesh>
        </geometry>
      </collision>
    </link>
  </model>
</sdf>
"""


def WriteWorkpieceSdf(filename, *, model_name: str, mesh_filename, density: float,
                      color: str) -> None:
    """Writes a one-link SDFormat model of the closed OBJ mesh, with the mass properties
    of a solid of the given density (kg/m³)."""
    from pydrake.geometry import Mesh
    from pydrake.multibody.tree import CalcSpatialInertia

    M_PPo_P = CalcSpatialInertia(Mesh(str(mesh_filename)), density)
    mass = M_PPo_P.get_mass()
    p_PScm = M_PPo_P.get_com()
    I_Scm = M_PPo_P.Shift(p_PScm).CalcRotationalInertia().CopyToFullMatrix3()
    Path(filename).write_text(_sdf_text(model_name, Path(mesh_filename).name, mass,
                                        p_PScm, I_Scm, color))


def WriteAllWorkpieces(directory=MODELS_DIRECTORY) -> list[Path]:
    """Writes blade.obj, blade.sdf, gear.obj and gear.sdf with the default arguments."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    WriteBladeMesh(directory / "blade.obj")
    WriteGearMesh(directory / "gear.obj")
    WriteWorkpieceSdf(directory / "blade.sdf", model_name="blade",
                      mesh_filename=directory / "blade.obj", density=ALUMINIUM_DENSITY,
                      color="0.75 0.76 0.78 1")
    WriteWorkpieceSdf(directory / "gear.sdf", model_name="gear",
                      mesh_filename=directory / "gear.obj", density=STEEL_DENSITY,
                      color="0.55 0.56 0.6 1")
    return [directory / name for name in ("blade.obj", "blade.sdf", "gear.obj",
                                          "gear.sdf")]


def main(argv=None) -> int:
    """``python -m drake_pathfollow.workpieces [--out DIR]``: rewrites the committed
    models of a source checkout, or writes them to DIR. An installed package's own models
    are not written over (a new user's ``--help`` was taken as the command, and rewrote
    the files inside site-packages)."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m drake_pathfollow.workpieces",
        description="Write the blade and gear workpiece models (OBJ and SDFormat) from "
                    "the path generators' surfaces.")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help=f"the folder to write them to (default: the source "
                             f"checkout's {MODELS_DIRECTORY})")
    args = parser.parse_args(argv)
    directory = args.out
    if directory is None:
        installed = {"site-packages", "dist-packages"} & set(MODELS_DIRECTORY.resolve().parts)
        if installed:
            parser.error(f"the models folder {MODELS_DIRECTORY} is an installed package's: "
                         "its files are not written over; give --out DIR")
        directory = MODELS_DIRECTORY
    for path in WriteAllWorkpieces(directory):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
