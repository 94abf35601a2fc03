"""Loading ``config.yaml`` into :class:`service.config.Config`, with located error messages.

Every problem becomes one line ``FILE:LINE: field.path: message`` (LINE where the YAML node is
known), collected into one :class:`service.errors.ConfigError` so that a user fixes all of them
in one pass. Nothing here lets a traceback reach the user for bad input.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from service.config import Config
from service.errors import ConfigError

KeyPath = tuple[str | int, ...]


def _node_lines(node: yaml.Node, prefix: KeyPath = ()) -> dict[KeyPath, int]:
    """Map each key path of a composed YAML document to its 1-based line number."""
    lines: dict[KeyPath, int] = {prefix: node.start_mark.line + 1}
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            key = key_node.value
            lines[(*prefix, key)] = key_node.start_mark.line + 1
            for path, line in _node_lines(value_node, (*prefix, key)).items():
                lines.setdefault(path, line)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            for path, line in _node_lines(item, (*prefix, i)).items():
                lines.setdefault(path, line)
    return lines


def _locate(lines: dict[KeyPath, int], loc: KeyPath) -> int | None:
    """Line of the deepest known prefix of ``loc`` (a missing key points at its parent)."""
    for end in range(len(loc), -1, -1):
        line = lines.get(tuple(loc[:end]))
        if line is not None:
            return line
    return None


def _format_input(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def parse_config(text: str, source: str = "<config>") -> Config:
    """Validate YAML text; raises :class:`ConfigError` with one line per problem."""
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f"{source}:{mark.line + 1}" if mark is not None else source
        raise ConfigError([f"{where}: invalid YAML: {exc.problem or exc}"]) from None
    except yaml.YAMLError as exc:
        raise ConfigError([f"{source}: invalid YAML: {exc}"]) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        kind = type(data).__name__
        raise ConfigError([f"{source}:1: the top level must be a mapping, not {kind}"])
    try:
        lines = _node_lines(node) if node is not None else {}
    except RecursionError:
        raise ConfigError([f"{source}: invalid YAML: a recursive alias (&anchor used inside "
                           "itself)"]) from None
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
                msg = "unknown key (check its spelling)"
            elif err["type"] not in ("missing",) and "input" in err:
                msg = f"{msg} (got {_format_input(err['input'])})"
            problems.append(f"{where}: {field}: {msg}")
        raise ConfigError(problems) from None


def load_config(path: Path) -> Config:
    """Read and validate a config file; raises :class:`ConfigError` naming the file."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError([f"{path}: no such file"]) from None
    except UnicodeDecodeError as exc:
        raise ConfigError([f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})"]) from None
    except OSError as exc:
        raise ConfigError([f"{path}: cannot read: {exc.strerror or exc}"]) from None
    return parse_config(text, str(path))


def resolve_path(config_path: Path | None, value: str) -> Path:
    """A path from the config: absolute as written, relative to the config file's folder."""
    p = Path(value)
    if p.is_absolute() or config_path is None:
        return p
    return config_path.parent / p
