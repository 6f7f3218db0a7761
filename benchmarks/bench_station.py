"""Benchmark of the simulated station alone: realtime factor, dynamic and kinematic.

The station of the default scenario (IRB 120, sanding tool, blade; 1 ms plant step,
4 ms EGM cycle) follows smooth joint references (a sine per joint, its derivative as
the speed reference) with nothing else in the diagram. Realtime factor = simulated
seconds per wall second, median over repeated runs; also the wall time per EGM cycle
and, as a check that the run did what it should, the steady lag of the measured joints
behind the references.

Run: .venv/bin/python -m benchmarks.bench_station [--out DIR] [--repeats N] [--duration S]
(S a whole number of the references' 2 s period)
"""

import argparse
import dataclasses
import json
import platform
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import VectorLogSink

from drake_pathfollow.models import HomePositions
from drake_pathfollow.scenario import LoadScenario, ScenarioReplace
from drake_pathfollow.station.make_station import MakeStation
from drake_pathfollow.station.sim_egm_robot import LIMIT_STATUS_EFFORT

# Sine references: small enough that no joint torque reaches its effort limit.
AMPLITUDE = np.array([0.10, 0.08, 0.08, 0.15, 0.15, 0.20])  # rad
FREQUENCY = 0.5  # Hz


class SineReference(LeafSystem):
    """q_ref = q0 + A sin(2π f t), v_ref its derivative."""

    def __init__(self, q0):
        super().__init__()
        self._q0 = np.asarray(q0, dtype=float)
        self.DeclareVectorOutputPort("position", 6, self._CalcPosition)
        self.DeclareVectorOutputPort("velocity", 6, self._CalcVelocity)

    def _CalcPosition(self, context, output):
        w = 2 * np.pi * FREQUENCY
        output.SetFromVector(self._q0 + AMPLITUDE * np.sin(w * context.get_time()))

    def _CalcVelocity(self, context, output):
        w = 2 * np.pi * FREQUENCY
        output.SetFromVector(AMPLITUDE * w * np.cos(w * context.get_time()))


def RunOnce(kinematic: bool, duration: float) -> dict:
    scenario = LoadScenario(data="{}")
    station_config = dataclasses.replace(scenario.station, kinematic=kinematic)
    scenario = ScenarioReplace(scenario, station=station_config)
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeStation(scenario).diagram)
    q0 = HomePositions(scenario.robot)
    reference = builder.AddSystem(SineReference(q0))
    builder.Connect(reference.GetOutputPort("position"),
                    station.GetInputPort("position_reference"))
    builder.Connect(reference.GetOutputPort("velocity"),
                    station.GetInputPort("velocity_reference"))
    # limit_status holds flags of the last cycle: log every cycle to count them.
    status_log = builder.AddSystem(VectorLogSink(
        station.GetOutputPort("limit_status").size(),
        publish_period=scenario.station.egm_period))
    builder.Connect(station.GetOutputPort("limit_status"), status_log.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(duration)
    wall = time.perf_counter() - start
    context = station.GetMyContextFromRoot(simulator.get_context())
    q = station.GetOutputPort("position_measured").Eval(context)
    # The cycle t_k the outputs show: the kinematic station samples at t_k, and the one
    # at ``duration`` runs at the start of the next step, so the last cycle before it;
    # the dynamic station samples x(t_k) half a plant step before t_k (SimEgmRobot), so
    # the cycle at ``duration`` itself. ``duration`` is a whole number of sine periods,
    # so that cycle is at or just before an upward zero crossing, where q alone gives
    # the lag: q - q0 = A_lagged sin(w (t - L)), A_lagged = A / sqrt(1 + (w tau)^2).
    period = station_config.egm_period
    if kinematic:
        t_k = (np.ceil(duration / period - 1e-9) - 1) * period
    else:
        t_k = np.floor((duration + 0.5 * station_config.plant_time_step) / period
                       + 1e-9) * period
    w = 2 * np.pi * FREQUENCY
    lagged_amplitude = AMPLITUDE / np.hypot(1.0, w * station_config.time_constant)
    phase = np.arcsin(np.clip((q - q0) / lagged_amplitude, -1, 1))
    lag = (w * t_k - 2 * np.pi * round(t_k * FREQUENCY) - phase) / w
    status = status_log.FindLog(simulator.get_context()).data().sum(axis=1)
    return {"wall_s": wall, "realtime_factor": duration / wall,
            "wall_per_cycle_s": wall / (duration / period),
            "lag_s": float(np.median(lag)),
            "reference_clamps": int(status[:LIMIT_STATUS_EFFORT.start].sum()),
            "torque_saturated_steps": int(status[LIMIT_STATUS_EFFORT].sum()),
            "expected_lag_s": station_config.delay
            + np.arctan(w * station_config.time_constant) / w}


def Measure(kinematic: bool, duration: float, repeats: int) -> dict:
    runs = [RunOnce(kinematic, duration) for _ in range(repeats)]
    factors = [r["realtime_factor"] for r in runs]
    return {
        "mode": "kinematic" if kinematic else "dynamic",
        "duration_s": duration,
        "repeats": repeats,
        "realtime_factor_median": float(np.median(factors)),
        "realtime_factor_min": float(np.min(factors)),
        "realtime_factor_max": float(np.max(factors)),
        "wall_per_cycle_median_s": float(np.median([r["wall_per_cycle_s"] for r in runs])),
        "lag_s": runs[-1]["lag_s"],
        "expected_lag_s": runs[-1]["expected_lag_s"],
        "reference_clamps": runs[-1]["reference_clamps"],
        "torque_saturated_steps": runs[-1]["torque_saturated_steps"],
    }


def _WriteMarkdown(filename: Path, environment: dict, results: list) -> None:
    lines = [
        "# Simulated station: realtime factor",
        "",
        f"Produced by `.venv/bin/python -m benchmarks.bench_station` ({environment['date']},"
        f" Python {environment['python']}, {environment['machine']}; shared 2-core "
        "machine, so times are indicative).",
        "",
        "Default scenario (IRB 120, sanding tool, blade), the station alone: 1 ms plant "
        "step, 4 ms EGM cycle, delay 8 ms, time constant 6 ms; references "
        f"q0 + A sin(2π·{FREQUENCY} Hz·t) with their derivative as speed reference. "
        "Realtime factor = simulated s / wall s (median, min, max over the repeats). The "
        "lag column checks the run: the measured joints' lag behind the references at "
        "the last zero crossing, median over the joints (the model: delay + atan(ωτ)/ω "
        "= 13.99 ms for this sine). Clamps: joint-cycles with a clamped reference; saturated: "
        "joint-cycles with a joint torque at its effort limit (the sine starts from rest "
        "at full speed, a speed jump the joints cannot make in one step).",
        "",
        "| mode | simulated (s) | repeats | realtime factor (median) | min | max | "
        "wall per EGM cycle (ms) | lag (ms) | model lag (ms) | clamps | saturated |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r['mode']} | {r['duration_s']:g} | {r['repeats']} | "
            f"{r['realtime_factor_median']:.1f} | {r['realtime_factor_min']:.1f} | "
            f"{r['realtime_factor_max']:.1f} | {1e3 * r['wall_per_cycle_median_s']:.3f} | "
            f"{1e3 * r['lag_s']:.3f} | {1e3 * r['expected_lag_s']:.3f} | "
            f"{r['reference_clamps']} | {r['torque_saturated_steps']} |")
    lines.append("")
    filename.write_text("\n".join(lines), encoding="utf-8")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results", help="output folder")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--duration", type=float, default=2.0,
                        help="simulated seconds per run")
    args = parser.parse_args(argv)
    if args.repeats < 1 or not args.duration > 0:
        parser.error("--repeats must be >= 1 and --duration > 0")
    if abs(args.duration * FREQUENCY - round(args.duration * FREQUENCY)) > 1e-9:
        parser.error(f"--duration must be a whole number of sine periods "
                     f"({1 / FREQUENCY:g} s) for the lag read-out")
    results = []
    for kinematic in (False, True):
        result = Measure(kinematic, args.duration, args.repeats)
        print(json.dumps(result), flush=True)
        results.append(result)
    environment = {
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "python": platform.python_version(), "machine": platform.machine(),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "station.json").write_text(
        json.dumps({"environment": environment, "results": results}, indent=2),
        encoding="utf-8")
    _WriteMarkdown(out / "station.md", environment, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
