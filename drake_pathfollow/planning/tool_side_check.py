"""Before motion: the tool on the outer side of the surface, and a start that does not
skip the start of the path (QA6_cell 1 and 3).

Normals that point into the part, or a controller.approach_axis_E that points from the
TCP back to the flange, make the tool press from inside the material: the run follows
the path to "path completed" with the spindle through the part (QA6_cell: the flange
115 mm behind a blade's back face, no warning). A start offset along the path puts the
start's foot point that far along it, and the first stretch is never followed.
"""

import functools
import math
import warnings
import xml.etree.ElementTree as ElementTree

import numpy as np
from pydrake.geometry import ReadObjToTriangleSurfaceMesh

from drake_pathfollow.analysis.metrics import (
    DEFAULT_END_TOLERANCE, OpenLength, StartSkipCounts)
from drake_pathfollow.control.path_orientation import ToolOrientationsAlongPath
from drake_pathfollow.control.travel import DesiredApproachAxisInPlaneOnFloats
from drake_pathfollow.models import (
    ROBOT_FLANGE_FRAME, ModelFile, ModelFileBroken, WorkpieceModelFile)
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.path.points_io import MAXIMUM_COORDINATE
from drake_pathfollow.path.projection import StartFootPoint
from drake_pathfollow.scenario import PoseFromConfig, ScenarioError, ScenarioErrorPrefix

# Spacing of the path samples the tool side is checked at, m, and their largest number.
TOOL_SIDE_SPACING = 5e-3
TOOL_SIDE_MAX_SAMPLES = 200
# How far from the path point towards the flange (against the planned approach axis) the
# point that must lie outside the workpiece is, m: beyond the mesh's facets' departure
# from the true surface (under 0.25 mm on the shipped parts) and within the part's
# thickness under the path (the blade raster's is 4.3 to 14 mm), so that normals into
# the part put it inside. (The gear paths run along the top face's edge: 3 mm under it
# lies on the flank, where the test may go either way; the outward side is clear.)
TOOL_SIDE_CLEARANCE = 3e-3
# Without a workpiece model: a_W · z_W above this (the approach axis within 60° of +Z_W)
# is the tool pressing upward.
UPWARD_APPROACH = 0.5
# A start whose foot point lies further than this along the path (and further along it
# than off it: StartSkipCounts) skips that much of it, m: the metrics' end tolerance.
START_ALONG_TOLERANCE = DEFAULT_END_TOLERANCE
# The rays the inside test casts, skew to any axis and to each other; points per block of
# the test (its arrays are block × the triangles near the block's rays).
RAY_DIRECTIONS = ((0.3141593, 0.2718282, 0.9101), (-0.6180340, 0.4142136, 0.6674),
                  (0.5772157, -0.7320508, -0.3617))
_RAY_BLOCK = 8


def FlangeFromTcp(plant, frame_E) -> np.ndarray:
    """p_EF_E: the robot flange's (tool0) origin seen from the TCP frame E, m. The tool is
    welded to the flange, so any joint angles give the same."""
    context = plant.CreateDefaultContext()
    flange = plant.GetFrameByName(ROBOT_FLANGE_FRAME)
    return np.asarray(plant.CalcRelativeTransform(context, frame_E, flange).translation(),
                      dtype=float)


def CheckApproachAxis(scenario, plant, frame_E) -> None:
    """Refuses a controller.approach_axis_E that points from the TCP back towards the
    tool's flange (b_E · (−p_EF_E) < 0): the tool would press towards its own flange,
    through the part with its spindle (QA6_cell: [0, 0, −1] with the sanding tool ran to
    "path completed" with the flange 115 mm inside the part)."""
    p_EF_E = FlangeFromTcp(plant, frame_E)
    length = float(np.linalg.norm(p_EF_E))
    if length == 0.0:
        return  # a TCP on the flange: no side to tell
    b_E = np.asarray(scenario.controller.approach_axis_E, dtype=float)
    away = -p_EF_E / length
    if b_E @ away >= 0.0:
        return
    raise ScenarioError(
        f"{ScenarioErrorPrefix(scenario)}controller.approach_axis_E {_Format(b_E)} points "
        f"from the TCP back towards the flange (tool {scenario.tool}: the flange is at "
        f"{_Format(p_EF_E * 1e3)} mm from the TCP in E): the tool would press its "
        f"spindle into the part; the approach axis points out of the tool's face into "
        f"the surface: {_Format(away)} for this tool")


def PlannedApproachAxes(path: DesiredPath, sbar, travel_axis_E, approach_axis_E,
                        travel=None) -> np.ndarray:
    """The approach axis in W the run gives the tool at each s̄, (n, 3): tool_plane's
    target (against the normal with the lead and tilt, DesiredApproachAxisInPlane; the
    heading does not change it), else tool_axis's R_WE · b_E (ToolOrientationsAlongPath,
    closed form)."""
    sbar = np.asarray(sbar, dtype=float).ravel()
    if travel is not None and travel.mode == "tool_plane":
        axes = []
        for s in sbar:
            _, dP, _, normal = path.PointFrameFloats(s)
            axes.append(DesiredApproachAxisInPlaneOnFloats(
                dP, normal, travel.lead_angle, travel.tilt_angle))
        return np.array(axes, dtype=float).reshape(-1, 3)
    b_E = np.asarray(approach_axis_E, dtype=float)
    rotations = ToolOrientationsAlongPath(path, sbar, travel_axis_E, approach_axis_E,
                                          travel)
    return np.array([R.matrix() @ b_E for R in rotations]).reshape(-1, 3)


def ToolSideSamples(path: DesiredPath) -> np.ndarray:
    """The s̄ the tool side is checked at: every TOOL_SIDE_SPACING of path, ends
    included, at most TOOL_SIDE_MAX_SAMPLES."""
    count = min(TOOL_SIDE_MAX_SAMPLES,
                max(2, int(math.ceil(path.length / TOOL_SIDE_SPACING)) + 1))
    return np.linspace(0.0, path.duration, count)


@functools.lru_cache(maxsize=8)
def WorkpieceMesh(workpiece: str) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) in the workpiece frame P, m; triangles (m, 3) vertex indices) of
    the collision mesh of the workpiece model ``workpiece`` (models.WORKPIECE_MODELS): the
    OBJ its SDF's collision geometry names, read by Drake (ReadObjToTriangleSurfaceMesh)
    with the SDF's scale. The shipped meshes are closed and in P with no pose of their
    own."""
    # ModelFile, not the package map's ResolveUrl: a missing file is said as one.
    sdf_file = WorkpieceModelFile(workpiece)
    root = ElementTree.parse(sdf_file).getroot()
    mesh = root.find(".//collision/geometry/mesh")
    if mesh is None or mesh.find("uri") is None:
        raise ValueError(f"{sdf_file}: workpiece '{workpiece}' has no collision mesh")
    uri = mesh.find("uri").text.strip()
    obj_file = ModelFile(uri) if "://" in uri else sdf_file.parent / uri
    scale_text = mesh.findtext("scale")
    scale = 1.0 if not scale_text else float(scale_text.split()[0])
    try:
        surface = ReadObjToTriangleSurfaceMesh(str(obj_file), scale=scale)
    except RuntimeError as e:
        # An emptied or garbled OBJ: Drake's refusal, a traceback before.
        raise ModelFileBroken(
            f"{obj_file}: the workpiece's mesh cannot be read: "
            f"{str(e).strip().splitlines()[0][:300]}; restore the file, or reinstall "
            "drake_pathfollow") from None
    vertices = np.array(surface.vertices(), dtype=float).reshape(-1, 3)
    triangles = np.array([[t.vertex(i) for i in range(3)] for t in surface.triangles()],
                         dtype=np.int64).reshape(-1, 3)
    span = float(np.max(np.ptp(vertices, axis=0))) if len(vertices) else 0.0
    if span > MAXIMUM_COORDINATE:
        # A mesh exported in mm is read as metres, a thousand times the part: the path
        # was then refused as running "through the workpiece", units unnamed (a new
        # user's hands).
        in_mm = (f" (in mm: {span / 1000:g} m, an SDF <scale> of 0.001 takes it there)"
                 if span / 1000 <= MAXIMUM_COORDINATE else "")
        raise ModelFileBroken(
            f"{obj_file}: the workpiece's mesh spans {span:g} m, more than the "
            f"{MAXIMUM_COORDINATE:g} m a cell does: is it in millimetres?{in_mm}")
    # Shared by every caller (cached): read-only.
    vertices.setflags(write=False)
    triangles.setflags(write=False)
    return vertices, triangles


def RayCrossingsInside(points, vertices, triangles, direction) -> np.ndarray:
    """Whether each point lies inside the closed triangle mesh by the parity of the
    triangles a ray from it along ``direction`` crosses, (k,) bool: the mesh and points
    seen along the ray (a 2-D point-in-triangle test by the signs of the edge functions),
    the crossings in front of the point counted. Vectorised over the triangles, in
    blocks of points. A ray through an edge or a vertex is missed by both triangles
    there: RAY_DIRECTIONS are skew to the meshes' grids, and PointsInsideMesh votes."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    u = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    basis = np.column_stack([u, np.cross(d, u), d])
    corners = (np.asarray(vertices, dtype=float) @ basis)[np.asarray(triangles)]
    low, high = corners[:, :, :2].min(axis=1), corners[:, :, :2].max(axis=1)
    seen = np.asarray(points, dtype=float).reshape(-1, 3) @ basis
    inside = np.empty(len(seen), dtype=bool)
    for start in range(0, len(seen), _RAY_BLOCK):
        block = seen[start:start + _RAY_BLOCK]
        # Only the triangles that the block's rays may cross (the block's points are
        # neighbours along the path): a tenth of the blade's for 8 points 5 mm apart.
        near = np.flatnonzero(np.all(high >= block[:, :2].min(axis=0), axis=1)
                              & np.all(low <= block[:, :2].max(axis=0), axis=1))
        (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = (corners[near, k].T for k in range(3))
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        sign = np.sign(area)
        px, py, pz = block[:, 0:1], block[:, 1:2], block[:, 2:3]
        e0 = (x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)
        e1 = (x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)
        e2 = (x0 - px) * (y1 - py) - (x1 - px) * (y0 - py)
        hit = (e0 * sign > 0) & (e1 * sign > 0) & (e2 * sign > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            # Where the ray meets the triangle's plane (barycentric weights e / area).
            depth = (e0 * z0 + e1 * z1 + e2 * z2) / area
        crossings = np.count_nonzero(hit & (depth > pz), axis=1)
        inside[start:start + len(block)] = crossings % 2 == 1
    return inside


def PointsInsideMesh(points, vertices, triangles) -> np.ndarray:
    """Whether each point lies inside the closed mesh, (k,) bool: the majority of
    RayCrossingsInside along the RAY_DIRECTIONS. (Not Drake's signed distance to a Mesh:
    it takes the mesh's convex hull.)"""
    votes = sum(RayCrossingsInside(points, vertices, triangles, d).astype(int)
                for d in RAY_DIRECTIONS)
    return votes * 2 > len(RAY_DIRECTIONS)


def InsideWorkpiece(scenario, points_W) -> np.ndarray:
    """Whether each point (k, 3) in W lies inside the scenario's workpiece mesh posed by
    X_WP, (k,) bool. (The points go to P: the mesh stays where it was read.)"""
    vertices, triangles = WorkpieceMesh(scenario.workpiece)
    X_WP = PoseFromConfig(scenario.X_WP)
    return PointsInsideMesh((np.asarray(points_W, dtype=float) - X_WP.translation())
                            @ X_WP.rotation().matrix(), vertices, triangles)


def CheckToolSide(scenario, path: DesiredPath, travel=None) -> None:
    """The tool on the outer side of the surface along the path (QA6_cell 1).

    With a workpiece model (scenario.workpiece not "none"), at ToolSideSamples the point
    TOOL_SIDE_CLEARANCE from the path towards the flange (against the planned approach
    axis) must lie outside the workpiece's mesh posed by X_WP. More than half of them
    inside with the point as far on the other side outside is refused (ScenarioError:
    the normals point into the material), and so is more than half of them inside with
    the other side inside too (the path runs through the part: not its path, or X_WP
    off); fewer inside is warned, naming the first stretch (a few flipped normals, or a
    stretch through the part). Without a model, an approach axis
    pointing up (a_W · z_W > UPWARD_APPROACH) over more than half the samples is warned:
    a part worked from below is legitimate."""
    control = scenario.controller
    sbar = ToolSideSamples(path)
    b_W = PlannedApproachAxes(path, sbar, control.travel_axis_E, control.approach_axis_E,
                              travel)
    b_W /= np.linalg.norm(b_W, axis=1)[:, None]
    along_mm = sbar * path.speed * 1e3
    if scenario.workpiece == "none":
        upward = b_W[:, 2] > UPWARD_APPROACH
        if np.count_nonzero(upward) > len(sbar) / 2:
            warnings.warn(
                f"tool side: the tool presses upward (+Z_W) over "
                f"{np.count_nonzero(upward)} of {len(sbar)} points along the path "
                f"(approach axis within 60° of +Z_W, from {along_mm[upward][0]:.1f} mm "
                "along it): are the path's normals into the material? They must point "
                "out of it, as CAD and scanners export them (a part worked from below is "
                "fine; workpiece none: no model to check the side against)", stacklevel=3)
        return
    def Inside(points_W):
        return InsideWorkpiece(scenario, points_W)

    p_W = path.position(sbar)
    tool_side = Inside(p_W - TOOL_SIDE_CLEARANCE * b_W)
    count = int(np.count_nonzero(tool_side))
    if count == 0:
        return
    # Reversed normals put the material on the tool's side and the air on the other; a
    # path through the part (one for another part, or X_WP off) has material on both.
    flipped = tool_side & ~Inside(p_W + TOOL_SIDE_CLEARANCE * b_W)
    inside = np.flatnonzero(tool_side)
    first = int(inside[0])
    last = first
    while last + 1 < len(tool_side) and tool_side[last + 1]:
        last += 1
    # The stretches inside: the first (from, to), and how many more, up to the last
    # (QA7: 22 points spread over a helix read as one 0 mm stretch).
    stretches = 1 + int(np.count_nonzero(np.diff(inside) > 1))
    more = ("" if stretches == 1 else
            f"; {stretches} stretches in all, the last ending at "
            f"{along_mm[int(inside[-1])]:.1f} mm")
    where = (f"{count} of {len(sbar)} points {TOOL_SIDE_CLEARANCE * 1e3:g} mm from the "
             f"path on the tool's side (against the approach axis) lie inside the "
             f"workpiece {scenario.workpiece} at X_WP, the first stretch from "
             f"{along_mm[first]:.1f} to {along_mm[last]:.1f} mm along the path{more}")
    if np.count_nonzero(flipped) > len(sbar) / 2:
        # The normals are the points file's when the path is one: named first (new-user
        # audit: the scenario was blamed for a points file's flipped normals).
        prefix = ScenarioErrorPrefix(scenario)
        if scenario.path.source == "file" and scenario.path.file:
            read_by = f", read by {prefix[:-2]}" if prefix else ""
            prefix = f"{scenario.path.file} (path.file{read_by}): "
        raise ScenarioError(
            f"{prefix}the tool would run inside the workpiece: "
            f"{where}, the other side in the open; do the path's normals point into the "
            "material? They must point out of it, as CAD and scanners export them (a path "
            "without normals takes +Z_W); or controller.approach_axis_E "
            f"{_Format(control.approach_axis_E)} is reversed for this tool")
    if count > len(sbar) / 2:
        # Most of the path 3 mm and more inside the part, both sides of it material: no
        # finishing pass runs that deep (a cut is a fraction of a millimetre), so the
        # path is not this part's or not where X_WP puts it (new-user audit: a path 5 mm
        # inside the blade was warned of a stretch, then "path completed").
        raise ScenarioError(
            f"{ScenarioErrorPrefix(scenario)}the path runs through the workpiece: "
            f"{where}, on the other side too: is the path for another part, X_WP off, "
            "or the points in another frame (path.in_workpiece_frame, --points-frame)?")
    warnings.warn(
        f"tool side: the tool would run inside the workpiece there: {where}; are the "
        "path's normals flipped there (they must point out of the material), or does the "
        "path run through the part (a path for another part, or X_WP)?", stacklevel=3)


# Samples of the straight line from the start to the path's start checked against the
# workpiece (CheckStartSide), and how much of it next to the path is not (the tool
# touches the surface there).
_START_LINE_SAMPLES = 25
# How far into the material (against the path's normal at its start, m) a start may lie
# before it is refused (with a model) or warned of (without): a start on the surface is
# one, and a normal's direction is only as good as the data's.
START_INTO_MATERIAL = 1e-3


def CheckStartSide(scenario, path: DesiredPath, p_start, source: str) -> None:
    """The tool's start, and the straight line from it onto the path's start (where the
    move to the start and the converging path take it), outside the workpiece: a start
    inside the part is refused (ScenarioError), since on the robot the move to the start
    drives the tool into it (a new user's hands: start_offset [0, 0, -0.01] on the blade
    started 1 mm inside it and ran 30 mm through it, "path completed"). Without a model,
    a start more than START_INTO_MATERIAL into the material by the path's normal at its
    start is warned of. ``source`` says where the start comes from."""
    p_start = np.asarray(p_start, dtype=float)
    p0, _, _, normal = path.PointFrameFloats(0.0)
    p0, normal = np.asarray(p0, dtype=float), np.asarray(normal, dtype=float)
    offset = p_start - p0
    unit_normal = normal / max(float(np.linalg.norm(normal)), 1e-12)
    where = f"tool at {_Format(p_start, 4)} m, {source}"
    if scenario.workpiece == "none":
        depth = -float(offset @ unit_normal)
        if depth > START_INTO_MATERIAL:
            warnings.warn(
                f"start: the start ({where}) lies {depth * 1e3:.1f} mm into the material "
                f"at the path's start, against the surface normal there, "
                f"{_Format(normal, 3)} (a path's normals point out of the material; one "
                "without normals takes +Z_W): on the robot the move to the start would "
                "push the tool into the part; start on the tool's side of the surface",
                stacklevel=3)
        return
    length = float(np.linalg.norm(offset))
    # From the start towards the path, short of the last TOOL_SIDE_CLEARANCE.
    stop = max(0.0, 1.0 - TOOL_SIDE_CLEARANCE / length) if length > 0 else 0.0
    fractions = np.linspace(0.0, stop, _START_LINE_SAMPLES)
    # Raised START_INTO_MATERIAL out along the normal: a start on a curved surface
    # beside the path is a fraction of a millimetre into it (the shipped IRB 1200 blade
    # job, 10 mm beside on a 1.7 % slope: 0.17 mm), which a pad touching it is.
    points_W = p0 + np.outer(1.0 - fractions, offset) + START_INTO_MATERIAL * unit_normal
    inside = InsideWorkpiece(scenario, points_W)
    if not np.any(inside):
        return
    what = ("the tool starts inside the workpiece" if inside[0] else
            "the line from the start onto the path's start runs through the workpiece")
    first = int(np.argmax(inside))
    raise ScenarioError(
        f"{ScenarioErrorPrefix(scenario)}start: {what} {scenario.workpiece} at X_WP ({where}; "
        f"{length * 1e3:.1f} mm from the path's start, inside from "
        f"{fractions[first] * length * 1e3:.1f} mm along that line): the move to the start "
        "would drive the tool into the part; give start_offset on the tool's side of the "
        f"surface, along the path's normal there ({_Format(normal, 3)}) or beside the path")


def WarnStartAlongPath(scenario, path: DesiredPath, p_start, period: float,
                       source: str) -> float:
    """Warns when the start's foot point (StartFootPoint) lies more than
    START_ALONG_TOLERANCE along the path, and more along it than the tool is off it
    (StartSkipCounts, the metrics' rule): the run follows the path from there, and the
    stretch before it is skipped (QA6_cell 3: start_offset [0.020, 0, 0] on the blade
    skipped its first 20 mm with "path completed"). ``source`` says where the start
    comes from ("path start + start_offset [...]", "initial_joints"). Returns the arc
    length to the foot point, m."""
    sbar = StartFootPoint(path, p_start, period)
    along = sbar * path.speed
    off_path = float(np.linalg.norm(np.asarray(p_start, dtype=float)
                                    - np.asarray(path.position(sbar), dtype=float)))
    # The metrics' rule, so that a start the plan lets pass silently is not called
    # skipped at the end (QA7: 0.8 mm along, 5 mm above, said nothing, then "NOT
    # completed").
    if not StartSkipCounts(along, off_path, START_ALONG_TOLERANCE,
                           length=OpenLength(path)):
        return along
    _, dP, _, normal = path.PointFrameFloats(0.0)
    across = np.cross(normal, dP)
    across *= np.linalg.norm(scenario.start_offset) / np.linalg.norm(across)
    hint = ("give start_offset across the path" if not np.any(across) else
            f"give start_offset across the path, e.g. {_Format(across, 4)} or its "
            "negative (beside the start, on the surface)")
    if scenario.initial_joints:
        hint = "give initial_joints with the tool beside the path start"
    warnings.warn(
        f"start: the start (tool at {_Format(p_start, 4)} m, {source}) projects "
        f"{along * 1e3:.1f} mm along the path, {off_path * 1e3:.1f} mm off it: the first {along * 1e3:.1f} mm will not be "
        f"followed; {hint}", stacklevel=3)
    return along


def _Format(vector, digits: int = 3) -> str:
    return "[" + ", ".join(f"{round(float(x), digits) + 0.0:g}" for x in vector) + "]"
