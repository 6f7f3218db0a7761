"""A speed limit along the path from what the joints can do there.

CurvatureSpeedLimit bounds how fast the *tool* may turn. The joints that turn it can
need far more than the tool's rate suggests: in the blade raster's 7.5 mm U-turns at the
tool's 5.6 rad/s and 16 rad/s² the IRB 120's joint 6 needs 1.5 times its acceleration
limit, and the differential IK then cannot keep the tool's direction (its fallback).
Along the path the joint angles are a function of arc length, q(s), so at path speed v
(tangential acceleration left to the speed profile)

    q̇ = q'(s) v,    q̈ ≈ q''(s) v²,

and v ≤ margin · min_j min(q̇_max,j / |q'_j|, sqrt(q̈_max,j / |q''_j|)) keeps every joint
within that fraction of its limits while the tool is on the path. q'(s) comes from the
arm's Jacobian at the joint angles along the path, J(q) q' = [ω'; t̂] (the tool frame's
rotation and the unit tangent per metre of path), and q'' from differences of q'.
"""

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable

from drake_pathfollow.control.path_orientation import ToolOrientationsAlongPath
from drake_pathfollow.path import DesiredPath


def JointSpeedBound(dq_ds, d2q_ds2, velocity_limit, acceleration_limit, *,
                    margin: float = 0.8) -> np.ndarray:
    """The largest path speed at each sample (rows of q'(s) in rad/m and of q''(s) in
    rad/m²) at which no joint exceeds ``margin`` of its velocity or acceleration limit,
    m/s (inf where nothing binds)."""
    if not 0 < margin <= 1:
        raise ValueError(f"JointSpeedBound: margin must be in (0, 1], got {margin}")
    dq_ds = np.abs(np.asarray(dq_ds, dtype=float))
    d2q_ds2 = np.abs(np.asarray(d2q_ds2, dtype=float))
    with np.errstate(divide="ignore"):
        by_speed = margin * np.asarray(velocity_limit, float) / dq_ds
        by_acceleration = np.sqrt(margin * np.asarray(acceleration_limit, float) / d2q_ds2)
    return np.minimum(by_speed, by_acceleration).min(axis=1)


def JointPathDerivatives(plant, frame_E, path: DesiredPath, sbar, q_along_path,
                         travel_axis_E, approach_axis_E,
                         travel=None, rotations=None) -> tuple[np.ndarray, np.ndarray]:
    """q'(s) and q''(s) (rad/m, rad/m²) at the samples s̄ where the arm has the joint
    angles ``q_along_path`` (e.g. from CheckPathReachable), with the tool oriented as
    the travel mode ``travel`` puts it (ToolOrientationsAlongPath; None: tool_axis), or
    as ``rotations`` (RotationMatrix per s̄) says."""
    sbar = np.asarray(sbar, dtype=float)
    q_along_path = np.asarray(q_along_path, dtype=float)
    if len(sbar) < 3 or q_along_path.shape[0] != len(sbar):
        raise ValueError(f"JointPathDerivatives: need 3 or more samples and one row of "
                         f"joint angles per s̄, got {len(sbar)} s̄ and "
                         f"{q_along_path.shape[0]} rows")
    ds = np.diff(sbar) * path.speed
    if rotations is None:
        rotations = ToolOrientationsAlongPath(path, sbar, travel_axis_E, approach_axis_E,
                                              travel)
    context = plant.CreateDefaultContext()
    world = plant.world_frame()
    dq_ds = np.empty_like(q_along_path)
    for i, q in enumerate(q_along_path):
        # The tool frame's rotation per metre, by a central difference (one-sided at
        # the ends), expressed in W.
        before, after = max(i - 1, 0), min(i + 1, len(sbar) - 1)
        relative = (rotations[before].inverse() @ rotations[after]).ToAngleAxis()
        length = float(np.sum(ds[before:after]))
        w_per_metre = rotations[before].matrix() @ (relative.axis() * relative.angle()
                                                     / length)
        tangent = path.velocity(sbar[i])
        tangent = tangent / np.linalg.norm(tangent)
        plant.SetPositions(context, q)
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E,
                                              np.zeros(3), world, world)
        dq_ds[i] = np.linalg.lstsq(J, np.concatenate([w_per_metre, tangent]),
                                   rcond=None)[0]
    s = np.concatenate([[0.0], np.cumsum(ds)])
    d2q_ds2 = np.gradient(dq_ds, s, axis=0)
    return dq_ds, d2q_ds2
