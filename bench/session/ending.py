"""Why a run ended early, and whose fault it was: the device under test's (FAIL) or the bench's
(INVALID: nothing may be concluded about the device)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Ending:
    reason: str
    bench_failed: bool

    @staticmethod
    def device(reason: str) -> Ending:
        return Ending(reason, False)

    @staticmethod
    def bench(reason: str) -> Ending:
        return Ending(reason, True)
