"""``roadfriction design-filter``: design an Optimal FIR Derivative and report on it.

Two ways to give the design inputs (thesis section 4.5): by hand (``--d2``, ``--sigma2``), or
``--from-log LOG... --config CFG``, which measures them from recorded driving through the
configuration's own mapping and decoder (:mod:`service.io.velocity_log`,
:mod:`service.core.noise`): the noise variance σ² from the second differences of the velocity
on steady stretches (moving above ``slip.min_speed_mps``, brake not applied when a brake
signal is mapped), converted to the estimator's sample period, and Δ2 from a quantile of the
second difference of the smoothed velocity over all the driving. It prints what it measured
and how, the lines to paste into ``estimator.differentiator``, and the design as the manual
mode does. Too little steady driving (under :data:`MIN_STEADY_S`) is bad input data (65).

``--save`` merges into a tap file by writing a new one and renaming it over the old, so it
refuses (73) a path that is not a regular file (``--save /dev/null`` would have replaced the
device) or a file that is not a tap file; ``--plot`` and ``--save`` may not be the same file.
``--plot``'s suffix picks the image format (``.png``, ``.svg``, ``.pdf``, ... as matplotlib
writes them): a name without one, or with one that is not an image format (``x.txt``), is a
usage error (2) before anything is designed, and the plot is written to exactly the name given
(matplotlib would have added ``.png`` to a name without a suffix). Every output that cannot be
created or written — a directory, a missing directory, a full disk — is 73, checked before the
design where it can be.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from service.cli.config_option import add_config_option, config_path, load_cli_config
from service.core.noise import (
    NoiseEstimate,
    SecondDifferenceBound,
    estimate_noise,
    grid_noise_factor,
    resample_uniform,
    second_difference_bound,
    window_samples,
)
from service.core.ofd import OFDDesign, design_ofd, worst_case_mse
from service.errors import (
    FilterDesignError,
    InputDataError,
    NoInputError,
    OutputError,
    UsageError,
)
from service.io.paths import OutputKind, PathGuard

MIN_STEADY_S = 5.0
"""Least steady driving (s) a noise measurement needs."""
STEADY_WINDOW_S = 1.0
"""Steady stretches are used in whole windows of this length (s)."""
SENSITIVITY_WINDOWS_S = (0.25, 0.5, 1.0)
SENSITIVITY_QUANTILES = (0.99, 0.999, 1.0)
MAX_PROBLEMS_PRINTED = 20


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser(
        "design-filter",
        help="design an Optimal FIR Derivative (thesis section 4.5)",
        description="Solve the minimax differentiator design for M taps, second-difference "
        "bound D2 and noise variance S (both in the sampled signal's units). Prints the taps "
        "(per-sample derivative at n - delay + 1/2), the worst-case MSE J(w), the exactness "
        "residuals and the solve time. With --from-log, D2 and S are measured from steady "
        "driving in recorded CAN logs read through --config's mapping, at its sample period, "
        "and M and D default to its estimator.differentiator.",
    )
    p.add_argument("--length", "-m", type=int, metavar="M",
                   help="taps (required without --from-log)")
    p.add_argument("--d2", type=float, metavar="D2",
                   help="second-difference bound Δ2 of the signal, in its units (required "
                   "without --from-log)")
    p.add_argument("--sigma2", type=float, metavar="S",
                   help="noise variance σ² of the signal, in its units squared (required "
                   "without --from-log)")
    p.add_argument("--delay", type=int, metavar="D", help="delay d >= 1 (default 1)")
    p.add_argument("--from-log", type=Path, nargs="+", metavar="LOG",
                   help="measure D2 and S from these CAN logs (any format replay reads)")
    add_config_option(p, "with --from-log: the configuration (mapping, period, speeds)")
    p.add_argument("--d2-window", type=float, default=0.5, metavar="SECONDS",
                   help="with --from-log: length of the quadratic fit that smooths the "
                   "velocity for D2 (default 0.5 s)")
    p.add_argument("--d2-quantile", type=float, default=0.999, metavar="Q",
                   help="with --from-log: quantile of |second difference| taken as D2, in "
                   "(0, 1]; 1 is the maximum (default 0.999)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", type=Path, metavar="FILE.png",
                   help="draw the impulse and magnitude responses into this image (format from "
                   "the suffix: .png, .svg, .pdf, ...)")
    p.add_argument(
        "--save", type=Path, metavar="TAPS.json", help="also merge the design into this tap file"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Design, print, optionally plot and save."""
    guard = PathGuard()
    for log in args.from_log or ():
        guard.input(log, "--from-log")
    guard.input(config_path(args)[0], "--config")
    guard.output(args.save, "--save", OutputKind.REPLACE)
    guard.output(args.plot, "--plot")
    plot_format = image_format(args.plot) if args.plot is not None else None
    if args.from_log is not None:
        design = _run_from_log(args)
    else:
        for opt in ("config",):
            if getattr(args, opt) is not None:
                raise UsageError(f"--{opt} is used only with --from-log")
        for name in ("length", "d2", "sigma2"):
            if getattr(args, name) is None:
                raise UsageError(f"--{name} is required (or measure with --from-log LOG)")
        for name in ("d2", "sigma2"):
            if not math.isfinite(getattr(args, name)):
                raise UsageError(f"--{name} must be a finite number")
        delay = 1 if args.delay is None else args.delay
        design = _design(args.length, args.d2, args.sigma2, delay)
        if args.json:
            print(json.dumps(design.to_json_dict()))
        else:
            _print_text(design)
    if args.plot is not None and plot_format is not None:
        plot_design(design, args.plot, plot_format)
    if args.save is not None:
        from service.io.tap_cache import save_packaged

        try:
            save_packaged([design], args.save)
        except OSError as exc:
            raise OutputError(
                f"--save {args.save}: cannot write ({exc.strerror or exc})") from None
        except (ValueError, KeyError, TypeError) as exc:
            raise OutputError(f"--save {args.save}: the file there is not a tap file ({exc}); "
                              "refusing to replace it") from None
    return 0


def image_format(path: Path) -> str:
    """The image format ``--plot``'s suffix names, as matplotlib calls it (``"png"``).

    Raises:
        UsageError: no suffix, or one that is not a format matplotlib writes; matplotlib is
            not installed.
    """
    canvas = _matplotlib_canvas()
    formats = canvas.get_supported_filetypes()
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in formats:
        given = f"'.{suffix}' is not an image format" if suffix else "no suffix names a format"
        raise UsageError(f"--plot {path}: {given} (name the file with one of: "
                         f"{', '.join('.' + f for f in sorted(formats))})")
    return suffix


def _matplotlib_canvas() -> Any:
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
    except ImportError:
        raise UsageError("--plot needs matplotlib: pip install 'roadfriction[plot]'") from None
    return FigureCanvasAgg


def _design(length: int, d2: float, sigma2: float, delay: int) -> OFDDesign:
    try:
        return design_ofd(length, d2, sigma2, delay)
    except FilterDesignError as exc:
        raise UsageError(str(exc)) from None


# -- --from-log ------------------------------------------------------------------------------


def _run_from_log(args: argparse.Namespace) -> OFDDesign:
    """Measure σ² and Δ2 from the logs, design, print; returns the design."""
    from service.can.mapping import build_input_mapping
    from service.cli.no_input import nothing_estimated
    from service.io.velocity_log import read_velocity_series

    for name in ("d2", "sigma2"):
        if getattr(args, name) is not None:
            raise UsageError(f"--{name} cannot be given with --from-log (it is measured)")
    if not (math.isfinite(args.d2_window) and args.d2_window > 0.0):
        raise UsageError("--d2-window must be a positive number of seconds")
    if not (math.isfinite(args.d2_quantile) and 0.0 < args.d2_quantile <= 1.0):
        raise UsageError("--d2-quantile must be in (0, 1]")
    config, config_file, config_given = load_cli_config(args)
    ecfg = config.estimator
    dcfg = ecfg.differentiator
    length = dcfg.length if args.length is None else args.length
    delay = dcfg.delay_samples if args.delay is None else args.delay
    period = ecfg.sampling.period_s
    max_gap = ecfg.sampling.max_gap_s
    min_speed = ecfg.slip.min_speed_mps
    names = ", ".join(str(p) for p in args.from_log)

    series = read_velocity_series(args.from_log, config, config_file)
    for problem in series.problems[:MAX_PROBLEMS_PRINTED]:
        print(f"roadfriction: {problem}: skipped", file=sys.stderr)
    if series.problem_count > MAX_PROBLEMS_PRINTED:
        hidden = series.problem_count - MAX_PROBLEMS_PRINTED
        print(f"roadfriction: … {hidden:,} more unreadable lines", file=sys.stderr)
    nothing = nothing_estimated(series.frames, series.stats,
                                build_input_mapping(config, config_file), config_file,
                                config_given)
    if nothing is not None:
        raise NoInputError(f"{names}: {nothing}")

    runs = resample_uniform(series.t, series.v, period, max_gap)
    n_src = series.source_t.size
    factor = grid_noise_factor(runs, series.source, n_src) if n_src else math.nan
    src_dt = float(np.median(np.diff(series.source_t))) if n_src > 1 else math.nan
    # A source slower than max_gap (a ground speed at 10 Hz, say) still has whole windows.
    src_gap = max(max_gap, 2.5 * src_dt) if math.isfinite(src_dt) else max_gap
    usable = (series.source_v > min_speed) & ~series.source_braking
    noise = estimate_noise(
        series.source_t, series.source_v, usable, window_s=STEADY_WINDOW_S,
        max_gap_s=src_gap, resolution=series.resolution, averaged=series.averaged,
        grid_factor=factor,
    )
    braking_note = (f"brake applied ({series.brake_signal}) excluded" if series.brake_signal
                    else "no brake signal mapped, braking not excluded")
    if noise.seconds < MIN_STEADY_S or not math.isfinite(noise.sigma2):
        raise InputDataError(
            f"{names}: only {noise.seconds:g} s of steady driving ({series.velocity_from} above "
            f"{min_speed:g} m/s, {braking_note}; {series.stats.samples:,} samples from "
            f"{series.frames:,} frames): a noise measurement needs at least {MIN_STEADY_S:g} s"
        )
    window = window_samples(args.d2_window, period)
    bound = second_difference_bound(runs, window=window, quantile=args.d2_quantile,
                                    sigma2=noise.sigma2, min_speed_mps=min_speed)
    if not math.isfinite(bound.d2):
        raise InputDataError(f"{names}: no stretch of driving as long as the {args.d2_window:g} s "
                             "fit for the second-difference bound")
    sensitivity = {
        f"{w:g}": {
            f"{q:g}": second_difference_bound(
                runs, window=window_samples(w, period), quantile=q, sigma2=noise.sigma2,
                min_speed_mps=min_speed).d2
            for q in SENSITIVITY_QUANTILES
        }
        for w in SENSITIVITY_WINDOWS_S
    }
    design = _design(length, bound.d2, noise.sigma2, delay)
    current = _design(dcfg.length, dcfg.second_difference_bound_mps,
                      dcfg.noise_variance_m2ps2, dcfg.delay_samples)
    current_j = worst_case_mse(current.taps, bound.d2, noise.sigma2, current.delay)
    measurement: dict[str, Any] = {
        "logs": [str(p) for p in args.from_log],
        "config": str(config_file),
        "frames": series.frames,
        "samples": series.stats.samples,
        "period_s": period,
        "velocity": series.velocity_from,
        "source_values": n_src,
        "source_interval_s": src_dt,
        "brake_signal": series.brake_signal,
        "min_speed_mps": min_speed,
        "steady_windows": noise.windows,
        "steady_window_s": noise.window_s,
        "steady_s": noise.seconds,
        "second_differences": noise.n_values,
        "source_noise_variance_m2ps2": noise.source_variance,
        "mad_noise_variance_m2ps2": noise.mad_variance,
        "plain_noise_variance_m2ps2": noise.plain_variance,
        "resolution_mps": series.resolution,
        "averaged": series.averaged,
        "quantisation_variance_m2ps2": noise.quantisation_variance,
        "quantisation_limited": noise.quantisation_limited,
        "lag1_correlation": noise.lag1_correlation,
        "grid_factor": noise.grid_factor,
        "noise_variance_m2ps2": noise.sigma2,
        "second_difference_bound_mps": bound.d2,
        "d2_window_s": args.d2_window,
        "d2_window_samples": bound.window,
        "d2_quantile": bound.quantile,
        "d2_maximum_mps": bound.maximum,
        "d2_noise_floor_mps": bound.noise_floor,
        "driving_s": bound.n_values * period,
        "lag_samples": design.lag_samples,
        "d2_sensitivity": sensitivity,
        "config_design": {
            "length": current.length, "d2": current.d2, "sigma2": current.sigma2,
            "delay": current.delay, "lag_samples": current.lag_samples,
            "worst_case_mse_measured": current_j,
        },
    }
    if args.json:
        print(json.dumps({**design.to_json_dict(), "measurement": measurement}))
    else:
        _print_measurement(measurement, noise, bound, design, current, current_j, braking_note)
        _print_text(design)
    return design


def yaml_float(x: float) -> str:
    """``x`` to 3 significant digits as a YAML 1.1 float (PyYAML reads ``3e-05`` as a string:
    the mantissa gets a decimal point)."""
    text = f"{x:.3g}"
    mantissa, e, exponent = text.partition("e")
    if "." not in mantissa and mantissa not in ("inf", "-inf", "nan"):
        mantissa += ".0"
    return mantissa + e + exponent


def _print_measurement(m: dict[str, Any], noise: NoiseEstimate, bound: SecondDifferenceBound,
                       design: OFDDesign, current: OFDDesign, current_j: float,
                       braking_note: str) -> None:
    period = m["period_s"]
    ms = period * 1e3
    print(f"measured from {len(m['logs'])} log(s): {m['frames']:,} frames, {m['samples']:,} "
          f"samples; velocity {m['velocity']} ({m['source_values']:,} values, median interval "
          f"{m['source_interval_s'] * 1e3:.1f} ms), estimator period {ms:g} ms")
    print(f"steady driving: {noise.windows} windows of {noise.window_s:g} s = {noise.seconds:g} s "
          f"above {m['min_speed_mps']:g} m/s, {braking_note}")
    print(f"noise: s^2 = {noise.source_variance:.3g} (m/s)^2 per velocity value: (1.4826 MAD)^2/6 "
          f"of {noise.n_values:,} second differences (plain variance/6: "
          f"{noise.plain_variance:.3g}; lag-1 correlation {noise.lag1_correlation:.2f}, "
          "white noise -0.67)")
    limit = "limiting: s^2 set to it" if noise.quantisation_limited else "not limiting"
    n = m["averaged"]
    print(f"  quantisation: resolution {m['resolution_mps']:.3g} m/s, q^2/12"
          f"{f' / {n} values averaged' if n > 1 else ''} = {noise.quantisation_variance:.3g} "
          f"(m/s)^2 ({limit})")
    print(f"  on the {ms:g} ms grid (linear interpolation, sum W^2/N = {noise.grid_factor:.3f}): "
          f"sigma^2 = {noise.sigma2:.3g} (m/s)^2 (sigma {math.sqrt(noise.sigma2):.3g} m/s)")
    jerk = bound.d2 / (period * period)
    q = "max" if bound.quantile == 1.0 else f"{bound.quantile * 100:g} %"
    print(f"second-difference bound: D2 = {bound.d2:.3g} m/s ({q} of |2c| of a "
          f"{bound.window}-sample ({bound.window * period:.3g} s) quadratic fit over "
          f"{m['driving_s']:.1f} s of driving above {m['min_speed_mps']:g} m/s; jerk "
          f"{jerk:.3g} m/s^3); max {bound.maximum:.3g}, noise floor {bound.noise_floor:.2g}")
    quantiles = "  ".join(f"{'max' if q == 1.0 else f'{q * 100:g} %':>9}"
                          for q in SENSITIVITY_QUANTILES)
    print(f"  sensitivity   window {quantiles}")
    for w, row in m["d2_sensitivity"].items():
        cells = "  ".join(f"{v:9.3g}" for v in row.values())
        print(f"  {'':13} {float(w):5.2f} s {cells}")
    rms = math.sqrt(design.worst_case_mse) / period
    rms_cur = math.sqrt(current_j) / period
    print(f"designed: m={design.length} delay={design.delay}: lag {design.lag_samples:.2f} "
          f"samples ({design.lag_samples * period:.3f} s), worst-case MSE "
          f"{design.worst_case_mse:.3g} (rms acceleration error {rms:.3g} m/s^2)")
    print(f"config's design (m={current.length}, d2={current.d2:g}, sigma2={current.sigma2:g}): "
          f"lag {current.lag_samples:.2f} samples ({current.lag_samples * period:.3f} s), "
          f"worst-case MSE under the measured inputs {current_j:.3g} (rms {rms_cur:.3g} m/s^2)")
    print("paste into estimator.differentiator:")
    print(f"    second_difference_bound_mps: {yaml_float(bound.d2)}")
    print(f"    noise_variance_m2ps2: {yaml_float(noise.sigma2)}")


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


def plot_design(design: OFDDesign, path: Path, image: str = "png",
                sample_rate_hz: float = 1.0) -> None:
    """Impulse response and magnitude response of the taps, as an image of format ``image``
    (see :func:`image_format`) written to exactly ``path``."""
    _matplotlib_canvas()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
        fig.savefig(path, dpi=100, format=image)
    except OSError as exc:
        raise OutputError(f"--plot {path}: cannot write ({exc.strerror or exc})") from None
    finally:
        plt.close(fig)
