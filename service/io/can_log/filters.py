"""What the daemon's socket would not see: :class:`IdFilter` (its kernel filter on the mapped
IDs) and :class:`ChannelFilter` (its one interface), with counts of what they leave out."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Final

import can

NO_CHANNEL: Final = "(none)"
"""How :func:`channel_name` names the channel of a frame that has none."""


def channel_name(channel: object) -> str:
    """python-can's ``Message.channel`` as text: ``can0`` stays ``can0``, ``1`` (an ``.asc``,
    ``.blf``, ``.trc``, ``.mf4`` or all-digit candump channel) becomes ``"1"``, ``None`` becomes
    :data:`NO_CHANNEL`. All-digit text is read as a number (``01`` is ``1``), as python-can reads
    an all-digit candump interface name."""
    if channel is None:
        return NO_CHANNEL
    text = channel if isinstance(channel, str) else str(channel)
    if text.isdigit():
        return str(int(text))
    return text


class IdFilter:
    """Reads only the frames of these IDs (and every error frame), like the kernel's CAN
    filter in front of the daemon: ``replay`` sees exactly what the daemon would.

    The rule is one: a frame passes when it is an error frame or ``(arbitration_id,
    is_extended_id)`` is in :attr:`ids` (the mapping's
    :attr:`~service.can.mapping.InputMapping.mapped_ids`). It is applied to parsed messages
    (:func:`filtered`), and for candump ``.log`` files to the raw line, before python-can
    parses it (:mod:`service.io.can_log.candump`: most of a full bus is skipped unparsed), by
    python-can's own reading of the ID text, so that exactly the lines python-can would read as
    unmapped frames are dropped. The first message of a file always passes (it anchors the
    output cycle of ``replay``; with a :class:`ChannelFilter`, the first message on its
    channel). :attr:`skipped` counts the frames left out and :attr:`last_t` is the latest
    timestamp among them.
    """

    __slots__ = ("_last_line", "_last_t", "decisions", "ids", "skipped", "tokens")

    def __init__(self, ids: Iterable[tuple[int, bool]]) -> None:
        self.ids = frozenset(ids)
        tokens: set[str] = set()
        for can_id, extended in self.ids:
            text = f"{can_id:08X}" if extended else f"{can_id:03X}"
            tokens.update((text, text.lower()))
        self.tokens = frozenset(tokens)
        """The usual spellings of the mapped IDs (candump's): a line with one passes at once."""
        self.decisions: dict[str, bool] = {}
        """Per ID text of a candump line: does it pass (kept by the candump line filter)."""
        self.skipped = 0
        self._last_t: float | None = None
        self._last_line: str | None = None

    def skip_message(self, msg: can.Message) -> None:
        """Count a parsed frame left out."""
        self.skipped += 1
        t = msg.timestamp
        if self._last_t is None or t > self._last_t:
            self._last_t = t

    def skip_line(self, line: str) -> None:
        """Count a candump line left out unparsed (its time is read once, at the end)."""
        self.skipped += 1
        self._last_line = line

    @property
    def last_t(self) -> float | None:
        """Latest timestamp of a frame left out (``None`` if none was)."""
        line = self._last_line
        if line is not None:  # parsed only once, at the end
            self._last_line = None
            try:
                t = float(line[line.index("(") + 1 : line.index(")")])
            except ValueError:
                t = None
            if t is not None and (self._last_t is None or t > self._last_t):
                self._last_t = t
        return self._last_t


class ChannelFilter:
    """Reads only the frames of one channel, as the daemon's socket, bound to one interface,
    sees only that bus.

    A frame passes when :func:`channel_name` of its python-can ``channel`` equals ``channel``:
    the interface name of a candump ``.log`` (``can0``); for ``.asc`` and ``.blf`` python-can's
    number, counted from 0 (the file's channel 1 is ``0``); for ``.trc`` and ``.mf4`` the
    file's bus number as it stands. A frame without a channel (python-can's ``.csv`` format has
    no channel column) passes too — nothing says it is from another bus — and is counted in
    ``unnamed``. ``skipped`` counts the frames left out, per channel name; ``passed`` the frames
    handed on (to the :class:`IdFilter`, if any; candump lines it skips unparsed are not among
    them, so use it to tell whether the channel was seen at all).

    Used together with an :class:`IdFilter`, this filter applies first: the frame that always
    passes is the file's first frame *on this channel*, so the output grid is anchored where
    the daemon on that interface would anchor it. Candump lines of other channels are skipped
    unparsed when an :class:`IdFilter` is used too (as lines of unmapped IDs are).
    """

    __slots__ = ("channel", "passed", "skipped", "unnamed")

    def __init__(self, channel: str) -> None:
        self.channel = channel_name(channel)
        self.passed = 0
        self.unnamed = 0
        self.skipped: dict[str, int] = {}

    def skip(self, name: str) -> None:
        """Count a frame of channel ``name`` left out."""
        self.skipped[name] = self.skipped.get(name, 0) + 1

    @property
    def skipped_total(self) -> int:
        """Frames left out, all channels together."""
        return sum(self.skipped.values())


def on_channel(messages: Iterator[can.Message], flt: ChannelFilter) -> Iterator[can.Message]:
    """The messages of ``flt``'s channel (and those without a channel)."""
    want = flt.channel
    for msg in messages:
        channel = msg.channel
        if channel is None:
            flt.unnamed += 1
        elif channel != want:  # the common case (a str equal to ``want``) needs no conversion
            name = channel_name(channel)
            if name != want:
                flt.skip(name)
                continue
        flt.passed += 1  # before the yield: the raw-line filter reads it for the next line
        yield msg


def filtered(messages: Iterator[can.Message], flt: IdFilter) -> Iterator[can.Message]:
    """The messages ``flt`` lets through (see :class:`IdFilter`)."""
    # The file's first message always passes, so that whoever anchors a time grid on the
    # first frame gets the same origin with and without the filter.
    ids = flt.ids
    for first in messages:
        yield first
        break
    for msg in messages:
        if msg.is_error_frame or (msg.arbitration_id, msg.is_extended_id) in ids:
            yield msg
        else:
            flt.skip_message(msg)
