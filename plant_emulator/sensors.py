"""Seeded sensor models: LVDT, pressure transducers, motor encoder.

Noise is drawn up front from numpy's PCG64 in blocks (`NoiseSource`), so a run with the same
seed sees the same samples whether the plant runs in-process, in lockstep or in real time.
"""

from __future__ import annotations

import math

import numpy as np

from plant_emulator.params import SensorParams

LVDT_LSB = 1e-8  # the DBC's position resolution, m
PRESSURE_LSB = 10.0  # Pa
SPEED_LSB = 1e-4  # rad/s


def quantise(value: float, step: float) -> float:
    return math.floor(value / step + 0.5) * step if step > 0.0 else value


# the flat layout the kernels index by name (sensor_array builds it, nothing else does); numba freezes
# these into bench/nodes/inprocess.py's cached kernel: a change here needs its cache cleared (touch that file)
S_NOISE, S_RESOLUTION, S_OFFSET, S_RANGE = range(4)


def sensor_array(s: SensorParams) -> np.ndarray:
    """Flat layout for the kernels: S_NOISE, S_RESOLUTION, S_OFFSET, S_RANGE."""
    out = np.empty(4)
    out[S_NOISE], out[S_RESOLUTION] = s.lvdt_noise_m, s.lvdt_resolution_m
    out[S_OFFSET], out[S_RANGE] = s.lvdt_offset_m, s.lvdt_range_m
    return out


def lvdt(x: float, noise: float, sp: np.ndarray | tuple[float, ...]) -> float:
    """What the LVDT reports for true position x, given one standard-normal sample."""
    y = x + sp[S_OFFSET] + sp[S_NOISE] * noise
    if sp[S_RESOLUTION] > 0.0:
        y = math.floor(y / sp[S_RESOLUTION] + 0.5) * sp[S_RESOLUTION]
    return min(max(y, -sp[S_RANGE]), sp[S_RANGE])


class NoiseSource:
    """Standard-normal samples in fixed blocks: the k-th draw never depends on the rate."""

    BLOCK = 4096

    def __init__(self, seed: int, stream: int) -> None:
        self._rng = np.random.Generator(np.random.PCG64([seed, stream]))
        self._buf = self._rng.standard_normal(self.BLOCK)
        self._i = 0

    def next(self) -> float:
        if self._i == self.BLOCK:
            self._rng.standard_normal(out=self._buf)
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return float(v)

    def take(self, n: int) -> np.ndarray:
        """The next n samples, the same as n calls of `next` (block by block: an in-process run takes 40,000+)."""
        out = np.empty(n)
        i = 0
        while i < n:
            if self._i == self.BLOCK:
                self._rng.standard_normal(out=self._buf)
                self._i = 0
            m = min(n - i, self.BLOCK - self._i)
            out[i : i + m] = self._buf[self._i : self._i + m]
            self._i += m
            i += m
        return out


STREAM_LVDT, STREAM_PA, STREAM_PB, STREAM_ENC, STREAM_FAULT = range(5)
