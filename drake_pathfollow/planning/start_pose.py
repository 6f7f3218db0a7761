"""Where the tool starts, the joint angles that put it there, and whether the path is
within the arm's reach — checked before any motion (DESIGN.md §7)."""

import math
import warnings
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import Solve

from drake_pathfollow.control.path_orientation import ToolOrientationsAlongPath
from drake_pathfollow.models import ROBOT_JOINT_NAMES
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.path.self_crossing import FindSelfCrossings


class UnreachableError(ValueError):
    """The arm cannot put the tool where the run needs it."""


@dataclass
class IkSolution:
    q: np.ndarray
    position_error: float
    orientation_error: float
    # The solver's q before any polishing (CheckPathReachable retries from it).
    raw_q: np.ndarray | None = None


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
                  with_joint_limits=True, free_joint: int | None = None
                  ) -> IkSolution | None:
    """Joint angles within limits (unless ``with_joint_limits`` is False; joint
    ``free_joint``, an index, without its limits) putting frame E at ``X_WE_target``
    (None if the solver finds none within the tolerances)."""
    ik = InverseKinematics(plant, with_joint_limits=with_joint_limits and free_joint is None)
    if with_joint_limits and free_joint is not None:
        lower = np.array(plant.GetPositionLowerLimits(), dtype=float)
        upper = np.array(plant.GetPositionUpperLimits(), dtype=float)
        lower[free_joint], upper[free_joint] = -np.inf, np.inf
        ik.get_mutable_prog().AddBoundingBoxConstraint(lower, upper, ik.q())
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
    lead/tilt of ``travel``, a TravelSettings; None: tool_axis); under tool_plane with
    heading hold (HoldsWrist) the heading is the arm's, and only the approach axis is
    asked when the travel axis along the path is out of its reach.

    Solved first from ``q_seed`` (the home pose) with the whole orientation fixed; when
    that local solve fails, from variants of it (wrist flips, joints 4
    and 6 turned by ±π, joint 1 toward the point: StartSeeds), each the approach axis
    first and the full pose seeded from that, keeping the solution nearest ``q_seed``
    (QA6: one solve from home refused poses the arm reaches with joint 6 turned by
    158°). A point past the arm's reach (ArmReachOf) is refused without solving.

    Raises:
        UnreachableError: no seed gives the pose; the message says what was asked, how
            far the point is from the arm and what it reaches, and when the approach
            axis points up, that the path's normals may point into the material.
    """
    p_WE = path.position(0.0) + np.asarray(start_offset, dtype=float)
    where = (f"the start pose is out of reach: tool at {np.round(p_WE, 4).tolist()} m "
             f"(path start {np.round(path.position(0.0), 4).tolist()} + start offset "
             f"{list(start_offset)})")
    reach = ArmReachOf(plant, frame_E)
    if reach.ShoulderDistance(p_WE) > (1.0 + REACH_MARGIN) * reach.reach:
        raise UnreachableError(where + ReachText(reach, p_WE)
                               + "; move the workpiece or the offset")
    R_WE = ToolOrientationsAlongPath(path, [0.0], travel_axis_E, approach_axis_E,
                                     travel)[0]
    X_WE = RigidTransform(R_WE, p_WE)
    solution = SolveToolPose(plant, frame_E, X_WE, q_seed)
    if solution is not None:
        return solution.q
    q, axis_reached, num_seeds = _SolveFromSeeds(
        plant, frame_E, X_WE, approach_axis_E, q_seed, HoldsWrist(travel))
    if q is not None:
        if abs(q[4]) < WRIST_SINGULARITY_MARGIN:
            warnings.warn(
                f"start pose: the start found for the tool at {np.round(p_WE, 4).tolist()} "
                f"m puts joint 5 at {np.degrees(q[4]):.1f}°, within "
                f"{np.degrees(WRIST_SINGULARITY_MARGIN):.0f}° of the wrist singularity "
                "(joints 4 and 6 aligned; no seed gave one farther from it): the run may "
                "stall there; move the workpiece or the offset", stacklevel=3)
        return q
    # Without normals the approach axis is only the default's guess at the surface: a
    # vertical path's (+X_W) points the tool back at an arm in front of it (new-user
    # audit: a vertical line refused, "move the workpiece", which normals fixed).
    advice = ("; move the workpiece or the offset" if path.has_normals else
              "; the path has no normals, so the tool approaches against the default "
              "one (+Z_W, or +X_W where the path starts vertical): give the surface's "
              "outward normals (nx, ny, nz columns), or move the workpiece or the "
              "offset")
    raise UnreachableError(
        where + _StartWhy(plant, frame_E, reach, X_WE, travel_axis_E, approach_axis_E,
                          q_seed, travel, axis_reached, num_seeds) + advice)


# A start farther from the shoulder than this fraction past ArmReach.reach is refused
# without solving (the reach is an upper bound up to its joint-3 grid).
REACH_MARGIN = 0.01
# A point this many times the arm's reach from its shoulder is most likely in mm: the
# QA's 3 mm chamfer written in mm sat 5.3 reaches away, a part a few mm smaller nearer.
MM_HINT_RATIO = 3.0
# The approach axis's +Z_W component above which the tool presses upwards (the axis
# more than 30° above horizontal): with the path's normals inward on a part that faces
# up, it is +1.
UPWARD_APPROACH = 0.5
# Joint 5 nearer 0 than this (rad) is the wrist singularity's neighbourhood: J4 and J6
# aligned, the differential IK spins them (QA6: J5 = 0 turned them by ±102° and stalled).
WRIST_SINGULARITY_MARGIN = math.radians(5.0)
# initial_joints putting the tool farther than this from the path are said before
# motion, m (the run converges from there, and not from the path start): twice the
# 10 mm start beside the path the shipped scenarios and the comparison use (its
# workpiece shifted 5 mm under the joints of the unshifted start must not warn).
INITIAL_JOINTS_OFF_PATH = 20e-3
# Joint 3 angles over its range at which ArmReachOf measures the stretched arm.
_REACH_GRID = 721


@dataclass(frozen=True)
class ArmReach:
    """How far the arm reaches, from the model: from its shoulder (joint 2's origin,
    which turns with joint 1 about joint 1's axis) to the tool frame E."""

    # The robot's name (its model instance, without "abb_").
    robot: str
    # Largest distance from the shoulder to E over all joint angles, m: the stretched
    # arm to the wrist centre plus the wrist and the tool (ArmReachOf).
    reach: float
    # The same to joint 5's origin (the wrist centre, the datasheet's reach), m.
    wrist_reach: float
    # Joint 1's origin and unit axis in W, and the shoulder's place about that axis:
    # its height along it and its radius from it, m.
    p_W1: np.ndarray
    axis_W1: np.ndarray
    shoulder_height: float
    shoulder_radius: float

    def ShoulderDistance(self, p_W) -> float:
        """Distance from ``p_W`` to the nearest place of the shoulder joint 1 can turn
        it to (any angle: a lower bound on how far the tool has to reach), m."""
        r = np.asarray(p_W, dtype=float) - self.p_W1
        height = float(r @ self.axis_W1)
        radius = float(np.linalg.norm(r - height * self.axis_W1))
        return math.hypot(radius - self.shoulder_radius, height - self.shoulder_height)


def ArmReachOf(plant, frame_E) -> ArmReach:
    """The arm's reach (ArmReach) measured on ``plant``, the stretched arm plus the
    tool: joint 2 turns about its own origin, and joint 4 about an axis through joint
    5's origin (the wrist centre of a spherical wrist), so the shoulder to wrist-centre
    distance depends on joint 3 alone (its largest over _REACH_GRID angles of joint 3);
    the wrist centre to joint 6's origin and that to E are the same at every angle, and
    the triangle inequality adds them (exact for a TCP on joint 6's axis)."""
    joints = [plant.GetJointByName(name) for name in ROBOT_JOINT_NAMES]
    context = plant.CreateDefaultContext()
    q = np.zeros(plant.num_positions())
    world = plant.world_frame()

    def Origins(q):
        plant.SetPositions(context, q)
        return [joint.frame_on_child().CalcPoseInWorld(context) for joint in joints]

    X = Origins(q)
    p_W1 = X[0].translation()
    axis_W1 = X[0].rotation().matrix() @ joints[0].revolute_axis()
    r = X[1].translation() - p_W1
    height = float(r @ axis_W1)
    radius = float(np.linalg.norm(r - height * axis_W1))
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    wrist = 0.0
    for angle in np.linspace(max(lower[2], -math.pi), min(upper[2], math.pi), _REACH_GRID):
        q[2] = angle
        X = Origins(q)
        wrist = max(wrist, float(np.linalg.norm(X[4].translation() - X[1].translation())))
    p_W6 = X[5].translation()
    tool = (float(np.linalg.norm(p_W6 - X[4].translation()))
            + float(np.linalg.norm(plant.CalcRelativeTransform(
                context, world, frame_E).translation() - p_W6)))
    robot = plant.GetModelInstanceName(joints[0].model_instance()).removeprefix("abb_")
    return ArmReach(robot=robot, reach=wrist + tool, wrist_reach=wrist, p_W1=p_W1,
                    axis_W1=axis_W1, shoulder_height=height, shoulder_radius=radius)


def ReachText(reach: ArmReach, p_WE) -> str:
    """", d m from the robot's base; the <robot> reaches about r m ..." for a point past
    the arm's reach (with "are the coordinates in mm?" past MM_HINT_RATIO reaches), ""
    for a point within it."""
    distance = reach.ShoulderDistance(p_WE)
    if distance <= reach.reach:
        return ""
    text = (f", {np.linalg.norm(np.asarray(p_WE) - reach.p_W1):.2f} m from the robot's "
            f"base ({distance:.2f} m from its shoulder, joint 2); the {reach.robot} "
            f"reaches about {reach.reach:.2f} m from its shoulder with the tool "
            f"({reach.wrist_reach:.2f} m to its wrist)")
    if distance > MM_HINT_RATIO * reach.reach:
        text += "; are the coordinates in mm? points files and scenarios are in metres"
    return text


def StartSeeds(plant, q_seed, p_WE) -> list[np.ndarray]:
    """The seeds the start pose is solved from when the full pose from ``q_seed``
    fails, nearest it first: ``q_seed`` and ``q_seed`` with joint 1 turned toward the
    point ``p_WE``, each as it is,
    with joint 6 turned by ±π, joint 4 by ±π, and the wrist flipped (joint 4 ± π, joint
    5 negated, joint 6 ∓ π: the same flange orientation); within the joint limits, no
    two alike."""
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    q_seed = np.asarray(q_seed, dtype=float)
    toward = _TowardPoint(plant, q_seed, p_WE)
    pi = math.pi
    # (joint 4's turn, joint 6's turn, joint 5 negated)
    turns = [(0, 0, False), (0, pi, False), (0, -pi, False), (pi, 0, False), (-pi, 0, False),
             (pi, -pi, True), (-pi, pi, True)]
    seeds = []
    for base in (q_seed, toward):
        for d4, d6, flip in turns:
            seed = base.copy()
            seed[3] += d4
            seed[5] += d6
            if flip:
                seed[4] = -seed[4]
            seed = np.clip(seed, lower, upper)
            if not any(np.allclose(seed, other) for other in seeds):
                seeds.append(seed)
    return seeds


def _TowardPoint(plant, q_seed, p_WE) -> np.ndarray:
    """``q_seed`` with joint 1 turned toward ``p_WE`` (within its limits)."""
    q = np.array(q_seed, dtype=float)
    # Joint 1 turns about +Z_W through the base, the arm along +X_W at 0 (both models).
    q[0] = np.clip(math.atan2(p_WE[1], p_WE[0]), plant.GetPositionLowerLimits()[0],
                   plant.GetPositionUpperLimits()[0])
    return q


def _SolveFromSeeds(plant, frame_E, X_WE, approach_axis_E, q_seed, wrist_held):
    """The start pose from StartSeeds: at each seed the approach axis (and position)
    alone, then (unless ``wrist_held``: the heading is the arm's there) the full pose
    seeded from that; the solution nearest ``q_seed``. (q or None, whether any seed
    reached the approach axis, the number of seeds)."""
    p_WE = X_WE.translation()
    b_W = X_WE.rotation().matrix() @ np.asarray(approach_axis_E, dtype=float)
    seeds = StartSeeds(plant, q_seed, p_WE)
    solutions = []
    axis_reached = False
    context = plant.CreateDefaultContext()
    for seed in seeds:
        axis = SolveToolAxisPose(plant, frame_E, p_WE, approach_axis_E, b_W, seed,
                                 fixed_joint=None)
        if axis is None:
            continue
        axis_reached = True
        if wrist_held:
            # The axis solve's 10⁻⁴ m and rad brought to the start's 10⁻⁵
            # (SolveToolPose accepts 10 times 10⁻⁶ m); near J5 = 0 the solver alone
            # misses them.
            q = _Polished(plant, context, frame_E, axis.q, p_WE, X_WE.rotation(),
                          approach_axis_E, iterations=3)
            if _AxisPoseError(plant, context, frame_E, q, p_WE, approach_axis_E,
                              b_W) <= 1e-5:
                solutions.append(q)
            continue
        full = SolveToolPose(plant, frame_E, X_WE, axis.q)
        if full is not None:
            solutions.append(full.q)
    if not solutions:
        return None, axis_reached, len(seeds)
    q_seed = np.asarray(q_seed, dtype=float)
    # Off the wrist singularity where a seed gives it (the diff IK spins J4 and J6 at
    # J5 = 0), then nearest the seed.
    return min(solutions, key=lambda q: (bool(abs(q[4]) < WRIST_SINGULARITY_MARGIN),
                                         float(np.linalg.norm(q - q_seed)))), True, len(seeds)


def _AxisPoseError(plant, context, frame_E, q, p_WE, b_E, b_W) -> float:
    """The larger of E's position error (m) and its axis b's angle from ``b_W`` (rad)
    at ``q`` (inf outside the joint limits)."""
    if np.any(q < plant.GetPositionLowerLimits()) or np.any(
            q > plant.GetPositionUpperLimits()):
        return math.inf
    plant.SetPositions(context, q)
    X_WE = plant.CalcRelativeTransform(context, plant.world_frame(), frame_E)
    b = X_WE.rotation().matrix() @ np.asarray(b_E, dtype=float)
    angle = math.acos(float(np.clip(b @ b_W / np.linalg.norm(b_W), -1.0, 1.0)))
    return max(float(np.linalg.norm(X_WE.translation() - p_WE)), angle)


def _StartWhy(plant, frame_E, reach, X_WE, travel_axis_E, approach_axis_E, q_seed,
              travel, axis_reached, num_seeds) -> str:
    """The tail of the start's out-of-reach message: how far the point is past the
    arm's reach, or what was asked and which part of it the arm reaches, and the
    inward-normals hint when the approach axis points up."""
    p_WE = X_WE.translation()
    R = X_WE.rotation().matrix()
    b_W = R @ np.asarray(approach_axis_E, dtype=float)
    beyond = ReachText(reach, p_WE)
    if beyond:
        return beyond
    approach = f"the approach axis along {np.round(b_W, 3).tolist()} in W"
    if HoldsWrist(travel):
        text = f", with {approach} (the heading free: heading hold)"
    else:
        text = (f", with the travel axis along "
                f"{np.round(R @ np.asarray(travel_axis_E, dtype=float), 3).tolist()} and "
                f"{approach}")
    text += f", from {num_seeds} seeds"
    inside = InsideFixedRobotBody(reach.robot, p_WE)
    if inside is not None:
        return text + (f"; the point is inside the robot's {inside}, which does not "
                       "move: no pose of the arm puts the tool there; move the path "
                       "(workpiece X_WP, the points' frame) clear of the robot")
    if axis_reached:
        mode = ("" if travel is None else
                f"controller.travel {travel.mode}"
                + (f" with heading {travel.heading}" if travel.mode == "tool_plane" else ""))
        text += ("; the arm reaches the approach axis there, not with the travel axis "
                 "along the path" + (f" (as {mode} asks)" if mode else "")
                 + ": controller.travel tool_plane with controller.heading hold would "
                 "leave the heading to the arm")
    elif _ReachesPoint(plant, frame_E, p_WE, q_seed):
        text += "; the arm reaches the point itself with the tool turned otherwise"
    else:
        text += "; the arm does not reach the point itself from these seeds"
    if b_W[2] > UPWARD_APPROACH:
        text += ("; the approach axis points up (the tool pressing upwards): do the "
                 "path's normals point into the material? they must point out of it")
    return text


def InsideFixedRobotBody(robot: str, p_W) -> str | None:
    """The name of the robot's body welded to the world (its base) whose collision
    geometry holds ``p_W``, or None. Position-only IK puts the tool's origin there
    without a complaint (it knows no geometry); only a model with its SceneGraph says
    the point is in the base."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from drake_pathfollow.models import AddRobotAndTool

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    AddRobotAndTool(plant, robot)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(
        scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    fixed = {body.index() for body in plant.GetBodiesWeldedTo(plant.world_body())}
    for found in query.ComputeSignedDistanceToPoint(np.asarray(p_W, dtype=float), 0.0):
        body = plant.GetBodyFromFrameId(inspector.GetFrameId(found.id_G))
        if found.distance <= 0.0 and body is not None and body.index() in fixed:
            return body.name()
    return None


def _ReachesPoint(plant, frame_E, p_WE, q_seed) -> bool:
    """Whether the arm puts E's origin at ``p_WE`` with any orientation (from
    ``q_seed`` and joint 1 toward the point)."""
    for seed in (np.asarray(q_seed, dtype=float), _TowardPoint(plant, q_seed, p_WE)):
        ik = InverseKinematics(plant, with_joint_limits=True)
        ik.AddPositionConstraint(frame_E, np.zeros(3), plant.world_frame(),
                                 p_WE - 1e-5, p_WE + 1e-5)
        if _SolveNearSeed(plant, frame_E, ik, seed) is not None:
            return True
    return False


def InitialJointsWarnings(plant, frame_E, path: DesiredPath, q_start,
                          start_offset) -> list[str]:
    """What a start from the scenario's ``initial_joints`` (``q_start``, rad) does that
    the user may not expect, one line each (QA6: joints with J5 = 0 started 47 mm off
    the path, a fifth of the way along it, and stalled, with nothing said before
    motion): the tool more than INITIAL_JOINTS_OFF_PATH from the path (the distance and
    where its foot point is), joint 5 within WRIST_SINGULARITY_MARGIN of 0, and a
    non-zero ``start_offset`` (ignored: the joints set the start)."""
    q = np.asarray(q_start, dtype=float)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    p_WE = plant.CalcRelativeTransform(context, plant.world_frame(),
                                       frame_E).translation()
    texts = []
    foot = path.project(p_WE)
    if foot.distance > INITIAL_JOINTS_OFF_PATH:
        texts.append(
            f"initial_joints put the tool at {np.round(p_WE, 4).tolist()} m, "
            f"{foot.distance * 1e3:.1f} mm from the path, its nearest path point "
            f"{foot.sbar * path.speed * 1e3:.1f} mm along it "
            f"({100 * foot.sbar / path.duration:.1f} % of the path): the run converges "
            "onto the path from there; clear initial_joints to start at the path start "
            "plus start_offset")
    if abs(q[4]) < WRIST_SINGULARITY_MARGIN:
        texts.append(
            f"initial_joints: joint 5 at {np.degrees(q[4]):.1f}° is within "
            f"{np.degrees(WRIST_SINGULARITY_MARGIN):.0f}° of 0, the wrist singularity "
            "(joints 4 and 6 aligned): the differential IK turns joints 4 and 6 fast "
            "there or stalls; give joint 5 farther from 0")
    if np.any(np.asarray(start_offset, dtype=float) != 0.0):
        texts.append(
            f"start_offset {list(start_offset)} is ignored: initial_joints set where the "
            "run starts (clear initial_joints to start at the path start plus the offset)")
    return texts


def WarnInitialJoints(plant, frame_E, path: DesiredPath, q_start, start_offset) -> None:
    """warnings.warn of each of InitialJointsWarnings (PlanRun, before motion)."""
    for text in InitialJointsWarnings(plant, frame_E, path, q_start, start_offset):
        warnings.warn(text, stacklevel=3)


class JointWindingError(UnreachableError):
    """The path winds the last joint past a limit from the start angle the walk was
    given: ``shift`` (rad, a multiple of 2π; None if none does) is the turn of that
    joint's start angle with which its whole range along the path fits its limits."""

    def __init__(self, message, joint: int, shift: float | None):
        super().__init__(message)
        self.joint = joint
        self.shift = shift


# Seed perturbations (rad, on every joint the solve moves) a failed sample is retried
# from, after the previous sample's unpolished solution and the one before it: the
# solver fails from some seeds and not from seeds 10⁻⁶ rad away (QA8: the 1.9-turn
# spiral at 179.8 mm, joints far from their limits).
RETRY_PERTURBATIONS = (1e-6, 1e-4, -1e-4, 1e-3)
# Sub-steps the step to a failed sample is split into, each solved with the same
# retries, before the sample is refused.
RETRY_SUBSTEPS = 4


def CheckPathReachable(plant, frame_E, path: DesiredPath, q_start, travel_axis_E,
                       approach_axis_E, *, num_samples: int = 24,
                       travel=None) -> np.ndarray:
    """Solves the tool pose on the path at ``num_samples`` points, each seeded with the
    previous solution (the arm follows the path continuously), the tool oriented as
    the travel mode ``travel`` will put it (ToolOrientationsAlongPath), and raises
    :class:`UnreachableError` naming the first point out of reach. Returns the joint
    angles along the path, (num_samples, nq).

    A sample whose solve fails is retried (_Walk.Step) from the previous sample's
    unpolished solution, the one before it and small perturbations of the seed
    (RETRY_PERTURBATIONS), then over RETRY_SUBSTEPS sub-steps from the previous sample;
    only then is it refused, with why (a joint limit, the wrist held, or no continuous
    solution from the previous point). Where the last joint would wind past its limit
    the error is a :class:`JointWindingError` with the turn of its start angle that
    makes its range along the path fit (when one does)."""
    q = np.asarray(q_start, dtype=float)
    solutions = []
    samples = np.linspace(0.0, path.duration, num_samples)
    rotations = ToolOrientationsAlongPath(path, samples, travel_axis_E, approach_axis_E,
                                          travel)
    wrist_held = HoldsWrist(travel)
    context = plant.CreateDefaultContext()
    walk = _Walk(plant, frame_E, path, travel_axis_E, approach_axis_E, travel, context)
    seeds = [q]
    for k, (sbar, R_WE) in enumerate(zip(samples, rotations)):
        p_WE = path.position(sbar)
        solution = walk.Step(p_WE, R_WE, seeds)
        if solution is None and k > 0:
            solution = walk.Substeps(samples[k - 1], sbar, seeds[0])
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
            where = (f"the path is out of reach at s̄ = {sbar:.3f} s "
                     f"({sbar * path.speed:.4f} m along it), point "
                     f"{np.round(p_WE, 4).tolist()} m in W, with the tool along the path "
                     "and against the surface")
            beyond = ReachText(ArmReachOf(plant, frame_E), p_WE)
            why, limited = _WhyUnreachable(plant, frame_E, path, sbar,
                                           RigidTransform(R_WE, p_WE), q)
            last = len(q) - 1
            winding = None
            if not wrist_held and not beyond and limited == last:
                winding = walk.LastJointWinding(samples[k:], rotations[k:], q,
                                                [s[last] for s in solutions] + [q[last]])
            if winding is not None:
                why += winding[0]
            elif not beyond and limited is None:
                why = _NoContinuousSolution(plant, frame_E, RigidTransform(R_WE, p_WE),
                                            q, approach_axis_E, wrist_held) + why
            if winding is None and limited is not None and limited != last:
                a_E = np.asarray(approach_axis_E, dtype=float)
                why += _ConeText([R.matrix() @ a_E for R in rotations[:k + 1]],
                                 np.array(solutions + [q]), limited,
                                 plant.GetPositionUpperLimits()[limited]
                                 - plant.GetPositionLowerLimits()[limited])
            message = where + beyond + why + _HeadingHint(travel)
            if winding is not None:
                raise JointWindingError(message, last, winding[1])
            error = UnreachableError(message)
            # The joint whose limit stops the walk (0-based; None: no limit to blame),
            # for the caller's retry with the wrist flipped (plan_run).
            error.limited_joint = None if beyond else limited
            raise error
        solution.q = _Polished(plant, context, frame_E, solution.q, p_WE, R_WE,
                               approach_axis_E if wrist_held else None)
        # The next sample from this one, else (_Walk.Step) from its unpolished
        # solution and the sample before it.
        seeds = [solution.q, solution.raw_q] + seeds[:1]
        q = solution.q
        solutions.append(q)
    return np.array(solutions)


class _Walk:
    """The tool-pose solves of CheckPathReachable's walk along the path."""

    def __init__(self, plant, frame_E, path, travel_axis_E, approach_axis_E, travel,
                 context):
        self.plant, self.frame_E, self.path = plant, frame_E, path
        self.axes = (travel_axis_E, approach_axis_E)
        self.travel = travel
        self.b_E = np.asarray(approach_axis_E, dtype=float)
        self.wrist_held = HoldsWrist(travel)
        self.context = context

    def Solve(self, p_WE, R_WE, seed, free_last=False):
        """One solve from ``seed`` (IkSolution with raw_q, its unpolished q, or None);
        ``free_last``: the last joint without its limits (not with the wrist held)."""
        if self.wrist_held:
            # The heading is the arm's with the last joint still (HoldsWrist).
            solution = SolveToolAxisPose(self.plant, self.frame_E, p_WE, self.b_E,
                                         R_WE.matrix() @ self.b_E, seed,
                                         fixed_joint=len(seed) - 1)
        else:
            solution = SolveToolPose(
                self.plant, self.frame_E, RigidTransform(R_WE, p_WE), seed,
                position_tolerance=1e-5, orientation_tolerance=1e-4,
                free_joint=len(seed) - 1 if free_last else None)
        if solution is not None:
            solution.raw_q = solution.q.copy()
        return solution

    def Step(self, p_WE, R_WE, seeds, free_last=False):
        """The pose from ``seeds[0]``; if that fails, from the other seeds (the previous
        sample's unpolished solution, the sample before it) and seeds[0] perturbed by
        RETRY_PERTURBATIONS (the held last joint kept)."""
        solution = self.Solve(p_WE, R_WE, seeds[0], free_last)
        if solution is not None:
            return solution
        tried = [seeds[0]]
        moving = len(seeds[0]) - 1 if self.wrist_held else len(seeds[0])
        candidates = list(seeds[1:])
        for d in RETRY_PERTURBATIONS:
            seed = np.array(seeds[0], dtype=float)
            seed[:moving] += d
            candidates.append(seed)
        for seed in candidates:
            if any(np.array_equal(seed, other) for other in tried):
                continue
            tried.append(seed)
            solution = self.Solve(p_WE, R_WE, seed, free_last)
            if solution is not None:
                return solution
        return None

    def Substeps(self, sbar_from, sbar_to, q_from, free_last=False):
        """The pose at ``sbar_to`` walked from ``q_from`` (at ``sbar_from``) over
        RETRY_SUBSTEPS sub-steps, each with Step's retries (None if one fails)."""
        sbars = np.linspace(sbar_from, sbar_to, RETRY_SUBSTEPS + 1)[1:]
        rotations = ToolOrientationsAlongPath(self.path, sbars, *self.axes, self.travel)
        q = np.asarray(q_from, dtype=float)
        solution = None
        for sbar, R_WE in zip(sbars, rotations):
            p_WE = self.path.position(sbar)
            solution = self.Step(p_WE, R_WE, [q], free_last)
            if solution is None:
                return None
            q = _Polished(self.plant, self.context, self.frame_E, solution.q, p_WE, R_WE,
                          self.axes[1] if self.wrist_held else None)
        solution.q = q
        return solution

    def LastJointWinding(self, samples, rotations, q_from, angles):
        """Where the last joint goes along the rest of the path (``samples``, from the
        failed one, seeded with ``q_from``) with its limits lifted, its angles so far
        ``angles``: (message tail, the turn of its start angle by a multiple of 2π that
        fits its range in its limits, or None), or None if that walk fails too."""
        plant = self.plant
        last = len(q_from) - 1
        angles = list(angles)
        q = np.asarray(q_from, dtype=float)
        previous = None
        for sbar, R_WE in zip(samples, rotations):
            p_WE = self.path.position(sbar)
            solution = self.Step(p_WE, R_WE, [q], free_last=True)
            if solution is None and previous is not None:
                solution = self.Substeps(previous, sbar, q, free_last=True)
            if solution is None:
                return None
            q = _Polished(plant, self.context, self.frame_E, solution.q, p_WE, R_WE)
            angles.append(q[last])
            previous = sbar
        low = float(plant.GetPositionLowerLimits()[last])
        high = float(plant.GetPositionUpperLimits()[last])
        first, least, most = angles[0], min(angles), max(angles)
        text = (f"; along the path joint {last + 1} goes from {np.degrees(least):.0f}° to "
                f"{np.degrees(most):.0f}° ({np.degrees(most - least):.0f}° of its "
                f"{np.degrees(high - low):.0f}° range) from its start angle "
                f"{np.degrees(first):.0f}°")
        turn = 2 * math.pi
        fits = [k * turn for k in range(math.ceil((low - least) / turn),
                                        math.floor((high - most) / turn) + 1)]
        if not fits and most - least > high - low:
            return text + ": more than it can turn; split the path", None
        if not fits:
            # The span fits the range, but only from a start angle the tool's pose does
            # not allow: "780° of its 800° range ... more than it can turn" read as a
            # contradiction (a new user's hands).
            a, b = low + (first - least), high - (most - first)
            return (text + f": that fits only from a start between {np.degrees(a):.0f}° "
                    f"and {np.degrees(b):.0f}°, and the start pose leaves joint "
                    f"{last + 1} at {np.degrees(first):.0f}° plus whole turns, none in "
                    "there; split the path"), None
        shift = min(fits, key=abs)
        return (text + f": started with joint {last + 1} near "
                f"{np.degrees(first + shift):+.0f}° (initial_joints) it stays within its "
                "limits"), shift


# A joint this far (rad, whole turns aside) from the walk's last angle is on another
# branch of the arm's inverse kinematics (_NoContinuousSolution).
FLIP_ANGLE = 0.5


def _NoContinuousSolution(plant, frame_E, X_WE, q_seed, approach_axis_E,
                          wrist_held) -> str:
    """The tail of a walk's refusal with no joint limit to blame: whether the arm
    reaches the pose on another branch (from StartSeeds), i.e. with a flip."""
    q_seed = np.asarray(q_seed, dtype=float)
    p_WE = X_WE.translation()
    b_E = np.asarray(approach_axis_E, dtype=float)
    for seed in StartSeeds(plant, q_seed, p_WE)[1:]:
        if wrist_held:
            other = SolveToolAxisPose(plant, frame_E, p_WE, b_E,
                                      X_WE.rotation().matrix() @ b_E, seed,
                                      fixed_joint=None)
        else:
            other = SolveToolPose(plant, frame_E, X_WE, seed, position_tolerance=1e-5,
                                  orientation_tolerance=1e-4)
        if other is None:
            continue
        # Joints on another branch: apart by more than FLIP_ANGLE, whole turns aside
        # (joint 6 a turn over is the same branch).
        apart = np.remainder(other.q - q_seed + math.pi, 2 * math.pi) - math.pi
        flipped = np.flatnonzero(np.abs(apart) > FLIP_ANGLE)
        if not len(flipped):
            continue
        joints = " and ".join(str(j + 1) for j in flipped)
        # Joint 5 near 0 on either side: the wrist singularity, where joints 4 and 6
        # swing a half turn for a small turn of the tool (new-user audit: joint 5 at ±1°
        # was refused as a flip without a word of it or of a fix).
        singular = min(abs(float(other.q[4])), abs(float(q_seed[4])))
        wrist = ("; joint 5 is within "
                 f"{math.degrees(WRIST_SINGULARITY_MARGIN):.0f}° of 0 (the wrist "
                 "singularity, the tool's axis along joint 4's): tilt the tool off it "
                 "(controller.tilt_angle or lead_angle), or move the workpiece so that the "
                 "wrist is bent there" if singular < WRIST_SINGULARITY_MARGIN else "")
        return ("; no continuous joint solution from the previous point (the arm "
                "would have to flip its wrist/elbow here: it reaches the pose with "
                f"joint(s) {joints} elsewhere, joints "
                f"{np.round(np.degrees(other.q)).tolist()}° against "
                f"{np.round(np.degrees(q_seed)).tolist()}° just before{wrist})")
    return ("; no continuous joint solution from the previous point (the arm would have "
            "to flip its wrist/elbow here, or the pose is beyond what it reaches with "
            "the tool so oriented)")


# A polishing step (_Polished) moving any joint more than this is refused, rad: the IK's
# 10⁻⁴ m and rad call for steps of ~10⁻³ rad; an undamped step on an almost stretched
# arm (QA8: J2 90°, J3 -77° on a 0.58 m arc) moved q by 0.39 rad, and the next sample's
# solve from there failed.
POLISH_MAX_STEP = 0.02
# The damping factors (λ, in the units of the error: m and rad) tried, in turn, when the
# Gauss–Newton step is too long or does not reduce the error.
POLISH_DAMPING = (1e-3, 1e-2)


def _Polished(plant, context, frame_E, q, p_WE, R_WE, approach_axis_E=None,
              iterations: int = 2) -> np.ndarray:
    """q after Gauss–Newton steps on the tool's pose error: the IK accepts 10⁻⁴ m and
    rad, which over the planner's 1 mm samples makes q(s) (and the speed a joint path
    through them gives the tool) off by percent; two steps bring the error to ~10⁻¹² m.
    With ``approach_axis_E`` only the position and that axis's direction are the task
    and the last joint stays (the held wrist).

    A step is taken only if it moves no joint more than POLISH_MAX_STEP and reduces the
    error; else damped steps (POLISH_DAMPING) are tried, and if none does, q is kept as
    it is (near a singularity the undamped step is long and leaves the branch)."""
    q = np.array(q, dtype=float)
    world = plant.world_frame()
    target = R_WE.matrix()
    p_WE = np.asarray(p_WE, dtype=float)
    held = approach_axis_E is not None
    b_E = np.asarray(approach_axis_E, dtype=float) if held else None

    def Task(q):
        """(error vector, its Jacobian in the moving joints) at q."""
        plant.SetPositions(context, q)
        X = plant.CalcRelativeTransform(context, world, frame_E)
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E,
                                              np.zeros(3), world, world)
        error_p = p_WE - X.translation()
        if not held:
            error_w = RotationMatrix(target @ X.rotation().matrix().T).ToAngleAxis()
            return np.concatenate([error_w.axis() * error_w.angle(), error_p]), J
        b, b_target = X.rotation().matrix() @ b_E, target @ b_E
        # Only the turn of b counts: the angular rows projected off b.
        P = np.eye(3) - np.outer(b, b)
        return (np.concatenate([np.cross(b, b_target), error_p]),
                np.vstack([P @ J[:3, :-1], J[3:, :-1]]))

    moving = slice(0, len(q) - 1) if held else slice(0, len(q))
    error, rows = Task(q)
    norm = float(np.linalg.norm(error))
    for _ in range(iterations):
        if norm == 0.0:
            break
        taken = False
        for damping in (0.0,) + POLISH_DAMPING:
            if damping == 0.0:
                step = np.linalg.lstsq(rows, error, rcond=None)[0]
            else:
                step = rows.T @ np.linalg.solve(
                    rows @ rows.T + damping ** 2 * np.eye(len(error)), error)
            if not np.max(np.abs(step)) <= POLISH_MAX_STEP:
                continue
            q_new = q.copy()
            q_new[moving] += step
            error_new, rows_new = Task(q_new)
            norm_new = float(np.linalg.norm(error_new))
            if norm_new < norm:
                q, error, rows, norm = q_new, error_new, rows_new, norm_new
                taken = True
                break
        if not taken:
            break
    return q


# How far the tool's axis must have turned round a cone, and how far off its axis, before
# a refusal naming a wrist joint says that the tool cones (QA8-travel: a 45° hole chamfer
# and a 40°-tilted circle were refused naming joint 4 at -162°, no word of why).
CONE_TURN = math.radians(90.0)
CONE_HALF_ANGLE = math.radians(5.0)


def _ConeText(approach_axes_W, q_walked, joint: int, joint_range: float) -> str:
    """Where the tool's approach axis (``approach_axes_W``, one per sample from the
    path's start to the refused one) turns round a cone: its axis (the normal of the
    plane the axis's tips lie in), half-angle and turn so far, what joint ``joint``
    (0-based, ``joint_range`` between its limits, rad) did over the samples walked
    (``q_walked``), and what a whole turn of the cone would ask of it at that rate;
    "" where it does not cone."""
    a = np.asarray(approach_axes_W, dtype=float)
    if len(a) < 3:
        return ""
    centred = a - a.mean(axis=0)
    _, vectors = np.linalg.eigh(centred.T @ centred)
    axis = vectors[:, 0]
    if a.mean(axis=0) @ axis < 0:
        axis = -axis
    half = float(np.mean(np.arccos(np.clip(a @ axis, -1.0, 1.0))))
    # The axis's turn round the cone: the signed angle between successive projections.
    u = a - np.outer(a @ axis, axis)
    steps = np.arctan2(np.cross(u[:-1], u[1:]) @ axis, np.sum(u[:-1] * u[1:], axis=1))
    turn = float(abs(steps.sum()))
    if turn < CONE_TURN or half < CONE_HALF_ANGLE:
        return ""
    q = np.degrees(np.asarray(q_walked, dtype=float)[:, joint])
    whole = abs(q[-1] - q[0]) * 2.0 * math.pi / turn
    span = np.degrees(joint_range)
    text = (f"; the tool's axis cones here: {np.degrees(half):.0f}° off "
            f"{(np.round(axis, 3) + 0.0).tolist()} in W, it has turned {np.degrees(turn):.0f}° "
            f"round it since the path's start and joint {joint + 1} with it (from "
            f"{q[0]:.0f}° to {q[-1]:.0f}°): a whole turn of the cone winds joint "
            f"{joint + 1} by about {whole:.0f}°")
    if whole > span:
        return text + (f", more than its {span:.0f}° range: split the path and start each "
                       f"part with joint {joint + 1} turned the other way (initial_joints), "
                       "or tilt the tool less (the path's normals)")
    return text + (f" of its {span:.0f}° range: start with joint {joint + 1} turned the "
                   "other way (initial_joints)")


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


def _WhyUnreachable(plant, frame_E, path: DesiredPath, sbar, X_WE_target,
                    q_seed) -> tuple[str, int | None]:
    """What the reach failure at s̄ comes from, as a tail for its message: a joint that
    would have to leave its limits (the pose is reachable without them) and where the
    path crosses itself (path.self_crossing; preferably a loop begun before s̄): the tool
    turns with the tangent, so each loop winds the wrist by a turn. With the joint it
    names (0-based; None: no joint to blame)."""
    tail = ""
    limited = None
    winding_joint = 6
    free = SolveToolPose(plant, frame_E, X_WE_target, q_seed, position_tolerance=1e-5,
                         orientation_tolerance=1e-4, with_joint_limits=False)
    if free is not None:
        lower = plant.GetPositionLowerLimits()
        upper = plant.GetPositionUpperLimits()
        outside = np.flatnonzero((free.q < lower) | (free.q > upper))
        if len(outside):
            j = limited = int(outside[0])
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
    return tail, limited
