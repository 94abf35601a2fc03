"""``roadfriction replay --channel``: a log holding several buses replayed as the daemon, bound
to one interface, would see it; and the warning when mapped IDs come on several channels.

Regression: a log with the same IDs on can0 and can1 was replayed as one bus (the mirrored
frames made every published frame NOT_WITHIN_SPEC) with nothing to say so and no way to pick
one channel.
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

from conftest import REPO
from service.cli import main
from service.io.can_log import ChannelFilter, IdFilter, channel_name, read_log
from synthetic_can import write_log

DRIVE = REPO / "examples" / "two_surfaces.log"
CONFIG = REPO / "config.yaml"


def _replay(capsys: pytest.CaptureFixture[str], *args: str | Path
            ) -> tuple[int, dict[str, object], str]:
    """(exit code, --json summary, stderr)."""
    rc = main(["replay", *map(str, args), "--config", str(CONFIG), "--json", "--no-progress"])
    out, err = capsys.readouterr()
    return rc, json.loads(out), err


def _drive() -> list[can.Message]:
    return list(can.LogReader(str(DRIVE)))


def _copy(msg: can.Message, channel: object, dt: float = 0.0,
          arbitration_id: int | None = None) -> can.Message:
    return can.Message(
        timestamp=msg.timestamp + dt, channel=channel,
        arbitration_id=msg.arbitration_id if arbitration_id is None else arbitration_id,
        is_extended_id=msg.is_extended_id, data=msg.data, dlc=msg.dlc,
    )


def _mirrored(channels: tuple[object, object] = ("can0", "can1")) -> list[can.Message]:
    """The example drive on two channels: every frame on the first, a copy 0.1 ms later on
    the second (a gateway mirroring one bus onto another)."""
    out = []
    for f in _drive():
        out.append(_copy(f, channels[0]))
        out.append(_copy(f, channels[1], 0.0001))
    return out


def _warnings(err: str) -> list[str]:
    return [line for line in err.splitlines() if "warning" in line]


def _event_list(text: str) -> list[dict[str, object]]:
    """Events of a replay without the fields that name its log (``log``, ``event_id``)."""
    return [{k: v for k, v in json.loads(line).items() if k not in ("log", "event_id")}
            for line in text.splitlines()]


def _accounted(s: dict[str, object]) -> int:
    """Every frame read, by what became of it."""
    dropped = s["dropped"]
    assert isinstance(dropped, dict)
    parts = (s["mapped_accepted"], s["ignored_unmapped"], s["ignored_other_channel"],
             s["error_frames"], sum(dropped.values()))
    return sum(int(p) for p in parts)  # type: ignore[call-overload]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, str]:
    """Output log and events of the single-bus drive."""
    out = tmp_path_factory.mktemp("ref")
    assert main(["replay", str(DRIVE), "--config", str(CONFIG), "--no-progress", "--json",
                 "--output-log", str(out / "out.log"), "--events", str(out / "ev.jsonl")]) == 0
    return (out / "out.log").read_text(), (out / "ev.jsonl").read_text()


def test_mixed_channels_warn_once_and_go_on(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "two_buses.log", _mirrored())
    rc, s, err = _replay(capsys, log)
    assert rc == 0  # the replay goes on: a warning, not a refusal
    warnings = _warnings(err)
    assert len(warnings) == 1, err
    line = warnings[0]
    assert line.startswith("roadfriction: warning: ")
    assert "can0 6,000" in line and "can1 6,000" in line and "--channel can0" in line
    assert s["channel"] is None and s["mapped_by_channel"] == {"can0": 6000, "can1": 6000}
    assert s["ignored_other_channel"] == 0
    # What the warning is about: the mirrored frames repeat every counter.
    qualifiers = s["published_qualifiers"]
    assert isinstance(qualifiers, dict) and qualifiers.get("NOT_WITHIN_SPEC", 0) >= 400
    assert s["frames_read"] == 12000 == _accounted(s)


def test_another_buses_wheel_speeds_are_flagged(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """The mix that looks healthy: another car's WheelSpeeds on can1 keep the published frames
    OK while no maneuver is ever found. The warning is the only sign; --channel fixes it."""
    drive = _drive()
    zeros = [can.Message(timestamp=f.timestamp + 0.003, channel="can1", is_extended_id=False,
                         arbitration_id=f.arbitration_id, data=bytes(8))
             for f in drive if f.arbitration_id == 0xB0]
    log = write_log(tmp_path / "other.log", sorted(drive + zeros, key=lambda m: m.timestamp))
    rc, s, err = _replay(capsys, log)
    assert rc == 0 and s["maneuvers"] == 0
    qualifiers = s["published_qualifiers"]
    assert isinstance(qualifiers, dict) and qualifiers["OK"] > 390
    (line,) = _warnings(err)
    assert f"can0 6,000, can1 {len(zeros):,}" in line and "--channel can0" in line
    rc, s, err = _replay(capsys, log, "--channel", "can0")
    assert rc == 0 and s["maneuvers"] == 5 and not _warnings(err)
    assert s["other_channels"] == {"can1": len(zeros)}


@pytest.mark.parametrize("channel", ["can0", "can1"])
def test_channel_selects_one_bus_exactly(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                         reference: tuple[str, str], channel: str) -> None:
    log = write_log(tmp_path / "two_buses.log", _mirrored())
    rc, s, err = _replay(capsys, log, "--channel", channel, "--output-log", tmp_path / "o.log",
                         "--events", tmp_path / "ev.jsonl")
    assert rc == 0 and not _warnings(err), err
    other = "can1" if channel == "can0" else "can0"
    assert s["channel"] == channel
    assert s["mapped_by_channel"] == {channel: 6000}
    assert s["ignored_other_channel"] == 6000 and s["other_channels"] == {other: 6000}
    assert s["frames_read"] == 12000 == _accounted(s)
    assert s["published_qualifiers"] == {"NO_DATA": 1, "OK": 401}
    ref_log, ref_events = reference
    shift = 0.0 if channel == "can0" else 0.0001  # the can1 copies are 0.1 ms later
    ours = [line.split(" ", 1) for line in (tmp_path / "o.log").read_text().splitlines()]
    refs = [line.split(" ", 1) for line in ref_log.splitlines()]
    assert len(ours) == len(refs)
    for (t, frame), (t_ref, frame_ref) in zip(ours, refs, strict=True):
        # The published frames name can0 whatever the input channel: the output's channel.
        assert frame == frame_ref
        assert float(t[1:-1]) == pytest.approx(float(t_ref[1:-1]) + shift, abs=1e-6)
    events = _event_list((tmp_path / "ev.jsonl").read_text())
    ref = _event_list(ref_events)
    assert s["maneuvers"] == sum(e["kind"] == "vehicle" for e in events)
    assert len(events) == len(ref)
    for e, r in zip(events, ref, strict=True):
        assert e["t_end"] == pytest.approx(r["t_end"] + shift, abs=1e-6)
        assert {k: v for k, v in e.items() if k not in ("t_start", "t_end")} == {
            k: v for k, v in r.items() if k not in ("t_start", "t_end")}


def test_first_frame_on_the_channel_anchors_the_grid(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str],
                                                     reference: tuple[str, str]) -> None:
    """The other bus starts earlier and carries unmapped traffic on both channels: with and
    without the ID filter, --channel can0 gives what the can0 bus alone gives (the first can0
    frame, not the log's first frame, anchors the 100 ms output grid)."""
    drive = _drive()
    noise = [_copy(f, ch, 0.003 + 0.001 * i, 0x123 + i % 50)
             for i, f in enumerate(drive) for ch in ("can0", "can1") if i % 3 == 0]
    early = [_copy(drive[0], "can1", -0.537 + 0.01 * i, 0x200) for i in range(20)]
    early.append(_copy(drive[0], "can0", -0.0371, 0x300))  # can0's first frame: unmapped
    frames = sorted(early + _mirrored() + noise, key=lambda m: m.timestamp)
    log = write_log(tmp_path / "busy.log", frames)
    alone = write_log(tmp_path / "alone.log", [f for f in frames if f.channel == "can0"])
    outs = []
    for name, path, extra in (("f", log, []), ("n", log, ["--no-filter"]), ("a", alone, [])):
        args: list[str | Path] = [path, "--output-log", tmp_path / f"{name}.log", *extra]
        if path == log:
            args += ["--channel", "can0"]
        rc, s, _ = _replay(capsys, *args)
        assert rc == 0
        assert s["frames_read"] == _accounted(s)
        outs.append(((tmp_path / f"{name}.log").read_text(), s))
    (filtered, s_f), (unfiltered, s_n), (single, s_a) = outs
    assert filtered == unfiltered == single
    assert s_f["ignored_other_channel"] == s_n["ignored_other_channel"] == len(frames) - len(
        [f for f in frames if f.channel == "can0"])
    assert s_f["ignored_unmapped"] == s_n["ignored_unmapped"] == s_a["ignored_unmapped"]
    assert filtered != reference[0]  # the unmapped can0 frames shift the grid's origin


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_numeric_channels(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                          suffix: str) -> None:
    # python-can writes channel 0 / 1 as the file's channel 1 / 2 and reads them back as 0 / 1.
    log = write_log(tmp_path / f"two{suffix}", _mirrored((0, 1)))
    rc, s, err = _replay(capsys, log)
    assert rc == 0 and s["mapped_by_channel"] == {"0": 6000, "1": 6000}
    assert "--channel 0" in _warnings(err)[0]
    for channel in ("1", "01"):
        rc, s, err = _replay(capsys, log, "--channel", channel)
        assert rc == 0 and not _warnings(err)
        assert s["channel"] == "1" and s["other_channels"] == {"0": 6000}
        assert s["published_qualifiers"] == {"NO_DATA": 1, "OK": 401}


def test_frames_without_channel_pass_with_a_warning(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str],
                                                    reference: tuple[str, str]) -> None:
    log = write_log(tmp_path / "drive.csv", _drive())  # python-can's CSV has no channel column
    rc, s, err = _replay(capsys, log, "--channel", "can0", "--events", tmp_path / "ev.jsonl")
    assert rc == 0
    (line,) = _warnings(err)
    assert "--channel can0" in line and "6,000 frames carry no channel" in line
    assert s["mapped_by_channel"] == {"(none)": 6000} and s["ignored_other_channel"] == 0
    assert _event_list((tmp_path / "ev.jsonl").read_text()) == _event_list(reference[1])
    rc, s, err = _replay(capsys, log)  # no --channel: one unnamed channel is no mix
    assert rc == 0 and not _warnings(err)


def test_channel_matching_nothing_is_a_usage_error(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "two_buses.log", _mirrored())
    rc, s, err = _replay(capsys, log, "--channel", "can2", "--events", tmp_path / "ev.jsonl")
    assert rc == 2
    assert s["frames_read"] == 12000 and s["other_channels"] == {"can0": 6000, "can1": 6000}
    lines = err.strip().splitlines()
    assert lines == ["roadfriction: --channel can2: no frame of the logs is on that channel "
                     "(frames per channel: can0 6,000, can1 6,000)"]
    assert (tmp_path / "ev.jsonl").read_text() == ""  # outputs written all the same


@pytest.mark.parametrize("bad", ["", " can0", "can 0"])
def test_bad_channel_names_are_rejected_by_argparse(capsys: pytest.CaptureFixture[str],
                                                    bad: str) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["replay", str(DRIVE), "--channel", bad])
    assert exc.value.code == 2 and "not a channel name" in capsys.readouterr().err


def test_single_channel_log_gives_no_warning(capsys: pytest.CaptureFixture[str]) -> None:
    rc, s, err = _replay(capsys, DRIVE)
    assert rc == 0 and not _warnings(err)
    assert s["mapped_by_channel"] == {"can0": 6000} and s["other_channels"] == {}


def test_human_summary_and_report_count_other_channels(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    pytest.importorskip("matplotlib")
    log = write_log(tmp_path / "two_buses.log", _mirrored())
    rc = main(["replay", str(log), "--config", str(CONFIG), "--no-progress", "--channel",
               "can1", "--report", str(tmp_path / "rep")])
    out = capsys.readouterr().out
    assert rc == 0
    assert "replayed 1 file(s): 12,000 frames" in out
    assert "  channel can1: other channels ignored 6,000 (can0 6,000)" in out
    index = (tmp_path / "rep" / "index.md").read_text()
    assert "ignored_other_channel" in index and "can0: 6000" in index
    assert main(["replay", str(log), "--config", str(CONFIG), "--no-progress"]) == 0
    assert "  mapped frames by channel: can0 6,000, can1 6,000" in capsys.readouterr().out


# -- read_log with a ChannelFilter ----------------------------------------------------------

def test_channel_filter_counts_what_it_leaves_out(tmp_path: Path) -> None:
    frames = [
        can.Message(timestamp=t, channel=ch, arbitration_id=i, is_extended_id=False,
                    data=bytes(8))
        for t, ch, i in ((1.0, "can1", 0x0B0), (1.1, "can1", 0x7FF), (1.2, "can0", 0x123),
                         (1.3, "can0", 0x124), (1.4, "can0", 0x0B0), (1.5, "can1", 0x0B0),
                         (1.6, "can2", 0x0B0))
    ]
    for suffix in (".log", ".asc"):
        log = write_log(tmp_path / f"f{suffix}", frames)
        want = "can0" if suffix == ".log" else "0"
        ids, chans = IdFilter({(0x0B0, False)}), ChannelFilter(want)
        got = list(read_log(log, None, ids, chans))
        # the first can0 frame passes although unmapped; then only the mapped ID
        assert [m.arbitration_id for m in got] == [0x123, 0x0B0]
        t0 = 1.0 if suffix == ".asc" else 0.0  # .asc times are relative to the file's start
        assert [m.timestamp + t0 for m in got] == pytest.approx([1.2, 1.4])
        assert ids.skipped == 1
        other = {"can1": 3, "can2": 1} if suffix == ".log" else {"1": 3, "2": 1}
        assert chans.skipped == other and chans.skipped_total == 4
        # passed: frames of the channel handed on to the ID filter (candump lines of unmapped
        # IDs after the first are skipped unparsed, before that count)
        assert chans.passed == (2 if suffix == ".log" else 3)
        chans = ChannelFilter(want)
        assert len(list(read_log(log, None, None, chans))) == 3  # no ID filter: every can0


def test_channel_name() -> None:
    assert channel_name("can0") == "can0"
    assert channel_name(1) == "1" and channel_name("01") == "1"
    assert channel_name(None) == "(none)"
