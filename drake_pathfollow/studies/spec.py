"""The study spec: a base scenario, the fields to change and their values, as YAML.

A spec (every key optional but one of ``grid`` and ``samples``)::

    name: speeds and laws            # the study's title (default: the file's name)
    scenario: blade_sanding.yaml     # base scenario: a file relative to the spec, or the
                                     # name of a shipped one; default: Scenario()
    set:                             # fixed overrides, applied to every case
      path.generator_args.passes: 1
    grid:                            # full cross product
      path.speed: [0.008, 0.05]
      controller.direction_law: [sphere, theta_psi]
    samples:                         # random draws, combined with every grid point
      count: 8
      seed: 1
      fields:
        controller.k1: {low: 0.5, high: 2.0}            # uniform (integers for an int field)
        controller.k2: {low: 0.5, high: 20.0, log: true}  # log-uniform
        disturbances.noise_seed: {choices: [0, 1, 2]}

Fields are dotted paths into the :class:`~drake_pathfollow.scenario.Scenario` dataclass
(``controller.k1``, ``station.delay``, ``disturbances.stall_at``, ``start_offset``), or
one key of a mapping field (``path.generator_args.passes``). With both a grid and
samples, the same ``count`` draws are run at every grid point (paired comparisons); with
one of them alone, its cases.

Every case is the base scenario with its overrides applied to the plain YAML document and
loaded back with :func:`~drake_pathfollow.scenario.LoadScenario`, so it gets every check a
user's scenario gets, and its path is generated (or its file read) once per distinct path
section: a bad spec fails here, before anything runs, with one line naming the spec file
and the field. A case that reads a points file carries the SHA-256 of its bytes
(``ScenarioCase.input_files``): a study run again after the file changed runs the case
again instead of loading the result of the old file.

The spec file is read as a scenario file is (:mod:`drake_pathfollow.yaml_input`): a
regular file of at most MAX_SCENARIO_FILE_BYTES, UTF-8, no YAML aliases, no key twice.
"""

import dataclasses
import hashlib
import itertools
import json
import math
import os
import tempfile
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

import numpy as np
import yaml
from pydrake.common.yaml import yaml_dump_typed

from drake_pathfollow.scenario import (
    MAX_SCENARIO_FILE_BYTES, LoadScenario, Scenario, ScenarioError, ScenarioPointsFile)
from drake_pathfollow.yaml_input import ParseYaml, ReadYamlText, TaggedMapping, YamlInputError

_SPEC_KEYS = ("name", "scenario", "set", "grid", "samples")
_SAMPLES_KEYS = ("count", "seed", "fields")
_SCENARIO_TEXT = "<scenario text>: "
# The most cases a spec may make unless its caller allows more (``--max-cases``): making
# and checking a case takes about 16 ms, so 10^4 of them are under 3 minutes before the
# first one runs, and a grid of six fields of ten values (10^6) would be hours.
MAX_CASES = 10_000
# Cases drawn more than once said one by one; the rest in one line.
_REPEATS_SAID = 5


def _Inert(name: str, scenario: Scenario) -> str | None:
    """Why the field ``name`` has no effect on a run of ``scenario``, or None: the
    controller's k1, k2 and direction law act only in travel tool_axis (k1 also as a
    baseline's gain), its heading only in travel tool_plane, the noise seed only with
    measurement noise."""
    c, d = scenario.controller, scenario.disturbances
    baseline = c.scheme != "converging_path"
    if name in ("controller.k2", "controller.direction_law") and baseline:
        return f"controller.scheme {c.scheme} (a baseline) does not use it"
    if name in ("controller.k1", "controller.k2", "controller.direction_law") and (
            not baseline and c.travel == "tool_plane"):
        return ("controller.travel tool_plane does not use it (it acts in travel "
                "tool_axis)")
    if name == "controller.heading" and not baseline and c.travel != "tool_plane":
        # (new-user audit: hold, follow and reverse swept under tool_axis were three
        # identical cases, where `simulate --heading` warns)
        return (f"controller.travel {c.travel} does not use it (the travel axis is the "
                "tool's; it acts in travel tool_plane)")
    if name == "disturbances.noise_seed" and not (
            d.measurement_noise_position > 0 or d.measurement_noise_rotation > 0):
        return ("disturbances.measurement_noise_position and _rotation are 0: there is "
                "no noise to seed")
    return None


class SpecError(ValueError):
    """A study spec that cannot be run; the one-line message names the file and field."""


@dataclass(frozen=True)
class ScenarioCase:
    """One case of a study: picklable, self-contained (a Dask worker elsewhere needs only
    the package installed: the points files it reads are sent with it, WithInputs).

    Attributes:
        label: readable name ("speed=0.02, direction_law=sphere").
        overrides: dotted field -> value, the fields the study changes in this case.
        scenario_yaml: the whole scenario, as LoadScenario reads it.
        base_dir: folder relative file names of the overrides are taken from (the spec's).
        input_files: every file the case reads (its path's points file), as the run
            resolves it -> the SHA-256 of its bytes when the study was made: part of
            the case, hence of its id, so a case whose file changed is run again instead
            of loaded; the worker checks it before the run.
        local_files: on a worker, each of input_files -> the copy of the bytes the
            client sent (WithInputs), which the run reads instead: a worker on another
            machine need not have the client's files. Not part of the case's id.

    The engine's input protocol (studies.engine.RunStudy): InputKeys, ReadInput in the
    client, WithInputs on the worker.
    """

    label: str
    overrides: dict
    scenario_yaml: str
    base_dir: str | None = None
    input_files: dict = field(default_factory=dict)
    local_files: dict = field(default_factory=dict)

    def LoadScenario(self) -> Scenario:
        """The case's scenario, its path.file the worker's copy of the points file
        where the client sent one (WithInputs)."""
        scenario = LoadScenario(data=self.scenario_yaml)
        if self.local_files:
            local = self.local_files.get(str(ScenarioPointsFile(scenario, self.base_dir)))
            if local is not None:
                scenario.path.file = local
        return scenario

    def InputKeys(self) -> list[str]:
        """The keys of the inputs the client sends with the case: its files' SHA-256."""
        return sorted(set(self.input_files.values()))

    def ReadInput(self, key: str) -> bytes | None:
        """In the client: the bytes of the case's file whose SHA-256 is ``key``, None
        when the file no longer holds them (the worker's CheckInputFiles then says
        so)."""
        for filename, digest in self.input_files.items():
            if digest != key:
                continue
            try:
                content = _ReadPointsFile(filename)
            except (OSError, ValueError):
                return None
            if hashlib.sha256(content).hexdigest() == key:
                return content
        return None

    def WithInputs(self, inputs: dict) -> "ScenarioCase":
        """On a worker: this case reading the bytes the client sent (``inputs``, SHA-256
        -> bytes: ReadInput's), each written once to a copy in the worker's temporary
        folder (INPUT_COPIES_DIR/<SHA-256>/<the file's name>), whatever its machine has
        at the client's path."""
        local = {}
        for filename, digest in self.input_files.items():
            content = inputs.get(digest)
            if content is not None:
                local[filename] = str(_InputCopy(digest, Path(filename).name, content))
        return dataclasses.replace(self, local_files=local)

    def Key(self) -> dict:
        """What the case's result depends on (engine.CaseKey): its scenario and the
        bytes of the files it reads, not the folder they were found in (new-user QA: a
        spec copied to another folder ran every case of its study again)."""
        return {"label": self.label, "overrides": self.overrides,
                "scenario_yaml": self.scenario_yaml,
                "input_files": sorted(self.input_files.values())}

    def NamingOriginals(self, text: str) -> str:
        """``text`` with each of the worker's copies (local_files) named as the client's
        file it is a copy of."""
        for filename, copy in self.local_files.items():
            text = text.replace(copy, filename)
        return text

    def CheckInputFiles(self) -> None:
        """Raises ValueError naming a file the case reads whose bytes are not those the
        study was made with (changed since, or another file at that path on a worker
        elsewhere)."""
        for filename, digest in self.input_files.items():
            if FileDigest(self.local_files.get(filename, filename)) != digest:
                raise ValueError(f"{filename}: the file changed since the study was loaded "
                                 f"(SHA-256 {digest[:12]}... then): load the study again")


# Where a worker keeps the copies of the files the client sent, one folder per content.
INPUT_COPIES_DIR = "drake_pathfollow_study_inputs"


def _ReadPointsFile(filename) -> bytes:
    from drake_pathfollow.path.points_io import MAX_POINTS_FILE_BYTES, ReadRegularFile

    return ReadRegularFile(filename, what="points file", max_bytes=MAX_POINTS_FILE_BYTES)


def _InputCopy(digest: str, name: str, content: bytes) -> Path:
    """The worker's copy of ``content`` (SHA-256 ``digest``), written unless a copy of
    the same bytes is there: whole or not at all (a temporary file renamed), so the
    worker processes of one machine may write it at the same time."""
    if hashlib.sha256(content).hexdigest() != digest:
        raise ValueError(f"{name}: the bytes received are not those sent (SHA-256 "
                         f"{digest[:12]}...)")
    folder = Path(tempfile.gettempdir()) / INPUT_COPIES_DIR / digest
    copy = folder / (name or "points")
    try:
        if hashlib.sha256(copy.read_bytes()).hexdigest() == digest:
            return copy
    except OSError:
        pass
    folder.mkdir(parents=True, exist_ok=True)
    temporary = folder / f".{copy.name}.{os.getpid()}.tmp"
    temporary.write_bytes(content)
    os.replace(temporary, copy)
    return copy


def FileDigest(filename: str | Path) -> str:
    """The SHA-256 (hex) of a points file's bytes, read as LoadPoints reads it."""
    return hashlib.sha256(_ReadPointsFile(filename)).hexdigest()


def CaseInputFiles(scenario: Scenario, base_dir: str | Path | None) -> list[Path]:
    """The files a case's run reads, each as the run resolves it (a relative path.file
    against ``base_dir``: ScenarioPointsFile)."""
    filename = ScenarioPointsFile(scenario, base_dir)
    return [] if filename is None else [filename]


@dataclass
class StudySpec:
    """A loaded spec: its cases and the swept fields, in spec order."""

    filename: Path
    name: str
    base_dir: Path
    swept_fields: list[str]
    cases: list[ScenarioCase] = field(default_factory=list)
    # Lines for the user about the spec: a swept field with no effect, samples drawn
    # twice (run once).
    warnings: list[str] = field(default_factory=list)
    merged: int = 0  # repeated samples merged into the case they repeat


def _Load(text: str):
    # Only the texts this module dumps (and Drake's dump of a scenario): the user's spec
    # goes through LoadStudySpec's checked reading.
    return ParseYaml(text, "<case>")


def _Dump(document) -> str:
    dumper = type("_TaggedDumper", (yaml.SafeDumper,), {})
    dumper.add_representer(
        TaggedMapping, lambda d, data: d.represent_mapping(f"!{data.tag}", dict(data)))
    # A value used twice is written out twice: LoadScenario refuses aliases.
    dumper.ignore_aliases = lambda self, data: True
    # Floats are written with repr: the case's values are the spec's to the last bit.
    return yaml.dump(document, Dumper=dumper, sort_keys=False, default_flow_style=False)


def ScenarioToPlain(scenario: Scenario) -> dict:
    """The scenario as a plain YAML document (nested dicts, a tagged station kept)."""
    return _Load(yaml_dump_typed(scenario))


def _ResolveField(name: str, document: dict, where: str):
    """The type hint of the dotted field ``name`` of a Scenario; SpecError if none."""
    if not isinstance(name, str) or not name:
        raise SpecError(f"{where}: a field name must be a dotted string, got {name!r}")
    schema, node, parts = Scenario, document, name.split(".")
    for i, part in enumerate(parts):
        so_far = ".".join(parts[:i + 1])
        hints = typing.get_type_hints(schema)
        if part not in hints:
            known = ", ".join(f.name for f in dataclasses.fields(schema))
            section = ".".join(parts[:i]) or "the scenario"
            raise SpecError(f"{where}: unknown field '{name}' ('{part}' is not a field of "
                            f"{section}; known there: {known})")
        hint = hints[part]
        options = typing.get_args(hint) if typing.get_origin(hint) is Union else (hint,)
        classes = [option for option in options if dataclasses.is_dataclass(option)]
        node = node.get(part) if isinstance(node, dict) else None
        last = i == len(parts) - 1
        if classes:
            if last:
                example = dataclasses.fields(classes[0])[0].name
                raise SpecError(f"{where}: '{name}' is a section, not a field: name one "
                                f"of its fields (e.g. {name}.{example})")
            # A union (the station) is the kind the base scenario has.
            tag = getattr(node, "tag", "")
            matching = [c for c in classes if c.__name__ == tag] or classes[:1]
            schema = matching[0]
            continue
        if last:
            return hint
        if typing.get_origin(hint) is dict and i == len(parts) - 2:
            return typing.get_args(hint)[1]
        raise SpecError(f"{where}: unknown field '{name}' ('{so_far}' is a value, it has "
                        f"no field '{parts[i + 1]}')")
    raise AssertionError("unreachable")


def _Set(document: dict, name: str, value) -> None:
    *sections, key = name.split(".")
    node = document
    for section in sections:
        if not isinstance(node.get(section), dict):
            node[section] = {}
        node = node[section]
    node[key] = value


def _Mapping(value, where: str, what: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SpecError(f"{where}: '{what}' must be a mapping of field: value, got "
                        f"{value!r}")
    return value


def _Number(value, where: str, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
            value):
        raise SpecError(f"{where}: {what} must be a finite number, got {value!r}")
    return value


def _DrawSamples(samples: dict, document: dict, where: str,
                 max_cases: int | None = None) -> tuple[list[str], list[dict]]:
    unknown = [key for key in samples if key not in _SAMPLES_KEYS]
    if unknown:
        raise SpecError(f"{where}: unknown key 'samples.{unknown[0]}' (known: "
                        f"{', '.join(_SAMPLES_KEYS)})")
    count = samples.get("count")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise SpecError(f"{where}: samples.count must be an integer >= 1, got {count!r}")
    if max_cases is not None and count > max_cases:
        # Before drawing: 10^8 draws ran for minutes, and their memory with them, before
        # the cases they make were counted (a new user's hands).
        raise SpecError(f"{where}: samples.count {count} is more than {max_cases} cases: "
                        "draw fewer, or allow them with --max-cases N")
    seed = samples.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SpecError(f"{where}: samples.seed must be an integer >= 0, got {seed!r}")
    fields = _Mapping(samples.get("fields"), where, "samples.fields")
    if not fields:
        raise SpecError(f"{where}: samples.fields is empty: name the fields to draw")
    draws = []  # (name, function of the generator)
    for name, law in fields.items():
        hint = _ResolveField(name, document, f"{where}: samples.fields")
        what = f"samples.fields.{name}"
        if not isinstance(law, dict):
            raise SpecError(f"{where}: {what} must be {{low: a, high: b}} or "
                            f"{{choices: [...]}}, got {law!r}")
        if "choices" in law:
            choices = law["choices"]
            if set(law) != {"choices"} or not isinstance(choices, list) or not choices:
                raise SpecError(f"{where}: {what} must be {{choices: [a non-empty list]}}, "
                                f"got {law!r}")
            draws.append((name, lambda rng, c=choices: c[int(rng.integers(len(c)))]))
            continue
        if not {"low", "high"} <= set(law) <= {"low", "high", "log"}:
            raise SpecError(f"{where}: {what} must be {{low: a, high: b[, log: true]}} or "
                            f"{{choices: [...]}}, got {law!r}")
        low = _Number(law["low"], where, f"{what}.low")
        high = _Number(law["high"], where, f"{what}.high")
        log = law.get("log", False)
        if not low < high:
            raise SpecError(f"{where}: {what}: low ({low}) must be below high ({high})")
        if not isinstance(log, bool) or (log and low <= 0):
            raise SpecError(f"{where}: {what}.log must be true or false, and low > 0 with "
                            f"it, got log {log!r}, low {low}")
        if hint is int:
            if not (float(low).is_integer() and float(high).is_integer()) or log:
                raise SpecError(f"{where}: {what}: '{name}' is an integer field: give "
                                "integer low and high (both drawn), without log")
            draws.append((name, lambda rng, a=int(low), b=int(high):
                          int(rng.integers(a, b + 1))))
        elif hint is float:
            if log:
                draws.append((name, lambda rng, a=math.log(low), b=math.log(high):
                              float(math.exp(rng.uniform(a, b)))))
            else:
                draws.append((name, lambda rng, a=low, b=high: float(rng.uniform(a, b))))
        else:
            raise SpecError(f"{where}: {what}: '{name}' is not a number field: draw it "
                            "from {choices: [...]}")
    rng = np.random.default_rng(seed)
    return [name for name, _ in draws], [
        {name: draw(rng) for name, draw in draws} for _ in range(count)]


def _Format(value) -> str:
    if isinstance(value, float):
        text = f"{value:.4g}"
        # A float reads as one: 1.0, not 1 (an integer field's value).
        return text if any(c in text for c in ".en") else f"{text}.0"
    return json.dumps(value) if isinstance(value, (list, dict)) else str(value)


def _Labels(names: list[str]) -> dict[str, str]:
    """Short names for labels: the last part of each field, unless two share it."""
    short = {name: name.rsplit(".", 1)[-1] for name in names}
    counts = {s: list(short.values()).count(s) for s in short.values()}
    return {name: short[name] if counts[short[name]] == 1 else name for name in names}


def _FindScenario(value, spec_dir: Path, where: str) -> Path:
    from drake_pathfollow.models import ShippedScenarioFile, ShippedScenarioNames

    if not isinstance(value, str) or not value:
        raise SpecError(f"{where}: 'scenario' must be a scenario file name, got {value!r}")
    if (spec_dir / value).is_file():
        return (spec_dir / value).resolve()
    shipped = ShippedScenarioFile(value)
    if shipped is not None:
        return shipped.resolve()
    raise SpecError(f"{where}: scenario '{value}' not found (neither {spec_dir / value} nor "
                    f"a shipped scenario of that name: {', '.join(ShippedScenarioNames())})")


def LoadStudySpec(filename: str | Path, *, max_cases: int | None = MAX_CASES,
                  on_count: Any = None) -> StudySpec:
    """Reads a study spec and makes its cases, each checked as a scenario file is.

    Args:
        filename: the spec.
        max_cases: the most cases it may make (None: no cap); more is refused before
            any is made.
        on_count: called with (name, number of cases) once the spec is read, before
            the cases are made (which takes about 16 ms each).

    Raises:
        SpecError: the file, a key, a field or a value is wrong (one line naming it).
    """
    filename = Path(filename)
    where = str(filename)
    try:
        # As a scenario file is read: a regular file, at most as large, UTF-8, no
        # aliases (a "billion laughs" in a grid value), no key given twice.
        text = ReadYamlText(filename, what="study spec", max_bytes=MAX_SCENARIO_FILE_BYTES)
        spec = ParseYaml(text, where, what="study spec")
    except YamlInputError as e:
        raise SpecError(str(e)) from None
    if spec is None:
        raise SpecError(f"{where}: the spec file is empty: give a 'grid' or 'samples' "
                        "(see drake_pathfollow/studies/spec.py)")
    return MakeStudy(spec, where=where, spec_dir=filename.resolve().parent,
                     default_name=filename.stem, max_cases=max_cases, on_count=on_count)


def MakeStudy(spec: Any, *, where: str = "<spec>", spec_dir: str | Path = ".",
              default_name: str = "study", max_cases: int | None = MAX_CASES,
              on_count: Any = None) -> StudySpec:
    """The study of a spec already read (a dict as the YAML file holds); see
    :func:`LoadStudySpec`."""
    spec_dir = Path(spec_dir)
    if not isinstance(spec, dict):
        raise SpecError(f"{where}: a study spec is a mapping (scenario, set, grid, "
                        f"samples), got {type(spec).__name__}")
    unknown = [key for key in spec if key not in _SPEC_KEYS]
    if unknown:
        raise SpecError(f"{where}: unknown key '{unknown[0]}' (known: "
                        f"{', '.join(_SPEC_KEYS)})")
    name = spec.get("name", default_name)
    if not isinstance(name, str):
        raise SpecError(f"{where}: 'name' must be a string, got {name!r}")

    # The base scenario, as a plain document; its own relative path file is made absolute
    # (it is relative to the scenario's folder, the overrides' to the spec's).
    if "scenario" in spec:
        scenario_file = _FindScenario(spec["scenario"], spec_dir, where)
        try:
            base = LoadScenario(filename=scenario_file)
        except ScenarioError as e:
            raise SpecError(f"{where}: scenario: {e}") from e
        document = ScenarioToPlain(base)
        path_file = document["path"].get("file")
        if path_file and not Path(path_file).is_absolute():
            document["path"]["file"] = str(scenario_file.parent / path_file)
    else:
        document = ScenarioToPlain(Scenario())

    fixed = _Mapping(spec.get("set"), where, "set")
    for key in fixed:
        _ResolveField(key, document, f"{where}: set")
    grid = _Mapping(spec.get("grid"), where, "grid")
    for key, values in grid.items():
        _ResolveField(key, document, f"{where}: grid")
        if not isinstance(values, list) or not values:
            raise SpecError(f"{where}: grid.{key} must be a non-empty list of values, got "
                            f"{values!r}")
        seen = [json.dumps(v, sort_keys=True) for v in values]
        if len(set(seen)) != len(seen):
            raise SpecError(f"{where}: grid.{key} lists a value twice: {values!r}")
    if "samples" in spec:
        samples = spec["samples"]
        if not isinstance(samples, dict):
            raise SpecError(f"{where}: 'samples' must be a mapping (count, seed, fields), "
                            f"got {samples!r}")
        sampled, draws = _DrawSamples(samples, document, where, max_cases)
    else:
        sampled, draws = [], []
    if not grid and not draws:
        raise SpecError(f"{where}: nothing to sweep: give a 'grid' or 'samples'")
    for key in sampled:
        if key in grid or key in fixed:
            raise SpecError(f"{where}: '{key}' is both drawn in samples and given in "
                            f"{'grid' if key in grid else 'set'}")
    for key in grid:
        if key in fixed:
            raise SpecError(f"{where}: '{key}' is both swept in grid and fixed in set")

    swept = list(grid) + sampled
    short = _Labels(swept)
    # Samples drawn twice are one case (a run is deterministic): run once, not
    # counted twice in a statistic of the study.
    distinct, repeats = [], {}
    for index, draw in enumerate(draws):
        key = json.dumps(draw, sort_keys=True)
        if key in repeats:
            repeats[key][1].append(index)
        else:
            repeats[key] = (index, [])
            distinct.append((index, draw))
    merged = sum(len(later) for _, later in repeats.values())
    repeated = [(first, later) for first, later in repeats.values() if later]
    warnings = [f"{where}: samples {first}, {', '.join(map(str, later))} draw the same "
                f"case: run once as sample {first}"
                for first, later in repeated[:_REPEATS_SAID]]
    if len(repeated) > _REPEATS_SAID:
        # One line for the rest: a few choices drawn 5000 times said 29 kB of them.
        warnings.append(
            f"{where}: and {len(repeated) - _REPEATS_SAID} more cases drawn more than "
            f"once ({merged} samples in all are repeats, each run once): "
            f"{len(distinct)} distinct of {len(draws)} samples")
    count = math.prod(len(values) for values in grid.values()) * max(len(distinct), 1)
    if max_cases is not None and count > max_cases:
        sizes = " x ".join([str(len(v)) for v in grid.values()]
                           + ([f"{len(distinct)} samples"] if distinct else []))
        raise SpecError(f"{where}: {count} cases ({sizes}) is more than {max_cases}: "
                        "shrink the grid, or allow them with --max-cases N")
    if on_count is not None:
        on_count(name, count)
    points = [dict(zip(grid, combination))
              for combination in itertools.product(*grid.values())] if grid else [{}]
    cases, path_checked, digests = [], {}, {}
    inert = {key: [] for key in swept}  # field -> why, per case where it does nothing
    for point in points:
        for index, draw in (distinct or [(0, None)]):
            overrides = {**point, **(draw or {})}
            label = ", ".join(f"{short[k]}={_Format(v)}" for k, v in overrides.items())
            if draw is not None:
                label = f"sample {index}" + (f", {label}" if label else "")
            case_document = _Load(_Dump(document))  # a deep copy, tags kept
            for key, value in {**fixed, **overrides}.items():
                _Set(case_document, key, value)
            case = ScenarioCase(label=label, overrides=overrides,
                                scenario_yaml=_Dump(case_document), base_dir=str(spec_dir))
            scenario = _CheckCase(case, where, path_checked)
            for key in swept:
                inert[key].append(_Inert(key, scenario))
            files = CaseInputFiles(scenario, case.base_dir)
            for filename in files:
                if filename not in digests:  # a file read by many cases is hashed once
                    digests[filename] = _Digest(filename, _Context(case, where))
            if files:
                case = dataclasses.replace(
                    case, input_files={str(f): digests[f] for f in files})
            cases.append(case)
    for key, reasons in inert.items():
        if reasons and all(reasons):
            warnings.append(f"{where}: {key} has no effect in any case of this study: "
                            f"{reasons[0]}")
    return StudySpec(filename=Path(where), name=name, base_dir=spec_dir,
                     swept_fields=swept, cases=cases, warnings=warnings, merged=merged)


def _Context(case: ScenarioCase, where: str) -> str:
    return f"{where}: case '{case.label}'" if case.label else where


def _Digest(filename: Path, context: str) -> str:
    try:
        return FileDigest(filename)
    except ValueError as e:  # it was read a moment ago: gone or changed since
        raise SpecError(f"{context}: path: {e}") from None


def _CheckCase(case: ScenarioCase, where: str, path_checked: dict) -> Scenario:
    """What a run would refuse at its start: the scenario's checks, a robot station, the
    path's generator arguments or file (once per distinct path section). Returns the
    case's scenario."""
    from drake_pathfollow.planning.scenario_path import ScenarioPoints
    from drake_pathfollow.station.profile import StationProfileOf

    context = _Context(case, where)
    try:
        scenario = case.LoadScenario()
    except ScenarioError as e:
        message = str(e)
        message = message[len(_SCENARIO_TEXT):] if message.startswith(_SCENARIO_TEXT) else message
        raise SpecError(f"{context}: {message}") from e
    if StationProfileOf(scenario).robot_driven:
        raise SpecError(f"{context}: a study simulates: the scenario's station is "
                        f"!{type(scenario.station).__name__}, it needs !SimEgmStation")
    key = json.dumps(dataclasses.asdict(scenario.path), sort_keys=True)
    if key not in path_checked:
        try:
            points, _ = ScenarioPoints(scenario, base_dir=case.base_dir)
            path_checked[key] = None if len(points) >= 4 else (
                f"path: {len(points)} points, at least 4 needed")
        except Exception as e:  # noqa: BLE001 — whatever the path refuses, said once
            path_checked[key] = f"path: {' '.join(str(e).split())}"
    if path_checked[key]:
        raise SpecError(f"{context}: {path_checked[key]}")
    return scenario
