"""The comparison: the converging-path controller against the schemes the paper argues
with, on the same paths, through the same disturbances, in the same diagram.

Controllers (controller.scheme): converging_path (Wen & Pagilla), time_tracking (reference
P̄(t) on the clock, feed-forward + proportional feedback), closest_point (foot-point
tangent + correction along the normal, Micaelli–Samson style), vector_field
(singularity-free guiding vector field, Yao et al.). Every baseline converges at the rate
|β_s| of the scenario, tracks the orientation with gain k1, and gets the same speed
profile, angular-speed cap and latency lead as the converging path.

Paths: the shipped scenarios blade_sanding, gear_flank, helix, vertical_stretch.
Disturbances:
- start_off: the scenario's start, 10 mm beside the path;
- workpiece_shift: the workpiece (and the path on it) 5 mm from where the model says,
  along the surface normal at the path start (the surface is further away: the tool starts
  5 mm above it), the arm starting where the model's path starts;
- stall: start on the path, the arm held for 0.5 s at mid-path;
- noise: start on the path, the pose the controller sees with Gaussian noise (0.1 mm,
  1 mrad per axis, every tick).

Writes benchmarks/results/compare.md, compare.json and compare_<disturbance>.png.

Run: .venv/bin/python -m benchmarks.compare [--out DIR] [--jobs N] [--quick]
"""

import argparse
import dataclasses
import json
import platform
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from drake_pathfollow.analysis.metrics import TrackingSignals
from drake_pathfollow.models import HomePositions, MakeRobotPlant, TcpFrame
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.scenario import CONTROLLER_SCHEMES, LoadScenario, Scenario
from drake_pathfollow.scenario_path import MakeDesiredPath
from drake_pathfollow.simulate import SimulateScenario, SimulationError
from drake_pathfollow.start_pose import SolveStartPositions

SCENARIOS = ModelsDirectory() / "scenarios"
PATHS = {"blade_sanding": "blade raster, 8 mm/s",
         "gear_flank": "gear flank, 2 mm/s",
         "helix": "helix, 10 mm/s",
         "vertical_stretch": "vertical stretch, 8 mm/s"}
DISTURBANCES = {
    "start_off": "start 10 mm beside the path",
    "workpiece_shift": "workpiece 5 mm from the model, along the normal",
    "stall": "arm stalled 0.5 s at mid-path (start on the path)",
    "noise": "measurement noise 0.1 mm / 1 mrad (start on the path)",
}
CONTROLLER_LABELS = {"converging_path": "converging path",
                     "time_tracking": "time tracking",
                     "closest_point": "closest point",
                     "vector_field": "vector field"}
REFERENCE = "converging_path"
WORKPIECE_SHIFT = 0.005  # m
STALL_DURATION = 0.5  # s
NOISE_POSITION = 1e-4  # m
NOISE_ROTATION = 1e-3  # rad
# Every this many samples (4 ms ticks) of a run go into the figures.
FIGURE_DECIMATION = 5

COLUMNS = [  # (metrics key, header, scale, format)
    ("cross_track_rms_m", "rms (mm)", 1e3, "{:.4f}"),
    ("tracking_cross_track_max_m", "max on path (mm)", 1e3, "{:.4f}"),
    ("speed_mean_mps", "speed mean (mm/s)", 1e3, "{:.2f}"),
    ("speed_std_mps", "speed std (mm/s)", 1e3, "{:.3f}"),
    ("speed_max_mps", "speed max (mm/s)", 1e3, "{:.2f}"),
    ("speed_max_overall_mps", "speed max, whole run (mm/s)", 1e3, "{:.1f}"),
    ("overshoot_m", "overshoot (mm)", 1e3, "{:.3f}"),
    ("convergence_time_s", "converged after (s)", 1, "{:.2f}"),
    ("arrival_normal_speed_mps", "normal speed on arrival (mm/s)", 1e3, "{:.2f}"),
    ("ik_alpha_min", "ik α min", 1, "{:.3f}"),
    ("tick_compute_p50_s", "tick p50 (ms)", 1e3, "{:.3f}"),
]


@dataclasses.dataclass
class Case:
    path: str
    disturbance: str
    controller: str


def Cases(quick: bool) -> list[Case]:
    paths = ["gear_flank"] if quick else list(PATHS)
    return [Case(path, disturbance, controller) for path in paths
            for disturbance in DISTURBANCES for controller in CONTROLLER_SCHEMES]


def _NominalStart(scenario: Scenario) -> list[float]:
    """The joint angles with the tool at the start of the model's path (no offset)."""
    plant = MakeRobotPlant(scenario.robot, scenario.tool)
    path = MakeDesiredPath(scenario)
    q = SolveStartPositions(plant, TcpFrame(plant), path, [0.0, 0.0, 0.0],
                            HomePositions(scenario.robot), scenario.controller.travel_axis_E,
                            scenario.controller.approach_axis_E)
    return [float(x) for x in q]


def MakeCaseScenario(case: Case) -> Scenario:
    """The scenario of one case: the path's shipped scenario, the controller, the
    disturbance."""
    scenario = LoadScenario(filename=SCENARIOS / f"{case.path}.yaml")
    scenario.controller.scheme = case.controller
    if case.disturbance == "start_off":
        return scenario
    scenario.start_offset = [0.0, 0.0, 0.0]
    if case.disturbance == "workpiece_shift":
        scenario.initial_joints = _NominalStart(scenario)
        # The surface is further from the tool than modelled: the true path lies 5 mm
        # along −n (the direction the tool presses in) from the model's.
        normal = MakeDesiredPath(scenario).normal(0.0)
        shift = -WORKPIECE_SHIFT * normal / np.linalg.norm(normal)
        scenario.X_WP.translation = [float(x) for x in
                                     np.asarray(scenario.X_WP.translation) + shift]
    elif case.disturbance == "stall":
        path = MakeDesiredPath(scenario)
        ramp = 1.5 * scenario.path.speed / scenario.controller.max_acceleration
        scenario.disturbances.stall_at = ramp + 0.5 * path.duration
        scenario.disturbances.stall_duration = STALL_DURATION
    elif case.disturbance == "noise":
        scenario.disturbances.measurement_noise_position = NOISE_POSITION
        scenario.disturbances.measurement_noise_rotation = NOISE_ROTATION
    else:
        raise ValueError(f"unknown disturbance '{case.disturbance}'")
    return scenario


def RunCase(case: Case) -> dict:
    start = time.perf_counter()
    series = None
    try:
        scenario = MakeCaseScenario(case)
        try:
            result = SimulateScenario(scenario, save_figures=False)
            metrics, log, path, error = result.metrics, result.log, result.built.path, None
        except SimulationError as e:
            metrics, log, error = e.metrics or {}, e.log, str(e)
            path = MakeDesiredPath(scenario)
        if log is not None and len(log.t) >= 3:
            signals = TrackingSignals(log, path)
            keep = slice(None, None, FIGURE_DECIMATION)
            series = {"t": np.asarray(log.t)[keep].tolist(),
                      "cross_track": signals.cross_track[keep].tolist(),
                      "speed": signals.speed[keep].tolist()}
    except Exception as e:  # noqa: BLE001 — a case that breaks is a result too
        metrics, error = {}, f"{type(e).__name__}: {e}\n{traceback.format_exc()}"
    return {"case": dataclasses.asdict(case), "metrics": metrics, "error": error,
            "wall_s": time.perf_counter() - start, "series": series}


def AddRatios(results: list) -> None:
    """result["ratios"][key] = value / the converging path's value on the same path and
    disturbance (None where either is missing or the reference is 0)."""
    reference = {(r["case"]["path"], r["case"]["disturbance"]): r["metrics"]
                 for r in results if r["case"]["controller"] == REFERENCE}
    for result in results:
        base = reference.get((result["case"]["path"], result["case"]["disturbance"]), {})
        ratios = {}
        for key, *_ in COLUMNS:
            value, ref = result["metrics"].get(key), base.get(key)
            # A ratio says "how many times the converging path's" only between values of
            # one sign (a negative normal speed is a tool moving away from the path).
            numbers = (isinstance(value, (int, float)) and isinstance(ref, (int, float))
                       and not isinstance(value, bool))
            ratios[key] = (float(value) / float(ref)
                           if numbers and ref > 0 and value >= 0 else None)
        result["ratios"] = ratios


# The claims the summary tabulates: (disturbance, metrics key) pairs.
SUMMARY = [
    ("start_off", "speed_max_overall_mps"),
    ("start_off", "arrival_normal_speed_mps"),
    ("start_off", "convergence_time_s"),
    ("start_off", "cross_track_rms_m"),
    ("workpiece_shift", "speed_max_overall_mps"),
    ("workpiece_shift", "arrival_normal_speed_mps"),
    ("workpiece_shift", "overshoot_m"),
    ("workpiece_shift", "ik_alpha_min"),
    ("stall", "speed_max_mps"),
    ("stall", "tracking_cross_track_max_m"),
    ("noise", "cross_track_rms_m"),
    ("noise", "speed_max_mps"),
    ("start_off", "tick_compute_p50_s"),
]


def SummaryLines(results: list) -> list[str]:
    """A table of the median (and range) over the paths of each baseline's ratio to the
    converging path, for the metrics the paper's claims are about."""
    headers = {key: header for key, header, *_ in COLUMNS}
    baselines = [c for c in CONTROLLER_SCHEMES if c != REFERENCE]
    lines = ["| disturbance | metric | converging path (values) | "
             + " | ".join(f"{CONTROLLER_LABELS[c]} ÷ converging path" for c in baselines)
             + " |", "|" + "---|" * (3 + len(baselines))]
    scales = {key: (scale, fmt) for key, _, scale, fmt in COLUMNS}
    for disturbance, key in SUMMARY:
        scale, fmt = scales[key]
        reference = [r["metrics"].get(key) for r in results
                     if r["case"]["disturbance"] == disturbance
                     and r["case"]["controller"] == REFERENCE]
        values = ", ".join("—" if v is None else fmt.format(v * scale) for v in reference)
        cells = [disturbance, headers[key], values]
        for controller in baselines:
            ratios = [r["ratios"].get(key) for r in results
                      if r["case"]["disturbance"] == disturbance
                      and r["case"]["controller"] == controller]
            ratios = [x for x in ratios if x is not None]
            if not ratios:
                cells.append("—")
                continue
            cells.append(f"{np.median(ratios):.2g}× ({min(ratios):.2g}–{max(ratios):.2g})")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _Cell(result, key, scale, fmt) -> str:
    value = result["metrics"].get(key)
    if value is None:
        return "—"
    text = fmt.format(value * scale)
    ratio = result["ratios"].get(key)
    if result["case"]["controller"] != REFERENCE and ratio is not None:
        text += f" ({ratio:.2g}×)"
    return text


def WriteMarkdown(filename: Path, results: list, environment: dict) -> None:
    lines = [
        "# Converging path against the baselines",
        "",
        f"Produced by `make compare` (`.venv/bin/python -m benchmarks.compare`, "
        f"{environment['date']}, Python {environment['python']}, {environment['machine']}, "
        f"{environment['jobs']} processes, {environment['wall_s']:.0f} s in all; compute "
        "times are indicative on a shared 2-core machine).",
        "",
        "Every controller runs in the same diagram (projector, controller, diff IK, the "
        "simulated IRB 120: 1 ms plant step, 4 ms EGM cycle, 8 ms delay + 6 ms lag), with "
        "the same convergence rate |β_s| of the scenario, orientation gain k1, speed "
        "profile, angular-speed cap and latency lead. Cells show the value and, in "
        "brackets, its ratio to the converging path's on the same path and disturbance. "
        "*rms* is over the steady window (from the first time the cross-track error stays "
        "under 0.5 mm to the ramp-out); *max on path* over that window minus 3/|β_s| s; "
        "*speed* columns are the measured TCP speed over the steady window, *whole run* "
        "includes the approach; *normal speed on arrival* is the TCP velocity towards the "
        "path when the error first drops to 0.5 mm; *converged after* is the time to that "
        "window. '—': not defined (e.g. no approach for a start on the path).",
        "",
        "Controllers: **converging path** (Wen & Pagilla; the tool travels along its axis "
        "at v, turned onto t = P̄' + β_s p_DC); **time tracking** (p_d(t) = P̄(σ(t)), "
        "v = ṗ_d + |β_s|(p_d − p)); **closest point** (v = v·T(s̄_c) − |β_s| p_DC, "
        "Micaelli–Samson style); **vector field** (χ = (f' − κφ, 1 + κφ·f'), κ = |β_s|/v, "
        "Yao et al.; no projection).",
        "",
    ]
    paths = list(dict.fromkeys(r["case"]["path"] for r in results))
    lines += ["## Summary", "",
              "Each baseline's value divided by the converging path's on the same path and "
              "disturbance: the median over the paths, (min–max) in brackets; the "
              "converging path's own values in the order "
              + ", ".join(PATHS[p] for p in paths) + ". Above 1 is more than the "
              "converging path (for α min: less limiting); '—' where a ratio is not "
              "defined (a value that is missing, zero or of the other sign).", ""]
    lines += SummaryLines(results) + [""]
    if environment.get("figures"):
        lines += ["Figures (cross-track error and measured speed against time, every path): "
                  + ", ".join(f"[{d}]({Path(f).name})" for d, f in
                              environment["figures"].items()), ""]
    for disturbance, title in DISTURBANCES.items():
        lines += [f"## {disturbance}: {title}", ""]
        header = ["path", "controller", "done"] + [c[1] for c in COLUMNS]
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "---|" * len(header))
        for result in results:
            case = result["case"]
            if case["disturbance"] != disturbance:
                continue
            done = result["metrics"].get("path_completed")
            cells = [PATHS[case["path"]], CONTROLLER_LABELS[case["controller"]],
                     "yes" if done else "**no**"]
            cells += [_Cell(result, key, scale, fmt) for key, _, scale, fmt in COLUMNS]
            lines.append("| " + " | ".join(cells) + " |")
        stopped = [r for r in results
                   if r["case"]["disturbance"] == disturbance and r["error"]]
        if stopped:
            lines += ["", "Runs that stopped:", ""]
            for r in stopped:
                lines.append(f"- {PATHS[r['case']['path']]}, "
                             f"{CONTROLLER_LABELS[r['case']['controller']]}: "
                             f"{r['error'].splitlines()[0]}")
        lines.append("")
    filename.write_text("\n".join(lines) + "\n")


def SaveFigures(results: list, out: Path) -> dict:
    """compare_<disturbance>.png: for each path, cross-track error and speed against time,
    one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = {}
    paths = list(dict.fromkeys(r["case"]["path"] for r in results))
    for disturbance, title in DISTURBANCES.items():
        figure, axes = plt.subplots(len(paths), 2, figsize=(12, 3.0 * len(paths)),
                                    squeeze=False)
        for row, path in enumerate(paths):
            for result in results:
                case = result["case"]
                if (case["path"], case["disturbance"]) != (path, disturbance):
                    continue
                series = result.get("series")
                if not series:
                    continue
                label = CONTROLLER_LABELS[case["controller"]]
                t = np.asarray(series["t"])
                axes[row, 0].plot(t, 1e3 * np.asarray(series["cross_track"]), label=label)
                axes[row, 1].plot(t, 1e3 * np.asarray(series["speed"]), label=label)
            axes[row, 0].set_ylabel(f"{PATHS[path]}\ncross-track (mm)")
            axes[row, 0].set_yscale("log")
            axes[row, 1].set_ylabel("measured speed (mm/s)")
            target = LoadScenario(filename=SCENARIOS / f"{path}.yaml").path.speed
            # Surges of tens of mm/s would flatten the process speed to a line.
            axes[row, 1].set_ylim(0.0, 4.0 * target * 1e3)
            for axis in axes[row]:
                axis.grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        axes[-1, 0].set_xlabel("t (s)")
        axes[-1, 1].set_xlabel("t (s)")
        figure.suptitle(f"{disturbance}: {title}")
        figure.tight_layout()
        filename = out / f"compare_{disturbance}.png"
        figure.savefig(filename, dpi=90)
        plt.close(figure)
        files[disturbance] = str(filename)
    return files


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="the gear flank only")
    parser.add_argument("--render", action="store_true",
                        help="only rewrite compare.md from compare.json (no runs)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.render:
        data = json.loads((args.out / "compare.json").read_text())
        AddRatios(data["results"])
        WriteMarkdown(args.out / "compare.md", data["results"], data["environment"])
        print(f"wrote {args.out / 'compare.md'} from compare.json")
        return 0
    cases = Cases(args.quick)
    wall_start = time.perf_counter()
    results = []
    # The long paths first, so that the two processes finish together.
    order = sorted(range(len(cases)), key=lambda i: cases[i].path == "gear_flank")
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for result in pool.map(RunCase, [cases[i] for i in order]):
            m, case = result["metrics"], result["case"]
            rms = m.get("cross_track_rms_m")
            print(f"{case['path']:17s} {case['disturbance']:16s} {case['controller']:16s} "
                  f"done={m.get('path_completed')} "
                  f"rms={'—' if rms is None else f'{rms * 1e3:.3f} mm'} "
                  f"({result['wall_s']:.0f} s wall)"
                  + (f" ERROR {result['error'].splitlines()[0]}" if result["error"] else ""),
                  flush=True)
            results.append(result)
    rank = {(c.path, c.disturbance, c.controller): i for i, c in enumerate(cases)}
    results.sort(key=lambda r: rank[tuple(r["case"].values())])
    AddRatios(results)
    environment = {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
                   "python": platform.python_version(), "machine": platform.machine(),
                   "jobs": args.jobs, "wall_s": time.perf_counter() - wall_start}
    environment["figures"] = SaveFigures(results, args.out)
    for result in results:
        result.pop("series", None)
    (args.out / "compare.json").write_text(
        json.dumps({"environment": environment, "results": results}, indent=2,
                   sort_keys=True, default=str))
    WriteMarkdown(args.out / "compare.md", results, environment)
    print(f"wrote {args.out / 'compare.md'}, compare.json and the figures "
          f"in {environment['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
