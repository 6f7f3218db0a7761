"""Runs a scenario in simulation and writes what it did: metrics, logs, figures and a
Meshcat recording (the ``simulate`` command)."""

import errno
import os
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import Rgba
from pydrake.systems.analysis import Simulator

from drake_pathfollow.analysis.figures import FIGURE_NAMES, SaveFigures
from drake_pathfollow.analysis.metrics import (
    JOINT_SPEED_SPAN, ComputeMetrics, JointSpeedExcess, MetricsWithoutPath,
    WriteMetrics)
from drake_pathfollow.analysis.run_log import TEMPORARY_PREFIX, AtomicOutput, RunLog
from drake_pathfollow.diagram import BuildPathFollowingDiagram, PathFollowingDiagram
from drake_pathfollow.egm.driven_loop import RunInterrupted
from drake_pathfollow.egm.supervisor import FormatHoldCauses, SupervisorState
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.planning.plan_run import AllowedRunTime, PlanRun
from drake_pathfollow.runs.output_folder import CheckOutputFolder, PendingOutputs, RunInputs
from drake_pathfollow.runs.speed_report import PlannedSpeed, PlanSpeed, SaySpeedCap
from drake_pathfollow.runs.stop_signals import Preparing
from drake_pathfollow.scenario import Scenario, ScenarioError
from drake_pathfollow.station.profile import StationProfileOf
from drake_pathfollow.systems.differential_ik import DifferentialIKStatus
from drake_pathfollow.systems.run_recorder import PHASE_APPROACH

# Simulated time between progress reports and between checks for the end of the run, s.
_CHUNK = 0.25
# A run whose motion the diff IK has scaled below this α for this long is stopped.
_STALLED_ALPHA = 1e-3
_STALL_TIME = 1.0


class SimulationError(RuntimeError):
    """A run that stopped before the end; carries what it logged and its metrics, and
    (CollectRun) the outputs that could not be written, one line per error, and the
    warnings on them (a log.csv removed during the run)."""

    def __init__(self, message, *, log=None, metrics=None, write_failures=(),
                 output_warnings=()):
        super().__init__(message)
        self.log = log
        self.metrics = metrics
        self.write_failures = list(write_failures)
        self.output_warnings = list(output_warnings)


@dataclass
class SimulationResult:
    log: RunLog
    metrics: dict
    built: PathFollowingDiagram
    # What was written (only files written whole).
    files: list[Path] = field(default_factory=list)
    # Outputs that could not be written: one line per error, naming the files and the
    # error (the run then exits 1); and warnings on them (a log.csv removed mid-run).
    write_failures: list[str] = field(default_factory=list)
    output_warnings: list[str] = field(default_factory=list)


def DrawPath(meshcat, path: DesiredPath, name: str = "desired_path") -> None:
    """The desired path as a line in Meshcat (W frame), and the camera on it: looking at
    the path's middle from the front right, far enough to see the arm at work."""
    sbar = np.linspace(0.0, path.duration, max(200, min(20000, int(path.length / 5e-4))))
    points = path.position(sbar)
    meshcat.SetLine(f"/drake/{name}", points.T, line_width=3.0,
                    rgba=Rgba(0.1, 0.4, 1.0, 1.0))
    target = 0.5 * (points.min(axis=0) + points.max(axis=0))
    meshcat.SetCameraPose(target + np.array([0.45, -0.55, 0.35]), target)


def DescribePath(path: DesiredPath) -> str:
    # A short path's duration in ms: "2.0 mm at 100 mm/s (0.0 s)" read as no path.
    duration = (f"{path.duration:.1f} s" if path.duration >= 1.0
                else f"{path.duration * 1e3:.0f} ms")
    text = (f"path: {path.length * 1e3:.1f} mm at {path.speed * 1e3:.1f} mm/s "
            f"({duration}), {path.num_segments} segments, "
            f"speed error {path.speed_error_max:.1e}")
    smoothing = getattr(path, "smoothing", None)
    if smoothing is not None:
        where = smoothing.farthest or f"point {smoothing.farthest_index}"
        lifted = (f", before path.lift's {smoothing.lift * 1e3:g} mm" if smoothing.lift
                  else "")
        text += (f"; smoothed over {smoothing.length * 1e3:.3g} mm (path.smoothing): the "
                 f"path is {smoothing.deviation_rms * 1e3:.3f} mm rms from the points{lifted}, "
                 f"at most {smoothing.deviation_max * 1e3:.3f} mm ({where})")
        if smoothing.outliers:
            text += f", {smoothing.outliers} outlier(s) left out"
    return text


def FollowPath(built: PathFollowingDiagram, simulator, *, start_time: float,
               time_limit: float, say, stop_requested=None) -> Exception | None:
    """Advances the loop until the controller has stopped at the path end and the arm is
    at rest, the time runs out, or something fails; returns the failure (None if none).
    Rest is the station's judgement (StationHandle.AtRest: the simulated arm's measured
    speed; on the robot, the spread of its readings over a window, which that judgement
    advances the loop through).

    A run whose motion the diff IK holds at α ≈ 0 for a second is stopped as stalled.
    ``stop_requested`` (a callable returning a signal number, or True, once a stop is
    asked for) is looked at between chunks; a stop is returned as RunInterrupted.
    """
    stop_requested = stop_requested or (lambda: None)
    context = simulator.get_mutable_context()
    path = built.path
    controller_context = built.controller.GetMyContextFromRoot(context)
    station_context = built.station.GetMyContextFromRoot(context)
    projector_context = built.projector.GetMyContextFromRoot(context)
    diff_ik_context = built.diff_ik.GetMyContextFromRoot(context)
    finished_port = built.controller.get_finished_output_port()
    station = built.station_handle
    ramp_time = built.controller.speed_profile.ramp_time
    stalled_since = None
    holds = station.HoldCount(context)
    causes = station.HoldCauseCounts(context)
    finished_at = None
    try:
        while context.get_time() < time_limit:
            StopIfRequested(stop_requested, built, context)
            simulator.AdvanceTo(context.get_time() + _CHUNK)
            t = context.get_time()
            # A hold on the path is said when it happens, as the move's are (new-user
            # QA8: 4 holds on the path said nothing, the speed dropping to 0 three times).
            held_now = station.HoldCount(context)
            if held_now > holds:
                causes_now = station.HoldCauseCounts(context)
                say(DescribeHoldsOnThePath(held_now - holds, causes, causes_now,
                                           station.DescribeLastHold(context),
                                           SupervisorStateOf(built, context)))
                holds, causes = held_now, causes_now
            finished = finished_port.Eval(controller_context)[0] > 0.5
            if finished and finished_at is None:
                finished_at = t
            sbar = built.projector.get_sbar_c_output_port().Eval(projector_context)[0]
            distance = built.projector.get_distance_output_port().Eval(projector_context)[0]
            say(f"t {t:7.2f} s  path {100 * sbar / path.duration:5.1f} %  "
                f"cross-track {distance * 1e3:7.3f} mm")
            if finished and station.AtRest(context):
                # The flag is the command's for the tick at hand; one period more logs
                # that tick's row (finished in it) and latches it: at a chunk's very end
                # the run returned with no finished row in its log.
                simulator.AdvanceTo(t + built.plan.period)
                return None
            alpha = built.diff_ik.get_alpha_output_port().Eval(diff_ik_context)[0]
            # A station that holds the arm (α = 0 by design) is not a stall of the IK:
            # its supervisor names and ends what is wrong itself.
            held = (built.diff_ik.get_status_output_port().Eval(diff_ik_context)[0]
                    == DifferentialIKStatus.kHeldByStation)
            if (alpha < _STALLED_ALPHA and t - start_time > ramp_time and not finished
                    and not held):
                stalled_since = t if stalled_since is None else stalled_since
                if t - stalled_since >= _STALL_TIME:
                    q = built.station.GetOutputPort("position_measured").Eval(station_context)
                    raise RuntimeError(
                        f"stalled: the differential IK has scaled the motion to zero "
                        f"(α < {_STALLED_ALPHA:g}) for {_STALL_TIME:g} s at "
                        f"{100 * sbar / path.duration:.1f} % of the path, joints "
                        f"{np.round(np.rad2deg(q), 1).tolist()} deg: a joint limit or a "
                        "singularity blocks the path")
            else:
                stalled_since = None
    except Exception as e:  # noqa: BLE001 — the caller keeps the log, then raises it
        return e
    if finished_at is not None:
        # Done, but never judged at rest: the run ends at its time limit, which would
        # otherwise read as the path's own time (independent robot side: 10 s more).
        why = station.DescribeNotAtRest(context)
        say(f"the path was done at t = {finished_at:.2f} s, but the arm was not judged at "
            f"rest by the time limit (t = {context.get_time():.2f} s"
            + (f": {why}" if why else "") + "): the run ends there")
    return None


def DescribeHoldsOnThePath(count: int, causes_before: dict[str, int],
                           causes_now: dict[str, int], latest: str | None,
                           state: SupervisorState = SupervisorState.kOk) -> str:
    """The line said of ``count`` holds that began on the path since the last such
    line: their number when more than one, each cause with its count when they had
    more than one cause (from the holds per cause before and now, HoldCauseCounts), and
    when and why the latest began; then, by the station's supervisor ``state`` now:
    the path goes on (kOk), nothing yet (kHolding: the hold may still become a stop, an
    outage without resume_after_silence), or that it became the station's stop."""
    new = {cause: n - causes_before.get(cause, 0) for cause, n in causes_now.items()
           if n > causes_before.get(cause, 0)}
    text = "the station held the arm on the path"
    if count > 1:
        text += f" ({count} holds"
        if len(new) > 1:
            text += ": " + FormatHoldCauses(new)
        text += ")"
    # (Never "goes on" before it has: the independent robot side read that, then the
    # stop.)
    if state == SupervisorState.kStopped:
        return f"{text}, the latest {latest}; the hold ended in the station's stop"
    if state == SupervisorState.kHolding:
        return f"{text}, the latest {latest}"
    return (f"{text}, the latest {latest}; the path goes on from where its command "
            "stopped")


def SupervisorStateOf(built: PathFollowingDiagram, root_context) -> SupervisorState:
    """The station's ``supervisor_state`` (the simulated station's is always kOk)."""
    station = built.station
    return SupervisorState(int(round(station.GetOutputPort("supervisor_state").Eval(
        station.GetMyContextFromRoot(root_context))[0])))


def StopIfRequested(stop_requested, built: PathFollowingDiagram, context) -> None:
    """Raises RunInterrupted (with the signal's number) once ``stop_requested()`` says so."""
    requested = stop_requested()
    if not requested:
        return
    number = None if requested is True else int(requested)
    what = signal.Signals(number).name if number else "a stop request"
    sbar = built.projector.get_sbar_c_output_port().Eval(
        built.projector.GetMyContextFromRoot(context))[0]
    raise RunInterrupted(
        f"{what} at {100 * sbar / built.path.duration:.1f} % of the path", number)


def TimeLimit(built: PathFollowingDiagram, scenario: Scenario, start_time: float,
              held: float = 0.0, planned: PlannedSpeed | None = None) -> float:
    """When a run that has not finished is called off: path duration, ramps, margin, or
    the ``planned`` duration (PlanSpeed: a speed plan far below v, a long ramp) and the
    margin if that is longer; the scheduled stall and pushes; plus ``held``, the time the
    station's holds have cost so far (s: a hold is not progress), that at most as long
    again as the rest (a run held for longer than it was allowed to take has not
    recovered from its holds)."""
    allowed = AllowedRunTime(scenario, built.path.duration,
                             built.controller.speed_profile.ramp_time,
                             None if planned is None else planned.duration,
                             built.plan.approach_time)
    return start_time + allowed + min(max(float(held), 0.0), allowed)


def TimeLimitError(built: PathFollowingDiagram, scenario: Scenario, context, *,
                   start_time: float, limit: float, held: float = 0.0,
                   capped: bool = False) -> RuntimeError:
    """The failure of a path not done by its time limit ``limit``, naming what it was
    made of and time_margin."""
    path = built.path
    sbar = built.projector.get_sbar_c_output_port().Eval(
        built.projector.GetMyContextFromRoot(context))[0]
    hold = (f", plus {held:.2f} s the station held the arm"
            + (" (counted up to as long again as the rest)" if capped else ""))
    return RuntimeError(
        f"time limit: the path was not done {limit - start_time:.2f} s after its start "
        f"({100 * sbar / path.duration:.1f} % of it): its {path.duration:.2f} s (or the "
        f"speed plan's duration if longer), twice the speed profile's "
        f"{built.controller.speed_profile.ramp_time:.2f} s ramp, "
        f"{built.plan.approach_time:.2f} s for the approach from the start and time_margin "
        f"{scenario.time_margin:g} s{hold}; the run is called off (a larger time_margin "
        "gives a slow arm more time)")


def CollectRun(built: PathFollowingDiagram, scenario: Scenario, context, *, out: Path | None,
               meshcat, wall_s: float, error: Exception | None,
               save_figures: bool = True,
               station_metrics: dict | None = None,
               planned: PlannedSpeed | None = None) -> SimulationResult:
    """Keeps what the run logged and writes its outputs into ``out`` (metrics.json
    first, it is small; log.npz, once: every row with its ``phase``, as the streamed
    log.csv; meshcat.html; the figures: the metrics, figures and the result's log are the
    path's rows), also for a run that stopped early; raises SimulationError for one that
    did. ``station_metrics`` (e.g. what the EGM loop counted) are added to the metrics as
    they are; ``planned`` is the run's PlanSpeed when it was made before the run (else
    it is made here).

    Each output is written to a temporary name in ``out`` and renamed into place
    (AtomicOutput), so a full disk leaves no torn file under an output's name. A file
    that cannot be written (OSError) does not stop the others; the result's (or the
    SimulationError's) ``write_failures`` has one line for each error, naming the files
    and the error, and ``files`` only what was written (not a log.csv that stopped
    streaming or was removed during the run: ``output_warnings`` says the latter)."""
    path = built.path
    recorder = built.recorder
    recorder.Close()
    run_log = dict(simulated_s=context.get_time() - _RecordingStart(built), wall_s=wall_s,
                   travel_axis_E=scenario.controller.travel_axis_E,
                   approach_axis_E=scenario.controller.approach_axis_E,
                   tick_compute_s=built.diff_ik.tick_compute_times())
    # The metrics and figures are the path's rows; log.npz has every row, the approach's
    # (a `run`'s move to the start) first, each with its phase, as log.csv has them:
    # written once, here.
    log = recorder.MakeRunLog(**run_log)
    saved = (recorder.MakeRunLog(**run_log, phase=None)
             if recorder.num_rows(PHASE_APPROACH) else log)
    outputs = _Outputs(out)
    csv_removed = False
    if out is not None and recorder.csv_filename is not None:
        if recorder.write_error is not None:
            outputs.failures.append(recorder.write_error)
            if recorder.csv_filename.is_file():
                # Cut to its last whole row, the only record if nothing else can be
                # written (a full disk: "nothing was written", an independent robot side).
                outputs.partial = recorder.csv_filename.name
        elif recorder.csv_removed or not recorder.csv_filename.is_file():
            csv_removed = True
        else:
            outputs.files.append(recorder.csv_filename)
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    # Metrics and figures, also of a run that stopped early (they show where and how).
    try:
        metrics, tracked = _RunMetrics(built, scenario, context, log, error,
                                       station_metrics, planned)
    except BaseException:
        # The log is kept whatever fails after the run.
        outputs.Write("log.npz", saved.SaveNpz, atomic=False)
        raise
    if metrics is not None:
        outputs.Write("metrics.json", lambda filename: WriteMetrics(metrics, filename))
    outputs.Write("log.npz", saved.SaveNpz, atomic=False)
    if csv_removed:
        outputs.warnings.append(
            f"{recorder.csv_filename} was removed during the run (what was written to it "
            "is lost); " + ("log.npz has every row" if out / "log.npz" in outputs.files
                            else "log.npz could not be written either"))
    if meshcat is not None:
        outputs.Write("meshcat.html", lambda filename: Path(filename).write_text(
            meshcat.StaticHtml(), encoding="utf-8"))
    if metrics is not None and save_figures and tracked:
        outputs.WriteFigures(log, path, metrics)
    if error is not None:
        raise SimulationError(
            f"the run stopped at t = {context.get_time():.3f} s: {error}"
            + (f" ({outputs.DescribeWritten()} in {out})" if out is not None else ""),
            log=log, metrics=metrics, write_failures=outputs.failures,
            output_warnings=outputs.warnings) from error
    return SimulationResult(log=log, metrics=metrics, built=built, files=outputs.files,
                            write_failures=outputs.failures,
                            output_warnings=outputs.warnings)


def _FirstPushAt(scenario) -> float | None:
    """When the scenario's first push begins, s (its ``at``: the time of the log), or
    None for a run without pushes."""
    pushes = getattr(scenario.disturbances, "pushes", None) or []
    return min(push.at for push in pushes) if pushes else None


def _RunMetrics(built, scenario, context, log, error, station_metrics, planned):
    """CollectRun's metrics (None when there is nothing to judge) and whether the path
    was tracked (three rows or more: the figures are drawn)."""
    profile = built.controller.speed_profile
    metrics = None
    tracked = len(log.t) >= 3
    if tracked:
        # Three time constants of the converging path: the approach is then 95 % done.
        metrics = ComputeMetrics(log, built.path,
                                 stopping_distance=profile.stopping_distance,
                                 settle_time=3.0 / abs(scenario.controller.beta_s),
                                 command_latency=built.plan.station.latency,
                                 stopping_speed=profile.stopping_speed,
                                 ramp_out_lead=getattr(built.controller, "latency_lead", 0.0),
                                 disturbed_at=_FirstPushAt(scenario))
        metrics.update(JointSpeedExcess(log, built.limits.velocity,
                                        span=JOINT_SPEED_SPAN))
    elif error is not None or station_metrics:
        # Stopped before the path (e.g. a fault during the move to the start): no
        # tracking to judge, but what stopped it and what the station counted.
        metrics = MetricsWithoutPath(len(log.t), "the run stopped before the path")
    if metrics is not None:
        if error is not None:
            metrics["error"] = f"stopped at t = {context.get_time():.3f} s: {error}"
        if station_metrics:
            metrics.update(station_metrics)
        # Why the tool ran slower than asked, if it did (the speed profile or a limit).
        planned = planned or PlanSpeed(built, scenario)
        metrics["speed_planned_max_mps"] = planned.peak
        metrics["speed_cap"] = planned.cap
        metrics["speed_fastest_constant_mps"] = planned.fastest_constant
        metrics["speed_drops"] = list(planned.drops)
        metrics["speed_drop_stretches"] = [dict(d) for d in planned.drop_stretches]
        # A run stopped on request (RunInterrupted: a signal) says so.
        metrics["interrupted"] = bool(getattr(error, "interrupted", False))
    return metrics, tracked


class _Outputs:
    """The files CollectRun writes into ``out`` (None: none), each whole or not at all,
    and what could not be written: one failure line per error, naming its files."""

    def __init__(self, out: Path | None):
        self.out = out
        self.files: list[Path] = []
        self.failures: list[str] = []
        self.warnings: list[str] = []
        # An output kept in part (log.csv cut at its write error), named by DescribeWritten.
        self.partial: str | None = None
        # Error text -> (its line's index in failures, the names it kept from being
        # written, in order).
        self._failed: dict[str, tuple[int, list[str]]] = {}

    def Write(self, name: str, write, *, atomic: bool = True) -> None:
        """write(filename) makes out/name (at a temporary name, renamed into place;
        ``atomic`` False: ``write`` does that itself, as RunLog.SaveNpz)."""
        if self.out is None:
            return
        target = self.out / name
        try:
            if atomic:
                with AtomicOutput(target) as temporary:
                    write(temporary)
            else:
                write(target)
        except OSError as e:
            self._Failed([name], e)
            return
        self.files.append(target)

    def WriteFigures(self, log, path, metrics) -> None:
        """SaveFigures into a temporary folder in out, then each whole figure renamed
        into place (SaveFigures writes at fixed names, so a full disk tore the one it
        was writing)."""
        if self.out is None:
            return
        failure = None
        try:
            folder = Path(tempfile.mkdtemp(dir=self.out,
                                           prefix=f"{TEMPORARY_PREFIX}figures."))
        except OSError as e:
            self._Failed(list(FIGURE_NAMES), e)
            return
        try:
            try:
                SaveFigures(log, path, folder, metrics=metrics)
            except OSError as e:
                failure = e
            missing = []
            for name in FIGURE_NAMES:
                figure = folder / name
                try:
                    if not _WholePng(figure):
                        missing.append(name)
                        continue
                    with open(figure, "rb+") as file:
                        os.fsync(file.fileno())
                    os.replace(figure, self.out / name)
                except OSError as e:
                    failure = failure or e
                    missing.append(name)
                    continue
                self.files.append(self.out / name)
            if missing:
                self._Failed(missing, failure or OSError(errno.EIO, "not written"))
        finally:
            shutil.rmtree(folder, ignore_errors=True)

    def _Failed(self, names: list[str], error: OSError) -> None:
        reason = error.strerror or str(error)
        if not self.out.is_dir():
            reason += ": the folder was removed during the run"
        if reason not in self._failed:
            self._failed[reason] = (len(self.failures), [])
            self.failures.append("")
        # One line per error, in the order the errors came.
        index, failed = self._failed[reason]
        failed += names
        self.failures[index] = f"{self.out}: cannot write {', '.join(failed)} ({reason})"

    def DescribeWritten(self) -> str:
        """"log.csv, log.npz, metrics.json and the figures are", naming what was
        written; "nothing was written" when nothing was."""
        written = {f.name for f in self.files}
        # In OUTPUT_FILES's order (log.csv, log.npz, metrics.json), whatever the order
        # they were written in.
        names = [name if name != self.partial else f"{name} (up to its write error)"
                 for name in ("log.csv", "log.npz", "metrics.json", "meshcat.html")
                 if name in written or name == self.partial]
        if written & set(FIGURE_NAMES):
            names.append("the figures")
        if not names:
            return "nothing was written"
        listed = (names[0] if len(names) == 1
                  else f"{', '.join(names[:-1])} and {names[-1]}")
        return listed + (" is" if len(names) == 1 and names[0] != "the figures"
                         else " are")


# The last chunk of a whole PNG file (its IEND chunk, with its CRC).
_PNG_END = b"IEND\xaeB`\x82"


def _WholePng(filename: Path) -> bool:
    """Whether ``filename`` is a PNG written to its end (a write that failed stops
    before its IEND chunk)."""
    try:
        with open(filename, "rb") as file:
            file.seek(0, os.SEEK_END)
            if file.tell() < len(_PNG_END):
                return False
            file.seek(-len(_PNG_END), os.SEEK_END)
            return file.read() == _PNG_END
    except OSError:
        return False


def _RecordingStart(built: PathFollowingDiagram) -> float:
    # Simulated time covered by the log: from its first row (after any joint move).
    rows = built.recorder.num_rows()
    return built.recorder.first_time() if rows else 0.0


def SimulateScenario(scenario: Scenario, *, out_dir: str | Path | None = None,
                     meshcat=None, base_dir: str | Path | None = None,
                     path: DesiredPath | None = None, progress=None,
                     save_figures: bool = True, stop_requested=None,
                     live: bool = False, make_controller=None,
                     out_name: str = "output folder") -> SimulationResult:
    """Simulates ``scenario`` until the tool has stopped at the path end (or the time
    allowed runs out), then writes into ``out_dir`` (when given): ``metrics.json``,
    ``log.npz``, ``log.csv`` (streamed during the run), the figures and, with a Meshcat,
    ``meshcat.html``. The outputs of an earlier run in ``out_dir`` are removed once the
    run is planned and built, right before it starts (PendingOutputs), so none is left
    beside this run's, and a run refused before it moves (a bad points file or
    scenario value, an unreachable start or path) leaves them as they were; the
    removal is said through ``progress`` ("``out_name`` OUT: removed the earlier
    run's ...").

    ``progress`` is a callable taking one line of text (e.g. ``print``), or None.
    ``stop_requested`` is a callable returning a signal number once a stop is requested
    (SIGINT/SIGTERM handlers set it, see cli.StopFlag): the run then stops, writes what
    it has (metrics with ``"interrupted": true``) and raises SimulationError from
    RunInterrupted.
    ``live`` (with a Meshcat): the run is drawn as it goes, at real time, for someone
    watching the Meshcat page (otherwise it runs as fast as it can and the scene is
    published as a recording at the end).
    ``path`` (a DesiredPath) replaces everything ``scenario.path`` says: its source and
    generator arguments, its tolerance, its speed (the path's own speed is the run's:
    ``path.speed`` of the scenario is ignored) and use_normals (the path's own normals,
    or none, are used); its points are in W as given.
    ``make_controller``: a callable (scenario, plan) -> PathController that makes the
    run's controller instead of the one ``scenario.controller.scheme`` names
    (BuildPathFollowingDiagram says its contract).
    """
    if StationProfileOf(scenario).robot_driven:
        raise ScenarioError(
            f"simulate needs a !SimEgmStation station, the scenario has "
            f"!{type(scenario.station).__name__}: use `drake-pathfollow run` for the robot")
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        CheckOutputFolder(out_dir, name=out_name,
                          inputs=RunInputs(scenario, base_dir, path))
    say = progress or (lambda line: None)

    # 1. Plan the run: this reads the points, checks the start pose and that the whole
    #    path is reachable. Only then are the earlier run's outputs removed (a run
    #    refused before it moves leaves the folder as it was), and the loop built.
    #    A stop signal until then ends the run at once, the folder as it was.
    with Preparing(stop_requested, "the run was being planned"):
        plan = PlanRun(scenario, path, base_dir=base_dir)
    if out is None:
        with Preparing(stop_requested, "the run was being built"):
            built = BuildPathFollowingDiagram(scenario, meshcat=meshcat, path=path,
                                              base_dir=base_dir, plan=plan,
                                              make_controller=make_controller)
    else:
        with PendingOutputs(out, name=out_name) as pending:
            with Preparing(stop_requested, "the run was being built"):
                built = BuildPathFollowingDiagram(
                    scenario, meshcat=meshcat, path=path, base_dir=base_dir, plan=plan,
                    csv_filename=out / "log.csv", make_controller=make_controller)
            removed = pending.Clear()
        if removed:
            say(f"{out_name} {out}: removed the earlier run's {', '.join(removed)}")
    say(DescribePath(built.path))
    planned = SaySpeedCap(built, scenario, say)
    # A log.csv that cannot be written (a full disk) does not stop a simulation: nothing
    # moves on it, the rows are kept for log.npz, and the run exits 1 for it at the end.
    built.recorder.SetOnWriteError(
        lambda why: say(f"warning: {why}; the simulation goes on (it exits 1 for this)"))

    # 2. Start at rest at the start pose.
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    built.SetInitialConditions(context)
    if meshcat is not None:
        DrawPath(meshcat, built.path)
        meshcat.StartRecording(set_visualizations_while_recording=live)
    if live and meshcat is not None:
        simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()

    # 3. Run until the controller has stopped at the end and the arm has settled (or a
    #    stop is requested).
    wall_start = time.perf_counter()
    limit = TimeLimit(built, scenario, 0.0, planned=planned)
    error = FollowPath(built, simulator, start_time=0.0, time_limit=limit, say=say,
                       stop_requested=stop_requested)
    if error is None and not built.controller.get_finished_output_port().Eval(
            built.controller.GetMyContextFromRoot(context))[0] > 0.5:
        # The time ran out (it stopped the run without a word).
        error = TimeLimitError(built, scenario, context, start_time=0.0, limit=limit)
    wall_s = time.perf_counter() - wall_start

    # 4. Whatever happened, keep what was logged and write the outputs.
    return CollectRun(built, scenario, context, out=out, meshcat=meshcat, wall_s=wall_s,
                      error=error, save_figures=save_figures, planned=planned)
