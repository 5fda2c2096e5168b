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


def sensor_array(s: SensorParams) -> np.ndarray:
    """Flat layout for the kernels: [noise, resolution, offset, range]."""
    return np.array([s.lvdt_noise_m, s.lvdt_resolution_m, s.lvdt_offset_m, s.lvdt_range_m])


def lvdt(x: float, noise: float, sp: np.ndarray) -> float:
    """What the LVDT reports for true position x, given one standard-normal sample."""
    y = x + sp[2] + sp[0] * noise
    if sp[1] > 0.0:
        y = math.floor(y / sp[1] + 0.5) * sp[1]
    return min(max(y, -sp[3]), sp[3])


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
        return np.array([self.next() for _ in range(n)])


STREAM_LVDT, STREAM_PA, STREAM_PB, STREAM_ENC, STREAM_FAULT = range(5)
