"""Runs the comparison of drake_pathfollow.runs.comparison (every controller on four paths
through four disturbances) and writes benchmarks/results/compare.md, compare.json and
compare_<disturbance>.png.

Run: make compare, or .venv/bin/python -m benchmarks.compare [--out DIR] [--jobs N]
[--quick] [--render] [--scheduler tcp://HOST:8786] [--cache DIR]

The cases run as a study on Dask (drake_pathfollow.studies): a local cluster of --jobs
worker processes, or the cluster at --scheduler. Every case runs afresh unless --cache DIR
is given: each result is then kept in DIR/cases as it finishes, and a run again loads
those of the same case and the same code (the package, its models and this file:
studies.engine.CodeFingerprint), so an interrupted comparison goes on where it stopped.
"""

import argparse
import dataclasses
import json
import time
import traceback
from pathlib import Path

import numpy as np

from benchmarks.study_records import Environment, ResultOf, WriteJson
from drake_pathfollow.analysis.metrics import TrackingSignals
from drake_pathfollow.runs.comparison import (COLUMNS, CONTROLLER_LABELS, DISTURBANCES, PATHS,
                                         REFERENCE, SCENARIOS, AddRatios, Case, Cases,
                                         MakeCaseScenario, SummaryLines)
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.planning.scenario_path import MakeDesiredPath
from drake_pathfollow.runs.simulate import SimulateScenario, SimulationError
from drake_pathfollow.studies.options import AddStudyArguments, RunStudyFromArguments

# Every this many samples (4 ms ticks) of a run go into the figures.
FIGURE_DECIMATION = 5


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


def _Cell(result, key, scale, fmt) -> str:
    value = result["metrics"].get(key)
    if value is None:
        return "—"
    text = fmt.format(value * scale)
    ratio = result["ratios"].get(key)
    if result["case"]["controller"] != REFERENCE and ratio is not None:
        text += f" ({ratio:.2g}×)"
    return text


def _Processes(jobs) -> str:
    # --jobs local workers, or the address of the Dask cluster that ran the cases.
    return f"{jobs} processes" if isinstance(jobs, int) else f"the Dask cluster at {jobs}"


def _Describe(result: dict) -> str:
    m, case = result["metrics"], result["case"]
    rms = m.get("cross_track_rms_m")
    wall = "?" if result["wall_s"] is None else f"{result['wall_s']:.0f}"
    return (f"{case['path']:17s} {case['disturbance']:16s} {case['controller']:16s} "
            f"done={m.get('path_completed')} "
            f"rms={'—' if rms is None else f'{rms * 1e3:.3f} mm'} ({wall} s wall)"
            + (f" ERROR {result['error'].splitlines()[0]}" if result["error"] else ""))


def WriteMarkdown(filename: Path, results: list, environment: dict) -> None:
    lines = [
        "# Converging path against the baselines",
        "",
        f"Produced by `make compare` (`.venv/bin/python -m benchmarks.compare`, "
        f"{environment['date']}, Python {environment['python']}, {environment['machine']}, "
        f"{_Processes(environment['jobs'])}, {environment['wall_s']:.0f} s in all; compute "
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
    parser.add_argument("--quick", action="store_true", help="the gear flank only")
    parser.add_argument("--render", action="store_true",
                        help="only rewrite compare.md from compare.json (no runs)")
    AddStudyArguments(parser, jobs=2)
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
    # The long paths first (a scheduler starts tasks in the order given), so that the
    # workers finish together.
    order = sorted(range(len(cases)), key=lambda i: cases[i].path == "gear_flank")
    records = RunStudyFromArguments([cases[i] for i in order], RunCase, args,
                                    lambda record: _Describe(ResultOf(record, series=None)))
    results = [ResultOf(record, series=None) for record in records]
    rank = {(c.path, c.disturbance, c.controller): i for i, c in enumerate(cases)}
    results.sort(key=lambda r: rank[r["case"]["path"], r["case"]["disturbance"],
                                    r["case"]["controller"]])
    AddRatios(results)
    environment = Environment(jobs=args.scheduler or args.jobs,
                              wall_s=time.perf_counter() - wall_start)
    environment["figures"] = SaveFigures(results, args.out)
    for result in results:
        result.pop("series", None)
    WriteJson(args.out / "compare.json", environment, results)
    WriteMarkdown(args.out / "compare.md", results, environment)
    print(f"wrote {args.out / 'compare.md'}, compare.json and the figures "
          f"in {environment['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
