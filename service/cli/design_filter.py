"""``roadfriction design-filter``: design an Optimal FIR Derivative and report on it.

``--save`` merges into a tap file by writing a new one and renaming it over the old, so it
refuses (73) a path that is not a regular file (``--save /dev/null`` would have replaced the
device); ``--plot`` and ``--save`` may not be the same file.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from service.core.ofd import OFDDesign, design_ofd
from service.errors import FilterDesignError, InputDataError, OutputError, UsageError
from service.io.paths import OutputKind, PathGuard


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser(
        "design-filter",
        help="design an Optimal FIR Derivative (thesis section 4.5)",
        description="Solve the minimax differentiator design for M taps, second-difference "
        "bound D2 and noise variance S (both in the sampled signal's units). Prints the taps "
        "(per-sample derivative at n - delay + 1/2), the worst-case MSE J(w), the exactness "
        "residuals and the solve time.",
    )
    p.add_argument("--length", "-m", type=int, required=True, metavar="M")
    p.add_argument("--d2", type=float, required=True, metavar="D2")
    p.add_argument("--sigma2", type=float, required=True, metavar="S")
    p.add_argument("--delay", type=int, default=1, metavar="D", help="delay d >= 1 (default 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", type=Path, metavar="FILE.png", help="draw impulse and magnitude")
    p.add_argument(
        "--save", type=Path, metavar="TAPS.json", help="also merge the design into this tap file"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Design, print, optionally plot and save."""
    for name in ("d2", "sigma2"):
        if not math.isfinite(getattr(args, name)):
            raise UsageError(f"--{name} must be a finite number")
    guard = PathGuard()
    guard.output(args.save, "--save", OutputKind.REPLACE)
    guard.output(args.plot, "--plot")
    try:
        design = design_ofd(args.length, args.d2, args.sigma2, args.delay)
    except FilterDesignError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(design.to_json_dict()))
    else:
        _print_text(design)
    if args.plot is not None:
        plot_design(design, args.plot)
    if args.save is not None:
        from service.io.tap_cache import save_packaged

        try:
            save_packaged([design], args.save)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            raise InputDataError(f"{args.save}: cannot save the design: {detail}") from None
    return 0


def _print_text(design: OFDDesign) -> None:
    print(
        f"Optimal FIR Derivative: m={design.length} d2={design.d2:g} "
        f"sigma2={design.sigma2:g} delay={design.delay} "
        f"(target n-{design.target_lag_samples:g}, effective lag {design.lag_samples:.2f} "
        "samples)"
    )
    print(f"worst-case MSE J(w): {design.worst_case_mse:.6g} (per-sample units^2)")
    print(f"residuals: sum(w) = {design.residual_sum:.2e}, ramp = {design.residual_ramp:.2e}")
    print(f"solve time: {design.solve_time_s * 1e3:.1f} ms ({design.solver_version})")
    print("taps (w[0] multiplies the newest sample):")
    for i, tap in enumerate(design.taps):
        print(f"  w[{i:3d}] = {tap: .9f}")


def plot_design(design: OFDDesign, path: Path, sample_rate_hz: float = 1.0) -> None:
    """Impulse response and magnitude response of the taps, as a PNG."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise UsageError("--plot needs matplotlib: pip install 'roadfriction[plot]'") from None
    taps = np.asarray(design.taps)
    freqs = np.linspace(0.0, 0.5, 512)
    response = np.abs(np.exp(-2j * np.pi * np.outer(freqs, np.arange(taps.size))) @ taps)
    ideal = 2 * np.sin(np.pi * freqs)  # the two-tap difference's magnitude
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax1.stem(np.arange(taps.size), taps)
    ax1.set_xlabel("tap i (sample n - i)")
    ax1.set_ylabel("w[i]")
    ax1.set_title("Impulse response")
    ax2.plot(freqs * sample_rate_hz, response, label="OFD")
    ax2.plot(freqs * sample_rate_hz, ideal, "--", label="finite difference")
    ax2.set_xlabel("frequency (cycles/sample)")
    ax2.set_ylabel("|H|")
    ax2.set_title("Magnitude response")
    ax2.legend()
    fig.suptitle(
        f"OFD m={design.length}, Δ2={design.d2:g}, σ²={design.sigma2:g}, d={design.delay}"
    )
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=100)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write plot: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
