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
from drake_pathfollow.control.speed_profile import SpeedProfile
from drake_pathfollow.diagram import BuildPathFollowingDiagram, PathFollowingDiagram
from drake_pathfollow.egm.driven_loop import RunInterrupted
from drake_pathfollow.egm.supervisor import FormatHoldCauses, SupervisorState
from drake_pathfollow.path import DesiredPath
from drake_pathfollow.planning.plan_run import AllowedRunTime, PathSpeedLimit, PlanRun
from drake_pathfollow.runs.stop_signals import Preparing
from drake_pathfollow.scenario import Scenario, ScenarioError, ScenarioPointsFile
from drake_pathfollow.station.profile import StationProfileOf
from drake_pathfollow.systems.differential_ik import DifferentialIKStatus
from drake_pathfollow.systems.run_recorder import PHASE_APPROACH

# Simulated time between progress reports and between checks for the end of the run, s.
_CHUNK = 0.25
# A run whose motion the diff IK has scaled below this α for this long is stopped.
_STALLED_ALPHA = 1e-3
_STALL_TIME = 1.0


# Every file a run writes into its output folder (simulate and run): what
# PendingOutputs.Clear removes as a new run starts, so that none of an earlier run's is
# left beside the new one's. Nothing else in the folder is touched.
OUTPUT_FILES = ("metrics.json", "log.npz", "log.csv", "meshcat.html", *FIGURE_NAMES)
# Speed drops said before a run (all of them are in metrics.json).
_DROPS_SAID = 5
# Steps of the speed preview (PlannedSpeed) at most.
_PREVIEW_STEPS = 5000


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


def CheckOutputFolder(out: str | Path, *, name: str = "output folder",
                      inputs=()) -> None:
    """Checks, before any work and without changing anything, that ``out`` can take a
    run's outputs: a folder (or one that can be created: its nearest existing parent a
    folder) where files can be written, with no folder at an output's name and none of
    ``inputs`` ((what, path) pairs: the points file, the scenario file) at one: the run
    would overwrite it (new-user QA: ``--points log.csv --out .`` replaced the scan with
    the run's log). Raises ValueError naming ``name`` (e.g. "--out") and the folder when
    it cannot be used."""
    if str(out).strip() == "":
        raise ValueError(f"{name} is empty: name the folder for the outputs (e.g. out/run)")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{name} {out}: exists and is not a folder")
    existing = out
    while not (existing.exists() or existing.is_symlink()):
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{name} {out}: cannot create the folder ({existing} is not a "
                         "folder)")
    try:
        # A write, not os.access: root passes os.access on a read-only mount. (A probe
        # removed at once: the folder is left as it was.)
        with tempfile.NamedTemporaryFile(dir=existing, prefix=".drake-pathfollow-probe-"):
            pass
    except OSError as e:
        what = "write there" if existing == out else "create the folder"
        raise ValueError(f"{name} {out}: cannot {what} ({e.strerror})") from None
    if existing == out:
        for filename in OUTPUT_FILES:
            target = out / filename
            if target.is_dir() and not target.is_symlink():
                raise ValueError(f"{name} {out}: {filename} there is a folder, not an "
                                 "output of this tool; move it away or choose another "
                                 "--out")
            for what, path in inputs:
                if path is not None and target.exists() and Path(path).exists() and (
                        os.path.samefile(target, path)):
                    raise ValueError(
                        f"{name} {out}: {filename} there is the run's {what} ({path}), "
                        "which the run would overwrite: choose another --out, or rename "
                        "the file")


def RunInputs(scenario: Scenario, base_dir=None, path=None) -> list:
    """The files a run reads that an output could overwrite, as CheckOutputFolder's
    ``inputs``: the points file of a file-sourced path (none when ``path`` is given)."""
    if path is not None:
        return []
    return [("points file", ScenarioPointsFile(scenario, base_dir))]


# Where PendingOutputs keeps an earlier run's log.csv while a new run is made ready.
_PREVIOUS_LOG_CSV = f"{TEMPORARY_PREFIX}previous.log.csv"


class PendingOutputs:
    """The output folder of a run that may still be refused before it moves (the
    scenario, the points file, the plan, the robot's connection): the earlier run's
    outputs are kept until :meth:`Clear`, called once motion is about to start.

    Made (CheckOutputFolder's checks, then the folder created if need be) before the
    loop is built: the recorder then opens a new log.csv, so the earlier run's log.csv
    is first set aside (renamed to a temporary name in the folder). :meth:`Restore`
    (also on leaving a ``with`` block without Clear) puts the folder back as it was:
    the earlier log.csv back in place (or the new, empty one removed when there was
    none), and the folder removed again if it was made here and is empty. A process
    killed in between leaves the earlier log.csv at the temporary name, which the next
    run's Clear removes with the other leftovers.

    A run about to start calls Clear (the earlier outputs removed, their names
    returned); one refused calls Restore (``with`` does it on an exception)."""

    def __init__(self, out: str | Path, *, name: str = "output folder"):
        self.out = Path(out)
        self.name = name
        self._done = False
        CheckOutputFolder(self.out, name=name)
        # The folders made here, deepest first (removed again by Restore when empty).
        self._created = []
        missing = self.out
        while not (missing.exists() or missing.is_symlink()):
            self._created.append(missing)
            missing = missing.parent
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ValueError(f"{name} {self.out}: cannot create the folder "
                             f"({e.strerror})") from None
        self._lock = _LockFolder(self.out, name)
        log_csv = self.out / "log.csv"
        self._set_aside = None
        if log_csv.is_symlink() or log_csv.exists():
            aside = self.out / _PREVIOUS_LOG_CSV
            try:
                os.replace(log_csv, aside)
            except OSError as e:
                raise ValueError(f"{name} {self.out}: cannot move the earlier run's "
                                 f"log.csv aside ({e.strerror})") from None
            self._set_aside = aside

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        if not self._done:
            self.Restore()

    def Clear(self) -> list[str]:
        """Motion is about to start: removes the OUTPUT_FILES an earlier run left (the
        log.csv set aside included; not the new run's log.csv) and the partial files of
        a killed run, nothing else. Returns the names removed (OUTPUT_FILES's order,
        then the leftovers); raises ValueError naming the file that cannot be removed.
        Once Clear or Restore has been called, it does nothing (returns [])."""
        if self._done:
            return []
        self._done = True
        removed = []
        for filename in OUTPUT_FILES:
            if filename == "log.csv":
                if self._set_aside is not None:
                    _Remove(self._set_aside, self.name, self.out, "log.csv")
                    removed.append(filename)
                continue
            target = self.out / filename
            if not (target.is_symlink() or target.exists()):
                continue
            _Remove(target, self.name, self.out, filename)
            removed.append(filename)
        removed += _RemoveLeftovers(self.out, self.name)
        return removed

    def Restore(self) -> None:
        """The run was refused before it moved: the folder as it was (never raises).
        Once Clear or Restore has been called, it does nothing."""
        if self._done:
            return
        self._done = True
        log_csv = self.out / "log.csv"
        try:
            if self._set_aside is not None:
                os.replace(self._set_aside, log_csv)
            elif log_csv.is_file() and not log_csv.is_symlink():
                # The new run's: its header at most.
                log_csv.unlink()
        except OSError:
            pass
        for folder in self._created:
            try:
                folder.rmdir()
            except OSError:
                break


# A run holds its output folder locked (flock on the folder itself, no file left
# behind) while it may write there: a second run into the same --out removed the
# first's log.csv mid-run and overwrote all it had written, neither saying a word (a
# new user's hands). The lock goes with the process, however it ends.
def _LockFolder(out: Path, name: str):
    """The open, locked descriptor of ``out`` (kept open while the run may write);
    ValueError when another run holds it. Where locks are not supported (another OS, a
    file system without them), None: the run goes on unlocked."""
    try:
        import fcntl
    except ImportError:
        return None
    try:
        descriptor = os.open(out, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(descriptor)
        raise ValueError(f"{name} {out}: another run is writing there (simulate or run "
                         "into the same folder): wait for it to end, or give another "
                         "--out") from None
    except OSError:
        os.close(descriptor)
        return None
    return _HeldLock(descriptor)


class _HeldLock:
    """An open descriptor whose lock lasts as long as this object."""

    def __init__(self, descriptor: int):
        self._descriptor = descriptor

    def __del__(self):
        try:
            os.close(self._descriptor)
        except OSError:
            pass


def _Remove(target: Path, name: str, out: Path, filename: str) -> None:
    if target.is_dir() and not target.is_symlink():
        raise ValueError(f"{name} {out}: {filename} there is a folder, not an output "
                         "of this tool; move it away or choose another --out")
    try:
        target.unlink()
    except OSError as e:
        raise ValueError(f"{name} {out}: cannot remove the earlier run's {filename} "
                         f"({e.strerror})") from None


def _RemoveLeftovers(out: Path, name: str) -> list[str]:
    # What a run killed while writing its outputs left at temporary names (AtomicOutput,
    # the figures' folder): this tool's by their prefix, and never a whole output.
    removed = []
    for leftover in sorted(out.glob(f"{TEMPORARY_PREFIX}*")):
        try:
            if leftover.is_dir() and not leftover.is_symlink():
                shutil.rmtree(leftover)
            else:
                leftover.unlink()
        except OSError as e:
            raise ValueError(f"{name} {out}: cannot remove the partial file {leftover.name} "
                             f"an earlier run left ({e.strerror})") from None
        removed.append(leftover.name)
    return removed


def PrepareOutputFolder(out: str | Path, *, name: str = "output folder") -> list[str]:
    """Makes ``out`` ready for a run's outputs at once: creates it, checks that files can
    be written there, and removes the OUTPUT_FILES an earlier run left (and nothing
    else). Returns the names removed; raises ValueError naming ``name`` (e.g. "--out")
    and the folder when it cannot be used.

    This clears the folder before anything is known to run: a run that may still be
    refused (inputs, plan, connection) keeps the earlier outputs with PendingOutputs,
    and clears them (PendingOutputs.Clear) only once motion is about to start."""
    return PendingOutputs(out, name=name).Clear()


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
    # How long the replayed command takes to the path end, ramps and limits included, s.
    duration: float | None = None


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
    span = TimeLimit(built, scenario, 0.0) + length / max(lowest, 1e-3 * v)
    *_, duration = Replay(max(built.plan.period, span / _PREVIEW_STEPS), span)
    peak, bound, at, duration = Replay(max(built.plan.period, duration / _PREVIEW_STEPS),
                                       span)
    known = dict(fastest_constant=limit.fastest_constant_speed,
                 drops=tuple(drop.Describe() for drop in limit.drops)) if isinstance(
                     limit, PathSpeedLimit) else {}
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
        names = [name for name in ("log.csv", "log.npz", "metrics.json", "meshcat.html")
                 if name in written]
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
