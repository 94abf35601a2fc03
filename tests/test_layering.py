"""The package's layers, read from its import statements (docs/architecture.md).

- ``service.core`` is the pure core: it imports no adapter (CAN, files, daemon, command line,
  report, simulator) and no research code;
- ``service.research`` (the comparison differentiators) is imported by no product module;
- ``service.sim`` never imports the estimator core: its test data cannot mirror an estimator
  error.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import REPO

SERVICE = REPO / "service"
ADAPTERS = ("service.can", "service.io", "service.cli", "service.daemon", "service.report",
            "service.sim", "service.replay", "service.processor", "service.startup",
            "service.scoring", "service.research")


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports (``from x import y`` gives x and x.y)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


def _modules(package: str) -> dict[str, set[str]]:
    root = SERVICE.joinpath(*package.split(".")[1:])
    return {str(p.relative_to(REPO)): _imports(p) for p in sorted(root.rglob("*.py"))}


def _offending(imports: dict[str, set[str]], forbidden: tuple[str, ...]) -> list[str]:
    return [f"{file} imports {name}" for file, names in imports.items() for name in sorted(names)
            if any(name == f or name.startswith(f + ".") for f in forbidden)]


def test_the_core_imports_no_adapter_and_no_research_code() -> None:
    imports = _modules("service.core")
    assert len(imports) > 15  # the walk found the core
    assert not _offending(imports, ADAPTERS)


def test_no_product_module_imports_research_code() -> None:
    imports = {f: names for f, names in _modules("service").items()
               if not f.startswith("service/research/")}
    assert not _offending(imports, ("service.research",))


def test_the_simulator_does_not_share_the_estimator_core() -> None:
    assert not _offending(_modules("service.sim"), ("service.core",))


def test_the_check_can_fail() -> None:
    imports = {"service/core/x.py": {"service.can.decoder", "math"},
               "service/core/y.py": {"service.research.differentiators"}}
    assert _offending(imports, ADAPTERS) == ["service/core/x.py imports service.can.decoder",
                                             "service/core/y.py imports "
                                             "service.research.differentiators"]


@pytest.mark.parametrize("package", ["service.core", "service.research", "service.sim"])
def test_every_package_walked_exists(package: str) -> None:
    assert _modules(package)
