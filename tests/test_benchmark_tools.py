"""The loop benchmarks' own tools: the patches they make while they measure (loop_stages'
timers, loop_floor's stubs) must all be undone, also when the run fails, or a benchmark run
in the same process as anything else would leave the product changed; and bench_loop's
fastest-over-runs percentiles."""

import numpy as np
import pytest

from benchmarks import bench_egm_tick, bench_loop, loop_floor, loop_stages
from drake_pathfollow.controllers.converging_path_controller import ConvergingPathController
from drake_pathfollow.path.projection import PathProjector
from drake_pathfollow.systems.differential_ik import DifferentialIK
from drake_pathfollow.systems.run_recorder import RunRecorder

PATCHED_BY_THE_FLOOR = [(PathProjector, "Project"), (ConvergingPathController, "CalcCommand"),
                        (DifferentialIK, "_UpdateCommands"), (RunRecorder, "_Record")]


def _Originals(pairs):
    return {(cls, name): cls.__dict__[name] for cls, name in pairs}


@pytest.mark.parametrize("variant", loop_floor.VARIANTS)
def test_the_floor_stubs_are_undone_even_after_an_error(variant):
    before = _Originals(PATCHED_BY_THE_FLOOR)
    with pytest.raises(RuntimeError, match="inside"):
        with loop_floor._Stubbed(variant):
            if variant != loop_floor.VARIANTS[0]:
                assert DifferentialIK.__dict__["_UpdateCommands"] is not before[
                    (DifferentialIK, "_UpdateCommands")]
            raise RuntimeError("inside")
    assert _Originals(PATCHED_BY_THE_FLOOR) == before


@pytest.mark.parametrize("stages", ["loop", "egm"])
def test_the_stage_timers_are_undone_even_after_an_error(stages):
    # The simulated loop's stages (loop_stages) and the EGM station's (bench_egm_tick).
    stages = loop_stages.STAGES if stages == "loop" else bench_egm_tick.EGM_STAGES
    pairs = [entry for entries in stages.values() for entry in entries]
    before = _Originals(pairs)
    clock = loop_stages.StageClock(stages)
    with pytest.raises(RuntimeError, match="inside"):
        with loop_stages.TimedStages(clock):
            assert _Originals(pairs) != before
            raise RuntimeError("inside")
    assert _Originals(pairs) == before


def test_fastest_over_runs_takes_each_ticks_minimum_before_the_percentile():
    # Tick k's fastest over the runs: [1, 1, 3, 2, 2] (a run's slow spell is dropped);
    # numpy's linear percentile of five values: p50 = the middle one, p99 = 3 - 0.04 * 1.
    runs = [np.array([1.0, 5.0, 3.0, 2.0, 9.0]), np.array([2.0, 1.0, 4.0, 2.0, 2.0])]
    percentiles = bench_loop.CodeOwnTickPercentiles(runs)
    assert percentiles["tick_fastest_p50_s"] == pytest.approx(2.0)
    assert percentiles["tick_fastest_p99_s"] == pytest.approx(3.0 - 0.04 * 1.0)


def test_fastest_over_runs_is_not_given_for_runs_of_different_ticks():
    assert bench_loop.CodeOwnTickPercentiles([np.ones(3), np.ones(4)]) == {}


def test_smoothness_counts_the_commands_steps_and_limit_ticks_by_hand():
    # Four ticks of 4 ms: the translation steps by 10 mm/s once (2.5 m/s²), ω by
    # 0.02 rad/s (5 rad/s²); α below 0.95 on two ticks; joint 2's commanded rate steps by
    # 0.04 rad/s (10 rad/s², at its limit of 10) once and by 0.0395 (9.875, under
    # 99 % of it) once.
    from types import SimpleNamespace

    from benchmarks import smoothness
    V = np.zeros((4, 6))
    V[2:, 3] = 0.01
    V[3, 2] = 0.02
    v_command = np.zeros((4, 6))
    v_command[1, 1] = 0.04
    v_command[2:, 1] = 0.04 + 0.0395
    log = SimpleNamespace(t=[0.0, 0.004, 0.008, 0.012], V_WE_desired=V,
                          alpha=[1.0, 0.9, 0.96, 0.5], v_command=v_command)
    result = smoothness.Smoothness(log, [10.0] * 6)
    assert result["alpha_below_095_ticks"] == 2
    assert result["joint_at_limit_ticks"] == 1
    assert result["largest_linear_step_mps2"] == pytest.approx(2.5, rel=1e-12)
    assert result["largest_angular_step_radps2"] == pytest.approx(5.0, rel=1e-12)
