"""The control plane as a .tlog: pymavlink's log format, read by mavutil, MAVProxy and MAVExplorer.

Each record is an 8-byte big-endian timestamp in microseconds (Unix time) followed by the
raw MAVLink packet. Both directions go in: what the ground station received (`received`, from
its dispatch; mavutil's own `logfile` hook is not called on UDP links) and what it sent (the
MAVLink send callback).
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path
from typing import Any

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends packets, stamped, from any thread."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f = open(path, "wb")  # closed by close(): it lives as long as the link
        self._lock = threading.Lock()
        self.records = 0

    def _write(self, t: float, msg: Any) -> None:
        record = _STAMP.pack(int(t * 1e6)) + bytes(msg.get_msgbuf())
        with self._lock:
            if not self._f.closed:
                self._f.write(record)
                self.records += 1

    def sent(self, msg: Any) -> None:
        """MAVLink send callback: a packet we sent."""
        self._write(time.time(), msg)

    def received(self, msg: Any) -> None:
        self._write(getattr(msg, "_timestamp", None) or time.time(), msg)

    def attach(self, conn: Any) -> None:
        """Log everything `conn` sends (received packets come through `received`)."""
        conn.mav.set_send_callback(self.sent)

    def flush(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.flush()

    def close(self) -> None:
        with self._lock:
            self._f.close()
