"""The run's telemetry on disk as it arrives: append-only blocks, readable after a SIGKILL.

One file per run (`telemetry.stream`). Each block is one batch of one stream: a 12-byte
header (magic `EHT1`, stream id, column count, row count, CRC-32 of the payload), then the
rows as little-endian float64. A block is written with one unbuffered write, so a killed
supervisor leaves every block the kernel took, and at most one torn block at the end, which
the reader drops (short, or its CRC does not match). Nothing is kept in memory by the writer.
"""

from __future__ import annotations

import struct
import threading
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from bench.errors import BenchError
from protocols.telemetry import CONTROLLER_COLUMNS as CTRL_COLUMNS
from protocols.telemetry import PLANT_COLUMNS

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


class TelemetryStore:
    """Rows by source ('plant', 'controller'), as they arrive from the ground station's thread.

    Batches arrive 4 rows at a time; each hand-out to Rerun consolidates them into one array, so
    a long run costs 4 bytes per value, not a numpy object per batch. With a `stream` file every
    batch goes to disk as it arrives (StreamWriter above) and memory holds only the rows
    not yet handed out: the run's length no longer costs memory; `table` reads the file."""

    def __init__(self, first_sample: int = 0, stream: Path | None = None) -> None:
        self.first_sample = first_sample  # the plant's counter starts here; rows are kept run-relative
        self.stream = stream
        self._writer = StreamWriter(stream) if stream is not None else None
        self._lock = threading.Lock()
        self._fresh: dict[str, list[np.ndarray]] = {"plant": [], "controller": []}
        self._done: dict[str, list[np.ndarray]] = {"plant": [], "controller": []}
        self.batches: dict[str, int] = {"plant": 0, "controller": 0}
        self.batch_gaps: dict[str, int] = {"plant": 0, "controller": 0}
        self._last_seq: dict[str, int] = {}

    def sink(self, sysid: int, name: str, seq: int, first: int, rows: np.ndarray) -> None:
        if name not in self._fresh:
            return
        with self._lock:
            last = self._last_seq.get(name)
            if last is not None and (seq - last) % 65536 != 1:
                self.batch_gaps[name] += (seq - last - 1) % 65536
            self._last_seq[name] = seq
            rows = rows.copy()
            rows[:, 0] -= self.first_sample  # exact: the index came as uint64, the rows are float64 below 2**53
            self._fresh[name].append(rows)
            if self._writer is not None:
                self._writer.append(name, rows)
            self.batches[name] += 1

    def new_rows(self, name: str) -> np.ndarray | None:
        """Rows not yet handed out by this method (for streaming to Rerun)."""
        with self._lock:
            fresh = self._fresh[name]
            if not fresh:
                return None
            rows = np.concatenate(fresh)
            self._fresh[name] = []
            if self._writer is None:  # on disk already otherwise
                self._done[name].append(rows)
        return rows

    def close(self) -> None:
        """No more batches: the stream file is complete (safe to call twice)."""
        with self._lock:
            if self._writer is not None:
                self._writer.close()
                self._writer = None

    def table(self, name: str) -> np.ndarray:
        """All rows, sorted by sample and de-duplicated, as float64."""
        with self._lock:
            if self.stream is not None:
                chunks = [c for c in [read(self.stream)[0][name]] if c.size]
            else:
                chunks = [*self._done[name], *self._fresh[name]]
        ncols = len(PLANT_COLUMNS if name == "plant" else CTRL_COLUMNS)
        if not chunks:
            return np.zeros((0, ncols))
        data = np.concatenate(chunks).astype(np.float64)
        _, idx = np.unique(data[:, 0], return_index=True)
        return data[idx]
