"""PathController: what every controller that drives the tool along a desired path shares.

The converging-path controller and the baselines it is compared with
(:mod:`drake_pathfollow.controllers`) are interchangeable in the diagram: the same input
ports (the path, the measured tool pose, the projector's foot point), the same output
ports (the tool twist the differential IK executes, the errors the recorder logs, the
commanded speed and whether the run has finished) and the same timing (one command per
control tick, computed once and cached). A subclass writes only its law, in
:meth:`PathController.CalcCommand`.
"""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem, ValueProducer

from drake_pathfollow.analysis.metrics import (
    DEFAULT_CONVERGE_THRESHOLD, FINISH_POSITION_TOLERANCE)
from drake_pathfollow.control import vector3
from drake_pathfollow.control.speed_profile import SpeedProfile
from drake_pathfollow.systems.activity import IsActive

# Layout of the `errors` output port. e1, e2 are the (θ, ψ) law's angle errors (the
# sphere law puts its angle in e1); controllers without such angles log NaN there.
ERROR_NAMES = ("e1", "e2", "cross_track", "roll_error", "direction_error")

# A run finishes only with the tool this close to the path's end point, m: half the
# distance the contract's path_completed allows (DESIGN.md §6, analysis.metrics), so that
# a run the controller calls finished is one the metrics call completed. The controller
# judges a measurement the station's latency old, and the arm goes on by the commands in
# flight: at 50 mm/s on a 20 mm circle it passed the end by 0.52 mm, was brought back
# to within the whole tolerance and finished there, and stopped 0.519 mm off.
END_POSITION_TOLERANCE = FINISH_POSITION_TOLERANCE

# The measurement noise is estimated from the second difference of the measured tool
# position, tick to tick (white noise of σ per axis gives E|Δ²p|² = 18 σ²; the motion
# adds |a| T², 20 µm at 1.25 m/s², negligible), averaged over this time, s.
NOISE_AVERAGING_TIME = 0.25

# The layout of PathController's discrete state (see PathController._Update).
_ELAPSED, _FINISHED, _REFERENCE, _OMEGA, _SIGN = 0, 1, 2, slice(3, 6), 6
# The finish: the ticks of the current run of candidate ticks, the sum of their tool
# positions from the end point (3), whether the reference has stopped at the end (the
# return phase, latched), the last two measured positions (3 each), how many of them
# are valid, and the mean squared second difference.
_AT_END_TICKS, _AT_END_SUM, _RETURNING = 7, slice(8, 11), 11
_P_PREVIOUS, _P_BEFORE, _HISTORY, _NOISE = slice(12, 15), slice(15, 18), 18, 19
_FINISH_STOP = 20
# The translational velocity v_WE commanded at the previous tick (the return to the end
# point ramps from it).
_VELOCITY = slice(20, 23)
_STATE_SIZE = 23
# After _STATE_SIZE: the distance in flight in the first-order lag, then the speeds
# commanded on the last ticks, newest first (PathController.InFlightDistance).
_LAG_IN_FLIGHT, _SPEEDS = _STATE_SIZE, _STATE_SIZE + 1


def ClampedFootPointRate(path, sbar_c: float, p_DC, sbar_c_dot: float) -> float:
    """The rate of the foot point s̄_c of a projection clamped to [0, duration].

    ``sbar_c_dot`` is the interior rate (FootPointRate, from the foot-point condition
    (p − P̄)·P̄' = 0). At an end that condition does not hold: while the tool is beyond
    the end (before the start's normal plane, p_DC·P̄'(0) < 0, or past the end's,
    p_DC·P̄'(duration) > 0) the projection stays at the end whatever the tool does, and
    on the end's normal plane it stays there when the tool moves outwards. There the
    rate is 0: the path point the controller works from does not move, so nothing it
    feeds forward (the turn of the tangent, of the normal) moves either.

    The same on a closed path: its projection starts at s̄ = 0 and ends at the
    duration, clamped as an open one's.
    """
    sbar_c_dot = float(sbar_c_dot)
    if sbar_c <= 0.0:
        outside = float(np.asarray(p_DC, dtype=float) @ path.velocity(0.0)) < 0.0
        return 0.0 if outside else max(sbar_c_dot, 0.0)
    if sbar_c >= path.duration:
        outside = float(np.asarray(p_DC, dtype=float) @ path.velocity(path.duration)) > 0.0
        return 0.0 if outside else min(sbar_c_dot, 0.0)
    return sbar_c_dot


def ToolAtPathEnd(path, p_WE) -> bool:
    """The tool is within END_POSITION_TOLERANCE of the path's end point P̄(duration)
    (on a closed path, its start point too: only with the foot point at the end does
    this mean the loop is done)."""
    p_WE = np.asarray(p_WE, dtype=float)
    distance = float(np.linalg.norm(p_WE - path.position(path.duration)))
    return distance <= END_POSITION_TOLERANCE


def ReturnToEndVelocity(path, p_WE, gain: float) -> np.ndarray:
    """The tool's velocity towards the path's end point once the reference has stopped
    there: v = −gain·(p_WE − P̄(duration)), at most the path's speed v.

    This is the converging path with the path at rest at its end: Q = P̄(duration) +
    p_DC exp(β_s (s̄ − s̄_c)) has no P̄' term left, and its tangent β_s p_DC (gain = |β_s|)
    closes the distance at the rate the tool converges onto the path, slowing as it
    arrives. For a tool that overshot the end or stopped beside it.
    """
    v_WE = -float(gain) * (np.asarray(p_WE, dtype=float) - path.position(path.duration))
    norm = float(np.linalg.norm(v_WE))
    if norm > path.speed:
        v_WE *= path.speed / norm
    return v_WE


@dataclass(frozen=True)
class ControllerCommand:
    """One tick of a path controller: the twist it asks for and why."""

    V_WE: np.ndarray  # [ω; v] of E in W, rad/s and m/s.
    errors: np.ndarray  # see ERROR_NAMES.
    speed: float  # commanded tool speed, m/s.
    finished: bool  # the foot point is at the path end and the tool at its end point.
    # Rate of the controller's own path parameter (its reference point), ds̄/dt; for
    # controllers that keep one (time-parameterised tracking, the vector field).
    reference_rate: float = 0.0
    # The sign of the travel axis the heading is steered along (the reverse heading
    # policy's choice of +Y_E or −Y_E), kept from tick to tick.
    travel_sign: float = 1.0
    # The reference has stopped at the path's end and the tool is being brought to the
    # end point: PathController then judges the finish itself from the measured tool
    # (PathController, "The finish"), and ``finished`` is ignored. None: the controller
    # does not say, and its ``finished`` is taken once it has held on the ticks of the
    # station's latency.
    at_end: bool | None = None
    # With ``at_end``: whether the return to the end point is latched from this tick on
    # (PathController.Returning). False: the tool is brought towards the end point this
    # tick, but is to be followed along the path again should its foot point leave the
    # end (a tool pushed far off a short path mid-run, its foot point at the end while
    # it is beside the path: ConvergingPathController).
    latch_return: bool = True


# How far beside the path's end, across its end tangent, the tool may be for its return
# to the end point to be latched, m: twice what the metrics call on the path. A tool the
# lag carried past the end is beyond it along the tangent, and within the tracking error
# across it; one farther across was pushed off (or started beside a short path), and its
# foot point may come back before the end as it returns (new-user audit: a 15 N push on
# the 7 mm gear flank, 27 mm off, put the foot point at the end and latched the return:
# the last 5.4 mm were cut as a chord, and the run said "path completed").
RETURN_LATCH_LATERAL = 2.0 * DEFAULT_CONVERGE_THRESHOLD


def LateralFromEnd(path, p_WE) -> float:
    """How far the tool at ``p_WE`` is from the path's end point across the path's end
    tangent, m."""
    end = path.position(path.duration)
    tangent = path.velocity(path.duration)
    norm = float(np.linalg.norm(tangent))
    d = np.asarray(p_WE, dtype=float) - end
    if norm > 0.0:
        t = tangent / norm
        d = d - float(d @ t) * t
    return float(np.linalg.norm(d))


# The parts of V_WE = [ω; v].
_ANGULAR, _LINEAR = slice(0, 3), slice(3, 6)


def _StepLimited(command: ControllerCommand, part: slice, previous,
                 max_step: float) -> ControllerCommand:
    """``command`` with V_WE[part] moved from ``previous`` (the last tick's) by at most
    ``max_step`` (the norm of the change), along the change it asks."""
    step = vector3.Sub(command.V_WE[part].tolist(), previous)
    norm = vector3.Norm(step)
    if norm <= max_step:
        return command
    V_WE = command.V_WE.copy()
    V_WE[part] = vector3.AddScaled(previous, max_step / norm, step)
    return dataclasses.replace(command, V_WE=V_WE)


class PathController(LeafSystem):
    """Base of the path controllers: ports, state, caching and timing.

    .. pydrake_system::

        name: PathController
        input_ports:
        - desired_path
        - X_WE_measured
        - sbar_c
        - p_DC_W
        - hold (optional)
        - active (optional)
        output_ports:
        - V_WE_desired
        - errors
        - speed_command
        - finished

    State, advanced by a periodic update every ``period`` at ``offset``: the time since
    the motion started (not the context time, so the command depends on nothing that
    changes between ticks and is computed once per tick), a latch set once the command
    says finished (zero twist from then on), the controller's own path parameter σ
    (integrated from ``ControllerCommand.reference_rate``; unused by controllers that
    take the projector's foot point), the last commanded angular velocity, the
    travel sign (ControllerCommand.travel_sign), the finish's count, and the speeds
    commanded over the latency lead (InFlightDistance: where the tool will be when a
    command computed now executes; ``lag_time_constant`` is the part of ``latency``
    that is a first-order lag, not a delay).

    The angular velocity a law asks for changes by at most
    ``max_angular_acceleration``·period per tick (the change is scaled, its direction
    kept). A feedback law that amplifies measurement noise into the tool's turn rate
    (the converging tangent turns by |β_s|·δp/v for a position error δp) would otherwise
    ask the wrist for accelerations no joint has, and the differential IK could then only
    approximate the whole twist, translation included.

    With ``ramp_after_hold`` it has a ``hold`` input (> 0.5 while the station holds the
    arm: the EGM watchdog, a stall), and every tick that finds it held puts the speed
    ramp back at its start and the last ω at zero: the arm is at rest, and once the hold
    ends the speed comes back along the same jerk-limited ramp as from the start, not
    as a step to v. (Not for a controller whose speed is its clock, like time tracking:
    its reference must run on through a stall, which is what it is compared for.)

    ``active`` (optional; unconnected: always active) idles it while ≤ 0.5 (the chain
    idles while a real arm is first brought to the start pose, and SetStartTime starts
    it afresh at the path): no law is evaluated, the command is zero twist and zero
    speed, not finished, with NaN errors, and the state stays as it is.

    The finish is judged from the measured tool, and latched. The measurement is
    ``latency`` old (the station's lag and the transport cycle) and the arm goes on by
    the commands in flight: a tool measured at the end point while it arrives is still
    moving (with 60 ms of lag a 20 mm circle at 50 mm/s stopped 2.3 mm past the end).
    So a controller whose command says ``at_end`` (the reference has stopped at the end,
    the tool is being brought to the end point) is finished only once the measured tool
    has stayed within END_POSITION_TOLERANCE of the end point for 1 + ⌈latency / period⌉
    consecutive ticks: every command still in flight was then computed from a tool at
    the end point, and the controller goes on correcting meanwhile. The first tick of
    the return phase is latched (``Returning``): a tool carried past the end by the lag
    is brought back to the end point, not sent along the path again. In the return the
    commanded translation changes by at most max_acceleration·period a tick: the
    reference's stop leaves the tool at rest, maybe millimetres from the end point
    (a path shorter than the approach), and the return's law would ask its speed at once.
    With measurement noise (σ per axis, estimated from the second differences of the
    measured position over NOISE_AVERAGING_TIME) a sample within the tolerance says
    little: the ticks must be at least 12 σ² / tolerance² (the mean's error,
    σ √(3 / n) in 3D, is then at most half the tolerance at two of its standard
    deviations) and their mean position within the tolerance; a sample farther than
    tolerance + 3√3 σ (the noise's reach) starts the count again, and so does a full
    count whose mean is off. Without noise that is the tool within the tolerance on
    every one of the ticks. A controller that leaves ``at_end`` None is finished once
    its own ``finished`` has held on as many consecutive ticks.
    """

    def __init__(self, *, speed: float, max_acceleration: float, max_jerk: float,
                 period: float = 0.004, offset: float = 0.0, start_time: float = 0.0,
                 initial_reference: float = 0.0, max_angular_acceleration: float = math.inf,
                 ramp_after_hold: bool = False, latency: float = 0.0,
                 lag_time_constant: float = 0.0):
        super().__init__()
        if not period > 0:
            raise ValueError(f"{type(self).__name__}: period must be > 0, got {period}")
        if not (math.isfinite(latency) and latency >= 0):
            raise ValueError(f"{type(self).__name__}: latency must be >= 0, got {latency}")
        # A few parts in 1e9 of a period are the sum's round-off, not a tick of lag.
        self._finish_ticks = 1 + max(0, math.ceil(latency / period - 1e-9))
        if not (math.isfinite(lag_time_constant) and lag_time_constant >= 0):
            raise ValueError(f"{type(self).__name__}: lag_time_constant must be >= 0, got "
                             f"{lag_time_constant}")
        # The commands in flight (InFlightDistance): a command is held over its tick, so
        # on average it acts half a tick before the latency's end (the tangent's lead,
        # tool_plane). Of the lead, the first-order lag's part τ (at most the lead) is
        # an exponential memory; the rest a pure delay D', whose last ⌊D'/T⌋ ticks'
        # speeds count whole and the one before for what is left, and whose oldest
        # speed enters the lag.
        self._lead = max(0.0, float(latency) - 0.5 * period)
        self._lag_tau = min(float(lag_time_constant), self._lead)
        delay = self._lead - self._lag_tau
        whole = math.floor(delay / period + 1e-9)
        rest = delay - whole * period
        self._in_flight_weights = [period] * whole + ([rest] if rest > 1e-12 else [])
        self._lag_input = round(delay / period)
        self._speed_slots = max(len(self._in_flight_weights),
                                self._lag_input + 1 if self._lag_tau > 0 else 0)
        self._lag_decay = math.exp(-period / self._lag_tau) if self._lag_tau > 0 else 0.0
        self._noise_weight = min(1.0, period / NOISE_AVERAGING_TIME)
        if not max_angular_acceleration > 0:
            raise ValueError(f"{type(self).__name__}: max_angular_acceleration must be > 0, "
                             f"got {max_angular_acceleration}")
        self._profile = SpeedProfile(speed, max_acceleration, max_jerk)
        self._period = period
        self._initial_reference = float(initial_reference)
        self._max_angular_step = float(max_angular_acceleration) * period

        self._path_port = self.DeclareAbstractInputPort(
            "desired_path", AbstractValue.Make(object()))
        self._X_WE_port = self.DeclareAbstractInputPort(
            "X_WE_measured", AbstractValue.Make(RigidTransform()))
        self._sbar_port = self.DeclareVectorInputPort("sbar_c", 1)
        self._p_DC_port = self.DeclareVectorInputPort("p_DC_W", 3)
        self._hold_port = (self.DeclareVectorInputPort("hold", 1) if ramp_after_hold
                           else None)
        self._active_port = self.DeclareVectorInputPort("active", 1)
        # [elapsed time, finished latch, reference parameter σ, last ω_WE (3), travel sign,
        # the finish's, the last v_WE (see _STATE_SIZE)].
        self._state_index = self.DeclareDiscreteState(self._InitialState(-start_time))
        # The command reads every input but ``hold`` (only the update reads it). A
        # station's hold signal may be declared on all sources (the simulated one is a
        # constant source that is), and with it in the prerequisites every integration
        # step invalidated the command: it was computed twice per tick.
        command_inputs = [self._path_port, self._X_WE_port, self._sbar_port, self._p_DC_port,
                          self._active_port]
        # The command and the finish's next state, (ControllerCommand, list).
        self._command_cache = self.DeclareCacheEntry(
            "command",
            ValueProducer(allocate=AbstractValue.Make(object()).Clone,
                          calc=self._CalcCachedCommand),
            {self.input_port_ticket(port.get_index()) for port in command_inputs}
            | {self.discrete_state_ticket(self._state_index)},
        )
        prerequisites = {self._command_cache.ticket()}
        self._V_WE_port = self.DeclareVectorOutputPort(
            "V_WE_desired", 6, lambda c, o: o.SetFromVector(self._Command(c).V_WE),
            prerequisites_of_calc=prerequisites)
        self._errors_port = self.DeclareVectorOutputPort(
            "errors", len(ERROR_NAMES), lambda c, o: o.SetFromVector(self._Command(c).errors),
            prerequisites_of_calc=prerequisites)
        self._speed_port = self.DeclareVectorOutputPort(
            "speed_command", 1, lambda c, o: o.SetAtIndex(0, self._Command(c).speed),
            prerequisites_of_calc=prerequisites)
        self._finished_port = self.DeclareVectorOutputPort(
            "finished", 1, lambda c, o: o.SetAtIndex(0, float(self._Command(c).finished)),
            prerequisites_of_calc=prerequisites)
        # At `offset` within the period: the builder puts it after the control chain has
        # run on the measurement (see Projector), so the command is computed once.
        self.DeclarePeriodicDiscreteUpdateEvent(period, offset, self._Update)

    # Port accessors, Drake style.
    def get_desired_path_input_port(self):
        return self._path_port

    def get_X_WE_measured_input_port(self):
        return self._X_WE_port

    def get_sbar_c_input_port(self):
        return self._sbar_port

    def get_p_DC_W_input_port(self):
        return self._p_DC_port

    def get_hold_input_port(self):
        if self._hold_port is None:
            raise RuntimeError(f"{type(self).__name__}: built without ramp_after_hold, it "
                               "has no hold input")
        return self._hold_port

    def has_hold_input_port(self) -> bool:
        return self._hold_port is not None

    def get_active_input_port(self):
        return self._active_port

    def get_V_WE_desired_output_port(self):
        return self._V_WE_port

    def get_errors_output_port(self):
        return self._errors_port

    def get_speed_command_output_port(self):
        return self._speed_port

    def get_finished_output_port(self):
        return self._finished_port

    @property
    def speed_profile(self) -> SpeedProfile:
        return self._profile

    @property
    def period(self) -> float:
        return self._period

    @property
    def finish_ticks(self) -> int:
        """The consecutive ticks the tool must be at the end point to finish without
        measurement noise: 1 + ⌈latency / period⌉."""
        return self._finish_ticks

    def _InitialState(self, elapsed: float) -> np.ndarray:
        state = np.zeros(_SPEEDS + self._speed_slots)
        state[_ELAPSED] = elapsed
        state[_REFERENCE] = self._initial_reference
        state[_SIGN] = 1.0
        return state

    def SetStartTime(self, context, start_time: float) -> None:
        """Starts the motion (the speed ramp) at ``start_time``, e.g. after a move to the
        start pose; clears a latched finish (and the return to the end point, the noise
        estimate) and puts the reference back at its start."""
        context.SetDiscreteState(self._state_index,
                                 self._InitialState(context.get_time() - start_time))

    def Returning(self, context) -> bool:
        """Whether a previous tick's command said ``at_end``: the reference has stopped
        at the path's end, and from then on the tool is only brought to the end point."""
        return bool(context.get_discrete_state(self._state_index).value()[_RETURNING] > 0.5)

    def MeasurementNoise(self, context) -> float:
        """The standard deviation per axis of the measured position's noise, m, as
        estimated up to the previous tick (0 before three measurements)."""
        return math.sqrt(context.get_discrete_state(self._state_index).value()[_NOISE]
                         / 18.0)

    def SetReference(self, context, sbar: float) -> None:
        """Puts the controller's own path parameter σ at ``sbar`` (e.g. a time-tracking
        reference that starts part-way along the path)."""
        state = context.get_discrete_state(self._state_index).value().copy()
        state[2] = float(sbar)
        context.SetDiscreteState(self._state_index, state)

    def LastAngularVelocity(self, context) -> np.ndarray:
        """ω_WE commanded at the previous tick (zero at the start and after a hold)."""
        return context.get_discrete_state(self._state_index).value()[3:6]

    def TravelSign(self, context) -> float:
        """The travel sign the previous tick chose (ControllerCommand.travel_sign)."""
        return float(context.get_discrete_state(self._state_index).value()[6])

    @property
    def latency_lead(self) -> float:
        """How far ahead of the measurement a command acts, s: latency − period/2 (at
        least 0; the command is held over its tick)."""
        return self._lead

    @property
    def lag_time_constant(self) -> float:
        """The part of the lead that is a first-order lag, s (at most latency_lead)."""
        return self._lag_tau

    def InFlightDistance(self, context) -> float:
        """The distance along the path the commands already sent will still move the
        tool after the measurement in ``context``, m: the speeds commanded
        (ControllerCommand.speed) over the lead's pure delay, each times the time it
        counts, plus what the first-order lag of ``lag_time_constant`` τ still holds of
        the older ones, ∫ v(t − D' − u) exp(−u/τ) du (a lag τ dy/dt = u − y trails its
        input by that much).

        The measured foot point is a latency old: the tool will be this much farther on
        when this tick's command executes. In steady state it is latency_lead·v, the
        tangent's lead. While braking at a it is the speeds actually sent: the current
        one times the lead would be short by a·lead²/2 and more, and take the tool past
        the end point (1.1 mm at 50 mm/s with 60 ms of delay, against 0.02 mm with the
        sum, in a pure-delay model of the loop); a first-order lag counted as a delay
        would be short by a·τ²/2 (1 mm past the end at 50 mm/s with τ = 100 ms)."""
        if not self._speed_slots:
            return 0.0
        state = context.get_discrete_state(self._state_index).value()
        speeds = state[_SPEEDS:].tolist()
        return float(sum(w * v for w, v in zip(self._in_flight_weights, speeds))
                     + state[_LAG_IN_FLIGHT])

    def CalcCommand(self, context, elapsed: float, reference: float) -> ControllerCommand:
        """The law: the command for the inputs in ``context``, ``elapsed`` seconds after
        the motion started, with the controller's own path parameter at ``reference``.
        Subclasses read the inputs through the port accessors."""
        raise NotImplementedError

    def _Command(self, context) -> ControllerCommand:
        return self._command_cache.Eval(context)[0]

    def _CalcCachedCommand(self, context, abstract_value):
        state = context.get_discrete_state(self._state_index).value().tolist()
        if not IsActive(self._active_port, context):
            abstract_value.set_value((ControllerCommand(
                V_WE=np.zeros(6), errors=np.full(len(ERROR_NAMES), math.nan), speed=0.0,
                finished=False, travel_sign=state[_SIGN]), state[_AT_END_TICKS:_FINISH_STOP]))
            return
        elapsed, finished, reference = state[:3]
        if finished > 0.5:
            p_DC = self._p_DC_port.Eval(context)
            abstract_value.set_value((ControllerCommand(
                V_WE=self._StoppingTwist(state[_OMEGA]),
                errors=np.array([0.0, 0.0, float(np.linalg.norm(p_DC)), 0.0, 0.0]),
                speed=0.0, finished=True, travel_sign=state[_SIGN]),
                state[_AT_END_TICKS:_FINISH_STOP]))
            return
        command = self.CalcCommand(context, elapsed, reference)
        self._CheckCommand(command)
        done, finish_state = self._JudgeFinish(context, state, command)
        if done:
            command = ControllerCommand(V_WE=self._StoppingTwist(state[_OMEGA]),
                                        errors=command.errors, speed=0.0, finished=True,
                                        travel_sign=command.travel_sign,
                                        at_end=command.at_end)
        else:
            if command.finished:
                command = dataclasses.replace(command, finished=False)
            if command.at_end:
                # The return starts once the reference has stopped, with the tool at
                # rest wherever the stop left it: a tool still 5 mm from the end point (a
                # 7 mm gear flank at 100 mm/s, started 10 mm beside it) was asked for
                # |β_s|·5 mm = 30 mm/s from rest in one tick, and the diff IK scaled that
                # tick to α 0.61. Its translation ramps at max_acceleration; the return's
                # own law then slows it as it arrives.
                command = _StepLimited(command, _LINEAR, state[_VELOCITY],
                                       self._profile.max_acceleration * self._period)
            if self._max_angular_step < math.inf:
                command = _StepLimited(command, _ANGULAR, state[_OMEGA],
                                       self._max_angular_step)
        abstract_value.set_value((command, finish_state))

    def _CheckCommand(self, command) -> None:
        """A command of CalcCommand's contract (its V_WE 6 long, errors ERROR_NAMES's
        layout): one that is not is named here, with the controller's class, not in
        Drake's SetFromVector of the port it reaches."""
        for name, value, size in (("V_WE", command.V_WE, 6),
                                  ("errors", command.errors, len(ERROR_NAMES))):
            if len(value) != size:
                raise ValueError(f"{type(self).__name__}.CalcCommand returned {name} of "
                                 f"length {len(value)}, the contract needs {size}"
                                 + (f" ({', '.join(ERROR_NAMES)})" if name == "errors"
                                    else " ([ω; v] of E in W)"))

    def _JudgeFinish(self, context, state, command):
        """Whether this tick finishes the run (class docstring, "The finish"), and the
        finish's part of the next state (from _AT_END_TICKS on), on floats."""
        p = self._X_WE_port.EvalAbstract(context).get_value().translation().tolist()
        ticks, returning, history, noise = (state[_AT_END_TICKS], state[_RETURNING],
                                            state[_HISTORY], state[_NOISE])
        total = state[_AT_END_SUM]
        previous, before = state[_P_PREVIOUS], state[_P_BEFORE]
        if history >= 2.0:
            d2 = [p[i] - 2.0 * previous[i] + before[i] for i in range(3)]
            # A growing mean until NOISE_AVERAGING_TIME is filled, then an exponential one.
            weight = max(self._noise_weight, 1.0 / (history - 1.0))
            noise += weight * ((d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2]) - noise)
        sigma2 = noise / 18.0
        tolerance = END_POSITION_TOLERANCE
        done = False
        if command.at_end is None:
            ticks = ticks + 1.0 if command.finished else 0.0
            done = ticks >= self._finish_ticks
        elif command.at_end:
            if command.latch_return:
                returning = 1.0
            path = self._path_port.Eval(context)
            end = path.position(path.duration).tolist()
            offset = [p[0] - end[0], p[1] - end[1], p[2] - end[2]]
            reach = tolerance + 3.0 * math.sqrt(3.0 * sigma2)
            if math.sqrt(offset[0] ** 2 + offset[1] ** 2 + offset[2] ** 2) > reach:
                ticks, total = 0.0, [0.0, 0.0, 0.0]
            else:
                ticks += 1.0
                total = [total[i] + offset[i] for i in range(3)]
                needed = max(float(self._finish_ticks),
                             math.ceil(12.0 * sigma2 / (tolerance * tolerance)))
                if ticks >= needed:
                    mean = math.sqrt(sum((x / ticks) ** 2 for x in total))
                    if mean <= tolerance:
                        done = True
                    else:
                        ticks, total = 0.0, [0.0, 0.0, 0.0]
        else:
            ticks, total = 0.0, [0.0, 0.0, 0.0]
        finish_state = [ticks, *total, returning, *p, *previous,
                        min(history + 1.0, 1e9), noise]
        return done, finish_state

    def _StoppingTwist(self, w_previous) -> np.ndarray:
        """The twist once finished: no translation, and the last ω brought to rest at
        the angular acceleration cap. Zeroing ω at once (the tool still turning as it
        arrives in a bend) asked the joints to stop within one tick; the diff IK then
        had no solution within the acceleration limits, and the twist closest to zero
        that it fell back to swept the tool back along the path at 30 mm/s (the gear
        tooth at 5 mm/s)."""
        V_WE = np.zeros(6)
        w_previous = np.asarray(w_previous, dtype=float)
        norm = float(np.linalg.norm(w_previous))
        if math.isfinite(self._max_angular_step) and norm > self._max_angular_step:
            V_WE[:3] = w_previous * (1.0 - self._max_angular_step / norm)
        return V_WE

    def _Update(self, context, discrete_state):
        if not IsActive(self._active_port, context):
            return
        command, finish_state = self._command_cache.Eval(context)
        state = context.get_discrete_state(self._state_index).value()
        elapsed, latched, reference = state[:3].tolist()
        finished = 1.0 if (command.finished or latched > 0.5) else 0.0
        next_state = np.empty(_SPEEDS + self._speed_slots)
        next_state[_AT_END_TICKS:_FINISH_STOP] = finish_state
        held = (self._hold_port is not None and self._hold_port.HasValue(context)
                and self._hold_port.Eval(context)[0] > 0.5)
        # The speeds in flight, newest first, and the lag's share; a held arm is at rest.
        next_state[_LAG_IN_FLIGHT] = 0.0
        if self._speed_slots:
            next_state[_SPEEDS] = 0.0 if held else float(command.speed)
            next_state[_SPEEDS + 1:] = state[_SPEEDS:-1]
            if self._lag_tau > 0 and not held:
                decay = self._lag_decay
                next_state[_LAG_IN_FLIGHT] = (
                    decay * state[_LAG_IN_FLIGHT] + self._lag_tau * (1.0 - decay)
                    * next_state[_SPEEDS + self._lag_input])
        if held:
            # Held at rest: the next motion starts from rest, at the ramp's start.
            next_state[:_AT_END_TICKS] = [0.0, finished, reference, 0.0, 0.0, 0.0,
                                          command.travel_sign]
            next_state[_VELOCITY] = 0.0
            discrete_state.set_value(self._state_index, next_state)
            return
        next_state[_VELOCITY] = command.V_WE[3:]
        w = command.V_WE[:3].tolist()
        next_state[:_AT_END_TICKS] = [
            elapsed + self._period, finished,
            reference + self._period * command.reference_rate, w[0], w[1], w[2],
            command.travel_sign]
        discrete_state.set_value(self._state_index, next_state)
