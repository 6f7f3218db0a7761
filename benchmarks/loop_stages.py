"""Where a closed-loop tick's wall time goes, stage by stage (for bench_loop).

Each stage's Python entry points (the calcs and events Drake calls) are wrapped, before
the diagram is built, with a timer that keeps *exclusive* time: a stage's time excludes
the time of the stages it evaluates through its input ports (the controller's command
evaluates the projection, the diff IK's update the command, the recorder all of them).
What no wrapper covers is Drake's own work: the plant's integration, the framework's
event dispatch and port evaluation in C++, and whatever Python is not listed here.

Run alone: .venv/bin/python -m benchmarks.loop_stages [--duration S]
"""

import argparse
import contextlib
import time

from benchmarks.blade_loop import StartBladeLoop
from drake_pathfollow.controllers.path_controller import PathController
from drake_pathfollow.station import sim_egm_robot
from drake_pathfollow.systems.differential_ik import DifferentialIK
from drake_pathfollow.systems.projector import Projector
from drake_pathfollow.systems.run_recorder import RunRecorder

# Stage -> the (class, method name) entry points it is made of.
STAGES = {
    "projection": [(Projector, "_CalcProjection"), (Projector, "_UpdateHint")],
    "controller": [(PathController, "_CalcCachedCommand"), (PathController, "_Update")],
    "differential IK": [(DifferentialIK, "_StartTick"),
                        (DifferentialIK, "_UpdateCommands")],
    "recorder": [(RunRecorder, "_Record")],
    "station (Python)": [
        (sim_egm_robot.EgmReferenceFilter, "_UpdateCycle"),
        (sim_egm_robot.EgmReferenceFilter, "_CalcServoCommand"),
        (sim_egm_robot.EgmReferenceFilter, "_CalcPositionCommanded"),
        (sim_egm_robot.EgmReferenceFilter, "_CalcVelocityCommanded"),
        (sim_egm_robot.EgmReferenceFilter, "_CalcLimitStatus"),
        (sim_egm_robot.EgmMeasurementSampler, "_UpdateSample"),
        (sim_egm_robot.EgmMeasurementSampler, "_CalcPositionMeasured"),
        (sim_egm_robot.EgmMeasurementSampler, "_CalcVelocityMeasured"),
        (sim_egm_robot._CycleSaturationFlags, "_UpdateCycle"),
        (sim_egm_robot.TcpPoseFromPositions, "_CalcX_WE"),
    ],
}
REST = "Drake (integration, events, ports) and the rest"


class StageClock:
    """Exclusive wall time per stage: a stack of the entry points being run."""

    def __init__(self, stages=None):
        self.stages = STAGES if stages is None else stages
        self.seconds = {stage: 0.0 for stage in self.stages}
        self.calls = {stage: 0 for stage in self.stages}
        self._stack = []  # [stage, start, time of the children]

    def Wrap(self, stage, function):
        def Timed(*args, **kwargs):
            self._stack.append([stage, time.perf_counter(), 0.0])
            try:
                return function(*args, **kwargs)
            finally:
                _, start, children = self._stack.pop()
                elapsed = time.perf_counter() - start
                self.seconds[stage] += elapsed - children
                self.calls[stage] += 1
                if self._stack:
                    self._stack[-1][2] += elapsed
        return Timed


@contextlib.contextmanager
def TimedStages(clock):
    originals = []
    for stage, entries in clock.stages.items():
        for cls, name in entries:
            original = cls.__dict__[name]
            originals.append((cls, name, original))
            setattr(cls, name, clock.Wrap(stage, original))
    try:
        yield
    finally:
        for cls, name, original in originals:
            setattr(cls, name, original)


def MeasureStages(duration: float = 5.0, kinematic: bool = False) -> dict:
    """Per-tick wall time of each stage over ``duration`` simulated seconds of the blade
    scenario (after 0.5 s of warm-up), in ms, with the total and the rest."""
    clock = StageClock()
    # The wrappers must be in place when the systems bind their callbacks.
    with TimedStages(clock):
        built, simulator = StartBladeLoop(kinematic)
        simulator.AdvanceTo(0.5)
        before = dict(clock.seconds)
        start = time.perf_counter()
        simulator.AdvanceTo(0.5 + duration)
        wall = time.perf_counter() - start
    built.recorder.Close()
    ticks = round(duration / built.plan.period)
    per_tick = {stage: 1e3 * (clock.seconds[stage] - before[stage]) / ticks
                for stage in STAGES}
    per_tick[REST] = 1e3 * wall / ticks - sum(per_tick.values())
    return {"mode": "kinematic" if kinematic else "dynamic", "ticks": ticks,
            "wall_s": wall, "tick_ms": 1e3 * wall / ticks, "stages_ms": per_tick}


def MarkdownLines(profile: dict) -> list[str]:
    total = profile["tick_ms"]
    lines = [f"Where a tick's {total:.3f} ms go ({profile['mode']} station, "
             f"{profile['ticks']} ticks, wall time per tick, exclusive of the stages a "
             "stage evaluates; benchmarks/loop_stages.py):", "",
             "| stage | ms per tick | share |", "|---|---:|---:|"]
    for stage, ms in sorted(profile["stages_ms"].items(), key=lambda item: -item[1]):
        lines.append(f"| {stage} | {ms:.3f} | {100 * ms / total:.0f} % |")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0)
    args = parser.parse_args(argv)
    print("\n".join(MarkdownLines(MeasureStages(args.duration))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
