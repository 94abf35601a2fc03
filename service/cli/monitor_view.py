"""What ``roadfriction monitor`` prints: one line per event, at a rate a person can read.

Every line starts with the time since the monitor started, on the frames' time base
(``t=  12.3s``). What is printed:

- ``in:``, the decoded inputs (wheel speeds, ground speed, brake, ABS) and the mapped
  messages' rates, at most once per ``inputs_every_s`` (1 s by default) while inputs arrive;
- ``brake:``, each maneuver's verdict as it ends: class, k, k*, demand and what it rests on,
  then ``would publish``: the frame that carries it, as it would go out (ID#data) and decoded;
- ``would publish`` also whenever the published class or qualifier changes (a timeout, a bus
  error), not for the cyclic frames in between (10 a second);
- ``warning:`` lines as things happen: no mapped frame yet (with the IDs that do arrive), a
  mapped message not seen yet, stale or fresh again, a bad frame (checksum, counter, short
  frame, a value "not available" or out of range) — the first of each kind at once, then at
  most one line per second per message and kind with the count — and error frames.

The verdict and frame lines follow the demo's live view (``service/cli/demo.py``) in wording.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, TextIO

import can

from service.can.encoder import FrameContent
from service.can.error_frames import ErrorState
from service.core.estimator import VehicleRecord

PROBLEM_REPEAT_S = 1.0
"""A bad frame of a kind already reported is summed up at most this often (per message)."""

_REASONS = {
    "checksum": "checksum error",
    "short_frame": "frame shorter than its DBC length",
    "remote_frame": "remote frame",
    "bad_timestamp": "unusable timestamp",
    "counter_repeated": "alive counter repeated",
    "counter_invalid": "alive counter invalid",
    "counter_lost_frames": "alive counter skipped (frames lost)",
    "counter_wrong_sequence": "alive counter out of sequence",
}


def reason_text(key: str) -> str:
    """Words for a decoder statistics key (``checksum``, ``sna WheelSpeedFL``, …)."""
    if key in _REASONS:
        return _REASONS[key]
    kind, _, signal = key.partition(" ")
    if kind == "sna":
        return f"{signal} not available"
    if kind == "out_of_range":
        return f"{signal} out of range"
    if kind == "qualifier":
        return f"{signal} says the value is invalid"
    return key.replace("_", " ")


def message_label(name: str, frame_id: int, extended: bool) -> str:
    """``WheelSpeeds (0x0B0)``; 8 hex digits for an extended ID."""
    return f"{name} (0x{frame_id:08X})" if extended else f"{name} (0x{frame_id:03X})"


def _num(value: float | None, fmt: str) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else (
        format(value, fmt))


class MonitorView:
    """Formats and throttles the monitor's lines (see the module docstring).

    Args:
        stream: where the lines go (flushed after each).
        t0: the time the monitor started, on the frames' time base (``t=`` is relative to it).
        inputs_every_s: least time between two ``in:`` lines.
    """

    def __init__(self, stream: TextIO, t0: float, inputs_every_s: float = 1.0) -> None:
        self.stream = stream
        self.t0 = t0
        self.inputs_every_s = inputs_every_s
        self._next_inputs = -math.inf
        self._last_published: tuple[str, str] | None = None
        self._verdict_pending = False
        # (message label, reason) -> (count since the last line, when the next line may go out)
        self._problems: dict[tuple[str, str], tuple[int, float]] = {}
        self.verdicts = 0
        self.would_publish = 0
        self.warnings = 0

    # -- output ------------------------------------------------------------------------------

    def line(self, t: float | None, text: str) -> None:
        """One line, stamped ``t=`` (``None``: no stamp)."""
        stamp = "" if t is None else f"t={t - self.t0:7.1f}s  "
        self.stream.write(f"{stamp}{text}\n")
        self.stream.flush()

    def warning(self, t: float, text: str) -> None:
        """A ``warning:`` line."""
        self.warnings += 1
        self.line(t, f"warning: {text}")

    # -- events ------------------------------------------------------------------------------

    def inputs(self, t: float, wheels: Sequence[float], velocity: float | None,
               brake: bool | None, pressure: float | None, abs_active: bool | None,
               rates: Sequence[tuple[str, float]]) -> None:
        """The decoded inputs, if the last ``in:`` line is ``inputs_every_s`` old."""
        if t < self._next_inputs:
            return
        self._next_inputs = t + self.inputs_every_s
        fl, fr, rl, rr = (_num(w, ".2f") for w in wheels)
        on_off = {None: "-", True: "on", False: "off"}
        rate_text = ", ".join(f"{name} {hz:.0f}/s" for name, hz in rates)
        self.line(t, f"in: fl {fl} fr {fr} rl {rl} rr {rr} m/s  v {_num(velocity, '.2f')}  "
                     f"brake {on_off[brake]} {_num(pressure, '.1f')} bar  "
                     f"ABS {on_off[abs_active]}  [{rate_text}]")

    def first_frame(self, t: float, label: str) -> None:
        """The first frame of a mapped message."""
        self.line(t, f"receiving {label}")

    def problem(self, t: float, label: str, reason: str) -> None:
        """A bad frame of ``label``: printed at once the first time, then summed up."""
        key = (label, reason)
        count, next_at = self._problems.get(key, (0, -math.inf))
        if t >= next_at:
            self.warning(t, f"{label}: {reason}" + (f" (and {count} more since the last line)"
                                                    if count else ""))
            self._problems[key] = (0, t + PROBLEM_REPEAT_S)
        else:
            self._problems[key] = (count + 1, next_at)

    def flush_problems(self, t: float) -> None:
        """Sum up the bad frames counted but not yet printed whose line is due."""
        for (label, reason), (count, next_at) in list(self._problems.items()):
            if count and t >= next_at:
                self.warning(t, f"{label}: {reason} ×{count} in the last "
                                f"{PROBLEM_REPEAT_S + t - next_at:.1f} s")
                self._problems[(label, reason)] = (0, t + PROBLEM_REPEAT_S)

    def error_frame(self, t: float, state: ErrorState) -> None:
        """An error frame: what the controller reports."""
        what = ("bus-off" if state.bus_off else "error-passive" if state.error_passive
                else "error warning" if state.warning else "recovered" if state.recovered
                else "bus error")
        self.problem(t, "error frame", what)

    def no_mapped_frame(self, t: float, waited_s: float, expected: Sequence[str],
                        others: Sequence[tuple[int, bool, int]], n_others: int,
                        bus: str) -> None:
        """No mapped frame after ``waited_s``: what is awaited and what does arrive (``bus``:
        the bus manager's one-line state, ``can0 open``)."""
        seen = ", ".join((f"0x{i:08X}" if ext else f"0x{i:03X}") + f" ×{n}"
                         for i, ext, n in others)
        arriving = (f"{n_others} other frames arrived ({seen})" if n_others
                    else f"no frame at all arrived (bus {bus})")
        self.warning(t, f"no mapped frame in {waited_s:.0f} s (waiting for "
                        f"{', '.join(expected)}); {arriving}")

    def not_seen(self, t: float, label: str, waited_s: float) -> None:
        """A mapped message that has not arrived while others have."""
        self.warning(t, f"no {label} frame in {waited_s:.0f} s")

    def stale(self, t: float, label: str, age_s: float | None, timeout_s: float) -> None:
        """A mapped message has no valid frame within its timeout (``age_s``: since the last
        valid one; ``None``: none valid yet, every one failed a check)."""
        since = "yet" if age_s is None else f"for {age_s:.2f} s"
        self.warning(t, f"{label} stale: no valid frame {since} (timeout {timeout_s:.2f} s)")

    def fresh_again(self, t: float, label: str) -> None:
        """A stale message has valid frames again."""
        self.line(t, f"{label} arriving again")

    def verdict(self, t: float, record: VehicleRecord) -> None:
        """A maneuver's verdict, known at ``t`` (the frame that ended it); then
        (:meth:`published`) the frame carrying it."""
        est = record.estimate
        self.verdicts += 1
        self._verdict_pending = True
        k = f"{est.k:5.1f}" if est.k is not None else "  -  "
        self.line(t, f"brake: {est.friction_class.name:<13} k={k} "
                     f"k*={est.k_star:5.1f} demand {est.demand:.2f} ({est.basis or '-'})")
        if not est.plausible:
            self.line(None, f"           implausible: {est.problem}")
        if record.tyre_change:
            self.line(None, f"           change of tyre detected: k* {record.k_star_before:.1f}"
                            f" -> {record.k_star_after:.1f}")

    def published(self, frame: can.Message, content: FrameContent) -> None:
        """A frame the service would publish: shown after a verdict and on every change of
        class or qualifier."""
        self.would_publish += 1
        key = (content.friction_class.name, content.qualifier.name)
        if key == self._last_published and not self._verdict_pending:
            return
        self._last_published = key
        indent = "  " if self._verdict_pending else ""
        self._verdict_pending = False
        ident = (f"{frame.arbitration_id:08X}" if frame.is_extended_id
                 else f"{frame.arbitration_id:03X}")
        self.line(frame.timestamp,
                  f"{indent}would publish {ident}#{bytes(frame.data).hex().upper()}: "
                  f"{key[0]}, qualifier {key[1]}, k={_num(content.k, '.1f')} "
                  f"k*={_num(content.k_star, '.1f')} demand={_num(content.demand, '.2f')}")

    def summary(self, frames: int, mapped: int, sent: int, seconds: float,
                extra: dict[str, Any] | None = None) -> None:
        """The last line: what was seen, and that nothing was sent."""
        more = "".join(f", {k} {v}" for k, v in (extra or {}).items())
        self.line(None, f"monitor: {frames} frames in {seconds:.1f} s ({mapped} mapped), "
                        f"{self.verdicts} maneuvers, {self.would_publish} frames it would have "
                        f"published, {sent} sent{more}")
