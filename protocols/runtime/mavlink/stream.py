"""Telemetry off the control bus: a lock-free ring in the node, EHA_TELEMETRY batches on the wire.

A row is [sample index, values...] as float64 (the index exact far beyond float32's 2^24);
on the wire the index travels as uint64 and the values as float32, up to 4 rows a message.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

ROWS_PER_MESSAGE = 4  # EHA_TELEMETRY.sample has 4 entries
VALUES_PER_MESSAGE = 52  # EHA_TELEMETRY.values
STREAM_IDS = {"plant": 0, "controller": 1}  # ring name -> EHA_TELEMETRY_STREAM
STREAM_NAMES = {v: k for k, v in STREAM_IDS.items()}


class TelemetryRing:
    """Single-producer ring of rows: the real-time loop writes, the link thread reads.

    No lock: the producer publishes rows by advancing `written` after filling them."""

    def __init__(self, ncols: int, rows: int = 1 << 15) -> None:
        if not 2 <= ncols <= VALUES_PER_MESSAGE + 1:
            raise ValueError(f"telemetry ring: expected 2..{VALUES_PER_MESSAGE + 1} columns, got {ncols}")
        self.buf = np.zeros((rows, ncols), dtype=np.float64)
        self.ncols = ncols
        self.rows = rows
        self.written = 0
        self.read = 0
        self.overflow = 0

    def row(self) -> np.ndarray:
        """The next row to fill (call `commit` after filling it)."""
        return self.buf[self.written % self.rows]

    def commit(self) -> None:
        self.written += 1

    def take(self, max_rows: int = 1 << 30) -> np.ndarray | None:
        """The waiting rows (at most `max_rows`) as one new array: two slices at most, no index array."""
        avail = self.written - self.read
        if avail <= 0:
            return None
        if avail > self.rows:
            self.overflow += avail - self.rows
            self.read = self.written - self.rows
            avail = self.rows
        n = min(avail, max_rows)
        start = self.read % self.rows
        end = start + n
        out = self.buf[start:end].copy() if end <= self.rows else np.concatenate((self.buf[start:], self.buf[: end - self.rows]))
        self.read += n
        return out


def rows_per_message(ncols: int) -> int:
    return max(1, min(ROWS_PER_MESSAGE, VALUES_PER_MESSAGE // (ncols - 1)))


def batches(ring: TelemetryRing) -> Iterator[tuple[list[int], int, list[float]]]:
    """(sample indices padded to 4, rows, values padded to 52) for every waiting batch."""
    per = rows_per_message(ring.ncols)
    while True:
        rows = ring.take(per)
        if rows is None:
            return
        n = rows.shape[0]
        sample = [int(k) for k in rows[:, 0]] + [0] * (ROWS_PER_MESSAGE - n)
        values = np.zeros(VALUES_PER_MESSAGE, dtype=np.float32)
        values[: n * (ring.ncols - 1)] = rows[:, 1:].ravel()
        yield sample, n, values.tolist()


def decode(msg: Any) -> tuple[str, np.ndarray] | None:
    """(stream name, rows [sample, values...] as float64) of an EHA_TELEMETRY, None when malformed."""
    name = STREAM_NAMES.get(msg.stream)
    n, cols = int(msg.rows), int(msg.cols)
    if name is None or not 0 < n <= ROWS_PER_MESSAGE or cols <= 0 or n * cols > VALUES_PER_MESSAGE:
        return None
    rows = np.empty((n, cols + 1))
    rows[:, 0] = msg.sample[:n]
    rows[:, 1:] = np.asarray(msg.values[: n * cols], dtype=np.float32).reshape(n, cols)
    return name, rows
