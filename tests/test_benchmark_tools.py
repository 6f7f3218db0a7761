"""The loop benchmarks patch the product's classes while they measure (loop_stages' timers,
loop_floor's stubs): they must put every original back, also when the run fails, or a
benchmark run in the same process as anything else would leave the product changed."""

import pytest

from benchmarks import loop_floor, loop_stages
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


def test_the_stage_timers_are_undone_even_after_an_error():
    pairs = [entry for entries in loop_stages.STAGES.values() for entry in entries]
    before = _Originals(pairs)
    clock = loop_stages._StageClock()
    with pytest.raises(RuntimeError, match="inside"):
        with loop_stages._Timed(clock):
            assert _Originals(pairs) != before
            raise RuntimeError("inside")
    assert _Originals(pairs) == before
