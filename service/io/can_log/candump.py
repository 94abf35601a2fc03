"""candump ``-L`` logs (``.log``): python-can's :class:`~can.io.canutils.CanutilsLogReader`,
error frames as the daemon's socket delivers them, and the ID filter on the raw line."""

from __future__ import annotations

import io
from collections.abc import Callable
from typing import BinaryIO, Final

import can
from can.io.canutils import CanutilsLogReader

from service.io.can_log.filters import ChannelFilter, IdFilter, channel_name
from service.io.can_log.problems import ProblemHandler
from service.io.can_log.text import TextLogSession

ODD_HEX: Final = "odd number of data digits (a line cut short?)"
"""python-can reads ``0B0#DC1CDC1`` as 4 bytes, the last one from a single digit (0x01)."""

CAN_ERR_FLAG: Final = 0x20000000
"""``linux/can.h``: the ID of an error frame has this bit (candump prints it: ``20000040#…``)."""
CAN_ERR_MASK: Final = 0x1FFFFFFF
CAN_EFF_FLAG: Final = 0x80000000
CAN_SFF_MASK: Final = 0x7FF
_MAX_DECISIONS: Final = 1 << 16
"""ID spellings whose verdict the raw-line filter remembers (a bus has a few hundred IDs)."""


class CandumpSession(TextLogSession):
    """A candump log; with an :class:`IdFilter`, lines of unmapped IDs are dropped before
    python-can parses them (and, with a :class:`ChannelFilter` too, lines of other channels).
    """

    fmt = "candump"
    reader_class = CanutilsLogReader

    def __init__(
        self,
        name: str,
        stream: BinaryIO,
        gz: bool,
        report: ProblemHandler,
        id_filter: IdFilter | None = None,
        channel_filter: ChannelFilter | None = None,
    ) -> None:
        super().__init__(name, stream, gz, report)
        self.id_filter = id_filter
        self.channel_filter = channel_filter if id_filter is not None else None
        self.adapt = self._adapt

    def _adapt(self, message: can.Message) -> can.Message:
        if message.is_extended_id or message.is_error_frame:
            message = with_error_class(message, self.lines.line)
        if message.dlc != len(message.data) and not message.is_remote_frame:
            raise ValueError(ODD_HEX)  # reported, skipped: a bad line
        return message

    def steady_line(self) -> Callable[[], str]:
        """After probation, with an ID filter: :meth:`_filtered_line`."""
        return self.lines.read if self.id_filter is None else self._filtered_line

    def _filtered_line(self) -> str:
        """The next line python-can would not read as a frame of an ID outside the filter
        (nor, with a channel filter, of another channel).

        Dropped is only what python-can itself would read so: the line splits into the fields
        its reader unpacks (``(time) channel id#data [R|T]``, any blanks), and ``int(id, 16)``
        with ``len(id) > 3`` as "extended" (python-can's rules) names an unmapped data frame;
        ``B0``, ``0b0``, ``0B0``, ``000000B0`` (extended), ``800000B0`` are each judged as
        python-can reads them. Every error frame (``CAN_ERR_FLAG`` in the ID), every line whose
        ID python-can would not read, and every line of another shape passes, for python-can
        to parse or report. The canonical spelling of a mapped ID (``0B0``, ``0b0``) passes
        without splitting the line.
        """
        flt = self.id_filter
        assert flt is not None
        cflt = self.channel_filter
        read = self.lines.read
        tokens = flt.tokens
        decisions = flt.decisions
        ids = flt.ids
        while True:
            line = read()
            h = line.find("#")
            if h <= 0:
                return line
            s = line.rfind(" ", 0, h)
            can_id = line[s + 1 : h]
            if cflt is None and can_id in tokens:
                return line  # a mapped ID's usual spelling: passing is always safe
            head = line[:h]
            # "(time) channel id#…" with two single spaces and no other blank (a tab, a
            # Unicode space: not printable) before the first '#': python-can's second field
            # and ID text are exactly these
            plain = (head.count(" ") == 2 and head[0] != " " and line[s - 1] != " "
                     and head.isprintable())
            if cflt is None and plain and decisions.get(can_id) is False:
                flt.skip_line(line)  # the common case of a full bus: an unmapped ID again
                continue
            if plain:
                channel = line[head.find(" ") + 1 : s]
                hashes = "#"
            else:
                fields = line.split()  # as python-can splits it, then its shape check
                count = len(fields)
                if count != 3 and not (count == 4 and line.rstrip()[-2:].lower() in (" r",
                                                                                      " t")):
                    return line  # python-can fails on it: let it report the line
                channel = fields[1]
                can_id, hashes, _ = fields[2].partition("#")
            if cflt is not None:
                if channel != cflt.channel:
                    channel = channel_name(channel)
                    if channel != cflt.channel:
                        cflt.skip(channel)
                        continue
                if not cflt.passed:
                    return line  # the channel's first frame anchors the output grid
            keep = decisions.get(can_id)
            if keep is None:
                keep = _keeps(can_id, hashes, ids)
                if len(decisions) < _MAX_DECISIONS:
                    decisions[can_id] = keep
            if keep:
                return line
            flt.skip_line(line)


def _keeps(can_id: str, hashes: str, ids: frozenset[tuple[int, bool]]) -> bool:
    """Whether python-can would read the ID text ``can_id`` of a candump frame as an error
    frame or a mapped ID, or fail on it (then it must see the line to report it)."""
    if not hashes:
        return True  # no '#': python-can fails on the line
    try:
        value = int(can_id, 16)  # exactly python-can's conversion (0x, _, Unicode digits...)
    except ValueError:
        return True
    return bool(value & CAN_ERR_FLAG) or (value & CAN_ERR_MASK, len(can_id) > 3) in ids


def with_error_class(message: can.Message, line: str) -> can.Message:
    """A candump frame whose ID has ``CAN_ERR_FLAG`` as the daemon's socket delivers it: an
    error frame whose ``arbitration_id`` holds the error class bits (bus-off 0x40, controller
    0x04, ...) and whose data holds the details (``data[1]``: error-passive, warning), masked
    as python-can's SocketCAN interface masks the kernel's ``can_id``.

    python-can's candump reader makes an error frame only when the bus-error bit 0x80 is set,
    and then drops the class, the data and the channel; any other error frame (a bus-off
    ``20000040#…``, an error-passive ``20000004#0010…``) it reads as an extended data frame of
    ID 0x40 or 0x04. The line is read again by python-can with the flag cleared (so that data,
    direction and channel are parsed by its rules), and the error frame built from that.
    ``20000080#`` without data is what python-can's own writer makes of *every* error frame
    (candump writes 8 data bytes): its class is unknown, so it stays an error frame without
    details, as in the formats that keep no class (ASC, BLF). ``message`` is returned as it is
    when the line is not an error frame."""
    fields = line.split()
    can_id, _, rest = fields[2].partition("#")
    value = int(can_id, 16)
    if not value & CAN_ERR_FLAG:
        return message
    if message.is_error_frame:
        fields[2] = f"{value & CAN_ERR_MASK:08X}#{rest}"
        message = next(iter(CanutilsLogReader(io.StringIO(" ".join(fields)))))
        if not rest:
            value = 0  # python-can's writer: no class, no details
    extended = bool(value & CAN_EFF_FLAG)
    return can.Message(
        timestamp=message.timestamp,
        arbitration_id=value & (CAN_ERR_MASK if extended else CAN_SFF_MASK),
        is_extended_id=extended,
        is_error_frame=True,
        is_rx=message.is_rx,
        dlc=message.dlc,
        data=message.data,
        channel=message.channel,
    )
