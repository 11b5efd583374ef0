"""Percentiles of a stream in bounded memory.

`Sample` keeps every value (int64 nanoseconds) up to `EXACT_MAX` of them, so the
percentiles of a capture of up to about a quarter of an hour at 1 kHz are exact and computed
as `canarm.hil.floors.stats_us` computes the real-time report's (numpy's linear
interpolation).  Past that it folds the values into a histogram of 100 ns bins (values up to
±20 ms; beyond, 10 µs bins up to ±2 s; beyond that, clamped, with the true min and max kept):
6.4 MB a sample at any length, and each percentile within half a bin (50 ns; 5 µs past
20 ms) of the exact one.  `exact` says which was the case.  A capture's timestamps are 1 µs (candump -L)
or coarser, so 100 ns bins add nothing that the capture itself does not have.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np

__all__ = ["Sample", "EXACT_MAX", "stats_dict"]

EXACT_MAX: Final = 1_000_000
_FINE_NS: Final = 100
_FINE_SPAN: Final = 200_000  # bins each side: ±20 ms at 100 ns
_COARSE_NS: Final = 10_000
_COARSE_SPAN: Final = 200_000  # ±2 s at 10 µs


class Sample:
    """Values in nanoseconds, fed a numpy array at a time."""

    __slots__ = ("_parts", "_n_parts", "_hist_fine", "_hist_coarse", "n", "total", "lo", "hi")

    def __init__(self) -> None:
        self._parts: list[np.ndarray] = []
        self._n_parts = 0
        self._hist_fine: np.ndarray | None = None
        self._hist_coarse: np.ndarray | None = None
        self.n = 0
        self.total = 0.0
        self.lo: int | None = None
        self.hi: int | None = None

    @property
    def exact(self) -> bool:
        return self._hist_fine is None

    def add(self, values: np.ndarray) -> None:
        v = np.asarray(values, dtype=np.int64)
        if v.size == 0:
            return
        self.n += int(v.size)
        self.total += float(v.sum(dtype=np.float64))
        lo, hi = int(v.min()), int(v.max())
        self.lo = lo if self.lo is None else min(self.lo, lo)
        self.hi = hi if self.hi is None else max(self.hi, hi)
        if self._hist_fine is None:
            self._parts.append(v)
            self._n_parts += int(v.size)
            if self._n_parts <= EXACT_MAX:
                return
            v = np.concatenate(self._parts)
            self._parts = []
            self._hist_fine = np.zeros(2 * _FINE_SPAN + 1, dtype=np.int64)
            self._hist_coarse = np.zeros(2 * _COARSE_SPAN + 1, dtype=np.int64)
        self._fold(v)

    def _fold(self, v: np.ndarray) -> None:
        assert self._hist_fine is not None and self._hist_coarse is not None
        fine = np.rint(v / _FINE_NS).astype(np.int64)
        inside = np.abs(fine) <= _FINE_SPAN
        self._hist_fine += np.bincount(fine[inside] + _FINE_SPAN, minlength=self._hist_fine.size)
        if not inside.all():
            coarse = np.clip(np.rint(v[~inside] / _COARSE_NS).astype(np.int64), -_COARSE_SPAN, _COARSE_SPAN)
            self._hist_coarse += np.bincount(coarse + _COARSE_SPAN, minlength=self._hist_coarse.size)

    def values(self) -> np.ndarray | None:
        """Every value, while exact."""
        if self._hist_fine is not None:
            return None
        return np.concatenate(self._parts) if self._parts else np.empty(0, dtype=np.int64)

    def _hist_points(self) -> tuple[np.ndarray, np.ndarray]:
        """(bin centres in ns, counts), ascending."""
        assert self._hist_fine is not None and self._hist_coarse is not None
        fi = np.nonzero(self._hist_fine)[0]
        ci = np.nonzero(self._hist_coarse)[0]
        centres = np.concatenate([(fi - _FINE_SPAN) * _FINE_NS, (ci - _COARSE_SPAN) * _COARSE_NS]).astype(np.float64)
        counts = np.concatenate([self._hist_fine[fi], self._hist_coarse[ci]])
        order = np.argsort(centres, kind="stable")
        return centres[order], counts[order]

    def percentiles(self, qs: list[float]) -> list[float]:
        """Percentiles (0..100) in ns: numpy's linear interpolation while exact; from the
        histogram (the bin centre of the rank, as the same interpolation) after."""
        if self.n == 0:
            return [float("nan")] * len(qs)
        v = self.values()
        if v is not None:
            return [float(x) for x in np.percentile(v, qs)]
        centres, counts = self._hist_points()
        cum = np.cumsum(counts)
        out = []
        for q in qs:
            rank = q / 100.0 * (self.n - 1)
            lo_i = int(np.searchsorted(cum, np.floor(rank) + 1))
            hi_i = int(np.searchsorted(cum, np.ceil(rank) + 1))
            frac = rank - np.floor(rank)
            out.append(float(centres[lo_i] * (1 - frac) + centres[min(hi_i, centres.size - 1)] * frac))
        return out

    def count_above(self, threshold_ns: float) -> int:
        v = self.values()
        if v is not None:
            return int(np.count_nonzero(v > threshold_ns))
        centres, counts = self._hist_points()
        return int(counts[centres > threshold_ns].sum())

    def histogram(self, bins: int = 60) -> tuple[np.ndarray, np.ndarray]:
        """(edges in ns, counts) over [lo, hi], for a plot."""
        if self.n == 0:
            return np.array([0.0, 1.0]), np.zeros(1, dtype=np.int64)
        lo, hi = float(self.lo), float(self.hi)
        if hi <= lo:
            hi = lo + 1.0
        edges = np.linspace(lo, hi, bins + 1)
        v = self.values()
        if v is not None:
            counts, _ = np.histogram(v, bins=edges)
        else:
            centres, c = self._hist_points()
            counts, _ = np.histogram(np.clip(centres, lo, hi), bins=edges, weights=c)
        return edges, counts.astype(np.int64)


def stats_dict(s: Sample, scale: float = 1e3) -> dict[str, Any]:
    """``{n, p50, p99, p999, max, mean}`` in µs (``scale`` ns per unit) as the real-time
    report's `stats_us`, plus ``min``, ``p0.1`` and ``exact``."""
    if s.n == 0:
        return {"n": 0, "p50": None, "p99": None, "p999": None, "max": None, "mean": None, "min": None,
                "p0.1": None, "exact": True}
    p01, p50, p99, p999 = s.percentiles([0.1, 50.0, 99.0, 99.9])
    return {"n": s.n, "p50": p50 / scale, "p99": p99 / scale, "p999": p999 / scale,
            "max": float(s.hi) / scale, "mean": s.total / s.n / scale, "min": float(s.lo) / scale,
            "p0.1": p01 / scale, "exact": s.exact}
