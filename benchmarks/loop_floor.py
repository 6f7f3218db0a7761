"""What the closed loop costs with its maths taken out: the floor of the staged diagram.

The blade loop on the dynamic station, run as built and then with the control chain's
maths replaced by constants, so that what is left is the station, Drake's dispatch of the
chain's five systems (their events, ports and caches) and the recorder:

- ``as built``: the diagram BuildPathFollowingDiagram makes;
- ``chain maths stubbed``: the projection answers its first result again (no Newton),
  the controller's law returns one fixed command, the diff IK's update keeps its state
  (the arm holds still); every system, port and event is still there and still runs;
- ``chain maths and the recorder's row stubbed``: also the recorder's row is not read;
- ``one system for the chain, maths stubbed``: the station driven by a single LeafSystem
  in the chain's place, one update per tick that reads the measured joints and pose and
  appends a row of the recorder's width, its commands state outputs: what a chain fused
  into one system would cost before any of its maths (the lower bound for that design);
- ``station alone``: bench_station's run (sine references, nothing else).

The stubs are patched in around one build (a context manager, like loop_stages' timers),
so the diagram is otherwise the product's. If the loop with the maths stubbed is already
near 0.75 × the station alone's realtime factor, no speed-up of the maths can bring the
staged diagram to that ratio.

Run alone: .venv/bin/python -m benchmarks.loop_floor [--duration S] [--repeats N]
"""

import argparse
import array
import contextlib
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from benchmarks.bench_station import RunOnce as StationAloneOnce
from benchmarks.blade_loop import StartBladeLoop
from drake_pathfollow.controllers.converging_path_controller import (
    ConvergingPathController,
)
from drake_pathfollow.models import HomePositions, ModelsDirectory
from drake_pathfollow.path.projection import PathProjector
from drake_pathfollow.scenario import LoadScenario
from drake_pathfollow.station.make_station import MakeStation
from drake_pathfollow.systems.differential_ik import DifferentialIK
from drake_pathfollow.systems.run_recorder import RunRecorder

VARIANTS = ("as built", "chain maths stubbed", "chain maths and the recorder's row stubbed")
FUSED = "one system for the chain, maths stubbed"
# Floats in one recorder row of the blade loop (its 80 columns), for the fused stub.
_ROW_WIDTH = 80


class _FusedChainStub(LeafSystem):
    """In the chain's place: one periodic update at T/2 reading what the chain reads
    (q measured, X_WE measured), appending one row, and holding the commands."""

    def __init__(self, q0, period: float, X_WE_model):
        super().__init__()
        self._q_port = self.DeclareVectorInputPort("position_measured", len(q0))
        self._X_port = self.DeclareAbstractInputPort("X_WE_measured", X_WE_model)
        self._position = self.DeclareDiscreteState(np.asarray(q0, dtype=float))
        self._velocity = self.DeclareDiscreteState(len(q0))
        self.DeclareStateOutputPort("position", self._position)
        self.DeclareStateOutputPort("velocity", self._velocity)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.5 * period, self._Update)
        self.rows = array.array("d")
        self._padding = [0.0] * (_ROW_WIDTH - len(q0) - 3)

    def _Update(self, context, state):
        q = self._q_port.Eval(context)
        p_WE = self._X_port.EvalAbstract(context).get_value().translation()
        self.rows.extend(q.tolist())
        self.rows.extend(p_WE.tolist())
        self.rows.extend(self._padding)
        state.get_mutable_value(self._position)[:] = state.get_value(self._position)


def _FusedOnce(duration: float) -> float:
    """Realtime factor of the blade scenario's station under _FusedChainStub."""
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "blade_sanding.yaml")
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeStation(scenario).diagram)
    X_WE = station.GetOutputPort("X_WE_measured")
    stub = builder.AddSystem(_FusedChainStub(
        HomePositions(scenario.robot), scenario.station.egm_period, X_WE.Allocate()))
    builder.Connect(station.GetOutputPort("position_measured"),
                    stub.GetInputPort("position_measured"))
    builder.Connect(X_WE, stub.GetInputPort("X_WE_measured"))
    builder.Connect(stub.GetOutputPort("position"), station.GetInputPort("position_reference"))
    builder.Connect(stub.GetOutputPort("velocity"), station.GetInputPort("velocity_reference"))
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    simulator.AdvanceTo(0.2)
    start = time.perf_counter()
    simulator.AdvanceTo(0.2 + duration)
    return duration / (time.perf_counter() - start)


@contextlib.contextmanager
def _Stubbed(variant: str):
    patched = []

    def Patch(cls, name, function):
        patched.append((cls, name, cls.__dict__[name]))
        setattr(cls, name, function)

    if variant != VARIANTS[0]:
        original_project = PathProjector.__dict__["Project"]
        first = {}

        def Project(self, p, sbar_hint, window, reacquire_distance):
            if self not in first:
                first[self] = original_project(self, p, sbar_hint, window,
                                               reacquire_distance)
            return first[self]

        command = {}
        original_command = ConvergingPathController.__dict__["CalcCommand"]

        def CalcCommand(self, context, elapsed, reference):
            if self not in command:
                command[self] = original_command(self, context, elapsed, reference)
            return command[self]

        Patch(PathProjector, "Project", Project)
        Patch(ConvergingPathController, "CalcCommand", CalcCommand)
        Patch(DifferentialIK, "_UpdateCommands", lambda self, context, state: None)
    if variant == VARIANTS[2]:
        Patch(RunRecorder, "_Record", lambda self, context: None)
    try:
        yield
    finally:
        for cls, name, original in patched:
            setattr(cls, name, original)


def _LoopOnce(variant: str, duration: float) -> float:
    """Realtime factor of one blade run, ``duration`` simulated seconds after 0.2 s."""
    with _Stubbed(variant):
        built, simulator = StartBladeLoop()
        simulator.AdvanceTo(0.2)
        start = time.perf_counter()
        simulator.AdvanceTo(0.2 + duration)
        wall = time.perf_counter() - start
    built.recorder.Close()
    return duration / wall


def MeasureFloor(duration: float = 8.0, repeats: int = 3) -> dict:
    """Median realtime factor and wall ms per 4 ms tick of each variant and of the
    station alone, the runs alternated."""
    factors = {name: [] for name in (*VARIANTS, FUSED, "station alone")}
    for _ in range(repeats):
        for variant in VARIANTS:
            factors[variant].append(_LoopOnce(variant, duration))
        factors[FUSED].append(_FusedOnce(duration))
        factors["station alone"].append(StationAloneOnce(False, duration)["realtime_factor"])
    station = float(np.median(factors["station alone"]))
    rows = {}
    for name, values in factors.items():
        rtf = float(np.median(values))
        rows[name] = {"realtime_factor": rtf, "ms_per_tick": 4.0 / rtf,
                      "over_station_alone": rtf / station}
    return {"duration_s": duration, "repeats": repeats, "rows": rows}


def MarkdownLines(floor: dict) -> list[str]:
    lines = [f"The loop with its maths taken out (benchmarks/loop_floor.py; {floor['repeats']} "
             f"alternated runs of {floor['duration_s']:g} s each, medians): the "
             "projection answering its first result, the controller one fixed command, "
             "the diff IK keeping its state — every system, port and event still runs; "
             "and the station under one system in the chain's place (one update per "
             "tick reading the joints and pose, one row appended), the floor of a chain "
             "fused into one system.",
             "", "| run | RTF | wall ms per 4 ms tick | RTF / station alone |",
             "|---|---:|---:|---:|"]
    for name, row in floor["rows"].items():
        lines.append(f"| {name} | {row['realtime_factor']:.2f} | {row['ms_per_tick']:.3f} "
                     f"| {row['over_station_alone']:.2f} |")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=8.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    print("\n".join(MarkdownLines(MeasureFloor(args.duration, args.repeats))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
