"""The bench's exception tree."""


class BenchError(Exception):
    """Base of every error the bench raises on purpose."""


class PlanError(BenchError, ValueError):
    """A plan or record is invalid; the message names the field path, expected and got."""
