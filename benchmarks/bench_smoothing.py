"""Cost and effect of path.smoothing on noisy scans (drake_pathfollow.path.smoothing).

Run: .venv/bin/python -m benchmarks.bench_smoothing [--out DIR] [--sizes 1000 100000]

For each number N of points of a helix (r 0.05 m, 0.01 m of rise a radian, the points
spread over 0.15 m of it) with 10 µm of Gaussian noise on each coordinate, smoothed over
5 mm, in one run:

- wall time of SmoothPoints (median over repeats) and its tracemalloc peak (a separate
  run);
- the smoothed points' rms and largest distance from the true helix, against the noisy
  points' own, and the least-squares fit's expectation σ√(2q/N) for its q coefficients;
- the report's distance of the path from the points (what a run prints).

Writes smoothing.md and smoothing.json into --out (default benchmarks/results).
"""

import argparse
import json
import math
import platform
import statistics
import time
import tracemalloc
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from drake_pathfollow.path.smoothing import SmoothPoints

RADIUS = 0.05  # m
RISE = 0.01  # m per radian
ARC = 0.15  # m of helix the points cover
SIGMA = 10e-6  # m, per coordinate
LENGTH = 5e-3  # m, path.smoothing


def NoisyHelix(count: int, rng):
    """(true points, noisy points) of the helix, (count, 3)."""
    rho = math.hypot(RADIUS, RISE)
    angle = np.linspace(0.0, ARC, count) / rho
    truth = np.column_stack([RADIUS * np.cos(angle), RADIUS * np.sin(angle),
                             RISE * angle])
    return truth, truth + rng.normal(0.0, SIGMA, truth.shape)


def DistanceFromHelix(points):
    """Each point's distance from the helix: radial, and along its axis at the point's
    own angle (scaled onto the helix's normal plane)."""
    rho = math.hypot(RADIUS, RISE)
    theta = np.unwrap(np.arctan2(points[:, 1], points[:, 0]))
    return np.hypot(np.hypot(points[:, 0], points[:, 1]) - RADIUS,
                    (points[:, 2] - RISE * theta) * RADIUS / rho)


def MeasureSize(count: int, rng) -> dict:
    truth, noisy = NoisyHelix(count, rng)
    repeats = max(1, min(9, int(2e5 // count)))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        smoothed, _, report = SmoothPoints(noisy, None, LENGTH, closed=False)
        times.append(time.perf_counter() - start)
    tracemalloc.start()
    SmoothPoints(noisy, None, LENGTH, closed=False)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    distance = DistanceFromHelix(smoothed)
    raw = DistanceFromHelix(noisy)
    coefficients = math.ceil(ARC / LENGTH) + 3
    return {
        "points": count,
        "wall_s": statistics.median(times),
        "repeats": repeats,
        "peak_mb": peak / 1e6,
        "noisy_rms_m": float(np.sqrt(np.mean(raw ** 2))),
        "smoothed_rms_m": float(np.sqrt(np.mean(distance ** 2))),
        "smoothed_max_m": float(distance.max()),
        "expected_rms_m": SIGMA * math.sqrt(2 * coefficients / count),
        "report_rms_m": report.deviation_rms,
        "report_max_m": report.deviation_max,
    }


def WriteMarkdown(results: list[dict], filename: Path, environment: str) -> None:
    lines = [
        "# path.smoothing: cost and effect on a noisy scan",
        "",
        f"Produced by `.venv/bin/python -m benchmarks.bench_smoothing` ({environment}; a "
        "shared 2-core machine, so times are indicative).",
        "",
        f"Helix r = {RADIUS} m, {RISE} m of rise a radian, {ARC} m of it, with "
        f"{SIGMA * 1e6:g} µm of Gaussian noise on each coordinate, smoothed over "
        f"{LENGTH * 1e3:g} mm. Distances from the true helix; the least-squares "
        "expectation is σ√(2q/N) for q coefficients fitted to N points (two directions "
        "across the curve); the report is what a run prints (each point's distance from "
        "the smoothed path).",
        "",
        "| points | smoothing (s) | peak (MB) | noisy rms (µm) | smoothed rms (µm) | "
        "expected (µm) | smoothed max (µm) | report rms (µm) | report max (µm) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r['points']:,} | {r['wall_s']:.4g} | {r['peak_mb']:.3g} | "
            f"{r['noisy_rms_m'] * 1e6:.2f} | {r['smoothed_rms_m'] * 1e6:.3f} | "
            f"{r['expected_rms_m'] * 1e6:.3f} | {r['smoothed_max_m'] * 1e6:.3f} | "
            f"{r['report_rms_m'] * 1e6:.2f} | {r['report_max_m'] * 1e6:.2f} |")
    filename.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--sizes", type=int, nargs="+",
                        default=[1_000, 10_000, 100_000, 1_000_000])
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    results = []
    for count in args.sizes:
        results.append(MeasureSize(count, rng))
        r = results[-1]
        print(f"{count:>9,} points: {r['wall_s']:.4g} s, {r['peak_mb']:.3g} MB, rms "
              f"{r['noisy_rms_m'] * 1e6:.2f} -> {r['smoothed_rms_m'] * 1e6:.3f} µm",
              flush=True)
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    environment = f"{stamp}, Python {platform.python_version()}, {platform.machine()}"
    WriteMarkdown(results, args.out / "smoothing.md", environment)
    (args.out / "smoothing.json").write_text(json.dumps(
        {"environment": environment, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
