"""Benchmark of planning the move to the start pose, which a run does between two EGM
cycles once the robot is ready: the joint move's duration under the TCP speed cap
(MoveTcpSpeed.PeakFactors) and the peak it says.

Against the even grid it replaced (at 1 % slack, ~1000 Jacobians per bound, computed
twice: for the plan and for the line that says its peak), which took ~60 ms there, 15
robot cycles unanswered, and so a hold at every run's start. Both on the same random
moves from the IRB 120's home pose; the grid is written out here as it was.

Run: .venv/bin/python -m benchmarks.bench_move_plan [--out DIR] [--moves N]
"""

import argparse
import json
import math
import platform
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from drake_pathfollow.models import HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.systems.joint_move import (
    _PEAK_ACCELERATION, _PEAK_SPEED, MoveTcpSpeed)

EGM_CYCLE = 0.004


class _EvenGrid:
    """The bound as it was: 32 samples, then an even grid fine enough for a 1 % slack
    (at most 1024), both as the plan and the said peak computed it (twice per move)."""

    def __init__(self, tcp_speed: MoveTcpSpeed):
        self.tcp_speed = tcp_speed

    def PeakFactors(self, q0, q1):
        dq = np.asarray(q1, float) - q0
        L = float(np.abs(dq).sum())
        G = self.tcp_speed.reach * L * (L * _PEAK_SPEED ** 2 + _PEAK_ACCELERATION)
        coarse = self._Largest(q0, dq, 32)
        samples = int(min(1024, max(32, math.ceil(G / (2 * 0.01 * max(coarse, 1e-12))))))
        largest = max(coarse, self._Largest(q0, dq, samples))
        return largest, largest + G / (2.0 * samples)

    def _Largest(self, q0, dq, samples):
        return max(self.tcp_speed._ShapeFactor(q0, dq, x)
                   for x in np.linspace(0.0, 1.0, samples + 1))


def Measure(moves: int, seed: int = 5) -> dict:
    plant = MakeRobotPlant("irb120", "sanding_tool")
    frame_E = TcpFrame(plant)
    q0 = HomePositions("irb120")
    rng = np.random.default_rng(seed)
    goals = [q0 + rng.uniform(-1.5, 1.5, 6) for _ in range(moves)]
    rows = {}
    for name in ("even grid, 1 % (before)", "halving near the peak, 5 % (now)"):
        tcp_speed = MoveTcpSpeed(plant, frame_E)
        tcp_speed.reach  # the chain's length, computed once per model
        bound_of = (_EvenGrid(tcp_speed).PeakFactors if name.startswith("even")
                    else tcp_speed.PeakFactors)
        times, counts, slack = [], [], []
        for q1 in goals:
            before = tcp_speed.evaluations
            start = time.perf_counter()
            sampled, bound = bound_of(q0, q1)  # the plan's duration
            bound_of(q0, q1)  # the peak the run says (remembered now)
            times.append(time.perf_counter() - start)
            counts.append(tcp_speed.evaluations - before)
            slack.append(bound / sampled - 1.0)
        times = np.array(times)
        rows[name] = dict(
            jacobians_median=float(np.median(counts)), jacobians_max=int(max(counts)),
            ms_median=float(1e3 * np.median(times)), ms_p95=float(1e3 * np.percentile(times, 95)),
            ms_max=float(1e3 * times.max()),
            cycles_unanswered_max=int(math.ceil(times.max() / EGM_CYCLE)),
            slack_median=float(np.median(slack)), slack_max=float(max(slack)))
    return rows


def WriteResults(rows: dict, moves: int, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    (out / "move_plan.json").write_text(json.dumps(
        dict(date=stamp, moves=moves, python=platform.python_version(), rows=rows),
        indent=2) + "\n")
    lines = [
        "# Planning the move to the start pose",
        "",
        f"Produced by `.venv/bin/python -m benchmarks.bench_move_plan` ({stamp}, Python "
        f"{platform.python_version()}, {platform.machine()}; a shared 2-core machine, so "
        "times are indicative; the Jacobian counts are exact).",
        "",
        f"{moves} random moves from the IRB 120's home pose (each joint ±1.5 rad), each "
        "bounded twice as a run does it between two EGM cycles: the move's duration under "
        "the TCP speed cap, then the peak its line says. The slack is how far the bound "
        "lies above the largest sample (the move is that much slower than it could be).",
        "",
        "| bound | Jacobians (median) | Jacobians (max) | ms (median) | ms (p95) | ms (max) "
        "| EGM cycles unanswered (max) | slack (median) | slack (max) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in rows.items():
        lines.append(
            f"| {name} | {r['jacobians_median']:.0f} | {r['jacobians_max']} | "
            f"{r['ms_median']:.1f} | {r['ms_p95']:.1f} | {r['ms_max']:.1f} | "
            f"{r['cycles_unanswered_max']} | {100 * r['slack_median']:.1f} % | "
            f"{100 * r['slack_max']:.1f} % |")
    before, now = rows.values()
    lines += ["", f"Ratio of the medians (now / before): Jacobians "
              f"{now['jacobians_median'] / before['jacobians_median']:.2f}, time "
              f"{now['ms_median'] / before['ms_median']:.2f}. The supervisor holds after "
              "max_missed_cycles (10) robot cycles unanswered in a row.", ""]
    (out / "move_plan.md").write_text("\n".join(lines))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--moves", type=int, default=40)
    args = parser.parse_args(argv)
    rows = Measure(args.moves)
    WriteResults(rows, args.moves, args.out)
    print((args.out / "move_plan.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
