"""Listeners: the hooks through which adapters watch the core (finished brakes, published
frames), any number of them at once.

A single ``on_x = callback`` slot lets whoever assigns last silently replace the others
(the daemon's calibration bookkeeping, the demo's live view and a replay's CSV all want the
same events), and it is lost when a reload builds a new pipeline. A :class:`Listeners` is
read-only on its owner: adapters :meth:`~Listeners.add` to it, and a reload moves the whole
list to the new owner with :meth:`~Listeners.take_from`.

Pure: no I/O, no threads; listeners run in the caller's thread, in the order added, and an
exception in one propagates to the caller (the daemon's loop guards every step).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Generic, ParamSpec

P = ParamSpec("P")


class Listeners(Generic[P]):
    """An ordered set of callbacks, called together like one function.

    ``bool(listeners)`` is false when there are none, so that an owner can skip building an
    event nobody listens to. Adding a callback that is already there does nothing (a listener
    is called once per event however often it was added).
    """

    __slots__ = ("_callbacks",)

    def __init__(self) -> None:
        self._callbacks: tuple[Callable[P, object], ...] = ()

    def add(self, callback: Callable[P, object]) -> Callable[P, object]:
        """Call ``callback`` on every event from now on; returns it (usable as a decorator)."""
        if callback not in self._callbacks:
            self._callbacks = (*self._callbacks, callback)
        return callback

    def remove(self, callback: Callable[P, object]) -> None:
        """Stop calling ``callback``.

        Raises:
            ValueError: it was not added.
        """
        if callback not in self._callbacks:
            raise ValueError(f"{callback!r} is not a listener here")
        self._callbacks = tuple(c for c in self._callbacks if c != callback)

    def take_from(self, other: Listeners[P]) -> None:
        """Move ``other``'s listeners here, after any already here (a reload's new pipeline
        takes over the old one's); ``other`` is left with none."""
        for callback in other._callbacks:
            self.add(callback)
        other._callbacks = ()

    def __call__(self, *args: P.args, **kwargs: P.kwargs) -> None:
        # A tuple, replaced on add/remove: a listener that removes itself mid-event does not
        # make the others skip.
        for callback in self._callbacks:
            callback(*args, **kwargs)

    def __bool__(self) -> bool:
        return bool(self._callbacks)

    def __len__(self) -> int:
        return len(self._callbacks)

    def __iter__(self) -> Iterator[Callable[P, object]]:
        return iter(self._callbacks)

    def __repr__(self) -> str:
        return f"Listeners({len(self._callbacks)})"
