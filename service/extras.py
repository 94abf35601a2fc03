"""The optional extras (``pyproject.toml``'s ``[project.optional-dependencies]``): whether a
feature's packages are installed, and the one message that says how to get them."""

from __future__ import annotations

import importlib.util
import sys

from service.errors import UsageError


def _absent(module: str) -> bool:
    """``module``'s top-level package cannot be imported (``None`` in ``sys.modules`` counts as
    absent, as ``import`` itself treats it)."""
    top = module.partition(".")[0]
    if top in sys.modules:
        return sys.modules[top] is None
    return importlib.util.find_spec(top) is None


def missing_extra(feature: str, *modules: str, extra: str = "fleet") -> str | None:
    """``None`` when every one of ``modules`` is installed, else the message: ``feature``
    (what the user asked for) needs ``extra``, naming the missing packages and the install
    command."""
    absent = [m.partition(".")[0] for m in modules if _absent(m)]
    if not absent:
        return None
    return (f"{feature} needs the {extra} extra ({', '.join(absent)} not installed): "
            f"pip install 'roadfriction[{extra}]'")


def require_extra(feature: str, *modules: str, extra: str = "fleet") -> None:
    """Raise :class:`~service.errors.UsageError` (exit 2) with :func:`missing_extra`'s
    message when a package is missing."""
    message = missing_extra(feature, *modules, extra=extra)
    if message is not None:
        raise UsageError(message)
