"""``StationProfileOf``: what the control chain must know of the station it drives.

The chain is wired the same for every station; what differs is a handful of numbers
and modes, decided here from the scenario's station so that no module above ``station/``
asks which kind it has.
"""

import math
from dataclasses import dataclass

from drake_pathfollow.scenario import EgmStation, Scenario, SimEgmStation


@dataclass(frozen=True)
class StationProfile:
    """How the station times, limits and holds the arm, as the chain sees it."""

    # The EGM cycle the whole loop runs at, s.
    period: float
    # Largest joint speed the station lets the chain command, rad/s (inf: the model's).
    # On the real cell RAPID's \MaxSpeedDeviation must exceed it.
    joint_speed_cap: float
    # The loop's latency from a command to its effect on the measurement, s: what the
    # controller compensates when the scenario leaves latency_compensation < 0.
    latency: float
    # How the diff IK (and the joint move) hold while the station holds the arm:
    # "follow_command", the station's own command (its position_commanded and
    # velocity_commanded outputs: the EGM supervisor brakes from where an arm that ran
    # on through a silence stands, and resumes from there), "brake" the command by the
    # same law as the station's supervisor, or "follow_measurement" (the simulated stall
    # stops the arm itself).
    hold: str
    # Robot cycles one tick may integrate: on the robot's clock, a tick after skipped
    # cycles covers them (on the EGM station all of them up to the abort: the supervisor
    # brakes over the whole gap too, and a hold resumes only where both stopped).
    max_step_periods: int
    # When in the cycle (fraction of the period) the projector's hint and the
    # controller's clock advance: after the chain (1/2), before the next measurement;
    # on the EGM station also before its supervisor makes the command (0.6), whose
    # update would otherwise make the chain compute the cycle a second time.
    bookkeeping_fraction: float
    # The robot's messages drive the loop (EgmDrivenLoop) rather than a Simulator.
    robot_driven: bool
    # Largest TCP speed of the joint move to the start pose, m/s (the station's
    # max_move_tcp_speed; on the real cell the T1 limit, 250 mm/s).
    move_tcp_speed_cap: float
    # The part of ``latency`` that is a first-order lag, s (the simulated controller's
    # time constant; 0 on the robot, whose lag the scenario gives as one delay): a lag
    # braking at a holds a·τ²/2 more than a delay as long (PathController).
    time_constant: float = 0.0


def StationProfileOf(scenario: Scenario) -> StationProfile:
    station = scenario.station
    period = float(station.egm_period)
    if isinstance(station, EgmStation):
        return StationProfile(
            period=period, joint_speed_cap=float(station.max_joint_speed), latency=period,
            hold="follow_command",
            max_step_periods=int(math.ceil(station.abort_timeout / period)) + 1,
            bookkeeping_fraction=0.55, robot_driven=True,
            move_tcp_speed_cap=float(station.max_move_tcp_speed))
    if isinstance(station, SimEgmStation):
        return StationProfile(
            period=period, joint_speed_cap=math.inf,
            # The one-cycle transport delay plus the controller's own lag.
            latency=station.delay + station.time_constant + period,
            hold="follow_measurement", max_step_periods=1, bookkeeping_fraction=0.75,
            robot_driven=False, move_tcp_speed_cap=float(station.max_move_tcp_speed),
            time_constant=float(station.time_constant))
    raise ValueError(f"station: unknown kind {type(station).__name__}")
