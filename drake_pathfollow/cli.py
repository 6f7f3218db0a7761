"""The ``drake-pathfollow`` command line."""

import argparse
import contextlib
import dataclasses
import math
import os
import signal
import sys
import warnings
from pathlib import Path

from drake_pathfollow.control.travel import HEADING_POLICIES, TRAVEL_MODES
from drake_pathfollow.models import ROBOT_NAMES
from drake_pathfollow.runs.stop_signals import (
    ROBOT_IGNORED_SIGNALS, ROBOT_STOP_SIGNALS, STOP_SIGNALS)
from drake_pathfollow.runs.unblocked_output import UnblockedOutput
from drake_pathfollow.scenario import (
    CONTROLLER_SCHEMES, CheckScenario, LoadScenario, Scenario, ScenarioError,
    ScenarioPointsFile, ScenarioWarningsOnce)
from drake_pathfollow.spelled_units import SpelledWithUnit


# --points-frame's choices: a points file in the world frame W, or in the workpiece
# frame P (path.in_workpiece_frame).
POINTS_FRAMES = ("world", "workpiece")


def _AddRunOptions(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", type=Path,
                        help="scenario YAML file, or the name of a shipped scenario "
                             "(blade_sanding, helix, gear_chamfer, ...; default: the "
                             "built-in default scenario)")
    parser.add_argument("--points", type=Path,
                        help="control points, CSV (x, y, z[, nx, ny, nz]) or .npy, metres, "
                             "in the frame --points-frame says; replaces the scenario's "
                             "path (the file's normals, if it has them, orient the tool, "
                             "whatever the scenario's path.use_normals)")
    parser.add_argument("--points-frame", choices=POINTS_FRAMES,
                        help="the frame of the points file (--points, or the scenario's "
                             "path.file): world (W), or workpiece (P, placed by the "
                             "scenario's X_WP); default the scenario's "
                             "path.in_workpiece_frame, world without a scenario")
    parser.add_argument("--speed", type=_Speed,
                        help="tool speed along the path, m/s (0.01 for 10 mm/s)")
    parser.add_argument("--smoothing", type=_Length, metavar="M",
                        help="average the control points over this length, metres, before "
                             "the path is built through them (path.smoothing: 0.003 for "
                             "3 mm; for a scan's noise; 0 through every point)")
    parser.add_argument("--robot", choices=ROBOT_NAMES, help="robot model")
    parser.add_argument("--start-offset", type=float, nargs=3, metavar=("DX", "DY", "DZ"),
                        help="start the tool this far from the path start, metres in W")
    parser.add_argument("--travel", choices=TRAVEL_MODES,
                        help="how the tool travels (controller.travel): tool_plane "
                             "translates along the path within the tool's plane, "
                             "tool_axis along the tool's own travel axis (eq. 12)")
    parser.add_argument("--heading", choices=HEADING_POLICIES,
                        help="tool_plane's heading about the approach axis "
                             "(controller.heading)")
    parser.add_argument("--direction-law", choices=("theta_psi", "sphere"),
                        help="direction law of the controller (tool_axis)")
    parser.add_argument("--scheme", choices=CONTROLLER_SCHEMES,
                        help="path controller: the converging path, or a baseline to "
                             "compare it with (controller.scheme)")
    parser.add_argument("--out", type=_OutFolder, default=Path("out/run"),
                        help="output folder (default: out/run)")


def _OutFolder(text: str) -> Path:
    # Path("") is the current folder: an empty --out (an unset shell variable) would
    # write, and clear, the outputs there.
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty: name the folder for the outputs "
                                         "(e.g. out/run)")
    return Path(text)


def _NumberWithoutUnit(text: str, *, what: str, option: str, si_unit: str,
                       example: str) -> float:
    """An option's number; one written with a unit of ``si_unit``'s quantity is refused
    saying what to write, not with argparse's bare "invalid float value"."""
    try:
        return float(text)
    except ValueError:
        pass
    spelled = SpelledWithUnit(text, si_units=(si_unit,))
    if spelled is not None:
        raise argparse.ArgumentTypeError(
            f"{what}, without its unit: {option} {spelled.si_value:g} for {text}")
    raise argparse.ArgumentTypeError(f"{what} ({example}), got {text!r}")


def _Speed(text: str) -> float:
    """--speed's value: a number of m/s (10mm/s refused saying what to write)."""
    return _NumberWithoutUnit(text, what="the speed is a number of m/s", option="--speed",
                              si_unit="m/s",
                              example="0.01 for 10 mm/s")


def _Length(text: str) -> float:
    """--smoothing's value: a number of metres (3mm refused saying what to write)."""
    return _NumberWithoutUnit(text, what="the length is a number of metres",
                              option="--smoothing", si_unit="m",
                              example="0.003 for 3 mm")


def _Seconds(text: str) -> float:
    """--connect-timeout's value: a finite number of seconds > 0 (nan or inf waited for
    ever, -1 failed at once saying "within -1 s")."""
    value = _NumberWithoutUnit(text, what="the time is a number of seconds",
                               option="--connect-timeout", si_unit="s", example="5")
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got "
                                         f"{text!r}")
    return value


def ScenarioFromArguments(args) -> tuple[Scenario, Path | None]:
    """The scenario the options describe, and the folder its relative files are in.

    Raises ScenarioError (or ValueError) naming the file, key or option for anything
    that cannot run, the points file included (checked here, before any work). A
    ScenarioWarning is said once, with the file's name, though the file is checked as it
    loads and again with the options (ScenarioWarningsOnce)."""
    with ScenarioWarningsOnce():
        return _ScenarioFromArguments(args)


def _ScenarioFromArguments(args) -> tuple[Scenario, Path | None]:
    from drake_pathfollow.path.points_io import CheckPointsFile

    from drake_pathfollow.models import (
        CheckModelFiles, ShippedScenarioFile, ShippedScenarioNames)

    base_dir = None
    if args.scenario is not None:
        scenario_file = args.scenario
        if not (scenario_file.exists() or scenario_file.is_symlink()):
            # A shipped scenario by its name (`simulate helix`), as the README lists them.
            scenario_file = ShippedScenarioFile(str(args.scenario))
            if scenario_file is None and args.start_offset is not None and _IsNumber(
                    str(args.scenario)):
                # argparse took a 4th value of --start-offset for the scenario.
                raise ScenarioError(
                    f"--start-offset takes exactly 3 values (DX DY DZ, m in W), and the "
                    f"one after them ({args.scenario}) was read as the scenario file; "
                    f"give 3: --start-offset "
                    f"{' '.join(f'{x:g}' for x in args.start_offset)}")
            if scenario_file is None:
                raise ScenarioError(
                    f"{args.scenario}: no such scenario file, nor a shipped scenario of "
                    f"that name ({', '.join(ShippedScenarioNames())})")
            if Path(str(args.scenario)).suffix:
                # A file's name (blade_sanding.yaml), not a shipped name: said, since a
                # user in another folder than the file's gets the shipped job, which may
                # not be the one meant (new-user audit: exit 0, not a word).
                print(f"scenario: no file {args.scenario} in {Path.cwd()}: the shipped "
                      f"scenario {scenario_file}", flush=True)
        # LoadScenario refuses what is not a regular file, by name.
        scenario = LoadScenario(filename=scenario_file)
        base_dir = scenario_file.resolve().parent
    else:
        scenario = Scenario()
    points_frame = getattr(args, "points_frame", None)
    args.normals_line = None
    if args.points is not None:
        # absolute(), not resolve(): a symlink keeps its own name (and format) in messages.
        # The frame is the scenario's (a scenario whose points are in P keeps them in P,
        # placed by its X_WP), world without one, unless --points-frame says.
        # The file's normals are used: they come with the points the user gave, and
        # path.use_normals false is a choice about the scenario's own path (helix:
        # its generator's radial normals), which --points replaces.
        if not scenario.path.use_normals and _FileHasNormals(args.points):
            args.normals_line = (
                f"points: the normals in {args.points.absolute()} orient the tool "
                f"(--points replaces the scenario's path, and its path.use_normals "
                f"false with it)")
        scenario.path = dataclasses.replace(
            scenario.path, source="file", file=str(args.points.absolute()),
            use_normals=True,
            in_workpiece_frame=(scenario.path.in_workpiece_frame
                                if args.scenario is not None else False))
        if args.scenario is None:
            scenario.workpiece = "none"
    if points_frame is not None:
        if scenario.path.source == "file":
            scenario.path = dataclasses.replace(
                scenario.path, in_workpiece_frame=points_frame == "workpiece")
        else:
            warnings.warn(f"--points-frame {points_frame} is for a points file (--points, "
                          f"or path.source file); the path is generated "
                          f"({scenario.path.source}), always in the workpiece frame: the "
                          "option changes nothing")
    if args.speed is not None:
        scenario.path = dataclasses.replace(scenario.path, speed=args.speed)
    smoothing = getattr(args, "smoothing", None)  # a Namespace made in code may lack it
    if smoothing is not None:
        scenario.path = dataclasses.replace(scenario.path, smoothing=smoothing)
    if args.robot is not None:
        scenario.robot = args.robot
    if args.start_offset is not None:
        scenario.start_offset = list(args.start_offset)
    for option in ("travel", "heading"):
        if getattr(args, option) is not None:
            scenario.controller = dataclasses.replace(
                scenario.controller, **{option: getattr(args, option)})
    if args.direction_law is not None:
        scenario.controller = dataclasses.replace(
            scenario.controller, direction_law=args.direction_law)
    if args.scheme is not None:
        scenario.controller = dataclasses.replace(scenario.controller, scheme=args.scheme)
    # An option the travel mode does not use would change nothing: say so.
    travel = scenario.controller.travel
    if args.heading is not None and travel != "tool_plane":
        warnings.warn(f"--heading {args.heading} is for travel tool_plane; with {travel} "
                      "the travel axis is the tool's, and the option changes nothing")
    if args.direction_law is not None and travel != "tool_axis":
        warnings.warn(f"--direction-law {args.direction_law} is for travel tool_axis; "
                      f"with {travel} it changes nothing")
    # The file's own values were checked as it loaded: what fails now, the options did.
    CheckScenario(scenario, where=(f"{args.scenario} with the command line's options"
                                   if args.scenario is not None else "<command line>"))
    # Before any work: a model file missing is a broken installation, said as one
    # (Drake's parser said it as a RuntimeError in the middle of the plan).
    CheckModelFiles(scenario.robot, scenario.tool, scenario.workpiece)
    points = ScenarioPointsFile(scenario, base_dir)
    if points is not None:
        where = "--points" if args.points is not None else f"{args.scenario}: path.file"
        try:
            CheckPointsFile(points)
        except ValueError as e:
            raise ScenarioError(f"{where}: {e}") from None
    return scenario, base_dir


def _IsNumber(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _FileHasNormals(filename: Path) -> bool:
    """Whether a points file has normal columns, from its first line of values (a CSV)
    or its header (.npy); False when it cannot be told (loading it says why)."""
    try:
        if filename.suffix.lower() == ".npy":
            import numpy as np

            shape = np.load(filename, mmap_mode="r").shape
            return len(shape) == 2 and shape[1] == 6
        with open(filename, "rb") as file:
            head = file.read(1 << 16).decode("utf-8-sig", errors="replace")
    except Exception:  # noqa: BLE001 — only a hint; LoadPoints says what is wrong
        return False
    for line in head.splitlines():
        fields = [field.strip() for field in line.split("#", 1)[0].split(",")]
        if fields and not fields[-1]:
            fields.pop()
        if fields:
            return len(fields) == 6
    return False


def PointsFrameLine(scenario: Scenario, base_dir: Path | None = None) -> str | None:
    """The line that says which file the points are read from (its absolute path: a
    scenario's path.file relative to the scenario's folder ``base_dir``, as it is read)
    and in which frame ("points: FILE read in the workpiece frame P, placed by X_WP
    ..."), or None for a generated path."""
    config = scenario.path
    if config.source != "file":
        return None
    filename = Path(config.file)
    if not filename.is_absolute():
        # "../scans/scan.csv" from the scenario's folder: its folder resolved (the
        # file's own name kept, a link's included), as the file is read.
        filename = (Path(base_dir or ".") / filename).absolute()
        filename = filename.parent.resolve() / filename.name
    # Without a model nothing checks the tool's side against the part (new-user audit:
    # --points without a scenario dropped the blade unsaid, and a path 5 mm inside where
    # the blade would be ran).
    unmodelled = ("; workpiece none: no part model to check the tool's side against "
                  "(a scenario with `workpiece:` gives one)"
                  if scenario.workpiece == "none" else "")
    if config.in_workpiece_frame:
        return (f"points: {filename} read in the workpiece frame P (placed by X_WP "
                f"translation {list(scenario.X_WP.translation)}, rpy "
                f"{list(scenario.X_WP.rpy)}; --points-frame world for W){unmodelled}")
    return (f"points: {filename} read in the world frame W (X_WP not applied; "
            f"--points-frame workpiece for P){unmodelled}")


# Points beyond which the path's build is said before it starts (LargePointsLine): 10**6
# points took 40 s (.npy) to 100 s (a 9-digit CSV) and GBs of memory (QA6), 10**5 10 to
# 18 s; from this many on the silence is long enough to look like a hang.
LARGE_POINTS = 200_000


def LargePointsLine(scenario: Scenario, base_dir: Path | None = None) -> str | None:
    """One line saying that the path's build takes a while, for a points file of more
    than LARGE_POINTS points (counted without parsing: a CSV's lines, a .npy's header);
    None otherwise, or when the file cannot be looked at (loading it says why)."""
    config = scenario.path
    if config.source != "file":
        return None
    filename = Path(config.file)
    if not filename.is_absolute() and base_dir is not None:
        filename = base_dir / filename
    try:
        if filename.suffix.lower() == ".npy":
            import numpy as np

            count, about = int(np.load(filename, mmap_mode="r").shape[0]), ""
        else:
            count, about = 0, "about "
            with open(filename, "rb") as file:
                while chunk := file.read(1 << 20):
                    count += chunk.count(b"\n")
    except Exception:  # noqa: BLE001 — only a hint; LoadPoints says what is wrong
        return None
    if count <= LARGE_POINTS:
        return None
    return (f"points: {about}{count:,} points in {filename}: building the path through "
            "them takes a while (a million took 40-180 s and up to 4.6 GB of memory "
            "on a 2-core machine); a scan this dense is quicker decimated")


def _SayPointsFrame(scenario: Scenario, base_dir: Path | None = None) -> None:
    """Prints the points file's frame (PointsFrameLine), a lift off the part, and that
    a large points file takes a while to build a path through (LargePointsLine)."""
    line = PointsFrameLine(scenario, base_dir)
    if line is not None:
        print(line, flush=True)
    large = LargePointsLine(scenario, base_dir)
    if large is not None:
        print(large, flush=True)
    lift = scenario.path.lift
    if lift:
        print(f"path: lifted {lift * 1e3:g} mm off the part along its normals "
              "(path.lift): the tool runs clear of the surface", flush=True)


def _CheckOut(args, scenario: Scenario, base_dir) -> None:
    """Checks --out before any work, changing nothing (the earlier run's outputs are
    removed only once the run is about to start: SimulateScenario): also that no input
    (the scenario file, the points file) is at an output's name there."""
    from drake_pathfollow.runs.output_folder import CheckOutputFolder, RunInputs

    inputs = RunInputs(scenario, base_dir)
    if args.scenario is not None and Path(args.scenario).is_file():
        inputs.append(("scenario file", Path(args.scenario)))
    CheckOutputFolder(args.out, name="--out", inputs=inputs)


def _StartMeshcat(live: bool):
    """Drake's Meshcat, which also records the run for meshcat.html; its "Meshcat
    listening for connections at ..." log line only for a live view (--meshcat): without
    one, that URL reads as a view of the run to look at."""
    import logging

    from pydrake.geometry import StartMeshcat

    if live:
        return StartMeshcat()
    # Drake's spdlog follows the Python "drake" logger's level (pydrake.common syncs it).
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(max(logging.WARNING, drake_log.getEffectiveLevel()))
    try:
        return StartMeshcat()
    finally:
        drake_log.setLevel(level)


def _Simulate(args, program: bool) -> int:
    scenario, base_dir = ScenarioFromArguments(args)
    # The earlier run's outputs stay until the run is planned (SimulateScenario).
    _CheckOut(args, scenario, base_dir)
    _SayPointsFrame(scenario, base_dir)
    if args.normals_line:
        print(args.normals_line, flush=True)
    # From here a signal only asks the run to stop: it then writes what it has.
    with StopFlag(restore=not program) as stop:
        from drake_pathfollow.runs.simulate import SimulateScenario

        # Meshcat serves on localhost; it also records the run for meshcat.html.
        meshcat = _StartMeshcat(live=args.meshcat)
        if args.meshcat:
            print(f"live view: {meshcat.web_url()}", flush=True)
        code = _RunAndReport(lambda: SimulateScenario(
            scenario, out_dir=args.out, meshcat=meshcat, base_dir=base_dir,
            progress=lambda line: print(line, flush=True), stop_requested=stop,
            live=args.meshcat, out_name="--out"))
        if args.meshcat and sys.stdin.isatty() and not stop():
            # The server ends with this process: keep the scene (and the recording's
            # replay slider) on view until the user is done with it.
            print(f"live view: {meshcat.web_url()} stays up (the recording replays the "
                  "run); press Enter to quit", flush=True)
            try:
                input()
            except (EOFError, KeyboardInterrupt):
                pass
        return code


def _InterruptedExitCode(error) -> int:
    """128 + the signal's number (130 SIGINT, 143 SIGTERM, 129 SIGHUP, 131 SIGQUIT), as
    a shell reports it."""
    signal_number = getattr(error, "signal_number", None) or signal.SIGINT
    return 128 + int(signal_number)


def _RunAndReport(run) -> int:
    """Runs ``run()`` and prints its summary: exit 0 when the path was completed, 1 when
    not or the run stopped, 2 when it could not start, 128 + the signal's number when a
    signal stopped it."""
    from drake_pathfollow.egm.driven_loop import RunInterrupted
    from drake_pathfollow.station.station_handle import RobotNotReady
    from drake_pathfollow.runs.simulate import SimulationError
    from drake_pathfollow.planning.start_pose import UnreachableError

    try:
        result = run()
    except (UnreachableError, RobotNotReady) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except RunInterrupted as e:
        print(f"interrupted: {e}", file=sys.stderr)
        return _InterruptedExitCode(e)
    except SimulationError as e:
        if isinstance(e.__cause__, RunInterrupted):
            print(f"interrupted: {e}", file=sys.stderr)
            _SayOutputProblems(*_OutputProblems(e))
            return _InterruptedExitCode(e.__cause__)
        print(f"error: {e}", file=sys.stderr)
        _SayOutputProblems(*_OutputProblems(e))
        return 1
    except OSError as e:
        # A file that could not be read or written (e.g. log.csv opened as the loop is
        # built): one line naming it, not a traceback.
        print(f"error: {DescribeOSError(e)}", file=sys.stderr)
        return 1
    PrintSummary(result.metrics, result.files)
    _SayOutputProblems(result.write_failures, result.output_warnings)
    if result.write_failures:
        return 1
    return 0 if result.metrics.get("path_completed") else 1


def DescribeOSError(error: OSError) -> str:
    """"FILE: No space left on device", or the error as it is when it names no file."""
    if error.filename is None:
        return str(error)
    return f"{error.filename}: {error.strerror or error}"


def _OutputProblems(error) -> tuple[list[str], list[str]]:
    """(write_failures, output_warnings) of a SimulationError, or of the one it was
    raised while handling (RunScenario raises its own, naming how far the path got,
    from CollectRun's)."""
    from drake_pathfollow.runs.simulate import SimulationError

    for candidate in (error, error.__context__):
        if isinstance(candidate, SimulationError) and (
                candidate.write_failures or candidate.output_warnings):
            return candidate.write_failures, candidate.output_warnings
    return [], []


def _SayOutputProblems(failures, output_warnings) -> None:
    """One line for each output that could not be written (an error: exit 1) and each
    warning on them (a log.csv removed during the run)."""
    for line in output_warnings:
        print(f"warning: {line}", file=sys.stderr)
    for line in failures:
        print(f"error: {line}", file=sys.stderr)


# orientation_error_max_rad above which the summary warns, rad (about 6 deg): the
# steady heading of every shipped scenario is within 0.03.
HEADING_WARNING = 0.1


def Headline(metrics: dict) -> str:
    """The summary's first word on a run: completed or not, and for a completed run
    that was off the path on its way (never onto it, or left it), by how much: "path
    completed" alone would read as a job well done."""
    if not metrics.get("path_completed"):
        return "path NOT completed"
    threshold = metrics.get("converge_threshold_m") or 0.5e-3
    late = _LateArrival(metrics)
    if late is not None:
        where = "at its end" if late >= 0.995 else f"{late:.0%} along it"
        return f"path completed, but the tool came onto it only {where}"
    if "converged_at_s" in metrics and metrics["converged_at_s"] is None:
        if metrics.get("excursions") is not None:
            # The tool came within the threshold (excursions counts from there), but no
            # steady window could be found: a path shorter than the ramp from rest and
            # the stop (QA8: 1.4 µm off the path all along was "never on the path").
            why = metrics.get("reasons", {}).get("converged_at_s")
            return ("path completed; its tracking was not judged"
                    + (f" ({why.split(':')[0]})" if why else ""))
        return ("path completed (its end reached), but the tool never stayed on the path "
                f"(within {threshold * 1e3:g} mm)")
    excursion = metrics.get("excursion_max_m") or 0.0
    if excursion > 0:
        return (f"path completed, but the tool left it on the way, up to "
                f"{excursion * 1e3:.2f} mm off")
    return "path completed"


def _TroubleCounts(metrics: dict) -> list[str]:
    """What went wrong in a run by the metrics that count it, in words: diff IK ticks
    that failed, ticks with a limit flag set, ticks the station held the arm, and a
    TCP speed above 1.5 times the path's (v); empty for a run without any."""
    said = []
    failed = metrics.get("ik_failed_ticks") or 0
    if failed:
        said.append(f"{failed} tick(s) whose diff IK failed (the command braked or took "
                    "the closest twist: ik_failed_ticks)")
    limits = metrics.get("limit_events") or 0
    if limits:
        said.append(f"{limits} tick(s) at a joint or speed limit (limit_events)")
    over = metrics.get("joint_speed_over_limit_samples") or 0
    joint = metrics.get("joint_speed_over_limit_joint")
    if over and joint:
        peak = metrics["joint_speed_max_rad_s"][joint - 1]
        limit = metrics["joint_speed_limit_rad_s"][joint - 1]
        said.append(f"joint {joint} ran at up to {math.degrees(peak):.0f} deg/s, "
                    f"{peak / limit:.1f} times its speed limit {math.degrees(limit):.0f} "
                    f"deg/s, in {over} sample(s) (joint_speed_over_limit_samples): "
                    + ("the robot's readings moved faster than the commands, clamped "
                       "to it, allow: check its feedback and its clock (header.tm)"
                       if "egm_ticks" in metrics else
                       "a real arm's drives would have stopped it; the simulated one is "
                       "not capped"))
    held = metrics.get("station_hold_ticks") or 0
    if held:
        said.append(f"the station held the arm for {held} tick(s) (station_hold_ticks)")
    peak, v = metrics.get("speed_max_overall_mps"), metrics.get("speed_target_mps")
    if peak is not None and v and peak > 1.5 * v:
        said.append(f"the tool reached {peak * 1e3:.1f} mm/s, {peak / v:.1f} times the "
                    "path speed (speed_max_overall_mps)")
    return said


def _LateArrival(metrics: dict) -> float | None:
    """The fraction of the path followed beside it before the tool came onto it, when
    more than a quarter (a start offset converges over the path's first stretch, a few
    per cent of it at the shipped speeds); else None."""
    approach, length = metrics.get("approach_length_m"), metrics.get("path_length_m")
    if approach and length and approach > 0.25 * length:
        return min(approach / length, 1.0)
    return None


def _HoldCauses(metrics) -> str:
    """" (2 because …; 1 because …)" of a run's holds by cause (egm_hold_causes), when
    it held."""
    causes = metrics.get("egm_hold_causes") or {}
    if not metrics.get("egm_holds") or not causes:
        return ""
    from drake_pathfollow.egm.supervisor import FormatHoldCauses

    return f" ({FormatHoldCauses(causes)})"


def PrintSummary(metrics: dict, files) -> None:
    from drake_pathfollow.analysis.display_units import DisplayUnit

    def Shown(key, digits):
        # A metric in the unit the tables show it in; "n/a" when it has no value.
        value = metrics.get(key)
        if value is None:
            return "n/a"
        scale, unit = DisplayUnit(key)
        return f"{value * scale:.{digits}f} {unit}".rstrip()

    print("done:", Headline(metrics))
    if not metrics.get("path_completed"):
        # Why, where the user looks (it was only in metrics.json).
        why = metrics.get("reasons", {}).get("path_completed")
        if why:
            print(f"  because {why}")
    window = metrics.get("steady_window_s")
    length = "" if not window else f" (over {window[1] - window[0]:.2f} s)"
    print(f"  cross-track rms {Shown('cross_track_rms_m', 4)}, max "
          f"{Shown('cross_track_max_m', 4)}{length}, overshoot {Shown('overshoot_m', 4)}")
    duration = metrics.get("duration_s")
    if window and duration and window[1] - window[0] < 0.25 * duration:
        # A push or a lag near the end moves the window's start (converged_at_s is the
        # last arrival): the figures above are of the run's tail, not of the job.
        converged = metrics.get("converged_at_s")
        start = ("the end of the ramp from rest" if converged is not None
                 and window[0] > converged + 1e-9 else
                 "the last time the tool came onto the path")
        print(f"  warning: the steady window is {window[1] - window[0]:.2f} s of the "
              f"{duration:.2f} s run (from t = {window[0]:.2f} s, {start}): the figures "
              "above are of its end only")
    if _LateArrival(metrics) is not None:
        # The stretch before the arrival was followed beside the path, not on it: on a
        # short path asked fast that is most of it.
        print(f"  warning: the tool came onto the path (within "
              f"{(metrics.get('converge_threshold_m') or 0.5e-3) * 1e3:g} mm) only "
              f"{metrics['approach_length_m'] * 1e3:.1f} mm along it, of its "
              f"{metrics['path_length_m'] * 1e3:.1f} mm: the path before was followed "
              "beside it")
    if metrics.get("cross_track_rms_m") is None:
        # No steady window to judge the run by (it never converged, or too short): the
        # n/a above must not read as "no error".
        reason = metrics.get("reasons", {}).get("cross_track_rms_m", "no steady window")
        print(f"  warning: the tracking could not be judged: {reason}")
    once = (f"  once on the path: cross-track rms {Shown('tracking_cross_track_rms_m', 4)}, "
            f"max {Shown('tracking_cross_track_max_m', 4)}")
    if (metrics.get("tracking_cross_track_rms_m") is None
            and metrics.get("cross_track_rms_m") is not None):
        # The same: an n/a here says nothing of the tracking without its reason.
        once += (" (" + metrics.get("reasons", {}).get(
            "tracking_cross_track_rms_m", "no window once on the path") + ")")
    print(once)
    if metrics.get("excursions"):
        # A push or a stall mid-path: the windows above start after it, so say it.
        back = metrics.get("recovery_time_max_s")
        print(f"  left the path {metrics['excursions']} time(s) after arriving: up to "
              f"{Shown('excursion_max_m', 3)} off, "
              + (f"back within {back:.2f} s" if back is not None else "not back at the end"))
    if metrics.get("speed_mean_mps") is not None:
        target = Shown("speed_target_mps", 3).rsplit(" ", 1)[0]
        print(f"  speed mean {Shown('speed_mean_mps', 3)}, std {Shown('speed_std_mps', 4)} "
              f"(target {target})")
    if metrics.get("speed_cap") and metrics.get("speed_target_mps") is not None:
        from drake_pathfollow.runs.speed_report import FormatSpeed

        # One cap figure, the plan's, and the tool's own peak beside it, said as above
        # it when it is (new-user audit: "capped to 12.9 mm/s" before the run, then "ran
        # at up to 17.8 mm/s: capped by" read as two caps).
        peak, planned = metrics.get("speed_max_overall_mps"), metrics.get(
            "speed_planned_max_mps")
        ran = "n/a" if peak is None else FormatSpeed(peak)
        plan = "" if planned is None else f"planned up to {FormatSpeed(planned)}, "
        above = (" (above the plan: the approach and the loop's corrections)"
                 if peak is not None and planned is not None and peak > 1.02 * planned
                 else "")
        print(f"  speed: {FormatSpeed(metrics['speed_target_mps'])} asked, {plan}capped by "
              f"{metrics['speed_cap']}; the tool ran at up to {ran}{above}")
    alpha = metrics.get("ik_alpha_min")
    print(f"  ik alpha min {'n/a' if alpha is None else f'{alpha:.3f}'}, realtime factor "
          f"{metrics.get('realtime_factor', 0):.2f}")
    trouble = _TroubleCounts(metrics)
    if trouble:
        # Each is in metrics.json; a run that had them must not read as a clean one
        # (new-user audit: 25 failed IK ticks, a 0.3 s hold and 44 times v, unsaid).
        print("  warning: " + "; ".join(trouble))
    heading = metrics.get("orientation_error_max_rad")
    if heading is not None and heading > HEADING_WARNING:
        # A heading far behind its target (a follow heading on a tight bend) read as a
        # clean run: the tool pointed backwards on a spiral while "path completed".
        print(f"  warning: the tool's travel direction was up to {heading:.2f} rad "
              f"({math.degrees(heading):.0f} deg) off its target"
              + (", pointing backwards" if heading > 0.5 * math.pi else ""))
    if "egm_ticks" in metrics:
        utilization = metrics.get("egm_utilization_max_percent")
        bunched = metrics.get("egm_bunched_cycles") or 0
        print(f"  EGM: {metrics['egm_ticks']} ticks, late cycles "
              f"{metrics['egm_late_cycles']}"
              + (f", bunched {bunched}" if bunched else "") + ", robot-late "
              f"{metrics.get('egm_robot_late_cycles', 'n/a')}, lost "
              f"{metrics['egm_lost_cycles']}, holds "
              f"{metrics['egm_holds']}{_HoldCauses(metrics)}, clamped "
              f"{metrics['egm_clamped_cycles']}, answer "
              f"p99 {Shown('egm_response_p99_s', 2)}, utilization max "
              f"{'n/a' if utilization is None else f'{utilization:.0f} %'}")
        over = metrics.get("egm_utilization_over_100_cycles") or 0
        if over:
            print(f"  warning: the robot's utilizationRate exceeded 100 % (max "
                  f"{utilization:.0f} %): the references asked more than the robot can "
                  f"do for {over} cycles")
        not_finite = metrics.get("egm_utilization_not_finite_cycles") or 0
        if not_finite:
            print(f"  warning: the robot's utilizationRate was not a finite number in "
                  f"{not_finite} messages (left out of the figures above)")
        disagreements = metrics.get("egm_tm_disagreements") or 0
        if disagreements > 0.01 * max(metrics.get("egm_ticks") or 0, 1):
            # Now and then is a late datagram; this often, the robot's clock is off.
            print(f"  warning: the robot's header.tm disagreed with its seqnos and "
                  f"arrival times on {disagreements} of {metrics['egm_ticks']} messages "
                  "(the loop kept to the seqnos and arrivals, and stopped the arm had "
                  "its count run ahead of the robot's clock): check the controller's "
                  "clock and egm_period")
    # "None written" read as an empty folder beside a log.csv cut short on a full disk
    # (new-user audit): what could not be written whole is named after this.
    print("outputs:" if files else "outputs: none written whole")
    for f in files:
        print(f"  {f}")


def _HostPort(port_required: bool):
    def Parse(text: str) -> tuple[str, int]:
        from drake_pathfollow.egm.addresses import ParseHostPort

        try:
            return ParseHostPort(text, port_required=port_required)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    return Parse




class StopFlag:
    """Handlers of STOP_SIGNALS that only record the signal: the run loop looks at it
    every cycle and brings the arm to rest itself (a KeyboardInterrupt raised in the
    middle of a cycle could leave the robot's last correction moving)."""

    def __init__(self, restore: bool = True, signals=STOP_SIGNALS, ignored=()):
        # restore=False for a program that ends after the run: the signals are then
        # ignored from the end of the run, so one that arrives as it ends cannot kill the
        # process while it exits (the interpreter resets a Python handler, not an ignored
        # signal, to the default as it shuts down).
        self.signal_number = None
        self._restore = restore
        self._signals = tuple(signals)
        self._ignored = tuple(ignored)
        self._previous = {}
        # While a run prepares (Interruptible): what it is doing.
        self._preparing = None

    def __call__(self):
        return self.signal_number

    @contextlib.contextmanager
    def Interruptible(self, what: str):
        """While inside, a stop signal raises RunInterrupted at once (as soon as Python
        runs again: a long call into Drake ends first), naming ``what`` the run was
        doing: nothing moves yet, so there is nothing to bring to rest, and the run's
        output folder is put back as it was by whoever made it ready (PendingOutputs).
        A signal received before raises on entry."""
        if self.signal_number is not None:
            raise self._Interrupted(what, self.signal_number)
        self._preparing = what
        try:
            yield
        finally:
            self._preparing = None

    @staticmethod
    def _Interrupted(what: str, signal_number: int):
        from drake_pathfollow.egm.driven_loop import RunInterrupted

        return RunInterrupted(
            f"{signal.Signals(signal_number).name} while {what}: nothing was run and the "
            "output folder is as it was", signal_number)

    def _Handle(self, signal_number, frame):
        if self.signal_number is None:
            self.signal_number = signal_number
        if self._preparing is not None:
            what, self._preparing = self._preparing, None
            raise self._Interrupted(what, signal_number)

    def __enter__(self):
        for signal_number in self._signals:
            self._previous[signal_number] = signal.signal(signal_number, self._Handle)
        for signal_number in self._ignored:
            self._previous[signal_number] = signal.signal(signal_number, signal.SIG_IGN)
        return self

    def __exit__(self, *exc_info):
        for signal_number, handler in self._previous.items():
            signal.signal(signal_number, handler if self._restore else signal.SIG_IGN)


def _Run(args, program: bool) -> int:
    from drake_pathfollow.runs.run_on_robot import RunScenario
    from drake_pathfollow.scenario import RobotStationOf
    from drake_pathfollow.station.egm_settings import OpenEgmTransport

    scenario, base_dir = ScenarioFromArguments(args)
    station = RobotStationOf(scenario)
    if args.listen is not None:
        station = dataclasses.replace(station, listen_host=args.listen[0],
                                      listen_port=args.listen[1])
    if args.controller is not None:
        station = dataclasses.replace(station, controller_host=args.controller[0],
                                      controller_port=args.controller[1])
    if args.realtime_priority:
        station = dataclasses.replace(station, realtime_priority=True)
    scenario.station = station
    # (An address given by --listen or --controller is named as the option's, not as
    # the file's station: "blade_sanding: station.listen_host" for --listen 0.0.0.0.)
    options = [name for name, value in (("--listen", args.listen),
                                        ("--controller", args.controller)) if value]
    CheckScenario(scenario, where=str(args.scenario or "<command line>") + (
        f" with {' and '.join(options)}" if options else ""))
    # The earlier run's outputs stay until the robot is ready (RunScenario).
    _CheckOut(args, scenario, base_dir)
    _SayPointsFrame(scenario, base_dir)
    if args.normals_line:
        print(args.normals_line, flush=True)
    controller = (f"{station.controller_host}:{station.controller_port}"
                  if station.controller_port else f"{station.controller_host} (any port)")
    # Bound before the line says it listens: an address this PC does not have or a port
    # in use is refused first (new-user audit), with the transport's own words.
    transport = OpenEgmTransport(station)
    try:
        print(f"listening for EGM on {station.listen_host}:{station.listen_port}, "
              f"trusting {controller}", flush=True)
        with StopFlag(restore=not program, signals=ROBOT_STOP_SIGNALS,
                      ignored=ROBOT_IGNORED_SIGNALS) as stop:
            # Nothing the run writes may hold up the loop that answers the robot, nor its
            # summary a stop signal once it is over (UnblockedOutput).
            with UnblockedOutput(stop_requested=stop):
                return _RunAndReport(lambda: RunScenario(
                    scenario, out_dir=args.out, base_dir=base_dir,
                    connect_timeout=args.connect_timeout, stop_requested=stop,
                    progress=lambda line: print(line, flush=True), out_name="--out",
                    transport=transport))
    finally:
        transport.Close()


def _OpenClosedStreams() -> None:
    # Started with stdout or stderr closed (`>&-`), Python has None there, and the first
    # print's flush raised AttributeError: a traceback before listening, or exit 1 with
    # the error's text lost (an independent robot side). Written to nothing instead.
    for name in ("stdout", "stderr"):
        if getattr(sys, name) is None:
            setattr(sys, name, open(os.devnull, "w", encoding="utf-8"))


class _VersionAction(argparse.Action):
    """--version: the package's version, the fingerprint of its code and models (the one
    a study's records carry), and the Drake and Python it runs on: what a bug report
    needs to say (a new user had no way to)."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="print the version, the code's fingerprint, Drake's and "
                              "Python's versions, and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        import platform
        from importlib.metadata import PackageNotFoundError, version

        from drake_pathfollow.studies.engine import PackageFingerprint

        def Version(name):
            try:
                return version(name)
            except PackageNotFoundError:
                return "unknown"

        print(f"drake-pathfollow {Version('drake_pathfollow')} (code {PackageFingerprint()}; "
              f"drake {Version('drake')}, Python {platform.python_version()})")
        parser.exit()


def main(argv=None) -> int:
    _OpenClosedStreams()
    parser = argparse.ArgumentParser(
        prog="drake-pathfollow",
        description="3D path following at constant tool speed (Wen & Pagilla) in Drake.")
    parser.add_argument("--version", action=_VersionAction)
    commands = parser.add_subparsers(dest="command", required=True)
    simulate = commands.add_parser(
        "simulate", help="simulate a scenario and write metrics, logs, figures, meshcat.html")
    _AddRunOptions(simulate)
    simulate.add_argument("--meshcat", action="store_true",
                          help="draw the run live in Meshcat on localhost, at real time "
                               "(prints the URL; at a terminal the page stays up after "
                               "the run until Enter)")
    run = commands.add_parser(
        "run", help="run the path on an ABB controller over EGM (joint move to the start, "
                    "path, hold), writing the same outputs as simulate but meshcat.html")
    _AddRunOptions(run)
    run.add_argument("--listen", type=_HostPort(port_required=True), metavar="HOST:PORT",
                     help="where the robot's EGM datagrams arrive (default the scenario's "
                          "EgmStation, else 127.0.0.1:6510)")
    run.add_argument("--controller", type=_HostPort(port_required=False),
                     metavar="HOST[:PORT]",
                     help="the only sender trusted (the robot controller's address; with "
                          "its port, no other port of it can take the session)")
    run.add_argument("--realtime-priority", action="store_true",
                     help="run the loop at SCHED_FIFO priority (needs CAP_SYS_NICE)")
    run.add_argument("--connect-timeout", type=_Seconds, default=5.0,
                     help="how long to wait for the robot to be ready, s (finite, > 0)")
    from drake_pathfollow.egm.fake_controller.cli import AddFakeControllerArguments

    fake = commands.add_parser(
        "fake-controller", help="play the ABB controller over EGM (UDP, 250 Hz), with "
                                "the simulated station's lag model and injectable faults")
    AddFakeControllerArguments(fake)
    from drake_pathfollow.runs.sweep import AddSweepArguments

    sweep = commands.add_parser(
        "sweep", help="run a study: a scenario with fields swept over a grid and/or "
                      "random samples, on Dask (a local cluster or --scheduler ADDRESS)")
    AddSweepArguments(sweep)
    args = parser.parse_args(argv)
    # A warning is a line for the user ("warning: points: dropped 2 ..."), not Python's
    # file:line: Category and the source line (put back after: main may run in-process).
    python_format = warnings.formatwarning
    warnings.formatwarning = lambda message, *_args, **_kwargs: f"warning: {message}\n"
    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _Tolerant(sys.stdout), _Tolerant(sys.stderr)
    try:
        return _Command(args, argv)
    finally:
        warnings.formatwarning = python_format
        sys.stdout, sys.stderr = streams


class _Tolerant:
    """A text stream whose writes do not raise once its terminal is gone: after SIGHUP
    (an ssh session dropped) every print raised EIO, and the run then ended with exit 1
    instead of bringing the arm to rest, writing its outputs and ending 129. What cannot
    be printed is dropped; log.csv and metrics.json keep the run."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        try:
            return self._stream.write(text)
        except OSError:
            return len(text)

    def flush(self):
        try:
            self._stream.flush()
        except OSError:
            pass

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _Command(args, argv) -> int:
    # argv None: this process is the program (argparse reads sys.argv), and a signal
    # as a command ends must not kill it while it exits.
    program = argv is None
    if args.command == "fake-controller":
        from drake_pathfollow.egm.fake_controller.cli import RunFromArguments

        return RunFromArguments(args, restore_signal_handlers=not program)
    if args.command == "sweep":
        from drake_pathfollow.runs.sweep import RunSweepCommand

        return RunSweepCommand(args)
    try:
        # Each ScenarioWarning once, however often the scenario is checked on the way.
        with ScenarioWarningsOnce():
            if args.command == "simulate":
                return _Simulate(args, program)
            if args.command == "run":
                return _Run(args, program)
    except (ScenarioError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # SIGINT before the run's own handlers are in place (while loading): nothing ran.
        print("interrupted: before the run started, nothing was written", file=sys.stderr)
        return _InterruptedExitCode(None)
    return 2


if __name__ == "__main__":
    sys.exit(main())
