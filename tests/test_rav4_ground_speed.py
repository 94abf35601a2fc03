"""The ground-speed observer on the real RAV4 minute against its GNSS
(``benchmarks/rav4_ground_speed.py``, the figures of ``docs/results/ground_speed.md``)."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
from benchmark_module import load_benchmark

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "comma2k19-rav4"

pytestmark = pytest.mark.skipif(not (DATA / "gnss_ublox.csv").exists(),
                                reason=f"the RAV4 minute is not at {DATA}")


def _load() -> ModuleType:
    return load_benchmark("rav4_ground_speed")


@pytest.fixture(scope="module")
def comparison() -> Any:
    return _load().compare(DATA)


def test_observer_follows_gnss_during_the_brakes(comparison: Any) -> None:
    c = comparison
    assert len(c.brakes) == 2
    assert 0.05 <= c.latency_s <= 0.25  # a receiver's latency
    assert 1.0 < c.scale < 1.02  # the tyre's true radius
    # The target: RMS ≤ 0.15 m/s during the brakes (tyre scale removed).
    assert c.rms_scaled["brakes"] <= 0.15
    assert c.rms_scaled["outside"] <= 0.12
    # GNSS's own white noise is a few cm/s: the comparison can resolve the target.
    assert c.gnss_noise_mps < 0.1


def test_the_minute_still_never_calls_the_road_slippery(comparison: Any) -> None:
    verdicts = comparison.verdicts
    assert not {"reduced", "low"} & set(verdicts)


def test_page_and_figure_are_written(tmp_path: Path, comparison: Any) -> None:
    module = _load()
    module.figure(comparison, tmp_path / "f.png")
    text = module.page(comparison, "f.png")
    assert (tmp_path / "f.png").stat().st_size > 10_000
    assert "during brakes" in text and "GNSS latency" in text
