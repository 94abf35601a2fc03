"""Loading DBC files with cantools, and reading the attributes the product uses from them.

A vehicle's DBC was written by someone else: files that cantools rejects with ``strict=True``
(overlapping signals, signals outside the frame — common in generated DBCs such as opendbc's)
are loaded again with ``strict=False`` and produce one warning instead of an error.

What cantools accepts is not always a car: a ``GenMsgCycleTime`` of −5 ms, an ``E2EDataID``
that is a string or 99999999, a signal whose factor is 0, two messages on one ID. The values
the product reads are checked where the role mapping reads them
(:mod:`service.can.mapping`), each problem located at its line in the DBC
(:meth:`LoadedDatabase.where`). The lines are found only when a problem is reported, so a
valid file costs nothing for it.

Size: parsing costs about 50-85 bytes of memory and 2-4 s (here) per megabyte of DBC text, so
the file size is capped from the unit's ``MemoryMax`` (see :data:`MAX_DBC_BYTES`).
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import cantools
import cantools.database

from service.errors import ConfigError
from service.io.input_file import InputFileError, read_input

PROJECT_DBC = Path(__file__).resolve().parent.parent / "data" / "roadfriction.dbc"
"""The project's own DBC (inputs and the ``RoadFriction`` frame), shipped with the package."""
MAX_DBC_BYTES = 1 << 20
"""A larger file is refused unread. Measured (``benchmarks/bench_reload.py --cost``): cantools
needs up to 83 bytes of memory per byte of DBC (1-bit signals with short names; 47-52 for
whole-vehicle-like files) and 2-4 s per MiB here (2 shared cores; more under load). At 1 MiB —
twice the complete SAE J1939 DBC (0.5 MB, 357 messages, 6,057 signals) — a DBC costs at most
about 85 MiB and a few seconds, once: at start-up (before READY=1, within
``TimeoutStartSec``), or on reload off the loop, which keeps publishing meanwhile. The running
pipeline keeps only the mapped messages, so one DBC is parsed at a time and the daemon's peak
stays far below the unit's ``MemoryMax=512M``. The old 64 MiB cap allowed 3.3 GB and 126 s."""

CAN_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
"""Frame lengths a CAN (0-8) or CAN FD frame can have, bytes."""


@dataclass(frozen=True)
class DbcSource:
    """Where a DBC came from and how it loaded: what a running pipeline keeps of it (the
    parsed database itself is dropped once the mapping is built)."""

    path: Path
    strict: bool
    warning: str | None


@dataclass(frozen=True)
class LoadedDatabase:
    """A loaded DBC, how it loaded, and its text (for locating problems)."""

    db: cantools.database.can.Database
    path: Path
    strict: bool
    warning: str | None
    text: str = field(default="", repr=False, compare=False)

    @property
    def source(self) -> DbcSource:
        """What outlives the parse (path, strictness, warning)."""
        return DbcSource(self.path, self.strict, self.warning)

    @cached_property
    def _by_id(self) -> dict[tuple[int, bool], list[Any]]:
        index: dict[tuple[int, bool], list[Any]] = {}
        for msg in self.db.messages:
            index.setdefault((int(msg.frame_id), bool(msg.is_extended_frame)), []).append(msg)
        return index

    def others_on_id(self, msg: Any) -> list[Any]:
        """The other messages of this DBC defined on ``msg``'s frame ID (and ID type), or with
        its name (cantools keeps both; lookups silently return one of them)."""
        key = (int(msg.frame_id), bool(msg.is_extended_frame))
        same_id = [m for m in self._by_id.get(key, []) if m is not msg]
        same_name = [m for m in self.db.messages if m is not msg and m.name == msg.name]
        return same_id + [m for m in same_name if m not in same_id]

    def messages_on(self, frame_id: int, extended: bool) -> list[Any]:
        """Every message of this DBC on that frame ID."""
        return list(self._by_id.get((frame_id, extended), []))

    def where(self, msg: Any, signal: str | None = None, attribute: str | None = None,
              nth: int = 0) -> str:
        """``PATH:LINE`` of the message's ``BO_`` line (the ``nth`` one of that name), of its
        signal's ``SG_`` line, or of its ``BA_ "attribute" BO_`` line; ``PATH`` alone where
        the text does not show it."""
        line = self._line(msg, signal, attribute, nth)
        return f"{self.path}:{line}" if line is not None else str(self.path)

    def _line(self, msg: Any, signal: str | None, attribute: str | None, nth: int
              ) -> int | None:
        text = self.text
        raw_id = int(msg.frame_id) | (0x80000000 if msg.is_extended_frame else 0)
        if attribute is not None:
            found = re.search(rf'^[ \t]*BA_[ \t]+"{re.escape(attribute)}"[ \t]+BO_[ \t]+'
                              rf"{raw_id}\b", text, re.M)
            return _line_at(text, found.start()) if found else None
        heads = list(re.finditer(rf"^[ \t]*BO_[ \t]+{raw_id}[ \t]+{re.escape(msg.name)}"
                                 r"[ \t]*:", text, re.M))
        if not heads:
            heads = list(re.finditer(rf"^[ \t]*BO_[ \t]+\d+[ \t]+{re.escape(msg.name)}"
                                     r"[ \t]*:", text, re.M))
        if not heads:
            return None
        head = heads[min(nth, len(heads) - 1)]
        if signal is None:
            return _line_at(text, head.start())
        found = re.compile(rf"^[ \t]*SG_[ \t]+{re.escape(signal)}\b", re.M).search(
            text, head.end())
        return _line_at(text, found.start() if found else head.start())


class _NoOverwriteWarning(logging.Filter):
    """cantools warns once per message that shares a frame ID with another ("Overwriting
    message ... in the frame id to message dictionary"): a mapped one is refused with both
    lines named (:mod:`service.can.mapping`), an unmapped one never reaches the service."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Overwriting message")


logging.getLogger("cantools.database.can.database").addFilter(_NoOverwriteWarning())


def _line_at(text: str, offset: int) -> int:
    return text.count("\n", 0, offset) + 1


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def read_dbc_bytes(path: Path, field: str = "can.dbc") -> bytes:
    """The file's bytes, at most :data:`MAX_DBC_BYTES` (reading only; no checks of content).

    Raises:
        ConfigError: it cannot be read, or it is larger.
    """
    try:  # a regular file only (a FIFO would block, /dev/zero never end), bounded
        return read_input(path, MAX_DBC_BYTES, "a DBC file")  # (the cap: MAX_DBC_BYTES)
    except InputFileError as exc:
        raise ConfigError([f"{field}: cannot read DBC {exc}"]) from None


def load_dbc(path: Path, field: str = "can.dbc") -> LoadedDatabase:
    """Read ``path`` (:func:`read_dbc_bytes`) and parse it (:func:`parse_dbc`)."""
    return parse_dbc(read_dbc_bytes(path, field), path, field)


def parse_dbc(raw: bytes, path: Path, field: str = "can.dbc") -> LoadedDatabase:
    """Parse a DBC's bytes; strict first, then lenient with a warning.

    Raises:
        ConfigError: not a DBC even leniently (one line naming ``field`` and the file).
    """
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
        return LoadedDatabase(db, path, True, None, text)
    more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
    warning = (
        f"{path}: loaded with strict=False (signal layout not checked): {failures[0]}{more}"
    )
    return LoadedDatabase(db, path, False, warning, text)


def cycle_time_ms(msg: Any) -> float | str | None:
    """The message's ``GenMsgCycleTime`` in ms: a finite number, ``None`` where the DBC gives
    none (absent or 0, the attribute's usual default), or the text of a value that is no
    number (a ``STRING`` attribute, say) for the caller to report."""
    value = msg.cycle_time
    if value is None or (isinstance(value, int | float) and not isinstance(value, bool)
                         and value == 0):
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return repr(value)
    return float(value)


def e2e_data_id(msg: Any) -> int | str | None:
    """The message's ``E2EDataID`` attribute: an int in 0-0xFFFF, ``None`` where there is
    none, or the text of the value for the caller to report (a string, a fraction, out of
    the 16-bit range an E2E data ID has)."""
    try:
        attr = msg.dbc.attributes.get("E2EDataID") if msg.dbc is not None else None
    except AttributeError:
        return None
    if attr is None:
        return None
    value = attr.value
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFFFF:
        return repr(value)
    return value
