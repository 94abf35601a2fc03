"""A feature whose optional packages are missing says which, and how to install them, before it
does anything (``service/extras.py``, used by every fleet command and the ``mqtt:`` section)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from service.cli import main
from service.errors import ConfigError, UsageError
from service.extras import missing_extra, require_extra


def test_an_installed_package_needs_nothing() -> None:
    assert missing_extra("map", "json", "pathlib.Path") is None
    require_extra("map", "json")


def test_a_missing_package_is_named_with_the_install_command(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # what `import pyarrow` then refuses
    assert missing_extra("collect", "json", "pyarrow.parquet") == (
        "collect needs the fleet extra (pyarrow not installed): pip install 'roadfriction[fleet]'")
    with pytest.raises(UsageError, match=r"^--manifest needs the fleet extra \(pyarrow not"):
        require_extra("--manifest", "pyarrow")


def test_map_without_h3_exits_2_with_one_line(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "h3", None)
    events = tmp_path / "events.jsonl"
    events.write_text("")
    assert main(["map", str(events), "--out", str(tmp_path / "map")]) == 2
    err = capsys.readouterr().err
    assert "map needs the fleet extra (h3 not installed): pip install 'roadfriction[fleet]'" in err
    assert "Traceback" not in err and not (tmp_path / "map").exists()


def test_an_mqtt_section_without_paho_is_a_located_config_error(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from service.io.config_file import load_config
    from service.startup import check_mqtt

    cfg = tmp_path / "c.yaml"
    cfg.write_text("mqtt:\n  broker: localhost\n  vehicle: car1\n")
    config = load_config(cfg)
    monkeypatch.setitem(sys.modules, "paho", None)
    with pytest.raises(ConfigError, match=r"c\.yaml: mqtt needs the fleet extra \(paho not"):
        check_mqtt(config, cfg)
