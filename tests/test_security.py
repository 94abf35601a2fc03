"""Security checks that run on the host in CI (docs/security.md): fast, no VM, no network.

- A static check (``ast``, not grep) over every ``.py`` in ``service/``: no deserialiser that
  runs code (pickle and friends, ``marshal``, ``shelve``), no ``eval``/``exec``/``compile``,
  no unsafe YAML loading, no shell, no ``numpy.load(allow_pickle=True)``, no import of a module
  named by data. Every hit is reported as ``file:line: rule: what``; the checker itself is
  tested on a bad snippet so that it is known to fail.
- The third-party modules ``service/`` imports are declared in ``pyproject.toml``: those
  imported when a module is imported come from ``[project].dependencies``; those imported
  inside functions (matplotlib) may also come from an optional extra other than ``test``
  (scipy is a known exception, see :data:`KNOWN_UNDECLARED`).
- File permissions: the calibration state file is 0600 whatever the umask; the tap cache
  writes 0600 files in a 0700 directory and ``taps.json`` 0644; a world-writable config is
  used, with one warning.

The exposure figure of ``systemd-analyze security`` is checked by
``tests/test_systemd_units.py::test_security_exposure_is_low``; the listening sockets by the VM
test. Neither is repeated here.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import functools
import logging
import os
import re
import stat
import sys
import tomllib
from collections.abc import Iterator, Mapping
from importlib.metadata import packages_distributions, requires
from pathlib import Path

import pytest

from conftest import REPO
from service.config import DifferentiatorConfig
from service.core.ofd import OFDDesign
from service.io.config_file import load_config
from service.io.state_file import load_state, write_state
from service.io.tap_cache import TapCache, packaged_designs, save_packaged

SERVICE = REPO / "service"
PYPROJECT = REPO / "pyproject.toml"

# -- the static check ---------------------------------------------------------------------------

PICKLE_MODULES = frozenset(
    {"pickle", "cPickle", "_pickle", "marshal", "shelve", "dill", "cloudpickle", "joblib"}
)
"""Deserialisers that can run code chosen by whoever wrote the bytes."""
CODE_BUILTINS = frozenset({"eval", "exec", "compile"})
YAML_UNSAFE_NAMES = frozenset({
    "unsafe_load", "unsafe_load_all", "full_load", "full_load_all",
    "Loader", "UnsafeLoader", "FullLoader", "CLoader", "CUnsafeLoader", "CFullLoader",
})
YAML_SAFE_LOADERS = frozenset({"yaml.SafeLoader", "yaml.CSafeLoader", "yaml.BaseLoader",
                               "yaml.CBaseLoader"})
SUBPROCESS_ALWAYS_SHELL = frozenset({"subprocess.getoutput", "subprocess.getstatusoutput"})
OS_SHELL = frozenset({"os.system", "os.popen"})
DYNAMIC_IMPORTS = frozenset({"importlib.import_module", "__import__", "importlib.__import__"})
CODE_LOADERS = frozenset({
    "importlib.util.spec_from_file_location", "importlib.util.spec_from_loader",
    "importlib.machinery.SourceFileLoader", "runpy.run_path", "runpy.run_module",
})
"""Run the code of a file or module given at run time, whatever the argument."""

RULES = ("pickle", "eval", "yaml", "shell", "numpy-pickle", "dynamic-import")


@dataclasses.dataclass(frozen=True)
class Finding:
    """One hit of the static check."""

    path: str
    line: int
    rule: str
    what: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.rule}: {self.what}"


class _Checker(ast.NodeVisitor):
    """Walks one module; names are resolved through its imports (``import numpy as np``,
    ``from os import system``) so that an alias does not hide a call."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.aliases: dict[str, str] = {}
        self.findings: list[Finding] = []
        # names bound by an enclosing ``for NAME in ("literal", ...)``: constants, not data
        self.literal_loop_names: list[str] = []

    def _hit(self, node: ast.AST, rule: str, what: str) -> None:
        self.findings.append(Finding(self.path, getattr(node, "lineno", 0), rule, what))

    def qualname(self, node: ast.expr) -> str | None:
        """Dotted name of a Name/Attribute chain, with import aliases resolved."""
        if isinstance(node, ast.Name):
            return self.aliases.get(node.id, node.id)
        if isinstance(node, ast.Attribute):
            base = self.qualname(node.value)
            return f"{base}.{node.attr}" if base is not None else None
        return None

    # imports: record aliases, flag the forbidden modules
    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self.aliases[alias.asname or alias.name.split(".")[0]] = (
                alias.name if alias.asname else alias.name.split(".")[0]
            )
            self._check_module(node, alias.name)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        module = node.module or ""
        if node.level == 0:
            self._check_module(node, module)
        for alias in node.names:
            full = f"{module}.{alias.name}" if module else alias.name
            self.aliases[alias.asname or alias.name] = full
            if node.level == 0:
                self._check_module(node, full)
                self._check_name(node, full)

    def _check_module(self, node: ast.AST, module: str) -> None:
        if module.split(".")[0] in PICKLE_MODULES:
            self._hit(node, "pickle", f"imports {module}")

    def _check_name(self, node: ast.AST, name: str) -> None:
        """A reference to a dangerous object (``eval``, ``yaml.FullLoader``, ``from os import
        system``), whether it is called here or passed on."""
        if name in CODE_BUILTINS or name in {f"builtins.{b}" for b in CODE_BUILTINS}:
            self._hit(node, "eval", f"uses {name}")
        head, _, tail = name.rpartition(".")
        if head == "yaml" and tail in YAML_UNSAFE_NAMES:
            self._hit(node, "yaml", f"uses {name}")
        if name in OS_SHELL | SUBPROCESS_ALWAYS_SHELL:
            self._hit(node, "shell", f"uses {name}")
        if name in CODE_LOADERS:
            self._hit(node, "dynamic-import", f"uses {name}")

    def visit_Name(self, node: ast.Name) -> None:
        self._check_name(node, self.aliases.get(node.id, node.id))

    def visit_Attribute(self, node: ast.Attribute) -> None:
        name = self.qualname(node)
        if name is not None:
            self._check_name(node, name)
        self.generic_visit(node)

    def visit_For(self, node: ast.For) -> None:
        literal = (
            isinstance(node.target, ast.Name)
            and isinstance(node.iter, ast.Tuple | ast.List | ast.Set)
            and all(isinstance(e, ast.Constant) and isinstance(e.value, str)
                    for e in node.iter.elts)
        )
        if literal:
            assert isinstance(node.target, ast.Name)
            self.literal_loop_names.append(node.target.id)
        self.generic_visit(node)
        if literal:
            self.literal_loop_names.pop()

    def visit_Call(self, node: ast.Call) -> None:
        name = self.qualname(node.func)
        if name is not None:
            self._check_call(node, name)
        self.generic_visit(node)

    def _check_call(self, node: ast.Call, name: str) -> None:
        keywords = {k.arg: k.value for k in node.keywords if k.arg is not None}
        if name in {"yaml.load", "yaml.load_all"}:
            loader = keywords.get("Loader", node.args[1] if len(node.args) > 1 else None)
            loader_name = self.qualname(loader) if isinstance(loader, ast.expr) else None
            if loader_name not in YAML_SAFE_LOADERS:
                self._hit(node, "yaml", f"{name}() without SafeLoader")
        elif name.startswith("subprocess.") and "shell" in keywords:
            shell = keywords["shell"]
            if not (isinstance(shell, ast.Constant) and shell.value is False):
                self._hit(node, "shell", f"{name}(shell={ast.unparse(shell)})")
        elif name in {"numpy.load", "numpy.lib.npyio.load"} and "allow_pickle" in keywords:
            value = keywords["allow_pickle"]
            if not (isinstance(value, ast.Constant) and value.value is False):
                self._hit(node, "numpy-pickle", f"{name}(allow_pickle={ast.unparse(value)})")
        elif name in DYNAMIC_IMPORTS:
            arg = node.args[0] if node.args else keywords.get("name")
            constant = isinstance(arg, ast.Constant) and isinstance(arg.value, str)
            loop_literal = isinstance(arg, ast.Name) and arg.id in self.literal_loop_names
            if not (constant or loop_literal):
                shown = ast.unparse(arg) if arg is not None else ""
                self._hit(node, "dynamic-import", f"{name}({shown}): a module named by data")


def check_source(source: str, path: str = "<string>") -> list[Finding]:
    """Every finding of the static check in one module's source."""
    checker = _Checker(path)
    checker.visit(ast.parse(source, filename=path))
    return sorted(set(checker.findings), key=lambda f: (f.path, f.line, f.rule, f.what))


def service_sources() -> list[Path]:
    """Every .py file of the package."""
    files = sorted(SERVICE.rglob("*.py"))
    assert len(files) > 40, files  # the glob found the package
    return files


def test_service_has_no_code_running_deserialiser_eval_shell_or_data_import() -> None:
    findings = [
        finding
        for path in service_sources()
        for finding in check_source(path.read_text(encoding="utf-8"),
                                    str(path.relative_to(REPO)))
    ]
    assert not findings, "\n".join(map(str, findings))


BAD_SNIPPET = '''\
import pickle
import cPickle as cp
from marshal import loads
import shelve, dill
import yaml
import yaml as y
import numpy as np
import subprocess
import os
from os import system as run_it
from importlib import import_module
import importlib
import builtins

eval("1 + 1")
exec(text)
compile(text, "f", "exec")
builtins.eval(text)
yaml.load(text)
y.load(text, Loader=y.FullLoader)
yaml.load(text, yaml.Loader)
yaml.unsafe_load(text)
from yaml import full_load
subprocess.run(cmd, shell=True)
subprocess.Popen(cmd, shell=flag)
subprocess.getoutput(cmd)
os.system(cmd)
os.popen(cmd)
run_it(cmd)
np.load(path, allow_pickle=True)
import_module(config.backend)
importlib.import_module("a." + name)
__import__(name)
importlib.util.spec_from_file_location("m", path)
'''
"""One hit per line from line 1 (except plain ``import yaml``/``numpy``/… lines)."""

EXPECTED_BAD = {
    1: "pickle", 2: "pickle", 3: "pickle", 4: "pickle",
    10: "shell",
    15: "eval", 16: "eval", 17: "eval", 18: "eval",
    19: "yaml", 20: "yaml", 21: "yaml", 22: "yaml", 23: "yaml",
    24: "shell", 25: "shell", 26: "shell", 27: "shell", 28: "shell", 29: "shell",
    30: "numpy-pickle",
    31: "dynamic-import", 32: "dynamic-import", 33: "dynamic-import", 34: "dynamic-import",
}

GOOD_SNIPPET = '''\
import importlib
import re
import subprocess
import numpy as np
import yaml

yaml.safe_load(text)
yaml.load(text, Loader=yaml.SafeLoader)
yaml.SafeLoader(text).get_single_node()
subprocess.run(["ip", "link"], shell=False, check=True)
subprocess.run(["ip", "link"])
np.load(path)
np.load(path, allow_pickle=False)
re.compile("x")
importlib.import_module("matplotlib.figure")
for name in ("matplotlib.figure", "matplotlib.backends.backend_agg"):
    importlib.import_module(name)
'''


def test_checker_flags_every_rule_on_a_bad_snippet() -> None:
    findings = check_source(BAD_SNIPPET, "bad.py")
    print("\n".join(map(str, findings)))
    by_line: dict[int, set[str]] = {}
    for f in findings:
        by_line.setdefault(f.line, set()).add(f.rule)
    assert {line: rules for line, rules in by_line.items()} == {
        line: {rule} for line, rule in EXPECTED_BAD.items()
    }
    assert set(EXPECTED_BAD.values()) == set(RULES)
    assert str(findings[0]) == "bad.py:1: pickle: imports pickle"


def test_checker_passes_the_safe_forms() -> None:
    assert check_source(GOOD_SNIPPET, "good.py") == []


def test_checker_reports_file_and_line(tmp_path: Path) -> None:
    bad = tmp_path / "mod.py"
    bad.write_text("x = 1\n\ndef f(s):\n    return eval(s)\n")
    (finding,) = check_source(bad.read_text(), str(bad))
    assert str(finding) == f"{bad}:4: eval: uses eval"


# -- imported modules vs declared dependencies -----------------------------------------------------


def _norm(name: str) -> str:
    """A distribution name normalised as in PEP 503."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirement_name(spec: str) -> str:
    match = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", spec)
    assert match, spec
    return _norm(match.group(1))


def declared_distributions() -> tuple[set[str], set[str]]:
    """(``[project].dependencies``, every optional extra except ``test``), normalised names."""
    project = tomllib.loads(PYPROJECT.read_text(encoding="utf-8"))["project"]
    core = {_requirement_name(s) for s in project["dependencies"]}
    extras = {
        _requirement_name(s)
        for extra, specs in project.get("optional-dependencies", {}).items()
        if extra != "test"
        for s in specs
    }
    return core, extras


def _in_function_or_type_checking(parents: list[ast.AST]) -> bool:
    for node in parents:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            return True
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            return True
    return False


def _imports(tree: ast.AST) -> Iterator[tuple[ast.Import | ast.ImportFrom, bool]]:
    """(import statement, deferred: inside a function or ``if TYPE_CHECKING``)."""
    def walk(node: ast.AST,
             parents: list[ast.AST]) -> Iterator[tuple[ast.Import | ast.ImportFrom, bool]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import | ast.ImportFrom):
                yield child, _in_function_or_type_checking(parents)
            yield from walk(child, [*parents, child])
    yield from walk(tree, [])


def third_party_imports() -> dict[str, list[tuple[str, bool]]]:
    """{top-level module: [(file:line, deferred), ...]} over service/, stdlib and first party
    left out."""
    found: dict[str, list[tuple[str, bool]]] = {}
    for path in service_sources():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node, deferred in _imports(tree):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    continue  # relative: first party
                names = [node.module or ""]
            else:
                names = [alias.name for alias in node.names]
            for name in names:
                top = name.split(".")[0]
                if top in sys.stdlib_module_names or top in {"service", "__future__"}:
                    continue
                where = f"{path.relative_to(REPO)}:{node.lineno}"
                found.setdefault(top, []).append((where, deferred))
    return found


@functools.cache
def _module_distributions() -> Mapping[str, list[str]]:
    return packages_distributions()  # scans every installed distribution: ~1 s


def _distributions_of(module: str) -> set[str]:
    """The installed distributions that provide a top-level module (``yaml`` → PyYAML)."""
    return {_norm(d) for d in _module_distributions().get(module, [])} or {_norm(module)}


KNOWN_UNDECLARED: dict[str, tuple[str, str]] = {}
"""Undeclared third-party imports known and tolerated: {module: (the declared distribution
that requires it, the only file that may import it)}; each must be deferred."""


def _requires(dist: str) -> set[str]:
    """Normalised names of a distribution's unconditional requirements (no extras)."""
    found = set()
    for spec in requires(dist) or []:
        name, _, marker = spec.partition(";")
        if "extra" not in marker:
            found.add(_requirement_name(name))
    return found


Imports = dict[str, list[tuple[str, bool]]]


def import_problems(imports: Imports, core: set[str], extras: set[str],
                    known: dict[str, tuple[str, str]]) -> list[str]:
    """What is wrong with ``imports`` ({module: [(file:line, deferred)]}) given the declared
    distributions: undeclared modules, optional ones imported at module level, and entries of
    ``known`` that are wrong or no longer needed. Prints one line per module."""
    problems = []
    for module, places in sorted(imports.items()):
        dists = _distributions_of(module)
        eager = [where for where, deferred in places if not deferred]
        kind = "core" if dists & core else "extra" if dists & extras else "UNDECLARED"
        if kind == "UNDECLARED" and module in known:
            kind = "known"
        print(f"{module:<12} {'/'.join(sorted(dists)):<14} {kind:<10} "
              f"{len(places)} imports, {len(eager)} at module level")
        if kind == "known":
            provider, only_file = known[module]
            files = {where.split(":")[0] for where, _ in places}
            if not (provider in core and dists & _requires(provider)) or eager or files != {
                    only_file}:
                problems.append(f"{module}: not as KNOWN_UNDECLARED says ({places})")
        elif kind == "UNDECLARED":
            where = ", ".join(w for w, _ in places)
            problems.append(f"{module} ({where}): imported but not declared in pyproject.toml")
        elif kind == "extra" and eager:
            problems.append(f"{module} ({', '.join(eager)}): an optional dependency imported "
                            "at module level; import it inside the function that needs it")
    for module in sorted(known):
        if module not in imports or _distributions_of(module) & (core | extras):
            problems.append(f"{module}: KNOWN_UNDECLARED entry no longer needed, delete it")
    return problems


def test_every_third_party_import_is_declared() -> None:
    core, extras = declared_distributions()
    imports = third_party_imports()
    assert {"numpy", "yaml", "pydantic", "can", "cantools"} <= set(imports)  # the walk works
    problems = import_problems(imports, core, extras, KNOWN_UNDECLARED)
    assert not problems, "\n".join(problems)


def test_import_check_can_fail() -> None:
    core, extras = declared_distributions()
    imports: Imports = {
        "numpy": [("service/a.py:1", False)],
        "requests": [("service/b.py:3", True)],  # not declared anywhere
        "matplotlib": [("service/c.py:5", False)],  # optional, but imported at module level
        "scs": [("service/d.py:7", True)],  # known, but from another file
    }
    problems = import_problems(imports, core, extras,
                               {"scs": ("cvxpy", "service/core/conic.py"),
                              "gone": ("cvxpy", "service/x.py")})
    assert problems == [
        "matplotlib (service/c.py:5): an optional dependency imported at module level; import "
        "it inside the function that needs it",
        "requests (service/b.py:3): imported but not declared in pyproject.toml",
        "scs: not as KNOWN_UNDECLARED says ([('service/d.py:7', True)])",
        "gone: KNOWN_UNDECLARED entry no longer needed, delete it",
    ]


def test_cvxpy_is_imported_only_inside_the_filter_design() -> None:
    places = third_party_imports().get("cvxpy", [])
    assert places and all(deferred for _, deferred in places), places
    assert [w.split(":")[0] for w, _ in places] == ["service/core/ofd.py"]


# -- file permissions ----------------------------------------------------------------------------


@contextlib.contextmanager
def umask(mask: int) -> Iterator[None]:
    """The process umask set to ``mask`` for the block."""
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("mask", [0o000, 0o022, 0o077], ids=lambda m: f"umask{m:03o}")
def test_state_file_is_0600_whatever_the_umask(tmp_path: Path, mask: int) -> None:
    path = tmp_path / "calibration.json"
    with umask(mask):
        write_state(path, {"k": 1})
        assert _mode(path) == 0o600
        path.chmod(0o666)  # an existing permissive file is replaced by a private one
        write_state(path, {"k": 2})
    assert _mode(path) == 0o600
    assert load_state(path).payload == {"k": 2}


def _default_design() -> OFDDesign:
    """The shipped default design (no solve needed)."""
    cfg = DifferentiatorConfig()
    (design,) = [
        d for d in packaged_designs().values()
        if (d.length, d.d2, d.sigma2, d.delay)
        == (cfg.length, cfg.second_difference_bound_mps, cfg.noise_variance_m2ps2,
            cfg.delay_samples)
    ]
    return design


@pytest.mark.parametrize("mask", [0o000, 0o022], ids=lambda m: f"umask{m:03o}")
def test_tap_cache_writes_private_files_in_a_private_directory(tmp_path: Path,
                                                               mask: int) -> None:
    cache_dir = tmp_path / "cache" / "roadfriction"
    with umask(mask):
        path = TapCache(cache_dir).store(_default_design())
    assert path is not None
    assert _mode(path) == 0o600
    assert _mode(cache_dir) == 0o700  # before the fix: 0o777 under umask 000
    assert TapCache(cache_dir).lookup(DifferentiatorConfig())[1] == "cache"


def test_packaged_taps_file_is_readable_by_everyone(tmp_path: Path) -> None:
    path = tmp_path / "taps.json"
    with umask(0o077):
        save_packaged([_default_design()], path)
    assert _mode(path) == 0o644  # before the fix: 0o600 (mkstemp), unreadable to the service


def test_shipped_files_are_not_writable_by_others() -> None:
    for path in [SERVICE / "data" / "taps.json", REPO / "config.yaml",
                 REPO / "systemd" / "roadfriction.service"]:
        assert not _mode(path) & 0o022, f"{path}: mode {_mode(path):04o}"


def test_world_writable_config_is_used_with_one_warning(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    config = tmp_path / "config.yaml"
    config.write_text("schema_version: 1\n")
    config.chmod(0o644)
    with caplog.at_level(logging.WARNING, logger="service.io.config_file"):
        load_config(config)
        assert caplog.records == []
        config.chmod(0o666)
        loaded = load_config(config)
    assert loaded.schema_version == 1
    (record,) = caplog.records
    assert record.getMessage() == (
        f"{config}: writable by every user (mode 0666), so anyone can change the service's "
        "configuration; chmod o-w it"
    )
