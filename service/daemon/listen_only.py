"""A CAN bus that can only listen: what ``roadfriction monitor`` opens.

:class:`ListenOnlyBus` wraps the python-can bus that :func:`can.Bus` opens (with
``receive_own_messages=False``) and passes on receiving only: :meth:`ListenOnlyBus.send` and
:meth:`ListenOnlyBus.send_periodic` raise :class:`ListenOnlyError` — which is not a
:class:`can.CanError`, so that no handler meant for a full transmit queue can swallow it — and
the wrapped bus is not reachable through the wrapper's public attributes.

Where the interface has a listen-only controller state (python-can's
``BusState.PASSIVE``: PCAN, for example), it is set as well, so that the adapter does not even
acknowledge frames. SocketCAN has no such state per socket: there, listen-only is a property of
the link (``ip link set can0 type can listen-only on``, which needs the interface down and
root, and holds for every program on it), so it is left to the operator; python-can raises
``NotImplementedError`` for it, and the virtual bus likewise.
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Callable
from typing import Any

import can

log = logging.getLogger(__name__)


class ListenOnlyError(RuntimeError):
    """A send was attempted on a listen-only bus (a programming error, never bus trouble)."""


class ListenOnlyBus(can.BusABC):
    """Receives from ``inner``; refuses to send (see the module docstring).

    ``passive``: whether the interface itself was put in its listen-only state.
    """

    def __init__(self, inner: can.BusABC) -> None:
        self.__inner = inner
        self.channel_info = f"listen-only {inner.channel_info}"
        self.passive = _set_passive(inner)
        super().__init__(channel=inner.channel_info, can_filters=None)

    @property
    def socket(self) -> socket.socket | None:
        """The receive socket of a SocketCAN bus (to size its buffer), else ``None``."""
        sock = getattr(self.__inner, "socket", None)
        return sock if isinstance(sock, socket.socket) else None

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The wrapped bus's next message (its own kernel filters applied)."""
        return self.__inner.recv(timeout)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Never sends: raises :class:`ListenOnlyError`."""
        raise ListenOnlyError(f"refusing to send 0x{msg.arbitration_id:X} on a listen-only bus")

    def send_periodic(self, msgs: Any, period: float, *args: Any, **kwargs: Any) -> Any:
        """Never sends: raises :class:`ListenOnlyError`."""
        raise ListenOnlyError("refusing periodic sends on a listen-only bus")

    @property
    def state(self) -> can.BusState:
        """The wrapped bus's state (PASSIVE where :attr:`passive`)."""
        return self.__inner.state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        raise ListenOnlyError("the state of a listen-only bus is not changed")

    def shutdown(self) -> None:
        """Shut the wrapped bus down."""
        try:
            self.__inner.shutdown()
        finally:
            super().shutdown()


def _set_passive(bus: can.BusABC) -> bool:
    try:
        bus.state = can.BusState.PASSIVE
    except NotImplementedError:
        return False
    except Exception as exc:  # an interface that has the state may still refuse it
        log.debug("cannot set %s listen-only: %s", bus.channel_info, exc)
        return False
    return True


def listen_only_factory(factory: Callable[..., can.BusABC] = can.Bus
                        ) -> Callable[..., can.BusABC]:
    """A bus factory for :class:`service.daemon.bus.BusManager` whose buses only listen."""

    def open_listen_only(**kwargs: Any) -> can.BusABC:
        kwargs["receive_own_messages"] = False
        return ListenOnlyBus(factory(**kwargs))

    return open_listen_only
