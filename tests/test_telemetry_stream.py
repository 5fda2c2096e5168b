"""Telemetry streamed to disk: append-only, readable after a SIGKILL, memory bounded by what is not yet handed out."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

from bench.rundata import stream as telemetry_stream
from bench.rundata.stream import TelemetryStore

ROOT = Path(__file__).resolve().parent.parent
COLS = 13  # the plant's telemetry: the sample index and 12 values


def _batch(k0: int, n: int) -> np.ndarray:
    rows = np.random.default_rng(k0).normal(size=(n, COLS))
    rows[:, 0] = np.arange(k0, k0 + n)
    return rows


def test_a_torn_last_block_is_dropped_and_every_complete_one_read(tmp_path):
    path = tmp_path / telemetry_stream.FILE_NAME
    w = telemetry_stream.StreamWriter(path)
    for i in range(5):
        w.append("plant", _batch(4 * i, 4))
        w.append("controller", _batch(4 * i, 4)[:, :7])
    w.close()
    whole = path.read_bytes()
    full, size = telemetry_stream.read(path)
    assert size == len(whole) and full["plant"].shape == (20, COLS) and full["controller"].shape == (20, 7)
    last = len(whole) - (telemetry_stream.HEADER.size + 8 * 7 * 4)  # the last block starts here
    for cut in range(last, len(whole)):
        path.write_bytes(whole[:cut])
        got, size = telemetry_stream.read(path)
        assert size == last and np.array_equal(got["plant"], full["plant"]) and got["controller"].shape == (16, 7), cut
    flipped = bytearray(whole)
    flipped[-1] ^= 0x01  # a garbled payload fails its CRC
    path.write_bytes(bytes(flipped))
    assert telemetry_stream.read(path)[1] == last


WRITER = """
import sys, time
import numpy as np
from pathlib import Path
from bench.rundata.stream import TelemetryStore
store = TelemetryStore(0, Path(sys.argv[1]))
k = 0
while True:
    rows = np.zeros((4, 13))
    rows[:, 0] = np.arange(k, k + 4)
    store.sink(2, "plant", k // 4 & 0xFFFF, k, rows)
    k += 4
    if k % 400 == 0:
        store.new_rows("plant")
        time.sleep(0.001)
"""


def test_the_stream_is_readable_up_to_its_last_block_after_a_sigkill_of_the_writer(tmp_path):
    path = tmp_path / telemetry_stream.FILE_NAME
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], cwd=ROOT)
    try:
        deadline = time.monotonic() + 60
        while not path.exists() or path.stat().st_size < 200_000:
            assert time.monotonic() < deadline and proc.poll() is None, "the writer never wrote"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    tables, size = telemetry_stream.read(path)
    rows = tables["plant"]
    assert size >= 200_000 and size > path.stat().st_size - telemetry_stream.HEADER.size - 8 * 13 * 4
    assert np.array_equal(rows[:, 0], np.arange(rows.shape[0]))  # every row up to the kill, in order
    assert TelemetryStore(0, path).table("plant").shape == rows.shape  # the store reads what the kill left


def _retained_after(store: TelemetryStore, batches: int) -> int:
    """Feeds `batches` of 4096 rows (as the ground station would, handed out to Rerun every 10)."""
    tracemalloc.start()
    try:
        for i in range(batches):
            store.sink(2, "plant", i & 0xFFFF, 4096 * i, _batch(4096 * i, 4096))
            if i % 10 == 9:
                store.new_rows("plant")
        return tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()


def test_memory_does_not_grow_with_the_run_when_streaming_to_disk(tmp_path):
    """100 x 4096 rows (7 minutes at 1 kHz, 43 MB of rows): on disk nearly nothing stays in memory,
    in memory all of it does (the test can tell the two apart)."""
    on_disk = TelemetryStore(0, tmp_path / telemetry_stream.FILE_NAME)
    kept = _retained_after(on_disk, 100)
    in_memory = _retained_after(TelemetryStore(0), 100)
    on_disk.close()
    assert kept < 5_000_000 < 40_000_000 < in_memory, (kept, in_memory)
    table = on_disk.table("plant")
    assert table.shape == (409_600, COLS) and np.array_equal(table[:, 0], np.arange(409_600))


def test_a_block_of_batches_is_stored_as_its_batches_fed_one_by_one(tmp_path):
    """The ground station hands over one block per stream per drain, the batch number of each row
    with it: the file, the table, the batch count and the gaps are those of the batches fed singly."""
    rows = _batch(0, 400)
    seq = (np.arange(400) // 4 + 65500) % 65536  # the batch numbers wrap
    drop = (seq == 3) | (seq == 65530) | (seq == 65531)  # three batches lost on the way
    rows, seq = rows[~drop], seq[~drop]
    singly = TelemetryStore(0, tmp_path / "singly.stream")
    for s in np.flatnonzero(np.diff(seq, prepend=-1)):  # each batch's first row, in order
        singly.sink(2, "plant", int(seq[s]), int(rows[s, 0]), rows[seq == seq[s]])
    blocks = TelemetryStore(0, tmp_path / "blocks.stream")
    for part in np.array_split(np.arange(rows.shape[0]), [37, 38, 250]):  # cuts inside a batch, too
        blocks.sink(2, "plant", seq[part], int(rows[part[0], 0]), rows[part])
    blocks.sink(2, "plant", seq[-1:], 0, rows[-1:])  # a batch repeated is no gap
    assert singly.batch_gaps == {"plant": 3, "controller": 0} and blocks.batch_gaps == singly.batch_gaps
    assert blocks.batches == singly.batches == {"plant": 97, "controller": 0}  # a batch cut across two blocks is one
    assert blocks._writer is not None and blocks._writer.blocks == 5 < singly._writer.blocks  # type: ignore[union-attr]
    singly.close()
    blocks.close()
    assert np.array_equal(telemetry_stream.read(blocks.stream)[0]["plant"][:-1], telemetry_stream.read(singly.stream)[0]["plant"])
    assert np.array_equal(blocks.table("plant"), singly.table("plant"))


def test_a_block_beyond_the_headers_row_count_is_split_in_one_write(tmp_path):
    path = tmp_path / telemetry_stream.FILE_NAME
    w = telemetry_stream.StreamWriter(path)
    rows = _batch(0, telemetry_stream.MAX_BLOCK_ROWS + 10)
    w.append("plant", rows)
    w.close()
    assert w.blocks == 2
    got, size = telemetry_stream.read(path)
    assert size == path.stat().st_size and np.array_equal(got["plant"], rows)
