"""The compiled build of the per-sample core (``ROADFRICTION_COMPILE=1``, ``setup.py``) gives the
same bits as the pure-Python one.

The tree is copied, its core compiled by the project's own ``setup.py`` (mypyc, ~40 s), and
simulated drives of four programs are replayed by both builds through the daemon's pipeline
(``tests/bit_dump.py``: every grid sample's trace with ``repr``, every published frame, every
event; with and without the trace, so that the estimator's fast path runs too). Skipped where
the machine cannot compile (no C compiler, no Python headers, no mypyc).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DUMP = REPO / "tests" / "bit_dump.py"

# program, configuration
DRIVES = [
    ("production", "examples/production_car.yaml"),  # observer, four braked wheels, traction
    ("traction", "examples/production_car.yaml"),
    ("thesis", "config.yaml"),                      # front-left braking, free rear wheels
    ("fourwheel", "examples/four_wheel_braking.yaml"),  # a ground-speed sensor
]


def _can_compile() -> str | None:
    """Why this machine cannot build the compiled core, or ``None``."""
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(cc) is None:
        return f"no C compiler ({cc})"
    if not (Path(sysconfig.get_paths()["include"]) / "Python.h").exists():
        return "no Python headers (Python.h)"
    try:
        import mypyc  # noqa: F401
    except ImportError:
        return "mypyc (mypy) not installed"
    return None


def _run(args: list[str], *, pythonpath: Path | None, cwd: Path = REPO
         ) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return subprocess.run(args, env=env, capture_output=True, text=True, check=False, cwd=cwd)


@pytest.fixture(scope="module")
def compiled_tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the tree with the core compiled in place, as ``setup.py`` builds a wheel."""
    why = _can_compile()
    if why is not None:
        pytest.skip(f"cannot compile the core here: {why}")
    root = tmp_path_factory.mktemp("compiled")
    ignore = shutil.ignore_patterns("__pycache__", "*.so", "*.pyc")
    shutil.copytree(REPO / "service", root / "service", symlinks=True, ignore=ignore)
    shutil.copytree(REPO / "dbc", root / "dbc")
    for name in ("setup.py", "pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, root / name)
    env = dict(os.environ, ROADFRICTION_COMPILE="1")
    build = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"],
                           cwd=root, env=env, capture_output=True, text=True, timeout=900,
                           check=False)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    return root


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("drives")
    for program, _ in DRIVES:
        r = _run([sys.executable, "-m", "service", "simulate", "--scenario", program,
                  "--maneuvers", "6", "--seed", "3", "--out", str(out / f"{program}.log"),
                  "--no-progress"], pythonpath=None)
        assert r.returncode == 0, r.stderr
    return out


def test_the_listed_modules_are_the_compiled_ones(compiled_tree: Path) -> None:
    code = (
        "import importlib, sys\n"
        "from service.core import core_build\n"
        "mods = sys.argv[1:]\n"
        "print(core_build())\n"
        "for m in mods: print(importlib.import_module(m).__file__)\n"
    )
    listed = _listed_modules()
    # Run from outside both trees: `python -c` puts its working directory first on the path.
    got = _run([sys.executable, "-c", code, *listed], pythonpath=compiled_tree,
               cwd=compiled_tree.parent)
    assert got.returncode == 0, got.stderr
    build, *files = got.stdout.split("\n")[:-1]
    assert build == "compiled"
    assert len(files) == len(listed) and all(f.endswith(".so") for f in files), files
    pure = _run([sys.executable, "-c", code, *listed], pythonpath=None, cwd=compiled_tree.parent)
    assert pure.stdout.split("\n")[0] == "pure Python"


def _listed_modules() -> list[str]:
    """``setup.py``'s COMPILED_MODULES as module names."""
    text = (REPO / "setup.py").read_text()
    body = text.split("COMPILED_MODULES = [", 1)[1].split("]", 1)[0]
    paths = [line.strip().strip('",') for line in body.splitlines()
             if line.strip() and not line.strip().startswith("#")]
    return [p.removesuffix(".py").replace("/", ".") for p in paths]


@pytest.mark.parametrize(("program", "config"), DRIVES)
def test_the_compiled_core_gives_the_same_bits(compiled_tree: Path, drives: Path, program: str,
                                               config: str) -> None:
    log = drives / f"{program}.log"
    pure = _run([sys.executable, str(DUMP), str(log), config], pythonpath=None)
    fast = _run([sys.executable, str(DUMP), str(log), config], pythonpath=compiled_tree)
    assert pure.returncode == 0, pure.stderr
    assert fast.returncode == 0, fast.stderr
    head, _, pure_out = pure.stdout.partition("\n")
    fast_head, _, fast_out = fast.stdout.partition("\n")
    assert (head, fast_head) == ("# core: pure Python", "# core: compiled")
    lines = pure_out.splitlines()
    # Something to compare: grid samples, published frames and events in both passes.
    assert sum(line.startswith("T ") for line in lines) > 1000
    assert sum(line.startswith("F ") for line in lines) > 500
    assert sum(line.startswith("E ") for line in lines) >= 12
    if fast_out != pure_out:
        other = fast_out.splitlines()
        diff = next((i for i, (a, b) in enumerate(zip(lines, other, strict=False)) if a != b),
                    min(len(lines), len(other)) - 1)
        pytest.fail(f"{program}: the builds differ first at line {diff + 2}:\n"
                    f"pure     {lines[diff][:300]}\ncompiled {other[diff][:300]}")


def test_a_bad_compile_flag_is_refused() -> None:
    env = dict(os.environ, ROADFRICTION_COMPILE="maybe")
    r = subprocess.run([sys.executable, "setup.py", "--version"], cwd=REPO, env=env,
                       capture_output=True, text=True, check=False)
    assert r.returncode != 0
    assert "ROADFRICTION_COMPILE='maybe': expected 1 (compile) or 0 (pure Python)" in r.stderr


def test_an_editable_compiled_install_is_refused() -> None:
    """``pip install -e`` runs setuptools' ``editable_wheel``: compiled modules would land beside
    the sources and shadow every later edit, so the build says so instead (before any file is
    written)."""
    env = dict(os.environ, ROADFRICTION_COMPILE="1")
    r = subprocess.run([sys.executable, "setup.py", "editable_wheel"], cwd=REPO, env=env,
                       capture_output=True, text=True, check=False)
    assert r.returncode != 0
    assert "ROADFRICTION_COMPILE=1 is for a regular install" in r.stderr
    assert not list((REPO / "service").rglob("*.so"))
