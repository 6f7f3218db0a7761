"""LoadScenario: a scenario from a YAML file or text, its keys and values checked, and
ScenarioReplace, a changed copy checked again."""

import dataclasses
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed

from drake_pathfollow.scenario.checks import CheckScenario
from drake_pathfollow.scenario.config import (
    Scenario,
    ScenarioError,
    ScenarioFolder,
    ScenarioSource,
    SetScenarioSource,
)
from drake_pathfollow.scenario.document_keys import CheckDocumentKeys
from drake_pathfollow.scenario.number_checks import Clipped
from drake_pathfollow.yaml_input import ParseYaml, ReadYamlText, YamlInputError

# Largest scenario file read, bytes: the shipped ones are 1-3 kB.
MAX_SCENARIO_FILE_BYTES = 1_000_000


def LoadScenario(*, filename: str | Path | None = None, data: str | None = None) -> Scenario:
    """Loads and checks a scenario from a YAML file or string.

    Unknown keys, wrong types and values out of range raise :class:`ScenarioError`
    naming the key (and the file). The file must be a regular file (after symlinks) of
    at most MAX_SCENARIO_FILE_BYTES, and not empty; YAML aliases (``*name``) and a key
    given twice are refused, before anything is expanded (see
    :mod:`drake_pathfollow.yaml_input`: a few hundred bytes of nested aliases expand to
    gigabytes, the "billion laughs"; a scenario is short enough to write its values
    out). Numbers may be written with an exponent (``1e-2``, ``1.0e6``), as YAML 1.2
    reads them.
    """
    where = str(filename) if filename is not None else "<scenario text>"
    try:
        if filename is not None:
            text = ReadYamlText(filename, what="scenario file",
                                max_bytes=MAX_SCENARIO_FILE_BYTES)
        else:
            text = data
            if len(text) > MAX_SCENARIO_FILE_BYTES:
                raise ScenarioError(
                    f"{where}: {len(text)} characters, more than the "
                    f"{MAX_SCENARIO_FILE_BYTES} a scenario may have")
        document = ParseYaml(text, where, what="scenario")
    except YamlInputError as e:
        raise ScenarioError(str(e)) from None
    if document is None:
        # Drake's loader would say "expected str, bytes or os.PathLike object, not
        # NoneType"; "{}" is the scenario of every default.
        raise ScenarioError(
            f"{where}: the scenario {'file' if filename is not None else 'text'} is empty "
            "(write {} for the default scenario)")
    if not isinstance(document, dict):
        # Drake's loader would say "YAML root was a <class 'list'> but should have been a
        # dict", which names neither what a scenario is nor how to write one.
        raise ScenarioError(
            f"{where}: a scenario must be a mapping of scenario fields (robot: irb120, "
            f"path: {{...}}, ...; {{}} for the defaults), this one's top level is "
            f"{_YAML_KINDS.get(type(document), 'a ' + type(document).__name__)}")
    # Drake's loader names an unknown key but not the section it is in; this walk of the
    # raw document against the dataclasses names the full key (path.sped).
    CheckDocumentKeys(document, Scenario, "", where)
    try:
        # The text already read and checked, not the file again (it may have changed).
        scenario = yaml_load_typed(schema=Scenario, data=text,
                                   allow_yaml_with_no_schema=False)
    except Exception as e:  # yaml_load_typed raises RuntimeError/KeyError/TypeError
        raise ScenarioError(f"{where}: {Clipped(str(e), 300)}") from e
    folder = None if filename is None else Path(filename).resolve().parent
    if folder is not None:
        _OwnModelsFrom(scenario, folder)
    CheckScenario(scenario, where=where)
    SetScenarioSource(scenario, where, folder)
    return scenario


def _OwnModelsFrom(scenario: Scenario, folder: Path) -> None:
    """A tool or workpiece given as a relative path to the user's own SDFormat file is
    the scenario file's folder's, as path.file is; made absolute here, since the plant
    is built from the name alone."""
    from drake_pathfollow.models import IsOwnModel

    for field in ("tool", "workpiece"):
        name = getattr(scenario, field)
        if IsOwnModel(name) and not Path(name).expanduser().is_absolute():
            setattr(scenario, field, str(folder / name))


# What a YAML document that is not a mapping is, as a user wrote it.
_YAML_KINDS = {list: "a list", str: "a string", int: "a number", float: "a number",
               bool: "true or false"}


def ScenarioReplace(scenario: Scenario, **changes) -> Scenario:
    """A copy of ``scenario`` with top-level fields replaced, checked again."""
    result = dataclasses.replace(scenario, **changes)
    where = ScenarioSource(scenario)
    CheckScenario(result, **({"where": where} if where else {}))
    SetScenarioSource(result, where, ScenarioFolder(scenario))
    return result
