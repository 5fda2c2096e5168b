"""The control plane as a .tlog: pymavlink's log format, read by mavutil, MAVProxy and MAVExplorer.
`records` reads one back and `write_records` writes one (`hil-bench export RUN --format tlog`
merges the telemetry into the control plane's records with them).

Each record is an 8-byte big-endian timestamp in microseconds (Unix time) followed by the
raw MAVLink packet. Both directions go in: what the ground station received (`received_frames`,
the raw frames of a datagram as its reader split them; mavutil's own `logfile` hook is not called
on UDP links) and what it sent (the MAVLink send callback).

Records are queued and written by `flush`, which the ground station calls once per drain: one
unbuffered write for everything a drain read, instead of one per message. Each record is stamped
as it is queued, under the lock that orders the queue, so the stamps in the file never go back.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends packets, stamped, from any thread; `flush` writes what is queued."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f = open(path, "wb", buffering=0)  # closed by close(): it lives as long as the link
        self._lock = threading.Lock()
        self._queued: list[bytes] = []
        self.records = 0
        self.writes = 0

    def _queue(self, frames: list[bytes]) -> None:
        with self._lock:
            if self._f.closed:
                return
            stamp = _STAMP.pack(int(time.time() * 1e6))
            self._queued.append(stamp + stamp.join(frames))
            self.records += len(frames)

    def sent(self, msg: Any) -> None:
        """MAVLink send callback: a packet we sent."""
        self._queue([bytes(msg.get_msgbuf())])

    def received(self, msg: Any) -> None:
        """A packet pymavlink parsed."""
        self._queue([bytes(msg.get_msgbuf())])

    def received_frames(self, frames: list[bytes]) -> None:
        """The raw frames of one datagram, in order, with one stamp."""
        if frames:
            self._queue(frames)

    def attach(self, conn: Any) -> None:
        """Log everything `conn` sends (received packets come through `received_frames`)."""
        conn.mav.set_send_callback(self.sent)

    def flush(self) -> None:
        """Write what is queued, in one write."""
        with self._lock:
            if self._f.closed or not self._queued:
                return
            view = memoryview(b"".join(self._queued))
            self._queued.clear()
            while view:
                n = self._f.write(view)
                if not n:
                    raise OSError(f"{self.path}: the write took nothing")
                view = view[n:]
            self.writes += 1

    def close(self) -> None:
        self.flush()
        with self._lock:
            self._f.close()


def frame_length(buf: bytes, i: int) -> int:
    """The length of the MAVLink frame starting at `buf[i]` (0 when no frame starts there)."""
    if i + 3 > len(buf):
        return 0
    if buf[i] == 253:
        return 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
    if buf[i] == 254:
        return 8 + buf[i + 1]
    return 0


def records(path: Path) -> Iterator[tuple[int, bytes]]:
    """(stamp in microseconds, raw packet) of each record of a .tlog, up to the first that is cut
    short or starts no frame (a killed writer's tail)."""
    data = Path(path).read_bytes()
    i = 0
    while i + _STAMP.size < len(data):
        n = frame_length(data, i + _STAMP.size)
        if not n or i + _STAMP.size + n > len(data):
            return
        yield _STAMP.unpack_from(data, i)[0], data[i + _STAMP.size:i + _STAMP.size + n]
        i += _STAMP.size + n


def write_records(path: Path, recs: Iterable[tuple[int, bytes]]) -> int:
    """A .tlog of (stamp in microseconds, raw packet) records, in the order given; the records written."""
    count = 0
    with Path(path).open("wb") as fh:
        for stamp, frame in recs:
            fh.write(_STAMP.pack(stamp) + frame)
            count += 1
    return count
