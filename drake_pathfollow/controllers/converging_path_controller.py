"""ConvergingPathController: the paper's control law closed around the measured tool."""

import math

import numpy as np

from drake_pathfollow.control import vector3
from drake_pathfollow.control.converging_path import (
    CalcConvergingTangent, ConvergingTangent, ConvergingTangentOnFloats, LimitTilt,
    LimitTiltOnFloats, TangentRateOnFloats)
from drake_pathfollow.control.direction_laws import MakeDirectionLaw
from drake_pathfollow.control.tool_roll import DesiredApproachAxis, RollError
from drake_pathfollow.control.travel import (
    AlignmentRateOnFloats, BaseAzimuthRate, DesiredApproachAxisInPlaneOnFloats,
    DirectionTable, HeadingRate, HeadingTargetOnFloats, PathLine, ReverseSign,
    RotateAbout, RotateAboutOnFloats, SignedAngleAbout, TravelSettings)
from drake_pathfollow.control.unit_vector import ToolAxes
from drake_pathfollow.controllers.path_controller import (  # noqa: F401 (re-exported)
    ERROR_NAMES, ClampedFootPointRate, ControllerCommand, PathController,
    RETURN_LATCH_LATERAL, LateralFromEnd, ReturnToEndVelocity, ToolAtPathEnd)


# The look-ahead of the tool_plane feed-forwards, s of s̄ (at ṡ̄_c = 1, 10 ms of path):
# the approach axis's target and the normal there, differenced.
FEED_FORWARD_STEP = 0.01
# The smallest speed_scale (the plan's speed over the path's) the converging tangent
# takes: a plan speed of zero would leave t = β_s p_DC, no direction on the path.
SPEED_SCALE_MINIMUM = 1e-3


class ConvergingPathController(PathController):
    """Commands the TCP twist that travels the converging path (DESIGN.md §4).

    .. pydrake_system::

        name: ConvergingPathController
        input_ports:
        - desired_path
        - X_WE_measured
        - sbar_c
        - p_DC_W
        - hold (optional)
        output_ports:
        - V_WE_desired
        - errors
        - speed_command
        - finished

    How the tool travels is ``travel`` (a TravelSettings; None: tool_axis, the paper's
    model; see drake_pathfollow.control.travel).

    **tool_plane**: the translation is speed · the converging tangent's direction, as it
    will be when the command executes (the path's tangent taken where the foot point
    will be then, s̄_c + (latency − period/2)·ṡ̄_c: the twist is held over its tick): its part within the tool's X_E–Y_E plane is the paper's "linear
    combination of X_e and Y_e", its part along the approach axis (the lean of t out of
    the surface, capped at ``max_tilt``) closes a height error, which the paper's model
    does by pitching the tool. The approach axis is turned onto the lead/tilt target
    b_d(s̄_c) (DesiredApproachAxisInPlane) by the smallest rotation, k_roll·angle, plus
    the feed-forward b_d × ḃ_d as the foot point moves; about it the heading policy
    turns the tool: not at all (hold), or onto the tangent's direction within the plane
    (follow) or the path's line, either sign (reverse; PathLine), at k_heading·error plus
    the target's own turn rate, rate- and acceleration-limited (HeadingRate). Of ω only
    the approach axis's swing (the part off b) is capped at ``max_angular_speed``: the
    turn about b is the heading policy's own, and the speed plan leaves it to the joints
    (planning.plan_run.FreeSpinAxis). With hold
    and a ``heading_table`` (the planner's: the heading the arm gives the tool along the
    path with joint 6 still, RunPlan.heading_table) the heading is steered onto it the
    same way, so the wrist does not spin; without one it is kept in the arm's frame
    (turned with the tool's way round Z_W). errors: e1, e2 NaN (no angles),
    cross-track, roll_error = the approach axis's angle from b_d, direction_error = the
    heading's signed angle from its target (NaN with hold without a table).

    **tool_axis**: the tool travels along a fixed axis of its own frame, ``travel_axis_E``, at the
    profiled speed (a ramp from rest, v on the path, a jerk-limited stop at the end): the
    translation is speed · a_W with a_W the *measured* travel axis (the paper's kinematic
    model, eq. 12). The direction law turns a_W onto the converging-path tangent
    t = P̄'(s̄_c) + β_s p_DC with a feed-forward from ṫ; the roll about a_W keeps the
    approach axis ``approach_axis_E`` against the surface normal, with its own
    feed-forward from the normal's rate along the path. The angular velocity is capped at
    ``max_angular_speed`` (scaled, so its axis is kept), and the speed at
    ``speed_limit(s̄_c)`` when one is given (a turn too tight for the wrist at v).
    With ``max_tilt`` < π/2 the lean of the converging tangent out of the surface (towards
    the normal, as from a start above the surface) is capped there (LimitTilt, beyond the
    paper); the approach within the surface is the paper's.
    With a ``latency`` (the time from measurement to execution: the station's lag plus
    the transport cycle), the translation follows the travel axis as it will be when the
    command is executed, a(t) + latency·ω × a, not as it was measured (beyond the paper,
    whose kinematic model has no lag).

    The speed is the profile's (a ramp from rest, v, the stop) and at most the speed
    plan's ``speed_limit``, both taken where the foot point will be when the command
    executes: the measured one, a latency old, plus what the commands in flight will
    still travel (PathController.InFlightDistance: latency_lead·v in steady state, the
    same lead as the tangent's; with ``lag_time_constant`` the station's first-order lag
    counted as one). Taken at the measured foot point, the plan's drops and the stop
    acted a latency late (beyond the paper, whose model has no lag).

    While the projection is held at a path end (the tool before the start, as from a
    start beside or behind it, or past the end) the foot point does not move: ṡ̄_c = 0
    in everything fed forward (ṫ = β_s ṗ, the normal's rate, the roll's look-ahead;
    ClampedFootPointRate), not the interior formula's rate.

    Once the foot point (where the commands in flight take it) reaches the path end
    and the speed profile has come to rest, a
    tool that stopped beside the end point or past it is brought there along the
    converging path with the path at rest at its end (ReturnToEndVelocity at |β_s|:
    straight at the end point, without turning the tool, ω brought to rest; from the
    tool at rest, its speed ramped at max_acceleration: PathController), and stays
    in that return (PathController.Returning). Once the measured tool has settled within
    END_POSITION_TOLERANCE of the end point (half the metrics' own) for the ``latency``
    (and, with measurement noise, on average over enough ticks: PathController, "The
    finish"), the controller latches ``finished`` and commands zero from then on (its ω
    brought to rest at ``max_angular_acceleration``). On a closed path the end point is
    the start point: only the foot point's arrival at s̄ = duration, after the whole
    loop, finishes it.
    With ``ramp_after_hold`` (see PathController) a hold of the arm puts the speed ramp
    back at its start (beyond the paper).
    """

    def __init__(self, *, beta_s: float, k1: float, k2: float, k_roll: float,
                 speed: float, max_acceleration: float, max_jerk: float,
                 direction_law: str = "sphere", travel_axis_E=(0.0, 1.0, 0.0),
                 approach_axis_E=(0.0, 0.0, 1.0), max_angular_speed: float = 1.5,
                 speed_limit=None, latency: float = 0.0, period: float = 0.004,
                 offset: float = 0.0, start_time: float = 0.0,
                 max_angular_acceleration: float = math.inf,
                 max_tilt: float = math.pi / 2, ramp_after_hold: bool = False,
                 travel: TravelSettings | None = None, heading_table=None,
                 lag_time_constant: float = 0.0):
        super().__init__(speed=speed, max_acceleration=max_acceleration,
                         max_jerk=max_jerk, period=period, offset=offset,
                         start_time=start_time,
                         max_angular_acceleration=max_angular_acceleration,
                         ramp_after_hold=ramp_after_hold, latency=latency,
                         lag_time_constant=lag_time_constant)
        if not beta_s < 0:
            raise ValueError(f"ConvergingPathController: beta_s must be < 0, got {beta_s}")
        if not k_roll > 0:
            raise ValueError(f"ConvergingPathController: k_roll must be > 0, got {k_roll}")
        if not max_angular_speed > 0:
            raise ValueError("ConvergingPathController: max_angular_speed must be > 0, got "
                             f"{max_angular_speed}")
        self._max_angular_speed = max_angular_speed
        # Optional v_max(s̄) (e.g. CurvatureSpeedLimit): the speed never exceeds it.
        self._speed_limit = speed_limit
        if not (np.isfinite(latency) and latency >= 0):
            raise ValueError(f"ConvergingPathController: latency must be >= 0, got {latency}")
        self._latency = latency
        self._a_E, self._b_E = ToolAxes(travel_axis_E, approach_axis_E,
                                        "ConvergingPathController")
        self._a_E_floats = tuple(self._a_E.tolist())
        self._b_E_floats = tuple(self._b_E.tolist())
        if not 0 < max_tilt <= math.pi / 2:
            raise ValueError(
                f"ConvergingPathController: max_tilt must be in (0, π/2], got {max_tilt}")
        # π/2: no cap (the paper's converging path).
        self._max_tilt = max_tilt if max_tilt < math.pi / 2 else None
        self._beta_s = beta_s
        self._k_roll = k_roll
        self._law = MakeDirectionLaw(direction_law, k1, k2)
        self._travel = travel if travel is not None else TravelSettings(mode="tool_axis")
        # reverse: the path's line, tabulated once per path seen (the path is an input).
        self._path_lines = {}
        # hold: the heading the arm gives the tool with joint 6 still (RunPlan).
        self._heading_table = (None if heading_table is None
                               else DirectionTable(*heading_table))

    def CalcTangent(self, path, sbar_c: float, p_DC, p_dot, frame=None,
                    speed_scale: float = 1.0):
        """The tangent the travel axis is steered onto and its rate, for the tool at p_DC
        from its foot point s̄_c and moving at ṗ: the converging tangent (tilt-capped
        with ``max_tilt``), with ṫ and ṡ̄_c taken with the foot point held while the
        projection is clamped at a path end (ClampedFootPointRate). ``frame`` is
        path.PointFrame(s̄_c) when the caller has it; ``speed_scale`` the plan's speed
        over the path's there (CalcConvergingTangent's k).

        Returns:
            (ConvergingTangent, the surface normal at s̄_c (3,)).
        """
        p_DC = np.asarray(p_DC, dtype=float)
        p_dot = np.asarray(p_dot, dtype=float)
        _, dP, ddP, normal = path.PointFrame(sbar_c) if frame is None else frame
        tangent = CalcConvergingTangent(p_DC, dP, ddP, p_dot, self._beta_s, speed_scale)
        sbar_c_dot = ClampedFootPointRate(path, sbar_c, p_DC, tangent.sbar_c_dot)
        if sbar_c_dot != tangent.sbar_c_dot:
            tangent = ConvergingTangent(
                t=tangent.t,
                t_dot=np.array(TangentRateOnFloats(
                    vector3.Floats(p_dot), vector3.Floats(dP), vector3.Floats(ddP),
                    self._beta_s, sbar_c_dot, speed_scale)),
                sbar_c_dot=sbar_c_dot)
        if self._max_tilt is not None:
            # The normal's rate as the foot point moves, by a difference over a short
            # stretch of s̄ (backwards at the very end).
            step = 0.01 if sbar_c + 0.01 <= path.duration else -0.01
            normal_rate = ((path.PointFrame(sbar_c + step)[3] - normal) / step
                           * tangent.sbar_c_dot)
            tangent = LimitTilt(tangent, p_DC, dP, ddP, p_dot, self._beta_s, normal,
                                normal_rate, self._max_tilt, speed_scale)
        return tangent, normal

    def CalcCommand(self, context, elapsed: float, reference: float) -> ControllerCommand:
        # The pose by reference (Eval would copy it).
        X_WE = self._X_WE_port.EvalAbstract(context).get_value()
        R_WE = X_WE.rotation().matrix()
        p_DC = self._p_DC_port.Eval(context)
        path = self._path_port.Eval(context)
        sbar_c = float(self._sbar_port.Eval(context)[0])

        # The speed plan's drops and the stop are taken where the foot point will be
        # when this command executes, the measured one plus what the commands in flight
        # still travel: at the measured one, a latency old, the tool entered every drop
        # at the speed before it and stopped latency·v past the end point (60 ms of lag:
        # a 3 mm raster's U-turns at 98 mm/s where the plan says 62, 2.6 mm past the end
        # of a 20 mm circle at 50 mm/s). The tool then meets the limit's deceleration
        # along s as planned, not braking a latency late.
        ahead = self.InFlightDistance(context)
        remaining = max(path.duration - sbar_c, 0.0) * path.speed
        remaining_then = max(remaining - ahead, 0.0)
        speed = self.speed_profile(elapsed, remaining_then)
        # The converging path is the path's as the plan runs it (CalcConvergingTangent's
        # speed_scale): where the plan lowers the speed below v (a bend, a joint's limit,
        # a speed asked beyond what the arm gives anywhere) the tool still leans onto the
        # path at the rate β_s sets. The ramps from rest and to the stop scale the whole
        # tangent, as the paper's speed does.
        speed_scale = 1.0
        if self._speed_limit is not None:
            planned = self._speed_limit(min(sbar_c + ahead / path.speed, path.duration))
            speed = min(speed, planned)
            speed_scale = min(max(planned / path.speed, SPEED_SCALE_MINIMUM), 1.0)
        if self._travel.mode == "tool_plane":
            # On floats: this is the tick's own maths (control.vector3 says why).
            R = R_WE.tolist()
            profile = self.speed_profile
            command = self._ToolPlaneCommand(
                context, path, sbar_c, tuple(X_WE.translation().tolist()),
                tuple(p_DC.tolist()), vector3.Rotate(R, self._a_E_floats),
                vector3.Rotate(R, self._b_E_floats), speed, speed_scale,
                min(profile.ramp_in(elapsed) / profile.speed, 1.0))
        else:
            command = self._ToolAxisCommand(path, sbar_c, p_DC, R_WE @ self._a_E,
                                            R_WE @ self._b_E, speed, speed_scale)
        returning = self.Returning(context)
        if (remaining_then <= 1e-9 and speed == 0.0) or returning:
            # The reference has stopped at the end. A tool still away from the end point
            # goes there straight: steering the travel axis onto β_s p_DC would turn the
            # tool round for one past the end. It goes on correcting until PathController
            # judges it settled there (at_end): the measurement is a latency old. And
            # it stays in this return: a tool the lag carried past the end and whose
            # foot point is back before it is brought to the end point, not sent along
            # the path again at the stopping profile's speed (steep near the end,
            # v ∝ r^(2/3), and with measurement noise every sample before the end's
            # normal plane asked for it).
            # The return starts from where the commands in flight will have taken the
            # tool along the path: from the measured tool, short of the end by them, it
            # pushed on towards the end and the lag carried the tool past it (1 mm at
            # 50 mm/s with 100 ms of delay).
            p_WE = X_WE.translation()
            p_then = p_WE
            if ahead > 0.0:
                p_then = p_WE + (path.position(min(sbar_c + ahead / path.speed,
                                                   path.duration))
                                 - path.position(sbar_c))
            V_WE = np.zeros(6)
            V_WE[3:] = ReturnToEndVelocity(path, p_then, abs(self._beta_s))
            return ControllerCommand(
                V_WE=V_WE, errors=command.errors, speed=0.0,
                finished=ToolAtPathEnd(path, p_WE), travel_sign=command.travel_sign,
                at_end=True, latch_return=(
                    returning or LateralFromEnd(path, p_WE) <= RETURN_LATCH_LATERAL))
        return command

    def _ToolAxisCommand(self, path, sbar_c, p_DC, a_W, b_W, speed,
                         speed_scale: float = 1.0) -> ControllerCommand:
        """eq. 12: translation along the travel axis, the direction law turning it."""
        # The tool moves along its travel axis (eq. 12): that is ṗ for the feed-forward.
        tangent, normal = self.CalcTangent(path, sbar_c, p_DC, speed * a_W,
                                           speed_scale=speed_scale)
        direction = self._law(a_W, tangent.t, tangent.t_dot)

        b_desired = self._TiltedApproachAxis(a_W, normal)
        roll_error = RollError(a_W, b_W, b_desired)
        # Feed-forward of the roll: how fast the desired approach axis turns about a_W
        # as the foot point advances, by a difference over a short stretch of s̄.
        h = 0.01
        sbar_ahead = min(sbar_c + h * tangent.sbar_c_dot, path.duration)
        b_ahead = self._TiltedApproachAxis(a_W, path.PointFrame(sbar_ahead)[3])
        roll_rate = RollError(a_W, b_desired, b_ahead) / h + self._k_roll * roll_error

        w_WE = direction.w_WE + roll_rate * a_W
        # Large errors (a start far off the path's direction) would ask more turn rate
        # than the wrist can give; scaling keeps the axis of rotation.
        w_norm = float(np.linalg.norm(w_WE))
        if w_norm > self._max_angular_speed:
            w_WE *= self._max_angular_speed / w_norm
        # The twist is executed `latency` after the measurement, when the travel axis has
        # turned on by about ω·latency: translating along the measured axis would push
        # the tool to the outside of every turn by v²κ·latency/|β_s| in steady state.
        a_ahead = a_W + self._latency * np.cross(w_WE, a_W)
        v_WE = speed * a_ahead / np.linalg.norm(a_ahead)
        errors = np.array([direction.errors[0], direction.errors[1],
                           float(np.linalg.norm(p_DC)), roll_error, direction.angle_error])
        return ControllerCommand(V_WE=np.concatenate([w_WE, v_WE]), errors=errors,
                                 speed=speed, finished=False)

    def _TangentOnFloats(self, path, sbar_c: float, p_DC, p_dot, dP, ddP, normal,
                         speed_scale: float = 1.0):
        """CalcTangent on 3-tuples of floats (the tool_plane tick): (t, ṫ, ṡ̄_c, the
        look-ahead s̄ = s̄_c + h·ṡ̄_c and PointFrameFloats there, h = FEED_FORWARD_STEP).

        The normal's rate for the tilt cap is the difference to the look-ahead point,
        the same difference the approach axis's feed-forward takes (CalcTangent takes
        its own over 0.01 s of s̄: the same to first order, one path evaluation more)."""
        beta_s = self._beta_s
        t, t_dot, sbar_c_dot = ConvergingTangentOnFloats(p_DC, dP, ddP, p_dot, beta_s,
                                                         speed_scale)
        clamped = ClampedFootPointRate(path, sbar_c, p_DC, sbar_c_dot)
        if clamped != sbar_c_dot:
            sbar_c_dot = clamped
            t_dot = TangentRateOnFloats(p_dot, dP, ddP, beta_s, sbar_c_dot, speed_scale)
        h = FEED_FORWARD_STEP
        sbar_ahead = min(sbar_c + h * sbar_c_dot, path.duration)
        frame_ahead = path.PointFrameFloats(sbar_ahead)
        if self._max_tilt is not None:
            normal_rate = vector3.Divide(vector3.Sub(frame_ahead[3], normal), h)
            limited = LimitTiltOnFloats(t, t_dot, sbar_c_dot, p_DC, dP, ddP, p_dot,
                                        beta_s, normal, normal_rate, self._max_tilt,
                                        speed_scale)
            if limited is not None:
                t, t_dot = limited
        return t, t_dot, sbar_c_dot, sbar_ahead, frame_ahead

    def _ToolPlaneCommand(self, context, path, sbar_c, p_WE, p_DC, a_W, b_W,
                          speed, speed_scale: float = 1.0,
                          ramp_in: float = 1.0) -> ControllerCommand:
        """Translation along the converging tangent, the approach axis on the surface
        normal, the heading by its policy (class docstring). Every 3-vector is a tuple
        of floats (control.vector3). ``ramp_in``: the speed ramp from rest's fraction of
        v (0 at the start and after a hold, then 1)."""
        Add, AddScaled, Cross, Dot, Norm = (vector3.Add, vector3.AddScaled, vector3.Cross,
                                            vector3.Dot, vector3.Norm)
        travel = self._travel
        _, dP, ddP, normal = path.PointFrameFloats(sbar_c)
        # ṗ for the feed-forward: the tool moves along the (uncapped) converging tangent.
        t0 = AddScaled(vector3.Scale(speed_scale, dP), self._beta_s, p_DC)
        p_dot = vector3.Scale(speed / Norm(t0), t0)
        t, t_dot, sbar_c_dot, sbar_ahead, frame_ahead = self._TangentOnFloats(
            path, sbar_c, p_DC, p_dot, dP, ddP, normal, speed_scale)
        # The command is executed `latency` after the measurement, when the foot point
        # has moved on to s̄_c + latency·ṡ̄_c: the path's own tangent there, not the
        # measured one (a tool translating along the measured tangent is pushed to the
        # outside of every bend by the lag, and a constant-rate extrapolation misses
        # where the bend begins and ends).
        # The twist is held over the tick it is sent in, so on average it acts half a
        # tick before the latency's end (which counts the whole cycle): on a 20 mm
        # circle at 50 mm/s the lead of latency − period/2 leaves 0.003 mm, the whole
        # latency 0.060 mm (test_travel_modes).
        lead = self._latency - 0.5 * self.period
        if lead > 0:
            sbar_then = min(max(sbar_c + lead * sbar_c_dot, 0.0), path.duration)
            t = AddScaled(t, speed_scale, vector3.Sub(path.PointFrameFloats(sbar_then)[1],
                                                      dP))
        t_norm2 = Dot(t, t)
        direction = vector3.Divide(t, math.sqrt(t_norm2))
        # The tangent's own turn rate, ω_t = t × ṫ / |t|² (the follow policy's
        # feed-forward).
        w_t = vector3.Divide(Cross(t, t_dot), t_norm2)
        w_t_norm = Norm(w_t)
        v_WE = vector3.Scale(speed, direction)

        # The approach axis onto its target, with the target's rate fed forward.
        b_desired = DesiredApproachAxisInPlaneOnFloats(dP, normal, travel.lead_angle,
                                                       travel.tilt_angle)
        h = FEED_FORWARD_STEP
        _, dP_ahead, _, normal_ahead = frame_ahead
        b_ahead = DesiredApproachAxisInPlaneOnFloats(dP_ahead, normal_ahead,
                                                     travel.lead_angle, travel.tilt_angle)
        w_WE = Add(Cross(b_desired, vector3.Divide(vector3.Sub(b_ahead, b_desired), h)),
                   AlignmentRateOnFloats(b_W, b_desired, self._k_roll))
        c = Cross(b_W, b_desired)
        approach_error = math.atan2(Norm(c), Dot(b_W, b_desired))

        sign = self.TravelSign(context)
        heading_error = math.nan
        if travel.heading == "hold" and self._heading_table is None:
            # No plan of the wrist: the heading is kept in the arm's frame: as the tool
            # goes round the base axis (Z_W) at φ̇, the tool turns with it by φ̇ (Z_W·b)
            # about b, so the wrist does not undo the base joint's turn.
            w_WE = AddScaled(w_WE, BaseAzimuthRate(p_WE, v_WE) * b_W[2] - Dot(w_WE, b_W),
                             b_W)
        else:
            if travel.heading == "hold":
                target_now = HeadingTargetOnFloats(self._heading_table.OnFloats(sbar_c),
                                                   b_W)
                target_ahead = HeadingTargetOnFloats(
                    self._heading_table.OnFloats(sbar_ahead), b_W)
            elif travel.heading == "reverse":
                line = self._path_lines.get(id(path))
                if line is None or line[0] is not path:
                    line = (path, PathLine(path, travel.reverse_window))
                    self._path_lines = {id(path): line}
                target_now = HeadingTargetOnFloats(line[1].OnFloats(sbar_c), b_W)
                target_ahead = HeadingTargetOnFloats(line[1].OnFloats(sbar_ahead), b_W)
            else:
                target_now = HeadingTargetOnFloats(direction, b_W)
                target_ahead = (None if target_now is None else HeadingTargetOnFloats(
                    RotateAboutOnFloats(vector3.Divide(w_t, w_t_norm), direction,
                                        w_t_norm * h) if w_t_norm > 0 else direction,
                    b_W))
            if target_now is not None:
                if travel.heading == "reverse":
                    sign = ReverseSign(a_W, target_now, sign, travel.reverse_hysteresis)
                heading_error = SignedAngleAbout(b_W, a_W, vector3.Scale(sign, target_now))
                feedforward = (SignedAngleAbout(b_W, target_now, target_ahead) / h
                               if target_ahead is not None else 0.0)
                if travel.heading == "hold":
                    # The plan's heading is the arm's own with joint 6 still: fed
                    # forward whole (the turn of the arm's other joints carries it);
                    # only the correction is rate-limited, the limit ramped in as the
                    # speed is from rest (``ramp_in``): a start's heading error stepped
                    # joint 6 to 3.9 deg/s in one cycle (974 deg/s², an independent
                    # robot side) while the speed ramped from 0.
                    limit = travel.max_heading_rate * ramp_in
                    rate = feedforward + min(max(travel.heading_gain * heading_error,
                                                 -limit), limit)
                else:
                    previous = Dot(self.LastAngularVelocity(context).tolist(), b_W)
                    rate = HeadingRate(heading_error, feedforward, previous, travel,
                                       self.period)
                w_WE = AddScaled(w_WE, rate - Dot(w_WE, b_W), b_W)
        # The cap is on the approach axis's swing, the part of ω off b: the turn about b
        # is the heading law's, rate-limited there (max_heading_rate) or the plan's own
        # (hold), and the speed plan leaves it to the joints (planning.FreeSpinAxis).
        spin = Dot(w_WE, b_W)
        swing = AddScaled(w_WE, -spin, b_W)
        swing_norm = Norm(swing)
        if swing_norm > self._max_angular_speed:
            w_WE = AddScaled(vector3.Scale(self._max_angular_speed / swing_norm, swing),
                             spin, b_W)
        errors = np.array([math.nan, math.nan, Norm(p_DC), approach_error, heading_error])
        return ControllerCommand(V_WE=np.array(w_WE + v_WE), errors=errors,
                                 speed=speed, finished=False, travel_sign=sign)

    def _TiltedApproachAxis(self, a_W, normal) -> np.ndarray:
        """tool_axis: −n made perpendicular to the travel axis, turned about it by the
        tilt angle."""
        b = DesiredApproachAxis(a_W, normal)
        tilt = self._travel.tilt_angle
        return b if tilt == 0.0 else RotateAbout(a_W, b, tilt)
