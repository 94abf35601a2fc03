"""Loading ``config.yaml`` into :class:`service.config.Config`, with located error messages.

Every problem becomes one line ``FILE:LINE: field.path: message`` (LINE where the YAML node is
known), collected into one :class:`service.errors.ConfigError` so that a user fixes all of them
in one pass. Nothing here lets a traceback reach the user for bad input.
"""

from __future__ import annotations

import logging
import os
import reprlib
import stat
import types
import typing
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from service.config import Config
from service.errors import ConfigError
from service.io.input_file import InputFileError, read_input
from service.spelling import did_you_mean

log = logging.getLogger(__name__)

KeyPath = tuple[str | int, ...]

MAX_CONFIG_BYTES = 1 << 20
"""A larger file is refused unread (the shipped config.yaml is 4 kB)."""
MAX_PROBLEMS = 50
"""Problems listed one per line; the rest are counted in one more line."""


class _RecursiveAlias(Exception):
    """An alias used inside its own anchor (``a: &x [*x]``)."""


def _node_lines(
    node: yaml.Node,
    prefix: KeyPath = (),
    seen: set[int] | None = None,
    ancestors: set[int] | None = None,
    duplicates: list[tuple[KeyPath, int, int]] | None = None,
    complex_keys: list[tuple[KeyPath, int, str]] | None = None,
) -> dict[KeyPath, int]:
    """Map each key path of a composed YAML document to its 1-based line number.

    A node reached again through an alias is not walked again: its own path gets the alias's
    line, the paths below it resolve to that line (:func:`_locate`). Walking every path would
    take exponential time and memory on a "billion laughs" file (9⁹ paths through 90 nodes).
    Keys given twice in one mapping are appended to ``duplicates`` as (path, first line, line);
    keys that are a mapping or a sequence (``{[a, b]: 1}``, legal YAML, but no configuration
    key) to ``complex_keys`` as (path of their mapping, line, kind), and not walked.

    Raises:
        _RecursiveAlias: an alias inside its own anchor.
    """
    seen = set() if seen is None else seen
    ancestors = set() if ancestors is None else ancestors
    lines: dict[KeyPath, int] = {prefix: node.start_mark.line + 1}
    key = id(node)
    if key in ancestors:
        raise _RecursiveAlias
    if key in seen:
        return lines
    seen.add(key)
    ancestors.add(key)
    if isinstance(node, yaml.MappingNode):
        first: dict[Any, int] = {}
        for key_node, value_node in node.value:
            line = key_node.start_mark.line + 1
            if not isinstance(key_node, yaml.ScalarNode):
                if complex_keys is not None:
                    kind = "mapping" if isinstance(key_node, yaml.MappingNode) else "sequence"
                    complex_keys.append((prefix, line, kind))
                continue
            k = key_node.value
            if k != "<<":
                if k in first and duplicates is not None:
                    duplicates.append(((*prefix, k), first[k], line))
                first.setdefault(k, line)
            lines.setdefault((*prefix, k), line)
            for path, ln in _node_lines(value_node, (*prefix, k), seen, ancestors,
                                        duplicates, complex_keys).items():
                lines.setdefault(path, ln)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            for path, ln in _node_lines(item, (*prefix, i), seen, ancestors,
                                        duplicates, complex_keys).items():
                lines.setdefault(path, ln)
    ancestors.discard(key)
    return lines


def _locate(lines: dict[KeyPath, int], loc: KeyPath) -> int | None:
    """Line of the deepest known prefix of ``loc`` (a missing key points at its parent)."""
    for end in range(len(loc), -1, -1):
        line = lines.get(tuple(loc[:end]))
        if line is not None:
            return line
    return None


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict = 3, 4, 4, 4
_REPR.maxstring, _REPR.maxother = 60, 60


def _format_input(value: Any) -> str:
    # reprlib: a plain repr of a value built from nested aliases is exponentially long
    text = _REPR.repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _model_at(loc: KeyPath) -> type[BaseModel] | None:
    """The configuration model that the mapping at ``loc`` is validated as (``None``: not a
    model, e.g. a list or a plain value)."""
    hint: Any = Config
    for part in loc:
        hint = _as_model(hint)
        if isinstance(hint, type) and issubclass(hint, BaseModel):
            field = hint.model_fields.get(str(part))
            if field is None:
                return None
            hint = field.annotation
            continue
        origin, args = typing.get_origin(hint), typing.get_args(hint)
        if origin is dict and len(args) == 2:
            hint = args[1]  # loc names the dict's key: its value's type follows
        elif origin in (list, tuple) and args:
            hint = args[0]
        else:
            return None
    found = _as_model(hint)
    return found if isinstance(found, type) and issubclass(found, BaseModel) else None


def _as_model(hint: Any) -> Any:
    """``hint`` without ``Annotated[...]`` and ``| None``: the model inside, if any."""
    while typing.get_origin(hint) is typing.Annotated:
        hint = typing.get_args(hint)[0]
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        models = [a for a in typing.get_args(hint)
                  if isinstance(a, type) and issubclass(a, BaseModel)]
        return models[0] if models else hint
    return hint


def _unknown_key(loc: KeyPath) -> str:
    """The message for an unknown key: the closest known key of its section, if one is close
    (as for DBC names), else a plea to check the spelling."""
    model = _model_at(loc[:-1])
    hint = did_you_mean(str(loc[-1]), model.model_fields) if model is not None else ""
    return f"unknown key{hint}" if hint else "unknown key (check its spelling)"


def parse_config(text: str, source: str = "<config>") -> Config:
    """Validate YAML text; raises :class:`ConfigError` with one line per problem."""
    duplicates: list[tuple[KeyPath, int, int]] = []
    complex_keys: list[tuple[KeyPath, int, str]] = []
    try:  # one parse: the node graph (for line numbers) and the data built from it
        loader = yaml.SafeLoader(text)  # (its reader rejects control characters here)
        try:
            node = loader.get_single_node()
            # lines first: constructing the data flattens merge keys (<<) into the nodes
            lines = (_node_lines(node, duplicates=duplicates, complex_keys=complex_keys)
                     if node is not None else {})
            if complex_keys:  # the constructor would fail on them (unhashable), unlocated
                raise ConfigError(_limited([
                    f"{source}:{line}: {'.'.join(map(str, path)) or '(top level)'}: a key "
                    f"must be a name, not a {kind}" for path, line, kind in complex_keys
                ], source))
            data = loader.construct_document(node) if node is not None else None
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f"{source}:{mark.line + 1}" if mark is not None else source
        raise ConfigError([f"{where}: invalid YAML: {exc.problem or exc}"]) from None
    except yaml.reader.ReaderError as exc:
        raise ConfigError([f"{source}: invalid YAML: unacceptable character "
                           f"#x{exc.character:04x} at position {exc.position}"]) from None
    except yaml.YAMLError as exc:
        raise ConfigError([f"{source}: invalid YAML: {' '.join(str(exc).split())}"]) from None
    except _RecursiveAlias:
        raise ConfigError([f"{source}: invalid YAML: a recursive alias (&anchor used inside "
                           "itself)"]) from None
    except RecursionError:
        raise ConfigError([f"{source}: invalid YAML: nested too deeply"]) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        kind = type(data).__name__
        raise ConfigError([f"{source}:1: the top level must be a mapping, not {kind}"])
    if duplicates:  # YAML would keep the last one silently, like a typo falling back
        raise ConfigError(_limited([
            f"{source}:{line}: {'.'.join(map(str, path))}: given twice (first at line {first})"
            for path, first, line in duplicates
        ], source))
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        problems = []
        for err in exc.errors(include_url=False):
            loc = tuple(err["loc"])
            field = ".".join(str(p) for p in loc) or "(top level)"
            line = _locate(lines, loc)
            where = f"{source}:{line}" if line is not None else source
            msg = err["msg"]
            if err["type"] == "extra_forbidden":
                msg = _unknown_key(loc)
            elif (err["type"] not in ("missing",) and "input" in err
                  and not isinstance(err["input"], dict | list)):  # a section: its lines say
                msg = f"{msg} (got {_format_input(err['input'])})"
            problems.append(f"{where}: {field}: {msg}")
        raise ConfigError(_limited(problems, source)) from None


def _limited(problems: list[str], source: str) -> list[str]:
    """At most :data:`MAX_PROBLEMS` lines, then one line counting the rest."""
    if len(problems) <= MAX_PROBLEMS:
        return problems
    more = len(problems) - MAX_PROBLEMS
    return [*problems[:MAX_PROBLEMS], f"{source}: ... and {more:,} more problems"]


def _warn_if_world_writable(path: Path, st: os.stat_result) -> None:
    """One warning for a config file every local user may change (it is still used)."""
    if stat.S_ISREG(st.st_mode) and st.st_mode & stat.S_IWOTH:
        log.warning("%s: writable by every user (mode %04o), so anyone can change the "
                    "service's configuration; chmod o-w it", path, stat.S_IMODE(st.st_mode))


def load_config(path: Path) -> Config:
    """Read and validate a config file; raises :class:`ConfigError` naming the file.

    A world-writable regular file is used, with a warning (``/etc/roadfriction`` is root-owned
    0755 and its files are meant to be 0644).
    """
    try:  # a regular file only (a FIFO would block, /dev/zero never end), at most 1 MiB
        raw = read_input(path, MAX_CONFIG_BYTES, "a configuration file",
                         check=lambda st: _warn_if_world_writable(path, st))
        text = raw.decode("utf-8")
    except InputFileError as exc:
        raise ConfigError([str(exc)]) from None
    except UnicodeDecodeError as exc:
        raise ConfigError([f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})"]) from None
    return parse_config(text, str(path))


def resolve_path(config_path: Path | None, value: str) -> Path:
    """A path from the config: absolute as written, relative to the config file's folder."""
    p = Path(value)
    if p.is_absolute() or config_path is None:
        return p
    return config_path.parent / p
