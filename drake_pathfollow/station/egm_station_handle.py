"""``EgmStationHandle``: a run on the real ABB controller over EGM. The robot's messages
drive the loop (EgmDrivenLoop); the station starts where the arm stands, a run that ends
failed or with its command still moving brings the arm to rest before the connection
closes, and the loop's counts become the run's ``egm_*`` metrics."""

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RotationMatrix

from drake_pathfollow.egm.driven_loop import (
    DescribeMalformedDrops, EgmDrivenLoop, GarbageCollectorPaused, RunAborted,
    RunInterrupted, SetRealtimePriority)
from drake_pathfollow.egm.supervisor import (
    START_PLANNED_TOLERANCE, SupervisorReason, SupervisorState)
from drake_pathfollow.station.egm_station import SetEgmStationInitialPositions
from drake_pathfollow.models import RobotLimits
from drake_pathfollow.scenario import EgmStation
from drake_pathfollow.station.egm_settings import (
    DrivenLoopSettingsFromScenario, OpenEgmTransport)
from drake_pathfollow.station.station_handle import RobotNotReady, StationHandle

# How far the robot's own TCP pose (feedBack.cartesian) may be from the model's before the
# run says so: m (a tool measured to a millimetre or two), rad (1 deg).
CARTESIAN_POSITION_TOLERANCE = 0.005
CARTESIAN_ANGLE_TOLERANCE = np.radians(1.0)

# Robot cycles a failed run may take to bring the arm to rest (8 s; a stop takes a few
# dozen).
MAX_STOP_CYCLES = 2000
# The arm is at rest when no joint's reading drifts more than REST_SPREAD (rad) over
# REST_WINDOW (s) of the robot's messages (its least-squares line's rise). Not its
# speed: EGM feedback carries none, and the one-cycle difference of readings with 1e-3 deg of encoder noise reads as up to
# 8.7e-3 rad/s. Such noise spreads at most 2e-3 deg (3.5e-5 rad), a third of
# REST_SPREAD; an arm ending a path moves far more (a 10 mm/s helix on the IRB 120:
# 9e-4 rad in the 0.1 s before the controller finished, still 2e-4 rad 50 ms after, the
# robot's lag). The simulated arm keeps its speed test (StationHandle.AtRest).
REST_WINDOW = 0.1
REST_SPREAD = 1e-4
# Readings in coarse steps (a controller reporting 0.01 deg, 1.7e-4 rad) flip between two
# of them at rest: a joint's spread may exceed REST_SPREAD by the smallest change its
# reading made in the window (its resolution, as far as the window shows it), up to
# REST_RESOLUTION_MAX. Else an arm at rest whose last digit flips never ends the run
# (an independent robot side at 0.01 deg: held 10 s, to the time limit). A moving
# arm's readings change every message: their spread grows past one step of them.
REST_RESOLUTION_MAX = 1e-3
# ... and it may ring about where it stands by this much, rad: a servo hunting at
# standstill (an independent robot side's ±0.005 deg, 8.7e-5 rad, at 23 Hz spread its
# readings 1.7e-4 rad, more than REST_SPREAD, and a completed path sat 11 s at its end,
# then "NOT completed"). Twice that, 0.011 deg (0.12 mm at 0.6 m from the axis): readings
# noisier still (±3 REST_SPREAD) are of no arm at rest. What drifts is judged by
# REST_SPREAD.
REST_RINGING = 2e-4
# Share of the ticks whose robot cycles passed without a message (the robot's own long
# cycles) above which the run says so: a watchdog of a cycle and a half held on any
# jitter. (A robot cycle other than egm_period no longer counts there: the loop learns
# the robot's cycle, and a wrong \SampleRate is refused before anything moves.)
ROBOT_LATE_SHARE = 0.01


def RobotLateWarning(metrics: dict) -> str:
    """The warning on robot-late cycles (its header.tm stepped more than a cycle where its
    seqno stepped one) when they are more than ROBOT_LATE_SHARE of the ticks, else "":
    when the robot's cycle is known not to be egm_period (egm_robot_cycle_note: 4.032
    ms against 4, QA8) they are the count in egm_period cycles running ahead, not the
    controller's own cycles running long."""
    late = metrics.get("egm_robot_late_cycles") or 0
    ticks = metrics.get("egm_ticks") or 0
    if not late > ROBOT_LATE_SHARE * max(ticks, 1):
        return ""
    if metrics.get("egm_robot_cycle_note"):
        return (f"warning: {late} robot cycles passed without a message from the robot "
                f"in {ticks} ticks, counted in egm_period cycles while the controller's "
                "own cycle differs from it (the next line), not its cycles running long")
    # Its header.tm stepped two cycles and more where its seqno stepped one: the robot
    # sent nothing for a cycle. Lost datagrams and a late PC are counted apart
    # (egm_lost_cycles, egm_late_cycles): they do not change tm.
    return (f"warning: {late} robot cycles passed without a message from the robot "
            f"in {ticks} ticks (its header.tm stepped more than a cycle, its seqno "
            "one): the controller's own cycles ran long (its load; for "
            "fake-controller, the load of the machine it runs on); lost datagrams "
            "and a late PC are counted apart (egm_lost_cycles, egm_late_cycles)")


# The share of answers sent a robot cycle or more after their message past which the
# run warns: a controller then runs that often on the correction before, and its motion
# is choppier (EGM.md).
SLOW_ANSWER_SHARE = 0.01


def SlowAnswersWarning(metrics: dict) -> str:
    """The warning on answers sent a robot cycle or more after the message they answer
    (egm_answers_after_cycle) when more than SLOW_ANSWER_SHARE of them, else ""."""
    slow = metrics.get("egm_answers_after_cycle") or 0
    ticks = metrics.get("egm_ticks") or 0
    if not slow > SLOW_ANSWER_SHARE * max(ticks, 1):
        return ""
    p99 = metrics.get("egm_response_p99_s")
    p99_text = f"; answer time p99 {1e3 * p99:.2f} ms" if p99 is not None else ""
    return (f"warning: {slow} of {ticks} answers ({100 * slow / ticks:.1f} %) went out a "
            f"robot cycle or more after the message they answer (egm_answers_after_cycle"
            f"{p99_text}): the controller ran those cycles on the correction before. The "
            "PC is too busy for its cycle: station.realtime_priority, fewer processes "
            "beside the run, or a core of its own")


class EgmStationHandle(StationHandle):
    """The EGM station ``diagram`` of ``config``; ``limits`` are the arm's. A first
    reading beyond them but within the feedback margin is refused before anything is
    answered (Connect); one beyond the margin, or not finite, is left to the supervisor,
    which refuses it on the first tick, naming the joint."""

    def __init__(self, diagram, config: EgmStation, limits: RobotLimits):
        super().__init__(diagram)
        self._config = config
        self._limits = limits
        self._transport = None
        self._loop = None
        self._not_at_rest = None

    def SetInitialPositions(self, root_context, q) -> None:
        SetEgmStationInitialPositions(self.diagram, root_context, q)

    def Prepare(self, simulator, *, initial_positions, realtime, transport, say):
        # The socket is open before anything else, so the robot's first message finds it;
        # ``transport``: one opened already (e.g. on port 0 by a test).
        self._transport = (transport if transport is not None
                           else OpenEgmTransport(self._config))
        if self._config.realtime_priority:
            say(SetRealtimePriority())

    def Connect(self, simulator, *, connect_timeout, stop_requested, say):
        self._loop = EgmDrivenLoop(simulator, self.diagram, self._transport,
                                   DrivenLoopSettingsFromScenario(self._config),
                                   stop_requested=stop_requested, say=say)
        host, port = self._transport.local_address()
        say(f"waiting for the robot's EGM messages on {host}:{port}")
        try:
            status = self._loop.WaitForFirstMessage(connect_timeout)
        except TimeoutError as e:
            raise RobotNotReady(str(e)) from None
        q = status.position
        margin = self._config.feedback_limit_margin
        lower, upper = self._limits.position_lower, self._limits.position_upper
        plausible = (np.all(np.isfinite(q)) and np.all(q >= lower - margin)
                     and np.all(q <= upper + margin))
        if not plausible:
            return self._loop, None
        beyond = np.flatnonzero((q < lower) | (q > upper))
        if beyond.size:
            # Its first command, clipped into the limits, would step there at zero
            # speed within a cycle (QA: 1.5 deg in 4 ms, where 70 deg/s allows 0.28),
            # and the move planned from the reading could never start from it.
            i = int(beyond[0])
            limit = lower[i] if q[i] < lower[i] else upper[i]
            raise RobotNotReady(
                f"joint {i + 1} reads {np.rad2deg(q[i]):.3f} deg, beyond the model's limit "
                f"{np.rad2deg(limit):.3f} deg: jog it inside, or check the model's limits "
                "against the controller's (nothing was sent to the robot)")
        disagreement = StartDisagreement(q, self._loop.FirstPlanned())
        if disagreement is not None:
            raise RobotNotReady(disagreement)
        pose = self._CartesianDisagreement(status)
        if pose is not None:
            say(pose)
        self.SetInitialPositions(simulator.get_mutable_context(), q)
        return self._loop, q

    def SetWaitingForRobot(self, root_context, waiting: bool) -> None:
        if self._loop is not None:
            self._loop.SetWaitingForRobot(waiting)

    def _CartesianDisagreement(self, status) -> str | None:
        """The warning when the first message's own TCP pose (feedBack.cartesian) is
        more than CARTESIAN_POSITION_TOLERANCE or CARTESIAN_ANGLE_TOLERANCE from the
        model's (FK of its joints on the scenario's robot and tool), else None (also
        without a pose). The PC commands joints: the path is followed with the model's
        TCP, and a controller whose \\Tool or \\WObj is another has a TCP elsewhere
        (an independent robot side: a pose 1.2 m off, the whole run, not a word)."""
        if status.p_WE is None or status.quaternion_WE is None:
            return None
        quaternion = np.asarray(status.quaternion_WE, dtype=float)
        if not (np.all(np.isfinite(quaternion)) and np.linalg.norm(quaternion) > 0.5
                and np.all(np.isfinite(status.p_WE))):
            return None
        tcp = self.diagram.GetSubsystemByName("tcp_pose")
        context = tcp.CreateDefaultContext()
        tcp.GetInputPort("position").FixValue(context, status.position)
        X_WE = tcp.GetOutputPort("X_WE").Eval(context)
        distance = float(np.linalg.norm(X_WE.translation() - status.p_WE))
        R_reported = RotationMatrix(Quaternion(quaternion / np.linalg.norm(quaternion)))
        angle = float(X_WE.rotation().inverse().multiply(R_reported).ToAngleAxis().angle())
        if distance <= CARTESIAN_POSITION_TOLERANCE and angle <= CARTESIAN_ANGLE_TOLERANCE:
            return None
        return (f"warning: the robot's own TCP pose (feedBack.cartesian) is "
                f"{distance * 1e3:.1f} mm and {np.degrees(angle):.1f} deg from the model's "
                "(the forward kinematics of its joints with the scenario's robot and "
                "tool): the controller's \\Tool or \\WObj is not the model's "
                "(docs/real_cell.md). The PC commands joints, so the path is followed with "
                "the model's TCP: check the tool's definition on both sides")

    def Running(self):
        return GarbageCollectorPaused()

    def CheckRobotPeriod(self, root_context) -> bool:
        """Whether the robot's cycle has been measured (EgmDrivenLoop.RobotPeriod: the
        first messages, answered at rest); RobotNotReady naming both periods and what
        to set when it is not ``egm_period``."""
        problem = self._loop.CheckRobotPeriod()
        if problem:
            raise RobotNotReady(problem + " (nothing has moved)")
        return problem is not None

    def AtRest(self, root_context) -> bool:
        """Watches the readings of the robot's next messages for ``REST_WINDOW`` s (the
        loop advances that long): at rest when no joint drifts over them (its
        least-squares line's rise over the window within ``REST_SPREAD`` plus the
        readings' resolution, REST_RESOLUTION_MAX), none rings about its line by more
        than ``REST_RINGING``, and the supervisor neither held nor stopped the arm
        meanwhile (a silence repeats the last reading). What a judgement that failed
        saw is kept for :meth:`DescribeNotAtRest`."""
        context = self.diagram.GetMyContextFromRoot(root_context)
        position = self.diagram.GetOutputPort("position_measured")
        state = self.diagram.GetOutputPort("supervisor_state")
        end = root_context.get_time() + REST_WINDOW
        times, readings = [], []
        low = high = None
        while True:
            if state.Eval(context)[0] != SupervisorState.kOk:
                self._not_at_rest = "the station held or stopped the arm"
                return False
            q = position.Eval(context).copy()
            readings.append(q)
            times.append(root_context.get_time())
            low = q.copy() if low is None else np.minimum(low, q, out=low)
            high = q.copy() if high is None else np.maximum(high, q, out=high)
            spread = high - low
            if np.any(spread > 2 * REST_RINGING + REST_SPREAD):
                # Beyond any ringing (or drift) at rest already: no need to watch on.
                i = int(np.argmax(spread))
                self._not_at_rest = (
                    f"joint {i + 1}'s readings spread {spread[i]:.2e} rad within "
                    f"{times[-1] - times[0]:.3g} s, more than an arm at rest rings "
                    f"({REST_RINGING:.2e} rad either way) and drifts")
                return False
            if root_context.get_time() >= end:
                return self._NotAtRest(np.asarray(times), np.asarray(readings))
            self._loop.Step()

    def _NotAtRest(self, t, q) -> bool:
        """AtRest's judgement of readings ``q`` (K, joints) at times ``t``: True at
        rest; False with the reason kept."""
        changes = np.abs(np.diff(q, axis=0))
        resolution = np.array([
            float(np.min(c[c > 0])) if np.any(c > 0) else 0.0 for c in changes.T])
        allowed = REST_SPREAD + np.minimum(resolution, REST_RESOLUTION_MAX)
        tau = t - np.mean(t)
        centred = q - np.mean(q, axis=0)
        slope = (tau @ centred) / (tau @ tau) if tau @ tau > 0 else np.zeros(q.shape[1])
        drift = np.abs(slope) * REST_WINDOW
        ringing = np.max(np.abs(centred - np.outer(tau, slope)), axis=0)
        if np.any(drift > allowed):
            i = int(np.argmax(drift - allowed))
            self._not_at_rest = (
                f"joint {i + 1}'s readings drift {drift[i]:.2e} rad over "
                f"{REST_WINDOW:g} s, more than the {allowed[i]:.2e} rad of an arm at rest")
            return False
        if np.any(ringing > REST_RINGING):
            i = int(np.argmax(ringing))
            self._not_at_rest = (
                f"joint {i + 1}'s readings ring {ringing[i]:.2e} rad about their "
                f"course over {REST_WINDOW:g} s, more than the {REST_RINGING:.2e} rad "
                "of an arm at rest")
            return False
        self._not_at_rest = None
        return True

    def DescribeNotAtRest(self, root_context) -> str | None:
        # The last AtRest that failed: why.
        return self._not_at_rest

    def EndedByRobot(self, root_context) -> str | None:
        """Also a silence: the robot stopped sending (held for it, or stopped at
        abort_timeout). EGMRunJoint that returns (its convergence held for \\CondTime,
        its \\MaxTime passed) ends the session without a state message, and a robot
        that went silent in the hold at the path's end was said as an abort or not at
        all, by 0.1 s of timing (an independent robot side); whether that ends a run
        normally is the caller's judgement (the path done, the command at rest)."""
        supervisor = self.diagram.GetSubsystemByName("egm_supervisor")
        context = supervisor.GetMyContextFromRoot(root_context)
        state, reason = supervisor.State(context), supervisor.Reason(context)
        if ((state == SupervisorState.kStopped and reason == SupervisorReason.kSilenceAbort)
                or (state == SupervisorState.kHolding
                    and reason == SupervisorReason.kSilence)):
            return (supervisor.Describe(context).split(": ", 1)[-1]
                    + ": the controller ended its EGM session (EGMRunJoint returned: "
                    "\\CondTime, \\MaxTime) or lost the link")
        if state != SupervisorState.kStopped or reason != SupervisorReason.kRobotNotRunning:
            return None
        return self.DescribeNotReady(root_context) or supervisor.Describe(context)

    def HeldBecausePcFellBehind(self, root_context) -> bool:
        """Whether the station holds the arm now because the PC left
        max_missed_cycles robot cycles in a row unanswered (it fell behind)."""
        supervisor = self.diagram.GetSubsystemByName("egm_supervisor")
        context = supervisor.GetMyContextFromRoot(root_context)
        return (supervisor.State(context) == SupervisorState.kHolding
                and supervisor.Reason(context) == SupervisorReason.kMissedCycles)

    def DescribeReady(self, root_context) -> str:
        # From the newest message: which states it reported running, which it left out.
        return self._loop.DescribeReady()

    def DescribeNotReady(self, root_context) -> str:
        # The values received (motorState MOTORS_UNDEFINED), where the station's status
        # port has only the flags.
        if self._loop is None:
            return super().DescribeNotReady(root_context)
        supervisor = self.diagram.GetSubsystemByName("egm_supervisor")
        context = supervisor.GetMyContextFromRoot(root_context)
        if (supervisor.State(context) == SupervisorState.kHolding
                and supervisor.Reason(context) == SupervisorReason.kSilence):
            # Waited out before any motion (a controller restarting its session).
            return (f"its messages stopped: {supervisor.Describe(context).split(': ', 1)[-1]}"
                    f"{self._loop.DescribeRefusedDuringSilence()}")
        return self._loop.DescribeNotReady()

    def HoldCount(self, root_context) -> int:
        supervisor = self.diagram.GetSubsystemByName("egm_supervisor")
        return supervisor.Counts(supervisor.GetMyContextFromRoot(root_context))["holds"]

    def DescribeLastHold(self, root_context) -> str | None:
        supervisor = self.diagram.GetSubsystemByName("egm_supervisor")
        return supervisor.DescribeLastHold(supervisor.GetMyContextFromRoot(root_context))

    def HoldCauseCounts(self, root_context) -> dict[str, int]:
        supervisor = self.diagram.GetSubsystemByName("egm_supervisor")
        return supervisor.HoldCauseCounts(supervisor.GetMyContextFromRoot(root_context))

    def DescribeHold(self, root_context) -> str:
        supervisor = self.diagram.GetSubsystemByName("egm_supervisor")
        context = supervisor.GetMyContextFromRoot(root_context)
        text = supervisor.Describe(context)
        if (self._loop is not None
                and supervisor.Reason(context) == SupervisorReason.kSilence):
            # A robot that sends what cannot be accepted is not silent: say so.
            text += self._loop.DescribeRefusedDuringSilence()
        return text

    def Finish(self, error, say) -> dict | None:
        """Brings the arm to rest when the run failed (but for the supervisor's own stop,
        which is at rest already) or when the last command still moves (e.g. a run
        called off at its time limit), then closes the connection."""
        if self._loop is None:
            self.Close()
            return None
        failed = error is not None and not isinstance(error, (RunAborted, RunInterrupted))
        if failed or not self._CommandAtRest():
            self._BringToRest(say, error)
        metrics = LoopMetrics(self._loop)
        late_warning = RobotLateWarning(metrics)
        if late_warning:
            say(late_warning)
        slow_warning = SlowAnswersWarning(metrics)
        if slow_warning:
            say(slow_warning)
        cycle_note = metrics.get("egm_robot_cycle_note")
        if cycle_note:
            say(f"warning: {cycle_note}")
        # Stop answering only now, after the answers at zero speed (unless the loop
        # itself failed and said so: then nothing more could be sent).
        self.Close()
        for line in (self._transport.DescribeOtherPorts(),
                     self._transport.DescribeOtherHosts()):
            if line:
                say(line)
        malformed = DescribeMalformedDrops(self._transport)
        if malformed:
            say(malformed)
        return metrics

    def Close(self) -> None:
        if self._transport is not None:
            self._transport.Close()

    def _CommandAtRest(self) -> bool:
        """Whether the supervisor's last command (what the robot was last sent) is at
        zero speed."""
        supervisor = self.diagram.GetSubsystemByName("egm_supervisor")
        context = supervisor.GetMyContextFromRoot(self._loop.get_context())
        return not np.any(supervisor.GetOutputPort("velocity_command").Eval(context))

    def _BringToRest(self, say, error=None) -> None:
        """Asks the loop to stop, so the arm decelerates to rest within the joints'
        acceleration limits (the supervisor's braking) and the robot's last
        corrections are at zero speed; the supervisor's reason names ``error`` (the
        run's own failure), or the run's end with its command still moving."""
        self._loop.RequestStop(str(error) if error is not None else
                               "its command still moved at the end")
        for _ in range(MAX_STOP_CYCLES):
            try:
                self._loop.Step()
            except (RunInterrupted, RunAborted):
                return
            except Exception as e:  # noqa: BLE001 — the diagram itself failed
                # Drake's simulator refuses to advance after a system raised inside a
                # tick: the command is braked from the last answer without it.
                try:
                    braked = self._loop.BrakeWithoutDiagram(MAX_STOP_CYCLES)
                except Exception as f:  # noqa: BLE001 — the socket itself failed
                    say(f"could not bring the arm to rest: {e}; braking without the "
                        f"diagram failed too: {f}")
                    return
                if braked:
                    say(f"the control loop failed ({e}): the arm's command was braked to "
                        "rest without it, within the joints' acceleration limits, and "
                        "held")
                else:
                    say(f"could not bring the arm to rest: {e}")
                return
        say(f"could not bring the arm to rest within {MAX_STOP_CYCLES} robot cycles")


def StartDisagreement(q, planned) -> str | None:
    """Why the first message's reading ``q`` cannot be where the arm stands, its own
    ``planned`` joints (rad; None: not sent) saying otherwise by more than
    START_PLANNED_TOLERANCE on a joint; None when they agree. The first answer would
    send the arm to the reading (an independent robot side: feedback in radians, the
    arm at 30 deg on joint 5 was sent to 0.52 deg and slewed there at 226 deg/s)."""
    if planned is None:
        return None
    off = np.abs(np.asarray(q, dtype=float) - planned)
    i = int(np.argmax(off))
    if not off[i] > START_PLANNED_TOLERANCE:
        return None
    read, meant = np.rad2deg(q[i]), np.rad2deg(planned[i])
    # Feedback written in radians reads, as degrees, as the planned angles in radians.
    radians = bool(np.allclose(np.rad2deg(q), planned, atol=1e-4))
    hint = (f"its feedBack.joints are in radians ({read:.4g} is {meant:.4g} deg in "
            "radians): the controller's EGM setup or its interface sends them so"
            if radians else "a faulty reading, feedback in other units, another joint "
            "order, or calibration data that differ between the two?")
    return (f"the robot's first message disagrees with itself on joint {i + 1}: its "
            f"reading (feedBack.joints) is {read:.4g} deg and its planned position "
            f"(planned.joints) {meant:.4g} deg, {np.rad2deg(off[i]):.3g} deg apart, more "
            f"than the {np.rad2deg(START_PLANNED_TOLERANCE):g} deg of an arm at rest: "
            f"{hint} (nothing was sent to the robot: the first answer would have sent "
            "the arm to the reading, moving it by the difference)")


def LoopMetrics(loop) -> dict:
    """The EGM loop's counts as metrics keys (``egm_*``; SI units)."""
    stats = loop.Stats()
    metrics = {f"egm_{key}": value for key, value in stats.items()
               if key not in ("transport",)}
    metrics["egm_counters"] = stats["transport"]
    return metrics
