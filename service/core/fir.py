"""Streaming application of a precomputed FIR filter, O(m) per sample."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt


def fir_lag(taps: npt.ArrayLike) -> float:
    """DC group delay −½·Σ i²·wᵢ of ramp-exact taps (applied to ``[xₙ, xₙ₋₁, …]``), samples.

    On x = c·n²/2 the output is c·Σwᵢ(n − i)²/2 = c·(n + ½Σi²wᵢ) when Σwᵢ = 0 and
    Σi·wᵢ = −1, i.e. the derivative at n − lag. It equals the nominal d − ½ for the
    finite difference and for Savitzky-Golay with ``polyorder`` ≥ 2, is (m − 1)/2 for the
    least-squares slope whatever its ``delay``, and for an OFD it is generally larger than
    d − ½ (the design smooths across the window; e.g. ≈ 17.1 for m = 40, Δ2 = 2e-4,
    σ² = 0.04, d = 1).
    """
    w = np.asarray(taps, dtype=np.float64)
    i = np.arange(w.size, dtype=np.float64)
    return float(-0.5 * (i * i) @ w)


class StreamingDifferentiator(Protocol):
    """One sample in, one derivative estimate out (per-sample units: divide by the period).

    ``lag_samples``: the instant the estimate refers to, in samples before the newest one (for
    a constant acceleration the estimate equals the true derivative at n − lag).
    """

    @property
    def lag_samples(self) -> float: ...

    def push(self, x: float) -> float | None: ...

    def reset(self) -> None: ...


class StreamingFIR:
    """Applies taps ``w`` to the newest ``m`` samples: yₙ = Σᵢ wᵢ·xₙ₋ᵢ.

    The ring buffer is stored twice in a row (positions i and i + m), so the newest m samples
    are always one contiguous slice and each output is a single dot product of m terms. The m
    slices are views made once (they see every write to the buffer), and the product is the
    taps' ``dot`` of one: the same BLAS dot as ``taps @ slice``, without making a slice and
    without the matmul dispatch per sample.
    """

    __slots__ = ("_buf", "_count", "_dot", "_head", "_lag", "_len", "_taps_rev", "_windows")

    def __init__(self, taps: Sequence[float], lag_samples: float = 0.0) -> None:
        if len(taps) < 1:
            raise ValueError("an FIR filter needs at least one tap")
        self._lag = lag_samples
        self._len = len(taps)
        # Reversed taps line up with the buffer, which is stored oldest-first.
        self._taps_rev = np.asarray(taps, dtype=np.float64)[::-1].copy()
        self._buf = np.zeros(2 * self._len)
        self._head = 0
        self._count = 0
        self._bind()

    def _bind(self) -> None:
        # Window h holds the newest m samples, oldest first, when the oldest is at h.
        self._windows = [self._buf[h : h + self._len] for h in range(self._len)]
        self._dot = self._taps_rev.dot

    def __getstate__(self) -> dict[str, Any]:
        """Copies and pickles carry the buffer; the windows are views of it and are made anew
        (copied, they would be arrays of their own that never see a write)."""
        return {"taps_rev": self._taps_rev, "buf": self._buf, "head": self._head,
                "count": self._count, "lag": self._lag}

    def __reduce__(self) -> tuple[Any, ...]:
        # Rebuilt through __init__ and then given the state: a compiled (mypyc) class is made
        # only by its constructor, which needs the taps.
        return (StreamingFIR, (self.taps, self._lag), self.__getstate__())

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._taps_rev = state["taps_rev"]
        self._buf = state["buf"]
        self._len = len(self._taps_rev)
        self._head = state["head"]
        self._count = state["count"]
        self._lag = state["lag"]
        self._bind()

    @property
    def length(self) -> int:
        """Number of taps m."""
        return self._len

    @property
    def lag_samples(self) -> float:
        """The delay its output refers to, samples (as given; see
        :func:`fir_lag`)."""
        return self._lag

    @property
    def taps(self) -> tuple[float, ...]:
        """The taps w, ``w[0]`` multiplying the newest sample."""
        return tuple(float(x) for x in self._taps_rev[::-1])

    @property
    def ready(self) -> bool:
        """True once m samples have arrived since the last reset."""
        return self._count >= self._len

    def reset(self) -> None:
        """Forget all samples (after a gap or a timestamp jump)."""
        self._count = 0
        self._head = 0

    def push(self, x: float) -> float | None:
        """Add sample xₙ; return yₙ, or ``None`` until the window is full."""
        head = self._head
        buf = self._buf
        buf[head] = x
        buf[head + self._len] = x
        head += 1
        if head == self._len:
            head = 0
        self._head = head
        if self._count < self._len:
            self._count += 1
            if self._count < self._len:
                return None
        # Oldest sample is at `head`; the slice [head, head+m) is oldest → newest.
        return float(self._dot(self._windows[head]))
