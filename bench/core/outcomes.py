"""The outcomes every output speaks: the CLI, summary.json, JUnit, campaigns and the pytest plugin.

A criterion is judged PASS, MARGINAL, FAIL or NOT_MEASURED (the metric was not produced; the
reason says why). A run is PASS, MARGINAL, FAIL, or INVALID: the bench itself failed (a bench
timing fault beyond the plan's tolerance, a criterion not measured, a crash of the bench), so
nothing may be concluded about the device under test. Defined once here so that no output
invents its own mapping.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import Enum, IntEnum


class CriterionOutcome(str, Enum):
    PASS = "PASS"
    MARGINAL = "MARGINAL"
    FAIL = "FAIL"
    NOT_MEASURED = "NOT_MEASURED"


class RunOutcome(str, Enum):
    PASS = "PASS"
    MARGINAL = "MARGINAL"
    FAIL = "FAIL"
    INVALID = "INVALID"

    @property
    def passed(self) -> bool:
        """True where the device under test is accepted (MARGINAL passes, flagged)."""
        return self in (RunOutcome.PASS, RunOutcome.MARGINAL)


class ExitCode(IntEnum):
    """`hil-bench run` and friends: 0 accepted, 1 device failed, 2 usage or plan error, 3 bench failed."""

    OK = 0
    FAIL = 1
    USAGE = 2
    INVALID = 3


def run_outcome(criteria: Iterable[CriterionOutcome], bench_failed: bool = False) -> RunOutcome:
    """A run's outcome from its criteria: any NOT_MEASURED or a bench failure makes it INVALID."""
    seen = set(criteria)
    if bench_failed or CriterionOutcome.NOT_MEASURED in seen:
        return RunOutcome.INVALID
    if CriterionOutcome.FAIL in seen:
        return RunOutcome.FAIL
    if CriterionOutcome.MARGINAL in seen:
        return RunOutcome.MARGINAL
    return RunOutcome.PASS


def exit_code(outcome: RunOutcome) -> ExitCode:
    return {RunOutcome.PASS: ExitCode.OK, RunOutcome.MARGINAL: ExitCode.OK,
            RunOutcome.FAIL: ExitCode.FAIL, RunOutcome.INVALID: ExitCode.INVALID}[outcome]


def junit_kind(outcome: CriterionOutcome | RunOutcome) -> str | None:
    """The JUnit element a test case carries: None (passed), "failure" (the device) or "error" (the bench)."""
    if outcome in (CriterionOutcome.FAIL, RunOutcome.FAIL):
        return "failure"
    if outcome in (CriterionOutcome.NOT_MEASURED, RunOutcome.INVALID):
        return "error"
    return None
