"""Where the tool starts, the joint angles that put it there, and whether the path is
within the arm's reach — checked before any motion (DESIGN.md §7)."""

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import Solve

from drake_pathfollow.control.path_orientation import ToolOrientationsAlongPath
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.path.self_crossing import FindSelfCrossings


class UnreachableError(ValueError):
    """The arm cannot put the tool where the run needs it."""


@dataclass
class IkSolution:
    q: np.ndarray
    position_error: float
    orientation_error: float


def _SolveNearSeed(plant, frame_E, ik, q_seed):
    """Solves ``ik`` staying near the seed (which picks the branch the arm is already
    on); (q, X_WE there) or None."""
    q = ik.q()
    prog = ik.get_mutable_prog()
    prog.AddQuadraticErrorCost(np.eye(len(q)), np.asarray(q_seed, dtype=float), q)
    prog.SetInitialGuess(q, q_seed)
    result = Solve(prog)
    if not result.is_success():
        return None
    q_solution = result.GetSolution(q)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q_solution)
    return q_solution, plant.CalcRelativeTransform(context, plant.world_frame(), frame_E)


def SolveToolPose(plant, frame_E, X_WE_target: RigidTransform, q_seed, *,
                  position_tolerance=1e-6, orientation_tolerance=1e-5,
                  with_joint_limits=True) -> IkSolution | None:
    """Joint angles within limits (unless ``with_joint_limits`` is False) putting frame
    E at ``X_WE_target`` (None if the solver finds none within the tolerances)."""
    ik = InverseKinematics(plant, with_joint_limits=with_joint_limits)
    ik.AddPositionConstraint(frame_E, np.zeros(3), plant.world_frame(),
                             X_WE_target.translation() - position_tolerance,
                             X_WE_target.translation() + position_tolerance)
    ik.AddOrientationConstraint(frame_E, RotationMatrix(), plant.world_frame(),
                                X_WE_target.rotation(), orientation_tolerance)
    solved = _SolveNearSeed(plant, frame_E, ik, q_seed)
    if solved is None:
        return None
    q_solution, X_WE = solved
    position_error = float(np.linalg.norm(X_WE.translation() - X_WE_target.translation()))
    orientation_error = float(
        (X_WE.rotation().inverse() @ X_WE_target.rotation()).ToAngleAxis().angle())
    if position_error > 10 * position_tolerance or orientation_error > 10 * orientation_tolerance:
        return None
    return IkSolution(q_solution, position_error, orientation_error)


def SolveToolAxisPose(plant, frame_E, p_WE, b_E, b_W, q_seed, *, fixed_joint: int | None,
                      position_tolerance=1e-5, angle_tolerance=1e-4) -> IkSolution | None:
    """Joint angles within limits putting frame E's origin at ``p_WE`` and its axis
    ``b_E`` along ``b_W``, with joint ``fixed_joint`` (index; None: none) kept at its
    seed's angle: the rotation about b is left to the arm (None if the solver finds no
    such pose)."""
    ik = InverseKinematics(plant, with_joint_limits=True)
    q = ik.q()
    p_WE = np.asarray(p_WE, dtype=float)
    ik.AddPositionConstraint(frame_E, np.zeros(3), plant.world_frame(),
                             p_WE - position_tolerance, p_WE + position_tolerance)
    ik.AddAngleBetweenVectorsConstraint(frame_E, np.asarray(b_E, dtype=float),
                                        plant.world_frame(), np.asarray(b_W, dtype=float),
                                        0.0, angle_tolerance)
    q_seed = np.asarray(q_seed, dtype=float)
    if fixed_joint is not None:
        ik.get_mutable_prog().AddBoundingBoxConstraint(
            q_seed[fixed_joint], q_seed[fixed_joint], q[fixed_joint])
    solved = _SolveNearSeed(plant, frame_E, ik, q_seed)
    if solved is None:
        return None
    q_solution, X_WE = solved
    position_error = float(np.linalg.norm(X_WE.translation() - p_WE))
    axis = X_WE.rotation().matrix() @ np.asarray(b_E, dtype=float)
    angle_error = float(np.arccos(np.clip(axis @ b_W / np.linalg.norm(b_W), -1.0, 1.0)))
    if position_error > 10 * position_tolerance or angle_error > 10 * angle_tolerance:
        return None
    return IkSolution(q_solution, position_error, angle_error)


def SolveStartPositions(plant, frame_E, path: DesiredPath, start_offset, q_seed,
                        travel_axis_E, approach_axis_E, travel=None) -> np.ndarray:
    """Joint angles with the tool at the path start plus ``start_offset`` (W, m), the
    travel axis along the path and the approach axis against the surface (with the
    lead/tilt of ``travel``, a TravelSettings; None: tool_axis)."""
    p_WE = path.position(0.0) + np.asarray(start_offset, dtype=float)
    R_WE = ToolOrientationsAlongPath(path, [0.0], travel_axis_E, approach_axis_E,
                                     travel)[0]
    solution = SolveToolPose(plant, frame_E, RigidTransform(R_WE, p_WE), q_seed)
    if solution is None:
        raise UnreachableError(
            f"the start pose is out of reach: tool at {np.round(p_WE, 4).tolist()} m "
            f"(path start {np.round(path.position(0.0), 4).tolist()} + start offset "
            f"{list(start_offset)}) with the tool along the path; move the workpiece or "
            "the offset")
    return solution.q


def CheckPathReachable(plant, frame_E, path: DesiredPath, q_start, travel_axis_E,
                       approach_axis_E, *, num_samples: int = 24,
                       travel=None) -> np.ndarray:
    """Solves the tool pose on the path at ``num_samples`` points, each seeded with the
    previous solution (the arm follows the path continuously), the tool oriented as
    the travel mode ``travel`` will put it (ToolOrientationsAlongPath), and raises
    :class:`UnreachableError` naming the first point out of reach. Returns the joint
    angles along the path, (num_samples, nq)."""
    q = np.asarray(q_start, dtype=float)
    solutions = []
    samples = np.linspace(0.0, path.duration, num_samples)
    rotations = ToolOrientationsAlongPath(path, samples, travel_axis_E, approach_axis_E,
                                          travel)
    wrist_held = HoldsWrist(travel)
    context = plant.CreateDefaultContext()
    for sbar, R_WE in zip(samples, rotations):
        p_WE = path.position(sbar)
        if wrist_held:
            # The heading is the arm's with the last joint still (HoldsWrist).
            solution = SolveToolAxisPose(
                plant, frame_E, p_WE, approach_axis_E,
                R_WE.matrix() @ np.asarray(approach_axis_E, dtype=float), q,
                fixed_joint=len(q) - 1)
        else:
            solution = SolveToolPose(plant, frame_E, RigidTransform(R_WE, p_WE), q,
                                     position_tolerance=1e-5, orientation_tolerance=1e-4)
        if solution is not None:
            solution.q = _Polished(plant, context, frame_E, solution.q, p_WE, R_WE,
                                   approach_axis_E if wrist_held else None)
        if solution is None and wrist_held and SolveToolAxisPose(
                plant, frame_E, p_WE, approach_axis_E,
                R_WE.matrix() @ np.asarray(approach_axis_E, dtype=float), q,
                fixed_joint=None) is not None:
            raise UnreachableError(
                f"the path is out of reach at s̄ = {sbar:.3f} s ({sbar * path.speed:.4f} m "
                f"along it), point {np.round(p_WE, 4).tolist()} m in W, with joint "
                f"{len(q)} held at its start angle {np.degrees(q[-1]):.0f}° (controller."
                "heading hold); the arm reaches it with the wrist turning: heading "
                "follow or reverse, or initial_joints with joint 6 elsewhere")
        if solution is None:
            raise UnreachableError(
                f"the path is out of reach at s̄ = {sbar:.3f} s ({sbar * path.speed:.4f} m "
                f"along it), point {np.round(p_WE, 4).tolist()} m in W, with the tool "
                "along the path and against the surface"
                + _WhyUnreachable(plant, frame_E, path, sbar, RigidTransform(R_WE, p_WE),
                                  q)
                + _HeadingHint(travel))
        q = solution.q
        solutions.append(q)
    return np.array(solutions)


def _Polished(plant, context, frame_E, q, p_WE, R_WE, approach_axis_E=None,
              iterations: int = 2) -> np.ndarray:
    """q after Gauss–Newton steps on the tool's pose error: the IK accepts 10⁻⁴ m and
    rad, which over the planner's 1 mm samples makes q(s) (and the speed a joint path
    through them gives the tool) off by percent; two steps bring the error to ~10⁻¹² m.
    With ``approach_axis_E`` only the position and that axis's direction are the task
    and the last joint stays (the held wrist)."""
    q = np.array(q, dtype=float)
    world = plant.world_frame()
    target = R_WE.matrix()
    for _ in range(iterations):
        plant.SetPositions(context, q)
        X = plant.CalcRelativeTransform(context, world, frame_E)
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E,
                                              np.zeros(3), world, world)
        error_p = np.asarray(p_WE, dtype=float) - X.translation()
        if approach_axis_E is None:
            error_w = RotationMatrix(target @ X.rotation().matrix().T).ToAngleAxis()
            error = np.concatenate([error_w.axis() * error_w.angle(), error_p])
            q += np.linalg.lstsq(J, error, rcond=None)[0]
        else:
            b_E = np.asarray(approach_axis_E, dtype=float)
            b, b_target = X.rotation().matrix() @ b_E, target @ b_E
            # Only the turn of b counts: the angular rows projected off b.
            P = np.eye(3) - np.outer(b, b)
            rows = np.vstack([P @ J[:3, :-1], J[3:, :-1]])
            error = np.concatenate([np.cross(b, b_target), error_p])
            q[:-1] += np.linalg.lstsq(rows, error, rcond=None)[0]
    return q


def HoldsWrist(travel) -> bool:
    """Whether the travel mode leaves the heading to the arm with its last joint (the
    wrist's spin, joint 6) still: tool_plane with the hold policy. The approach axis
    alone is the task there, and of the headings about it the arm can take, the one
    with joint 6 at its start angle turns the wrist least."""
    return travel is not None and travel.mode == "tool_plane" and travel.heading == "hold"


def _HeadingHint(travel) -> str:
    """What the follow / reverse heading has to do with a reach failure: it turns the
    tool (and joint 6) with the tangent, by a turn per loop of a spiral or a circle
    (the QA's 4-turn spiral, which with the heading left behind its target ran with the
    tool pointing backwards, now stays on it and winds joint 6 past its limit)."""
    if travel is None or travel.mode != "tool_plane" or travel.heading == "hold":
        return ""
    return (f" (controller.heading {travel.heading}: the heading turns with the "
            + ("tangent" if travel.heading == "follow" else "path's line")
            + " and joint 6 with it; heading hold keeps joint 6 still)")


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
