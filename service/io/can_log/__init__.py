"""Reading and writing CAN logs in every format python-can knows, robustly.

:func:`read_log` streams the messages of a ``.log`` (``candump -L``), ``.asc``, ``.trc``,
``.csv``, ``.blf`` or ``.mf4`` file, the text formats and ``.blf`` also gzip-compressed
(``bus0.log.gz``). Every message is parsed by python-can's own reader class for the format,
through its public API only (a reader constructed on a file object, then iterated); this
package only feeds it and survives its failures. One module per format family, as in
python-can's ``can/io/``: :mod:`~service.io.can_log.candump`, :mod:`~service.io.can_log.asc`,
:mod:`~service.io.can_log.trc` and :mod:`~service.io.can_log.csv` on the shared text base
:mod:`~service.io.can_log.text`; :mod:`~service.io.can_log.blf`, :mod:`~service.io.can_log.mf4`;
the filters in :mod:`~service.io.can_log.filters`, the problems and errors in
:mod:`~service.io.can_log.problems`. What is relied on in python-can is checked by
``tests/test_python_can_contract.py`` (and pinned in ``pyproject.toml``).

* Text formats are read in binary, one line at a time with a length limit (memory stays bounded
  whatever the file holds), and each line is decoded as UTF-8 before the python-can reader sees
  it. A line that is not UTF-8, is longer than :data:`MAX_LINE_BYTES`, or makes the python-can
  reader raise is reported as a :class:`LogProblem` (``PATH:line 17: reason``) and skipped;
  reading resumes with the reader's state (ASC number base, TRC start time and columns) intact.
  Lines python-can itself ignores on purpose (ASC events and comments, TRC bus-info lines) are
  not problems.
* A text file whose first 20 non-empty lines are all unreadable, with no message among them (a
  binary file, a JSON file, a file of NUL bytes) raises :class:`LogFormatError` (the problems
  among those lines are not reported separately); so does a line over the length limit before
  anything readable, without scanning the rest of it. An empty file is a log of no messages.
* Binary formats cannot resume after damage: the messages before it are yielded, the damage is
  reported as a problem, then :class:`LogFormatError` is raised. A BLF file shorter than its
  header says (python-can stops silently at the cut) and a truncated or corrupt gzip stream are
  treated the same way. BLF objects are checked before python-can's reader sees them
  (:mod:`service.io.blf_objects`: sizes, inflation, objects spanning containers); an object
  it skips is a problem, and reading goes on.
* Every file is opened by :func:`service.io.input_file.open_input`: a regular file, or a FIFO
  or character device streaming a log; never a directory, socket or block device.
* A candump error frame (``CAN_ERR_FLAG`` in the ID) is the frame the daemon's SocketCAN
  socket delivers: class bits and details kept (python-can's reader keeps neither).

:class:`IdFilter` and :class:`ChannelFilter` let through only what the daemon's kernel filter
and its one interface would; what they leave out is counted.

Timestamps are python-can's: ``.asc`` ones are relative to the trigger block (python-can's
``relative_timestamp=True`` default), every other format's are absolute.

:func:`open_log_writer` returns python-can's writer for a path's suffix (``.log`` files name
``can0`` for messages without a channel, so ``canplayer`` can replay them).
"""


from __future__ import annotations

from service.io.can_log.filters import NO_CHANNEL, ChannelFilter, IdFilter, channel_name
from service.io.can_log.problems import LogFormatError, LogProblem, LogWriteError, ProblemHandler
from service.io.can_log.reader import READ_SUFFIXES, read_log
from service.io.can_log.writer import open_log_writer
from service.io.input_file import MAX_LINE_BYTES

__all__ = [
    "MAX_LINE_BYTES",
    "NO_CHANNEL",
    "READ_SUFFIXES",
    "ChannelFilter",
    "IdFilter",
    "LogFormatError",
    "LogProblem",
    "LogWriteError",
    "ProblemHandler",
    "channel_name",
    "open_log_writer",
    "read_log",
]
