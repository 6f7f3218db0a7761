"""Cost of building a DesiredPath and of one projection, against brute force.

Run: .venv/bin/python -m benchmarks.bench_path [--out DIR] [--sizes 100 10000 1000000]

For each number N of control points (a helix with ~1.6 mm between points, like a dense
scan) it measures, in one run:

- build: DesiredPath.from_points wall time (median over repeats) and tracemalloc peak
  (a separate run, since tracing slows allocation);
- projection: one DesiredPath.project call with a hint (the control-loop case) and one
  without (global), median per call over random points near the path, and tracemalloc peak;
- baseline: brute-force nearest neighbour, numpy argmin of the squared distance to all of
  the projector's samples (what the paper's nearest-sample search computes), same points;
- the error of that baseline's foot point (sample spacing), against the projection's.

Writes path.md and path.json into --out (default benchmarks/results).
"""

import argparse
import json
import platform
import statistics
import time
import tracemalloc
from pathlib import Path

import numpy as np

from drake_pathfollow.path import DesiredPath

SPEED = 0.008  # m/s, the paper's tool speed
RADIUS = 0.05  # m
PITCH = 0.01  # m per turn
POINTS_PER_TURN = 200  # ~1.6 mm between control points
QUERY_POINTS = 200
QUERY_OFFSET = 5e-4  # m, tracking error of the query points


def HelixPoints(count):
    angle = np.linspace(0.0, 2 * np.pi * count / POINTS_PER_TURN, count)
    return np.column_stack([RADIUS * np.cos(angle), RADIUS * np.sin(angle),
                            PITCH * angle / (2 * np.pi)])


def Repeats(count):
    return 15 if count <= 1000 else 5 if count <= 100_000 else 2


def TimeMedian(function, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def PeakMemory(function):
    tracemalloc.start()
    try:
        function()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def MeasureSize(count, rng):
    points = HelixPoints(count)
    result = {"control_points": count}

    def Build():
        return DesiredPath.from_points(points, SPEED)

    result["build_seconds"] = TimeMedian(Build, Repeats(count))
    result["build_peak_bytes"] = PeakMemory(Build)
    path = Build()
    result["segments"] = path.num_segments
    result["length_m"] = path.length
    result["speed_error_max"] = path.speed_error_max

    # The same samples the projector's KD-tree holds: knots and midpoints of P̄.
    sample_sbar = np.linspace(0.0, path.duration, 2 * path.num_segments + 1)
    samples = path.position(sample_sbar)
    result["samples"] = len(samples)

    sbar_true = rng.uniform(0.0, path.duration, QUERY_POINTS)
    direction = rng.normal(size=(QUERY_POINTS, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    queries = path.position(sbar_true) + QUERY_OFFSET * direction
    hints = sbar_true + rng.normal(scale=0.01, size=QUERY_POINTS)

    def PerCall(function):
        function(0)  # warm caches
        times = []
        for k in range(QUERY_POINTS):
            start = time.perf_counter()
            function(k)
            times.append(time.perf_counter() - start)
        return statistics.median(times)

    def Hinted(k):
        return path.project(queries[k], sbar_hint=hints[k])

    def Global(k):
        return path.project(queries[k])

    def BruteForce(k):
        return int(np.argmin(np.sum((samples - queries[k]) ** 2, axis=1)))

    result["project_hint_seconds"] = PerCall(Hinted)
    result["project_global_seconds"] = PerCall(Global)
    result["brute_force_seconds"] = PerCall(BruteForce)
    result["project_hint_peak_bytes"] = PeakMemory(lambda: Hinted(1))
    result["brute_force_peak_bytes"] = PeakMemory(lambda: BruteForce(1))
    result["brute_force_over_hint"] = (result["brute_force_seconds"]
                                       / result["project_hint_seconds"])
    result["brute_force_over_global"] = (result["brute_force_seconds"]
                                         / result["project_global_seconds"])

    # Accuracy: distance of each answer's foot point from the projection's (which tests
    # show is exact to 1e-9 m), and the residual (p − p_D)·t of the projection itself.
    feet = path.project(queries, sbar_hint=hints)
    nearest = np.array([BruteForce(k) for k in range(QUERY_POINTS)])
    result["brute_force_foot_error_max_m"] = float(np.max(
        np.linalg.norm(samples[nearest] - feet.point, axis=1)))
    tangent = path.velocity(feet.sbar) / SPEED
    result["projection_orthogonality_residual_max_m"] = float(np.max(np.abs(
        np.sum(feet.offset * tangent, axis=1))))
    result["brute_force_sbar_error_max_s"] = float(np.max(np.abs(
        sample_sbar[nearest] - feet.sbar)))
    return result


def _PreviousSection(results, previous) -> list[str]:
    """The projection's figures beside those of the results this run replaces."""
    if not previous:
        return []
    before = {r["control_points"]: r for r in previous.get("results", [])}
    lines = ["", f"## Against the previous results ({previous['environment']['date']})", "",
             "Same sizes, same machine kind; speed-up = previous time / this time.", "",
             "| control points | project, hint (µs) before → now | speed-up | "
             "ratio to brute force (hint) before → now |",
             "|---:|---:|---:|---:|"]
    for r in results:
        old = before.get(r["control_points"])
        if old is None:
            continue
        lines.append(
            f"| {r['control_points']:,} | {old['project_hint_seconds'] * 1e6:.1f} → "
            f"{r['project_hint_seconds'] * 1e6:.1f} | "
            f"{old['project_hint_seconds'] / r['project_hint_seconds']:.2f} | "
            f"{old['brute_force_over_hint']:.3g} → {r['brute_force_over_hint']:.3g} |")
    return lines


def WriteMarkdown(results, filename, environment, previous=None):
    lines = [
        "# Desired path: build and projection cost",
        "",
        "Produced by `.venv/bin/python -m benchmarks.bench_path` "
        f"({environment['date']}, Python {environment['python']}, "
        f"{environment['machine']}; shared 2-core machine, so times are indicative).",
        "",
        f"Helix r = {RADIUS} m, pitch {PITCH} m, {POINTS_PER_TURN} control points per turn,"
        f" v = {SPEED} m/s, tolerance 1e-6. Times are medians (build over repeats, "
        f"projection per call over {QUERY_POINTS} points {QUERY_OFFSET * 1e3:g} mm off the "
        "path); memory is the tracemalloc peak.",
        "",
        "## Build",
        "",
        "| control points | P̄ segments | build (s) | build peak (MB) | speed error max |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r['control_points']:,} | {r['segments']:,} | {r['build_seconds']:.4g} | "
            f"{r['build_peak_bytes'] / 1e6:.4g} | {r['speed_error_max']:.2e} |")
    lines += [
        "",
        "## One projection vs brute-force nearest sample",
        "",
        "Brute force: `np.argmin` of squared distances to all the projector's samples "
        "(knots and midpoints of P̄). Ratio = brute-force time / projection time.",
        "",
        "| control points | samples | project, hint (µs) | project, global (µs) | "
        "brute force (µs) | ratio (hint) | ratio (global) | project peak (kB) | "
        "brute-force peak (kB) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r['control_points']:,} | {r['samples']:,} | "
            f"{r['project_hint_seconds'] * 1e6:.1f} | "
            f"{r['project_global_seconds'] * 1e6:.1f} | "
            f"{r['brute_force_seconds'] * 1e6:.1f} | {r['brute_force_over_hint']:.3g} | "
            f"{r['brute_force_over_global']:.3g} | "
            f"{r['project_hint_peak_bytes'] / 1e3:.1f} | "
            f"{r['brute_force_peak_bytes'] / 1e3:.1f} |")
    lines += [
        "",
        "## Accuracy",
        "",
        "| control points | brute-force foot error max (m) | brute-force s̄ error max (s) | "
        "projection (p − p_D)·t max (m) |",
        "|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r['control_points']:,} | {r['brute_force_foot_error_max_m']:.2e} | "
            f"{r['brute_force_sbar_error_max_s']:.2e} | "
            f"{r['projection_orthogonality_residual_max_m']:.2e} |")
    lines += _PreviousSection(results, previous)
    lines.append("")
    filename.write_text("\n".join(lines), encoding="utf-8")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results", help="output directory")
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 10_000, 1_000_000],
                        help="numbers of control points")
    parser.add_argument("--seed", type=int, default=0)
    arguments = parser.parse_args(argv)
    out = Path(arguments.out)
    out.mkdir(parents=True, exist_ok=True)
    # The results this run replaces, to show beside the new ones.
    previous = (json.loads((out / "path.json").read_text(encoding="utf-8"))
                if (out / "path.json").is_file() else None)
    rng = np.random.default_rng(arguments.seed)
    results = []
    for count in arguments.sizes:
        result = MeasureSize(count, rng)
        print(json.dumps(result), flush=True)
        results.append(result)
    environment = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                   "python": platform.python_version(), "machine": platform.machine(),
                   "numpy": np.__version__}
    (out / "path.json").write_text(
        json.dumps({"environment": environment, "results": results}, indent=2),
        encoding="utf-8")
    WriteMarkdown(results, out / "path.md", environment, previous)
    return results


if __name__ == "__main__":
    main()
