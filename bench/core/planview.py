"""What run data and judging read of a plan, named by what it offers, so that they sit below the
plan's own package (bench.plans.plan.Plan is the one implementation)."""

from __future__ import annotations

from typing import Any, Protocol


class PlanView(Protocol):
    @property
    def mode(self) -> str: ...

    @property
    def criteria(self) -> tuple[Any, ...]: ...

    @property
    def plant(self) -> Any: ...

    @property
    def duration_s(self) -> float: ...

    @property
    def external(self) -> str: ...

    @property
    def reference(self) -> Any: ...

    @property
    def demand(self) -> Any: ...

    @property
    def first_sample(self) -> int: ...

    def scheduled_events(self) -> list[Any]: ...
