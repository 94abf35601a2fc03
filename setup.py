"""Build hook: the per-sample core compiled with mypyc when ``ROADFRICTION_COMPILE=1``.

The metadata is in ``pyproject.toml``; this file only adds the optional C extensions. Without
the variable (the default, and always for an editable install) the package is pure Python.
With it, the modules of :data:`COMPILED_MODULES` are compiled by mypyc from the same source
(their type hints become C types; every operation and its order stay as written, so the
results are the same bits: ``tests/test_compiled_core.py``), which needs a C compiler and the
Python headers on the build machine (Debian: ``gcc python3-dev``)::

    ROADFRICTION_COMPILE=1 pip install /path/to/checkout

``docs/results/speed.md`` has what it buys. An installed build says which it is:
``roadfriction check-config`` prints ``core: compiled`` or ``core: pure Python``.
"""

from __future__ import annotations

import os
import sys

from setuptools import setup

# The per-sample path, from a wheel sample to the published state (docs/results/speed.md,
# "Where the time goes"). Each is plain typed Python; none is monkeypatched or subclassed
# outside this list (mypyc classes cannot be).
COMPILED_MODULES = [
    "service/core/estimator.py",
    "service/core/fir.py",
    "service/core/fusion.py",
    "service/core/ground_speed.py",
    "service/core/maneuver.py",
    "service/core/normal_force.py",
    "service/core/road_force.py",
    "service/core/rls.py",
    "service/core/slip.py",
    "service/core/traction.py",
    # The frame path around it: decoder, processor, encoder.
    "service/can/checksums.py",
    "service/can/counters.py",
    "service/can/decoder.py",
    "service/can/encoder.py",
    "service/can/signals.py",
    "service/processor.py",
]


def _ext_modules() -> list[object]:
    flag = os.environ.get("ROADFRICTION_COMPILE", "").strip().lower()
    if flag in ("", "0", "false", "no"):
        return []
    if flag not in ("1", "true", "yes"):
        raise SystemExit(f"ROADFRICTION_COMPILE={flag!r}: expected 1 (compile) or 0 (pure Python)")
    if "editable_wheel" in sys.argv:  # pip install -e: setuptools' PEP 660 command
        raise SystemExit("ROADFRICTION_COMPILE=1 is for a regular install: an editable one would "
                         "put the compiled modules beside the sources, where they shadow every "
                         "later edit of them")
    try:
        from mypyc.build import mypycify
    except ImportError as exc:  # pragma: no cover - the build requirements include mypy
        raise SystemExit(f"ROADFRICTION_COMPILE=1 needs mypy (mypyc) at build time: {exc}") from exc
    # The build environment holds mypy and setuptools only: the project's own mypy settings
    # (pydantic's plugin, strict) are for the checked tree, not for this compile; the imported
    # libraries (numpy, pydantic, cantools) are typed Any here, as mypyc treats non-native types
    # anyway, and modules outside the list are read for their types only.
    options = [f"--config-file={os.devnull}", "--ignore-missing-imports", "--python-version=3.11",
               "--follow-imports=silent"]
    return list(mypycify([*options, *COMPILED_MODULES], opt_level="3"))


setup(ext_modules=_ext_modules())
