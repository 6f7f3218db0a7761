"""Benchmark of the closed loop: compute per control tick against the 4 ms EGM cycle, and
the closed-loop realtime factor next to the station-only one, in one run.

Per tick: the compute time of the whole control chain on one measurement (projection →
path controller → differential IK), DifferentialIK.tick_compute_times: the diff IK's
publish at the tick, where the chain is first evaluated (before the recorder's publish
and the discrete updates of that time), plus the diff IK's update.
Realtime factor: simulated seconds per wall second, of the closed loop on the blade
scenario and of the same station alone following sine references (bench_station).

Where the time goes, stage by stage: benchmarks/loop_stages.py (one more run).

Run: .venv/bin/python -m benchmarks.bench_loop [--out DIR] [--duration S] [--repeats N]
"""

import argparse
import json
import platform
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from benchmarks.bench_station import RunOnce as StationAloneOnce
from benchmarks.blade_loop import StartBladeLoop
from benchmarks.loop_floor import MarkdownLines as FloorLines
from benchmarks.loop_floor import MeasureFloor
from benchmarks.loop_stages import MarkdownLines as StageLines
from benchmarks.loop_stages import MeasureStages

EGM_CYCLE = 0.004


def MeasureClosedLoop(kinematic: bool, duration: float) -> tuple:
    """(the tick compute times, s; the run's summary row) of one blade run."""
    built, simulator = StartBladeLoop(kinematic)
    start = time.perf_counter()
    simulator.AdvanceTo(duration)
    wall = time.perf_counter() - start
    built.recorder.Close()
    ticks = np.array(built.diff_ik.tick_compute_times())
    return ticks, {
        "mode": "kinematic" if kinematic else "dynamic",
        "simulated_s": duration,
        "wall_s": wall,
        "realtime_factor": duration / wall,
        "ticks": int(len(ticks)),
        "tick_p50_s": float(np.percentile(ticks, 50)),
        "tick_p99_s": float(np.percentile(ticks, 99)),
        "tick_p999_s": float(np.percentile(ticks, 99.9)),
        "tick_max_s": float(ticks.max()),
        "ticks_over_cycle": int(np.count_nonzero(ticks > EGM_CYCLE)),
    }


def CodeOwnTickPercentiles(tick_runs: list) -> dict:
    """p50 and p99 of each tick's fastest time over repeated runs of the same simulation.

    The runs compute the same ticks (the simulation is deterministic), so a tick's
    fastest time is what its code costs with the least interference from the rest of
    the machine (other processes, interrupts); a single run's p99 adds that
    interference on top. Empty when the runs' tick counts differ."""
    if len({len(ticks) for ticks in tick_runs}) != 1:
        return {}
    fastest = np.min(np.vstack(tick_runs), axis=0)
    return {"tick_fastest_p50_s": float(np.percentile(fastest, 50)),
            "tick_fastest_p99_s": float(np.percentile(fastest, 99))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--duration", type=float, default=10.0,
                        help="simulated seconds per run (closed loop and station alone; "
                        "a whole number of 2 s)")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    # The results this run replaces, to show beside the new ones.
    previous = (json.loads((args.out / "loop.json").read_text())
                if (args.out / "loop.json").is_file() else None)
    rows = []
    for kinematic in (False, True):
        # Alternated, loop then station alone, so that a slow spell of this shared
        # machine falls on both alike; the same simulated time (a whole number of the
        # station's 2 s reference period).
        runs, station_factors, tick_runs = [], [], []
        for _ in range(args.repeats):
            ticks, run = MeasureClosedLoop(kinematic, args.duration)
            runs.append(run)
            tick_runs.append(ticks)
            station_factors.append(
                StationAloneOnce(kinematic, args.duration)["realtime_factor"])
        best = sorted(runs, key=lambda r: r["realtime_factor"])[len(runs) // 2]
        row = dict(best)
        row["realtime_factor_median"] = float(np.median([r["realtime_factor"] for r in runs]))
        row["station_alone_realtime_factor_median"] = float(np.median(station_factors))
        row["loop_over_station_rtf_ratio"] = (
            row["realtime_factor_median"] / row["station_alone_realtime_factor_median"])
        # Per pair of neighbouring runs, too: the median of those ratios.
        row["pairwise_ratio_median"] = float(np.median(
            [r["realtime_factor"] / f for r, f in zip(runs, station_factors)]))
        row["tick_p99_over_cycle"] = row["tick_p99_s"] / EGM_CYCLE
        row.update(CodeOwnTickPercentiles(tick_runs))
        rows.append(row)
        print(json.dumps(row), flush=True)
    # One more run of the dynamic loop, timed stage by stage.
    stages = MeasureStages(min(args.duration, 5.0))
    # And the loop with its maths taken out: what the staged diagram itself costs.
    floor = MeasureFloor(8.0, 3)
    environment = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
                   "python": platform.python_version(), "machine": platform.machine()}
    (args.out / "loop.json").write_text(
        json.dumps({"environment": environment, "rows": rows, "stages": stages,
                    "floor": floor}, indent=2,
                   sort_keys=True))
    lines = [
        "# Closed loop: compute per tick and realtime factor",
        "",
        f"Produced by `.venv/bin/python -m benchmarks.bench_loop` ({environment['date']}, "
        f"Python {environment['python']}, {environment['machine']}; a shared 2-core "
        "machine, so times are indicative; ratios and medians are what to compare).",
        "",
        f"Blade scenario from 10 mm beside the path, {args.duration:g} s simulated per run, "
        f"{args.repeats} runs of the loop alternated with {args.repeats} of the station "
        "alone (the same simulated time, sine references: bench_station); the ratio is "
        "of the medians, the pairwise one the median of each neighbouring pair's; the "
        "tick columns are of the median loop run. A tick is the "
        "whole chain on one measurement: the projection and the controller's command, "
        "timed where they are first evaluated (the differential IK's publish at the "
        "tick, which Drake runs before the recorder's publish and the discrete updates "
        "of that time), plus the differential IK's update "
        "(DifferentialIK.tick_compute_times); the station's plant step at the same "
        "time and the recorder's row are not in it. The EGM cycle is 4 ms.",
        "",
        "| station | ticks | tick p50 (ms) | p99 (ms) | p99.9 (ms) | max (ms) | p99 / cycle "
        "| ticks over 4 ms | loop RTF (median) | station-alone RTF (median) | ratio "
        "| pairwise ratio |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['mode']} | {r['ticks']} | {r['tick_p50_s'] * 1e3:.3f} | "
            f"{r['tick_p99_s'] * 1e3:.3f} | {r['tick_p999_s'] * 1e3:.3f} | "
            f"{r['tick_max_s'] * 1e3:.3f} | {r['tick_p99_over_cycle']:.2f} | "
            f"{r['ticks_over_cycle']} | {r['realtime_factor_median']:.2f} | "
            f"{r['station_alone_realtime_factor_median']:.2f} | "
            f"{r['loop_over_station_rtf_ratio']:.2f} | {r['pairwise_ratio_median']:.2f} |")
    lines += ["", *StageLines(stages), "",
              "The station alone costs its Python and its share of Drake's work; the loop "
              "is at 0.75 × the station alone's RTF only when the chain's stages together "
              "take a third of the station's time per tick.", "",
              "A tick's fastest time over the runs (the same ticks each run: the code's "
              "own cost, with the least interference from the rest of the machine; a "
              "single run's p99 adds that interference on top):", "",
              "| station | fastest p50 (ms) | fastest p99 (ms) |", "|---|---:|---:|",
              *[f"| {r['mode']} | {r['tick_fastest_p50_s'] * 1e3:.3f} | "
                f"{r['tick_fastest_p99_s'] * 1e3:.3f} |"
                for r in rows if "tick_fastest_p99_s" in r], "", *FloorLines(floor)]
    if previous:
        before = {r["mode"]: r for r in previous.get("rows", [])}
        lines += ["", f"Against the previous results ({previous['environment']['date']}): "
                  "before → now.", "",
                  "| station | tick p50 (ms) | tick p99 (ms) | loop RTF | "
                  "loop / station-alone RTF |", "|---|---:|---:|---:|---:|"]
        for r in rows:
            old = before.get(r["mode"])
            if old is None:
                continue
            lines.append(
                f"| {r['mode']} | {old['tick_p50_s'] * 1e3:.3f} → {r['tick_p50_s'] * 1e3:.3f}"
                f" | {old['tick_p99_s'] * 1e3:.3f} → {r['tick_p99_s'] * 1e3:.3f} | "
                f"{old['realtime_factor_median']:.2f} → {r['realtime_factor_median']:.2f} | "
                f"{old['loop_over_station_rtf_ratio']:.2f} → "
                f"{r['loop_over_station_rtf_ratio']:.2f} |")
    (args.out / "loop.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out / 'loop.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
