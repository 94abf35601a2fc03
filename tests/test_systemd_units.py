"""The gateway's systemd files in ``systemd/``: verified, hardened, and consistent with the code.

- ``systemd-analyze verify`` is clean on each unit. It refuses a unit whose ExecStart= binary
  does not exist, and ``/usr/bin/roadfriction`` exists only on an installed gateway, so where it
  is missing the check runs on copies of the units in which that one path (nothing else) points
  at a stub executable. Every other command the units run must exist on this machine (verify
  itself looks only at the first command of each Exec*= list, so this module checks all).
  stderr must be empty except for warnings about *other* unit files that verify loads as
  dependencies (lines starting with ``/usr/lib/systemd/``, ``/lib/systemd/``, ``/etc/systemd/``
  or ``/run/systemd/``): those are about the host, not about us.
- ``systemd-analyze security --offline=true`` rates roadfriction.service at most
  :data:`MAX_EXPOSURE` (0.8 with systemd 252; what is left is inherent: the host network
  namespace that holds can0, AF_CAN and AF_UNIX sockets, the host root directory, and the
  read-only /dev/rtc that ProtectClock= itself allows).
- The directives the daemon relies on are there, and the paths agree with the config defaults.
- The daemon's Python stack really runs inside the unit's system call filter and without
  writable+executable memory (MemoryDenyWriteExecute=): emulated here with libseccomp and the
  kernel's PR_SET_MDWE, since systemd is not PID 1 on the development machines.
- The systemd-networkd file parses with the [CAN] settings that the oneshot alternative uses.

Tests that need ``systemd-analyze`` are skipped without it (``apt-get install systemd``).
"""

from __future__ import annotations

import configparser
import ctypes.util
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO
from service.config import Config

UNIT_DIR = REPO / "systemd"
SERVICE = UNIT_DIR / "roadfriction.service"
LINK_TEMPLATE = UNIT_DIR / "roadfriction-can@.service"
NETWORK = UNIT_DIR / "80-can0.network"
INSTALLED_EXE = "/usr/bin/roadfriction"
MAX_EXPOSURE = 1.5

SYSTEMD_ANALYZE = shutil.which("systemd-analyze")
needs_systemd_analyze = pytest.mark.skipif(
    SYSTEMD_ANALYZE is None,
    reason="systemd-analyze is not installed (Debian: apt-get install systemd); "
    "the verify/security checks of systemd/*.service need it",
)
HOST_UNIT_PREFIXES = ("/usr/lib/systemd/", "/lib/systemd/", "/etc/systemd/", "/run/systemd/")
EXEC_KEYS = ("ExecStartPre", "ExecStart", "ExecStartPost", "ExecReload", "ExecStop",
             "ExecStopPost", "ExecCondition")
TRUE = {"1", "yes", "true", "on"}


# -- parsing ------------------------------------------------------------------------------------

Unit = dict[str, dict[str, list[str]]]


def parse_unit(path: Path) -> Unit:
    """A unit file as {section: {key: [every assignment, in order]}} (systemd.syntax(7)):
    ``#``/``;`` comment lines, a trailing backslash continues the line, keys may repeat."""
    unit: Unit = {}
    section: dict[str, list[str]] | None = None
    pending = ""
    for lineno, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = raw.strip()
        if not pending and (not line or line[0] in "#;"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        line, pending = pending + line, ""
        if line.startswith("[") and line.endswith("]"):
            section = unit.setdefault(line[1:-1], {})
            continue
        assert section is not None, f"{path.name}:{lineno}: assignment before any section"
        key, sep, value = line.partition("=")
        assert sep, f"{path.name}:{lineno}: not a KEY=value line: {raw!r}"
        section.setdefault(key.strip(), []).append(value.strip())
    assert not pending, f"{path.name}: file ends in a line continuation"
    return unit


def last(unit: Unit, section: str, key: str) -> str:
    """The value in force for a single-valued setting (the last assignment wins)."""
    values = unit.get(section, {}).get(key)
    assert values, f"[{section}] {key}= is not set"
    return values[-1]


def word_list(unit: Unit, section: str, key: str) -> list[str]:
    """The value in force for a list setting: assignments add up, an empty one resets."""
    values = unit.get(section, {}).get(key)
    assert values is not None, f"[{section}] {key}= is not set"
    words: list[str] = []
    for value in values:
        words = [] if not value else [*words, *value.split()]
    return words


_SPAN_UNITS = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "sec": 1.0, "m": 60.0, "min": 60.0,
               "h": 3600.0, "hr": 3600.0}


def timespan_s(text: str) -> float:
    """A systemd time span ("10s", "5min 20s", "100ms", bare seconds) in seconds."""
    parts = re.findall(r"(\d+(?:\.\d+)?)\s*([a-z]*)", text)
    assert parts and "".join(n + u for n, u in parts) == text.replace(" ", ""), text
    return sum(float(n) * _SPAN_UNITS[u or "s"] for n, u in parts)


def commands(unit: Unit) -> list[tuple[str, str]]:
    """(key, executable) of every Exec*= line, without the special prefixes (-@:+!)."""
    found = []
    for key in EXEC_KEYS:
        for value in unit.get("Service", {}).get(key, []):
            if value:
                found.append((key, value.split()[0].lstrip("-@:+!|")))
    return found


# -- systemd-analyze verify ----------------------------------------------------------------------


def _verifiable_copies(tmp_path: Path) -> Path:
    """The units copied into one directory (so that they find each other), with
    /usr/bin/roadfriction replaced by a stub where it is not installed."""
    out = tmp_path / "units"
    out.mkdir()
    stub = tmp_path / "bin" / "roadfriction"
    stub.parent.mkdir()
    stub.write_text("#!/bin/sh\nexit 0\n")
    stub.chmod(0o755)
    installed = os.access(INSTALLED_EXE, os.X_OK)
    for src in sorted(UNIT_DIR.glob("*.service")):
        text = src.read_text(encoding="utf-8")
        if not installed:
            text = text.replace(f"={INSTALLED_EXE} ", f"={stub} ")
        (out / src.name).write_text(text, encoding="utf-8")
    return out


@needs_systemd_analyze
@pytest.mark.parametrize(
    "unit", ["roadfriction.service", "roadfriction-can@.service", "roadfriction-can@can0.service"]
)
def test_systemd_analyze_verify_is_clean(unit: str, tmp_path: Path) -> None:
    assert SYSTEMD_ANALYZE is not None
    units = _verifiable_copies(tmp_path)
    proc = subprocess.run(
        [SYSTEMD_ANALYZE, "verify", str(units / unit)],
        capture_output=True, text=True, timeout=120, cwd=units,
    )
    print(f"systemd-analyze verify {unit}: exit {proc.returncode}, stderr {proc.stderr!r}")
    problems = [
        line for line in proc.stderr.splitlines()
        if line.strip() and not line.startswith(HOST_UNIT_PREFIXES)
    ]
    assert not problems, "\n".join(problems)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("path", [SERVICE, LINK_TEMPLATE], ids=lambda p: p.name)
def test_every_command_the_units_run_exists(path: Path) -> None:
    for key, exe in commands(parse_unit(path)):
        assert exe.startswith("/"), f"{path.name} {key}={exe}: use an absolute path"
        if exe == INSTALLED_EXE:
            continue  # the package itself; installed on the gateway
        assert os.access(exe, os.X_OK), (
            f"{path.name} runs {exe} ({key}=), which this machine lacks "
            "(Debian: iproute2 for /sbin/ip, procps for /bin/kill)"
        )


# -- systemd-analyze security ---------------------------------------------------------------------


@needs_systemd_analyze
def test_security_exposure_is_low() -> None:
    assert SYSTEMD_ANALYZE is not None
    proc = subprocess.run(
        [SYSTEMD_ANALYZE, "security", "--offline=true", "--no-pager", str(SERVICE)],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    match = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", proc.stdout)
    assert match, proc.stdout
    exposure = float(match.group(1))
    open_items = [line for line in proc.stdout.splitlines() if line.startswith("✗")]
    print(f"systemd-analyze security: overall exposure {exposure}")
    print("\n".join(open_items))
    assert exposure <= MAX_EXPOSURE, proc.stdout


@needs_systemd_analyze
def test_the_mqtt_drop_in_verifies_and_opens_ip_to_the_broker_alone(tmp_path: Path) -> None:
    """``systemd/roadfriction-mqtt.conf`` as a drop-in of the service: verify stays clean, and
    ``security`` sees it (Internet sockets allowed) while the deny-all IP list stays."""
    assert SYSTEMD_ANALYZE is not None
    units = _verifiable_copies(tmp_path)
    drop_in = units / "roadfriction.service.d"
    drop_in.mkdir()
    shutil.copy(UNIT_DIR / "roadfriction-mqtt.conf", drop_in / "mqtt.conf")
    proc = subprocess.run([SYSTEMD_ANALYZE, "verify", str(units / "roadfriction.service")],
                          capture_output=True, text=True, timeout=120, cwd=units)
    problems = [line for line in proc.stderr.splitlines()
                if line.strip() and not line.startswith(HOST_UNIT_PREFIXES)]
    assert not problems and proc.returncode == 0, proc.stderr
    proc = subprocess.run([SYSTEMD_ANALYZE, "security", "--offline=true", "--no-pager",
                           "roadfriction.service"], capture_output=True, text=True,
                          timeout=120, cwd=units)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Service may allocate Internet sockets" in proc.stdout  # the drop-in was read
    assert "allow list with non-localhost entries" in proc.stdout  # deny-all, one address let
    match = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", proc.stdout)
    assert match and float(match.group(1)) <= MAX_EXPOSURE, proc.stdout
    drop = parse_unit(UNIT_DIR / "roadfriction-mqtt.conf")
    assert "AF_INET" in word_list(drop, "Service", "RestrictAddressFamilies")
    assert "IPAddressDeny" not in drop.get("Service", {})  # the unit's deny-all is kept
    # setpriority let back in for the event process's lower priority, and nothing else
    assert word_list(drop, "Service", "SystemCallFilter") == ["setpriority"]


# -- the directives the daemon relies on -----------------------------------------------------------


@pytest.fixture(scope="module")
def service_unit() -> Unit:
    return parse_unit(SERVICE)


def test_service_type_lifecycle_and_restart_policy(service_unit: Unit) -> None:
    u = service_unit
    assert last(u, "Service", "Type") == "notify"
    assert last(u, "Service", "NotifyAccess") == "main"
    assert last(u, "Service", "ExecStart").split() == [
        INSTALLED_EXE, "run", "--config", "/etc/roadfriction/config.yaml"
    ]
    assert last(u, "Service", "ExecReload").split() == ["/bin/kill", "-HUP", "$MAINPID"]
    watchdog = timespan_s(last(u, "Service", "WatchdogSec"))
    assert 0 < watchdog <= 60
    assert timespan_s(last(u, "Service", "TimeoutStartSec")) > 0
    # The daemon exits within 1 s of SIGTERM; the unit waits a little longer before SIGKILL.
    assert 1 < timespan_s(last(u, "Service", "TimeoutStopSec")) <= 10
    assert last(u, "Service", "Restart") == "on-failure"
    assert timespan_s(last(u, "Service", "RestartSec")) > 0
    # A bad configuration (EX_CONFIG) is not restarted into a loop.
    assert "78" in word_list(u, "Service", "RestartPreventExitStatus")
    assert timespan_s(last(u, "Unit", "StartLimitIntervalSec")) > 0
    assert int(last(u, "Unit", "StartLimitBurst")) >= 1


def test_exit_status_for_bad_config_is_the_one_not_restarted(service_unit: Unit) -> None:
    from service.errors import EX_CONFIG

    assert str(EX_CONFIG) in word_list(service_unit, "Service", "RestartPreventExitStatus")


def test_service_needs_no_privileges(service_unit: Unit) -> None:
    u = service_unit
    assert last(u, "Service", "DynamicUser") in TRUE
    assert word_list(u, "Service", "CapabilityBoundingSet") == []
    assert word_list(u, "Service", "AmbientCapabilities") == []
    assert last(u, "Service", "NoNewPrivileges") in TRUE
    assert sorted(word_list(u, "Service", "RestrictAddressFamilies")) == ["AF_CAN", "AF_UNIX"]
    # can0 lives in the host's network namespace: a private one would hide it.
    assert u["Service"].get("PrivateNetwork", ["no"])[-1] not in TRUE
    assert "NetworkNamespacePath" not in u["Service"]
    assert last(u, "Service", "ProtectSystem") == "strict"
    assert last(u, "Service", "MemoryDenyWriteExecute") in TRUE
    assert "@system-service" in u["Service"]["SystemCallFilter"][0].split()


def test_service_is_not_stopped_when_the_interface_goes_away(service_unit: Unit) -> None:
    # The daemon reopens its bus with back-off; BindsTo=/Requires=/Requisite=/PartOf= on the
    # interface (or the link unit bound to it) would stop it with the device instead.
    for key in ("BindsTo", "Requires", "Requisite", "PartOf"):
        for value in service_unit["Unit"].get(key, []):
            assert "sys-subsystem-net-devices" not in value and "roadfriction-can@" not in value
    assert "roadfriction-can@can0.service" in word_list(service_unit, "Unit", "After")


def test_service_directories_match_the_config_defaults(service_unit: Unit) -> None:
    u = service_unit
    files = Config().files
    state_dir = last(u, "Service", "StateDirectory")
    cache_dir = last(u, "Service", "CacheDirectory")
    config_dir = last(u, "Service", "ConfigurationDirectory")
    assert state_dir == cache_dir == config_dir == "roadfriction"
    # ProtectSystem=strict: only these directories are writable, so the defaults must be there.
    assert Path(files.state_file).parent == Path("/var/lib") / state_dir
    assert Path(files.tap_cache_dir) == Path("/var/cache") / cache_dir
    config_arg = Path(last(u, "Service", "ExecStart").split()[3])
    assert config_arg.parent == Path("/etc") / config_dir


def test_service_names_the_default_can_channel(service_unit: Unit) -> None:
    channel = Config().can.bus.channel
    assert f"roadfriction-can@{channel}.service" in word_list(service_unit, "Unit", "After")
    assert Config().can.bus.interface == "socketcan"  # AF_CAN; other interfaces need a new unit


# -- the daemon's stack inside the unit's sandbox -------------------------------------------------

_SANDBOXED_CHILD = r"""
import ctypes, ctypes.util, errno, json, mmap, os, socket, sys

spec = json.load(open(sys.argv[1]))
libc = ctypes.CDLL(None, use_errno=True)
PR_SET_NO_NEW_PRIVS, PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN = 38, 65, 1
mdwe = libc.prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN, 0, 0, 0) == 0
assert libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) == 0

class Cmp(ctypes.Structure):
    _fields_ = [("arg", ctypes.c_uint), ("op", ctypes.c_int),
                ("a", ctypes.c_uint64), ("b", ctypes.c_uint64)]

lib = ctypes.CDLL(ctypes.util.find_library("seccomp"))
lib.seccomp_init.restype = ctypes.c_void_p
lib.seccomp_init.argtypes = [ctypes.c_uint32]
lib.seccomp_rule_add_array.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int,
                                       ctypes.c_uint, ctypes.POINTER(Cmp)]
lib.seccomp_load.argtypes = [ctypes.c_void_p]
lib.seccomp_syscall_resolve_name.argtypes = [ctypes.c_char_p]
ALLOW, KILL_PROCESS = 0x7FFF0000, 0x80000000
# SystemCallErrorNumber=NAME: a filtered call fails with that errno; unset: SIGSYS kills
default = 0x00050000 | getattr(errno, spec["errno"]) if spec["errno"] else KILL_PROCESS
ctx = lib.seccomp_init(default)
for name in spec["syscalls"]:
    if name == "socket":
        continue  # allowed below for the permitted address families only
    nr = lib.seccomp_syscall_resolve_name(name.encode())
    if nr < 0:
        continue  # not on this architecture (systemd skips those too)
    assert lib.seccomp_rule_add_array(ctx, ALLOW, nr, 0, None) == 0, name
socket_nr = lib.seccomp_syscall_resolve_name(b"socket")
for family in spec["families"] if "socket" in spec["syscalls"] else []:
    # RestrictAddressFamilies=: socket() only for these families
    cmp = (Cmp * 1)(Cmp(0, 4, getattr(socket, family), 0))  # SCMP_CMP_EQ on arg 0
    assert lib.seccomp_rule_add_array(ctx, ALLOW, socket_nr, 1, cmp) == 0, family
assert lib.seccomp_load(ctx) == 0

# The harness works: W+X memory, an IP socket and a privileged call are refused.
if mdwe:
    try:
        mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        raise SystemExit("W+X mapping was allowed")
    except OSError:
        pass
try:
    socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raise SystemExit("AF_INET socket was allowed")
except OSError:
    pass
socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM).close()
print(json.dumps({"mdwe": mdwe}), flush=True)

from service.cli import main
sys.exit(main(spec["argv"]))
"""


def _expand_syscall_group(name: str, seen: set[str] | None = None) -> set[str]:
    """The system calls of a ``@group`` as systemd defines it (systemd-analyze syscall-filter)."""
    assert SYSTEMD_ANALYZE is not None
    seen = set() if seen is None else seen
    if not name.startswith("@"):
        return {name}
    if name in seen:
        return set()
    seen.add(name)
    out = subprocess.run([SYSTEMD_ANALYZE, "syscall-filter", "--no-pager", name],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    calls: set[str] = set()
    for line in out.splitlines()[1:]:
        item = line.strip()
        if item and not item.startswith("#"):
            calls |= _expand_syscall_group(item, seen)
    return calls


def _unit_syscalls(unit: Unit) -> set[str]:
    """The allow list that the unit's SystemCallFilter= lines give (first one an allow list)."""
    lines = unit["Service"]["SystemCallFilter"]
    assert not lines[0].startswith("~"), "expected an allow list first"
    allowed: set[str] = set()
    for value in lines:
        deny = value.startswith("~")
        names = set()
        for item in value.lstrip("~").split():
            names |= _expand_syscall_group(item)
        allowed = allowed - names if deny else allowed | names
    return allowed


@needs_systemd_analyze
@pytest.mark.skipif(ctypes.util.find_library("seccomp") is None,
                    reason="libseccomp is not installed (Debian: libseccomp2)")
def test_daemon_stack_runs_inside_the_unit_sandbox(service_unit: Unit, tmp_path: Path) -> None:
    """Replay a drive with a filter design (a tap-cache miss: numpy, cvxpy, clarabel) and a
    state write under the unit's SystemCallFilter=, SystemCallErrorNumber=EPERM,
    RestrictAddressFamilies= and MemoryDenyWriteExecute= (as the kernel's PR_SET_MDWE).

    Without SystemCallErrorNumber=EPERM this fails: numpy's OpenBLAS calls mbind() (@resources)
    at import, and the default action of the filter kills the process."""
    config = tmp_path / "config.yaml"
    config.write_text(
        "schema_version: 1\n"
        "estimator:\n  differentiator: {length: 44}\n"  # not the shipped design: solved here
        f"files: {{state_file: {tmp_path}/state/cal.json, tap_cache_dir: {tmp_path}/taps}}\n"
    )
    (tmp_path / "state").mkdir()
    state = tmp_path / "state" / "cal.json"
    spec = {
        "syscalls": sorted(_unit_syscalls(service_unit)),
        "families": word_list(service_unit, "Service", "RestrictAddressFamilies"),
        "errno": service_unit["Service"].get("SystemCallErrorNumber", [""])[-1],
        "argv": ["replay", str(REPO / "examples" / "two_surfaces.log"), "--config", str(config),
                 "--save-state", str(state), "--no-progress"],
    }
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(json.dumps(spec))
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", _SANDBOXED_CHILD, str(spec_file)],
        capture_output=True, text=True, timeout=300, cwd=REPO, env=env,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    header = json.loads(proc.stdout.splitlines()[0])
    print(f"sandboxed replay ok; W^X enforced by PR_SET_MDWE: {header['mdwe']}")
    assert "maneuvers 5" in proc.stdout
    assert state.is_file() and list((tmp_path / "taps").glob("*.json"))


# -- the interface set-up --------------------------------------------------------------------------


def test_link_template_configures_and_follows_the_device() -> None:
    u = parse_unit(LINK_TEMPLATE)
    device = "sys-subsystem-net-devices-%i.device"
    assert word_list(u, "Unit", "BindsTo") == [device]
    assert device in word_list(u, "Unit", "After")
    assert last(u, "Service", "Type") == "oneshot"
    assert last(u, "Service", "RemainAfterExit") in TRUE
    start = [v.split() for v in u["Service"]["ExecStart"]]
    assert start == [
        ["/sbin/ip", "link", "set", "%I", "type", "can", "bitrate", "500000", "restart-ms", "100"],
        ["/sbin/ip", "link", "set", "%I", "up"],
    ]
    assert device in word_list(u, "Install", "WantedBy")


# The [CAN] keys of systemd.network(5) as of systemd 252.
CAN_KEYS = {
    "BitRate", "SamplePoint", "TimeQuantaNSec", "PropagationSegment", "PhaseBufferSegment1",
    "PhaseBufferSegment2", "SyncJumpWidth", "DataBitRate", "DataSamplePoint",
    "DataTimeQuantaNSec", "DataPropagationSegment", "DataPhaseBufferSegment1",
    "DataPhaseBufferSegment2", "DataSyncJumpWidth", "FDMode", "FDNonISO", "RestartSec",
    "Termination", "TripleSampling", "BusErrorReporting", "ListenOnly", "Loopback", "OneShot",
    "PresumeAck", "ClassicDataLengthCode",
}


def _si(text: str) -> int:
    """networkd's BitRate= syntax: a number with an optional K/M/G suffix (base 1000)."""
    match = re.fullmatch(r"(\d+(?:\.\d+)?)([KMG]?)", text)
    assert match, text
    return round(float(match.group(1)) * {"": 1, "K": 10**3, "M": 10**6, "G": 10**9}[
        match.group(2)])


def test_network_file_has_the_can_settings_of_the_oneshot_unit() -> None:
    parser = configparser.ConfigParser(interpolation=None, comment_prefixes=("#", ";"))
    parser.optionxform = str  # type: ignore[assignment,method-assign]  # keys: case-sensitive
    parser.read_string(NETWORK.read_text(encoding="utf-8"), source=str(NETWORK))
    assert set(parser.sections()) == {"Match", "Link", "CAN"}
    assert parser["Match"]["Name"] == Config().can.bus.channel
    assert parser["Link"]["RequiredForOnline"] == "no"  # a CAN link never gets an address
    assert set(parser["CAN"]) <= CAN_KEYS, set(parser["CAN"]) - CAN_KEYS
    # The same bus parameters as roadfriction-can@.service (bitrate 500000, restart-ms 100).
    args = parse_unit(LINK_TEMPLATE)["Service"]["ExecStart"][0].split()
    assert _si(parser["CAN"]["BitRate"]) == int(args[args.index("bitrate") + 1]) == 500_000
    restart_ms = timespan_s(parser["CAN"]["RestartSec"]) * 1000
    assert round(restart_ms) == int(args[args.index("restart-ms") + 1]) == 100
