"""Where a desired path comes back to a place it has already passed (crosses or runs
over itself), for the planning's messages.

Two points of P̄ at parameters far apart along the path (more than SEPARATION) but
closer than CROSSING_DISTANCE in space make a self-crossing. A figure-8, a looped path
(a prolate cycloid) or a circle run for more than one turn have one; a raster's passes,
millimetres apart, and a closed path's seam do not.

Candidates come from a KD-tree over samples of P̄ every SAMPLE_SPACING: where two
branches cross, the sample of each branch nearest the crossing lies within half a spacing
of it, so some pair of samples lies within one spacing of each other. Each candidate is
refined by Gauss–Newton on r(a, b) = P̄(a) − P̄(b) (the closest points of the two
branches) before it is compared with CROSSING_DISTANCE.
"""

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

# Samples of P̄ for the candidates, m.
SAMPLE_SPACING = 1e-3
# Along-path distance below which two points belong to the same pass, m: a few tool
# widths. Points of one smooth pass SEPARATION apart along it are farther apart than
# SAMPLE_SPACING unless it bends with a radius below ~1 mm, itself a loop at that scale.
SEPARATION = 5e-3
# Two branches closer than this cross, m: a scanner's noise on a surface, far below the
# 2 mm spacing of the shipped rasters' passes.
CROSSING_DISTANCE = 1e-4

_GAUSS_NEWTON_ITERATIONS = 30


@dataclasses.dataclass(frozen=True)
class SelfCrossing:
    """The path at s̄ = sbar_first and at s̄ = sbar_second (> sbar_first) passes within
    ``distance`` (m) of ``point`` (W, m); control points (indices in the user's input)
    nearest each pass."""
    sbar_first: float
    sbar_second: float
    point: np.ndarray
    distance: float
    control_point_first: int
    control_point_second: int


def FindSelfCrossings(path, *, sbar_end=None) -> list[SelfCrossing]:
    """The self-crossings of ``path`` (a DesiredPath) with both passes at s̄ ≤ sbar_end
    (default: the whole path), in order of the second pass, one per place."""
    duration = path.duration if sbar_end is None else min(float(sbar_end), path.duration)
    spacing = SAMPLE_SPACING / path.speed
    count = max(2, int(np.ceil(duration / spacing)) + 1)
    sbar = np.linspace(0.0, duration, count)
    samples = path.position(sbar)
    pairs = cKDTree(samples).query_pairs(SAMPLE_SPACING * (1 + 1e-9),
                                         output_type="ndarray")
    if not len(pairs):
        return []
    separation = SEPARATION / path.speed
    pairs = pairs[np.abs(sbar[pairs[:, 0]] - sbar[pairs[:, 1]]) > separation]
    if path.closed:
        # The seam: the end of a loop meets its start.
        around = path.duration - np.abs(sbar[pairs[:, 0]] - sbar[pairs[:, 1]])
        pairs = pairs[around > separation]
    if not len(pairs):
        return []
    first = np.minimum(pairs[:, 0], pairs[:, 1])
    second = np.maximum(pairs[:, 0], pairs[:, 1])
    a, b = _ClosestPoints(path, sbar[first], sbar[second], duration)
    distance = np.linalg.norm(path.position(a) - path.position(b), axis=1)
    crossing = np.flatnonzero((distance < CROSSING_DISTANCE)
                              & (np.abs(b - a) > separation))
    control_sbar = path.control_sbar
    control_indices = path.control_indices
    found: list[SelfCrossing] = []
    for row in crossing[np.argsort(b[crossing], kind="stable")]:
        if any(abs(a[row] - c.sbar_first) <= separation
               and abs(b[row] - c.sbar_second) <= separation for c in found):
            continue
        point = 0.5 * (path.position(a[row]) + path.position(b[row]))
        found.append(SelfCrossing(
            float(a[row]), float(b[row]), point, float(distance[row]),
            int(control_indices[np.argmin(np.abs(control_sbar - a[row]))]),
            int(control_indices[np.argmin(np.abs(control_sbar - b[row]))])))
    return found


def _ClosestPoints(path, a, b, duration):
    """Gauss–Newton on P̄(a) − P̄(b) = 0 from (a, b), rows independent, inside
    [0, duration]; the normal equations are damped, so parallel branches (a path run
    over itself) take a least-norm-like step instead of a singular one."""
    a, b = a.copy(), b.copy()
    for _ in range(_GAUSS_NEWTON_ITERATIONS):
        residual = path.position(a) - path.position(b)
        va, vb = path.velocity(a), path.velocity(b)
        aa, bb = np.sum(va * va, axis=1), np.sum(vb * vb, axis=1)
        ab = -np.sum(va * vb, axis=1)
        ga, gb = -np.sum(va * residual, axis=1), np.sum(vb * residual, axis=1)
        damping = 1e-9 * (aa + bb)
        aa, bb = aa + damping, bb + damping
        determinant = aa * bb - ab * ab
        step_a = (bb * ga - ab * gb) / determinant
        step_b = (aa * gb - ab * ga) / determinant
        a = np.clip(a + step_a, 0.0, duration)
        b = np.clip(b + step_b, 0.0, duration)
        if max(np.max(np.abs(step_a)), np.max(np.abs(step_b))) * path.speed < 1e-12:
            break
    return a, b
