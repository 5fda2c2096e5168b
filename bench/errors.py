"""The bench's exception tree."""


class BenchError(Exception):
    """Base of every error the bench raises on purpose."""


class PlanError(BenchError, ValueError):
    """A plan or record is invalid; the message names the field path, expected and got."""


class BusInUse(BenchError):
    """Another session (or device) already sends this session's frames on the bus it asked for."""
