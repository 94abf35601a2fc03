"""The pure estimator core: no I/O, no clock; time comes from sample timestamps."""

from __future__ import annotations


def core_build() -> str:
    """How the per-sample core runs: ``"compiled"`` (a ``ROADFRICTION_COMPILE=1`` build, the
    modules of ``setup.py``'s list as mypyc C extensions) or ``"pure Python"``."""
    from service.core import estimator

    return "pure Python" if estimator.__file__.endswith(".py") else "compiled"
