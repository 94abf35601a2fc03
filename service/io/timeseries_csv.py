"""The per-sample series of ``replay --series`` (formerly ``--csv``): one row per uniform-grid
estimator sample. It is the estimator's *output*; ``estimate`` reads wheel-speed samples, its
*input* (:mod:`service.io.sample_csv`), and names this file for what it is when given one.

Columns: ``t_s`` (the sample's instant n − L, L the differentiator's lag; log time base),
``v_mps``, ``a_mps2`` (OFD estimate; braking is negative), ``force_n`` (total road force,
eq. 5.2), then per braked wheel ``slip_<w>``, ``mu_<w>`` (both negative when braking) and
``k_<w>`` (running fit of the maneuver in progress; empty outside one), then ``v_sigma_mps``
(the ground-speed observer's uncertainty; empty without an observer) and per braked wheel
``wheel_<w>_mps`` (its circumferential speed at ``t_s``). Empty cells mean "not available".
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from typing import IO

from service.core.estimator import SampleTrace

SERIES_COLUMNS = ("t_s", "v_mps", "a_mps2", "force_n")
"""The first columns of the series (then per braked wheel ``slip_<w>``, ``mu_<w>``, ``k_<w>``)."""


def _cell(x: float | None) -> str:
    return "" if x is None else f"{x:.7g}"


class TimeseriesWriter:
    """Streams :class:`SampleTrace` rows to a CSV file."""

    def __init__(self, stream: IO[str], braked_wheels: Sequence[str]) -> None:
        self._stream = stream
        self._csv = csv.writer(stream, lineterminator="\n")
        header = list(SERIES_COLUMNS)
        for w in braked_wheels:
            header += [f"slip_{w}", f"mu_{w}", f"k_{w}"]
        header.append("v_sigma_mps")
        header += [f"wheel_{w}_mps" for w in braked_wheels]
        self._csv.writerow(header)
        self.rows = 0

    def write(self, s: SampleTrace) -> None:
        """Append one sample."""
        row = [f"{s.t_s:.6f}", _cell(s.velocity_mps), _cell(s.accel_mps2), _cell(s.force_n)]
        for slip, mu, k in zip(s.slip, s.mu, s.k, strict=True):
            row += [_cell(slip), _cell(mu), _cell(k)]
        row.append(_cell(s.velocity_sigma_mps))
        row += [_cell(w) for w in s.wheel_mps]
        self._csv.writerow(row)
        self.rows += 1

    def close(self) -> None:
        """Flush and close the file."""
        self._stream.close()
