"""The real RAV4 minute (``../shared/data/comma2k19-rav4``), read independently of python-can;
tests that need it skip cleanly when it is absent."""

from __future__ import annotations

import gzip
from functools import cache

import pytest

from conftest import SHARED_DATA

RAV4 = SHARED_DATA / "comma2k19-rav4"
TOYOTA_DBC = RAV4 / "toyota_nodsu_pt_generated.dbc"
TOYOTA_LOG = RAV4 / "bus0.log.gz"


def need_rav4() -> None:
    if not (TOYOTA_DBC.is_file() and TOYOTA_LOG.is_file()):
        pytest.skip(f"real vehicle data not available at {RAV4}")


@cache
def toyota_frames() -> tuple[tuple[float, int, bytes], ...]:
    """(t, id, data) of every frame of the real log, parsed here from the candump -L text
    (independently of python-can)."""
    out = []
    with gzip.open(TOYOTA_LOG, "rt", encoding="ascii") as fh:
        for line in fh:
            parts = line.split()
            ident, _, payload = parts[2].partition("#")
            out.append((float(parts[0].strip("()")), int(ident, 16), bytes.fromhex(payload)))
    return tuple(out)
