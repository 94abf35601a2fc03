"""Cache of designed differentiator taps, so that start-up never waits for a convex solve.

A design is keyed by the problem it solves — length, Δ2, σ², delay — and by nothing else: not
by the cvxpy or Clarabel version that solved it, nor by numpy's. Whether a stored design may
be used is decided by checking it against that problem on load (:func:`verify_design`):
exact on constants and ramps, the recorded worst-case MSE reproduced from the taps, and that
MSE within :data:`MAX_OPTIMALITY_GAP` of a lower bound on the optimum certified with numpy
alone (:func:`service.core.ofd.worst_case_mse_lower_bound`). So the designs shipped inside the
package (``service/data/taps.json``, made by ``roadfriction design-filter --save``) serve
whatever solver versions pip installs.

Lookup order: the cache directory given by the configuration, the user's cache
(``$XDG_CACHE_HOME/roadfriction``, default ``~/.cache/roadfriction``), then the shipped
designs. Only on a miss is the filter designed; it is then written to the configured cache
directory, or, when that cannot be written, to the user's cache, with one warning saying so
(the next start finds it there, silently). The shipped file is never written at run time; a
shipped design that fails the check is ignored with one warning, and the solve that replaces
it is cached as above, so the next start does not see the broken entry again.

A cached design decides the filter the estimator runs, so a cache file is trusted only if this
process's user (or root) owns it and nobody else may write to it, and only if its design passes
the check above. Anything else is logged, ignored and, on the next design, replaced. A
directory the cache creates is private (0700, as the unit's ``CacheDirectoryMode=``); cache
files are 0600.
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
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from service.config import DifferentiatorConfig
from service.core.ofd import (
    OFDDesign,
    design_ofd,
    exactness_residual,
    worst_case_mse,
    worst_case_mse_lower_bound,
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
MAX_OPTIMALITY_GAP = 1e-2
"""A design's worst-case MSE may exceed the certified lower bound on the optimum by this
fraction. Measured: 212 random designs (lengths 3-400, Δ2 1e-7-10, σ² 1e-6-1) hold at most
5.2e-3, the shipped default 3e-15 (the inaccurate ones are Clarabel's ``optimal_inaccurate``
corners with tiny σ²); filters for another problem fail it: the two-tap difference by ~1,
the default's taps designed for Δ2 ×2 or ×½ by 0.25 and 0.05, for σ² ×2 by 0.022."""

PACKAGED_TAPS: Traversable = resources.files("service").joinpath("data/taps.json")
"""The shipped designs (read only, never written at run time)."""

MAX_CACHE_FILE_BYTES = 1 << 20
"""A cache file holds one design (a few kB); a larger one is refused unread."""
_LOAD_ERRORS = (OSError, ValueError, KeyError, TypeError, RecursionError)


def cache_key(length: int, d2: float, sigma2: float, delay: int) -> str:
    """Stable key over the inputs that define the design problem (solver versions excluded).

    Floats enter as their ``repr`` (round-trip exact), so 2e-4 and 0.0002 share a key.
    """
    text = f"ofd/v{CACHE_FORMAT}/m={length}/d2={float(d2)!r}/s2={float(sigma2)!r}/d={delay}"
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def config_key(cfg: DifferentiatorConfig) -> str:
    """:func:`cache_key` of the design a configuration asks for."""
    return cache_key(cfg.length, cfg.second_difference_bound_mps, cfg.noise_variance_m2ps2,
                     cfg.delay_samples)


def design_key(design: OFDDesign) -> str:
    """:func:`cache_key` of the problem a design records."""
    return cache_key(design.length, design.d2, design.sigma2, design.delay)


def _read_designs(text: str) -> dict[str, OFDDesign]:
    """Parse a tap file into its designs, keyed by their inputs (:func:`design_key`, whatever
    key the file gives them); ValueError/KeyError/TypeError/RecursionError for bad content.
    The designs are not verified here: see :func:`verify_design`."""
    data = json.loads(text)
    if not isinstance(data, dict) or data.get("format") != CACHE_FORMAT:
        raise ValueError(f"not a roadfriction tap cache of format {CACHE_FORMAT}")
    designs = data["designs"]
    if not isinstance(designs, dict):
        raise ValueError("designs is not an object")
    out = {}
    for entry in designs.values():
        design = OFDDesign.from_json_dict(entry)
        out[design_key(design)] = design
    return out


def verify_design(design: OFDDesign) -> None:
    """ValueError unless ``design`` is a solution of the problem it records: its taps are exact
    on constants and ramps, reproduce the recorded worst-case MSE and residuals (a changed tap
    breaks these), and that MSE is within :data:`MAX_OPTIMALITY_GAP` of the certified lower
    bound on the problem's optimum (a filter for another problem, recorded consistently,
    breaks this). Which solver, at which version, made the design does not matter."""
    try:  # length and delay in range first: the check builds length x length matrices
        res_sum, res_ramp = exactness_residual(design.taps, design.delay)
        mse = worst_case_mse(design.taps, design.d2, design.sigma2, design.delay)
        bound = worst_case_mse_lower_bound(design.taps, design.d2, design.sigma2, design.delay)
    except FilterDesignError as exc:
        raise ValueError(str(exc)) from None
    if max(abs(res_sum), abs(res_ramp)) > MAX_RESIDUAL:
        raise ValueError(f"taps are not exact on ramps (residuals {res_sum:.3g}, "
                         f"{res_ramp:.3g})")
    recorded = (design.residual_sum, design.residual_ramp)
    if not (math.isclose(design.worst_case_mse, mse, rel_tol=MSE_RTOL)
            and all(math.isclose(r, c, abs_tol=MAX_RESIDUAL)
                    for r, c in zip(recorded, (res_sum, res_ramp), strict=True))):
        raise ValueError(f"taps do not match the recorded figures (worst-case MSE "
                         f"{design.worst_case_mse!r} recorded, {mse!r} from the taps)")
    if not mse <= bound + MAX_OPTIMALITY_GAP * mse:  # also False for a NaN bound
        raise ValueError(f"taps are not the optimum of their design (worst-case MSE {mse:.6g}, "
                         f"certified optimum >= {bound:.6g}: more than "
                         f"{MAX_OPTIMALITY_GAP:.0%} above it)")


def user_cache_dir() -> Path | None:
    """``$XDG_CACHE_HOME/roadfriction`` (an absolute ``$XDG_CACHE_HOME`` only, as the XDG base
    directory rules say), else ``~/.cache/roadfriction``; ``None`` without a home directory."""
    base = os.environ.get("XDG_CACHE_HOME", "")
    if os.path.isabs(base):
        return Path(base) / "roadfriction"
    try:
        return Path.home() / ".cache" / "roadfriction"
    except (RuntimeError, KeyError):  # no $HOME and no passwd entry
        return None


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


def packaged_designs() -> dict[str, OFDDesign]:
    """The designs shipped with the package, as parsed (not verified); empty if the file is
    absent or unreadable."""
    try:
        return _read_designs(PACKAGED_TAPS.read_text())
    except _LOAD_ERRORS:
        return {}


class TapCache:
    """Directory-backed cache of :class:`OFDDesign` objects (one JSON file per key), over the
    shipped designs. ``directory`` ``None``: no cache at all (shipped designs or a solve)."""

    def __init__(self, directory: Path | None) -> None:
        self.directory = directory
        fallback = user_cache_dir() if directory is not None else None
        self.fallback = fallback if fallback != directory else None
        """Where a design goes when ``directory`` cannot be written (the user's cache)."""

    def _directories(self) -> list[Path]:
        return [d for d in (self.directory, self.fallback) if d is not None]

    def lookup(self, cfg: DifferentiatorConfig) -> tuple[OFDDesign | None, str]:
        """(design, where it was found: ``"cache"``, ``"package"`` or ``"none"``). Each file
        that holds the design but cannot be used is logged once and passed over."""
        key = config_key(cfg)
        for directory in self._directories():
            path = directory / f"ofd-{key}.json"
            if not (path.is_file() or path.is_symlink()):
                continue
            try:
                design = _read_cache_file(path).get(key)
                if design is not None:
                    verify_design(design)
                    return design, "cache"
            except _LOAD_ERRORS as exc:
                log.warning("ignoring tap cache file %s: %s", path, exc)
        design = self._shipped(key)
        return (design, "package") if design is not None else (None, "none")

    @staticmethod
    def _shipped(key: str) -> OFDDesign | None:
        """The shipped design for ``key`` if it passes :func:`verify_design` (one warning if
        not, or if the shipped file cannot be read: the package is damaged)."""
        try:
            design = _read_designs(PACKAGED_TAPS.read_text()).get(key)
            if design is not None:
                verify_design(design)
            return design
        except _LOAD_ERRORS as exc:
            log.warning("ignoring the shipped taps %s: %s; designing the filter", PACKAGED_TAPS,
                        exc)
            return None

    def store(self, design: OFDDesign) -> Path | None:
        """Write ``design`` atomically to the cache directory, or to the user's cache when that
        cannot be written; ``None`` if neither can (one warning in either case)."""
        failed: list[str] = []
        for directory in self._directories():
            try:
                path = _write_cache_file(directory, design)
            except OSError as exc:
                failed.append(f"{directory}: {exc.strerror or exc}")
                continue
            if failed:  # the next start finds it here: this is said once, not every start
                log.warning("cannot write tap cache %s; the designed filter is cached in %s "
                            "instead", failed[0], directory)
            return path
        if failed:
            log.warning("cannot cache the designed filter (%s): every start will design it "
                        "again; set files.tap_cache_dir to a writable directory",
                        "; ".join(failed))
        return None

    def get_or_design(self, cfg: DifferentiatorConfig) -> tuple[OFDDesign, str]:
        """The design for ``cfg``: cached, shipped, or freshly solved (and then cached)."""
        design, source = self.lookup(cfg)
        if design is not None:
            return design, source
        design = design_ofd(
            cfg.length, cfg.second_difference_bound_mps, cfg.noise_variance_m2ps2,
            cfg.delay_samples,
        )
        try:
            verify_design(design)
        except ValueError as exc:  # stored, it would be refused on every load
            log.warning("the designed filter is used but not cached: %s", exc)
            return design, "designed"
        self.store(design)
        return design, "designed"


def _write_cache_file(directory: Path, design: OFDDesign) -> Path:
    """Write one design's cache file into ``directory`` (created 0700) by renaming a complete
    0600 temporary file over it; OSError if that cannot be done."""
    key = design_key(design)
    path = directory / f"ofd-{key}.json"
    directory.mkdir(mode=CACHE_DIR_MODE, parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=directory)  # 0600
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(_dump_designs({key: design}))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    return path


def save_packaged(designs: list[OFDDesign], path: Path) -> None:
    """Write (merge) designs into a packaged ``taps.json`` file (the maintainers' step; never
    at run time). Existing entries are re-keyed by their inputs."""
    existing: dict[str, OFDDesign] = {}
    if path.is_file():
        existing = _read_designs(path.read_text())
    for d in designs:
        existing[design_key(d)] = d
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            os.fchmod(fh.fileno(), PACKAGED_FILE_MODE)  # mkstemp's 0600 would hide it
            fh.write(_dump_designs(existing))
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
