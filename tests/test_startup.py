"""``service/startup.py``: the one start-up path of every front end. Where the taps come from,
the calibration restored from a state file (and what an offline command does with a bad one),
the state file refused when it is one of the inputs, and ``check_pipeline`` agreeing with
``build_pipeline``.

The daemon's handling of unreadable state files is tested in ``tests/test_user_files.py``,
the whole-file comparison of check-config and the daemon in ``tests/test_config_attacks.py``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from conftest import REPO
from service.config import Config
from service.errors import ConfigError, InputDataError
from service.io.config_file import load_config
from service.io.state_file import write_state
from service.startup import build_estimator, build_pipeline, check_pipeline

CONFIG = REPO / "config.yaml"


@pytest.fixture
def config() -> Config:
    return load_config(CONFIG)


def test_the_shipped_taps_are_used_without_writing_a_cache(config: Config, tmp_path: Path
                                                           ) -> None:
    cache = tmp_path / "cache"
    assert check_pipeline(config, CONFIG, tap_cache_dir=cache).taps_source == "package"
    first = build_estimator(config, CONFIG, use_state=False, tap_cache_dir=cache)
    second = build_estimator(config, CONFIG, use_state=False, tap_cache_dir=cache)
    assert first.taps_source == second.taps_source == "package"
    assert second.design.taps == first.design.taps
    assert not cache.exists() or not any(cache.iterdir())


def test_other_taps_are_designed_once_then_cached(config: Config, tmp_path: Path) -> None:
    data = config.model_dump()
    data["estimator"]["differentiator"]["length"] = 24  # no shipped design has it
    other = Config.model_validate(data)
    cache = tmp_path / "cache"
    assert check_pipeline(other, CONFIG, tap_cache_dir=cache).taps_source == "none"
    first = build_estimator(other, CONFIG, use_state=False, tap_cache_dir=cache)
    assert first.taps_source == "designed" and len(first.design.taps) == 24
    second = build_estimator(other, CONFIG, use_state=False, tap_cache_dir=cache)
    assert second.taps_source == "cache" and second.design.taps == first.design.taps
    assert check_pipeline(other, CONFIG, tap_cache_dir=cache).taps_source == "cache"


def test_a_saved_calibration_is_restored(config: Config, tmp_path: Path) -> None:
    first = build_estimator(config, CONFIG, use_state=False, tap_cache_dir=tmp_path / "c")
    payload = first.estimator.calibration_payload()
    state = tmp_path / "state.json"
    write_state(state, payload)
    again = build_estimator(config, CONFIG, state_path=state, tap_cache_dir=tmp_path / "c")
    assert again.state_restored and again.state_path == state
    assert again.estimator.calibration_payload() == payload
    missing = build_estimator(config, CONFIG, state_path=tmp_path / "none.json",
                              tap_cache_dir=tmp_path / "c")
    assert not missing.state_restored  # a first start: factory values, no warning
    assert missing.warnings == ()


def test_an_offline_command_refuses_a_bad_state_file_and_leaves_it(
    config: Config, tmp_path: Path
) -> None:
    state = tmp_path / "state.json"
    state.write_text("{not json")
    with pytest.raises(InputDataError, match="left untouched"):
        build_estimator(config, CONFIG, state_path=state, tap_cache_dir=tmp_path / "c")
    assert state.read_text() == "{not json"


def test_the_daemons_state_file_may_not_be_an_input(config: Config, tmp_path: Path) -> None:
    cfg = tmp_path / "config.yaml"
    shutil.copy(CONFIG, cfg)
    for build in (
        lambda: build_pipeline(config, cfg, state_path=cfg, own_state=True,
                               tap_cache_dir=tmp_path / "c"),
        lambda: check_pipeline(config, cfg, state_path=cfg, tap_cache_dir=tmp_path / "c"),
    ):
        with pytest.raises(ConfigError, match="same file as the configuration"):
            build()
    assert cfg.read_bytes() == CONFIG.read_bytes()


def test_check_pipeline_resolves_what_build_pipeline_runs(config: Config, tmp_path: Path
                                                          ) -> None:
    pipe = build_pipeline(config, CONFIG, use_state=False, tap_cache_dir=tmp_path / "c")
    check = check_pipeline(config, CONFIG, tap_cache_dir=tmp_path / "c")
    assert check.mapping == pipe.mapping
    assert check.output.frame_id == pipe.output.frame_id
    assert pipe.processor.mapped_ids == frozenset(pipe.mapping.messages)
