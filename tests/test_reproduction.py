"""``benchmarks/reproduce_thesis.py --quick``: the page is written, links only figures that
exist, has the confusion matrices with a numeric dangerous-error count, and is deterministic
outside its timing section."""

from __future__ import annotations

import re
from pathlib import Path
from types import ModuleType

import pytest
from benchmark_module import load_benchmark

REPO = Path(__file__).resolve().parents[1]


def _load() -> ModuleType:
    return load_benchmark("reproduce_thesis")


def _without_timing(page: str, heading: str) -> str:
    head, sep, _ = page.partition(heading)
    assert sep, "the page has no timing section"
    return head


@pytest.mark.slow  # two quick runs, about 45 s together
def test_quick_page_is_complete_and_deterministic(tmp_path: Path) -> None:
    module = _load()
    first, second = tmp_path / "first", tmp_path / "second"

    assert module.main(["--quick", "--out", str(first)]) == 0
    page = (first / module.PAGE).read_text(encoding="utf-8")

    links = re.findall(r"\]\(([^)\s]+)\)", page)
    assert len(links) >= 6
    for link in links:
        assert link.endswith(".png"), link
        assert (first / link).is_file(), link
    pngs = sorted(p.name for p in first.glob("*.png"))
    assert sorted(set(links)) == pngs  # nothing written that the page does not show

    assert "## 5. Confusion matrices" in page
    counts = re.findall(r"Dangerous errors \(lubricated road called HIGH\): (\d+)", page)
    assert len(counts) >= 4  # thesis and mixed, µcut 0.4 and 0.3
    assert all(c.isdigit() for c in counts)
    assert re.search(r"Misclassification \(µcut 0\.4\): \*\*\d+\.\d %\*\*", page)

    assert module.main(["--quick", "--out", str(second)]) == 0
    again = (second / module.PAGE).read_text(encoding="utf-8")
    heading = module.TIMING_HEADING
    assert _without_timing(page, heading) == _without_timing(again, heading)
