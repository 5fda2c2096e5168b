"""Why a run ended early, and whose fault it was: the device under test's (FAIL) or the bench's
(INVALID: nothing may be concluded about the device).

A bench ending that only says the run stopped moving (a timeout, no new sample, rows missing)
is `explicable`: when the bus log shows the device at fault (bench/judging/device_checks.py), the run is
the device's FAIL with that cause. A bench crash, a dead gateway or a signal never is."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Ending:
    reason: str
    bench_failed: bool
    explicable: bool = False  # a device fault found on the bus explains this bench ending

    @staticmethod
    def device(reason: str) -> Ending:
        return Ending(reason, False)

    @staticmethod
    def bench(reason: str) -> Ending:
        return Ending(reason, True)

    @staticmethod
    def stalled(reason: str) -> Ending:
        """The run stopped progressing: the bench's fault unless the device's faults explain it."""
        return Ending(reason, True, True)
