"""``roadfriction run --config CFG``: the edge daemon on SocketCAN (systemd ``Type=notify``).

Reads the configured python-can bus (``can.bus``, socketcan/can0 by default) with kernel
filters for the mapped IDs, publishes ``RoadFriction`` every cycle and on class changes, keeps
its calibration in ``files.state_file``. Speaks sd_notify when ``$NOTIFY_SOCKET`` is set
(READY, STATUS, WATCHDOG, STOPPING). SIGTERM: flush state, exit 0; SIGHUP: reload the
configuration (an invalid one is refused and the running one kept).

Calibration state: a corrupt state file is set aside as ``*.corrupt-N`` (one warning) and the
daemon starts from factory values. One that cannot be read (permission, I/O error) or is not a
regular file is left alone and never saved over: STATUS= says ``state NOT SAVED (unreadable:
EACCES)``, each save tries to read it again and restores it once it reads. ``--reset-state``
allows replacing such a file (a readable calibration is still restored; a directory or device
is never replaced).

Exit status: 0 after SIGTERM (systemd's stop); 130 after SIGINT (Ctrl-C in a terminal: the
same orderly stop, state saved, then 128 + SIGINT as for every command); 78 for a bad
configuration (the unit does not restart on it), a state file that is the configuration or a
DBC file included, and a missing default ``/etc/roadfriction/config.yaml`` (the message names
``--config``); a state file that cannot be read or written is NOT fatal (logged, and shown in
STATUS=).
"""

from __future__ import annotations

import argparse
import signal
from pathlib import Path
from types import FrameType
from typing import Any

from service.cli.config_option import add_config_option, config_path, missing_default
from service.errors import EX_INTERRUPTED

DEFAULT_DAEMON_CONFIG = Path("/etc/roadfriction/config.yaml")


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser(
        "run",
        help="run the daemon on the configured CAN bus (systemd Type=notify)",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    add_config_option(p, "the daemon's configuration", DEFAULT_DAEMON_CONFIG)
    p.add_argument("--state", type=Path, metavar="FILE",
                   help="calibration state file (default: files.state_file of the config)")
    p.add_argument("--reset-state", action="store_true",
                   help="allow replacing a state file that cannot be read or is not calibration "
                   "state (default: keep it and do not save)")
    p.add_argument("--duration", type=float, metavar="S", help=argparse.SUPPRESS)  # tests only
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Start the daemon and loop until stopped."""
    from service.daemon.journal import configure_logging
    from service.daemon.loop import Daemon

    configure_logging(getattr(args, "verbose", False))
    path, given = config_path(args)
    if not given and not path.exists():
        raise missing_default(path)
    daemon = Daemon(path, state_path=args.state, reset_state=args.reset_state)
    daemon.install_signal_handlers()
    interrupted: list[int] = []

    def on_sigint(signum: int, frame: FrameType | None) -> None:
        interrupted.append(signum)
        daemon.stop()

    signal.signal(signal.SIGINT, on_sigint)  # the daemon's stop, and the exit code says so
    code = daemon.run(max_seconds=args.duration)
    return EX_INTERRUPTED if interrupted else code
