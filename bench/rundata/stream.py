"""The run's telemetry on disk as it arrives: append-only blocks, readable after a SIGKILL.

One file per run (`telemetry.stream`). Each block is one batch of one stream: a 12-byte
header (magic `EHT1`, stream id, column count, row count, CRC-32 of the payload), then the
rows as little-endian float64. A block is written with one unbuffered write, so a killed
supervisor leaves every block the kernel took, and at most one torn block at the end, which
the reader drops (short, or its CRC does not match). Nothing is kept in memory by the writer.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from bench.errors import BenchError

MAGIC = b"EHT1"
HEADER = struct.Struct("<4sBBHI")  # magic, stream id, columns, rows, crc32 of the payload
STREAMS = ("plant", "controller")
FILE_NAME = "telemetry.stream"


class StreamWriter:
    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh = path.open("ab", buffering=0)
        self.blocks = 0
        self.bytes = 0

    def append(self, name: str, rows: np.ndarray) -> None:
        payload = np.ascontiguousarray(rows, dtype="<f8").tobytes()
        block = HEADER.pack(MAGIC, STREAMS.index(name), rows.shape[1], rows.shape[0], zlib.crc32(payload)) + payload
        self._fh.write(block)
        self.blocks += 1
        self.bytes += len(block)

    def close(self) -> None:
        self._fh.close()


def blocks(path: Path) -> Iterator[tuple[str, np.ndarray]]:
    """(stream name, rows) of each complete block, read one at a time, up to the first torn block."""
    with path.open("rb") as fh:
        while True:
            head = fh.read(HEADER.size)
            if len(head) < HEADER.size:
                return
            magic, sid, cols, n, crc = HEADER.unpack(head)
            if magic != MAGIC or sid >= len(STREAMS):
                return
            payload = fh.read(8 * cols * n)
            if len(payload) < 8 * cols * n or zlib.crc32(payload) != crc:
                return  # the torn block a killed writer leaves
            yield STREAMS[sid], np.frombuffer(payload, dtype="<f8").reshape(n, cols)


def read(path: Path) -> tuple[dict[str, np.ndarray], int]:
    """({stream: rows in arrival order}, bytes of complete blocks) up to the first torn block."""
    chunks: dict[str, list[np.ndarray]] = {n: [] for n in STREAMS}
    ncols: dict[str, int] = {}
    pos = 0
    for name, rows in blocks(path):
        if ncols.setdefault(name, rows.shape[1]) != rows.shape[1]:
            raise BenchError(f"{path}: stream {name}: expected {ncols[name]} columns in every block, got {rows.shape[1]}")
        chunks[name].append(rows)
        pos += HEADER.size + rows.nbytes
    out = {n: np.concatenate(c) if c else np.zeros((0, ncols.get(n, 0))) for n, c in chunks.items()}
    return out, pos
