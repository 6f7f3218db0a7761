"""ScenarioWarning: a value that is legal but unwise, said once however often the same
scenario is checked."""

import contextlib
import contextvars
import warnings


class ScenarioWarning(UserWarning):
    """A scenario value that is legal but unwise (CheckScenario says which and why).

    Its message is "<where>: <what>"; ``where`` (the file, or how the scenario was
    given) and ``what`` (the key and why) are kept apart, so that the same warning about
    the same scenario checked twice is told once (ScenarioWarningsOnce)."""

    def __init__(self, message: str, *, where: str = "", what: str = ""):
        super().__init__(message)
        self.where = where
        self.what = what or message


# The warnings said within ScenarioWarningsOnce, by what they say (None: outside it).
_WARNED: contextvars.ContextVar[set | None] = contextvars.ContextVar(
    "scenario_warnings_said", default=None)


@contextlib.contextmanager
def ScenarioWarningsOnce():
    """Within it, a ScenarioWarning says its key and problem once, however often the
    scenario is checked: the CLI checks a loaded file again with its options applied,
    and the same warning came twice, under two names for the same file (the first,
    with the file's name, is the one kept). Nested, the outermost one counts."""
    if _WARNED.get() is not None:
        yield
        return
    token = _WARNED.set(set())
    try:
        yield
    finally:
        _WARNED.reset(token)


def Warn(where: str, what: str) -> None:
    said = _WARNED.get()
    if said is not None:
        if what in said:
            return
        said.add(what)
    warnings.warn(ScenarioWarning(f"{where}: {what}", where=where, what=what), stacklevel=3)
