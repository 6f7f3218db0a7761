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

The speed plan (Toppra) works on the cubic Hermite spline through (q, q') at the samples:
RefinedJointPath makes that spline reproduce the path (the tool on the path at unit
speed per metre, oriented as the travel mode says) by adding samples where it does not.
"""

from dataclasses import dataclass

import math

import numpy as np
from pydrake.math import RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable

from drake_pathfollow.control.path_orientation import (
    ToolAngularVelocitiesAlongPath, ToolOrientationsAlongPath)
from drake_pathfollow.control.travel import DesiredApproachAxisInPlane
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.planning.start_pose import HoldsWrist, UnreachableError

# What the joint path's spline may be off the path between its samples: the TCP's
# velocity per metre of path against the unit tangent (the speed plan's contract is
# |J q'| within 1e-3 of 1; a quarter of it leaves room between the points checked),
# the TCP's distance from the path, m, and the tool's orientation (its approach axis
# with the wrist held), rad: under the reach check's own 1e-5 m and 1e-4 rad.
SPLINE_SPEED_TOLERANCE = 2.5e-4
SPLINE_POSITION_TOLERANCE = 2e-6
SPLINE_ANGLE_TOLERANCE = 5e-5
# The finest spacing the refinement goes to, m: where the spline is still off the path
# between samples this close the joints turn too fast for any speed plan (a wrist
# singularity), and the path is refused.
MIN_SAMPLE_SPACING = 2e-6
# Where in each interval the spline is checked (the derivative's leading error term
# vanishes at the middle, the position's is largest there).
_CHECK_FRACTIONS = (0.25, 0.5, 0.75)
# Step of the central difference of the approach axis's closed form, m.
_DIFFERENCE_STEP = 1e-6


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


def ToolJacobian(plant, context, frame_E, q) -> np.ndarray:
    """J_WE at q: the tool's spatial velocity [ω; v] in W per joint rate, (6, nq)."""
    plant.SetPositions(context, q)
    world = plant.world_frame()
    return plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame_E,
                                             np.zeros(3), world, world)


def _ApproachAxisDerivative(path: DesiredPath, sbar, travel) -> np.ndarray:
    """db_d/ds (per metre) of the tool_plane approach axis at s̄ (its closed form,
    DesiredApproachAxisInPlane, by a central difference)."""
    h = _DIFFERENCE_STEP / path.speed
    lo, hi = max(sbar - h, 0.0), min(sbar + h, path.duration)

    def Approach(s):
        return DesiredApproachAxisInPlane(path.velocity(s), path.normal(s),
                                          travel.lead_angle, travel.tilt_angle)
    return (Approach(hi) - Approach(lo)) / ((hi - lo) * path.speed)


def _HeldWristRate(J, R_WE, approach_axis_E, db_ds, tangent) -> np.ndarray:
    """q' with the last joint still, the approach axis turning as b_d' and the TCP along
    the tangent: ω⊥ = b × b_d' (the heading's spin about b is the arm's) and v = t."""
    b = R_WE @ np.asarray(approach_axis_E, dtype=float)
    P = np.eye(3) - np.outer(b, b)
    rows = np.vstack([P @ J[:3, :-1], J[3:, :-1]])
    dq = np.zeros(J.shape[1])
    dq[:-1] = np.linalg.lstsq(rows, np.concatenate([np.cross(b, db_ds), tangent]),
                              rcond=None)[0]
    return dq


def JointPathRates(plant, frame_E, path: DesiredPath, sbar, q_along_path, travel_axis_E,
                   approach_axis_E, travel=None) -> np.ndarray:
    """q'(s) (rad/m) at the samples s̄ where the arm has the joint angles
    ``q_along_path``: the derivative of the joint path the travel mode ``travel`` asks for
    (None: tool_axis), from the arm's Jacobian and the tool's exact rate along the path
    (ToolAngularVelocitiesAlongPath); with the wrist held (HoldsWrist) the last joint's
    is 0 and the approach axis alone turns as asked."""
    sbar = np.asarray(sbar, dtype=float)
    q_along_path = np.asarray(q_along_path, dtype=float)
    context = plant.CreateDefaultContext()
    dq_ds = np.empty_like(q_along_path)
    held = HoldsWrist(travel)
    if not held:
        w = ToolAngularVelocitiesAlongPath(path, sbar, travel_axis_E, approach_axis_E,
                                           travel)
    for i, q in enumerate(q_along_path):
        tangent = path.velocity(sbar[i])
        tangent = tangent / np.linalg.norm(tangent)
        J = ToolJacobian(plant, context, frame_E, q)
        if held:
            R_WE = plant.CalcRelativeTransform(context, plant.world_frame(),
                                               frame_E).rotation().matrix()
            dq_ds[i] = _HeldWristRate(J, R_WE, approach_axis_E,
                                      _ApproachAxisDerivative(path, sbar[i], travel),
                                      tangent)
        else:
            dq_ds[i] = np.linalg.lstsq(J, np.concatenate([w[i], tangent]), rcond=None)[0]
    return dq_ds


def JointPathDerivatives(plant, frame_E, path: DesiredPath, sbar, q_along_path,
                         travel_axis_E, approach_axis_E,
                         travel=None, rotations=None) -> tuple[np.ndarray, np.ndarray]:
    """q'(s) and q''(s) (rad/m, rad/m²) at the samples s̄ where the arm has the joint
    angles ``q_along_path`` (e.g. from CheckPathReachable or RefinedJointPath), with the
    tool oriented as the travel mode ``travel`` puts it (JointPathRates; None:
    tool_axis); q'' from differences of q'. With ``rotations`` (R_WE per s̄) the
    tool's rate is their difference between neighbouring samples instead, as before
    RefinedJointPath: on a 3 mm U-turn with lead, 1 mm apart, that is off by tens of
    percent and gives the held wrist's joint 6 a rate; callers that plan on the joint
    path pass none."""
    sbar = np.asarray(sbar, dtype=float)
    q_along_path = np.asarray(q_along_path, dtype=float)
    if len(sbar) < 3 or q_along_path.shape[0] != len(sbar):
        raise ValueError(f"JointPathDerivatives: need 3 or more samples and one row of "
                         f"joint angles per s̄, got {len(sbar)} s̄ and "
                         f"{q_along_path.shape[0]} rows")
    if rotations is None:
        dq_ds = JointPathRates(plant, frame_E, path, sbar, q_along_path, travel_axis_E,
                               approach_axis_E, travel)
    else:
        dq_ds = _DifferencedRates(plant, frame_E, path, sbar, q_along_path, rotations)
    s = sbar * path.speed
    d2q_ds2 = np.gradient(dq_ds, s, axis=0)
    return dq_ds, d2q_ds2


def _DifferencedRates(plant, frame_E, path, sbar, q_along_path, rotations) -> np.ndarray:
    """q' with the tool's rotation per metre from central differences of ``rotations``
    (one-sided at the ends)."""
    ds = np.diff(sbar) * path.speed
    context = plant.CreateDefaultContext()
    dq_ds = np.empty_like(q_along_path)
    for i, q in enumerate(q_along_path):
        before, after = max(i - 1, 0), min(i + 1, len(sbar) - 1)
        relative = (rotations[before].inverse() @ rotations[after]).ToAngleAxis()
        length = float(np.sum(ds[before:after]))
        w_per_metre = rotations[before].matrix() @ (relative.axis() * relative.angle()
                                                     / length)
        tangent = path.velocity(sbar[i])
        tangent = tangent / np.linalg.norm(tangent)
        J = ToolJacobian(plant, context, frame_E, q)
        dq_ds[i] = np.linalg.lstsq(J, np.concatenate([w_per_metre, tangent]),
                                   rcond=None)[0]
    return dq_ds


@dataclass
class JointPath:
    """The joint path along the desired path: samples s̄ (increasing, s), the joint
    angles there (n, nq) and q'(s) there (rad/m), whose cubic Hermite spline in
    s = s̄·v reproduces the path (RefinedJointPath)."""

    sbar: np.ndarray
    q: np.ndarray
    dq_ds: np.ndarray


def _Hermite(q0, q1, d0, d1, h, f):
    """The cubic Hermite spline on one interval of length h at the fraction f: (q, q')."""
    f2, f3 = f * f, f * f * f
    value = ((2 * f3 - 3 * f2 + 1) * q0 + (f3 - 2 * f2 + f) * h * d0
             + (-2 * f3 + 3 * f2) * q1 + (f3 - f2) * h * d1)
    rate = ((6 * f2 - 6 * f) * (q0 - q1) / h + (3 * f2 - 4 * f + 1) * d0
            + (3 * f2 - 2 * f) * d1)
    return value, rate


def _PoseError(plant, context, frame_E, q, p_WE, R_target, approach_axis_E):
    """(position error vector, orientation error vector, J) at q: the full rotation's
    error, or with ``approach_axis_E`` only the approach axis's."""
    J = ToolJacobian(plant, context, frame_E, q)
    X = plant.CalcRelativeTransform(context, plant.world_frame(), frame_E)
    error_p = np.asarray(p_WE, dtype=float) - X.translation()
    if approach_axis_E is None:
        angle_axis = RotationMatrix(R_target @ X.rotation().matrix().T).ToAngleAxis()
        error_w = angle_axis.axis() * angle_axis.angle()
    else:
        b_E = np.asarray(approach_axis_E, dtype=float)
        b, b_target = X.rotation().matrix() @ b_E, R_target @ b_E
        cross = np.cross(b, b_target)
        sine = np.linalg.norm(cross)
        error_w = (cross * (np.arctan2(sine, b @ b_target) / sine) if sine > 1e-15
                   else np.zeros(3))
    return error_p, error_w, J, X


def _SolveFromSeed(plant, context, frame_E, q_seed, p_WE, R_target, approach_axis_E,
                   iterations: int = 8):
    """Gauss–Newton on the tool's pose error from a seed near the solution (the spline's
    value between two solved samples); with ``approach_axis_E`` the last joint stays and
    only the approach axis's direction is the task (the held wrist). None if it does not
    converge to 1e-10 m and rad."""
    q = np.array(q_seed, dtype=float)
    for _ in range(iterations):
        error_p, error_w, J, X = _PoseError(plant, context, frame_E, q, p_WE, R_target,
                                            approach_axis_E)
        if np.linalg.norm(error_p) < 1e-12 and np.linalg.norm(error_w) < 1e-12:
            break
        if approach_axis_E is None:
            q += np.linalg.lstsq(J, np.concatenate([error_w, error_p]), rcond=None)[0]
        else:
            b = X.rotation().matrix() @ np.asarray(approach_axis_E, dtype=float)
            P = np.eye(3) - np.outer(b, b)
            rows = np.vstack([P @ J[:3, :-1], J[3:, :-1]])
            q[:-1] += np.linalg.lstsq(rows, np.concatenate([error_w, error_p]),
                                      rcond=None)[0]
    error_p, error_w, _, _ = _PoseError(plant, context, frame_E, q, p_WE, R_target,
                                        approach_axis_E)
    if np.linalg.norm(error_p) > 1e-10 or np.linalg.norm(error_w) > 1e-10:
        return None
    return q


def RefinedJointPath(plant, frame_E, path: DesiredPath, sbar, q_along_path,
                     travel_axis_E, approach_axis_E, travel=None) -> JointPath:
    """The joint path through the solved samples (``q_along_path`` at ``sbar``, e.g.
    CheckPathReachable's every JOINT_LIMIT_SPACING) with q' from JointPathRates, refined
    until its cubic Hermite spline in s reproduces the path: at a quarter, half and
    three quarters of every interval the TCP's velocity per metre within
    SPLINE_SPEED_TOLERANCE of the unit tangent, the TCP within SPLINE_POSITION_TOLERANCE
    of the path and the tool within SPLINE_ANGLE_TOLERANCE of the travel mode's
    orientation (its approach axis with the wrist held). An interval that is not is
    split at its middle, the pose there solved from the spline's value.

    On a 3 mm U-turn with a 10° lead the joints turn by up to 20° per millimetre of path
    (the wrist, joint 5 near 17°, swings the approach axis round the turn), and the
    spline through samples 1 mm apart left the path by 0.3 mm with the TCP's speed per
    metre from 0.4 to 2.4: the speed plan then planned for a path the arm does not run.

    Raises:
        UnreachableError: where the spline is still off the path between samples
            MIN_SAMPLE_SPACING apart, or the pose between two samples cannot be solved
            from them: the joints turn too fast along the path there (naming s̄, the
            joint and its rate).
    """
    sbar = np.asarray(sbar, dtype=float)
    q_along_path = np.asarray(q_along_path, dtype=float)
    if len(sbar) < 2 or q_along_path.shape[0] != len(sbar):
        raise ValueError(f"RefinedJointPath: need 2 or more samples and one row of joint "
                         f"angles per s̄, got {len(sbar)} s̄ and {q_along_path.shape[0]} "
                         "rows")
    held = HoldsWrist(travel)
    b_E = np.asarray(approach_axis_E, dtype=float)
    context = plant.CreateDefaultContext()
    speed = path.speed
    samples = {float(s): q for s, q in zip(sbar, q_along_path)}
    rates = dict(zip(samples, JointPathRates(plant, frame_E, path, sbar, q_along_path,
                                             travel_axis_E, approach_axis_E, travel)))
    pending = list(zip(sbar[:-1].tolist(), sbar[1:].tolist()))
    while pending:
        # The spline checked on every pending interval at once (one orientation pass).
        points = [(a + f * (b - a)) for a, b in pending for f in _CHECK_FRACTIONS]
        targets = _TargetRotations(path, points, travel_axis_E, approach_axis_E, travel)
        split = []
        for index, (a, b) in enumerate(pending):
            h = (b - a) * speed
            for c, f in enumerate(_CHECK_FRACTIONS):
                x = index * len(_CHECK_FRACTIONS) + c
                q, dq = _Hermite(samples[a], samples[b], rates[a], rates[b], h, f)
                error_p, error_w, J, _ = _PoseError(
                    plant, context, frame_E, q, path.position(points[x]), targets[x],
                    b_E if held else None)
                tangent = path.velocity(points[x])
                tangent = tangent / np.linalg.norm(tangent)
                if (np.linalg.norm(J[3:] @ dq - tangent) > SPLINE_SPEED_TOLERANCE
                        or np.linalg.norm(error_p) > SPLINE_POSITION_TOLERANCE
                        or np.linalg.norm(error_w) > SPLINE_ANGLE_TOLERANCE):
                    split.append((a, b))
                    break
        if not split:
            break
        middles = [0.5 * (a + b) for a, b in split]
        targets = _TargetRotations(path, middles, travel_axis_E, approach_axis_E, travel)
        pending = []
        solved_s, solved_q = [], []
        for (a, b), m, R_target in zip(split, middles, targets):
            if (b - a) * speed < 2 * MIN_SAMPLE_SPACING:
                raise UnreachableError(_TooFast(path, a, b, samples, rates, plant, frame_E))
            seed, _ = _Hermite(samples[a], samples[b], rates[a], rates[b],
                               (b - a) * speed, 0.5)
            q = _SolveFromSeed(plant, context, frame_E, seed, path.position(m), R_target,
                               b_E if held else None)
            if q is None:
                raise UnreachableError(_TooFast(path, a, b, samples, rates, plant, frame_E))
            samples[m] = q
            solved_s.append(m)
            solved_q.append(q)
            pending += [(a, m), (m, b)]
        rates.update(zip(solved_s, JointPathRates(plant, frame_E, path,
                                                  np.array(solved_s), np.array(solved_q),
                                                  travel_axis_E, approach_axis_E,
                                                  travel)))
    order = sorted(samples)
    return JointPath(sbar=np.array(order), q=np.array([samples[s] for s in order]),
                     dq_ds=np.array([rates[s] for s in order]))


def _TargetRotations(path, points, travel_axis_E, approach_axis_E, travel) -> list:
    """The travel mode's R_WE at the (unsorted) s̄ ``points``, in their order."""
    points = np.asarray(points, dtype=float)
    order = np.argsort(points, kind="stable")
    rotations = ToolOrientationsAlongPath(path, points[order], travel_axis_E,
                                          approach_axis_E, travel)
    result = [None] * len(points)
    for k, i in enumerate(order):
        result[i] = rotations[k]
    return result


# |joint 5| within which a joint path the spline cannot follow is put down to the wrist
# singularity (J5 = 0: joints 4 and 6 aligned, their rates growing as 1 / sin q5, 5.8
# times the tool's own turn at 10°); farther out the wrist is no cause of it.
WRIST_NEAR_SINGULARITY = np.radians(10.0)
# Control points each side of the refused stretch whose spacing its refusal gives.
_SPACING_NEIGHBOURS = 5


# Within this fraction of the arm's reach (start_pose.ArmReach) a joint path the spline
# cannot follow is put down to the stretched arm (its elbow straight: the joints' rates
# grow without bound there), before the path's own bend.
STRETCHED_FRACTION = 1e-3


# Curvature that ripples by more than this fraction of itself over a few control points
# closer than WIGGLE_SPACING is the spline's wiggle through points finer than their
# precision (or noise), not the part's shape: a part's bends change over millimetres.
# (10 µm points written to 1 nm: 66..103 1/m about 83 within 0.1 mm; written to 1 pm,
# 83.06..83.40.)
WIGGLE_RIPPLE = 0.2
WIGGLE_SPACING = 1e-4


def _Wiggle(path, a, b) -> str | None:
    """"the path's curvature ripples ... smooth them ..." when the path's curvature
    around s̄ = a..b varies by more than WIGGLE_RIPPLE of itself (or of the path's
    median curvature, if larger) over the control points each side
    (_SPACING_NEIGHBOURS) closer than WIGGLE_SPACING; else None."""
    spacing = _Spacing(path, a, b)
    if not (math.isfinite(spacing) and spacing < WIGGLE_SPACING):
        return None
    reach = _SPACING_NEIGHBOURS * spacing / path.speed
    sbar = np.linspace(max(a - reach, 0.0), min(b + reach, path.duration), 201)
    curvature = _Curvature(path, sbar)
    # Against the path's own curvature too: near an inflection a smooth bend's
    # curvature passes through 0 and any change is large against itself.
    overall = float(np.median(_Curvature(path, np.linspace(0.0, path.duration, 2001))))
    scale = max(float(np.median(curvature)), overall, 1e-12)
    if not float(curvature.max() - curvature.min()) > WIGGLE_RIPPLE * scale:
        return None
    return (f"the path's curvature ripples there, {curvature.min():.3g}.."
            f"{curvature.max():.3g} 1/m within {2 * reach * path.speed * 1e3:.2g} mm, "
            f"through control points {spacing * 1e6:.3g} µm apart: a spline through "
            "points closer than their precision (rounded too coarsely for their "
            "spacing) or noisy wiggles so; smooth them (path.smoothing, the length they "
            f"are averaged over: {10 * spacing * 1e3:.2g} mm or more for points this far "
            "apart) or decimate them")


def _Curvature(path, sbar) -> np.ndarray:
    """|P̄' × P̄''| / |P̄'|³ at ``sbar``, 1/m."""
    velocity, acceleration = path.velocity(sbar), path.acceleration(sbar)
    return (np.linalg.norm(np.cross(velocity, acceleration), axis=1)
            / np.linalg.norm(velocity, axis=1) ** 3)


def _Spacing(path, a, b) -> float:
    """The median spacing of the control points around s̄ = (a + b) / 2, m (NaN: one)."""
    k = int(np.searchsorted(path.control_sbar, 0.5 * (a + b)))
    near = path.control_points[max(k - _SPACING_NEIGHBOURS, 0):k + _SPACING_NEIGHBOURS]
    return (float(np.median(np.linalg.norm(np.diff(near, axis=0), axis=1)))
            if len(near) > 1 else float("nan"))


def _TooFast(path, a, b, samples, rates, plant=None, frame_E=None) -> str:
    """The refusal of a joint path the spline cannot follow between s̄ = a and b: the
    wrist at or near its singularity when joint 5 is near 0 there
    (WRIST_NEAR_SINGULARITY), else what the path itself does there (a tangent that
    turns over micrometres: a wiggle of the spline through points closer than their
    precision, or noise)."""
    rate = np.maximum(np.abs(rates[a]), np.abs(rates[b]))
    joint = int(np.argmax(rate))
    step = np.abs(samples[b] - samples[a])
    q5 = min(samples[a][4], samples[b][4], key=abs)
    where = (f"the joint path cannot be planned at s̄ = {a:.4f}..{b:.4f} s "
             f"({a * path.speed * 1e3:.3f}..{b * path.speed * 1e3:.3f} mm along the "
             f"path): joint {joint + 1} turns at {rate[joint]:.0f} rad/m there "
             f"({np.degrees(step[joint]):.2f}° over {(b - a) * path.speed * 1e6:.1f} µm) "
             f"with joint 5 at {np.degrees(q5):.1f}°")
    if abs(q5) < WRIST_NEAR_SINGULARITY:
        wiggle = _Wiggle(path, a, b)
        if wiggle is not None:
            # Both: the wrist multiplies the tool's turns, and the turn is the spline's
            # wiggle, not the part's (new-user audit: 10 µm points written to 1 nm,
            # refused as "the wrist near its singularity" with lead/tilt and the
            # workpiece's place as fixes; smoothing them ran).
            return (where + f" (the wrist near its singularity multiplies the tool's "
                    f"turns by 1/sin|q5| = {1 / max(math.sin(abs(q5)), 1e-9):.3g}), and "
                    + wiggle)
        return (where + " (the wrist at or near its singularity); lower the lead/tilt "
                "angles, widen the bend or move the workpiece")
    if plant is not None:
        from drake_pathfollow.models import ROBOT_JOINT_NAMES
        from drake_pathfollow.planning.start_pose import ArmReachOf

        reach = ArmReachOf(plant, frame_E)
        context = plant.CreateDefaultContext()
        plant.SetPositions(context, samples[a])
        # The wrist centre (joint 5's origin): how far the arm is stretched.
        wrist = plant.GetJointByName(ROBOT_JOINT_NAMES[4]).frame_on_child()
        distance = reach.ShoulderDistance(wrist.CalcPoseInWorld(context).translation())
        if distance >= (1.0 - STRETCHED_FRACTION) * reach.wrist_reach:
            # At the edge of the reach (travel QA8: a 1 m arc 0.58 m out, its wrist
            # centre 0.1 µm past what the IRB 120 reaches): the arm stretched straight.
            return (where + f", the arm stretched to its reach there (the wrist centre "
                    f"{distance * 1e3:.2f} mm from the shoulder, at most "
                    f"{reach.wrist_reach * 1e3:.2f}): move the workpiece closer to the "
                    "robot")
    # The path's own bend there.
    curvature = _Curvature(path, np.linspace(a, b, 9))
    spacing = _Spacing(path, a, b)
    averaged = (f"{10 * spacing * 1e3:.2g} mm or more for points this far apart"
                if math.isfinite(spacing) else "a few mm")
    return (where + f", far from the wrist singularity (at 0°): the path itself bends "
            f"there, at a radius down to {1e3 / max(curvature.max(), 1e-12):.3g} mm "
            f"(curvature {curvature.min():.3g}..{curvature.max():.3g} 1/m over those "
            f"µm), through control points {spacing * 1e6:.3g} µm apart: a spline through "
            "points closer than their precision (rounded too coarsely for their "
            "spacing) or noisy wiggles so; smooth them (path.smoothing, the length "
            f"they are averaged over: {averaged}) or decimate them, or widen the bend "
            "if it is the part's")
