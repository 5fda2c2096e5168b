"""The identification's exception tree: each bad input names what was expected and what came."""

from bench.errors import BenchError


class IdentifyError(BenchError):
    """Identification refused: nothing is written."""


class MissingFrames(IdentifyError):
    """The log lacks a frame or signal the fit needs (or speaks another DBC)."""


class LogTooShort(IdentifyError):
    """Fewer samples than a fit and its held-out tail need."""


class LogGaps(IdentifyError):
    """Samples missing inside a log: the open-loop simulation cannot bridge them."""


class LogClipped(IdentifyError):
    """A sensor sat at its range: the log does not show where the plant was."""
