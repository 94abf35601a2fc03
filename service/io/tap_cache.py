"""Cache of designed differentiator taps, so that start-up never waits for a convex solve.

A design is keyed by every input that determines it — length, Δ2, σ², delay — and by the
solver's version string (a different cvxpy or Clarabel can move the taps in the last digits).
Lookup order: the cache directory given by the configuration, then the designs shipped inside
the package (``service/data/taps.json``, made by ``roadfriction design-filter --save``); only
on a miss is the filter designed, and then written to the cache directory when it is writable.

A cached design decides the filter the estimator runs, so a cache file is trusted only if this
process's user (or root) owns it and nobody else may write to it, and only if its taps are the
filter its header describes (exact on constants and ramps, with the recorded worst-case error).
Anything else is logged, ignored and, on the next design, replaced. A directory the cache
creates is private (0700, as the unit's ``CacheDirectoryMode=``); cache files are 0600.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import stat
import tempfile
from importlib import resources
from pathlib import Path
from typing import Any

from service.config import DifferentiatorConfig
from service.core.ofd import (
    OFDDesign,
    design_ofd,
    exactness_residual,
    solver_version,
    worst_case_mse,
)
from service.errors import FilterDesignError
from service.io.input_file import InputFileError, read_input

log = logging.getLogger(__name__)

CACHE_FORMAT = 1

CACHE_DIR_MODE = 0o700
"""Mode of a cache directory created here (parents are created with the default mode)."""
PACKAGED_FILE_MODE = 0o644
"""``taps.json`` is package data: readable by every user, the service's included."""
MAX_RESIDUAL = 1e-9
"""A design must be exact on constants and ramps to this (designs hold ~1e-16)."""
MSE_RTOL = 1e-9
"""Relative agreement of the recorded and the recomputed worst-case MSE."""

MAX_CACHE_FILE_BYTES = 1 << 20
"""A cache file holds one design (a few kB); a larger one is refused unread."""
_LOAD_ERRORS = (OSError, ValueError, KeyError, TypeError, RecursionError)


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
    """Parse a tap file; ValueError/KeyError/TypeError/RecursionError for bad content."""
    data = json.loads(text)
    if not isinstance(data, dict) or data.get("format") != CACHE_FORMAT:
        raise ValueError(f"not a roadfriction tap cache of format {CACHE_FORMAT}")
    designs = data["designs"]
    if not isinstance(designs, dict):
        raise ValueError("designs is not an object")
    out = {}
    for key, entry in designs.items():
        design = OFDDesign.from_json_dict(entry)
        if _design_key(design) != key:
            raise ValueError(f"entry {key} does not match its design inputs")
        _check_consistent(key, design)
        out[key] = design
    return out


def _check_consistent(key: str, design: OFDDesign) -> None:
    """ValueError unless the taps are the filter the entry describes: exact on constants and
    ramps, and with the recorded worst-case MSE and residuals (a changed tap breaks these)."""
    try:  # length and delay in range first: the check builds length x length matrices
        res_sum, res_ramp = exactness_residual(design.taps, design.delay)
        mse = worst_case_mse(design.taps, design.d2, design.sigma2, design.delay)
    except FilterDesignError as exc:
        raise ValueError(f"entry {key}: {exc}") from None
    if max(abs(res_sum), abs(res_ramp)) > MAX_RESIDUAL:
        raise ValueError(f"entry {key}: taps are not exact on ramps (residuals {res_sum:.3g}, "
                         f"{res_ramp:.3g})")
    recorded = (design.residual_sum, design.residual_ramp)
    if not (math.isclose(design.worst_case_mse, mse, rel_tol=MSE_RTOL)
            and all(math.isclose(r, c, abs_tol=MAX_RESIDUAL)
                    for r, c in zip(recorded, (res_sum, res_ramp), strict=True))):
        raise ValueError(f"entry {key}: taps do not match the recorded figures (worst-case MSE "
                         f"{design.worst_case_mse!r} recorded, {mse!r} from the taps)")


def _check_trusted(st: os.stat_result) -> None:
    """ValueError unless a cache file is a regular file owned by this user or root and not
    writable by group or others: anyone else could otherwise choose the filter."""
    if not stat.S_ISREG(st.st_mode):
        raise ValueError("not a regular file")
    uid = os.geteuid()
    if st.st_uid not in (uid, 0):
        raise ValueError(f"owned by uid {st.st_uid}, not by this user (uid {uid}) or root")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise ValueError(
            f"writable by group or others (mode {stat.S_IMODE(st.st_mode):04o}); "
            "it must be 0600 or 0644"
        )


def _read_cache_file(path: Path) -> dict[str, OFDDesign]:
    """The designs of one cache file, if it can be trusted (:func:`_check_trusted`).

    The file is checked through the descriptor it is read from (no symlink followed, no wait on
    a FIFO), so it cannot be swapped between the check and the read; at most
    MAX_CACHE_FILE_BYTES are read.
    """
    try:
        data = read_input(path, MAX_CACHE_FILE_BYTES, "a tap cache file",
                          follow_symlinks=False, check=_check_trusted)
    except InputFileError as exc:
        raise ValueError(exc.detail) from None
    return _read_designs(data.decode("utf-8"))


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
    except _LOAD_ERRORS:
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
        if path is not None and (path.is_file() or path.is_symlink()):
            try:
                design = _read_cache_file(path).get(key)
                if design is not None:
                    return design, "cache"
            except _LOAD_ERRORS as exc:
                log.warning("ignoring tap cache file %s: %s", path, exc)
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
            path.parent.mkdir(mode=CACHE_DIR_MODE, parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)  # 0600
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
            os.fchmod(fh.fileno(), PACKAGED_FILE_MODE)  # mkstemp's 0600 would hide it
            fh.write(_dump_designs(existing))
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
