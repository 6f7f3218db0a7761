"""Runs a scenario on a robot that is wherever it is: first a joint move to the start
pose, then the path, then hold (the ``run`` command; also usable with the simulated
station, which is how it is tested without an arm)."""

import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from drake_pathfollow.controllers.path_controller import ToolAtPathEnd
from drake_pathfollow.diagram import BuildPathFollowingDiagram
from drake_pathfollow.egm.driven_loop import RunInterrupted
from drake_pathfollow.egm.readiness import NO_MESSAGE_YET
from drake_pathfollow.egm.supervisor import RunAborted, SupervisorState
from drake_pathfollow.egm.udp_transport import EgmUdpTransport
from drake_pathfollow.models import HomePositions
from drake_pathfollow.scenario import Scenario
from drake_pathfollow.runs.simulate import (
    CollectRun,
    DescribePath,
    FollowPath,
    SimulationError,
    SimulationResult,
    SupervisorStateOf,
    TimeLimit,
    TimeLimitError,
)
from drake_pathfollow.runs.output_folder import (
    CheckOutputFolder,
    PendingOutputs,
    RunInputs,
)
from drake_pathfollow.runs.speed_report import SaySpeedCap
from drake_pathfollow.runs.stop_signals import Preparing
from drake_pathfollow.station.egm_settings import OpenEgmTransport
from drake_pathfollow.station.profile import StationProfileOf
from drake_pathfollow.station.station_handle import RobotNotReady
from drake_pathfollow.systems.differential_ik import DifferentialIKStatus
from drake_pathfollow.systems.joint_move import CommandSelector
from drake_pathfollow.systems.run_recorder import PHASE_APPROACH, PHASE_PATH

# Time after the move for the arm to settle before the path starts, s.
SETTLE_TIME = 0.3
# A move to the start that takes longer than this many times its planned duration plus
# this margin (s) ends the run: the station keeps holding the arm.
MOVE_TIME_FACTOR = 3.0
MOVE_TIME_MARGIN = 5.0
# How far on MoveToStart advances between looks at the move, s: less than what is left
# of the fastest EGM cycle (4 ms) after the loop's answer (at 0.65 of it).
MOVE_LOOK_STEP = 1e-3
# How far (rad, any joint) the arm may be from the start pose when the path starts: a
# settled EGM position loop is within a few encoder counts; this catches an arm that
# stopped short (e.g. held), not the last micro-radians.
START_TOLERANCE = 0.01
# How long the arm is held at rest after the path end before the run ends, s.
HOLD_TIME = 0.5
# How CollectRun's error of a stopped run begins, and how a run stopped after its path
# was completed (in the hold at its end) says it instead.
_STOPPED = "the run stopped"
_COMPLETED_STOPPED = "the path was completed; the run stopped in the hold at its end"


# How far on WaitForRobot advances between looks, s: a cycle at a time while the robot's
# cycle is measured, so that a wrong egm_period is refused on the message that shows it.
WAIT_LOOK_STEP = 1e-3


# Lines WaitForRobot says at most of a robot that is not ready (one per new reason).
_NOT_READY_LINES = 4


def WaitForRobot(built, simulator, *, timeout: float, say) -> None:
    """Advances the loop until the station reports the robot ready to move (the
    simulated one always is) and, on a station that measures the robot's cycle (the
    EGM station's CheckRobotPeriod), until that is measured and found to be egm_period;
    RobotNotReady naming what is not after ``timeout`` s, or naming both periods."""
    station = built.station
    handle = built.station_handle
    context = simulator.get_mutable_context()
    station_context = station.GetMyContextFromRoot(context)
    deadline = context.get_time() + timeout
    said = set()
    # Nothing moves yet: a controller restarting its session meanwhile is waited for.
    handle.SetWaitingForRobot(context, True)
    while True:
        ready = station.GetOutputPort("robot_ready").Eval(station_context)[0] > 0.5
        if ready and handle.CheckRobotPeriod(context):
            handle.SetWaitingForRobot(context, False)
            say(handle.DescribeReady(context))
            return
        if not ready:
            # Its messages come but say it is not ready: said as soon as seen, and
            # again when what it says changes (independent robot side: motors off for
            # 5 s read only "waiting for the robot's EGM messages", then the timeout).
            reason = handle.DescribeNotReady(context)
            if reason and reason not in said and len(said) < _NOT_READY_LINES:
                said.add(reason)
                say(f"the robot's messages arrive but it is not ready to move: {reason}; "
                    f"waiting up to {timeout:g} s for it (--connect-timeout)")
        if context.get_time() >= deadline:
            break
        # Ready but its cycle not yet measured: look again each message.
        simulator.AdvanceTo(context.get_time() + (WAIT_LOOK_STEP if ready else 0.02))
    reason = handle.DescribeNotReady(context)
    # The generic checklist only when no state says why: messages that arrived saying
    # "motors off" were followed by "(no EGM messages, ...)" (new-user audit).
    checklist = (" (no EGM messages, motors off, or the RAPID program / EGM not running)"
                 if not reason or reason == NO_MESSAGE_YET else "")
    reason = reason or "its cycle could not be measured (too few messages)"
    raise RobotNotReady(
        f"the robot was not ready to move within {timeout:g} s: {reason}{checklist}")


def MoveToStart(built, simulator, *, planned: float, say) -> None:
    """Advances until the joint move has ended and the arm settled. A hold of the
    station (the EGM watchdog) pauses the move, which then goes on from where its
    command stopped: the end moves on, each hold is said as it began (the loop advances
    a cycle at a time, so that a hold of one cycle is seen while it lasts), and a move
    that takes longer than
    ``MOVE_TIME_FACTOR`` times its ``planned`` duration plus ``MOVE_TIME_MARGIN`` (a
    loop that holds again and again) raises RuntimeError. A stop of the station (a
    fault, a stop request) is said as the end of the move, with its reason: the loop
    then brings the arm to rest and ends the run."""
    context = simulator.get_mutable_context()
    move = built.joint_move
    move_context = move.GetMyContextFromRoot(context)
    t_move = context.get_time()
    deadline = t_move + MOVE_TIME_FACTOR * planned + MOVE_TIME_MARGIN
    holds = 0
    # Holds that began because the PC fell behind (the EGM station's supervisor says).
    behind = 0
    behind_now = getattr(built.station_handle, "HeldBecausePcFellBehind",
                         lambda root_context: False)
    stopped = False
    while True:
        now = context.get_time()
        end = move.EndTime(move_context) + SETTLE_TIME
        if not move.IsHeld(move_context) and now >= end:
            return
        if now >= deadline:
            # Holds because the PC fell behind: each brakes the move to rest and it
            # never got going again (QA8: 44-111 holds on a loaded PC); say so and what
            # to do, not only the per-hold lines.
            cause = (f", {behind} of them because the PC fell behind the robot (it left "
                     "station.max_missed_cycles robot cycles in a row unanswered): run on "
                     "a less loaded PC, with --realtime-priority (docs/real_cell.md, "
                     "section 2.5), or raise station.max_missed_cycles"
                     if behind else "")
            raise RuntimeError(
                f"the move to the start pose did not end within {deadline - t_move:.1f} s "
                f"(planned {planned:.2f} s; the station held the arm {holds} times"
                f"{cause})")
        # A cycle at a time, so that a hold is said with what it began on (one that is
        # over within a few cycles would otherwise be described as "ok"): the robot's
        # loop stops after a cycle's answer, MOVE_LOOK_STEP on is the next cycle's.
        simulator.AdvanceTo(min(deadline, now + MOVE_LOOK_STEP, max(end, now + 1e-3)))
        held_again = move.HoldCount(move_context) > holds
        holds = move.HoldCount(move_context)
        if held_again and behind_now(context):
            behind += 1
        if not stopped and SupervisorStateOf(built, context) == SupervisorState.kStopped:
            # Final (also when a hold turned into a stop): nothing goes on.
            stopped = True
            say(f"the move to the start pose ended at t = {context.get_time():.3f} s "
                f"({built.station_handle.DescribeHold(context)}): the run brings the "
                "command to rest and ends (its last line says where the arm was)")
        elif held_again and not stopped:
            say(f"held during the move at t = {context.get_time():.3f} s "
                f"({built.station_handle.DescribeHold(context)}); the move goes on from "
                "where its command stopped")


def CheckAtStart(q_measured, q_start, tolerance: float = START_TOLERANCE) -> None:
    """Raises RuntimeError naming the joint when the arm is not at the start pose after
    the move: the path chain would start from wherever the arm is, and the tool's foot
    point could be anywhere on the path (even at its end)."""
    error = np.abs(np.asarray(q_measured, float) - np.asarray(q_start, float))
    worst = int(np.argmax(error))
    if error[worst] > tolerance:
        raise RuntimeError(
            f"the arm did not reach the start pose: joint {worst + 1} is "
            f"{np.rad2deg(error[worst]):.2f} deg from it after the move (tolerance "
            f"{np.rad2deg(tolerance):.2f} deg)")


def EndedAfterPath(built, root_context, error: Exception | None) -> str | None:
    """The line that says so when the robot stopped following after the path was done
    (PathDone): ``error`` the station's stop because its RAPID program, motors or EGM
    motion ended, or it fell silent (EndedByRobot); or, with no error, a silence the
    station holds for as the hold at the path's end ends (it was not said, an
    independent robot side). Then nothing was cut short and the run ends as completed.
    Else None (``error`` stands)."""
    if error is not None and not isinstance(error, RunAborted):
        return None
    what = built.station_handle.EndedByRobot(root_context)
    if what is None or not PathDone(built, root_context):
        return None
    if error is None:
        return (f"the robot ended EGM by t = {root_context.get_time():.3f} s, in the hold "
                f"after the path was done ({what}): the run ends there")
    return (f"the robot ended EGM at t = {root_context.get_time():.3f} s, after the path "
            f"was done ({what}): the run ends there")


def PathDone(built, root_context) -> bool:
    """The chain's command is at rest and the path was done: the controller finished,
    or its reference has stopped at the path's end with the tool's last measurement
    within the finish's tolerance of the end point (a robot that stopped sending while
    the finish was still being judged on the arm's settling)."""
    v_command = built.diff_ik.get_velocity_command_output_port().Eval(
        built.diff_ik.GetMyContextFromRoot(root_context))
    if np.any(v_command):
        return False
    controller_context = built.controller.GetMyContextFromRoot(root_context)
    if built.controller.get_finished_output_port().Eval(controller_context)[0] > 0.5:
        return True
    X_WE = built.station.GetOutputPort("X_WE_measured").Eval(
        built.station.GetMyContextFromRoot(root_context))
    return (built.controller.Returning(controller_context)
            and ToolAtPathEnd(built.path, X_WE.translation()))


def MarkEndedByRobot(station_metrics: dict | None, ended_by_robot: str | None) -> None:
    """Puts ``ended_by_robot`` (EndedAfterPath's line, or None) in the station's
    metrics (``egm_ended_by_robot``), and then their ``egm_supervisor`` says the stop
    came after the path was done: the supervisor's own line for it ("the robot stopped
    following mid-run", QA8) is of a stop that cut a run short."""
    if station_metrics is None:
        return
    station_metrics["egm_ended_by_robot"] = ended_by_robot
    if ended_by_robot is not None:
        station_metrics["egm_supervisor"] = (
            f"EGM supervisor stopped after the path was done: {ended_by_robot}")


def HeldTime(built) -> float:
    """Robot time the holds of the station have cost since the path started, s: each
    logged row whose diff IK the station held counts until the next row (skipped cycles
    included), and each hold the speed profile's ramp from rest after it (a run with five
    25 ms holds lost 0.14 s of progress to each re-ramp and was called off at 94.9 %)."""
    log = built.recorder.MakeRunLog(simulated_s=0.0, wall_s=0.0, travel_axis_E=np.zeros(3),
                                    approach_axis_E=np.zeros(3))
    held = np.ravel(log.ik_status)[:-1] == DifferentialIKStatus.kHeldByStation
    holds = int(np.count_nonzero(np.diff(held.astype(np.int8)) == 1)) + int(
        held[:1].sum())
    return float(np.sum(np.diff(log.t)[held])
                 + holds * built.controller.speed_profile.ramp_time)


def FollowPathInTime(built, simulator, scenario: Scenario, *, start_time: float,
                     say, planned=None) -> Exception | None:
    """FollowPath until the path is done, the run's time limit (TimeLimit, with the
    speed plan's duration ``planned``) extended by the time the station held the arm (a
    hold is not progress); returns the failure, or None. A path not done when even that
    limit has passed is a failure that names ``time_margin`` (TimeLimitError): the
    caller then brings the arm to rest (StationHandle.Finish), as for any other."""
    context = simulator.get_mutable_context()
    controller_context = built.controller.GetMyContextFromRoot(context)
    finished_port = built.controller.get_finished_output_port()
    held = 0.0
    while True:
        error = FollowPath(built, simulator, start_time=start_time,
                           time_limit=TimeLimit(built, scenario, start_time, held, planned),
                           say=say)
        if error is not None or finished_port.Eval(controller_context)[0] > 0.5:
            # (Finished but not yet at rest: the hold at the end settles it.)
            return error
        held = HeldTime(built)
        limit = TimeLimit(built, scenario, start_time, held, planned)
        if context.get_time() >= limit:
            break
    allowed = TimeLimit(built, scenario, 0.0, planned=planned)
    return TimeLimitError(built, scenario, context, start_time=start_time, limit=limit,
                          held=held, capped=(limit - start_time) < allowed + held)


def _WarmUp(built) -> None:
    """Runs the chain once on a scratch context before the robot is there: the first
    evaluation of everything (projection, law, QP) takes tens of milliseconds, which on
    the first robot cycles would be missed cycles."""
    context = built.diagram.CreateDefaultContext()
    if built.selector is not None:
        # The chain as it will run on the path (it idles while the move is selected).
        built.selector.SetMode(built.selector.GetMyMutableContextFromRoot(context),
                               CommandSelector.PATH)
    diff_ik_context = built.diff_ik.GetMyContextFromRoot(context)
    V_WE = built.diff_ik.get_V_WE_desired_input_port().Eval(diff_ik_context)
    q = built.q_start
    built.diff_ik.Solve(q, q, np.zeros(len(q)), V_WE)
    built.recorder.get_X_WE_measured_input_port().Eval(
        built.recorder.GetMyContextFromRoot(context))


def RunScenario(scenario: Scenario, *, out_dir: str | Path | None = None,
                base_dir: str | Path | None = None, progress=None,
                realtime: bool = True, connect_timeout: float = 5.0,
                initial_joints=None, save_figures: bool = True,
                hold_time: float = HOLD_TIME, stop_requested=None,
                transport: EgmUdpTransport | None = None,
                out_name: str = "output folder") -> SimulationResult:
    """Moves the arm in joint space from where it is to the start pose (path start plus
    the start offset), follows the path, stops at its end and holds; writes the same
    outputs as ``simulate`` but ``meshcat.html`` (no Meshcat scene is recorded). The
    log (log.csv as it goes, log.npz) starts with the move, its rows' ``phase`` 0 (the
    path's 1); the metrics are the path's but ``samples``, which counts every row.

    On the EGM station the robot's messages drive the loop (EgmDrivenLoop): its time,
    logs and metrics are the robot's. Any failure on the way brings the arm to rest
    before the run ends; the metrics then hold the error, and the loop's counts
    (late, lost and skipped cycles, holds, clamps, response times). A robot that stops
    following (its RAPID program, motors or EGM motion end) once the path is done ends
    the run as a completed one, said in one line (EndedAfterPath; metrics
    ``egm_ended_by_robot``). A path not done within its time limit (extended by the
    time the station held the arm) is a failure naming ``time_margin``
    (FollowPathInTime).

    Args:
        realtime: run the simulated station at wall-clock rate (the EGM station always
            runs at the robot's).
        connect_timeout: how long to wait for the robot's first message, s.
        initial_joints: for the simulated station, where its arm starts (rad; default
            its home pose), to exercise the move.
        hold_time: how long to hold at the path end before the run ends, s (a soak test
            keeps the loop running this way).
        stop_requested: a callable returning a signal number once a stop is requested
            (cli.StopFlag: SIGINT, SIGTERM, SIGHUP, SIGQUIT); the arm is then brought
            to rest, the outputs written, and SimulationError raised from
            RunInterrupted.
        transport: an open EgmUdpTransport to use (default: one opened from the
            scenario's station before anything is planned), e.g. on port 0 in tests.
        out_name: what ``out_dir`` is called in messages (the CLI's "--out").

    The earlier run's outputs in ``out_dir`` are removed only once the robot is ready
    and the arm is about to move (PendingOutputs): a run refused before (a bad scenario
    value, a start or path out of reach, no robot) leaves the folder as it was.
    """
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        CheckOutputFolder(out_dir, name=out_name, inputs=RunInputs(scenario, base_dir))
    say = progress or (lambda line: None)
    stop_requested = stop_requested or (lambda: None)

    # 1. The robot's port is taken first: one that is in use fails at once, not after
    #    seconds of planning (which would share the CPU with the session using it).
    own_transport = None
    if transport is None and StationProfileOf(scenario).robot_driven:
        transport = own_transport = OpenEgmTransport(scenario.station)
    pending = None
    try:
        # The earlier log.csv is set aside before the recorder opens the new one.
        pending = PendingOutputs(out, name=out_name) if out is not None else None
        # Build the loop with the joint move in front of the station; the start pose
        # and the path are checked for reach before anything moves. A stop signal
        # meanwhile ends the run at once (nothing moves yet, the folder as it was).
        with Preparing(stop_requested, "the run was being planned"):
            built = BuildPathFollowingDiagram(
                scenario, base_dir=base_dir, joint_move=True,
                csv_filename=(out / "log.csv") if out is not None else None)
        say(DescribePath(built.path))
        planned = SaySpeedCap(built, scenario, say)
        station = built.station_handle
        simulator = Simulator(built.diagram)
        context = simulator.get_mutable_context()
        station_context = built.station.GetMyContextFromRoot(context)
        # The log starts with the move to the start pose.
        built.recorder.SetRecording(False)
        station.Prepare(simulator, initial_positions=(
            HomePositions(scenario.robot) if initial_joints is None
            else np.asarray(initial_joints, dtype=float)), realtime=realtime,
            transport=transport, say=say)
        with Preparing(stop_requested, "the run was being prepared"):
            _WarmUp(built)
    except BaseException:
        if pending is not None:
            pending.Restore()
        if own_transport is not None:
            own_transport.Close()
        raise

    wall_start = time.perf_counter()
    error = None
    ready = False
    try:
        # 2. Wait for the robot, then move from where it is to the start pose.
        # (Initialised first, so that the robot's first message is answered at once;
        # the station and the chain are then put where that message says.)
        simulator.Initialize()
        with station.Running():
            stepper, q_arm = station.Connect(simulator, connect_timeout=connect_timeout,
                                             stop_requested=stop_requested, say=say)
            if hasattr(stepper, "RequestStop"):
                # A log.csv that cannot be written stops the run as a signal would: the
                # arm brought to rest, then RunAborted naming the file (QA6: the write's
                # OSError broke the tick and left the arm on its last moving command).
                built.recorder.SetOnWriteError(stepper.RequestStop)
            move_context = built.joint_move.GetMyContextFromRoot(context)
            if q_arm is not None:
                # The chain starts where the arm is (inside the limits: the IK cannot
                # start outside them), and the wait holds it there: its command is the
                # first reading, not each reading again (independent robot side: the
                # command echoed the feedback's noise every cycle).
                limits = built.limits
                q_arm = np.clip(q_arm, limits.position_lower, limits.position_upper)
                built.diff_ik.SetInitialPositions(
                    built.diff_ik.GetMyMutableContextFromRoot(context), q_arm)
                built.joint_move.HoldAt(
                    built.joint_move.GetMyMutableContextFromRoot(context), q_arm)
            WaitForRobot(built, stepper, timeout=connect_timeout, say=say)
            ready = True
            _ClearEarlierOutputs(pending, say)
            # The move starts from the command held meanwhile (where the arm was when
            # its first message came, and still is: it holds that command).
            q_now = built.joint_move.GetOutputPort("position").Eval(move_context).copy()
            duration = built.joint_move.PlanMove(move_context, q_now, built.q_start,
                                                 context.get_time())
            built.selector.SetMode(built.selector.GetMyContextFromRoot(context),
                                   CommandSelector.MOVE)
            built.recorder.SetPhase(PHASE_APPROACH)
            built.recorder.SetRecording(True)
            tcp_peak, _ = built.joint_move.PeakTcpSpeed(move_context)
            joint_peak = built.joint_move.PeakJointSpeed(move_context).max()
            say(f"moving to the start pose in {duration:.2f} s (largest joint step "
                f"{np.rad2deg(np.abs(built.q_start - q_now).max()):.1f} deg, peak joint "
                f"speed {np.rad2deg(joint_peak):.0f} deg/s, peak TCP speed "
                f"{1e3 * tcp_peak:.0f} mm/s of station.max_move_tcp_speed "
                f"{1e3 * built.plan.station.move_tcp_speed_cap:.0f})")
            MoveToStart(built, stepper, planned=duration, say=say)

            # 3. Hand over to the path chain, starting from where the move's command
            #    stands (the arm is there within START_TOLERANCE: no jump of the command).
            t_start = context.get_time()
            q_measured = built.station.GetOutputPort("position_measured").Eval(
                station_context)
            CheckAtStart(q_measured, built.q_start)
            q_from = built.joint_move.GetOutputPort("position").Eval(move_context).copy()
            built.diff_ik.SetInitialPositions(
                built.diff_ik.GetMyContextFromRoot(context), q_from)
            built.controller.SetStartTime(built.controller.GetMyContextFromRoot(context),
                                          t_start)
            built.StartProjectionAtPathStart(context)
            built.selector.SetMode(built.selector.GetMyContextFromRoot(context),
                                   CommandSelector.PATH)
            built.recorder.SetPhase(PHASE_PATH)
            wall_start = time.perf_counter()  # the realtime factor is the path's
            say("following the path")
            error = FollowPathInTime(built, stepper, scenario, start_time=t_start, say=say,
                                     planned=planned)
            if error is None:
                # 4. Hold at the end (the controller commands zero from here on).
                hold_end = context.get_time() + hold_time
                while context.get_time() < hold_end:
                    stepper.AdvanceTo(min(hold_end, context.get_time() + 1.0))
    except (RobotNotReady, RunInterrupted) as e:
        if ready:
            error = e  # a stop once the robot was ready: kept with the log
        else:
            # Nothing moved and nothing was logged: the folder stays as it was (the
            # earlier run's log.csv back, no empty new one). So for a stop signal while
            # waiting, as after the connect timeout (a user who pressed Ctrl-C before
            # the robot was in EGM lost the last run's outputs).
            station.Close()
            if pending is not None:
                pending.Restore()
            raise
    except Exception as e:  # noqa: BLE001 — kept with the log, then raised
        error = e
    ended_by_robot = EndedAfterPath(built, context, error)
    if ended_by_robot is not None:
        say(ended_by_robot)
        error = None
    wall_s = time.perf_counter() - wall_start
    # 5. A failed run brings the arm to rest before the station lets it go.
    station_metrics = station.Finish(error, say)
    MarkEndedByRobot(station_metrics, ended_by_robot)
    run_metrics = dict(station_metrics or {})
    # The log's rows, the approach's included (the other metrics are the path's).
    run_metrics["samples"] = built.recorder.num_rows(phase=None)
    # CollectRun writes log.npz with every row, the approach's first (its phase column);
    # a run stopped before the robot was ready (a signal while waiting) writes its
    # outputs too, so the earlier ones go first.
    _ClearEarlierOutputs(pending, say)
    try:
        return CollectRun(built, scenario, context, out=out, meshcat=None, wall_s=wall_s,
                          error=error, save_figures=save_figures,
                          station_metrics=run_metrics, planned=planned)
    except SimulationError as e:
        # How far the path got, where the operator reads the error (QA: a robot that
        # stopped 0.73 mm before the end said only why; metrics.json had the rest).
        progress_line = DescribeProgress(e.metrics)
        if progress_line:
            say(progress_line)
        if (e.metrics or {}).get("path_completed"):
            # A stop in the hold at the path's end (Ctrl-C) is of a completed path (QA:
            # said as "the run stopped at ..." only). The error is kept as CollectRun
            # made it (what it wrote, what it could not), its text begun so.
            text = str(e)
            text = (text[len(_STOPPED):] if text.startswith(_STOPPED)
                    else f": {text}")
            e.args = (_COMPLETED_STOPPED + text,)
        raise


def _ClearEarlierOutputs(pending, say) -> None:
    """PendingOutputs.Clear, said (once: later calls do nothing)."""
    if pending is None:
        return
    removed = pending.Clear()
    if removed:
        say(f"{pending.name} {pending.out}: removed the earlier run's {', '.join(removed)}")


def DescribeProgress(metrics: dict | None) -> str | None:
    """The line "the path got to 99.99 % when the run stopped: ..." of a stopped run's
    metrics, "path completed; ..." for one stopped in the hold at the path's end (its
    metrics say path_completed), or None when it never started the path (no
    final_remaining_m)."""
    metrics = metrics or {}
    remaining = metrics.get("final_remaining_m")
    length = metrics.get("path_length_m")
    if metrics.get("path_completed"):
        return ("path completed; " + ("interrupted" if metrics.get("interrupted")
                                      else "stopped") + " during the hold at its end")
    if remaining is None or not length:
        return None
    done = 100.0 * max(0.0, length - remaining) / length
    return (f"the path got to {done:.2f} % when the run stopped: {1e3 * remaining:.2f} mm "
            f"of its {1e3 * length:.1f} mm remained")
