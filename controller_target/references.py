"""Position references with their first three derivatives, generated in blocks.

Back-stepping needs x_d, x_d', x_d'', x_d''' (eqs. 13-27). Analytic references give them
exactly; the square wave and file references pass through a 4th-order critically damped
prefilter 1/(tau s + 1)^4 whose states are the derivatives, so the law never sees a step.
"""

from __future__ import annotations

import csv
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from controller_target.errors import ConfigError


class Reference(ABC):
    """A reference generated sample by sample on the controller's clock."""

    kind: ClassVar[str]
    _registry: ClassVar[dict[str, type[Reference]]] = {}

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        if "kind" in cls.__dict__:
            Reference._registry[cls.kind] = cls

    @abstractmethod
    def block(self, t: np.ndarray) -> np.ndarray:
        """Rows [x_d, x_d', x_d'', x_d'''] at the (increasing, contiguous) times t."""


def _sinusoid(t: np.ndarray, a: float, w: float) -> np.ndarray:
    """x = a sin(w t) and its first three derivatives, a row per time."""
    s, c = np.sin(w * t), np.cos(w * t)
    return np.column_stack([a * s, a * w * c, -a * w * w * s, -a * w**3 * c])


@dataclass
class Seed(Reference):
    """Eq. (44): x_d = sin(0.25 pi t) + sin(0.05 pi t) cm."""

    kind: ClassVar[str] = "seed"
    amplitude_m: float = 0.01

    def block(self, t: np.ndarray) -> np.ndarray:
        return _sinusoid(t, self.amplitude_m, 0.25 * math.pi) + _sinusoid(t, self.amplitude_m, 0.05 * math.pi)


@dataclass
class Sine(Reference):
    kind: ClassVar[str] = "sine"
    amplitude_m: float = 0.01
    frequency_hz: float = 0.5
    offset_m: float = 0.0

    def block(self, t: np.ndarray) -> np.ndarray:
        out = _sinusoid(t, self.amplitude_m, 2 * math.pi * self.frequency_hz)
        out[:, 0] += self.offset_m
        return out


@dataclass
class Chirp(Reference):
    """Linear chirp f0 -> f1 over `sweep_s` (derivatives by the chain rule)."""

    kind: ClassVar[str] = "chirp"
    amplitude_m: float = 0.005
    f0_hz: float = 0.1
    f1_hz: float = 5.0
    sweep_s: float = 20.0

    def block(self, t: np.ndarray) -> np.ndarray:
        k = (self.f1_hz - self.f0_hz) / self.sweep_s
        tt = np.minimum(t, self.sweep_s)
        ph = 2 * math.pi * (self.f0_hz * tt + 0.5 * k * tt * tt)
        w = 2 * math.pi * (self.f0_hz + k * tt)
        wd = np.where(t < self.sweep_s, 2 * math.pi * k, 0.0)
        a = self.amplitude_m
        s, c = np.sin(ph), np.cos(ph)
        x1 = a * w * c
        x2 = a * (wd * c - w * w * s)
        x3 = a * (-3 * w * wd * s - w**3 * c)
        return np.column_stack([a * s, x1, x2, x3])


class _Prefiltered(Reference):
    """A raw (possibly discontinuous) signal through 1/(tau s + 1)^4, integrated exactly."""

    tau_s: float

    def __post_init__(self) -> None:
        if self.tau_s <= 0:
            raise ConfigError(f"reference.tau_s: expected > 0, got {self.tau_s}")
        self._state = None  # four cascaded first-order stages
        self._t_last: float | None = None

    @abstractmethod
    def raw(self, t: np.ndarray) -> np.ndarray: ...

    def block(self, t: np.ndarray) -> np.ndarray:
        raw = self.raw(t)
        out = np.zeros((t.size, 4))
        if self._state is None:
            self._state = np.full(4, raw[0])
            self._raw_last = raw[0]
        s = self._state
        tau = self.tau_s
        for i in range(t.size):
            if self._t_last is not None:
                _advance(s, self._raw_last, tau, t[i] - self._t_last)
            out[i] = (
                s[3],
                (s[2] - s[3]) / tau,
                (s[1] - 2 * s[2] + s[3]) / tau**2,
                (s[0] - 3 * s[1] + 3 * s[2] - s[3]) / tau**3,
            )
            self._t_last = t[i]
            self._raw_last = raw[i]
        return out


def _advance(s: np.ndarray, r: float, tau: float, h: float) -> None:
    """Exact step of four cascaded lags over h with input r held."""
    n = max(1, math.ceil(h / (tau / 20)))
    dt = h / n
    e = math.exp(-dt / tau)
    for _ in range(n):
        prev = r
        for j in range(4):
            s[j] = prev + (s[j] - prev) * e
            prev = s[j]


@dataclass
class Square(_Prefiltered):
    kind: ClassVar[str] = "square"
    amplitude_m: float = 0.01
    period_s: float = 8.0
    offset_m: float = 0.0
    tau_s: float = 0.05

    def raw(self, t: np.ndarray) -> np.ndarray:
        phase = np.mod(t, self.period_s) / self.period_s
        return self.offset_m + np.where(phase < 0.5, self.amplitude_m, -self.amplitude_m)


@dataclass
class Step(_Prefiltered):
    kind: ClassVar[str] = "step"
    amplitude_m: float = 0.01
    at_s: float = 0.5
    tau_s: float = 0.02

    def raw(self, t: np.ndarray) -> np.ndarray:
        return np.where(t >= self.at_s, self.amplitude_m, 0.0)


@dataclass
class Trapezoid(_Prefiltered):
    """Ramp up, hold, ramp down, hold; repeats."""

    kind: ClassVar[str] = "trapezoid"
    amplitude_m: float = 0.01
    ramp_s: float = 1.0
    hold_s: float = 1.0
    tau_s: float = 0.02

    def raw(self, t: np.ndarray) -> np.ndarray:
        cycle = 2 * (self.ramp_s + self.hold_s)
        ph = np.mod(t, cycle)
        a, r, h = self.amplitude_m, self.ramp_s, self.hold_s
        up = np.clip(ph / r, 0, 1)
        down = np.clip((ph - r - h) / r, 0, 1)
        return a * (up - down)


@dataclass
class FromFile(_Prefiltered):
    """CSV with columns t, x_d (metres), linearly interpolated, then prefiltered."""

    kind: ClassVar[str] = "file"
    path: str = ""
    tau_s: float = 0.02

    def __post_init__(self) -> None:
        super().__post_init__()
        p = Path(self.path)
        if not p.is_file():
            raise ConfigError(f"reference.path: expected an existing CSV file, got {self.path!r}")
        with p.open() as fh:
            rows = list(csv.DictReader(fh))
        if not rows or not {"t", "x_d"} <= set(rows[0]):
            raise ConfigError(f"reference file {p}: expected columns t, x_d")
        self._t = np.array([float(r["t"]) for r in rows])
        self._x = np.array([float(r["x_d"]) for r in rows])

    def raw(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, self._t, self._x)


@dataclass
class Streamed(_Prefiltered):
    """The bench's EHA_PositionDemand frames, through the same prefilter as a square wave.

    Each demand frame carries the sample it is meant for; `feed` stores it and `at` returns the
    demand for a sample, holding the last one (and counting it late) when it has not come yet,
    so a lockstep run stays deterministic whenever demands arrive in time."""

    kind: ClassVar[str] = "stream"
    tau_s: float = 0.02

    def __post_init__(self) -> None:
        super().__post_init__()
        self._pending: dict[int, float] = {}
        self._held = 0.0
        self.late = 0
        self.received = 0

    def feed(self, sample: int, demand: float) -> None:
        self.received += 1
        if len(self._pending) < 4096:
            self._pending[sample] = demand

    def has(self, sample: int) -> bool:
        """The demand for `sample` has come (lockstep waits for it: bench/nodes/demand.py)."""
        return sample in self._pending

    def at(self, sample: int) -> float:
        value = self._pending.pop(sample, None)
        if value is None:
            self.late += 1
        else:
            self._held = value
        for k in [k for k in self._pending if k < sample]:
            del self._pending[k]
        return self._held

    def raw(self, t: np.ndarray) -> np.ndarray:
        return np.full(t.size, self._held)


def make_reference(spec: dict[str, Any]) -> Reference:
    """Build from a plan table such as {kind = "square", amplitude_m = 0.01, period_s = 8}."""
    spec = dict(spec)
    kind = spec.pop("kind", "seed")
    cls = Reference._registry.get(kind)
    if cls is None:
        raise ConfigError(f"reference.kind: expected one of {sorted(Reference._registry)}, got {kind!r}")
    allowed = {f for f in cls.__dataclass_fields__ if f != "kind"}
    for key, value in spec.items():
        if key not in allowed:
            raise ConfigError(f"reference.{key}: unknown for kind {kind!r}; expected one of {sorted(allowed)}")
        if key != "path" and (not isinstance(value, int | float) or isinstance(value, bool)):
            raise ConfigError(f"reference.{key}: expected a number, got {value!r}")
    return cls(**spec)


def reference_table(spec: dict[str, Any], n: int, period: float) -> np.ndarray:
    """The whole reference for n samples at t = k * period (in-process runs)."""
    return make_reference(spec).block(np.arange(n) * period)
