"""Closed-loop results: every scenario under both direction laws, and the same paths at
industrial finishing speeds, on the simulated IRB 120 with the ABB-like lag.

Writes benchmarks/results/closed_loop.md and .json (the results file the README links).

Run: .venv/bin/python -m benchmarks.closed_loop [--out DIR] [--jobs N] [--quick]
[--scheduler tcp://HOST:8786] [--cache DIR]

The cases run as a study on Dask (drake_pathfollow.studies): a local cluster of --jobs
worker processes, or the cluster at --scheduler. Every case runs afresh unless --cache DIR
is given: each result is then kept in DIR/cases as it finishes, and a run again loads
those of the same case and the same code (the package, its models and this file:
studies.engine.CodeFingerprint), so an interrupted benchmark goes on where it stopped.
"""

import argparse
import dataclasses
import math
import time
import traceback
from pathlib import Path

from benchmarks.study_records import Environment, ResultOf, WriteJson
from drake_pathfollow.analysis.display_units import DisplayUnit, Header
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.runs.simulate import SimulateScenario, SimulationError
from drake_pathfollow.studies.options import AddStudyArguments, RunStudyFromArguments

SCENARIOS = ModelsDirectory() / "scenarios"
# (scenario file, label) of the contract runs: the paper's two experiments, a helix and
# the single 7 mm flank, each from 10 mm beside the path; the vertical stretch; and the
# two paths of tight turns (started on the path).
PATHS = [("blade_sanding", "blade raster, 8 mm/s"),
         ("gear_chamfer", "gear tooth, 2 mm/s"),
         ("gear_flank", "gear flank (7 mm), 2 mm/s"),
         ("helix", "helix, 10 mm/s"),
         ("vertical_stretch", "vertical stretch, 8 mm/s"),
         ("saddle_bends", "saddle, two 4.5 mm bends, 10 mm/s"),
         ("raster_4mm", "3-pass raster, 4 mm U-turns, 10 mm/s")]
# The paper's model (travel tool_axis) with the speed caps it was published with
# (speed_planner caps): these rows reproduce the previous results.
TOOL_AXIS_PATHS = PATHS[:5]
LAWS = ["theta_psi", "sphere"]
# Production speeds, every path started on it (the approach from 10 mm is the contract
# rows' business), in both travel modes. The speed profile's ramp is raised (1 m/s²,
# 20 m/s³: 100 mm/s within 7.5 mm), and the converging rate with the speed (the
# converging path's length v/|β_s| kept at 5 mm: β_s = -2 at 10 mm/s, -20 at 100).
# tool_axis turns the tool at v/R in every bend: its angular caps are raised as before
# (7 rad/s; 300 rad/s² lets its direction loop keep up). tool_plane turns only with the
# normal: 7 rad/s and 30 rad/s² (at the vertical stretch's edges, where the normal's
# turn rate steps, 60 left α < 0.95 on 1.1 % of the ticks at 100 mm/s and 30 on none,
# tracking rms 0.041 -> 0.028 mm).
FAST = {"max_acceleration": 1.0, "max_jerk": 20.0, "max_angular_speed": 7.0}
FAST_COMMAND_ANGULAR_ACCELERATION = {"tool_axis": 300.0, "tool_plane": 30.0}
FAST_CONVERGING_LENGTH = 0.005
FAST_PATHS = ["blade_sanding", "helix", "gear_flank", "vertical_stretch", "raster_4mm",
              "saddle_bends"]
FAST_SPEEDS = [0.05, 0.10, 0.20]
TRAVELS = ["tool_plane", "tool_axis"]

# The table's columns, (metrics key, name, format); the scale and unit come from the key
# (drake_pathfollow.analysis.display_units).
COLUMNS = [
    ("path_completed", "done", "{}"),
    ("cross_track_rms_m", "rms", "{:.4f}"),
    ("cross_track_max_m", "max", "{:.3f}"),
    ("tracking_cross_track_rms_m", "tracking rms", "{:.4f}"),
    ("tracking_cross_track_max_m", "tracking max", "{:.4f}"),
    ("speed_mean_mps", "speed mean", "{:.3f}"),
    ("speed_std_mps", "speed std", "{:.4f}"),
    ("speed_max_mps", "speed max", "{:.3f}"),
    ("speed_on_command_fraction", "on command ±1 %", "{:.3f}"),
    ("speed_fastest_constant_mps", "fastest constant", "{:.1f}"),
    ("speed_drop_count", "drops", "{}"),
    ("overshoot_m", "overshoot", "{:.4f}"),
    ("converged_at_s", "converged", "{:.2f}"),
    ("joint_6_range_deg", "joint 6 range", "{:.1f}"),
    ("ik_alpha_095_fraction", "α ≥ 0.95", "{:.4f}"),
    ("ik_alpha_min", "ik α min", "{:.3f}"),
    ("limit_events", "limit ticks", "{}"),
    ("tick_compute_p50_s", "tick p50", "{:.3f}"),
    ("realtime_factor", "RTF", "{:.2f}"),
]


@dataclasses.dataclass
class Case:
    group: str
    label: str
    scenario: str
    law: str
    speed: float | None = None
    travel: str = "tool_plane"
    heading: str = "hold"
    speed_planner: str = "toppra"


def Cases(quick: bool) -> list[Case]:
    cases = [Case("contract", label, name, "sphere") for name, label in PATHS]
    cases += [Case("tool_axis", label, name, law, travel="tool_axis", speed_planner="caps")
              for name, label in TOOL_AXIS_PATHS for law in LAWS]
    for speed in FAST_SPEEDS:
        for name in FAST_PATHS:
            for travel in TRAVELS:
                cases.append(Case("fast", f"{name}, {speed * 1e3:.0f} mm/s", name,
                                  "sphere", speed, travel=travel))
    if quick:
        cases = [c for c in cases if c.scenario in ("gear_flank", "vertical_stretch")]
    return cases


def RunCase(case: Case) -> dict:
    scenario = LoadScenario(filename=SCENARIOS / f"{case.scenario}.yaml")
    control = scenario.controller
    control.direction_law = case.law
    control.travel, control.heading = case.travel, case.heading
    control.speed_planner = case.speed_planner
    if case.speed is not None:
        scenario.path.speed = case.speed
        scenario.start_offset = [0.0, 0.0, 0.0]
        for key, value in FAST.items():
            setattr(control, key, value)
        control.command_angular_acceleration = FAST_COMMAND_ANGULAR_ACCELERATION[
            case.travel]
        control.beta_s = -case.speed / FAST_CONVERGING_LENGTH
    start = time.perf_counter()
    try:
        metrics = SimulateScenario(scenario).metrics
        error = None
    except SimulationError as e:
        metrics, error = e.metrics or {}, str(e)
    except Exception as e:  # noqa: BLE001 — a case that breaks is a result too
        metrics, error = {}, f"{type(e).__name__}: {e}\n{traceback.format_exc()}"
    # Derived columns: joint 6's travel in degrees, how many stretches the speed plan
    # drops below v.
    if metrics.get("joint_range_rad"):
        metrics["joint_6_range_deg"] = math.degrees(metrics["joint_range_rad"][5])
    if "speed_drops" in metrics:
        metrics["speed_drop_count"] = len(metrics["speed_drops"] or [])
    return {"case": dataclasses.asdict(case), "metrics": metrics, "error": error,
            "wall_s": time.perf_counter() - start}


def _Cell(metrics, key, fmt):
    value = metrics.get(key)
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "**no**"
    return fmt.format(value * DisplayUnit(key).scale)


def WriteMarkdown(filename: Path, results: list, environment: dict) -> None:
    lines = [
        "# Closed-loop results",
        "",
        f"Produced by `.venv/bin/python -m benchmarks.closed_loop` ({environment['date']}, "
        f"Python {environment['python']}, {environment['machine']}, shared 2-core "
        "machine: compute times are indicative).",
        "",
        "Simulated ABB IRB 120 in the dynamic station (1 ms plant step, 4 ms EGM cycle, "
        "8 ms delay + 6 ms first-order lag, one cycle of transport delay); the contract "
        "runs start as their scenarios say (10 mm beside the path, the saddle and the "
        "4 mm raster on it), the production-speed runs on the path. Columns are the metrics of DESIGN.md §6: *rms/max* "
        "over the steady window (from the first time the cross-track error stays under "
        "0.5 mm to the ramp-out: its max is therefore ~0.5 mm for every start off the "
        "path); *tracking rms/max* over the same window minus the first 3/|β_s| s (three "
        "time constants of the converging path), i.e. how well the tool stays on the path "
        "once there (started on the path: the whole steady window); speeds are the "
        "measured TCP speed over the steady window (after the ramp from rest, before the "
        "stop); *fastest constant*: the speed plan's fastest constant speed for the whole "
        "path, *drops*: its stretches below v; *on command ±1 %*: the share of the steady "
        "window whose measured speed is within 1 % of v of the commanded (the plan's) "
        "speed; *α ≥ 0.95*: the share of the steady "
        "window's ticks the diff IK ran at 95 % of the asked twist or more.",
        "",
    ]
    for group, title in (
            ("contract", "Contract runs (travel tool_plane, heading hold, Toppra's speed "
                         "plan: the defaults)"),
            ("tool_axis", "The paper's model (travel tool_axis, the speed caps it was "
                          "published with), both direction laws"),
            ("fast", "Production speeds (50, 100 and 200 mm/s), both travel modes, "
                     "started on the path")):
        lines += [f"## {title}", ""]
        header = ["run", "law", "travel"] + [Header(key, name) for key, name, _ in COLUMNS]
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "---|" * len(header))
        for result in results:
            case = result["case"]
            if case["group"] != group:
                continue
            cells = [case["label"], case["law"], case.get("travel", "tool_axis")] + [
                _Cell(result["metrics"], key, fmt) for key, _, fmt in COLUMNS]
            lines.append("| " + " | ".join(cells) + " |")
        errors = [r for r in results if r["case"]["group"] == group and r["error"]]
        if errors:
            lines += ["", "Runs that stopped:", ""]
            for r in errors:
                first_line = r["error"].splitlines()[0]
                lines.append(f"- {r['case']['label']} ({r['case']['law']}): {first_line}")
        lines.append("")
    filename.write_text("\n".join(lines) + "\n")


def _Describe(result: dict) -> str:
    m = result["metrics"]
    wall = "?" if result["wall_s"] is None else f"{result['wall_s']:.0f}"
    return (f"{result['case']['label']:32s} {result['case']['law']:10s} "
            f"done={m.get('path_completed')} rms={m.get('cross_track_rms_m')} "
            f"tracking max={m.get('tracking_cross_track_max_m')} ({wall} s wall)"
            + (f" ERROR {result['error'].splitlines()[0]}" if result["error"] else ""))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--quick", action="store_true", help="two short paths only")
    AddStudyArguments(parser, jobs=2)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    records = RunStudyFromArguments(Cases(args.quick), RunCase, args,
                                    lambda record: _Describe(ResultOf(record)))
    results = [ResultOf(record) for record in records]
    environment = Environment()
    WriteJson(args.out / "closed_loop.json", environment, results)
    WriteMarkdown(args.out / "closed_loop.md", results, environment)
    print(f"wrote {args.out / 'closed_loop.md'} and closed_loop.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
