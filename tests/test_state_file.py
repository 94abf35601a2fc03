"""Tests of the calibration state file adapter (service.io.state_file)."""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import random
import signal
import stat
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from service.core.calibration import CalibrationBuffer
from service.errors import StateError
from service.io import state_file
from service.io.input_file import InputFileError
from service.io.state_file import LoadResult, LoadStatus, load_state, write_state

REPO_ROOT = Path(__file__).resolve().parents[1]

PAYLOAD: dict[str, Any] = {
    "fl": {"k_star": 31.25, "source": "adaptive", "delta": -0.0012, "maneuvers": [[[-0.5, -0.02]]]},
    "note": "µ ≥ 0.6 — ünïcode",
    "n": 3,
    "flag": True,
    "nothing": None,
}


def _canonical(payload: Any) -> bytes:
    return json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()


def _document(payload: Any, **overrides: Any) -> bytes:
    doc: dict[str, Any] = {
        "schema_version": 1,
        "kind": "roadfriction-calibration",
        "payload": payload,
        "sha256": hashlib.sha256(_canonical(payload)).hexdigest(),
    }
    doc.update(overrides)
    return json.dumps(doc).encode()


def _names(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


# -- writing -------------------------------------------------------------------------------------


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    write_state(path, PAYLOAD)
    assert load_state(path) == LoadResult(PAYLOAD, None, None)


def test_file_format(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    write_state(path, PAYLOAD)
    doc = json.loads(path.read_bytes())
    assert doc == {
        "schema_version": 1,
        "kind": "roadfriction-calibration",
        "payload": PAYLOAD,
        "sha256": hashlib.sha256(_canonical(PAYLOAD)).hexdigest(),
    }


def test_overwrite_replaces_previous_version(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    write_state(path, {"v": 1})
    write_state(path, {"v": 2})
    assert load_state(path).payload == {"v": 2}
    assert _names(tmp_path) == ["state.json"]


def test_mode_is_private(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    write_state(path, {"old": 1})
    path.chmod(0o644)
    write_state(path, PAYLOAD)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


def test_no_temporary_file_left_after_success(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    for i in range(3):
        write_state(path, {"i": i})
    assert _names(tmp_path) == ["state.json"]


@pytest.mark.parametrize(
    "bad",
    [{"x": object()}, {"x": float("nan")}, {"x": float("inf")}, ["not", "a", "dict"]],
    ids=["object", "nan", "inf", "list"],
)
def test_bad_payload_raises_and_keeps_old_file(tmp_path: Path, bad: Any) -> None:
    path = tmp_path / "state.json"
    write_state(path, PAYLOAD)
    before = path.read_bytes()
    with pytest.raises(StateError, match=r"cannot write calibration state .*state\.json"):
        write_state(path, bad)
    assert path.read_bytes() == before
    assert _names(tmp_path) == ["state.json"]


def test_unwritable_directory_raises_state_error_naming_path(tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("a regular file, not a directory")
    path = afile / "state.json"
    with pytest.raises(StateError) as info:
        write_state(path, PAYLOAD)
    assert str(path) in str(info.value)
    assert os.strerror(errno.ENOTDIR) in str(info.value)
    assert isinstance(info.value.__cause__, OSError)
    assert _names(tmp_path) == ["afile"]


def _failing(exc: OSError) -> Callable[..., Any]:
    def fail(*args: Any, **kwargs: Any) -> Any:
        raise exc

    return fail


@pytest.mark.parametrize("step", ["fsync", "replace"])
def test_failure_before_rename_removes_temp_and_keeps_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, step: str
) -> None:
    path = tmp_path / "state.json"
    write_state(path, {"v": "old"})
    before = path.read_bytes()
    monkeypatch.setattr(os, step, _failing(OSError(errno.EIO, os.strerror(errno.EIO))))
    with pytest.raises(StateError, match=os.strerror(errno.EIO)) as info:
        write_state(path, {"v": "new"})
    assert str(path) in str(info.value)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert _names(tmp_path) == ["state.json"]


def test_directory_sync_failure_is_reported_but_new_version_complete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "state.json"
    write_state(path, {"v": "old"})
    real_open = os.open

    def open_no_dirs(file: Any, flags: int, *args: Any, **kwargs: Any) -> int:
        if flags & os.O_DIRECTORY:
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return real_open(file, flags, *args, **kwargs)

    monkeypatch.setattr(os, "open", open_no_dirs)
    with pytest.raises(StateError, match="directory"):
        write_state(path, {"v": "new"})
    monkeypatch.undo()
    assert load_state(path).payload == {"v": "new"}
    assert _names(tmp_path) == ["state.json"]


def test_stale_temporaries_of_dead_writers_are_removed(tmp_path: Path) -> None:
    """Regression: every writer killed between creating and renaming its temporary file left
    it for good (311 and 416 of 1,000 kills in two runs of benchmarks/kill_state_writes.py,
    ~155 kB each). A dead writer's file is unlocked, its lock died with it, like these."""
    path = tmp_path / "state.json"
    stale = [".state.json.abcd1234.tmp", ".state.json.x_9z0000.tmp"]
    others = [
        "state.json.corrupt-1",         # kept for inspection
        ".other.json.abcd1234.tmp",     # another target's
        ".state.json.bak.abcd1234.tmp", # the target state.json.bak's
        ".state.json.ABCD1234.tmp",     # not a name mkstemp makes
        ".state.json.abcd1234.tmp.keep",
    ]
    for name in stale + others:
        (tmp_path / name).write_bytes(b"x" * 1000)
    write_state(path, PAYLOAD)
    assert _names(tmp_path) == sorted(["state.json", *others])
    assert load_state(path).payload == PAYLOAD


def test_temporary_file_of_a_live_writer_is_kept(tmp_path: Path) -> None:
    """A writer holds an flock on its temporary file until the rename: another writer's
    clean-up must not delete it from under it (an flock held through another open file
    description conflicts even within one process)."""
    path = tmp_path / "state.json"
    live = tmp_path / ".state.json.live0000.tmp"
    live.write_bytes(b"being written")
    with live.open("rb") as held:
        fcntl.flock(held.fileno(), fcntl.LOCK_EX)
        write_state(path, PAYLOAD)
        assert live.exists()
    write_state(path, PAYLOAD)  # its writer is gone now
    assert _names(tmp_path) == ["state.json"]


# -- loading -------------------------------------------------------------------------------------


def test_missing_file_is_a_normal_first_start(tmp_path: Path) -> None:
    assert load_state(tmp_path / "state.json") == LoadResult(
        None, None, None, LoadStatus.MISSING)
    assert _names(tmp_path) == []


def _valid_bytes() -> bytes:
    return _document(PAYLOAD)


def _tampered() -> bytes:
    doc = json.loads(_valid_bytes())
    doc["payload"]["n"] = 4
    return json.dumps(doc).encode()


CORRUPT: dict[str, tuple[bytes, str]] = {
    "empty": (b"", "empty"),
    "truncated": (_valid_bytes()[: len(_valid_bytes()) // 2], "not valid JSON"),
    "garbage": (b"\x00\xff\xfe\x9c garbage \x01", "not UTF-8"),
    "not-json": (b"k_star = 31.2\n", "not valid JSON"),
    "top-level-array": (b"[1, 2, 3]", "not an object"),
    "wrong-kind": (_document(PAYLOAD, kind="something-else"), "kind"),
    "no-kind": (json.dumps({"payload": {}}).encode(), "kind"),
    "future-schema": (_document(PAYLOAD, schema_version=99), "schema_version 99"),
    "bool-schema": (_document(PAYLOAD, schema_version=True), "schema_version True"),
    "checksum-mismatch": (_tampered(), "checksum mismatch"),
    "no-checksum": (_document(PAYLOAD, sha256=None), "checksum"),
    "payload-list": (_document([1, 2, 3]), "payload is a JSON array"),
    "nan": (_valid_bytes().replace(b'"n": 3', b'"n": NaN'), "not valid JSON"),
    "overflow-float": (_valid_bytes().replace(b'"n": 3', b'"n": 1e999'), "checksummed"),
}


@pytest.mark.parametrize("content,reason", CORRUPT.values(), ids=CORRUPT.keys())
def test_corrupt_file_is_reported_and_quarantined(
    tmp_path: Path, content: bytes, reason: str
) -> None:
    path = tmp_path / "state.json"
    path.write_bytes(content)
    result = load_state(path, set_aside=True)  # the daemon's own file
    assert result.payload is None
    assert result.warning is not None
    assert str(path) in result.warning
    assert reason in result.warning
    assert "\n" not in result.warning
    assert result.quarantined == tmp_path / "state.json.corrupt-1"
    assert result.quarantined.read_bytes() == content
    assert "state.json.corrupt-1" in result.warning
    assert not path.exists()


def test_second_corruption_gets_next_number(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    path.write_bytes(b"first")
    assert load_state(path, set_aside=True).quarantined == tmp_path / "state.json.corrupt-1"
    path.write_bytes(b"second")
    result = load_state(path, set_aside=True)
    assert result.quarantined == tmp_path / "state.json.corrupt-2"
    assert (tmp_path / "state.json.corrupt-1").read_bytes() == b"first"
    assert (tmp_path / "state.json.corrupt-2").read_bytes() == b"second"
    # after quarantine a fresh write works and the quarantined files stay
    write_state(path, PAYLOAD)
    assert load_state(path).payload == PAYLOAD
    assert _names(tmp_path) == ["state.json", "state.json.corrupt-1", "state.json.corrupt-2"]


def test_quarantine_failure_is_reported(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "state.json"
    path.write_bytes(b"garbage")
    monkeypatch.setattr(os, "rename", _failing(OSError(errno.EROFS, os.strerror(errno.EROFS))))
    result = load_state(path, set_aside=True)
    assert result.payload is None
    assert result.quarantined is None
    assert result.warning is not None
    assert str(path) in result.warning
    assert "could not move it aside" in result.warning
    assert os.strerror(errno.EROFS) in result.warning
    assert path.read_bytes() == b"garbage"


def test_read_error_warns_without_quarantine(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    path.mkdir()  # reading a directory fails with IsADirectoryError, even as root
    result = load_state(path)
    assert result.payload is None
    assert result.quarantined is None
    assert result.warning is not None
    assert str(path) in result.warning
    assert path.is_dir()
    assert _names(tmp_path) == ["state.json"]


def test_permission_denied_warns_without_quarantine(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "state.json"
    write_state(path, PAYLOAD)
    # tests run as root, where chmod 000 does not stop reads: simulate the error instead
    denied = PermissionError(errno.EACCES, os.strerror(errno.EACCES))
    monkeypatch.setattr(state_file, "read_input",
                        _failing(InputFileError.from_os_error(path, denied)))
    result = load_state(path)
    monkeypatch.undo()
    assert result.payload is None
    assert result.quarantined is None
    assert result.warning is not None
    assert str(path) in result.warning
    assert os.strerror(errno.EACCES) in result.warning
    assert load_state(path).payload == PAYLOAD


# -- real use ------------------------------------------------------------------------------------


def test_calibration_buffer_round_trip(tmp_path: Path) -> None:
    rng = random.Random(7)
    buffer = CalibrationBuffer(capacity=4, k_star_factory=40.0)
    for _ in range(5):  # one more than the capacity: the oldest is dropped
        k, delta = rng.uniform(20, 35), rng.uniform(-0.003, 0.003)
        mus = [-0.05 - 0.6 * i / 19 for i in range(20)]
        buffer.add((mu, mu / k + delta + rng.gauss(0, 1e-4)) for mu in mus)
    assert buffer.reference.source == "adaptive"

    path = tmp_path / "calibration.json"
    write_state(path, {"fl": buffer.to_json_dict()})
    result = load_state(path)
    assert result.warning is None
    assert result.payload is not None

    restored = CalibrationBuffer(capacity=4, k_star_factory=40.0)
    restored.load_json_dict(result.payload["fl"])
    assert restored.reference == buffer.reference
    assert restored.reference.k_star == buffer.reference.k_star  # bit-exact
    assert restored.maneuvers == buffer.maneuvers


# -- crash safety --------------------------------------------------------------------------------

_CHILD = """
import sys
from pathlib import Path
from service.io.state_file import write_state

path = Path(sys.argv[1])
payloads = [{"which": "A", "data": [0.1] * 5000}, {"which": "B", "data": [0.2] * 5000}]
write_state(path, payloads[1])
print("ready", flush=True)
i = 0
while True:
    write_state(path, payloads[i % 2])
    i += 1
"""


def test_sigkill_during_writes_leaves_a_complete_version(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    a = {"which": "A", "data": [0.1] * 5000}
    b = {"which": "B", "data": [0.2] * 5000}
    write_state(path, a)  # so that even a kill before the child's first write finds A
    seed = int.from_bytes(os.urandom(4), "big")
    rng = random.Random(seed)
    pythonpath = [str(REPO_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(pythonpath)}
    start = time.monotonic()
    for iteration in range(60):
        with subprocess.Popen(
            [sys.executable, "-c", _CHILD, str(path)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
        ) as proc:
            try:
                assert proc.stdout is not None
                line = proc.stdout.readline()  # the child is in its write loop from here on
                if line != b"ready\n":
                    proc.kill()
                    _, err = proc.communicate()
                    pytest.fail(f"child did not start: {line!r} {err.decode(errors='replace')}")
                time.sleep(rng.uniform(0.0, 0.030))
                proc.send_signal(signal.SIGKILL)
                proc.wait()
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        assert proc.returncode == -signal.SIGKILL
        result = load_state(path)
        context = f"iteration {iteration}, seed {seed}"
        assert result.warning is None, f"{context}: {result.warning}"
        assert result.quarantined is None, context
        assert result.payload == a or result.payload == b, context
        strays = [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]
        assert len(strays) <= 1, f"{context}: stray temp files pile up: {strays}"
    assert time.monotonic() - start < 15
