"""Loading DBC files with cantools.

A vehicle's DBC was written by someone else: files that cantools rejects with ``strict=True``
(overlapping signals, signals outside the frame — common in generated DBCs such as opendbc's)
are loaded again with ``strict=False`` and produce one warning instead of an error.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cantools
import cantools.database

from service.errors import ConfigError
from service.io.input_file import InputFileError, read_input

PROJECT_DBC = Path(__file__).resolve().parent.parent / "data" / "roadfriction.dbc"
"""The project's own DBC (inputs and the ``RoadFriction`` frame), shipped with the package."""
MAX_DBC_BYTES = 64 << 20
"""A larger file is refused (whole-vehicle DBCs are a few MB)."""


@dataclass(frozen=True)
class LoadedDatabase:
    """A loaded DBC and how it loaded."""

    db: cantools.database.can.Database
    path: Path
    strict: bool
    warning: str | None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def load_dbc(path: Path, field: str = "can.dbc") -> LoadedDatabase:
    """Load ``path``; strict first, then lenient with a warning.

    Raises:
        ConfigError: the file cannot be read or is not a DBC even leniently (one line naming
            ``field`` and the file).
    """
    try:  # a regular file only (a FIFO would block, /dev/zero never end), at most 64 MiB
        raw = read_input(path, MAX_DBC_BYTES, "a DBC file")
    except InputFileError as exc:
        raise ConfigError([f"{field}: cannot read DBC {exc}"]) from None
    try:
        text = raw.decode("cp1252")  # DBC files are Windows-1252 by convention ...
    except UnicodeDecodeError as exc:
        try:
            text = raw.decode("utf-8")  # ... but many are UTF-8 (0x81, 0x8D, 0x8F, 0x90, 0x9D)
        except UnicodeDecodeError:
            raise ConfigError([f"{field}: {path} is not a DBC file (not Windows-1252 or UTF-8 "
                               f"text: byte 0x{raw[exc.start]:02X} at offset {exc.start})"]
                              ) from None
    # Parse once, leniently, then apply cantools' strict layout check message by message
    # (``Message.refresh(strict=True)``): the same verdict as a strict load, at half the cost.
    try:
        db = cantools.database.load_string(text, database_format="dbc", strict=False)
    except Exception as exc:  # cantools raises several unrelated types here
        raise ConfigError(
            [f"{field}: {path} is not a valid DBC file: {_first_line(exc)}"]
        ) from None
    if not db.messages:
        raise ConfigError([f"{field}: {path} defines no messages"])
    failures: list[str] = []
    for msg in db.messages:
        try:
            msg.refresh(strict=True)
        except Exception as exc:
            failures.append(_first_line(exc))
            msg.refresh(strict=False)
    if not failures:
        return LoadedDatabase(db, path, True, None)
    more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
    warning = (
        f"{path}: loaded with strict=False (signal layout not checked): {failures[0]}{more}"
    )
    return LoadedDatabase(db, path, False, warning)
