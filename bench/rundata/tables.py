"""The run's telemetry as two tables on disk, sorted by sample, read back in chunks.

A 10-hour run at 1 kHz is 36 million rows a side (about 7 GB as float64): more than a supervisor
may hold. `build` turns the append-only stream (bench/rundata/stream.py) into
`telemetry_plant.npy` and `telemetry_controller.npy` (plain .npy files: numpy, replay and export
read them) one block at a time; `Tables` reads them back a chunk at a time, by row or by sample.
Memory is O(chunk) whatever the run's length.

Rows are de-duplicated by sample, the first arrival kept (a lockstep repeat carries the same
data). A node sends its rows in sample order; a row that arrives more than `LATE_SLACK` samples
behind its stream, after that part of the table was written, is dropped and counted.
"""

from __future__ import annotations

import ast
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.errors import BenchError
from bench.rundata import stream as ts

FILES = {"plant": "telemetry_plant.npy", "controller": "telemetry_controller.npy"}
CHUNK_ROWS = 1 << 16  # rows per chunk read: 65,536 (7 MB a side at 14 columns; a verdict holds a few chunks)
LATE_SLACK = 1 << 15  # samples a stream may run ahead of a row still to be placed (33 s at 1 kHz)
FLUSH_ROWS = 1 << 16  # a stream's pending rows are sorted and written once there are this many
_HEADER_BYTES = 128  # a fixed .npy header, rewritten with the final shape on close
_MAGIC = b"\x93NUMPY\x01\x00"


class _NpyAppender:
    """A float64 .npy file written row block by row block; the shape goes in on close."""

    def __init__(self, path: Path, ncols: int) -> None:
        self.path, self.ncols, self.rows = path, ncols, 0
        self._fh = path.open("wb")
        self._fh.write(self._header())

    def _header(self) -> bytes:
        text = f"{{'descr': '<f8', 'fortran_order': False, 'shape': ({self.rows}, {self.ncols}), }}"
        body = text.ljust(_HEADER_BYTES - len(_MAGIC) - 2 - 1) + "\n"
        return _MAGIC + struct.pack("<H", len(body)) + body.encode("latin1")

    def append(self, rows: np.ndarray) -> None:
        if rows.size:
            self._fh.write(np.ascontiguousarray(rows, dtype="<f8").tobytes())
            self.rows += rows.shape[0]

    def close(self) -> None:
        self._fh.seek(0)
        self._fh.write(self._header())
        self._fh.close()


@dataclass
class _Sorter:
    """One stream's rows on their way to its table: pending rows sorted and written in sample order."""

    out: _NpyAppender
    pending: list[np.ndarray] = field(default_factory=list)
    pending_rows: int = 0
    k_written: float = -np.inf  # the last sample in the table
    dropped_behind: int = 0
    duplicates: int = 0

    def add(self, rows: np.ndarray) -> None:
        self.pending.append(rows)
        self.pending_rows += rows.shape[0]
        if self.pending_rows >= FLUSH_ROWS:
            self.flush(last=False)

    def flush(self, last: bool = True) -> None:
        """Write the pending rows (all of them when `last`, else those LATE_SLACK behind the newest)."""
        if not self.pending:
            return
        rows = np.concatenate(self.pending)
        rows = rows[np.argsort(rows[:, 0], kind="stable")]  # stable: the first arrival of a sample stays first
        behind = rows[:, 0] <= self.k_written
        if behind.any():  # a duplicate of a written sample, or a row more than LATE_SLACK late
            self.dropped_behind += int(np.count_nonzero(behind))
            rows = rows[~behind]
        up_to = np.inf if last or not rows.size else rows[-1, 0] - LATE_SLACK
        cut = int(np.searchsorted(rows[:, 0], up_to, side="right"))
        head, rest = rows[:cut], rows[cut:]
        if head.size:
            first = np.concatenate([[True], head[1:, 0] != head[:-1, 0]])
            self.duplicates += int(head.shape[0] - np.count_nonzero(first))
            head = head[first]
            self.out.append(head)
            self.k_written = float(head[-1, 0])
        self.pending, self.pending_rows = ([rest], rest.shape[0]) if rest.size else ([], 0)


@dataclass(frozen=True)
class BuildStats:
    rows: dict[str, int]
    duplicates: dict[str, int]
    dropped_behind: dict[str, int]  # rows that came after their part of the table was written
    stream_bytes: int  # bytes of complete blocks read (a torn last block is left out)
    stream_rows: dict[str, int] = field(default_factory=dict)  # rows the stream's complete blocks hold


def build(stream: Path, run_dir: Path, ncols: dict[str, int]) -> BuildStats:
    """Write each stream's table (FILES) from the stream file, in bounded memory. `ncols`: the
    columns each stream has (protocols/telemetry.py), checked against every block."""
    sorters = {name: _Sorter(_NpyAppender(run_dir / FILES[name], ncols[name])) for name in FILES}
    nbytes, taken = 0, dict.fromkeys(FILES, 0)
    try:
        for b in ts.records(stream):
            if b.rows is None:
                raise BenchError(f"{stream}: a compact stream (its rows already in the tables): nothing to build")
            if b.cols != ncols[b.name]:
                raise BenchError(f"{stream}: stream {b.name}: expected {ncols[b.name]} columns, got {b.cols}")
            if b.rows.size:
                sorters[b.name].add(b.rows)
            nbytes += b.nbytes
            taken[b.name] += b.n
        for s in sorters.values():
            s.flush()
    finally:
        for s in sorters.values():
            s.out.close()
    return BuildStats({n: s.out.rows for n, s in sorters.items()}, {n: s.duplicates for n, s in sorters.items()},
                      {n: s.dropped_behind for n, s in sorters.items()}, nbytes, taken)


@dataclass(frozen=True)
class Kept:
    """What `keep_tables` left: `compact` True when the stream was rewritten compact, else `why` not."""

    compact: bool
    why: str
    bytes_before: int
    bytes_after: int


REMAP_BYTES = 32 << 20  # a memory map's pages count in the process's RSS once read: drop it this often


def resolver(run_dir: Path) -> ts.Resolve:
    """The tables' rows of `rows` consecutive samples from `first` on (memory-mapped, O(rows)),
    for reading a compact stream; an empty array when the tables lack them."""
    maps: dict[str, np.ndarray] = {}
    touched: dict[str, int] = {}

    def rows_of(name: str, first: float, n: int) -> np.ndarray:
        if name not in maps or touched[name] > REMAP_BYTES:  # a fresh map: the pages read so far leave the RSS
            maps[name] = np.load(Path(run_dir) / FILES[name], mmap_mode="r")
            touched[name] = 0
        t = maps[name]
        i = int(np.searchsorted(t[:, 0], first))
        out = np.array(t[i:i + n])
        touched[name] += out.nbytes
        return out

    return rows_of


def keep_tables(stream: Path, run_dir: Path, stats: BuildStats) -> Kept:
    """The stream rewritten compact once the tables are checked against it: every stream's rows
    are the table's plus the duplicates and the rows left out, and no block is torn (the bytes read
    are the file's). A block whose rows are the table's rows of consecutive samples, byte for
    byte, keeps its header (arrival time, batch number) and first sample; any other keeps its rows.
    On any mismatch nothing is touched (`compact` False, `why` says what)."""
    size = stream.stat().st_size
    if stats.stream_bytes != size:
        return Kept(False, f"{size - stats.stream_bytes} bytes of a torn last block after {stats.stream_bytes}", size, size)
    for name in FILES:
        held = stats.rows[name] + stats.duplicates[name] + stats.dropped_behind[name]
        if held != stats.stream_rows.get(name, 0):
            return Kept(False, f"{name}: the stream holds {stats.stream_rows.get(name, 0)} rows, the table "
                               f"{stats.rows[name]} with {stats.duplicates[name]} duplicates and "
                               f"{stats.dropped_behind[name]} left out", size, size)
    rows_of = resolver(run_dir)
    tmp = stream.with_suffix(".compact")
    out = ts.StreamWriter(tmp, "wb")
    try:
        for b in ts.records(stream):
            k = None if b.rows is None else b.rows[:, 0]
            if (b.rows is not None and b.n and np.array_equal(k, b.first + np.arange(b.n))
                    and rows_of(b.name, b.first, b.n).tobytes() == np.ascontiguousarray(b.rows, "<f8").tobytes()):
                out.append_in_tables(b.name, b.first, b.n, b.cols, b.arrival_us, b.seq)
            elif b.rows is not None:
                out.append(b.name, b.rows, b.arrival_us, b.seq)
            else:
                out.append_in_tables(b.name, b.first, b.n, b.cols, b.arrival_us, b.seq)
    finally:
        out.close()
    tmp.replace(stream)
    return Kept(True, "", size, out.bytes)


class TableWriter:
    """Rows in about sample order (each within LATE_SLACK of the newest) into a .npy table sorted by
    sample, the first arrival of a sample kept, in bounded memory: what `build` does for one stream."""

    def __init__(self, path: Path, ncols: int) -> None:
        self._sorter = _Sorter(_NpyAppender(path, ncols))

    def add(self, rows: np.ndarray) -> None:
        if rows.size:
            self._sorter.add(rows)

    def close(self) -> int:
        """The rows written."""
        try:
            self._sorter.flush()
        finally:
            self._sorter.out.close()
        return self._sorter.out.rows


def clip(run_dir: Path, name: str, k_end: float) -> None:
    """Keep the rows of a table whose sample is before `k_end`, a chunk at a time."""
    tables = Tables(run_dir)
    end = tables.index(name, k_end)
    if end == tables.rows(name):
        return
    path = run_dir / FILES[name]
    tmp = path.with_suffix(".clip.npy")
    out = _NpyAppender(tmp, tables.cols(name))
    try:
        for i in range(0, end, CHUNK_ROWS):
            out.append(tables.read(name, i, min(i + CHUNK_ROWS, end)))
    finally:
        out.close()
    tmp.replace(path)


def write(run_dir: Path, tables: dict[str, np.ndarray]) -> None:
    """Tables already in memory (a rebuilt external run, a store without a stream file)."""
    for name, rows in tables.items():
        np.save(run_dir / FILES[name], np.ascontiguousarray(rows, dtype="<f8"))


@dataclass(frozen=True)
class _Layout:
    path: Path
    offset: int
    rows: int
    cols: int


def _layout(path: Path) -> _Layout:
    with path.open("rb") as fh:
        magic = fh.read(8)
        if magic[:6] != _MAGIC[:6]:
            raise BenchError(f"{path}: expected a .npy file, got {magic!r}")
        (hlen,) = struct.unpack("<H" if magic[6] == 1 else "<I", fh.read(2 if magic[6] == 1 else 4))
        header = ast.literal_eval(fh.read(hlen).decode("latin1"))
        offset = fh.tell()
    shape = header["shape"]
    if header["descr"] != "<f8" or header["fortran_order"] or len(shape) != 2:
        raise BenchError(f"{path}: expected a C-ordered float64 table, got {header}")
    return _Layout(path, offset, int(shape[0]), int(shape[1]))


class Tables:
    """The two tables of a run, read a chunk at a time: by row range, by sample, or joined.
    `files`: other sorted tables of the same kind (name -> file in run_dir; `joined` needs FILES')."""

    def __init__(self, run_dir: Path, files: dict[str, str] = FILES) -> None:
        self.run_dir = Path(run_dir)
        missing = [f for f in files.values() if not (self.run_dir / f).is_file()]
        if missing:
            raise BenchError(f"{self.run_dir}: expected the telemetry tables {', '.join(files.values())}; "
                             f"missing {', '.join(missing)}")
        self._lay = {name: _layout(self.run_dir / f) for name, f in files.items()}

    @staticmethod
    def of_run(run_dir: Path) -> Tables:
        """A finished run's tables; a run whose supervisor was killed has only the stream: sorted first."""
        run_dir = Path(run_dir)
        if not all((run_dir / f).is_file() for f in FILES.values()) and (run_dir / ts.FILE_NAME).is_file():
            from protocols.telemetry import CONTROLLER_COLUMNS, PLANT_COLUMNS

            build(run_dir / ts.FILE_NAME, run_dir, {"plant": len(PLANT_COLUMNS), "controller": len(CONTROLLER_COLUMNS)})
        return Tables(run_dir)

    def rows(self, name: str) -> int:
        return self._lay[name].rows

    def cols(self, name: str) -> int:
        return self._lay[name].cols

    def read(self, name: str, first: int, end: int) -> np.ndarray:
        """Rows [first, end) of a table, as a fresh array."""
        lay = self._lay[name]
        first, end = max(0, first), min(end, lay.rows)
        if end <= first:
            return np.zeros((0, lay.cols))
        with lay.path.open("rb") as fh:
            fh.seek(lay.offset + 8 * lay.cols * first)
            data = np.fromfile(fh, dtype="<f8", count=(end - first) * lay.cols)
        return data.reshape(end - first, lay.cols)

    def load(self, name: str) -> np.ndarray:
        """The whole table (a short run, a test)."""
        return self.read(name, 0, self.rows(name))

    def _k(self, name: str, i: int) -> float:
        lay = self._lay[name]
        with lay.path.open("rb") as fh:
            fh.seek(lay.offset + 8 * lay.cols * i)
            return float(np.frombuffer(fh.read(8), dtype="<f8")[0])

    def index(self, name: str, k: float, side: str = "left") -> int:
        """Like np.searchsorted on the table's sample column, by reading only what the search needs."""
        lo, hi = 0, self.rows(name)
        while lo < hi:
            mid = (lo + hi) // 2
            km = self._k(name, mid)
            if km < k or (side == "right" and km == k):
                lo = mid + 1
            else:
                hi = mid
        return lo

    def chunks(self, name: str, first: int = 0, rows: int | None = None) -> Iterator[np.ndarray]:
        """The table from row `first` on, `rows` (default CHUNK_ROWS) at a time."""
        rows = rows or CHUNK_ROWS
        for i in range(first, self.rows(name), rows):
            yield self.read(name, i, i + rows)

    def between(self, name: str, k_first: float, k_last: float) -> np.ndarray:
        """Rows whose sample is in [k_first, k_last] (a window around an event: bounded by the caller)."""
        return self.read(name, self.index(name, k_first), self.index(name, k_last, "right"))

    def joined(self, rows: int | None = None) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """(samples, plant rows, controller rows) for the samples both sides recorded, in sample
        order, a chunk at a time: what bench.judging.metrics.joined gives for the whole run, cut in pieces."""
        rows = rows or CHUNK_ROWS
        ic = 0
        for p in self.chunks("plant", rows=rows):
            jc = self.index("controller", float(p[-1, 0]), "right")
            for i in range(ic, jc, rows):
                c = self.read("controller", i, min(i + rows, jc))
                common, a, b = np.intersect1d(p[:, 0], c[:, 0], assume_unique=True, return_indices=True)
                if common.size:
                    yield common, p[a], c[b]
            ic = jc

    def last_joined(self) -> int | None:
        """The last sample `joined` yields (None: none), read from the end a chunk at a time: the
        bench-fault windows end there, and are needed before the joined pass."""
        for end in range(self.rows("plant"), 0, -CHUNK_ROWS):
            p = self.read("plant", end - CHUNK_ROWS, end)
            lo, hi = self.index("controller", float(p[0, 0])), self.index("controller", float(p[-1, 0]), "right")
            for c_end in range(hi, lo, -CHUNK_ROWS):
                c = self.read("controller", max(lo, c_end - CHUNK_ROWS), c_end)
                common = np.intersect1d(p[:, 0], c[:, 0], assume_unique=True)
                if common.size:
                    return int(common[-1])
        return None
