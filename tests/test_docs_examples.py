"""Every command example in README.md and docs/ runs and prints what the page says it prints.

The examples are fenced code blocks in which a line starting with ``$ `` is a command and the
lines after it, up to the next ``$ `` line or the end of the block, are what it prints (standard
output and standard error together, as on a terminal). A command continues on the next line
after a trailing ``\\``, and a here-document (``<<'EOF'``) takes the lines up to its terminator.

How a page's command is run:

- from the repository root with ``bash -c``, one command at a time, the blocks of one page in
  page order (a later block may use what an earlier one wrote);
- ``.venv/bin/`` means the bin directory of the interpreter running the tests
  (``sys.executable``), a leading ``roadfriction`` means ``python -m service``, and the
  repository is first on ``PYTHONPATH``;
- ``/tmp/`` means a fresh directory of the page's own, in the command and in its output, so
  pages and test runs do not share files;
- a block with a command that reads the RAV4 recording (``../shared/data/comma2k19-rav4/``, also
  through ``examples/toyota_rav4.yaml``, whose DBC is there) is skipped when that folder is
  absent, and one that uses ``systemd-analyze``, ``jq`` or
  ``log2long`` when that program is not installed.

What may differ, the one marker: ``…`` (U+2026) in an expected line matches any text within
that line (timings, throughput, a machine's absolute path), and a line that is only ``…``
matches any number of lines (an elided middle of a long output). Everything else must match
exactly, trailing blanks aside.

What is not run: a block whose info string has the word ``no-run`` (`````console no-run``,
`````sh no-run``): commands that need a car bus, root, systemd as PID 1, the VM, or that run for
longer than a test should (benchmarks). A block tagged ``sh``/``bash``/``shell``/``console``
or holding a ``$`` line must be one or the other — runnable as above, or marked — so an example
nobody checks cannot appear unnoticed. Commands in any block, and benchmark usage lines in
``benchmarks/*.py``, name the project's interpreter (``.venv/bin/python``), never a bare
``python`` that may be another one.

The ``# $ command`` lines in the comments of ``systemd/*.service`` run too (they say how to
check the unit); they must exit 0 with nothing on standard error.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
SHELL_INFOS = {"sh", "bash", "shell", "console"}
RAV4 = "../shared/data/comma2k19-rav4/"
RAV4_READERS = (RAV4, "examples/toyota_rav4.yaml")
"""What in a command reads the RAV4 recording: its folder, or the configuration that maps it."""
ANY = "…"
TIMEOUT_S = 60
# Programs outside the venv that some examples use (packages systemd, jq, can-utils).
OPTIONAL_TOOLS = ("systemd-analyze", "jq", "log2long")

FENCE = re.compile(r"^(?P<indent> *)(?P<fence>```+|~~~+)(?P<info>.*)$")
HEREDOC = re.compile(r"<<-?\s*'?\"?(?P<word>\w+)'?\"?")


@dataclasses.dataclass(frozen=True)
class Block:
    """One fenced code block: its page, first content line (1-based), info words, lines."""

    page: Path
    line: int
    info: tuple[str, ...]
    lines: tuple[str, ...]

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(REPO)}:{self.line}"

    @property
    def no_run(self) -> bool:
        return "no-run" in self.info

    @property
    def has_prompt(self) -> bool:
        return any(line.startswith("$ ") for line in self.lines)

    @property
    def is_shell(self) -> bool:
        return self.has_prompt or bool(self.info and self.info[0] in SHELL_INFOS)


@dataclasses.dataclass(frozen=True)
class Example:
    """One ``$`` command of a block and the lines it is documented to print."""

    block: Block
    line: int
    command: str
    expected: tuple[str, ...]

    @property
    def where(self) -> str:
        return f"{self.block.page.relative_to(REPO)}:{self.line}"


def fenced_blocks(page: Path) -> list[Block]:
    """The fenced code blocks of a Markdown page, dedented by their fence's indent."""
    blocks: list[Block] = []
    text = page.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(text):
        m = FENCE.match(text[i])
        if not m:
            i += 1
            continue
        indent, fence = len(m["indent"]), m["fence"]
        start, body = i + 1, []
        i += 1
        while i < len(text) and not text[i].strip().startswith(fence):
            line = text[i]
            body.append(line[indent:] if line[:indent].strip() == "" else line)
            i += 1
        blocks.append(Block(page, start + 1, tuple(m["info"].split()), tuple(body)))
        i += 1
    return blocks


def examples(block: Block) -> list[Example]:
    """The ``$`` commands of a block with their expected output (continuations joined)."""
    out: list[Example] = []
    lines = block.lines
    i = 0
    while i < len(lines):
        if not lines[i].startswith("$ "):
            raise AssertionError(f"{block.where}: output line before any `$ ` command: "
                                 f"{lines[i]!r}")
        first = i
        command = [lines[i][2:]]
        i += 1
        while command[-1].endswith("\\") and i < len(lines):
            command.append(lines[i])
            i += 1
        here = HEREDOC.search(command[0])
        if here:
            while i < len(lines):
                command.append(lines[i])
                i += 1
                if command[-1] == here["word"]:
                    break
        expected = []
        while i < len(lines) and not lines[i].startswith("$ "):
            expected.append(lines[i])
            i += 1
        out.append(Example(block, block.line + first, "\n".join(command), tuple(expected)))
    return out


ALL_BLOCKS = [b for page in PAGES for b in fenced_blocks(page)]
RUNNABLE = [b for b in ALL_BLOCKS if b.is_shell and not b.no_run]


def expected_pattern(expected: list[str]) -> re.Pattern[str]:
    """A regex for the expected lines: ``…`` within a line = any text; a ``…`` line = any lines."""
    parts = []
    for line in expected:
        if line.strip() == ANY:
            parts.append(r"(?:[^\n]*\n)*?")
        else:
            parts.append(".*?".join(re.escape(p) for p in line.rstrip().split(ANY)) + r"\n")
    return re.compile("".join(parts))


def strip_blank_tail(lines: list[str]) -> list[str]:
    lines = [line.rstrip() for line in lines]
    while lines and not lines[-1]:
        lines.pop()
    return lines


def shell_command(command: str, tmp: Path) -> str:
    """The page's command as run here: the test's venv, ``python -m service``, a private /tmp."""
    bindir = Path(sys.executable).parent
    command = command.replace("/tmp/", f"{tmp}/")
    command = command.replace(".venv/bin/", f"{bindir}/")
    return re.sub(r"^roadfriction\b", f"{bindir}/python -m service", command)


@pytest.fixture(scope="session")
def matplotlib_config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A matplotlib config directory whose font cache exists: a user's first plot ever logs
    "generated new fontManager", which is not what the pages document."""
    path = tmp_path_factory.mktemp("matplotlib")
    subprocess.run([sys.executable, "-c", "import matplotlib.font_manager"], check=True,
                   env=dict(os.environ, MPLCONFIGDIR=str(path)), capture_output=True)
    return path


def run_example(example: Example, tmp: Path, mpl: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO), LC_ALL="C.UTF-8", MPLCONFIGDIR=str(mpl))
    env.pop("PYTHONUNBUFFERED", None)
    started = time.monotonic()
    proc = subprocess.run(
        ["bash", "-c", shell_command(example.command, tmp)], cwd=REPO, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=TIMEOUT_S,
    )
    print(f"{example.where}: {time.monotonic() - started:.1f} s")
    got = strip_blank_tail(proc.stdout.replace(f"{tmp}/", "/tmp/").splitlines())
    want = strip_blank_tail(list(example.expected))
    if not expected_pattern(want).fullmatch("".join(f"{line}\n" for line in got)):
        raise AssertionError(
            f"{example.where}: `{example.command.splitlines()[0]}` prints something else\n"
            "--- the page says\n" + "\n".join(want) + "\n--- it prints\n" + "\n".join(got)
        )


@pytest.mark.parametrize("page", sorted({b.page for b in RUNNABLE}),
                         ids=lambda p: str(p.relative_to(REPO)))
def test_page_examples_print_what_the_page_says(page: Path, tmp_path: Path,
                                                matplotlib_config: Path) -> None:
    blocks = [b for b in RUNNABLE if b.page == page]
    failures = []
    for block in blocks:
        text = "\n".join(e.command for e in examples(block))
        if any(r in text for r in RAV4_READERS) and not (REPO / RAV4).is_dir():
            continue  # the block reads the RAV4 minute, absent here
        if any(re.search(rf"\b{tool}\b", text) and shutil.which(tool) is None
               for tool in OPTIONAL_TOOLS):
            continue  # a system tool the block uses is not installed here
        for example in examples(block):
            try:
                run_example(example, tmp_path, matplotlib_config)
            except AssertionError as exc:
                failures.append(str(exc))
    assert not failures, "\n\n".join(failures)


def test_the_pages_hold_examples() -> None:
    """The extraction itself finds the examples (a broken parser would pass every page)."""
    pages = {b.page.relative_to(REPO).as_posix() for b in RUNNABLE}
    assert {"README.md", "docs/can.md", "docs/security.md"} <= pages
    assert sum(len(examples(b)) for b in RUNNABLE) >= 30


def test_every_shell_block_is_runnable_or_marked_no_run() -> None:
    unmarked = [
        f"{b.where}: `{b.lines[0] if b.lines else ''}`" for b in ALL_BLOCKS
        if b.is_shell and not b.no_run and not b.has_prompt
    ]
    assert not unmarked, (
        "command blocks that are neither examples (`$ command` + output) nor marked "
        "`no-run`:\n" + "\n".join(unmarked)
    )
    for block in RUNNABLE:
        assert examples(block), block.where  # output before a command fails inside


def test_no_example_pipes_into_head() -> None:
    """``| head`` closes the pipe while the writer may still write: what the writer then
    prints (cantools: ``error: [Errno 32] Broken pipe``) depends on timing. ``sed -n 1,Np``
    reads to the end and shows the same lines."""
    piped = [f"{e.where}: {e.command}" for b in RUNNABLE for e in examples(b)
             if re.search(r"\|\s*head\b", e.command)]
    assert not piped, "\n".join(piped)


BARE_PYTHON = re.compile(r"(?<![\w./-])python3?(?= )")


def test_commands_name_the_venv_interpreter() -> None:
    """A bare ``python`` may be another interpreter without the project installed."""
    bad = []
    for block in ALL_BLOCKS:
        if not block.is_shell:
            continue
        for n, line in enumerate(block.lines):
            if BARE_PYTHON.search(line.lstrip("$ ")):
                bad.append(f"{block.where.rsplit(':', 1)[0]}:{block.line + n}: {line.strip()}")
    for page in PAGES:
        for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
            if re.search(r"(?<![\w./-])python3? benchmarks/", line):
                bad.append(f"{page.relative_to(REPO)}:{n}: {line.strip()}")
    for script in sorted((REPO / "benchmarks").glob("*.py")):
        for n, line in enumerate(script.read_text(encoding="utf-8").splitlines(), 1):
            if re.search(r"(?<![\w./-])python3? benchmarks/", line):
                bad.append(f"{script.relative_to(REPO)}:{n}: {line.strip()}")
    assert not bad, "use .venv/bin/python:\n" + "\n".join(bad)


def test_the_markers_are_understood() -> None:
    """The comparison itself: ``…`` in a line and as a line, and a real difference caught."""
    assert expected_pattern(["took … s", "…", "end"]).fullmatch("took 0.11 s\na\nb\nend\n")
    assert expected_pattern(["a", "…", "b"]).fullmatch("a\nb\n")
    assert not expected_pattern(["took … s", "end"]).fullmatch("took 1 s\nend!\n")
    assert not expected_pattern(["exit 0"]).fullmatch("exit 0\nTraceback\n")
    block = Block(REPO / "README.md", 10, ("console",),
                  ("$ printf 'a \\", "b\\n'", "a b", "$ cat <<'EOF'", "x", "EOF", "x"))
    got = examples(block)
    assert [(e.line, e.command, e.expected) for e in got] == [
        (10, "printf 'a \\\nb\\n'", ("a b",)), (13, "cat <<'EOF'\nx\nEOF", ("x",)),
    ]


UNIT_COMMAND = re.compile(r"^#\s+\$ (?P<command>.+)$")


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="the units' check commands need systemd-analyze")
@pytest.mark.parametrize("unit", sorted((REPO / "systemd").glob("*.service")),
                         ids=lambda p: p.name)
def test_unit_header_check_commands_work_as_written(unit: Path, tmp_path: Path) -> None:
    commands = [m["command"] for line in unit.read_text(encoding="utf-8").splitlines()
                if (m := UNIT_COMMAND.match(line))]
    assert commands, f"{unit.name}: no `#   $ command` line saying how to check it"
    for command in commands:
        proc = subprocess.run(["bash", "-c", command.replace("/tmp/", f"{tmp_path}/")],
                              cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S)
        assert proc.returncode == 0 and not proc.stderr.strip(), (
            f"{unit.name}: `{command}`: exit {proc.returncode}\n{proc.stderr}"
        )
