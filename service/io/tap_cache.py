"""Cache of designed differentiator taps, so that start-up never waits for a convex solve.

A design is keyed by every input that determines it — length, Δ2, σ², delay — and by the
solver's version string (a different cvxpy or Clarabel can move the taps in the last digits).
Lookup order: the cache directory given by the configuration, then the designs shipped inside
the package (``service/data/taps.json``, made by ``roadfriction design-filter --save``); only
on a miss is the filter designed, and then written to the cache directory when it is writable.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from importlib import resources
from pathlib import Path
from typing import Any

from service.config import DifferentiatorConfig
from service.core.ofd import OFDDesign, design_ofd, solver_version

log = logging.getLogger(__name__)

CACHE_FORMAT = 1


def cache_key(
    length: int, d2: float, sigma2: float, delay: int, solver: str | None = None
) -> str:
    """Stable key over every design input and the solver version (default: the installed one).

    Floats enter as their ``repr`` (round-trip exact), so 2e-4 and 0.0002 share a key.
    """
    solver = solver if solver is not None else solver_version()
    text = (
        f"ofd/v{CACHE_FORMAT}/m={length}/d2={float(d2)!r}/s2={float(sigma2)!r}/d={delay}"
        f"/solver={solver}"
    )
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _read_designs(text: str) -> dict[str, OFDDesign]:
    data = json.loads(text)
    if not isinstance(data, dict) or data.get("format") != CACHE_FORMAT:
        raise ValueError(f"not a roadfriction tap cache of format {CACHE_FORMAT}")
    out = {}
    for key, entry in data["designs"].items():
        design = OFDDesign.from_json_dict(entry)
        if _design_key(design) != key:
            raise ValueError(f"entry {key} does not match its design inputs")
        out[key] = design
    return out


def _dump_designs(designs: dict[str, OFDDesign]) -> str:
    payload: dict[str, Any] = {
        "format": CACHE_FORMAT,
        "designs": {k: d.to_json_dict() for k, d in sorted(designs.items())},
    }
    return json.dumps(payload, indent=1, sort_keys=True) + "\n"


def _design_key(design: OFDDesign) -> str:
    return cache_key(design.length, design.d2, design.sigma2, design.delay, design.solver_version)


def packaged_designs() -> dict[str, OFDDesign]:
    """Designs shipped with the package (empty if the file is absent or unreadable)."""
    try:
        text = resources.files("service").joinpath("data/taps.json").read_text()
        return _read_designs(text)
    except (OSError, ValueError, KeyError, TypeError):
        return {}


class TapCache:
    """Directory-backed cache of :class:`OFDDesign` objects (one JSON file per key)."""

    def __init__(self, directory: Path | None) -> None:
        self.directory = directory

    def _path(self, key: str) -> Path | None:
        return self.directory / f"ofd-{key}.json" if self.directory is not None else None

    def lookup(self, cfg: DifferentiatorConfig) -> tuple[OFDDesign | None, str]:
        """(design, where it was found: ``"cache"``, ``"package"`` or ``"none"``)."""
        key = cache_key(
            cfg.length, cfg.second_difference_bound_mps, cfg.noise_variance_m2ps2,
            cfg.delay_samples,
        )
        path = self._path(key)
        if path is not None and path.is_file():
            try:
                design = _read_designs(path.read_text()).get(key)
                if design is not None:
                    return design, "cache"
            except (OSError, ValueError, KeyError, TypeError) as exc:
                log.warning("ignoring unreadable tap cache file %s: %s", path, exc)
        design = packaged_designs().get(key)
        if design is not None:
            return design, "package"
        return None, "none"

    def store(self, design: OFDDesign) -> Path | None:
        """Write ``design`` to the cache directory atomically; ``None`` if that is impossible."""
        key = _design_key(design)
        path = self._path(key)
        if path is None:
            return None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
            with os.fdopen(fd, "w") as fh:
                fh.write(_dump_designs({key: design}))
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except OSError as exc:
            log.warning("cannot write tap cache %s: %s", path, exc.strerror or exc)
            return None
        return path

    def get_or_design(self, cfg: DifferentiatorConfig) -> tuple[OFDDesign, str]:
        """The design for ``cfg``: cached, shipped, or freshly solved (and then cached)."""
        design, source = self.lookup(cfg)
        if design is not None:
            return design, source
        design = design_ofd(
            cfg.length, cfg.second_difference_bound_mps, cfg.noise_variance_m2ps2,
            cfg.delay_samples,
        )
        self.store(design)
        return design, "designed"


def save_packaged(designs: list[OFDDesign], path: Path) -> None:
    """Write (merge) designs into a packaged ``taps.json`` file."""
    existing: dict[str, OFDDesign] = {}
    if path.is_file():
        existing = _read_designs(path.read_text())
    for d in designs:
        existing[_design_key(d)] = d
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(_dump_designs(existing))
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
