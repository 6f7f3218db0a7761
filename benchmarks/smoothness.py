"""How smooth the commands are at production speed, with the defaults a user gets.

Every shipped scenario asked at 50 and 100 mm/s with its own settings (what
`drake-pathfollow simulate NAME --speed V` runs), under each tool_plane heading policy and
tool_axis. Where closed_loop.py raises the speed profile's ramp and the angular caps for
its production rows, this runs the defaults, and reports what a tick-scale jolt shows:

- *α min*, *ticks α < 0.95*: the diff IK scaling the asked twist (it keeps the joints
  within their limits; a jolt in the command makes it scale);
- *joint at limit*: ticks on which a joint's commanded acceleration (the diff IK's q̇
  differenced) is at 99 % of its limit or more;
- *largest Δv/T*, *largest Δω/T*: the commanded twist's largest change in one tick,
  m/s² and rad/s² (a bend turns v at v²κ; a step is far more).

The probe behind it found the held heading's feed-forward stepping at every plan row
(vertical_stretch, α 0.41–0.75 from 15 mm/s) and the return to the end point starting
at speed from rest (gear_flank at 100 mm/s, α 0.61).

Writes smoothness.md and smoothness.json in --out. The cases run as a study on Dask
(drake_pathfollow.studies), as closed_loop.py's do.

Run: .venv/bin/python -m benchmarks.smoothness [--out DIR] [--jobs N]
[--scheduler tcp://HOST:8786] [--cache DIR]
"""

import argparse
import dataclasses
import time
import traceback
from pathlib import Path

import numpy as np

from benchmarks.study_records import Environment, ResultOf, WriteJson
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.runs.simulate import SimulateScenario, SimulationError
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.studies.options import AddStudyArguments, RunStudyFromArguments

SCENARIOS = ModelsDirectory() / "scenarios"
SPEEDS = [0.05, 0.10]
# (travel, heading): the tool_plane policies and the paper's tool_axis.
MODES = [("tool_plane", "hold"), ("tool_plane", "follow"), ("tool_plane", "reverse"),
         ("tool_axis", "hold")]
# A joint's commanded acceleration at this share of its limit counts as at the limit.
AT_LIMIT = 0.99


@dataclasses.dataclass
class Case:
    scenario: str
    speed: float
    travel: str
    heading: str


def Cases() -> list[Case]:
    names = sorted(path.stem for path in SCENARIOS.glob("*.yaml"))
    return [Case(name, speed, travel, heading)
            for speed in SPEEDS for name in names for travel, heading in MODES]


def Smoothness(log, acceleration_limit) -> dict:
    """The command's smoothness over a run's log (module docstring)."""
    t = np.asarray(log.t)
    T = np.diff(t)
    V = np.asarray(log.V_WE_desired)
    alpha = np.asarray(log.alpha).ravel()
    q_ddot = np.abs(np.diff(np.asarray(log.v_command), axis=0)) / T[:, None]
    return {
        "alpha_below_095_ticks": int(np.count_nonzero(alpha < 0.95)),
        "joint_at_limit_ticks": int(np.count_nonzero(
            (q_ddot >= AT_LIMIT * np.asarray(acceleration_limit)).any(axis=1))),
        "largest_linear_step_mps2": float(
            (np.linalg.norm(np.diff(V[:, 3:], axis=0), axis=1) / T).max()),
        "largest_angular_step_radps2": float(
            (np.linalg.norm(np.diff(V[:, :3], axis=0), axis=1) / T).max()),
    }


def RunCase(case: Case) -> dict:
    scenario = LoadScenario(filename=SCENARIOS / f"{case.scenario}.yaml")
    scenario.path.speed = case.speed
    scenario.controller.travel = case.travel
    scenario.controller.heading = case.heading
    start = time.perf_counter()
    smoothness, error = {}, None
    try:
        result = SimulateScenario(scenario)
        metrics = result.metrics
        smoothness = Smoothness(result.log, result.built.limits.acceleration)
    except SimulationError as e:
        metrics, error = e.metrics or {}, str(e)
    except Exception as e:  # noqa: BLE001 — a case that breaks is a result too
        metrics, error = {}, f"{type(e).__name__}: {e}\n{traceback.format_exc()}"
    keep = ("path_completed", "ik_alpha_min", "tracking_cross_track_rms_m",
            "final_position_error_m")
    return {"case": dataclasses.asdict(case), "error": error,
            "metrics": {key: metrics.get(key) for key in keep} | smoothness,
            "wall_s": time.perf_counter() - start}


def _Mode(case: dict) -> str:
    return (case["travel"] if case["travel"] == "tool_axis"
            else f"{case['travel']}, {case['heading']}")


def _Cell(value, fmt: str, scale: float = 1.0) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "**no**"
    return fmt.format(value if scale == 1.0 else value * scale)


def WriteMarkdown(filename: Path, results: list, environment: dict) -> None:
    lines = [
        "# Command smoothness at production speed, with the defaults",
        "",
        f"Produced by `.venv/bin/python -m benchmarks.smoothness` ({environment['date']}, "
        f"Python {environment['python']}, {environment['machine']}).",
        "",
        "Every shipped scenario asked at the speed with its own settings "
        "(`drake-pathfollow simulate NAME --speed V`: its own start offset, the default "
        "speed profile of 0.05 m/s² and 1 m/s³, which caps short paths below the asked "
        "speed), on the simulated IRB 120 with the ABB-like lag. *α min* and *ticks "
        "α < 0.95*: the diff IK scaling the asked twist; *joint at limit*: ticks with a "
        f"joint's commanded acceleration at {AT_LIMIT:.0%} of its limit or more; "
        "*largest Δv/T*, *Δω/T*: the commanded twist's largest change in one tick (a bend "
        "turns v at v²κ; the start's converging turn and the approach-axis cap's 20 rad/s² "
        "are the usual largest); *tracking rms*: once on the path.",
        "",
    ]
    columns = ["scenario", "mode", "done", "α min", "ticks α < 0.95", "joint at limit",
               "largest Δv/T (m/s²)", "largest Δω/T (rad/s²)", "tracking rms (mm)",
               "final error (mm)"]
    for speed in SPEEDS:
        lines += [f"## {speed * 1e3:.0f} mm/s asked", "",
                  "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
        for result in results:
            case, m = result["case"], result["metrics"]
            if case["speed"] != speed:
                continue
            done = m.get("path_completed") if not result["error"] else False
            lines.append("| " + " | ".join([
                case["scenario"], _Mode(case), _Cell(done, "{}"),
                _Cell(m.get("ik_alpha_min"), "{:.3f}"),
                _Cell(m.get("alpha_below_095_ticks"), "{}"),
                _Cell(m.get("joint_at_limit_ticks"), "{}"),
                _Cell(m.get("largest_linear_step_mps2"), "{:.2f}"),
                _Cell(m.get("largest_angular_step_radps2"), "{:.1f}"),
                _Cell(m.get("tracking_cross_track_rms_m"), "{:.4f}", 1e3),
                _Cell(m.get("final_position_error_m"), "{:.3f}", 1e3)]) + " |")
        errors = [r for r in results if r["case"]["speed"] == speed and r["error"]]
        if errors:
            lines += ["", "Runs that stopped:", ""]
            lines += [f"- {r['case']['scenario']} ({_Mode(r['case'])}): "
                      f"{r['error'].splitlines()[0]}" for r in errors]
        lines.append("")
    filename.write_text("\n".join(lines) + "\n")


def _Describe(result: dict) -> str:
    case, m = result["case"], result["metrics"]
    return (f"{case['scenario']:22s} {case['speed'] * 1e3:3.0f} mm/s {_Mode(case):22s} "
            f"done={m.get('path_completed')} α min={m.get('ik_alpha_min')} "
            f"at limit={m.get('joint_at_limit_ticks')}"
            + (f" ERROR {result['error'].splitlines()[0]}" if result["error"] else ""))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    AddStudyArguments(parser, jobs=2)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    records = RunStudyFromArguments(Cases(), RunCase, args,
                                    lambda record: _Describe(ResultOf(record)))
    results = [ResultOf(record) for record in records]
    environment = Environment()
    WriteJson(args.out / "smoothness.json", environment, results)
    WriteMarkdown(args.out / "smoothness.md", results, environment)
    print(f"wrote {args.out / 'smoothness.md'} and smoothness.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
