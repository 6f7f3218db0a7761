"""Reading the YAML files a user writes (scenarios, study specs), in one place.

:func:`ReadYamlText` reads a file as the scenario loader always has: a regular file
(after symlinks; a FIFO would block, /dev/zero never ends) of at most ``max_bytes``,
UTF-8. :func:`ParseYaml` parses it with PyYAML's safe loader and refuses, naming the
line:

- aliases (``*name``), before anything is expanded: a few hundred bytes of nested
  aliases expand to gigabytes (the "billion laughs"), and these files are short enough
  to write their values out;
- a key given twice in one mapping (PyYAML keeps the last one silently:
  ``robot: irb120`` then ``robot: irb1200`` would run the IRB 1200);
- and says what a syntax error is in one line, with the file's name.

Numbers with an exponent (``1e-2``, ``1.0e6``) are floats, as YAML 1.2 reads them
(PyYAML, YAML 1.1, reads them as strings). A mapping with a type tag
(``!SimEgmStation {...}``) is a :class:`TaggedMapping`. Errors raise
:class:`YamlInputError`, whose one-line message starts with the file's name; the loaders
turn it into their own error type (ScenarioError, SpecError).
"""

import re
from pathlib import Path

import yaml


class YamlInputError(ValueError):
    """A YAML file or text that cannot be read; the message is one line naming it."""


class TaggedMapping(dict):
    """A YAML mapping with a type tag (``!SimEgmStation {...}``): a dict, and its tag
    without the ``!`` in ``tag``."""

    tag = ""


# YAML 1.2 floats with an exponent that YAML 1.1 (PyYAML) reads as strings: without a
# point (1e-2, -3E+4), or with one and an unsigned exponent (1.0e6, .5e3; 1.1 wants
# 1.0e+6). Drake's loader turns such a string into the float it spells.
_EXPONENT_FLOAT = re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$")
_MERGE_TAG = "tag:yaml.org,2002:merge"


def ReadYamlText(filename: str | Path, *, what: str, max_bytes: int) -> str:
    """The text of ``filename``: a regular file of at most ``max_bytes``, UTF-8.

    Args:
        filename: the file.
        what: what the file is, for the messages ("scenario file", "study spec").
        max_bytes: the largest file read; a larger one is refused unread.

    Raises:
        YamlInputError: not a regular file, missing, unreadable, too large, not UTF-8.
    """
    # Here, not at the top: the path package is for the loaders, not for this module.
    from drake_pathfollow.path.points_io import ReadRegularFile

    try:
        raw = ReadRegularFile(filename, what=what, max_bytes=max_bytes)
    except ValueError as e:
        raise YamlInputError(str(e)) from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise YamlInputError(f"{filename}: not UTF-8 text (byte {e.start}): a {what} is a "
                             "YAML file") from None


def ParseYaml(text: str, where: str, *, what: str = "file"):
    """The document of ``text`` (None for an empty or comment-only one).

    Args:
        text: the YAML text.
        where: the file's name (or "<scenario text>"), the start of every message.
        what: what the document is, for the alias message ("scenario", "study spec").

    Raises:
        YamlInputError: an alias, a key given twice, a syntax error, nesting too deep.
    """
    loader = _Loader(text)
    loader.where, loader.what = where, what
    try:
        return loader.get_single_data()
    except yaml.MarkedYAMLError as e:
        raise YamlInputError(f"{where}: not valid YAML: {_OneLine(e)}") from None
    except yaml.YAMLError as e:
        raise YamlInputError(
            f"{where}: not valid YAML: {_Clipped(' '.join(str(e).split()))}") from None
    except RecursionError:
        raise YamlInputError(f"{where}: not valid YAML: nested too deeply") from None
    finally:
        loader.dispose()


class _Loader(yaml.SafeLoader):
    where = "<yaml>"
    what = "file"

    def compose_node(self, parent, index):
        # Refused as the parser meets it, before the composer shares (and anything later
        # expands) the node it names.
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise YamlInputError(
                f"{self.where} line {event.start_mark.line + 1}: YAML aliases "
                f"(*{_Clipped(event.anchor, 40)}) are not accepted in a {self.what} "
                "(nested aliases can expand without bound): write the values out")
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            first_lines = {}
            for key_node, _ in node.value:
                if key_node.tag == _MERGE_TAG or not isinstance(key_node, yaml.ScalarNode):
                    continue  # merged keys may be overridden; SafeLoader checks the rest
                key, line = self.construct_object(key_node), key_node.start_mark.line + 1
                if key in first_lines:
                    raise YamlInputError(
                        f"{self.where} line {line}: the key '{_Clipped(str(key), 60)}' is "
                        f"given twice in one mapping (first on line {first_lines[key]}): "
                        "YAML would keep only the last one silently; remove one")
                first_lines[key] = line
        return super().construct_mapping(node, deep=deep)


def _Tagged(loader, suffix, node):
    mapping = TaggedMapping(loader.construct_mapping(node, deep=True)
                            if isinstance(node, yaml.MappingNode) else {})
    mapping.tag = suffix
    return mapping


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _EXPONENT_FLOAT,
                              list("-+.0123456789"))
_Loader.add_multi_constructor("!", _Tagged)


def _OneLine(error: yaml.MarkedYAMLError) -> str:
    """A syntax error as one line: where it is, what is wrong, what was being read."""
    parts = []
    mark = error.problem_mark or error.context_mark
    if mark is not None:
        parts.append(f"line {mark.line + 1}, column {mark.column + 1}:")
    parts.append(error.problem or "")
    if error.context:
        context = error.context
        if error.context_mark is not None and error.context_mark is not mark:
            context += (f" started on line {error.context_mark.line + 1}, column "
                        f"{error.context_mark.column + 1}")
        parts.append(f"({context})")
    return _Clipped(" ".join(" ".join(p.split()) for p in parts if p))


def _Clipped(text: str, size: int = 300) -> str:
    # A message stays one readable line, whatever the document holds.
    return text if len(text) <= size else text[:size] + "..."
