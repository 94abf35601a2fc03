"""Input that gave the estimator nothing to work on, said loudly (exit 66, ``EX_NOINPUT``).

A log of another car, the wrong ``--config`` (or the default ``config.yaml`` picked up without
``--config``), an empty log: every frame is ignored as unmapped, the summary is all zeros, and
the command used to exit 0 as if it had judged the road. :func:`nothing_estimated` names the
likely cause; the commands print it as a warning and end with
:class:`~service.errors.NoInputError` after their outputs are written.
"""

from __future__ import annotations

from pathlib import Path

from service.can.decoder import DecodeStats
from service.can.mapping import InputMapping

MAX_IDS_NAMED = 6


def mapped_ids_text(mapping: InputMapping) -> str:
    """``0x0B0 WheelSpeeds, 0x0B1 BrakeStatus``: the IDs the configuration reads."""
    names = [f"0x{fid:X} {m.name}" for (fid, _ext), m in sorted(mapping.messages.items())]
    more = len(names) - MAX_IDS_NAMED
    return ", ".join(names[:MAX_IDS_NAMED]) + (f" and {more} more" if more > 0 else "")


def config_hint(config: Path, given: bool) -> str:
    """How to give the right configuration: the default one was used, or this one was named."""
    if not given:
        return f"no --config was given, so the default {config} was used: name this car's " \
               "configuration with --config CFG"
    return f"is {config} the configuration of this car?"


def nothing_estimated(frames: int, stats: DecodeStats, mapping: InputMapping, config: Path,
                      config_given: bool) -> str | None:
    """``None`` when the decoder gave the estimator at least one sample; otherwise the one-line
    warning (without the ``roadfriction: warning:`` prefix) naming the likely cause.

    Args:
        frames: frames read from the input (every ID).
        stats: the decoder's counts after the run.
        mapping: the configuration's input mapping.
        config: the configuration file; ``config_given``: named on the command line.
    """
    if stats.samples > 0:
        return None
    hint = config_hint(config, config_given)
    if frames == 0:
        return "no CAN frame in the input (an empty log?): nothing was estimated"
    if stats.accepted == 0:
        dropped = sum(stats.dropped.values())
        if dropped:
            reasons = ", ".join(f"{k} {v:,}" for k, v in sorted(stats.dropped.items()))
            return (f"no mapped frame was accepted: all {dropped:,} frames of mapped IDs were "
                    f"dropped ({reasons}), so nothing was estimated; the mapping does not fit "
                    f"these frames ({hint})")
        return (f"no mapped frame: none of the {frames:,} frames has an ID that {config} maps "
                f"({mapped_ids_text(mapping)}), so nothing was estimated: a log of another car "
                f"or bus, or the wrong configuration ({hint})")
    wheels = ", ".join(sorted({m.name for m in mapping.messages.values() if m.wheels}))
    return (f"{stats.accepted:,} mapped frames were accepted but none gave a wheel-speed sample "
            f"(no valid {wheels} values), so nothing was estimated ({hint})")
