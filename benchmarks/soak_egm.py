"""Soak: the path-following loop against fake-controller over loopback UDP at 250 Hz for
a long time (10 minutes by default): the blade raster, then holding at its end until the
time is up, optionally with other processes keeping cores busy.

The robot's messages are the loop's clock (EgmDrivenLoop): the PC's socket is opened on
port 0 (the OS picks a free one) and handed to RunScenario, and the fake controller is
started sending to it once the run listens, with --log-csv into a temporary folder.
Records the loop's cycle (interval between the robot's datagrams) and answer time (a
datagram's arrival to the answer sent) p50 / p99 / p99.9 / max, late / lost cycles,
skipped ticks, holds, clamps and the transport's counters; what the arm did by the fake
controller's own per-cycle log (its TCP speed against the path speed over the middle
60 % of the path); and that nothing crashed. The hold at the path
end has no speed to judge: only the cycle statistics cover it.

Results: soak_egm.json and soak_egm.md in ``--out``. Each run is stored under its
settings (duration, busy cores); a run with the same settings replaces its row, the
others are kept, and the Markdown lists them all.

Run: .venv/bin/python -m benchmarks.soak_egm [--duration S] [--out DIR] [--busy-cores N]
"""

import argparse
import json
import os
import platform
import re
import resource
import signal
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from drake_pathfollow.analysis.display_units import DisplayUnit, Header
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.runs.run_on_robot import RunScenario
from drake_pathfollow.scenario import EgmStation, LoadScenario
from drake_pathfollow.station.egm_settings import OpenEgmTransport
from drake_pathfollow.systems.differential_ik import DifferentialIKStatus

# The path takes about this long with the move to the start and the stop (34.6 s of
# path), s; the hold at the path end fills the rest of the duration.
PATH_TIME_ESTIMATE = 38.0
# What the run says once its diagram is built and it listens: the fake controller (the
# robot) is started then, as a cell's RAPID program starts EGM once the PC listens.
# Started earlier, its datagrams would queue in the open socket while the diagram is
# built (about a second for the whole blade) and the PC would begin on a backlog.
WAITING_LINE = "waiting for the robot's EGM messages"
# The part of the path (by time, from its start to the controller's stop) over which the
# robot's TCP speed is judged: the approach from the start offset and the stop at the
# end are left out.
SPEED_WINDOW = (0.2, 0.8)
# Averaging of the robot's TCP speed for the smoothed error, cycles (40 ms).
SMOOTH_CYCLES = 10


def CpuSeconds():
    """(CPU seconds the whole machine has used since boot, those of this process and its
    reaped children, those a hypervisor took from this virtual machine's CPUs: steal),
    or None off Linux: their differences over the run say how much other processes used
    meanwhile (the machine may be shared)."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:9]]
        user, nice, system, _idle, _iowait, irq, softirq, steal = fields
        tick = os.sysconf("SC_CLK_TCK")
        machine = (user + nice + system + irq + softirq) / tick
    except (OSError, ValueError):
        return None
    own = sum(getattr(resource.getrusage(who), field)
              for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
              for field in ("ru_utime", "ru_stime"))
    return machine, own, steal / tick


def StartBusyCores(count: int, seconds: float) -> list:
    """``count`` processes that each keep a core busy for ``seconds`` (they end on their
    own; the caller kills them earlier)."""
    loop = (f"import time\nend = time.monotonic() + {seconds:.0f}\n"
            "while time.monotonic() < end:\n    pass\n")
    return [subprocess.Popen([sys.executable, "-c", loop]) for _ in range(count)]


def StopProcesses(processes) -> None:
    for process in processes:
        if process.poll() is None:
            process.kill()
        process.wait()


def StartFakeController(port: int, duration: float, log_csv: Path | None = None):
    """fake-controller in its own process, sending to the PC's ``port`` on loopback
    for ``duration`` s (its per-cycle log in ``log_csv``, when given)."""
    command = [sys.executable, "-m", "drake_pathfollow.egm.fake_controller", "--target",
               f"127.0.0.1:{port}", "--duration", str(duration)]
    if log_csv is not None:
        command += ["--log-csv", str(log_csv)]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def StopFakeController(process) -> tuple:
    """SIGINT (it prints its summary), then its (stdout, stderr)."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    try:
        return process.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        process.kill()
        return process.communicate()


def ReadRobotLog(filename: Path) -> dict:
    """The fake controller's --log-csv, one array per column."""
    with open(filename) as f:
        names = f.readline().strip().split(",")
    data = np.loadtxt(filename, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(names)}


def RobotSpeedStats(robot: dict, result, target: float) -> dict:
    """|robot TCP speed - target| over the middle of the path, from the robot's own log
    (per cycle, from its true TCP positions) aligned with the PC's by egm_first_tm_ms."""
    log, metrics = result.log, result.metrics
    finished = np.flatnonzero(np.ravel(log.finished) > 0.5)
    t_start = log.t[0]
    t_end = log.t[finished[0]] if finished.size else log.t[-1]
    start = t_start + SPEED_WINDOW[0] * (t_end - t_start)
    end = t_start + SPEED_WINDOW[1] * (t_end - t_start)
    p = np.column_stack([robot["p_WE_x"], robot["p_WE_y"], robot["p_WE_z"]])
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(robot["time"])
    t_robot = robot["time"][1:] - metrics["egm_first_tm_ms"] * 1e-3
    window = (t_robot >= start) & (t_robot <= end)
    if not np.any(window):
        return {}
    error = np.abs(speed[window] - target)
    # The same over 40 ms means: what the tool's feed along the workpiece sees.
    smooth = np.convolve(speed, np.ones(SMOOTH_CYCLES) / SMOOTH_CYCLES, mode="same")
    return {
        "robot_speed_window_s": [float(start), float(end)],
        "robot_speed_cycles": int(np.count_nonzero(window)),
        "robot_speed_error_mean_mps": float(error.mean()),
        "robot_speed_error_max_mps": float(error.max()),
        "robot_speed_error_40ms_max_mps": float(np.abs(smooth[window] - target).max()),
        "robot_speed_mean_percent": float(100.0 * speed[window].mean() / target),
    }


def HoldStats(result, robot) -> dict:
    """When the arm was held (the diff IK's kHeldByStation ticks: every supervisor hold),
    on the PC's time, during the path or the hold at its end; and the robot's own stalls
    (its log's cycles at least 12 ms, the watchdog timeout, apart: a silence the PC
    holds on, whatever the PC did)."""
    log = result.log
    held = np.ravel(log.ik_status) == DifferentialIKStatus.kHeldByStation
    starts = log.t[held & ~np.r_[False, held[:-1]]]
    finished = np.flatnonzero(np.ravel(log.finished) > 0.5)
    t_end = log.t[finished[0]] if finished.size else log.t[-1]
    stats = {"hold_starts_s": [round(float(t), 3) for t in starts],
             "holds_during_path": int(np.count_nonzero(starts <= t_end)),
             "path_end_s": float(t_end)}
    if robot is not None:
        gaps = np.diff(robot["time"])
        stats["robot_gaps_12ms"] = int(np.count_nonzero(gaps >= 0.012 - 1e-9))
        stats["robot_gap_max_s"] = float(gaps.max()) if gaps.size else None
    return stats


def RunSoak(duration: float, busy_cores: int, say=print) -> dict:
    """One soak; returns its row (SI units)."""
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "blade_sanding.yaml")
    scenario.controller.latency_compensation = 0.018  # the fake controller's lag + a cycle
    scenario.station = EgmStation(listen_host="127.0.0.1", listen_port=0,
                                  controller_host="127.0.0.1", resume_after_silence=True)
    error = None
    result = None
    robot = None
    fake_out = fake_err = ""
    cpu_before, wall_before = CpuSeconds(), time.monotonic()
    busy = StartBusyCores(busy_cores, duration + 60)
    try:
        with tempfile.TemporaryDirectory(prefix="soak_egm_") as scratch, \
                OpenEgmTransport(scenario.station) as transport:
            robot_csv = Path(scratch) / "robot.csv"
            fake = []
            progress = _Every(40, say)

            def Say(line):
                if not fake and line.startswith(WAITING_LINE):
                    fake.append(StartFakeController(transport.local_address()[1],
                                                    duration + 60, robot_csv))
                progress(line)

            start = time.monotonic()
            try:
                result = RunScenario(scenario, realtime=True, save_figures=False,
                                     transport=transport, progress=Say,
                                     hold_time=max(0.5, duration - PATH_TIME_ESTIMATE))
            except Exception as e:  # noqa: BLE001 — a crash is the result of a soak
                error = f"{type(e).__name__}: {e}"
                if getattr(e, "metrics", None) is not None:
                    result = argparse.Namespace(metrics=e.metrics, log=e.log)
            finally:
                wall = time.monotonic() - start
                if fake:
                    fake_out, fake_err = StopFakeController(fake[0])
            if robot_csv.is_file() and robot_csv.stat().st_size > 0:
                robot = ReadRobotLog(robot_csv)
    finally:
        StopProcesses(busy)
    cpu_after, wall_total = CpuSeconds(), time.monotonic() - wall_before
    summary_line = next((line for line in fake_out.splitlines() if "summary" in line),
                        f"(no summary; stderr: {fake_err.strip()[-300:]})")
    fake_counts = {key: int(value)
                   for key, value in re.findall(r"(\w+)=(\d+)", summary_line)}
    row = {"duration_s": wall, "requested_duration_s": duration,
           "busy_cores": busy_cores, "error": error,
           "fake_controller": fake_counts, "fake_controller_summary": summary_line}
    if cpu_before is not None and cpu_after is not None:
        machine = cpu_after[0] - cpu_before[0]
        own = cpu_after[1] - cpu_before[1]
        # Mean cores busy over the whole soak (setup included): this soak's processes
        # (the PC, the fake controller, the busy loops) and everything else.
        row["cpu_cores_this_soak"] = own / wall_total
        row["cpu_cores_other_processes"] = max(0.0, machine - own) / wall_total
        row["cpu_steal_s"] = cpu_after[2] - cpu_before[2]
    if result is not None:
        m = result.metrics
        counters = m.get("egm_counters") or {}
        row.update({key: m.get(key) for key in (
            "egm_ticks", "egm_silent_ticks", "egm_late_cycles", "egm_lost_cycles",
            "egm_robot_late_cycles", "egm_tm_disagreements",
            "egm_utilization_max_percent", "egm_utilization_over_100_cycles",
            "egm_skipped_ticks", "egm_missed_in_a_row_max", "egm_holds",
            "egm_clamped_cycles", "egm_supervisor", "egm_first_tm_ms",
            "egm_cycle_p50_s", "egm_cycle_p99_s", "egm_cycle_p999_s", "egm_cycle_max_s",
            "egm_response_p50_s", "egm_response_p99_s", "egm_response_p999_s",
            "egm_response_max_s", "path_completed", "cross_track_rms_m",
            "speed_mean_mps", "station_hold_ticks", "tick_compute_p50_s",
            "tick_compute_p99_s")})
        row["egm_counters"] = counters
        row["dropped"] = sum(v for k, v in counters.items() if k.startswith("dropped"))
        row["speed_target_mps"] = scenario.path.speed
        if result.log is not None:
            row.update(HoldStats(result, robot))
        if (robot is not None and result.log is not None
                and m.get("egm_first_tm_ms") is not None):
            row.update(RobotSpeedStats(robot, result, scenario.path.speed))
    return row


def _Every(n, say):
    # The run's 0.25 s progress lines every n-th (10 s), the other lines all.
    count = 0

    def Say(line):
        nonlocal count
        if line.startswith("t "):
            count += 1
            if count % n != 1:
                return
        say(line)

    return Say


def Key(duration: float, busy_cores: int) -> str:
    return f"duration={duration:g} busy_cores={busy_cores}"


# The Markdown table, one row per quantity: (name, key, format). A format string is of
# the value in the key's display unit (drake_pathfollow.analysis.display_units), the row
# labelled "name (unit)"; a callable formats the value as stored, the row labelled name.
TABLE = (
    ("wall duration", "duration_s", "{:.0f}"),
    ("busy-loop processes beside the run", "busy_cores", str),
    ("mean cores used by this soak (PC, fake controller, busy loops)",
     "cpu_cores_this_soak", "{:.2f}"),
    ("mean cores used by other processes (shared machine)", "cpu_cores_other_processes",
     "{:.2f}"),
    ("CPU time the hypervisor took (steal, core-s)", "cpu_steal_s", lambda v: f"{v:.1f}"),
    ("control ticks (answers)", "egm_ticks", str),
    ("ticks without a message (silent)", "egm_silent_ticks", str),
    ("cycle p50", "egm_cycle_p50_s", "{:.3f}"),
    ("cycle p99", "egm_cycle_p99_s", "{:.3f}"),
    ("cycle p99.9", "egm_cycle_p999_s", "{:.3f}"),
    ("cycle max", "egm_cycle_max_s", "{:.3f}"),
    ("answer time p50", "egm_response_p50_s", "{:.3f}"),
    ("answer time p99", "egm_response_p99_s", "{:.3f}"),
    ("answer time p99.9", "egm_response_p999_s", "{:.3f}"),
    ("answer time max", "egm_response_max_s", "{:.3f}"),
    ("of which the diff IK's solve, p50", "tick_compute_p50_s", "{:.3f}"),
    ("of which the diff IK's solve, p99", "tick_compute_p99_s", "{:.3f}"),
    ("late cycles", "egm_late_cycles", str),
    ("lost cycles", "egm_lost_cycles", str),
    ("the robot's own late cycles", "egm_robot_late_cycles", str),
    ("tm disagreeing with seqno and arrival", "egm_tm_disagreements", str),
    ("utilizationRate max (%)", "egm_utilization_max_percent", str),
    ("skipped ticks", "egm_skipped_ticks", str),
    ("max missed in a row", "egm_missed_in_a_row_max", str),
    ("holds", "egm_holds", str),
    ("of which during the path", "holds_during_path", str),
    ("robot stalls (its cycles ≥ 12 ms apart)", "robot_gaps_12ms", str),
    ("robot's longest gap between cycles", "robot_gap_max_s", "{:.3f}"),
    ("clamped cycles", "egm_clamped_cycles", str),
    ("PC received", ("egm_counters", "received"), str),
    ("PC accepted", ("egm_counters", "accepted"), str),
    ("PC dropped (all reasons)", "dropped", str),
    ("PC superseded", ("egm_counters", "superseded"), str),
    ("PC sent", ("egm_counters", "sent"), str),
    ("robot sent", ("fake_controller", "sent"), str),
    ("robot missed deadlines", ("fake_controller", "missed_deadlines"), str),
    ("robot TCP speed error mean, per cycle", "robot_speed_error_mean_mps", "{:.3f}"),
    ("robot TCP speed error max, per cycle", "robot_speed_error_max_mps", "{:.3f}"),
    ("robot TCP speed error max, 40 ms mean", "robot_speed_error_40ms_max_mps", "{:.3f}"),
    ("robot mean TCP speed / target", "robot_speed_mean_percent", "{:.2f}"),
    ("path completed", "path_completed", lambda v: "yes" if v else "NO"),
    ("cross-track RMS", "cross_track_rms_m", "{:.4f}"),
    ("crashed", "error", None),
)


def _Label(name, key, fmt):
    return Header(key, name) if isinstance(fmt, str) else name


def _Format(value, key, fmt):
    if isinstance(fmt, str):
        return fmt.format(value * DisplayUnit(key).scale)
    return fmt(value)


def _Value(row, key):
    if isinstance(key, tuple):
        return (row.get(key[0]) or {}).get(key[1])
    return row.get(key)


def Markdown(runs: dict) -> str:
    keys = sorted(runs, key=lambda k: (runs[k]["busy_cores"],
                                       runs[k]["requested_duration_s"]))
    rows = [runs[k] for k in keys]
    lines = [
        "# EGM soak: the loop against fake-controller over loopback UDP",
        "",
        ("The blade raster (three passes, 8 mm/s) on the EGM station against "
         "fake-controller (IRB 120, 8 ms + 6 ms lag) in its own process, started once "
         "the PC listens on its port-0 socket, sending EgmRobot every 4 ms; the robot's "
         "messages drive the loop (one tick and one answer per message, on the robot's "
         "time). After the path (about 38 s) the loop holds at its end until the "
         "duration is up. Optionally N other processes keep N of the machine's "
         f"{os.cpu_count()} cores busy the whole time (`--busy-cores N`)."),
        "",
        ("- **cycle**: the interval between the robot's datagrams as the PC read them; "
         "**answer time**: a datagram's arrival to the answer sent (whole run, hold "
         "included)."),
        ("- **late cycles**: messages the PC was too late for (superseded by a newer one); "
         "**lost cycles**: messages that never came (on loopback: cycles the fake "
         "controller itself missed, its deadline passed); **skipped ticks**: robot "
         "cycles the diagram jumped over (both); **max missed in a row**: the longest "
         "run of unanswered cycles; **holds**: times the supervisor held (a silence "
         "beyond 12 ms, or `max_missed_cycles` unanswered cycles in a row: each row "
         "says its setting), "
         "during the path or the hold at its end; **robot stalls**: the fake "
         "controller's own cycles 12 ms or more apart (it was not scheduled in time: a "
         "stall of the machine, not of the PC's loop), each a silence the PC holds on."),
        ("- **robot TCP speed error**: |robot TCP speed − 8 mm/s| from the fake "
         "controller's own log (its true TCP, per 4 ms cycle, and over 40 ms means), over "
         "the middle 60 % of the path by time, the robot's log aligned with the PC's by "
         "`egm_first_tm_ms`. The hold at the path end has no speed to judge, only the "
         "cycle statistics."),
        ("- **mean cores used**: CPU time over the soak's wall time (setup included), "
         "this soak's processes from getrusage, the whole machine's from /proc/stat: "
         "what other processes took from the machine's cores meanwhile; steal: what "
         "the virtual machine's host took from its CPUs."),
        "",
        "| | " + " | ".join(f"{row['requested_duration_s']:g} s, `--busy-cores "
                            f"{row['busy_cores']}`" for row in rows) + " |",
        "|---|" + "---:|" * len(rows),
    ]
    for name, key, fmt in TABLE:
        cells = []
        for row in rows:
            value = _Value(row, key)
            if key == "error":
                cells.append("no" if value is None else f"YES: {value}")
            else:
                cells.append("—" if value is None else _Format(value, key, fmt))
        lines.append(f"| {_Label(name, key, fmt)} | " + " | ".join(cells) + " |")
    lines += ["", "Each column, produced by:", ""]
    for row in rows:
        env = row["environment"]
        lines.append(f"- `{row['command']}`: {env['date']}, Python {env['python']}, "
                     f"{env['machine']}, {env['cpus']} cores, a shared machine (other "
                     "work, e.g. the test suite, may have run meanwhile).")
    lines += ["", ("fake-controller summaries (`end=comm_timeout`: it ends 1 s after "
                   "the PC's last answer, while the PC computes its metrics; what it sent "
                   "after the PC closed its socket is the difference between robot sent "
                   "and PC received):"), ""]
    for row in rows:
        lines.append(f"- {row['requested_duration_s']:g} s, `--busy-cores "
                     f"{row['busy_cores']}`: `{row['fake_controller_summary']}`")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(
        "Soak: the path-following loop against fake-controller over loopback UDP; "
        "results (Markdown + JSON) in --out."))
    parser.add_argument("--duration", type=float, default=600.0, help="wall seconds")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"),
                        help="folder of soak_egm.md and soak_egm.json (default "
                        "benchmarks/results)")
    parser.add_argument("--busy-cores", type=int, default=0,
                        help="busy-loop processes to run beside the soak (default 0)")
    args = parser.parse_args(argv)
    if args.busy_cores < 0:
        parser.error("--busy-cores must be >= 0")
    args.out.mkdir(parents=True, exist_ok=True)
    command = (f".venv/bin/python -m benchmarks.soak_egm --duration {args.duration:g} "
               f"--out {args.out} --busy-cores {args.busy_cores}")
    row = RunSoak(args.duration, args.busy_cores)
    row["command"] = command
    row["environment"] = {
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "python": platform.python_version(), "machine": platform.machine(),
        "cpus": os.cpu_count()}
    json_file = args.out / "soak_egm.json"
    runs = {}
    if json_file.is_file():
        try:
            runs = json.loads(json_file.read_text()).get("runs", {})
        except (ValueError, AttributeError):
            runs = {}  # an older format: replaced
    runs[Key(args.duration, args.busy_cores)] = row
    json_file.write_text(json.dumps({"runs": runs}, indent=2, sort_keys=True) + "\n")
    text = Markdown(runs)
    (args.out / "soak_egm.md").write_text(text)
    print(text)
    return 0 if row["error"] is None else 1


if __name__ == "__main__":
    raise SystemExit(main())
