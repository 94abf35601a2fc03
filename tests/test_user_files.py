"""Files the user names are never destroyed by mistake (``service/io/paths.py``, the state
rules of ``service/io/state_file.py``, the daemon's state hold in ``service/daemon/loop.py``).

Three classes of data loss, each reproduced as the attack a user could type; every test here
failed on the code before the fix:

1. a path named on the command line was renamed or replaced: ``replay … --state README.md``
   moved README.md to ``README.md.corrupt-1``, a device node given as ``--state`` was renamed,
   one given as ``--save-state`` or ``design-filter --save`` was replaced by a regular file;
2. an output naming an input truncated it before it was read: ``replay a.log --events a.log``
   left ``a.log`` empty and said "0 frames", exit 0 (also through a symlink or a hard link);
3. the daemon saved factory values over a calibration it could not read.
"""

from __future__ import annotations

import errno
import itertools
import json
import os
import shutil
import stat
from pathlib import Path
from typing import Any

import pytest

from conftest import REPO
from service.cli import build_parser, main
from service.config import BusConfig, Config
from service.daemon.loop import Daemon
from service.daemon.notify import Notifier
from service.errors import ConfigError, OutputError
from service.io import state_file
from service.io.config_file import load_config
from service.io.input_file import InputFileError
from service.io.paths import OutputKind, PathGuard
from service.io.state_file import LoadStatus, StateRefused, load_state, write_state

DRIVE = REPO / "examples" / "two_surfaces.log"
SAMPLES = REPO / "examples" / "two_surfaces.csv"
CONFIG = REPO / "config.yaml"
README = REPO / "README.md"


def _cli(capsys: pytest.CaptureFixture[str], *args: str | Path) -> tuple[int, list[str]]:
    """``roadfriction ARGS`` in-process: (exit code, stderr lines)."""
    rc = main([str(a) for a in args])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, err.strip().splitlines()


def _replay(capsys: pytest.CaptureFixture[str], *args: str | Path) -> tuple[int, list[str]]:
    return _cli(capsys, "replay", *args, "--config", CONFIG, "--no-progress")


def _one_line(err: list[str], *names: str | Path) -> str:
    """The single ``roadfriction: …`` line, naming every one of ``names``."""
    assert len(err) == 1, err
    assert err[0].startswith("roadfriction: "), err
    for name in names:
        assert str(name) in err[0], (name, err)
    return err[0]


def _snapshot(directory: Path) -> dict[str, tuple[int, bytes | None]]:
    """Every name in ``directory``: its file type and, for regular files, its bytes."""
    out: dict[str, tuple[int, bytes | None]] = {}
    for p in sorted(directory.iterdir()):
        st = p.lstat()
        out[p.name] = (stat.S_IFMT(st.st_mode), p.read_bytes() if p.is_file() else None)
    return out


@pytest.fixture
def device(tmp_path: Path) -> Path:
    """A character device node like /dev/null (1,3), in the test's directory: what a user
    means by ``--state /dev/null``, without risking the real one."""
    path = tmp_path / "null-device"
    try:
        os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except (PermissionError, OSError) as exc:
        pytest.skip(f"cannot create a device node here ({exc.strerror})")
    return path


def _is_device(path: Path) -> bool:
    return stat.S_ISCHR(path.lstat().st_mode)


# -- 1. a path the user names is renamed or replaced -----------------------------------------


def test_offline_load_never_sets_a_file_aside(tmp_path: Path) -> None:
    path = tmp_path / "README.md"
    shutil.copy(README, path)
    result = load_state(path)
    assert result.status is LoadStatus.INVALID and result.quarantined is None
    assert result.warning is not None and "left untouched" in result.warning
    assert path.read_bytes() == README.read_bytes()
    assert sorted(os.listdir(tmp_path)) == ["README.md"]


@pytest.mark.parametrize("set_aside", [False, True], ids=["offline", "daemon"])
def test_load_never_renames_a_device(device: Path, set_aside: bool) -> None:
    result = load_state(device, set_aside=set_aside)
    assert result.status is LoadStatus.NOT_REGULAR and result.payload is None
    assert result.warning is not None and "character device" in result.warning
    assert _is_device(device) and sorted(os.listdir(device.parent)) == [device.name]


@pytest.mark.parametrize("replace_any", [False, True])
def test_write_state_never_replaces_a_device(device: Path, replace_any: bool) -> None:
    with pytest.raises(StateRefused, match="character device, not a regular file") as info:
        write_state(device, {"k": 1}, replace_any=replace_any)
    assert str(device) in str(info.value) and info.value.exit_code == 73
    assert _is_device(device)
    assert sorted(os.listdir(device.parent)) == [device.name]  # no temporary file left


def test_write_state_refuses_a_file_that_is_not_state(tmp_path: Path) -> None:
    path = tmp_path / "README.md"
    shutil.copy(README, path)
    with pytest.raises(StateRefused, match="not a calibration state document"):
        write_state(path, {"k": 1})
    assert path.read_bytes() == README.read_bytes()
    write_state(path, {"k": 1}, replace_any=True)  # the operator's word
    assert load_state(path).payload == {"k": 1}


@pytest.mark.parametrize("existing", [b"", b"\n", b'{"kind": "roadfriction-calibration"}'],
                         ids=["empty", "blank", "damaged-state"])
def test_write_state_replaces_empty_files_and_its_own_documents(tmp_path: Path,
                                                                existing: bytes) -> None:
    path = tmp_path / "state.json"
    path.write_bytes(existing)
    write_state(path, {"k": 2})
    assert load_state(path).payload == {"k": 2}


def test_write_state_refuses_a_file_it_cannot_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "state.json"
    write_state(path, {"k": "old"})
    before = path.read_bytes()
    _unreadable(monkeypatch, path, errno.EIO)
    with pytest.raises(StateRefused, match="Input/output error") as info:
        write_state(path, {"k": "new"})
    assert info.value.reason == "unreadable: EIO"
    monkeypatch.undo()
    assert path.read_bytes() == before


def test_replay_state_that_is_not_a_calibration_is_an_error_and_untouched(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    state = tmp_path / "README.md"
    shutil.copy(README, state)
    before = _snapshot(tmp_path)
    rc, err = _replay(capsys, DRIVE, "--state", state)
    assert rc == 65
    assert "invalid calibration state" in _one_line(err, state)
    assert _snapshot(tmp_path) == before  # no README.md.corrupt-1


def test_estimate_state_that_is_not_a_calibration_is_an_error_and_untouched(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    state = tmp_path / "cfgcopy.yaml"
    shutil.copy(CONFIG, state)
    before = _snapshot(tmp_path)
    for extra in ([], ["--save-state"]):
        rc, err = _cli(capsys, "estimate", SAMPLES, "--state", state, *extra)
        assert rc == 65
        assert "invalid calibration state" in _one_line(err, state)
        assert _snapshot(tmp_path) == before


def test_replay_and_estimate_read_a_missing_or_valid_state_as_before(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    state = tmp_path / "cal.json"
    rc, err = _replay(capsys, DRIVE, "--state", state)
    assert rc == 65 and "no such calibration state file" in _one_line(err, state)
    rc, _ = _cli(capsys, "estimate", SAMPLES, "--state", state, "--save-state")
    assert rc == 0 and load_state(state).status is LoadStatus.LOADED
    rc, _ = _replay(capsys, DRIVE, "--state", state, "--save-state", state)  # in place
    assert rc == 0 and load_state(state).status is LoadStatus.LOADED


@pytest.mark.parametrize("command", ["replay", "estimate"])
def test_device_as_state_is_neither_renamed_nor_read(
    device: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    if command == "replay":
        rc, err = _replay(capsys, DRIVE, "--state", device)
    else:
        rc, err = _cli(capsys, "estimate", SAMPLES, "--state", device)
    assert rc == 65 and "not a regular file" in _one_line(err, device)
    assert _is_device(device) and sorted(os.listdir(device.parent)) == [device.name]


@pytest.mark.parametrize("command", ["replay", "estimate", "design-filter"])
def test_device_as_a_saved_file_is_not_replaced(
    device: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    if command == "replay":
        rc, err = _replay(capsys, DRIVE, "--save-state", device)
    elif command == "estimate":
        rc, err = _cli(capsys, "estimate", SAMPLES, "--factory", "--state", device,
                       "--save-state")
    else:
        rc, err = _cli(capsys, "design-filter", "-m", "10", "--d2", "0.001", "--sigma2",
                       "0.01", "--json", "--save", device)
    assert rc == 73 and "not a regular file" in _one_line(err, device)
    assert _is_device(device) and sorted(os.listdir(device.parent)) == [device.name]


def test_replay_save_state_over_a_file_that_is_not_state_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "README.md"
    shutil.copy(README, target)
    rc, err = _replay(capsys, DRIVE, "--save-state", target)
    assert rc == 73 and "not a calibration state document" in _one_line(err, target)
    assert target.read_bytes() == README.read_bytes()
    rc, err = _cli(capsys, "estimate", SAMPLES, "--factory", "--state", target, "--save-state")
    assert rc == 73 and target.read_bytes() == README.read_bytes()


def test_streams_to_character_devices_still_work(capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _replay(capsys, DRIVE, "--events", os.devnull, "--csv", os.devnull)
    assert rc == 0, err


# -- 2. an output that names an input --------------------------------------------------------


def _link(tmp_path: Path, target: Path, how: str) -> Path:
    """``target`` itself, a symbolic link to it or a hard link to it."""
    if how == "same":
        return target
    link = tmp_path / f"{how}-link{target.suffix}"
    if how == "symlink":
        link.symlink_to(target)
    else:
        os.link(target, link)
    return link


@pytest.mark.parametrize("how", ["same", "symlink", "hardlink"])
@pytest.mark.parametrize("option", ["--events", "--csv", "--output-log", "--save-state"])
def test_replay_output_that_is_an_input_log_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], option: str, how: str
) -> None:
    log = tmp_path / "a.log"
    shutil.copy(DRIVE, log)
    out = _link(tmp_path, log, how)
    rc, err = _replay(capsys, log, option, out)
    assert rc == 73
    line = _one_line(err, out, log)
    assert "same file" in line
    assert log.read_bytes() == DRIVE.read_bytes()


@pytest.mark.parametrize("option", ["--events", "--csv", "--output-log"])
def test_replay_output_that_is_the_config_or_state_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], option: str
) -> None:
    cfg = tmp_path / "config.yaml"
    shutil.copy(CONFIG, cfg)
    target = cfg if option != "--output-log" else _link(tmp_path, cfg, "hardlink")
    rc, err = _cli(capsys, "replay", DRIVE, "--config", cfg, "--no-progress", option, target)
    assert rc == 73 and "configuration" in _one_line(err, target)
    assert cfg.read_bytes() == CONFIG.read_bytes()
    state = tmp_path / "cal.json"
    write_state(state, load_state_payload())
    before = state.read_bytes()
    rc, err = _replay(capsys, DRIVE, "--state", state, option, state)
    assert rc == 73 and "--state" in _one_line(err, state)
    assert state.read_bytes() == before


def load_state_payload() -> dict[str, Any]:
    """A valid calibration payload (the factory calibration of ``config.yaml``)."""
    from service.startup import build_estimator

    return build_estimator(load_config(CONFIG), CONFIG, use_state=False
                           ).estimator.calibration_payload()


def test_replay_output_that_is_the_dbc_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dbc = tmp_path / "vehicle.dbc"
    shutil.copy(REPO / "dbc" / "roadfriction.dbc", dbc)
    cfg = tmp_path / "config.yaml"
    cfg.write_text("can:\n  dbc: vehicle.dbc\n")
    rc, err = _cli(capsys, "replay", DRIVE, "--config", cfg, "--no-progress", "--csv", dbc)
    assert rc == 73 and "DBC" in _one_line(err, dbc)
    assert dbc.read_bytes() == (REPO / "dbc" / "roadfriction.dbc").read_bytes()


def test_two_outputs_that_are_the_same_file_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.txt"
    rc, err = _replay(capsys, DRIVE, "--events", out, "--csv", out)
    assert rc == 73 and "output --events" in _one_line(err, out)
    rc, err = _cli(capsys, "simulate", "--scenario", "thesis", "--maneuvers", "1",
                   "--out", tmp_path / "d.log", "--truth", tmp_path / "d.log", "--no-progress")
    assert rc == 73 and "same file" in _one_line(err, tmp_path / "d.log")
    rc, err = _cli(capsys, "design-filter", "-m", "10", "--d2", "0.001", "--sigma2", "0.01",
                   "--json", "--save", tmp_path / "t.json", "--plot", tmp_path / "t.json")
    assert rc == 73 and "same file" in _one_line(err, tmp_path / "t.json")
    assert not out.exists() and not (tmp_path / "d.log").exists()


def test_estimate_save_state_over_the_samples_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    samples = tmp_path / "s.csv"
    shutil.copy(SAMPLES, samples)
    rc, err = _cli(capsys, "estimate", samples, "--factory", "--state",
                   _link(tmp_path, samples, "symlink"), "--save-state")
    assert rc == 73 and "samples" in _one_line(err, samples)
    assert samples.read_bytes() == SAMPLES.read_bytes()


def test_report_figure_over_an_input_is_refused_but_a_log_in_the_directory_is_fine(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("matplotlib")
    report = tmp_path / "report"
    report.mkdir()
    log = report / "drive.log"
    shutil.copy(DRIVE, log)
    os.link(log, report / "index.md")
    rc, err = _replay(capsys, log, "--report", report)
    assert rc == 73 and "same file" in _one_line(err, report / "index.md", log)
    assert log.read_bytes() == DRIVE.read_bytes()
    (report / "index.md").unlink()
    rc, err = _replay(capsys, log, "--report", report)
    assert rc == 0, err
    assert log.read_bytes() == DRIVE.read_bytes() and (report / "index.md").is_file()


def test_path_guard_rules() -> None:
    guard = PathGuard()
    guard.input(DRIVE, "input log")
    guard.input(None, "--state")
    guard.input(REPO / "no-such-file", "--state")  # a missing input clashes with nothing
    guard.output(REPO / "no-such-output", "--events")
    with pytest.raises(OutputError, match="same file as the input log"):
        guard.output(DRIVE, "--csv", OutputKind.REPLACE)
    guard.output(Path(os.devnull), "--csv")
    guard.output(Path(os.devnull), "--output-log")  # /dev/null twice is fine
    with pytest.raises(OutputError, match="not a regular file"):
        guard.output(Path(os.devnull), "--save-state", OutputKind.REPLACE)


# -- 3. the daemon and a calibration it could not read ----------------------------------------

_channels = itertools.count()


def _daemon_config(tmp: Path, state_path: Path) -> Config:
    """``config.yaml`` on python-can's virtual bus, state and tap cache in ``tmp``."""
    base = load_config(CONFIG)
    channel = f"rf-user-files-{os.getpid()}-{next(_channels)}"
    return base.model_copy(update={
        "can": base.can.model_copy(update={"bus": BusConfig(interface="virtual",
                                                            channel=channel)}),
        "files": base.files.model_copy(update={"state_file": str(state_path),
                                               "tap_cache_dir": str(tmp / "cache")}),
    })


def _daemon(tmp: Path, state: Path, **kwargs: Any) -> Daemon:
    return Daemon(CONFIG, config=_daemon_config(tmp, state), state_path=state,
                  notifier=Notifier({}), **kwargs)


def _stored_calibration(path: Path) -> dict[str, Any]:
    """Write a learnt calibration (ten proving maneuvers of a k = 25 tyre, not the factory
    k* 30) to ``path`` and return its payload."""
    from service.startup import build_estimator

    mus = [-0.05 - 0.6 * i / 19 for i in range(20)]
    maneuvers = [[[mu, mu / 25.0 + 1e-5 * j] for mu in mus] for j in range(10)]
    # Format 1 (per-wheel point buffers), migrated on restore.
    raw = {"fl": {"k_star": 30.0, "source": "factory", "delta": None, "maneuvers": maneuvers}}
    estimator = build_estimator(load_config(CONFIG), CONFIG, use_state=False).estimator
    (warning,) = estimator.restore_calibration(raw)
    assert "migrated from format 1" in warning
    payload = estimator.calibration_payload()
    assert payload != load_state_payload()
    write_state(path, payload)
    return payload


def _unreadable(monkeypatch: pytest.MonkeyPatch, path: Path, code: int,
                times: int | None = None) -> list[int]:
    """Reading ``path`` fails with ``code`` (root reads through chmod 000, so the error is
    injected where the state module reads); ``times`` failures, then reads work again."""
    real = state_file.read_input
    calls = [0]

    def read_input(name: Path | str, *args: Any, **kwargs: Any) -> bytes:
        if Path(name) == path and (times is None or calls[0] < times):
            calls[0] += 1
            raise InputFileError.from_os_error(name, OSError(code, os.strerror(code), str(name)))
        return real(name, *args, **kwargs)

    monkeypatch.setattr(state_file, "read_input", read_input)
    return calls


@pytest.mark.parametrize("code", [errno.EACCES, errno.EIO], ids=["EACCES", "EIO"])
def test_daemon_does_not_save_over_a_calibration_it_could_not_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
    code: int,
) -> None:
    """Regression: the loader left the unreadable file in place, then the forced save at stop
    replaced it with the factory calibration."""
    state = tmp_path / "calibration.json"
    _stored_calibration(state)
    before = state.read_bytes()
    _unreadable(monkeypatch, state, code)
    daemon = _daemon(tmp_path, state)
    name = errno.errorcode[code]
    assert f"state NOT SAVED (unreadable: {name})" in daemon._status_text()
    assert daemon.run(max_seconds=0.2) == 0  # the forced save at stop
    daemon._state_dirty = True
    daemon._save_state()  # a periodic save is held back too
    monkeypatch.undo()
    assert state.read_bytes() == before
    assert daemon.stats.state_saves == 0
    assert daemon.stats.state_save_error == f"unreadable: {name}"
    held = [r.getMessage() for r in caplog.records if "until it can be read" in r.getMessage()]
    assert len(held) == 1 and str(state) in held[0]  # once, not once per attempt
    # Nothing else: no temp file, and no tap cache either (the shipped taps are used).
    assert sorted(os.listdir(tmp_path)) == ["calibration.json"]


def test_daemon_restores_the_calibration_once_it_reads_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    state = tmp_path / "calibration.json"
    stored = _stored_calibration(state)
    before = state.read_bytes()
    _unreadable(monkeypatch, state, errno.EIO, times=1)  # only start-up's read fails
    daemon = _daemon(tmp_path, state)
    assert not daemon.pipeline.startup.state_restored
    assert daemon.run(max_seconds=0.2) == 0
    monkeypatch.undo()
    assert state.read_bytes() == before  # not overwritten ...
    payload = daemon.pipeline.processor.estimator.calibration_payload()
    assert json.loads(json.dumps(payload)) == stored  # ... and in use again
    assert daemon.stats.state_save_error is None
    assert "NOT SAVED" not in daemon._status_text()


def test_reset_state_lets_the_daemon_replace_an_unreadable_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    state = tmp_path / "calibration.json"
    _stored_calibration(state)
    before = state.read_bytes()
    _unreadable(monkeypatch, state, errno.EIO)  # for good: the operator gives up on it
    daemon = _daemon(tmp_path, state, reset_state=True)
    assert daemon.run(max_seconds=0.2) == 0
    monkeypatch.undo()
    assert daemon.stats.state_saves == 1 and state.read_bytes() != before
    assert load_state(state).payload == daemon.pipeline.processor.estimator.calibration_payload()
    args = build_parser().parse_args(["run", "--reset-state"])
    assert args.reset_state is True


def test_daemon_state_under_a_file_is_unreadable_not_fatal(tmp_path: Path) -> None:
    parent = tmp_path / "not-a-directory"
    parent.write_text("x")
    daemon = _daemon(tmp_path, parent / "calibration.json")
    assert "state NOT SAVED (unreadable: ENOTDIR)" in daemon._status_text()
    assert daemon.run(max_seconds=0.1) == 0
    assert parent.read_text() == "x"


def test_daemon_device_as_state_is_neither_renamed_nor_replaced(device: Path) -> None:
    daemon = _daemon(device.parent, device, reset_state=True)
    assert daemon.run(max_seconds=0.1) == 0
    assert daemon.stats.state_save_error == "not a regular file"
    assert _is_device(device) and os.listdir(device.parent) == [device.name]  # no tap cache


def test_daemon_still_sets_its_own_corrupt_state_aside(tmp_path: Path) -> None:
    state = tmp_path / "calibration.json"
    state.write_bytes(b"garbage")
    daemon = _daemon(tmp_path, state)
    assert (tmp_path / "calibration.json.corrupt-1").read_bytes() == b"garbage"
    assert daemon.run(max_seconds=0.1) == 0
    assert load_state(state).status is LoadStatus.LOADED


@pytest.mark.parametrize("which", ["config", "dbc"])
def test_daemon_state_file_that_is_an_input_is_a_config_error(tmp_path: Path,
                                                              which: str) -> None:
    """Regression: ``files.state_file`` naming the configuration (or the DBC) moved it aside
    as ``*.corrupt-1`` at start-up."""
    cfg = tmp_path / "config.yaml"
    dbc = tmp_path / "vehicle.dbc"
    shutil.copy(REPO / "dbc" / "roadfriction.dbc", dbc)
    cfg.write_text("can:\n  dbc: vehicle.dbc\n")
    state = cfg if which == "config" else dbc
    before = _snapshot(tmp_path)
    config = load_config(cfg)
    config = config.model_copy(update={
        "can": config.can.model_copy(update={"bus": BusConfig(interface="virtual",
                                                              channel="rf-user-files-x")}),
        "files": config.files.model_copy(update={"tap_cache_dir": str(tmp_path / "cache")})})
    with pytest.raises(ConfigError, match="same file as the"):
        Daemon(cfg, config=config, state_path=state, notifier=Notifier({}))
    after = _snapshot(tmp_path)
    after.pop("cache", None)
    assert after == before

