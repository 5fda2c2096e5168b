"""The run's telemetry on disk as it arrives: append-only blocks, readable after a SIGKILL.

One file per run (`telemetry.stream`). Each block is the rows of one stream that one drain of
the ground station read (many batches; one batch when fed batch by batch): a 28-byte header
(magic `EHT2`, stream id, column count, flags, row count, CRC-32 of the payload, the wall time
the block arrived in microseconds of Unix time, the batch number of its first row), then the
rows as little-endian float64. An append is written with one unbuffered write (several blocks
when it holds more than MAX_BLOCK_ROWS rows), so a killed supervisor leaves every block the
kernel took, and at most one torn block at the end, which the reader drops (short, or its CRC
does not match). Nothing is kept in memory by the writer. The reader also takes the older
`EHT1` blocks (12-byte header, no arrival time nor batch number).

Once the tables are built and checked (bench/rundata/tables.py `keep_tables`), the stream is
rewritten compact: a block whose rows are, byte for byte, the tables' rows of consecutive
samples keeps its header and only its first sample (flag IN_TABLES); any other block keeps its
rows. The arrival times, the block boundaries and every row the tables left out stay.
"""

from __future__ import annotations

import struct
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.errors import BenchError
from protocols.telemetry import CONTROLLER_COLUMNS as CTRL_COLUMNS
from protocols.telemetry import PLANT_COLUMNS

MAGIC = b"EHT2"
# magic, stream id, columns, flags, rows, crc32 of the payload, arrival (us, Unix time), first row's batch number
HEADER = struct.Struct("<4sBBBxIIQHxx")
MAGIC_V1 = b"EHT1"
HEADER_V1 = struct.Struct("<4sBBHI")  # magic, stream id, columns, rows, crc32 of the payload
IN_TABLES = 0x01  # flags: the payload is the first sample alone; the rows are the tables' (consecutive samples)
NO_ARRIVAL = 0  # arrival_us of an EHT1 block
STREAMS = ("plant", "controller")
FILE_NAME = "telemetry.stream"
MAX_BLOCK_ROWS = 0xFFFF  # the header's row count is 16 bits


def _now_us() -> int:
    return time.time_ns() // 1000


class StreamWriter:
    def __init__(self, path: Path, mode: str = "ab") -> None:
        self.path = path
        self._fh = path.open(mode, buffering=0)
        self.blocks = 0
        self.bytes = 0

    def append(self, name: str, rows: np.ndarray, arrival_us: int | None = None, seq: int = 0) -> None:
        """All of `rows` in one write: one block, or one per MAX_BLOCK_ROWS rows, stamped `arrival_us`
        (now when not given); `seq` the batch number of the first row."""
        sid, parts = STREAMS.index(name), []
        stamp = _now_us() if arrival_us is None else int(arrival_us)
        for start in range(0, rows.shape[0], MAX_BLOCK_ROWS):
            chunk = rows[start:start + MAX_BLOCK_ROWS]
            payload = np.ascontiguousarray(chunk, dtype="<f8").tobytes()
            parts += [HEADER.pack(MAGIC, sid, chunk.shape[1], 0, chunk.shape[0], zlib.crc32(payload), stamp,
                                  seq & 0xFFFF), payload]
        self._write(parts)

    def append_in_tables(self, name: str, first: float, rows: int, cols: int, arrival_us: int, seq: int) -> None:
        """A block whose `rows` rows are the tables' rows from sample `first` on: its header and first sample."""
        payload = struct.pack("<d", first)
        self._write([HEADER.pack(MAGIC, STREAMS.index(name), cols, IN_TABLES, rows, zlib.crc32(payload),
                                 int(arrival_us), seq & 0xFFFF), payload])

    def _write(self, parts: list[bytes]) -> None:
        if not parts:
            return
        view = memoryview(b"".join(parts))
        self.blocks += len(parts) // 2
        self.bytes += len(view)
        while view:  # a regular file takes it all; a short write would tear the block otherwise
            n = self._fh.write(view)
            if not n:
                raise BenchError(f"{self.path}: the write took nothing")
            view = view[n:]

    def close(self) -> None:
        self._fh.close()


@dataclass(frozen=True)
class Block:
    """One complete block as stored: `rows` None for an IN_TABLES block (`first` and `n` say which)."""

    name: str
    cols: int
    n: int
    first: float
    rows: np.ndarray | None
    arrival_us: int  # NO_ARRIVAL in an EHT1 stream
    seq: int
    nbytes: int  # header and payload


def records(path: Path) -> Iterator[Block]:
    """Each complete block as stored, read one at a time, up to the first torn block."""
    with path.open("rb") as fh:
        while True:
            magic = fh.read(4)
            if magic == MAGIC:
                rest = fh.read(HEADER.size - 4)
                if len(rest) < HEADER.size - 4:
                    return
                _, sid, cols, flags, n, crc, arrival, seq = HEADER.unpack(magic + rest)
                size = 8 if flags & IN_TABLES else 8 * cols * n
            elif magic == MAGIC_V1:
                rest = fh.read(HEADER_V1.size - 4)
                if len(rest) < HEADER_V1.size - 4:
                    return
                _, sid, cols, n, crc = HEADER_V1.unpack(magic + rest)
                flags, arrival, seq, size = 0, NO_ARRIVAL, 0, 8 * cols * n
            else:
                return
            if sid >= len(STREAMS):
                return
            payload = fh.read(size)
            if len(payload) < size or zlib.crc32(payload) != crc:
                return  # the torn block a killed writer leaves
            head = len(magic) + len(rest)
            if flags & IN_TABLES:
                yield Block(STREAMS[sid], cols, n, struct.unpack("<d", payload)[0], None, arrival, seq, head + size)
            else:
                rows = np.frombuffer(payload, dtype="<f8").reshape(n, cols)
                yield Block(STREAMS[sid], cols, n, float(rows[0, 0]) if n else 0.0, rows, arrival, seq, head + size)


Resolve = Callable[[str, float, int], np.ndarray]  # (stream, first sample, rows) -> the tables' rows


def blocks(path: Path, resolve: Resolve | None = None) -> Iterator[tuple[str, np.ndarray]]:
    """(stream name, rows) of each complete block, read one at a time, up to the first torn block;
    an IN_TABLES block's rows come from `resolve` (the tables), refused without it."""
    for b in records(path):
        if b.rows is not None:
            yield b.name, b.rows
        elif resolve is None:
            raise BenchError(f"{path}: a compact stream (its rows in the tables): read it with the run's tables")
        else:
            yield b.name, resolve(b.name, b.first, b.n)


def read(path: Path, resolve: Resolve | None = None) -> tuple[dict[str, np.ndarray], int]:
    """({stream: rows in arrival order}, bytes of complete blocks) up to the first torn block."""
    chunks: dict[str, list[np.ndarray]] = {n: [] for n in STREAMS}
    ncols: dict[str, int] = {}
    pos = 0
    for b in records(path):
        if ncols.setdefault(b.name, b.cols) != b.cols:
            raise BenchError(f"{path}: stream {b.name}: expected {ncols[b.name]} columns in every block, got {b.cols}")
        if b.rows is None and resolve is None:
            raise BenchError(f"{path}: a compact stream (its rows in the tables): read it with the run's tables")
        chunks[b.name].append(b.rows if b.rows is not None else resolve(b.name, b.first, b.n))  # type: ignore[misc]
        pos += b.nbytes
    out = {n: np.concatenate(c) if c else np.zeros((0, ncols.get(n, 0))) for n, c in chunks.items()}
    return out, pos


class TelemetryStore:
    """Rows by source ('plant', 'controller'), as they arrive from the ground station's thread.

    The ground station hands over a block per stream per drain (the rows of many 4-row batches,
    with the batch number of each row); each hand-out to Rerun consolidates them into one array.
    With a `stream` file every block goes to disk as it arrives (StreamWriter above, one write)
    and memory holds only the rows not yet handed out: the run's length no longer costs memory;
    `table` reads the file. `batch_gaps` counts the batch numbers that never came."""

    def __init__(self, first_sample: int = 0, stream: Path | None = None) -> None:
        self.first_sample = first_sample  # the plant's counter starts here; rows are kept run-relative
        self.stream = stream
        self._writer = StreamWriter(stream) if stream is not None else None
        self._lock = threading.Lock()
        self._fresh: dict[str, list[np.ndarray]] = {"plant": [], "controller": []}
        self._done: dict[str, list[np.ndarray]] = {"plant": [], "controller": []}
        self.batches: dict[str, int] = {"plant": 0, "controller": 0}
        self.rows: dict[str, int] = {"plant": 0, "controller": 0}  # rows taken (duplicates included)
        self.batch_gaps: dict[str, int] = {"plant": 0, "controller": 0}
        self._last_seq: dict[str, int] = {}

    def sink(self, sysid: int, name: str, seq: int | np.ndarray, first: int, rows: np.ndarray) -> None:
        """`rows` of stream `name`; `seq` the batch number of each row (or of all of them: one batch).
        A batch number repeated is one batch; a jump of k is k - 1 batches lost (16-bit, wrapping)."""
        if name not in self._fresh or rows.shape[0] == 0:
            return
        seq = np.asarray(seq, dtype=np.int64).reshape(-1)
        batch = seq[np.flatnonzero(np.diff(seq, prepend=seq[0] - 1))]  # one entry a batch
        with self._lock:
            last = self._last_seq.get(name)
            chain = batch if last is None else np.concatenate(([last], batch))
            step = np.diff(chain) % 65536
            self.batch_gaps[name] += int(np.where(step == 0, 0, step - 1).sum())
            self._last_seq[name] = int(batch[-1])
            rows = rows.copy()
            rows[:, 0] -= self.first_sample  # exact: the index came as uint64, the rows are float64 below 2**53
            self._fresh[name].append(rows)
            if self._writer is not None:
                self._writer.append(name, rows, seq=int(seq[0]))
            cut = last is not None and batch[0] % 65536 == last % 65536  # a batch two drains share is one
            self.batches[name] += int(batch.size) - int(cut)
            self.rows[name] += rows.shape[0]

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
