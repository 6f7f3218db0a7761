"""Pushes (disturbances.pushes) against the simulated arm that is to resist them,
checked at build where the plan's poses along the path are known."""

import numpy as np

from drake_pathfollow.planning.plan_run import RunPlan
from drake_pathfollow.scenario import ScenarioError, ScenarioSource
from drake_pathfollow.systems.disturbances import PushForceW, PushLoadAt


def _PushPoses(plan: RunPlan) -> list[tuple[float, np.ndarray]]:
    """(s̄, q) along the path where the plan solved the arm (its reach check), else the
    start pose alone."""
    q_along = np.asarray(plan.q_along_path)
    if len(q_along) >= 2:
        return list(zip(np.linspace(0.0, plan.path.duration, len(q_along)), q_along))
    return [(0.0, np.asarray(plan.q_start, dtype=float))]


def CheckPushLoads(plan: RunPlan) -> None:
    """Each push against the arm that is to resist it (PushLoadAt): refused when its
    joint torques Jᵀ F exceed a joint's effort limit at every pose along the path (the
    servo cannot hold it anywhere: 1e9 N threw the simulated arm off and the plant
    diverged), naming the joint, its limit and the largest force the arm holds in that
    direction. (However far a push moves the tool, the run's foot point follows it and the
    converging path brings it back where it left: Projector.StartAtPathStart.)"""
    scenario, path = plan.scenario, plan.path
    station = scenario.station
    # The simulated arm's servo pushes yield against; CheckScenario refuses pushes on any
    # station without one (the robot, a kinematic arm).
    if getattr(station, "servo_kp", None) is None or getattr(station, "kinematic", False):
        return
    poses = _PushPoses(plan)
    context = plan.plant.CreateDefaultContext()
    where = ScenarioSource(scenario)
    prefix = f"{where}: " if where else ""
    for index, push in enumerate(scenario.disturbances.pushes):
        key = f"disturbances.pushes[{index}].force"
        if not np.any(push.force):
            continue
        loads = [PushLoadAt(plan.plant, plan.frame_E, q,
                            PushForceW(push.force, push.frame, path, sbar),
                            context=context) for sbar, q in poses]
        least = min(loads, key=lambda load: load.ratio)
        if least.ratio > 1.0:
            joint = least.joint
            raise ScenarioError(
                f"{prefix}{key} ({_FormatForce(push.force)} N in {push.frame}) needs joint "
                f"{joint + 1} to resist {abs(least.torques[joint]):.3g} N m (Jᵀ F, where "
                f"along the path it loads the arm least), beyond its effort limit "
                f"{least.effort_limits[joint]:g} N m: the servo cannot hold it and the "
                f"simulated arm is thrown off; its drives bear at most "
                f"{np.linalg.norm(push.force) / least.ratio:.3g} N in that direction at "
                "rest (a push below that may still throw the arm off: how far is the "
                "servo's stiffness, and the run says a joint driven past its speed "
                "limit)")


def _FormatForce(force) -> str:
    return "[" + ", ".join(f"{float(x):g}" for x in force) + "]"
