"""Configurations and DBC files that used to crash the daemon or that were called valid but
break the car, and the reload that stopped publishing for seconds.

Each attack of :data:`ATTACKS` is tried four ways: ``check-config``, ``replay --config``, ``run``
at start (exit 78, one located line per problem: ``FILE:LINE: field: …`` with the DBC's line
where the DBC is at fault) and SIGHUP to a running daemon (the reload refused, publishing
goes on, exit code unchanged). Before the fixes the first three of the catalogue ended the
daemon with a traceback on SIGHUP (exit 1), ``check-config`` crashed on a sequence as a key,
and every other one was accepted. Figures and classes: ``docs/reliability.md``, section
"Configurations that break the car".
"""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from conftest import REPO
from service.can.database import MAX_DBC_BYTES, PROJECT_DBC
from service.cli import main
from service.config import Config
from service.daemon.loop import Daemon
from service.daemon.notify import Notifier
from service.startup import Pipeline

sys.path.insert(0, str(REPO / "benchmarks"))
import bench_reload  # the large-DBC generator and the recording daemon

DRIVE = REPO / "examples" / "two_surfaces.log"
PROJECT_DBC_TEXT = (REPO / "dbc" / "roadfriction.dbc").read_text(encoding="cp1252")


def dbc(*edits: tuple[str, str]) -> str:
    """The project DBC with each (old, new) text replaced once (the old text must be there)."""
    text = PROJECT_DBC_TEXT
    for old, new in edits:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return text


E2E_AS_STRING = (('BA_DEF_ BO_ "E2EDataID" INT 0 65535;', 'BA_DEF_ BO_ "E2EDataID" STRING;'),
                 ('BA_DEF_DEF_ "E2EDataID" 0;', 'BA_DEF_DEF_ "E2EDataID" "";'))
GEN_CYCLE_AS_STRING = (
    ('BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;', 'BA_DEF_ BO_ "GenMsgCycleTime" STRING;'),
    ('BA_DEF_DEF_ "GenMsgCycleTime" 0;', 'BA_DEF_DEF_ "GenMsgCycleTime" "";'),
    *((f'BA_ "GenMsgCycleTime" BO_ {i} {ms};', f'BA_ "GenMsgCycleTime" BO_ {i} "{ms}";')
      for i, ms in ((192, 20), (208, 20), (992, 100))))
FOUR_WHEEL = (REPO / "examples" / "four_wheel_braking.yaml").read_text()


@dataclass(frozen=True)
class Attack:
    """A configuration (``c.yaml``) with its files, what a line must say, and where.

    ``at``: (file, text on the line the problem must be located at); ``c.yaml`` for the
    configuration, else a DBC of ``files``."""

    config: str
    expect: str
    at: tuple[str, str]
    files: dict[str, str] = field(default_factory=dict)


def in_vehicle_dbc(expect: str, line: str, *edits: tuple[str, str]) -> Attack:
    """An attack in the vehicle DBC (``can.dbc: v.dbc``): the project DBC with ``edits``, the
    problem located at the line containing ``line``."""
    return Attack("can:\n  dbc: v.dbc\n", expect, ("v.dbc", line), {"v.dbc": dbc(*edits)})


def extra_message(head: str) -> tuple[str, str]:
    """An edit adding the message ``head`` (one 8-bit signal) before the comments."""
    return ('\nCM_ "roadfriction project',
            f'\n{head}\n SG_ S : 0|8@1+ (1,0) [0|255] "" ESC\n\nCM_ "roadfriction project')


def in_output_dbc(expect: str, line: str, *edits: tuple[str, str]) -> Attack:
    """An attack in the output DBC (``can.output.dbc: o.dbc``), as :func:`in_vehicle_dbc`."""
    return Attack("can:\n  output: {dbc: o.dbc}\n", expect, ("o.dbc", line),
                  {"o.dbc": dbc(*edits)})


ATTACKS: dict[str, Attack] = {
    # -- 4. crashed the daemon on SIGHUP (exit 1, traceback) --------------------------------
    "a sequence as a key": Attack(
        "{[a, b]: 1}\n", "(top level): a key must be a name, not a sequence",
        ("c.yaml", "{[a, b]: 1}")),
    "a mapping as a key": Attack(
        "estimator:\n  vehicle:\n    {a: 1}: 2\n",
        "estimator.vehicle: a key must be a name, not a mapping", ("c.yaml", "{a: 1}: 2")),
    "E2EDataID a string": in_output_dbc(
        "can.output.data_id: RoadFriction has E2EDataID 'abc'; an E2E data ID is an integer "
        "0-65535", 'BO_ 992 "abc"', *E2E_AS_STRING,
        *((f'BA_ "E2EDataID" BO_ {i} {i};', f'BA_ "E2EDataID" BO_ {i} "{i}";')
          for i in (192, 208)),
        ('BA_ "E2EDataID" BO_ 992 992;', 'BA_ "E2EDataID" BO_ 992 "abc";')),
    "output signal with factor 0": in_output_dbc(
        "signal SlipSlope has factor 0", "SG_ SlipSlope",
        ("SlipSlope : 17|9@1+ (0.2,0)", "SlipSlope : 17|9@1+ (0,0)")),
    "wheel signal with factor 0": in_vehicle_dbc(
        "signal WheelSpeedFL has factor 0", "SG_ WheelSpeedFL",
        ("WheelSpeedFL : 0|16@1+ (0.01,0)", "WheelSpeedFL : 0|16@1+ (0,0)")),
    # -- 5. accepted, and broke the car -----------------------------------------------------
    "output every microsecond": Attack(
        "can:\n  output: {cycle_time_s: 1e-6}\n",
        "can.output.cycle_time_s: Input should be greater than or equal to 0.01",
        ("c.yaml", "cycle_time_s: 1e-6")),
    "negative GenMsgCycleTime (output)": in_output_dbc(
        "RoadFriction has GenMsgCycleTime -5 ms; a car's message repeats every 10-10000 ms",
        "BO_ 992 -5", ('"GenMsgCycleTime" BO_ 992 100;', '"GenMsgCycleTime" BO_ 992 -5;')),
    "negative GenMsgCycleTime (input)": in_vehicle_dbc(
        "WheelSpeeds has GenMsgCycleTime -10 ms", "BO_ 176 -10",
        ('"GenMsgCycleTime" BO_ 176 10;', '"GenMsgCycleTime" BO_ 176 -10;')),
    "GenMsgCycleTime a string": in_output_dbc(
        "RoadFriction has GenMsgCycleTime '100' ms", 'BO_ 992 "100"', *GEN_CYCLE_AS_STRING),
    "two messages on one ID": Attack(
        FOUR_WHEEL.replace("can:\n", "can:\n  dbc: v.dbc\n", 1),
        "WheelSpeeds (0xB0) is not the only message of its frame ID or name: VehicleSpeed",
        ("v.dbc", "BO_ 176 WheelSpeeds"), {"v.dbc": PROJECT_DBC_TEXT.replace(" 192 ", " 176 ")}),
    "an unmapped message on a wheel message's ID": in_vehicle_dbc(
        "WheelSpeeds (0xB0) is not the only message of its frame ID or name: Shadow",
        "BO_ 176 WheelSpeeds", extra_message("BO_ 176 Shadow: 8 ESC")),
    "one message defined twice": in_vehicle_dbc(
        "WheelSpeeds (0xB1) is not the only message of its frame ID or name: again at",
        "BO_ 177 WheelSpeeds", extra_message("BO_ 177 WheelSpeeds: 8 ESC")),
    "four wheels on one signal": Attack(
        "can:\n  wheels:\n" + "".join(f"    {w}: {{message: WheelSpeeds, signal: WheelSpeedFL}}\n"
                                      for w in ("fl", "fr", "rl", "rr")),
        "can.wheels.fr.signal and can.wheels.fl.signal both name WheelSpeeds.WheelSpeedFL",
        ("c.yaml", "can:")),
    "a counter that is a wheel speed": Attack(
        "can:\n  messages:\n    WheelSpeeds:\n      counter: {signal: WheelSpeedRR}\n",
        "can.messages.WheelSpeeds.counter.signal and can.wheels.rr.signal both name",
        ("c.yaml", "can:")),
    "output ID an input ID": Attack(
        "can:\n  output: {dbc: o.dbc}\n",
        "RoadFriction (0xB0) has the frame ID of the input WheelSpeeds",
        ("@project", "BO_ 176 WheelSpeeds"),
        {"o.dbc": PROJECT_DBC_TEXT.replace(" 176 ", " 1 ").replace(" 992 ", " 176 ")}),
    "output ID another vehicle message's": in_vehicle_dbc(
        "RoadFriction (0x3E0) has the frame ID of Gateway in the vehicle DBC: two senders on "
        "one ID", "BO_ 992 Gateway", ("BO_ 992 RoadFriction", "BO_ 992 Gateway")),
    "E2EDataID 99999999": in_output_dbc(
        "RoadFriction has E2EDataID 99999999", "BO_ 992 99999999",
        ('"E2EDataID" BO_ 992 992;', '"E2EDataID" BO_ 992 99999999;')),
    "E2EDataID -5 (input)": Attack(
        FOUR_WHEEL.replace("can:\n", "can:\n  dbc: v.dbc\n", 1),
        "can.messages.VehicleSpeed.checksum.data_id: VehicleSpeed has E2EDataID -5",
        ("v.dbc", "BO_ 192 -5"),
        {"v.dbc": dbc(('"E2EDataID" BO_ 192 192;', '"E2EDataID" BO_ 192 -5;'))}),
    "config data_id 99999999": Attack(
        "can:\n  output: {data_id: 99999999}\n",
        "can.output.data_id: Input should be less than or equal to 65535",
        ("c.yaml", "data_id: 99999999")),
    "pitch inertia 1e-300": Attack(
        "estimator:\n  vehicle: {pitch_inertia_kgm2: 1.0e-300}\n  normal_force: {model: pitch}\n",
        "estimator.vehicle.pitch_inertia_kgm2: Input should be greater than or equal to 5",
        ("c.yaml", "pitch_inertia_kgm2")),
    "a body that rings at 11.5 Hz": Attack(
        "estimator:\n  normal_force: {model: pitch, suspension_stiffness_n_per_m: 1.5e+6}\n",
        "the body's pitch frequency is 11.5 Hz", ("c.yaml", "estimator:")),
    "pitch inertia of a 5 cm radius": Attack(
        "estimator:\n  vehicle: {pitch_inertia_kgm2: 5}\n", "radius of gyration of 0.05 m",
        ("c.yaml", "vehicle:")),
    "static loads in kg": Attack(
        "estimator:\n  vehicle:\n    static_load_n: {fl: 540, fr: 550, rl: 450, rr: 460}\n",
        "static_load_n adds up to 2,000 N but mass_kg 2000 weighs 19,620 N",
        ("c.yaml", "vehicle:")),
    "rolling resistance of a brake": Attack(
        "estimator:\n  vehicle: {rolling_resistance_n: 5000}\n", "more than 5 % of the car's",
        ("c.yaml", "vehicle:")),
    "min_points no maneuver reaches": Attack(
        "estimator:\n  rls: {min_points: 50000}\n",
        "rls.min_points 50000 is more than the 2,000 samples", ("c.yaml", "estimator:")),
    "a counter whose every step passes": Attack(
        "can:\n  messages:\n    BrakeStatus:\n      counter: {signal: BrakeStatusCounter, "
        "max_delta: 15}\n  brake: {message: BrakeStatus, switch: BrakeSwitch}\n",
        "max_delta 15 must be below modulus 15", ("c.yaml", "counter:")),
    "wheel speeds slower than the gap": Attack(
        "can:\n  messages:\n    WheelSpeeds: {cycle_time_s: 0.1}\n",
        "WheelSpeeds carries wheel speeds every 0.1 s, but estimator.sampling.max_gap_s is "
        "0.05 s", ("", "")),
    "fresh for hours": Attack(
        "can:\n  brake: {message: BrakeStatus, switch: BrakeSwitch}\n  messages:\n"
        "    BrakeStatus: {cycle_time_s: 10, timeout_cycles: 1000}\n",
        "BrakeStatus would count as fresh for 10000 s", ("", "")),
    "a wheel speed in 10 km/h steps": in_vehicle_dbc(
        "signal WheelSpeedRL steps by 10 km/h per raw value", "SG_ WheelSpeedRL",
        ("RL : 32|16@1+ (0.01,0) [0|655.33]", "RL : 32|16@1+ (10,0) [0|655330]")),
    "a wheel speed that stops at 25 km/h": in_vehicle_dbc(
        "signal WheelSpeedFR reaches only 25.5 km/h", "SG_ WheelSpeedFR",
        ("FR : 16|16@1+ (0.01,0) [0|655.33]", "FR : 16|8@1+ (0.1,0) [0|25.5]")),
    "FrictionClass in two bits": in_output_dbc(
        "signal FrictionClass holds raw values 0-3, which leaves no room for the values it "
        "carries (0-4)", "SG_ FrictionClass",
        ("FrictionClass : 14|3@1+ (1,0) [0|4]", "FrictionClass : 14|2@1+ (1,0) [0|3]"),
        ('VAL_ 992 FrictionClass 4 "ERROR" 3', "VAL_ 992 FrictionClass 3")),
    "a qualifier value the signal cannot hold": Attack(
        FOUR_WHEEL.replace("ok_raw: [0]", "ok_raw: [0, 9]"),
        "[9] can never be raw values of VehicleSpeedQualifier (0-3)", ("", "")),
    # -- check-config called valid what the daemon refused ------------------------------------
    "a value signal with no 'not available'": in_output_dbc(
        "SlipSlope of RoadFriction has no 'not available' raw value", "BO_ 992 RoadFriction",
        ('VAL_ 992 SlipSlope 511 "SNA" ;\n', ""),
        ('GenSigStartValue" SG_ 992 SlipSlope 511;', 'GenSigStartValue" SG_ 992 SlipSlope 0;')),
    "a 200-byte frame": in_vehicle_dbc(
        "WheelSpeeds is 200 bytes long; a CAN or CAN FD frame is", "BO_ 176 WheelSpeeds",
        ("BO_ 176 WheelSpeeds: 8", "BO_ 176 WheelSpeeds: 200")),
}
"""Name -> attack. ``at`` with an empty file: a mapping problem named by its config field (no
line in either file says it)."""


def _write(tmp: Path, attack: Attack) -> Path:
    for name, text in attack.files.items():
        (tmp / name).write_text(text, encoding="cp1252")
    cfg = tmp / "c.yaml"
    cfg.write_text(attack.config)
    return cfg


def _location(tmp: Path, attack: Attack) -> str:
    """``roadfriction: FILE:LINE: `` the attack's problem must start with."""
    name, marker = attack.at
    if not name:
        return "roadfriction: can."
    path = PROJECT_DBC if name == "@project" else tmp / name
    lines = path.read_text(encoding="cp1252").splitlines()
    found = [i + 1 for i, line in enumerate(lines) if marker in line]
    assert found, (name, marker)
    return f"roadfriction: {path}:{found[0]}: "


LOCATED = re.compile(r"^roadfriction: ((\S+):(\d+): |can\.)")


@pytest.mark.parametrize("command", ["check-config", "replay", "run"])
@pytest.mark.parametrize("case", ATTACKS)
def test_each_attack_is_one_located_line_exit_78(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str],
                                                case: str, command: str) -> None:
    attack = ATTACKS[case]
    cfg = _write(tmp_path, attack)
    args = {"check-config": ["check-config", cfg],
            "replay": ["replay", DRIVE, "--config", cfg, "--no-progress"],
            "run": ["run", "--config", cfg, "--duration", "0.5"]}[command]
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    assert "Traceback" not in out.err
    assert rc == 78, out.err
    assert out.out == ""
    assert lines and all(LOCATED.match(line) for line in lines), lines
    mine = [line for line in lines if attack.expect in line]
    assert mine, lines
    assert mine[0].startswith(_location(tmp_path, attack)), (mine[0], _location(tmp_path, attack))


def test_every_shipped_configuration_is_still_valid(capsys: pytest.CaptureFixture[str]) -> None:
    """The bounds are a car's: the shipped configuration and the examples pass them."""
    for cfg in (REPO / "config.yaml", *sorted((REPO / "examples").glob("*.yaml"))):
        if "comma2k19" in cfg.read_text() and not (REPO.parent / "shared" / "data").exists():
            continue
        assert main(["check-config", str(cfg)]) == 0, capsys.readouterr().err
        capsys.readouterr()


# -- the daemon: SIGHUP with each attack ---------------------------------------------------------


def _daemon_files(tmp: Path) -> tuple[Path, Path, Path]:
    (tmp / "d").mkdir()
    return tmp / "d" / "c.yaml", tmp / "d" / "published.txt", tmp / "d" / "notify.sock"


def test_sighup_with_each_attack_is_refused_and_publishing_goes_on(tmp_path: Path) -> None:
    """One daemon, one SIGHUP per attack: each reload is refused with its located reason, the
    old pipeline publishes throughout (no gap beyond a few cycles), and SIGTERM still exits
    0. Before the fixes the first attacks ended the daemon (exit 1, traceback)."""
    cfg, published, notify = _daemon_files(tmp_path)
    good = bench_reload.daemon_config(tmp_path / "d")
    cfg.write_text(good)
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(notify))
        proc = bench_reload.run_recording_daemon(cfg, published, notify)
        try:
            bench_reload.wait_for(sock, "READY=1", 60)
            start = time.monotonic()
            for attack in ATTACKS.values():
                for name, text in attack.files.items():
                    (cfg.parent / name).write_text(text, encoding="cp1252")
                cfg.write_text(attack.config)
                proc.send_signal(signal.SIGHUP)
                bench_reload.wait_for(sock, "READY=1", 60)
                assert proc.poll() is None
            cfg.write_text(good + "estimator:\n  vehicle: {mass_kg: 1900}\n")
            proc.send_signal(signal.SIGHUP)
            bench_reload.wait_for(sock, "READY=1", 60)
            end = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
    err = proc.stderr.read() if proc.stderr else ""
    assert rc == 0, err
    assert "Traceback" not in err
    refused = [line for line in err.splitlines() if "reload refused" in line]
    for name, attack in ATTACKS.items():
        assert any(attack.expect in line for line in refused), name
    assert err.count("configuration reloaded") == 1
    times = bench_reload.publish_times(published)
    assert bench_reload.longest_gap(times, start, end) < 0.5
    assert len([t for t in times if start <= t <= end]) >= 0.8 * (end - start) / 0.1 - 2


def test_reload_of_a_large_dbc_keeps_publishing() -> None:
    """Regression: a DBC at the size cap (1 MiB, ~2,000 messages) took seconds to parse on the
    loop's thread and nothing was published meanwhile (12.7 s for 10,000 messages); now the
    new pipeline is built on a thread of its own while the old one publishes."""
    figures = bench_reload.gap(bench_reload.messages_for_bytes(min(MAX_DBC_BYTES, 1 << 20)
                                                               - 4096))
    # A long build (the case the fix is for): built on the loop's thread, it alone would make
    # a gap of twice the bound below (on a fast machine the parse takes about a second).
    assert figures["reload_s"] > 0.7
    assert figures["longest_gap_s"] < 0.35  # cycle 0.1 s
    assert figures["frames_during"] >= 0.7 * figures["reload_s"] / 0.1


# -- the DBC cap against the unit's limits -------------------------------------------------------


def _unit_limit(key: str) -> str:
    text = (REPO / "systemd" / "roadfriction.service").read_text()
    found = re.search(rf"^{key}=(\S+)", text, re.M)
    assert found, key
    return found.group(1)


def test_a_dbc_over_the_cap_is_refused_unparsed(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    big = tmp_path / "big.dbc"
    big.write_text(bench_reload.generate_dbc(bench_reload.messages_for_bytes(
        MAX_DBC_BYTES + 65536)), encoding="cp1252")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("can:\n  dbc: big.dbc\n")
    t = time.perf_counter()
    assert main(["check-config", str(cfg)]) == 78
    assert time.perf_counter() - t < 1.0
    assert "too large for a DBC file (over 1 MiB" in capsys.readouterr().err


def test_a_maximal_dbc_fits_the_unit(tmp_path: Path) -> None:
    """The densest DBC at the cap (64 one-bit signals per message, two-letter names: the most
    objects per byte found) parses within a quarter of ``MemoryMax`` and, in CPU time (the
    machine is shared), half of ``WatchdogSec``."""
    memory_max = int(_unit_limit("MemoryMax").rstrip("M")) * 2**20
    watchdog_s = float(_unit_limit("WatchdogSec").rstrip("s"))
    path = tmp_path / "dense.dbc"
    path.write_text(bench_reload.generate_dbc(
        bench_reload.messages_for_bytes(MAX_DBC_BYTES - 4096, "bits"), "bits"), encoding="cp1252")
    out = subprocess.run([sys.executable, "-c", bench_reload.COST_SCRIPT, str(path)], cwd=REPO,
                         check=True, capture_output=True, text=True).stdout.split()
    size, rss, _, cpu = int(out[0]), int(out[1]), float(out[2]), float(out[3])
    assert MAX_DBC_BYTES - 65536 < size <= MAX_DBC_BYTES
    assert rss < memory_max / 4
    assert cpu < watchdog_s / 2


# -- the reload's build thread, in process ---------------------------------------------------


def _in_process_daemon(tmp: Path) -> Daemon:
    cfg = tmp / "c.yaml"
    cfg.write_text(bench_reload.daemon_config(tmp).replace("rf-reload", f"rf-unit-{id(tmp)}"))
    return Daemon(cfg, notifier=Notifier({}))


def test_a_reload_whose_build_fails_unexpectedly_is_refused(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    """A defect in building (no check foresaw it) refuses the reload with its traceback in
    the log; the running pipeline stays."""
    daemon = _in_process_daemon(tmp_path)
    before = daemon.pipeline

    def broken() -> tuple[Config, Pipeline]:
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(daemon, "_build_for_reload", broken)
    daemon._start_reload()
    assert daemon._building is not None
    daemon._building.wait(10)
    daemon._finish_reload()
    assert daemon.pipeline is before and daemon.stats.reload_failures == 1
    assert "internal error while building it (ZeroDivisionError" in caplog.text


def test_a_sighup_during_a_build_builds_again_and_carries_the_calibration(
        tmp_path: Path) -> None:
    daemon = _in_process_daemon(tmp_path)
    first = daemon.pipeline
    factory = first.processor.estimator.calibration_payload()
    learnt = {**factory, "maneuvers": 7}  # what the running pipeline has reached
    assert first.processor.estimator.restore_calibration(learnt) == []
    daemon._start_reload()
    daemon._start_reload()  # while the first one builds
    assert daemon._reload_again
    for _ in range(2):
        assert daemon._building is not None
        daemon._building.wait(60)
        daemon._finish_reload()
    assert daemon._building is None and daemon.stats.reloads == 2
    assert daemon.pipeline is not first
    carried = daemon.pipeline.processor.estimator.calibration_payload()
    assert carried == learnt != factory


def test_a_dbc_the_checks_did_not_foresee_is_a_config_error(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """Anything but a ConfigError while interpreting a DBC is exit 78 naming the DBC, never a
    traceback (a DBC whose content no check here knows, simulated by a failing compiler)."""
    import service.can.mapping as mapping

    def failing(signal: object, length: int) -> object:
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(mapping, "layout_of", failing)
    rc = main(["check-config", str(REPO / "config.yaml")])
    err = capsys.readouterr().err
    assert rc == 78 and "Traceback" not in err
    assert "can.output.dbc: " in err and "cannot be used: ZeroDivisionError" in err


def test_no_valid_configuration_makes_the_pitch_model_expensive() -> None:
    """Closes the class of "a replay that never ends" (an inertia of 1e-300 made 6·10³⁰²
    sub-steps per sample): over random vehicles inside every bound, the pitch model never
    needs more than 150 sub-steps for the longest sample period (0.1 s); the search over
    200,000 draws (69,552 valid) found 144."""
    import math
    import random

    from pydantic import ValidationError

    from service.config import EstimatorConfig
    from service.core.normal_force import PitchLoadTransfer

    rnd = random.Random(1)
    valid = worst = 0
    for _ in range(20_000):
        m = math.exp(rnd.uniform(math.log(101), math.log(59_999)))
        lf, lr = rnd.uniform(0.11, 9.9), rnd.uniform(0.11, 9.9)
        front, weight = lr / (lf + lr), m * 9.81
        try:
            cfg = EstimatorConfig.model_validate({
                "vehicle": {
                    "mass_kg": m, "cg_to_front_axle_m": lf, "cg_to_rear_axle_m": lr,
                    "cg_height_m": min(rnd.uniform(0.06, 4.9), lf + lr - 0.01),
                    "pitch_inertia_kgm2": m * rnd.uniform(0.3, 4.0) ** 2,
                    "rolling_resistance_n": 0.01 * weight,
                    "static_load_n": {"fl": weight * front / 2, "fr": weight * front / 2,
                                      "rl": weight * (1 - front) / 2,
                                      "rr": weight * (1 - front) / 2}},
                "normal_force": {
                    "model": "pitch",
                    "suspension_stiffness_n_per_m": math.exp(rnd.uniform(math.log(1e3),
                                                                         math.log(2e6))),
                    "suspension_damping_ns_per_m": math.exp(rnd.uniform(math.log(100),
                                                                        math.log(2e5)))},
                "sampling": {"period_s": 0.1, "max_gap_s": 0.5}})
        except ValidationError:
            continue
        valid += 1
        model = PitchLoadTransfer(cfg.vehicle, cfg.normal_force)
        worst = max(worst, math.ceil(0.1 / model._max_step))
    assert valid > 3000
    assert worst <= 150


@pytest.mark.parametrize("command", ["check-config", "run"])
@pytest.mark.parametrize("state", ["c.yaml", "v.dbc"])
def test_a_state_file_that_is_an_input_is_refused_by_check_config_as_by_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str, state: str) -> None:
    """The daemon sets a corrupt state file aside: one that is its configuration or its DBC
    is refused at start (78), and ``check-config`` says so too instead of calling it valid."""
    (tmp_path / "v.dbc").write_text(PROJECT_DBC_TEXT, encoding="cp1252")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"can:\n  dbc: v.dbc\nfiles:\n  state_file: {state}\n")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    args = {"check-config": ["check-config", cfg],
            "run": ["run", "--config", cfg, "--duration", "0.5"]}[command]
    rc = main([str(a) for a in args])
    err = capsys.readouterr().err
    assert rc == 78, err
    assert f"files.state_file: {tmp_path / state} is the same file as the" in err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_check_config_and_the_daemon_agree_on_every_shipped_configuration(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Each shipped configuration that ``check-config`` calls valid builds the daemon's
    pipeline (and therefore starts): both run the same checks."""
    for cfg in (REPO / "config.yaml", *sorted((REPO / "examples").glob("*.yaml"))):
        if "comma2k19" in cfg.read_text() and not (REPO.parent / "shared" / "data").exists():
            continue
        assert main(["check-config", str(cfg)]) == 0, capsys.readouterr().err
        capsys.readouterr()
        Daemon(cfg, state_path=tmp_path / "state.json", notifier=Notifier({}))
