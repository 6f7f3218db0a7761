"""The walk of a scenario's raw YAML document against the dataclasses, before Drake's
loader: an unknown key or a value of the wrong kind is named by its full key
(``path.sped``), which Drake's own message does not do."""

import dataclasses
import typing
from typing import Union

from drake_pathfollow.scenario.config import ScenarioError
from drake_pathfollow.scenario.number_checks import Clipped, IsFinite
from drake_pathfollow.spelled_units import WithoutUnitHint
from drake_pathfollow.yaml_input import TaggedMapping


def CheckDocumentKeys(document, schema, prefix: str, where: str) -> None:
    if not isinstance(document, dict):
        return  # Drake's loader reports wrong types with their value
    hints = typing.get_type_hints(schema)
    for key, value in document.items():
        name = f"{prefix}{key}"
        if key not in hints:
            known = ", ".join(f.name for f in dataclasses.fields(schema))
            raise ScenarioError(f"{where}: unknown key '{name}' (known here: {known})")
        hint = hints[key]
        options = typing.get_args(hint) if typing.get_origin(hint) is Union else (hint,)
        classes = [option for option in options if dataclasses.is_dataclass(option)]
        if isinstance(value, TaggedMapping):
            matching = [c for c in classes if c.__name__ == value.tag]
            if not matching:
                names = ", ".join(f"!{c.__name__}" for c in classes)
                raise ScenarioError(
                    f"{where}: '{name}' has the tag !{value.tag}, which is not one of "
                    f"{names}")
            CheckDocumentKeys(value, matching[0], f"{name}.", where)
        elif isinstance(value, dict) and len(classes) == 1:
            CheckDocumentKeys(value, classes[0], f"{name}.", where)
        elif classes and not isinstance(value, dict):
            spelled = " or ".join(
                f"!{c.__name__} {{...}}" if len(classes) > 1 else "a mapping {...} of "
                f"{', '.join(f.name for f in dataclasses.fields(c))}" for c in classes)
            raise ScenarioError(
                f"{where}: '{name}' must be {spelled}, got {Clipped(repr(value))}")
        elif hint in _SCALARS:
            _CheckScalar(hint, value, name, where)
        elif typing.get_origin(hint) is list:
            (item,) = typing.get_args(hint)
            if not isinstance(value, list):
                raise ScenarioError(f"{where}: '{name}' must be a list of "
                                    f"{_ItemsSpelled(item)}, got {Clipped(repr(value))}")
            for index, element in enumerate(value):
                if dataclasses.is_dataclass(item):
                    # A list of mappings (disturbances.pushes): each one's keys.
                    if not isinstance(element, dict):
                        raise ScenarioError(
                            f"{where}: '{name}[{index}]' must be a mapping {{...}} of "
                            f"{', '.join(f.name for f in dataclasses.fields(item))}, got "
                            f"{Clipped(repr(element))}")
                    CheckDocumentKeys(element, item, f"{name}[{index}].", where)
                    continue
                # Finite or not: CheckScenario says so of the whole vector.
                _CheckScalar(item, element, f"{name}[{index}]", where, finite=False)
        elif typing.get_origin(hint) is dict:
            _, item = typing.get_args(hint)
            if not isinstance(value, dict):
                raise ScenarioError(f"{where}: '{name}' must be a mapping of names to "
                                    f"{_ItemsSpelled(item)}, got {Clipped(repr(value))}")
            for key_, element in value.items():
                _CheckScalar(item, element, f"{name}.{key_}", where)


_SCALARS = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}
_PLURALS = {float: "numbers", int: "integers", bool: "true or false", str: "strings"}


def _ItemsSpelled(item) -> str:
    """What a list of ``item`` holds, in words: "numbers", or for a list of mappings
    (disturbances.pushes) "mappings [{at, force, ...}, ...]" (a mapping where the list
    was meant raised a KeyError: third new-user round)."""
    if dataclasses.is_dataclass(item):
        keys = ", ".join(f.name for f in dataclasses.fields(item))
        return f"mappings, one a line ('- {{{keys}}}')"
    return _PLURALS[item]


def _CheckScalar(hint, value, name: str, where: str, *, finite: bool = True) -> None:
    if not _ScalarFits(hint, value):
        # "5 mm" for a float: the refusal says what to write (0.005).
        hint_text = WithoutUnitHint(value) if hint in (float, int) else ""
        raise ScenarioError(f"{where}: '{name}' must be {_SCALARS[hint]}, got "
                            f"{Clipped(repr(value))}{hint_text}")
    # No field of a scenario means anything by .inf or .nan: refused here with the key,
    # not deep inside the run.
    if finite and hint is float and not IsFinite(value):
        raise ScenarioError(
            f"{where}: '{name}' must be a finite number, got {Clipped(str(value))}")


def _ScalarFits(hint, value) -> bool:
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, hint)
