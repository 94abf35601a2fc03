"""Tap cache: designs keyed by every input and the solver version; shipped defaults."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from conftest import cached_design
from service.config import DifferentiatorConfig
from service.io.tap_cache import TapCache, cache_key, packaged_designs


def test_key_depends_on_every_input() -> None:
    base = cache_key(40, 2e-4, 0.04, 1, "s1")
    others = {
        cache_key(41, 2e-4, 0.04, 1, "s1"),
        cache_key(40, 3e-4, 0.04, 1, "s1"),
        cache_key(40, 2e-4, 0.05, 1, "s1"),
        cache_key(40, 2e-4, 0.04, 2, "s1"),
        cache_key(40, 2e-4, 0.04, 1, "s2"),
    }
    assert base not in others and len(others) == 5
    assert cache_key(40, 0.0002, 0.04, 1, "s1") == base


def test_miss_designs_and_stores_then_hits(tmp_path: Path) -> None:
    cfg = DifferentiatorConfig(length=12, second_difference_bound_mps=0.01)
    cache = TapCache(tmp_path / "cache")
    design, source = cache.get_or_design(cfg)
    assert source == "designed"
    again, source2 = cache.get_or_design(cfg)
    assert source2 == "cache" and again == design
    assert len(list((tmp_path / "cache").glob("ofd-*.json"))) == 1


def test_corrupt_cache_file_is_ignored_and_replaced(tmp_path: Path) -> None:
    cfg = DifferentiatorConfig(length=12, second_difference_bound_mps=0.01)
    cache = TapCache(tmp_path)
    cache.get_or_design(cfg)
    (path,) = tmp_path.glob("ofd-*.json")
    path.write_text("{not json")
    design, source = cache.get_or_design(cfg)
    assert source == "designed" and len(design.taps) == 12
    assert json.loads(path.read_text())["format"] == 1


def test_unwritable_cache_dir_still_designs(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cfg = DifferentiatorConfig(length=12, second_difference_bound_mps=0.01)
    design, source = TapCache(blocker / "sub").get_or_design(cfg)
    assert source == "designed" and len(design.taps) == 12


def test_shipped_default_design_matches_a_fresh_solve() -> None:
    cfg = DifferentiatorConfig()
    shipped = [
        d for d in packaged_designs().values()
        if (d.length, d.d2, d.sigma2, d.delay)
        == (cfg.length, cfg.second_difference_bound_mps, cfg.noise_variance_m2ps2, 1)
    ]
    assert shipped, "service/data/taps.json lacks the default design"
    fresh = cached_design(cfg.length, cfg.second_difference_bound_mps, cfg.noise_variance_m2ps2)
    np.testing.assert_allclose(shipped[0].taps, fresh.taps, atol=1e-6)
