"""Where the tool starts, the joint angles that put it there, and whether the path is
within the arm's reach — checked before any motion (DESIGN.md §7)."""

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve

from drake_pathfollow.control.path_orientation import ToolOrientationOnPath
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.path.self_crossing import FindSelfCrossings


class UnreachableError(ValueError):
    """The arm cannot put the tool where the run needs it."""


@dataclass
class IkSolution:
    q: np.ndarray
    position_error: float
    orientation_error: float


def SolveToolPose(plant, frame_E, X_WE_target: RigidTransform, q_seed, *,
                  position_tolerance=1e-6, orientation_tolerance=1e-5,
                  with_joint_limits=True) -> IkSolution | None:
    """Joint angles within limits (unless ``with_joint_limits`` is False) putting frame
    E at ``X_WE_target`` (None if the solver finds none within the tolerances)."""
    ik = InverseKinematics(plant, with_joint_limits=with_joint_limits)
    q = ik.q()
    ik.AddPositionConstraint(frame_E, np.zeros(3), plant.world_frame(),
                             X_WE_target.translation() - position_tolerance,
                             X_WE_target.translation() + position_tolerance)
    ik.AddOrientationConstraint(frame_E, RotationMatrix(), plant.world_frame(),
                                X_WE_target.rotation(), orientation_tolerance)
    prog = ik.get_mutable_prog()
    # Stay near the seed: picks the branch the arm is already on.
    prog.AddQuadraticErrorCost(np.eye(len(q)), np.asarray(q_seed), q)
    prog.SetInitialGuess(q, q_seed)
    result = Solve(prog)
    if not result.is_success():
        return None
    q_solution = result.GetSolution(q)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q_solution)
    X_WE = plant.CalcRelativeTransform(context, plant.world_frame(), frame_E)
    position_error = float(np.linalg.norm(X_WE.translation() - X_WE_target.translation()))
    orientation_error = float(
        (X_WE.rotation().inverse() @ X_WE_target.rotation()).ToAngleAxis().angle())
    if position_error > 10 * position_tolerance or orientation_error > 10 * orientation_tolerance:
        return None
    return IkSolution(q_solution, position_error, orientation_error)


def SolveStartPositions(plant, frame_E, path: DesiredPath, start_offset, q_seed,
                        travel_axis_E, approach_axis_E) -> np.ndarray:
    """Joint angles with the tool at the path start plus ``start_offset`` (W, m), the
    travel axis along the path and the approach axis against the surface."""
    p_WE = path.position(0.0) + np.asarray(start_offset, dtype=float)
    R_WE = ToolOrientationOnPath(path, 0.0, travel_axis_E, approach_axis_E)
    solution = SolveToolPose(plant, frame_E, RigidTransform(R_WE, p_WE), q_seed)
    if solution is None:
        raise UnreachableError(
            f"the start pose is out of reach: tool at {np.round(p_WE, 4).tolist()} m "
            f"(path start {np.round(path.position(0.0), 4).tolist()} + start offset "
            f"{list(start_offset)}) with the tool along the path; move the workpiece or "
            "the offset")
    return solution.q


def CheckPathReachable(plant, frame_E, path: DesiredPath, q_start, travel_axis_E,
                       approach_axis_E, *, num_samples: int = 24) -> np.ndarray:
    """Solves the tool pose on the path at ``num_samples`` points, each seeded with the
    previous solution (the arm follows the path continuously), and raises
    :class:`UnreachableError` naming the first point out of reach. Returns the joint
    angles along the path, (num_samples, nq)."""
    q = np.asarray(q_start, dtype=float)
    solutions = []
    for sbar in np.linspace(0.0, path.duration, num_samples):
        R_WE = ToolOrientationOnPath(path, sbar, travel_axis_E, approach_axis_E)
        p_WE = path.position(sbar)
        solution = SolveToolPose(plant, frame_E, RigidTransform(R_WE, p_WE), q,
                                 position_tolerance=1e-5, orientation_tolerance=1e-4)
        if solution is None:
            raise UnreachableError(
                f"the path is out of reach at s̄ = {sbar:.3f} s ({sbar * path.speed:.4f} m "
                f"along it), point {np.round(p_WE, 4).tolist()} m in W, with the tool "
                "along the path and against the surface"
                + _WhyUnreachable(plant, frame_E, path, sbar, RigidTransform(R_WE, p_WE),
                                  q))
        q = solution.q
        solutions.append(q)
    return np.array(solutions)


def _WhyUnreachable(plant, frame_E, path: DesiredPath, sbar, X_WE_target, q_seed) -> str:
    """What the reach failure at s̄ comes from, as a tail for its message: a joint that
    would have to leave its limits (the pose is reachable without them) and where the
    path crosses itself (path.self_crossing; preferably a loop begun before s̄): the tool
    turns with the tangent, so each loop winds the wrist by a turn."""
    tail = ""
    winding_joint = 6
    free = SolveToolPose(plant, frame_E, X_WE_target, q_seed, position_tolerance=1e-5,
                         orientation_tolerance=1e-4, with_joint_limits=False)
    if free is not None:
        lower = plant.GetPositionLowerLimits()
        upper = plant.GetPositionUpperLimits()
        outside = np.flatnonzero((free.q < lower) | (free.q > upper))
        if len(outside):
            j = int(outside[0])
            winding_joint = j + 1
            tail += (f"; joint {j + 1} would have to reach {np.degrees(free.q[j]):.0f}° "
                     f"(limits [{np.degrees(lower[j]):.0f}°, "
                     f"{np.degrees(upper[j]):.0f}°])")
    # Preferably a loop that began before s̄ (it may close just after it).
    crossings = FindSelfCrossings(path)
    crossings = [c for c in crossings if c.sbar_first <= sbar] or crossings
    if crossings:
        c = crossings[0]
        more = f" and {len(crossings) - 1} more place(s)" if len(crossings) > 1 else ""
        tail += (f"; the path crosses itself at {np.round(c.point, 4).tolist()} m "
                 f"(control points {c.control_point_first} and {c.control_point_second}, "
                 f"s̄ = {c.sbar_first:.3f} s and {c.sbar_second:.3f} s){more}: with the "
                 "travel axis along the path the tool turns with the tangent, so joint "
                 f"{winding_joint} winds by 360° per loop; split the path at the "
                 f"crossing or start it with joint {winding_joint} turned the other way "
                 "(initial_joints)")
    return tail
