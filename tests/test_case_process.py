"""A study case in a forked child (studies.case_process): its result, its errors, its
death, and the memory it leaves behind in the worker: none."""

import gc
import os
import signal

import numpy as np
import pytest
from pydrake.systems.framework import LeafSystem

from drake_pathfollow.studies import engine
from drake_pathfollow.studies.case_process import CanFork, RunInChild

pytestmark = pytest.mark.skipif(not CanFork(), reason="no os.fork here")


class _Probe(LeafSystem):
    """A Python system with a port: pydrake 1.51 never frees one (drake#23930)."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorInputPort("u", 1)


def _Build(n: int) -> dict:
    systems = [_Probe() for _ in range(n)]
    return {"built": len(systems), "pid": os.getpid()}


def _Alive() -> int:
    gc.collect()
    return sum(type(o) is _Probe for o in gc.get_objects())


def test_a_case_runs_in_a_child_and_its_systems_die_with_it():
    before = _Alive()
    result, error = RunInChild(_Build, 50)
    assert error is None and result["built"] == 50
    assert result["pid"] != os.getpid()
    assert _Alive() == before
    # The same in this process: the systems stay, which is why cases are forked. (If a
    # pydrake frees them, this test says the isolation may go.)
    _Build(5)
    assert _Alive() == before + 5


def _Raise(text):
    raise ValueError(text)


def _Die(number):
    os.kill(os.getpid(), number)


def _Unpicklable():
    return {"f": lambda: None}


def test_what_a_child_raises_or_how_it_died_is_the_cases_error():
    result, error = RunInChild(_Raise, "bad gain")
    assert result is None and error.startswith("ValueError: bad gain\nTraceback")
    result, error = RunInChild(_Die, signal.SIGKILL)
    assert result is None
    assert error == "the case's process ended without a result (killed by SIGKILL)"
    result, error = RunInChild(_Unpicklable)
    assert result is None and error.startswith("the case's result cannot be pickled")


def _Numbers(x):
    return {"value": float(np.sqrt(x))}


def test_run_one_isolated_and_not_give_the_same_record():
    isolated = engine.RunOne(_Numbers, 4.0)
    inline = engine.RunOne(_Numbers, 4.0, isolated=False)
    assert isolated["result"] == inline["result"] == {"value": 2.0}
    assert isolated["error"] is None and isolated["code"] == inline["code"]
    failed = engine.RunOne(_Raise, "no")
    assert failed["result"] is None and failed["error"].startswith("ValueError: no")
