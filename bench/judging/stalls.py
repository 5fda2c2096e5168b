"""The bench's own timing faults, found in the plant's telemetry: windows of samples the device
under test must not be blamed for.

A HIL bench that stalls (the plant emulator late beyond a bound, periods a stall swallowed,
telemetry lost, the supervisor falling behind) disturbs the loop it is measuring. Each such
fault becomes a window of samples, widened by a settling time after it; criteria are judged on
all samples and, beside them, on the samples outside every window (the metric's name with
`OUTSIDE` appended, bench/judging/metrics.py); a run whose windows cover more than the plan's
`bench_faults.max_fraction` is INVALID. Pure functions over arrays, plus a small live scanner
the monitor feeds while the run goes (events as they happen, the same rules).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

OUTSIDE = "_outside_bench_faults"  # suffix of a metric judged on the samples outside every window
# kinds of bench fault, as summary.json and the events name them
LATE, STALL, TELEMETRY_LOST, SUPERVISOR_BEHIND = "late", "stall", "telemetry_lost", "supervisor_behind"
# the plan's defaults (bench/plans/schema.py `bench_faults`): a stall of ~20 ms every 30 s on a shared
# VM covers about 0.4% of a run; 5% leaves room for a loaded machine and still says "invalid"
# where the bench, not the device, shaped the result
MAX_FRACTION, LATE_PERIODS, SETTLE_S = 0.05, 3.0, 0.1
SETTLE_PER_SAMPLE = 10  # a fault of n samples settles for 10 n samples, at most settle_s
SUPERVISOR_BEHIND_S = 1.0  # the monitor's 0.2 s tick this late: the supervisor fell behind


@dataclass(frozen=True)
class Tolerance:
    """The plan's `bench_faults` table (bench/plans/schema.py documents the defaults)."""

    max_fraction: float = MAX_FRACTION  # windows may cover at most this share of the run's samples
    late_periods: float = LATE_PERIODS  # a plant period later than this many periods is a bench fault
    settle_s: float = SETTLE_S  # a window extends at most this long after its fault: the loop settles again

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Tolerance:
        return Tolerance(**d)


@dataclass(frozen=True)
class Fault:
    """One bench fault: the samples it covers (inclusive), what it was, how bad."""

    first: int
    last: int
    kind: str
    swallowed: int = 0  # periods the plant integrated without sending (stall) or rows lost (telemetry)
    worst_late_us: float = 0.0

    def significant(self, late_periods: float) -> bool:
        """Worth an event of its own as it happens (every fault is in a window either way)."""
        return self.kind in (LATE, SUPERVISOR_BEHIND) or self.last - self.first + 1 >= late_periods

    def describe(self) -> str:
        what = {LATE: f"plant period {self.worst_late_us / 1000:.1f} ms late",
                STALL: f"plant stall: {self.swallowed} periods swallowed ({self.worst_late_us / 1000:.1f} ms late)",
                TELEMETRY_LOST: f"{self.swallowed} telemetry rows lost",
                SUPERVISOR_BEHIND: "supervisor fell behind"}[self.kind]
        return f"bench fault at sample {self.first}: {what}"


@dataclass(frozen=True)
class Window:
    """Samples [first, last] excluded from the `*_outside_bench_faults` metrics, and why."""

    first: int
    last: int
    faults: tuple[Fault, ...]

    def as_dict(self) -> dict[str, Any]:
        return {"first_sample": self.first, "last_sample": self.last, "samples": self.last - self.first + 1,
                "kinds": sorted({f.kind for f in self.faults}),
                "periods_swallowed": sum(f.swallowed for f in self.faults if f.kind == STALL),
                "worst_late_us": max(f.worst_late_us for f in self.faults)}


def faults_in(k: np.ndarray, late_us: np.ndarray, period_s: float, late_periods: float,
              k_before: int | None = None) -> list[Fault]:
    """The faults in consecutive plant rows (sample numbers `k`, lateness in us). A row later than
    `late_periods` is a fault: a stall when the samples before it are missing (the plant swallowed
    those periods, integrating them, runner.py), else a late period. A period or two swallowed
    within the bound is jitter, counted (never sent) but not a fault. A gap the plant was not
    late for is telemetry lost on the way. `k_before`: the sample of the row before these."""
    out: list[Fault] = []
    if k.size == 0:
        return out
    k = k.astype(np.int64)
    period_us = period_s * 1e6
    prev = np.concatenate([[k[0] - 1 if k_before is None else k_before], k[:-1]])
    gap = k - prev - 1
    bound = late_periods * period_us
    stalled = late_us >= 0.5 * gap * period_us  # the plant was late for the gap: it swallowed those periods
    for i in np.flatnonzero((late_us > bound) | ((gap > 0) & ~stalled)):
        g, late = int(gap[i]), float(late_us[i])
        if g > 0:
            out.append(Fault(int(prev[i]) + 1, int(k[i]), STALL if stalled[i] else TELEMETRY_LOST, g, late))
        else:
            out.append(Fault(int(k[i]), int(k[i]), LATE, 0, late))
    return out


def telemetry_gaps(k: np.ndarray, k_before: int | None = None) -> list[Fault]:
    """Rows missing from a side the bench records itself where no sample can be skipped (lockstep:
    the plant waits for each command, so every sample has a row on both sides of the bench's own
    nodes): each gap is telemetry the supervisor lost, the bench's, never the device's."""
    if k.size == 0:
        return []
    k = k.astype(np.int64)
    prev = np.concatenate([[k[0] - 1 if k_before is None else k_before], k[:-1]])
    gap = k - prev - 1
    return [Fault(int(prev[i]) + 1, int(k[i]), TELEMETRY_LOST, int(gap[i])) for i in np.flatnonzero(gap > 0)]


def telemetry_lost(faults: list[Fault], k_first: int, k_last: int) -> int:
    """Samples of [k_first, k_last] whose rows the bench lost (the gaps of its telemetry_lost
    faults, each sample once however many sides lost it): missing, and not the device's."""
    gaps = [Fault(f.first, f.first + f.swallowed - 1, f.kind) for f in faults if f.kind == TELEMETRY_LOST and f.swallowed]
    return covered(k_first, k_last, windows(gaps, 0))


def windows(faults: list[Fault], settle_samples: int, k_last: int | None = None) -> list[Window]:
    """Faults widened by a settling time and merged where they touch. A fault of n samples
    settles for SETTLE_PER_SAMPLE * n samples, at most `settle_samples` (the plan's settle_s): one
    swallowed period disturbs the loop far less than a 50 ms stall."""
    out: list[Window] = []
    for f in sorted(faults, key=lambda f: f.first):
        end = f.last + min(settle_samples, SETTLE_PER_SAMPLE * (f.last - f.first + 1))
        end = end if k_last is None else min(end, k_last)
        if out and f.first <= out[-1].last + 1:
            w = out[-1]
            out[-1] = Window(w.first, max(w.last, end), (*w.faults, f))
        else:
            out.append(Window(f.first, end, (f,)))
    return out


def mask(k: np.ndarray, wins: list[Window]) -> np.ndarray:
    """True for the samples of `k` inside any window. By search, not a pass per window: a soak has
    thousands of windows and millions of samples."""
    if not wins:
        return np.zeros(k.shape, dtype=bool)
    ordered = sorted(wins, key=lambda w: w.first)
    firsts = np.array([w.first for w in ordered], dtype=np.float64)
    reach = np.maximum.accumulate(np.array([w.last for w in ordered], dtype=np.float64))  # overlaps too
    i = np.searchsorted(firsts, k, side="right") - 1  # the last window starting at or before k
    return (i >= 0) & (k <= reach[np.maximum(i, 0)])


def covered(k_first: int, k_last: int, wins: list[Window]) -> int:
    """Samples of [k_first, k_last] inside a window."""
    return sum(max(0, min(w.last, k_last) - max(w.first, k_first) + 1) for w in wins)


def invalid_reason(fraction: float, wins: list[Window], tol: Tolerance) -> str:
    """Why the run is INVALID, or "" when its bench faults are within the plan's tolerance."""
    if fraction <= tol.max_fraction:
        return ""
    kinds = sorted({f.kind for w in wins for f in w.faults})
    return (f"bench faults covered {100 * fraction:.2f}% of the samples ({len(wins)} windows: {', '.join(kinds)}), "
            f"more than bench_faults.max_fraction = {100 * tol.max_fraction:g}%: nothing may be concluded about "
            "the device under test")


class LiveScanner:
    """Fed the plant's rows as the monitor receives them: the faults, as they happen."""

    def __init__(self, period_s: float, tol: Tolerance) -> None:
        self.period_s = period_s
        self.tol = tol
        self.k_last: int | None = None

    def feed(self, rows: np.ndarray | None, k_col: int, late_col: int) -> list[Fault]:
        if rows is None or rows.size == 0:
            return []
        rows = rows[np.argsort(rows[:, k_col], kind="stable")]
        if self.k_last is not None:
            rows = rows[rows[:, k_col] > self.k_last]
            if rows.size == 0:
                return []
        found = faults_in(rows[:, k_col], rows[:, late_col], self.period_s, self.tol.late_periods, self.k_last)
        self.k_last = int(rows[-1, k_col])
        return found
