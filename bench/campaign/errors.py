"""The campaign's errors, inside the bench's exception tree (the CLI turns them into exit code 2)."""

from bench.errors import BenchError, PlanError


class CampaignError(PlanError):
    """A campaign file or folder is invalid; the message names the field, what was expected and what came."""


class EngineError(BenchError):
    """An execution engine could not start or lost its workers (a cluster unreachable, the extra missing)."""
