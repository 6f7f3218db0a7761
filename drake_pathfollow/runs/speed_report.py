"""The speed a run is planned at, said before it starts: the cap below the asked speed,
where the plan drops and why, and a preview of the speed along the path."""

from dataclasses import dataclass

from drake_pathfollow.control.speed_profile import SpeedProfile
from drake_pathfollow.diagram import PathFollowingDiagram
from drake_pathfollow.planning.plan_run import AllowedRunTime, PathSpeedLimit
from drake_pathfollow.scenario import Scenario

# Speed drops said before a run (all of them are in metrics.json).
_DROPS_SAID = 5
# Steps of the speed preview (PlannedSpeed) at most.
_PREVIEW_STEPS = 5000


def FormatSpeed(speed: float) -> str:
    """A tool speed as a person reads it: m/s from 1 m/s up, else mm/s."""
    if speed >= 1.0:
        return f"{speed:.3g} m/s"
    return f"{speed * 1e3:.3g} mm/s"


def _FormatLength(length: float) -> str:
    return f"{length:.4g} m" if length >= 1.0 else f"{length * 1e3:.1f} mm"


@dataclass
class PlannedSpeed:
    """The fastest the controller will command along the path, and what bounds it."""

    # The speed asked (path.speed) and the largest the run commands, m/s.
    asked: float
    peak: float
    # What holds the peak below ``asked`` (None when it is reached): the speed profile's
    # ramp and stop, the path's turns, or the joints' limits; in words.
    cap: str | None
    # With the Toppra speed planner: the fastest constant speed the arm can run the
    # whole path at (m/s), and each stretch where the limit drops below the asked speed
    # (SpeedDrop.Describe: where, how low, which joint).
    fastest_constant: float | None = None
    drops: tuple[str, ...] = ()
    # The same stretches as numbers, SI (from_m, to_m, lowest_at_m, lowest_mps,
    # asked_mps, cause): a script reads these, not the sentences.
    drop_stretches: tuple[dict, ...] = ()
    # How long the replayed command takes to the path end, ramps and limits included, s.
    duration: float | None = None


def _DropStretch(drop) -> dict:
    """A SpeedDrop as metrics.json's numbers (SI), for scripts (a new user's hands:
    the sentences with mm and mm/s in them were all metrics.json had)."""
    return {"from_m": drop.s_start, "to_m": drop.s_end, "lowest_at_m": drop.s_at_minimum,
            "lowest_mps": drop.v_minimum, "asked_mps": drop.asked, "cause": drop.cause}


def PlanSpeed(built: PathFollowingDiagram, scenario: Scenario) -> PlannedSpeed:
    """Replays the controller's speed command along the path before the run, as if the
    tool were on the path: min(v, ramp-in, stop before the end, speed limit at the foot
    point), integrated in time. The peak is what the run commands at most (on the
    kinematic station the measured peak matches it; the dynamic one within its lag)."""
    path = built.path
    profile = built.controller.speed_profile
    limit = built.plan.speed_limit
    control = scenario.controller
    v, length = path.speed, path.length

    def Replay(dt: float, span: float):
        x = t = peak = 0.0
        bound, at = None, 0.0
        while x < length and t < span:
            candidates = [("asked", v), ("ramp", profile.ramp_in(t)),
                          ("ramp", profile.stopping_speed(length - x))]
            if limit is not None:
                candidates.append(("limit", limit(x / v)))
            which, speed = min(candidates, key=lambda c: c[1])
            if speed > peak:
                peak, bound, at = speed, which, x
            x += speed * dt
            t += dt
        return peak, bound, at, t

    # Coarse, for how long the path takes; then again at the control period (longer
    # steps only for a path that takes very long). A limit far below v takes longer
    # than the time the path's own duration allows: replayed for as long as its lowest
    # speed needs (the run is then allowed that long, TimeLimit).
    lowest = v if limit is None else min(v, float(limit.minimum))
    span = AllowedRunTime(scenario, built.path.duration,
                          built.controller.speed_profile.ramp_time, None,
                          built.plan.approach_time) + length / max(lowest, 1e-3 * v)
    *_, duration = Replay(max(built.plan.period, span / _PREVIEW_STEPS), span)
    peak, bound, at, duration = Replay(max(built.plan.period, duration / _PREVIEW_STEPS),
                                       span)
    known = dict(fastest_constant=limit.fastest_constant_speed,
                 drops=tuple(drop.Describe() for drop in limit.drops),
                 drop_stretches=tuple(_DropStretch(drop) for drop in limit.drops)
                 ) if isinstance(limit, PathSpeedLimit) else {}
    known["duration"] = duration
    if bound in (None, "asked") or peak >= (1 - 1e-3) * v:
        return PlannedSpeed(asked=v, peak=min(max(peak, 0.0), v), cap=None, **known)
    profile_text = (f"the speed profile (controller.max_acceleration "
                    f"{control.max_acceleration:g} m/s², max_jerk {control.max_jerk:g} "
                    "m/s³)")
    # Reaching v and stopping again, at the asked speed's own ramp (the controller's
    # profile may be of the capped speed: the helix at 1 m/s said 9.7 m for 30 m).
    ramp_and_stop = v * SpeedProfile(v, control.max_acceleration, control.max_jerk).ramp_time
    if bound == "ramp" and limit is not None and ramp_and_stop < length:
        # The path is long enough for the ramp and the stop: what held the peak is the
        # ramp from rest meeting the plan's limit as it falls towards a drop (new-user
        # audit: the vertical stretch's "reaching 50 mm/s and stopping again takes 75 mm
        # of path, the path is 161 mm" explained no cap).
        drop = limit.NearestDrop(at / v) if isinstance(limit, PathSpeedLimit) else None
        cap = (f"{profile_text} ramping up from rest meeting the speed plan's limit "
               f"{_FormatLength(at)} along the path, where it falls"
               + (f" towards its drop: {drop.Describe()}" if drop is not None else ""))
    elif bound == "ramp":
        cap = (f"{profile_text}: reaching {FormatSpeed(v)} and "
               f"stopping again takes {_FormatLength(ramp_and_stop)} of path, the "
               f"path is {_FormatLength(length)}")
    elif isinstance(limit, PathSpeedLimit):
        drop = limit.NearestDrop(at / v)
        if drop is not None and drop.cause.startswith("tool angular speed"):
            what = (f"the tool's angular speed within 80 % of controller.max_angular_speed "
                    f"{control.max_angular_speed:g} rad/s")
        elif drop is not None and drop.cause.startswith("heading rate"):
            # (new-user audit: every drop "heading rate", the cap put down to the joints)
            what = (f"the heading's turn within controller.max_heading_rate "
                    f"{control.max_heading_rate:g} rad/s and max_heading_acceleration "
                    f"{control.max_heading_acceleration:g} rad/s²")
        else:
            what = "every joint within 80 % of its speed and acceleration limits"
        cap = (f"the speed plan's limit along the path (controller.speed_planner toppra: "
               f"{what})"
               + (f"; the drop: {drop.Describe()}" if drop is not None else ""))
    else:
        if limit.turn_limit(at / v) <= (1 + 1e-6) * limit(at / v):
            cap = (f"the path's turns (controller.curvature_speed_limit: the tool within "
                   f"80 % of max_angular_speed {control.max_angular_speed:g} rad/s and "
                   f"max_angular_acceleration {control.max_angular_acceleration:g} rad/s²)")
        else:
            cap = ("the joints' speed and acceleration limits along the path "
                   "(controller.joint_speed_limit: every joint within 80 % of its limits)")
    return PlannedSpeed(asked=v, peak=peak, cap=cap, **known)


def SaySpeedCap(built: PathFollowingDiagram, scenario: Scenario, say) -> PlannedSpeed:
    """Before a run: PlanSpeed, and when the tool cannot reach the asked speed one line
    saying what caps it. Returns the plan (for CollectRun's metrics)."""
    planned = PlanSpeed(built, scenario)
    if planned.fastest_constant is not None:
        drops = (f"; {len(planned.drops)} drop(s) below {FormatSpeed(planned.asked)}"
                 if planned.drops else f"; no drop below {FormatSpeed(planned.asked)}")
        say(f"speed plan: the arm can run this path at up to "
            f"{FormatSpeed(planned.fastest_constant)} constant{drops}")
        for line in planned.drops[:_DROPS_SAID]:
            say(f"  {line}")
        if len(planned.drops) > _DROPS_SAID:
            say(f"  ... and {len(planned.drops) - _DROPS_SAID} more (metrics.json: "
                "speed_drops)")
        if (scenario.path.source == "file" and not scenario.path.smoothing
                and planned.drops):
            # A scan's noise turns the tangent at every point, and the drops it makes
            # are put down to a joint: nothing pointed at path.smoothing, which removed
            # every one of them (a new user's hands: 50 µm of noise on a 2 mm spacing,
            # 7.2 of 20 mm/s).
            say("  (if the points are a scan, its noise may be what the plan slows for: "
                "path.smoothing, a length of 4 or more of the points' spacings, takes it "
                "out; README, \"A scan's noise\")")
    if planned.cap is not None:
        say(f"speed: {FormatSpeed(planned.asked)} asked, capped to "
            f"{FormatSpeed(planned.peak)} by {planned.cap}")
    nominal = (built.path.duration + 2 * built.controller.speed_profile.ramp_time)
    if planned.duration is not None and planned.duration > 1.5 * nominal:
        say(f"the path will take about {planned.duration:.3g} s at the planned speeds "
            f"({built.path.duration:.3g} s at {FormatSpeed(planned.asked)}); the run is "
            "allowed that long plus time_margin")
    return planned
