"""The tool orientation the path asks for at s̄: the travel axis along its tangent and the
approach axis against its surface normal. The start pose, the reach check along the path
and the joint speed limit all put the tool this way."""

import numpy as np
from pydrake.math import RotationMatrix

from drake_pathfollow.path import DesiredPath


def ToolOrientationOnPath(path: DesiredPath, sbar: float, travel_axis_E,
                          approach_axis_E) -> RotationMatrix:
    """R_WE with the travel axis along the path tangent and the approach axis against
    the surface normal at s̄."""
    a_E = np.asarray(travel_axis_E, dtype=float)
    b_E = np.asarray(approach_axis_E, dtype=float)
    a_W = path.velocity(sbar) / np.linalg.norm(path.velocity(sbar))
    b_W = -np.asarray(path.normal(sbar), dtype=float)
    b_W = b_W - a_W * (a_W @ b_W)
    b_W /= np.linalg.norm(b_W)
    # R_WE maps the E basis (a_E, b_E, a_E × b_E) onto the W basis (a_W, b_W, a_W × b_W).
    basis_E = np.column_stack([a_E, b_E, np.cross(a_E, b_E)])
    basis_W = np.column_stack([a_W, b_W, np.cross(a_W, b_W)])
    return RotationMatrix(basis_W @ basis_E.T)
