"""What a session records while it runs: telemetry, every CAN frame, the Rerun stream.

All of it happens in the supervisor, off the plant's and controller's loops. The ASC log is
flushed every second and the .rrd is streamed in batches, so a killed supervisor leaves both
readable up to about the kill.
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

import can
import numpy as np

from bench.errors import BenchError
from controller_target.node import TELEMETRY_COLUMNS as CTRL_COLUMNS
from plant_emulator.node import TELEMETRY_COLUMNS as PLANT_COLUMNS
from protocols.codec import Codec


class TelemetryStore:
    """Rows by source ('plant', 'ctrl'), as they arrive from the ground station's thread.

    Batches arrive 4 rows at a time; each hand-out to Rerun consolidates them into one array, so
    a long run costs 4 bytes per value, not a numpy object per batch."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._fresh: dict[str, list[np.ndarray]] = {"plant": [], "ctrl": []}
        self._done: dict[str, list[np.ndarray]] = {"plant": [], "ctrl": []}
        self.batches: dict[str, int] = {"plant": 0, "ctrl": 0}
        self.batch_gaps: dict[str, int] = {"plant": 0, "ctrl": 0}
        self._last_seq: dict[str, int] = {}

    def sink(self, sysid: int, name: str, seq: int, first: int, rows: np.ndarray) -> None:
        if name not in self._fresh:
            return
        with self._lock:
            last = self._last_seq.get(name)
            if last is not None and (seq - last) % 65536 != 1:
                self.batch_gaps[name] += (seq - last - 1) % 65536
            self._last_seq[name] = seq
            self._fresh[name].append(rows.copy())
            self.batches[name] += 1

    def new_rows(self, name: str) -> np.ndarray | None:
        """Rows not yet handed out by this method (for streaming to Rerun)."""
        with self._lock:
            fresh = self._fresh[name]
            if not fresh:
                return None
            rows = np.concatenate(fresh)
            self._fresh[name] = []
            self._done[name].append(rows)
        return rows

    def table(self, name: str) -> np.ndarray:
        """All rows, sorted by sample and de-duplicated, as float64."""
        with self._lock:
            chunks = [*self._done[name], *self._fresh[name]]
        ncols = len(PLANT_COLUMNS if name == "plant" else CTRL_COLUMNS)
        if not chunks:
            return np.zeros((0, ncols))
        data = np.concatenate(chunks).astype(np.float64)
        _, idx = np.unique(data[:, 0], return_index=True)
        return data[idx]


DRAIN_S = 0.005


class CanRecorder:
    """Listens to the whole bus and writes ASC (flushed each second) and BLF."""

    def __init__(self, bus: can.BusABC, run_dir: Path, write_blf: bool = True, stem: str = "can",
                 channel: int = 1) -> None:
        self.bus = bus
        self.channel = channel  # the log's channel number (1 plant side, 2 controller side of a gateway)
        self.write_errors = 0
        self.asc = can.ASCWriter(str(run_dir / f"{stem}.asc"))
        self.blf = can.BLFWriter(str(run_dir / f"{stem}.blf")) if write_blf else None
        self.codec = Codec()
        self.frames = 0
        self.by_id: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="can-recorder", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def record(self, msg: can.Message) -> None:
        """Never raises: a frame a writer cannot take is counted, and recording goes on."""
        self.frames += 1
        self.by_id[msg.arbitration_id] = self.by_id.get(msg.arbitration_id, 0) + 1
        msg.channel = self.channel  # transports name channels freely; BLF wants a small integer
        for writer in (self.asc, self.blf):
            if writer is None:
                continue
            try:
                writer.on_message_received(msg)
            except (ValueError, OverflowError, struct.error):
                self.write_errors += 1

    def _serve(self) -> None:
        """Drain what is queued, then sleep: one wake-up per DRAIN_S instead of one per frame, so
        the recorder does not compete with the plant and controller for the CPU at every frame.
        Timestamps are the kernel's receive times (udp_multicast, SocketCAN), so a late read keeps them."""
        last_flush = time.monotonic()
        while True:
            stopping = self._stop.is_set()
            while True:
                try:
                    msg = self.bus.recv(0.0)
                except (can.CanError, OSError):
                    msg = None
                if msg is None:
                    break
                self.record(msg)
            if stopping:  # the last drain ran after the stop was asked: nothing queued is lost
                break
            now = time.monotonic()
            if now - last_flush >= 1.0:
                self.asc.file.flush()
                last_flush = now
            self._stop.wait(DRAIN_S)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)
        self.asc.stop()
        if self.blf is not None:
            self.blf.stop()
        self.bus.shutdown()

    def counts_by_name(self) -> dict[str, int]:
        out = {}
        for fid, n in self.by_id.items():
            spec = self.codec.by_id.get(fid)
            out[spec.name if spec else f"0x{fid:03X}"] = n
        return out


def read_can_log(run_dir: Path, stem: str = "can") -> list[can.Message]:
    """A run's CAN log: the BLF, or the ASC when the BLF is missing or incomplete (it is only whole
    once closed; the ASC is flushed every second)."""
    blf, asc = run_dir / f"{stem}.blf", run_dir / f"{stem}.asc"
    if blf.is_file() and blf.stat().st_size > 0:
        try:
            return list(can.BLFReader(str(blf)))
        except Exception:
            pass
    if asc.is_file():
        return list(can.ASCReader(str(asc)))
    raise BenchError(f"{run_dir}: expected {stem}.blf or {stem}.asc, found neither")


# the Rerun stream lives in bench/rrd/ (its layout, writer and the headless viewer); kept importable here
from bench.rrd.writer import RerunWriter as RerunWriter  # noqa: E402
