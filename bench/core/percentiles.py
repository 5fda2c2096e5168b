"""Percentiles of a stream of timing values in fixed memory: exact while the stream is short, from a
fixed histogram beyond (a 10-hour soak has 36 million values of each quantity)."""

from __future__ import annotations

import math

import numpy as np


def exact(values: np.ndarray, prefix: str, unit: str = "us") -> dict[str, float]:
    if values.size == 0:
        return {}
    return {f"{prefix}_p50_{unit}": float(np.percentile(values, 50)),
            f"{prefix}_p99_{unit}": float(np.percentile(values, 99)),
            f"{prefix}_max_{unit}": float(np.max(values))}


EXACT_VALUES = 2**20  # values per quantity kept for exact percentiles (8 MiB each as float64)


class Distribution:
    """p50, p99 and max of a stream of values (us) in fixed memory. Exact (np.percentile, linear) while the
    stream holds at most `exact_values` values (None: no limit, views kept); beyond, a histogram: 0.1 us bins up to
    2**20 bins (104.8576 ms) in magnitude, then 1,024 bins per octave up to 4.5e14 us (larger values in the
    last bin), negatives mirrored: p50 and p99 within 0.05 us of np.percentile below 104.8576 ms, beyond
    within 2**-11 of the values they interpolate between. The max is always exact (NaN as np.max)."""

    PER_US, LINEAR, SUB = 10.0, 2**20, 2**10  # linear bins per us, linear bins, bins per octave above them
    NBINS = LINEAR + 32 * SUB  # 4.3 MB of int32 counts per sign (a bin holds 2**31 values: 24 days at 1 kHz)
    TOP = float(np.nextafter(2.0**52, 0.0))

    def __init__(self, exact_values: int | None = EXACT_VALUES) -> None:
        self.exact_values, self.n, self._max = exact_values, 0, None
        self._kept: list[np.ndarray] | None = []  # the values while exact, None once counted in the histogram
        self._pos: np.ndarray | None = None  # counts by bin of values >= 0 (then of |values| < 0, from the first)
        self._neg: np.ndarray | None = None

    @property
    def exact(self) -> bool:
        return self._kept is not None

    def add(self, values: np.ndarray) -> None:
        if values.size == 0:
            return
        self.n += values.size
        self._max = values.max() if self._max is None else np.maximum(self._max, values.max())
        if self._kept is not None and (self.exact_values is None or self.n <= self.exact_values):
            self._kept.append(values if self.exact_values is None else values.copy())  # a view keeps its whole chunk
            return
        if self._kept is not None:
            kept, self._kept, self._pos = self._kept, None, np.zeros(self.NBINS, np.int32)
            for v in kept:
                self._count(v)
        self._count(values)

    def _count(self, values: np.ndarray) -> None:
        v = values[~np.isnan(values)]
        if (v < 0).any():
            self._neg = np.zeros(self.NBINS, np.int32) if self._neg is None else self._neg
            np.add.at(self._neg, self._bins(-v[v < 0]), 1)
        np.add.at(self._pos, self._bins(v[v >= 0]), 1)

    @classmethod
    def _bins(cls, magnitude: np.ndarray) -> np.ndarray:
        u = np.minimum(magnitude * cls.PER_US, cls.TOP)
        b, big = u.astype(np.int64), u >= cls.LINEAR
        m, e = np.frexp(u[big])  # u = m * 2**e, 0.5 <= m < 1: octave e - 1 - 20 above LINEAR
        b[big] = cls.LINEAR + (e.astype(np.int64) - 21) * cls.SUB + ((2 * m - 1) * cls.SUB).astype(np.int64)
        return b

    @classmethod
    def _middle(cls, b: int) -> float:
        octave, sub = divmod(b - cls.LINEAR, cls.SUB)
        return ((b + 0.5) if b < cls.LINEAR else math.ldexp(1 + (sub + 0.5) / cls.SUB, 20 + octave)) / cls.PER_US

    def _percentiles(self, qs: tuple[float, ...]) -> list[float]:
        """np.percentile's linear method on the bins' middles (negatives' bins reversed in front), at most the max."""
        neg = self._neg if self._neg is not None else np.zeros(0, np.int64)
        cum = np.cumsum(np.concatenate([neg[::-1], self._pos]), dtype=np.int64)
        n = int(cum[-1])

        def value(rank: int) -> float:
            i = int(np.searchsorted(cum, rank, side="right"))
            return min(-self._middle(neg.size - 1 - i) if i < neg.size else self._middle(i - neg.size), float(self._max))

        out = []
        for q in qs:
            h = (n - 1) * q / 100
            a, b = value(math.floor(h)), value(min(math.floor(h) + 1, n - 1))
            out.append(a + (h - math.floor(h)) * (b - a))
        return out

    def summary(self, prefix: str) -> dict[str, float]:
        """`exact` of all the values added."""
        if self._kept is not None:
            return exact(np.concatenate(self._kept), prefix) if self._kept else {}
        p50, p99 = (math.nan, math.nan) if np.isnan(self._max) else self._percentiles((50, 99))
        return {f"{prefix}_p50_us": p50, f"{prefix}_p99_us": p99, f"{prefix}_max_us": float(self._max)}
