"""Acceptance criteria as data (OpenHTF style): a metric, limits, units, a marginal band.

PASS inside the limits; MARGINAL outside them but within the marginal band (passes, flagged);
FAIL otherwise; NOT_MEASURED when the run did not produce the metric, with the reason. The
outcomes are bench/core/outcomes.py's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from bench.core.outcomes import CriterionOutcome
from bench.judging.metrics import METRICS, not_measured_reason


@dataclass(frozen=True)
class Criterion:
    metric: str
    min: float | None = None
    max: float | None = None
    marginal: float = 0.0  # band beyond each limit, same units
    units: str = ""
    description: str = ""

    def judge(self, metrics: dict[str, Any], mode: str = "lockstep") -> Judgement:
        value = metrics.get(self.metric)
        if value is None:
            return Judgement(self, CriterionOutcome.NOT_MEASURED, None, not_measured_reason(self.metric, metrics, mode))
        if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
            return Judgement(self, CriterionOutcome.NOT_MEASURED, None,
                             f"{self.metric} is {value!r}, not a finite number")
        v = float(value)
        lo_ok = self.min is None or v >= self.min
        hi_ok = self.max is None or v <= self.max
        if lo_ok and hi_ok:
            return Judgement(self, CriterionOutcome.PASS, v)
        lo_m = self.min is None or v >= self.min - self.marginal
        hi_m = self.max is None or v <= self.max + self.marginal
        if self.marginal > 0 and lo_m and hi_m:
            return Judgement(self, CriterionOutcome.MARGINAL, v)
        return Judgement(self, CriterionOutcome.FAIL, v)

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
    outcome: CriterionOutcome
    value: float | None
    reason: str = ""  # why NOT_MEASURED

    def as_dict(self) -> dict[str, Any]:
        c = self.criterion
        return {"metric": c.metric, "value": self.value, "min": c.min, "max": c.max, "marginal": c.marginal,
                "units": c.units, "description": c.description, "outcome": self.outcome.value,
                "reason": self.reason}


def judge_all(criteria: tuple[Criterion, ...], metrics: dict[str, Any], mode: str = "lockstep") -> list[Judgement]:
    return [c.judge(metrics, mode) for c in criteria]


def units_of(j: dict[str, Any]) -> str:
    """A recorded judgement's units: its criterion's, else its metric's declared unit."""
    if j.get("units"):
        return str(j["units"])
    m = METRICS.get(str(j.get("metric")))
    return m.units if m is not None else ""


def describe(j: dict[str, Any]) -> str:
    """One line for a recorded judgement (summary.json's criteria): value, limits and units, and why
    it was not measured; what pytest, junit.xml and `hil-bench show` print."""
    units = f" {units_of(j)}" if units_of(j) else ""
    limits = " and ".join(p for p in (f">= {j['min']:g}{units}" if j.get("min") is not None else "",
                                      f"<= {j['max']:g}{units}" if j.get("max") is not None else "") if p) or "no limits"
    value = "not measured" if j.get("value") is None else f"{j['value']:.6g}{units}"
    reason = f" ({j['reason']})" if j.get("reason") else ""
    return f"{j.get('metric')} = {value}, limits {limits}{reason}"
