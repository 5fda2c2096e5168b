"""Acceptance criteria as data (OpenHTF style): a metric, limits, units, a marginal band.

PASS inside the limits; MARGINAL outside them but within the marginal band (passes, flagged);
FAIL otherwise, or when the metric was not measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any


class Outcome(str, Enum):
    PASS = "PASS"
    MARGINAL = "MARGINAL"
    FAIL = "FAIL"


@dataclass(frozen=True)
class Criterion:
    metric: str
    min: float | None = None
    max: float | None = None
    marginal: float = 0.0  # band beyond each limit, same units
    units: str = ""
    description: str = ""

    def judge(self, metrics: dict[str, Any]) -> tuple[Outcome, float | None]:
        value = metrics.get(self.metric)
        if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
            return Outcome.FAIL, None
        v = float(value)
        lo_ok = self.min is None or v >= self.min
        hi_ok = self.max is None or v <= self.max
        if lo_ok and hi_ok:
            return Outcome.PASS, v
        lo_m = self.min is None or v >= self.min - self.marginal
        hi_m = self.max is None or v <= self.max + self.marginal
        if self.marginal > 0 and lo_m and hi_m:
            return Outcome.MARGINAL, v
        return Outcome.FAIL, v

    def limits_text(self) -> str:
        parts = []
        if self.min is not None:
            parts.append(f">= {self.min:g}")
        if self.max is not None:
            parts.append(f"<= {self.max:g}")
        return " and ".join(parts) + (f" {self.units}" if self.units else "")


@dataclass(frozen=True)
class Judgement:
    criterion: Criterion
    outcome: Outcome
    value: float | None

    def as_dict(self) -> dict[str, Any]:
        c = self.criterion
        return {"metric": c.metric, "value": self.value, "min": c.min, "max": c.max, "marginal": c.marginal,
                "units": c.units, "description": c.description, "outcome": self.outcome.value}


def judge_all(criteria: tuple[Criterion, ...], metrics: dict[str, Any]) -> tuple[Outcome, list[Judgement]]:
    results = [Judgement(c, *c.judge(metrics)) for c in criteria]
    if any(j.outcome is Outcome.FAIL for j in results):
        return Outcome.FAIL, results
    if any(j.outcome is Outcome.MARGINAL for j in results):
        return Outcome.MARGINAL, results
    return Outcome.PASS, results
