"""Checks of the loop a station closes: the EGM watchdog against the robot's cycle, the
station's lag, the controller's gains against that lag, and the latency compensation."""

import math

from drake_pathfollow.scenario.config import (
    EgmStation,
    Scenario,
    ScenarioError,
    SimEgmStation,
)
from drake_pathfollow.scenario.warnings_once import Warn

# watchdog_timeout in robot cycles (station.egm_period = the RAPID \SampleRate) below
# which a run is refused, and below which it is warned of: the watchdog counts from the
# newest message, so a timeout of one cycle and a bit holds on every cycle whose message
# comes a little late (QA: \SampleRate 12 ms with the default 12 ms watchdog held 22
# times on a 7.6 s path, at 83 % of the asked speed); two cycles hold only on a message
# that is a full cycle late, three leave a cycle of jitter.
MIN_WATCHDOG_CYCLES = 2.0
WARN_WATCHDOG_CYCLES = 3.0


def CheckWatchdogAgainstPeriod(s: "EgmStation", where: str) -> None:
    """Refuses a station.watchdog_timeout below MIN_WATCHDOG_CYCLES station.egm_period,
    warns below WARN_WATCHDOG_CYCLES (the default 12 ms is 3 cycles of 4 ms)."""
    cycles = s.watchdog_timeout / s.egm_period
    # (The relative slack: 0.012 / 0.004 is 2.9999999999999996 in floating point.)
    if cycles < MIN_WATCHDOG_CYCLES * (1 - 1e-9):
        raise ScenarioError(
            f"{where}: station.watchdog_timeout ({s.watchdog_timeout:g} s) must be at least "
            f"{MIN_WATCHDOG_CYCLES:g} x station.egm_period ({s.egm_period:g} s, the "
            f"robot's \\SampleRate), not {cycles:.3g} x: the arm would be held on "
            f"every late message; set watchdog_timeout: "
            f"{WARN_WATCHDOG_CYCLES * s.egm_period:g}")
    if cycles < WARN_WATCHDOG_CYCLES * (1 - 1e-9):
        Warn(where, f"station.watchdog_timeout ({s.watchdog_timeout:g} s) is below "
             f"{WARN_WATCHDOG_CYCLES:g} x station.egm_period ({s.egm_period:g} s, the "
             f"robot's \\SampleRate): a message one cycle late is then a hold; set "
             f"watchdog_timeout: {WARN_WATCHDOG_CYCLES * s.egm_period:g}")


# The lag of a real ABB controller in EGM, s: 10-20 ms documented, up to about 150 ms
# with a strong \LpFilter (EgmStation.following_lag). The simulated one may model any of
# these; a lag beyond MAX_STATION_LAG is no EGM cell's.
ABB_DOCUMENTED_LAG = (0.010, 0.020)
MAX_STATION_LAG = 0.2
# Phase (rad) a first-order correction loop may lose at its gain crossover before it
# warns (a phase margin below about 33 deg: an overshoot of a quarter and more) and at
# which it is refused (no margin: it oscillates without bound).
WARN_LOOP_PHASE = 1.0
MAX_LOOP_PHASE = math.pi / 2


def CheckStationLag(s: SimEgmStation, where: str) -> None:
    """The simulated controller's delay against its EGM cycle (EgmLagModel delays by whole
    cycles) and a plausible real controller's lag."""
    from drake_pathfollow.egm.egm_lag import DELAY_CYCLE_TOLERANCE

    cycles = s.delay / s.egm_period
    if abs(cycles - round(cycles)) > DELAY_CYCLE_TOLERANCE:
        raise ScenarioError(
            f"{where}: station.delay ({s.delay:g} s) must be a whole number of "
            f"station.egm_period ({s.egm_period:g} s): the simulated controller delays its "
            f"references by whole EGM cycles (nearest: {round(cycles)} cycles = "
            f"{round(cycles) * s.egm_period:g} s)")
    lag = s.delay + s.time_constant
    if lag > MAX_STATION_LAG:
        raise ScenarioError(
            f"{where}: station.delay + time_constant ({lag:g} s) must be <= "
            f"{MAX_STATION_LAG:g} s: an ABB controller in EGM lags 10-20 ms (about 150 ms "
            "with a strong \\LpFilter); beyond that the path's speed profile and stop are "
            "executed long after the controller decided them")
    if s.time_constant < 0.5 * s.egm_period:
        Warn(where, f"station.time_constant ({s.time_constant:g} s) is below half the "
             f"EGM cycle station.egm_period ({s.egm_period:g} s): no real controller "
             "follows each cycle's reference step at once (ABB documents a lag of 10-20 "
             "ms); the simulated arm then jerks at every cycle and its speed overshoots "
             "the path speed (28 % at delay 0, time_constant 1e-6 on a 10 mm/s raster)")


def StationLoopLag(scenario: "Scenario") -> tuple[float, float, str]:
    """The loop's lag from a measurement to its effect on the next one, as (pure delay,
    first-order time constant, how it was found), s: on the simulated station its own
    (the one-cycle transport delay, the controller's delay, half a cycle for the held
    command, and its time constant); on the robot the controller's
    latency_compensation when given (measured on the cell), else the EGM cycle and the
    least lag ABB documents."""
    s = scenario.station
    T = s.egm_period
    if isinstance(s, SimEgmStation):
        return (1.5 * T + s.delay, s.time_constant,
                "1.5 station.egm_period + station.delay, and station.time_constant")
    # The least a real controller's lag can be: a latency_compensation below it (0 for
    # the paper's model, without a lead) is a choice of lead, not a measured lag, and
    # must not loosen the bound (it let beta_s -150 through to a real arm).
    least = T + ABB_DOCUMENTED_LAG[0]
    latency = scenario.controller.latency_compensation
    if latency >= least:
        return (latency + 0.5 * T, 0.0,
                "controller.latency_compensation + half a station.egm_period")
    return (least + 0.5 * T, 0.0,
            "1.5 station.egm_period + the 10 ms ABB documents at least")


def LoopPhase(gain: float, delay: float, time_constant: float) -> float:
    """The phase (rad) a first-order correction ẋ = −gain·x loses at ω = gain to a pure
    ``delay`` and a first-order lag of ``time_constant``: gain·delay + atan(gain·τ). The
    loop (an integrator of gain ``gain`` behind that lag) has its gain crossover at or
    below ω = gain, so this bounds its phase lag there: below π/2 it has a margin, at
    π/2 and beyond it oscillates without bound (for a pure delay, the classical
    gain·delay < π/2 of ẋ = −gain·x(t − delay))."""
    return gain * delay + math.atan(gain * time_constant)


def CheckLoopGains(scenario: "Scenario", where: str) -> None:
    """Every first-order correction of the controller against the loop's lag
    (StationLoopLag, LoopPhase): the converging path's rate |beta_s| (the cross-track
    error decays as exp(beta_s t) through the station's lag), the roll gain k_roll,
    the direction law's k1, k2 (travel tool_axis, or k1 as a baseline's orientation
    gain) and the heading gain (heading follow, reverse). Refused at no phase margin,
    warned below WARN_LOOP_PHASE's. Also the latency compensation against the station's
    own latency, and a convergence too slow for the time a run is allowed."""
    c, s = scenario.controller, scenario.station
    delay, time_constant, how = StationLoopLag(scenario)
    gains = [("controller.beta_s", abs(c.beta_s), "the converging path's rate |beta_s|")]
    gains.append(("controller.k_roll", c.k_roll, "the roll loop's gain"))
    if c.scheme == "converging_path" and c.travel == "tool_axis":
        gains += [("controller.k1", c.k1, "the direction law's gain"),
                  ("controller.k2", c.k2, "the direction law's gain")]
    elif c.scheme != "converging_path":
        gains.append(("controller.k1", c.k1, "the baseline's orientation gain"))
    if c.scheme == "converging_path" and c.travel == "tool_plane" and c.heading != "hold":
        gains.append(("controller.heading_gain", c.heading_gain, "the heading's gain"))
    for key, gain, what in gains:
        phase = LoopPhase(gain, delay, time_constant)
        if phase >= MAX_LOOP_PHASE:
            limit = _LargestGain(delay, time_constant, MAX_LOOP_PHASE)
            raise ScenarioError(
                f"{where}: {key} ({gain:g} 1/s in magnitude) must be below {limit:.3g} "
                f"1/s for this station's lag ({how}: {delay:g} s and {time_constant:g} s; "
                f"gain·egm_period = {gain * s.egm_period:.3g}): {what} loses {phase:.3g} rad "
                f">= π/2 of phase to the lag (gain·delay + atan(gain·time_constant)), so "
                "its correction oscillates without bound")
        if phase >= WARN_LOOP_PHASE:
            Warn(where, f"{key} ({gain:g} 1/s) leaves {what} a phase margin of "
                 f"{math.degrees(math.pi / 2 - phase):.0f} deg against this station's "
                 f"lag ({how}); it overshoots by a quarter or more (below "
                 f"{_LargestGain(delay, time_constant, WARN_LOOP_PHASE):.3g} 1/s it "
                 "does not)")
    # A tool that starts off the path comes 95 % of the way in 3 / |beta_s|.
    settle = 3.0 / abs(c.beta_s)
    if settle > scenario.time_margin:
        Warn(where, f"controller.beta_s ({c.beta_s:g} 1/s) converges in 3/|beta_s| = "
             f"{settle:.3g} s, longer than time_margin ({scenario.time_margin:g} s): a "
             "tool started or pushed off the path is still off it when the run ends")
    if c.scheme == "converging_path" and c.travel == "tool_axis":
        for key, gain in (("controller.k1", c.k1), ("controller.k2", c.k2)):
            # The benchmarks' fastest tool_axis runs have k = |beta_s| / 5 and run clean.
            if gain < 0.1 * abs(c.beta_s):
                Warn(where, f"{key} ({gain:g} 1/s) is below a tenth of "
                     f"|controller.beta_s| ({abs(c.beta_s):g} 1/s): the direction law is "
                     "the inner loop of the converging path (the tool translates along "
                     "its travel axis), and an inner loop that much slower than the outer "
                     "one lets the tool overshoot the path (37 mm at k1 = k2 = 1e-6 on a "
                     "46 mm raster)")
    CheckLatencyCompensation(scenario, where)


def _LargestGain(delay: float, time_constant: float, phase: float) -> float:
    """The gain at which LoopPhase reaches ``phase`` (bisection: it increases with it)."""
    low, high = 0.0, 1.0
    while LoopPhase(high, delay, time_constant) < phase:
        high *= 2.0
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if LoopPhase(middle, delay, time_constant) < phase \
            else (low, middle)
    return low


def CheckLatencyCompensation(scenario: "Scenario", where: str) -> None:
    """The latency the controller leads its command by, against the station's own. The
    lead cancels the tool's drift to the outside of a bend, v²κ·(L − L_c)/|beta_s| for
    a loop latency L; a lead L_c beyond 2 L drifts it to the inside by more than no lead
    at all would to the outside, and (foot point and travel axis extrapolated that far)
    misses the bends it anticipates."""
    c, s = scenario.controller, scenario.station
    L_c = c.latency_compensation
    if L_c < 0:
        return  # the station's own
    if isinstance(s, SimEgmStation):
        own = s.delay + s.time_constant + s.egm_period
        what = ("the station's own latency (station.delay + time_constant + egm_period "
                f"= {own:g} s)")
    else:
        # The robot's latency is what the cell measured; at most the lag an EGM cell
        # shows with a strong \LpFilter, plus the cycle.
        own = s.egm_period + 0.15
        what = (f"the largest latency of an EGM cell (egm_period + 150 ms with a strong "
                f"\\LpFilter = {own:g} s)")
    if L_c > 2.0 * own:
        raise ScenarioError(
            f"{where}: controller.latency_compensation ({L_c:g} s) must be at most twice "
            f"{what}: a lead beyond it puts the tool farther inside every bend than no "
            "lead at all would put it outside (0.2 s on a 46 mm raster at 10 mm/s: 1.7 mm "
            "overshoot; 1 s: the run fails)")
    if isinstance(s, SimEgmStation) and L_c > 0 and abs(L_c - own) > 0.5 * own:
        Warn(where, f"controller.latency_compensation ({L_c:g} s) differs from "
             f"{what} by more than half of it: leave it negative to use the station's own")
    if isinstance(s, EgmStation) and L_c > s.egm_period + ABB_DOCUMENTED_LAG[1]:
        Warn(where, f"controller.latency_compensation ({L_c:g} s) exceeds egm_period + "
             f"the 20 ms ABB documents ({s.egm_period + ABB_DOCUMENTED_LAG[1]:g} s): set "
             "the latency measured on the cell (docs/real_cell.md)")
