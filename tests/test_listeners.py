"""``service.core.listeners.Listeners``: several listeners at once, in order, once each, and
moved whole to a reload's new owner."""

from __future__ import annotations

import pytest

from service.core.listeners import Listeners


def test_every_listener_is_called_in_the_order_added() -> None:
    calls: list[tuple[str, int]] = []
    hooks: Listeners[[int]] = Listeners()
    assert not hooks and len(hooks) == 0
    hooks(1)  # nobody listening: nothing happens
    first = hooks.add(lambda x: calls.append(("a", x)))
    hooks.add(lambda x: calls.append(("b", x)))
    hooks(7)
    assert calls == [("a", 7), ("b", 7)]
    assert hooks and len(hooks) == 2 and next(iter(hooks)) is first
    assert repr(hooks) == "Listeners(2)"


def test_adding_twice_calls_once_and_remove_stops_it() -> None:
    calls: list[int] = []
    hooks: Listeners[[int]] = Listeners()
    hooks.add(calls.append)
    hooks.add(calls.append)  # a bound method equal to the first
    hooks(1)
    assert calls == [1]
    hooks.remove(calls.append)
    hooks(2)
    assert calls == [1] and not hooks
    with pytest.raises(ValueError, match="not a listener"):
        hooks.remove(calls.append)


def test_a_listener_removing_itself_mid_event_does_not_skip_the_next() -> None:
    calls: list[str] = []
    hooks: Listeners[[]] = Listeners()

    def once() -> None:
        calls.append("once")
        hooks.remove(once)

    hooks.add(once)
    hooks.add(lambda: calls.append("always"))
    hooks()
    hooks()
    assert calls == ["once", "always", "always"]


def test_an_exception_reaches_the_caller_and_stops_the_event() -> None:
    calls: list[str] = []
    hooks: Listeners[[]] = Listeners()

    def broken() -> None:
        raise RuntimeError("listener defect")

    hooks.add(broken)
    hooks.add(lambda: calls.append("later"))
    with pytest.raises(RuntimeError, match="listener defect"):
        hooks()
    assert calls == []


def test_take_from_moves_every_listener_after_those_already_there() -> None:
    calls: list[str] = []
    old: Listeners[[str]] = Listeners()
    new: Listeners[[str]] = Listeners()
    shared = old.add(lambda s: calls.append("old:" + s))
    old.add(lambda s: calls.append("old2:" + s))
    new.add(lambda s: calls.append("new:" + s))
    new.add(shared)  # already on both: stays once, at its place in ``new``
    new.take_from(old)
    assert not old and len(new) == 3
    old("x")
    new("y")
    assert calls == ["new:y", "old:y", "old2:y"]
