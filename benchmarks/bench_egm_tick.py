"""The PC's tick on the EGM station: its CPU per robot message, by phase and by stage.

What the PC spends on each robot message is what competes with everything else on a
real cell's PC (a tick over the 4 ms cycle is a late cycle, and enough of them a hold).
The short blade path (one pass, 60 mm at 20 mm/s, from 5 mm beside it) is run by
RunScenario against fake-controller (IRB 120, 8 ms + 6 ms lag) in its own process over
loopback UDP, its arm starting at the home pose: the wait for the robot (its cycle
measured), the move to the start pose (the joint move's references are sent, the path
chain idles), then the path and the hold at its end. Each tick (EgmDrivenLoop._Tick:
one message in, its answer out) is timed in wall and in thread CPU time; the stages'
Python entry points are timed as in loop_stages (exclusive of the stages they
evaluate). What no stage covers is Drake's own work (event dispatch, port evaluation)
and the Python of systems not listed.

Results: egm_tick.json and egm_tick.md in ``--out`` (medians over ``--runs`` runs).

Run: .venv/bin/python -m benchmarks.bench_egm_tick [--runs N] [--out DIR]
"""

import argparse
import json
import platform
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from benchmarks.loop_stages import STAGES, StageClock, TimedStages
from benchmarks.soak_egm import WAITING_LINE, StartFakeController, StopFakeController
from drake_pathfollow.egm import driven_loop, supervisor, tick_source, translators
from drake_pathfollow.runs.run_on_robot import RunScenario
from drake_pathfollow.scenario import EgmStation, LoadScenario
from drake_pathfollow.station import egm_station, sim_egm_robot
from drake_pathfollow.station.egm_settings import OpenEgmTransport
from drake_pathfollow.systems import joint_move
from drake_pathfollow.systems.run_recorder import PHASE_APPROACH, PHASE_PATH, RunRecorder

SCENARIO = """
path: {source: blade_raster, generator_args: {passes: 1}, speed: 0.02}
controller: {latency_compensation: 0.018}
start_offset: [0.0, -0.005, 0.0]
"""
CYCLE = 0.004
PHASES = ("wait", "move", "path")


def _Methods(cls) -> list:
    """A system's own Python entry points (its calcs and events: the _Names)."""
    return [(cls, name) for name, value in vars(cls).items()
            if callable(value) and name.startswith("_") and not name.startswith("__")]


# The chain's stages (loop_stages) without the simulated station's, and the EGM
# station's.
EGM_STAGES = {stage: entries for stage, entries in STAGES.items()
              if stage != "station (Python)"}
EGM_STAGES.update({
    "supervisor": [(supervisor.EgmSupervisor, "_Decide"),
                   (supervisor.EgmSupervisor, "_Command")],
    "receiver, sender, tick source": (_Methods(translators.EgmStatusReceiver)
                                      + _Methods(translators.EgmCommandSender)
                                      + _Methods(tick_source.EgmTickSource)),
    "station status, TCP pose": (_Methods(egm_station.EgmStationStatus)
                                 + [(sim_egm_robot.TcpPoseFromPositions, "_CalcX_WE")]),
    "joint move, selector": (_Methods(joint_move.JointMoveSource)
                             + _Methods(joint_move.CommandSelector)),
})
REST = "Drake (events, ports) and the rest"


def RunOnce() -> dict:
    """One run; per-tick times by phase, stage times, the run's EGM metrics."""
    scenario = LoadScenario(data=SCENARIO)
    scenario.station = EgmStation(listen_host="127.0.0.1", listen_port=0,
                                  controller_host="127.0.0.1", resume_after_silence=True)
    ticks = []  # (phase, wall s, cpu s)
    phase = ["wait"]
    clock = StageClock(EGM_STAGES)
    tick = driven_loop.EgmDrivenLoop._Tick
    set_phase = RunRecorder.SetPhase

    def TimedTick(loop, *args):
        wall, cpu = time.perf_counter(), time.thread_time()
        tick(loop, *args)
        ticks.append((phase[0], time.perf_counter() - wall, time.thread_time() - cpu))

    def SetPhase(recorder, value):
        phase[0] = {PHASE_APPROACH: "move", PHASE_PATH: "path"}[value]
        return set_phase(recorder, value)

    driven_loop.EgmDrivenLoop._Tick = TimedTick
    RunRecorder.SetPhase = SetPhase
    fake = []
    try:
        with TimedStages(clock), tempfile.TemporaryDirectory() as scratch, \
                OpenEgmTransport(scenario.station) as transport:

            def Say(line):
                if not fake and line.startswith(WAITING_LINE):
                    fake.append(StartFakeController(transport.local_address()[1], 60))

            try:
                result = RunScenario(scenario, out_dir=Path(scratch) / "run",
                                     transport=transport, progress=Say,
                                     save_figures=False)
            finally:
                if fake:
                    StopFakeController(fake[0])
    finally:
        driven_loop.EgmDrivenLoop._Tick = tick
        RunRecorder.SetPhase = set_phase
    m = result.metrics
    by_phase = {}
    for name in PHASES:
        cpu = np.array([c for p, _, c in ticks if p == name])
        wall = np.array([w for p, w, _ in ticks if p == name])
        if cpu.size:
            by_phase[name] = {"ticks": int(cpu.size),
                              "cpu_p50_ms": 1e3 * float(np.median(cpu)),
                              "cpu_p99_ms": 1e3 * float(np.percentile(cpu, 99)),
                              "cpu_mean_ms": 1e3 * float(cpu.mean()),
                              "wall_p99_ms": 1e3 * float(np.percentile(wall, 99)),
                              "over_cycle": int(np.count_nonzero(wall > CYCLE))}
    n = len(ticks)
    wall_total = sum(w for _, w, _ in ticks)
    stages = {stage: 1e3 * seconds / n for stage, seconds in clock.seconds.items()}
    stages[REST] = 1e3 * wall_total / n - sum(stages.values())
    return {"phases": by_phase, "stages_ms": stages, "tick_wall_ms": 1e3 * wall_total / n,
            "late_cycles": m["egm_late_cycles"], "holds": m["egm_holds"],
            "ticks": m["egm_ticks"], "answer_p99_ms": 1e3 * m["egm_response_p99_s"],
            "path_completed": bool(m["path_completed"])}


def Medians(runs: list[dict]) -> dict:
    def Median(values):
        return float(np.median(values))
    phases = {}
    for name in PHASES:
        rows = [run["phases"][name] for run in runs if name in run["phases"]]
        if rows:
            phases[name] = {key: Median([row[key] for row in rows]) for key in rows[0]}
    return {"phases": phases,
            "stages_ms": {stage: Median([run["stages_ms"][stage] for run in runs])
                          for stage in runs[0]["stages_ms"]},
            "tick_wall_ms": Median([run["tick_wall_ms"] for run in runs]),
            **{key: Median([run[key] for run in runs])
               for key in ("late_cycles", "holds", "ticks", "answer_p99_ms")}}


def Markdown(result: dict) -> str:
    median = result["median"]
    lines = [
        "# The PC's tick on the EGM station", "",
        f"Produced by `.venv/bin/python -m benchmarks.bench_egm_tick` ({result['date']}, "
        f"Python {result['python']}, {result['machine']}; a shared 2-core machine, so "
        "times are indicative: compare ratios and runs made side by side).", "",
        "The short blade path (one pass, 60 mm at 20 mm/s, from 5 mm beside it) against "
        "fake-controller over loopback UDP, the arm starting at its home pose; "
        f"{len(result['runs'])} runs, medians. A tick is one robot message in and its "
        "answer out (EgmDrivenLoop._Tick), timed in the loop's thread CPU time; the EGM "
        "cycle is 4 ms.", "",
        "| phase | ticks | CPU p50 (ms) | CPU p99 (ms) | CPU mean (ms) | mean / cycle "
        "| wall p99 (ms) | ticks over 4 ms |",
        "|---|---:|---:|---:|---:|---:|---:|---:|"]
    names = {"wait": "waiting for the robot (its cycle measured)",
             "move": "move to the start pose (chain idle)", "path": "path and end hold"}
    for name in PHASES:
        row = median["phases"].get(name)
        if row:
            lines.append(
                f"| {names[name]} | {row['ticks']:.0f} | {row['cpu_p50_ms']:.3f} | "
                f"{row['cpu_p99_ms']:.3f} | {row['cpu_mean_ms']:.3f} | "
                f"{100 * row['cpu_mean_ms'] / (1e3 * CYCLE):.0f} % | "
                f"{row['wall_p99_ms']:.3f} | {row['over_cycle']:.0f} |")
    lines += ["", f"The run: {median['ticks']:.0f} ticks, {median['late_cycles']:.0f} late "
              f"cycles, {median['holds']:.0f} holds, answer p99 "
              f"{median['answer_p99_ms']:.2f} ms (medians of the runs' metrics).", "",
              f"Where a tick's {median['tick_wall_ms']:.3f} ms of wall time go (all "
              "phases; exclusive of the stages a stage evaluates):", "",
              "| stage | ms per tick | share |", "|---|---:|---:|"]
    total = median["tick_wall_ms"]
    for stage, ms in sorted(median["stages_ms"].items(), key=lambda item: -item[1]):
        lines.append(f"| {stage} | {ms:.3f} | {100 * ms / total:.0f} % |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args(argv)
    runs = []
    for i in range(args.runs):
        runs.append(RunOnce())
        print(f"run {i + 1}: {json.dumps(runs[-1]['phases'])}", flush=True)
    result = {"date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
              "python": platform.python_version(), "machine": platform.machine(),
              "runs": runs, "median": Medians(runs)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "egm_tick.json").write_text(json.dumps(result, indent=1) + "\n")
    (args.out / "egm_tick.md").write_text(Markdown(result))
    print(Markdown(result))
    return 0 if all(run["path_completed"] for run in runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
