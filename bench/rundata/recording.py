"""What a session records of the bus while it runs: every CAN frame, and the logs read back.

All of it happens in the supervisor, off the plant's and controller's loops. The candump .log
is flushed every few ms and the telemetry stream at every batch, so a killed supervisor leaves them
readable up to about the kill; the ASC is written from the closed BLF when the recorder stops and
the .rrd from the run's tables after it (each streamed during the run only when it must be: an ASC
without a BLF, the .rrd for a live viewer).
"""

from __future__ import annotations

import os
import struct
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can

from bench.errors import BenchError
from protocols.codec import Codec
from protocols.runtime.transport.nodebus import enlarge_receive_buffer
from protocols.runtime.transport.wire import wire_for

DRAIN_S = 0.005
LOG_FORMATS = ("asc", "blf", "log")  # Vector ASC, Vector BLF, candump -L (read by cantools decode, can-utils)


ROTATE_BYTES = 256 * 1024 * 1024  # per log file; a 1 kHz run fills that in about 20 minutes (a soak)


class _RotatingLogger(can.SizedRotatingLogger):
    """python-can's SizedRotatingLogger, asking the file's size once per frame per MiB of the limit
    (at most every 512 frames) instead of every frame: that tell() tripled the per-frame cost of
    three logs (measured 146 vs 51 us per frame)."""

    def __init__(self, base_filename: str, max_bytes: int) -> None:
        super().__init__(base_filename, max_bytes=max_bytes)
        self._every = max(1, min(512, max_bytes >> 20))
        self._seen = 0

    def should_rollover(self, msg: can.Message) -> bool:
        self._seen += 1
        return self._seen % self._every == 0 and super().should_rollover(msg)


def _writer(path: Path, rotate_bytes: int) -> can.Listener:
    """python-can's Logger for the suffix, or its rotating logger (rotate_bytes > 0): a full part
    is renamed `<stem>_<time>_#NNN.<suffix>` and a new base file started."""
    if rotate_bytes > 0:
        return _RotatingLogger(str(path), max_bytes=rotate_bytes)
    return can.Logger(str(path))


def _flush(writer: can.Listener) -> None:
    target = getattr(writer, "writer", writer)  # a rotating logger's current part
    file = getattr(target, "file", None)
    if file is not None:
        file.flush()


RECORDER_RCVBUF = 256 << 20  # bytes, taken only as frames queue: what a 10x-real-time lockstep run queues
STOP_DRAIN_S = 30.0  # a stop waits this long for the last drain (a full 256 MiB buffer: ~230,000 frames, seconds)
PASS_FRAMES = 4096  # frames one drain takes before it looks at the stop again
MAX_BAD_READS = 16  # unreadable reads in a row that end a drain (a closed socket, not a bad datagram)


def socket_drops(bus: can.BusABC) -> int | None:
    """Datagrams the kernel dropped on the bus's UDP socket for want of room in its receive buffer
    (the `drops` column of /proc/net/udp and udp6, found by the socket's inode); None when the bus
    has no UDP socket (python-can's virtual bus, SocketCAN)."""
    try:
        fd = bus.fileno()
        inode = os.fstat(fd).st_ino if fd is not None and fd >= 0 else None
    except (NotImplementedError, AttributeError, OSError):
        return None
    for table in ("udp", "udp6"):
        try:
            lines = Path(f"/proc/self/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) > 12 and f[9] == str(inode):
                return int(f[12])
    return None


class CanRecorder:
    """Listens to the whole bus and writes it through python-can's Logger family: the candump
    `.log` flushed after every drain (crash-safe to within a few ms) and the BLF (whole once
    closed) while the run goes; the ASC from the BLF at the stop, part for part (its writer, the
    costliest per frame, off the run; live, flushed each second, only without a BLF). Every log
    rotates at `rotate_bytes` (0: never), for long soaks."""

    def __init__(self, bus: can.BusABC, run_dir: Path, write_blf: bool = True, stem: str = "can",
                 channel: int = 1, rotate_bytes: int = ROTATE_BYTES, formats: tuple[str, ...] = LOG_FORMATS) -> None:
        self.bus = bus
        self.wire = wire_for(bus)  # python-can's frames, fewer layers per frame (protocols/runtime/transport/wire.py)
        self.rcvbuf = enlarge_receive_buffer(bus, RECORDER_RCVBUF)  # it drains in batches: hold what comes meanwhile
        self.channel = channel  # the log's channel number as tools show it (1 plant side, 2 controller side)
        self.write_errors = 0
        wanted = [f for f in formats if f != "blf" or write_blf]
        self.run_dir, self.stem, self.rotate_bytes = run_dir, stem, rotate_bytes
        self.asc_after = "asc" in wanted and "blf" in wanted  # written from the BLF at the stop
        self.writers = {f: _writer(run_dir / f"{stem}.{f}", rotate_bytes) for f in wanted
                        if not (f == "asc" and self.asc_after)}
        self._crash_safe = [w for f, w in self.writers.items() if f == "log"]
        self._per_second = [w for f, w in self.writers.items() if f == "asc"]
        self.codec = Codec()
        self.frames = 0
        self.by_id: dict[int, int] = {}
        self._stop = threading.Event()
        self._abandon = threading.Event()  # the last drain took longer than STOP_DRAIN_S: stop at the next frame
        self.abandoned = False
        self.read_errors = 0
        self.kernel_drops: int | None = None  # frames the socket had no room for, read at the stop
        self.asc_after_s: tuple[float, float] | None = None  # (seconds, CPU seconds) the ASC took at the stop
        self._thread = threading.Thread(target=self._serve, name="can-recorder", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def record(self, msg: can.Message) -> None:
        """Never raises: a frame a writer cannot take is counted, and recording goes on."""
        self.frames += 1
        self.by_id[msg.arbitration_id] = self.by_id.get(msg.arbitration_id, 0) + 1
        # python-can's channels are 0-based: ASCWriter and BLFWriter add 1 (so 1 is shown as 1),
        # CanutilsLogWriter names it can0; transports name channels freely, the logs want a number
        msg.channel = self.channel - 1
        for writer in self.writers.values():
            try:
                writer.on_message_received(msg)
            except (ValueError, OverflowError, struct.error, OSError):
                self.write_errors += 1

    def _serve(self) -> None:
        """Drain what is queued, then sleep: one wake-up per DRAIN_S instead of one per frame, so
        the recorder does not compete with the plant and controller for the CPU at every frame.
        Timestamps are the kernel's receive times (udp_multicast, SocketCAN), so a late read keeps them."""
        last_flush = time.monotonic()
        while True:
            stopping = self._stop.is_set()
            drained = 0
            # a pass ends when the socket is empty, or (but for the last) after PASS_FRAMES: under a
            # flood faster than the writers the loop still comes round to see the stop
            bad = 0
            while (stopping or drained < PASS_FRAMES) and not self._abandon.is_set():
                try:
                    msg = self.wire.recv(0.0)
                except (can.CanError, OSError):  # a datagram python-can cannot read, or a closed socket
                    self.read_errors += 1
                    bad += 1
                    if bad < MAX_BAD_READS:
                        continue  # one bad datagram does not end the drain: what queues behind it is read
                    break
                if msg is None:
                    break
                bad = 0
                self.record(msg)
                drained += 1
            if stopping:  # the last drain ran after the stop was asked: nothing queued is lost
                break
            if drained:
                for w in self._crash_safe:
                    _flush(w)
            now = time.monotonic()
            if now - last_flush >= 1.0:
                for w in self._per_second:
                    _flush(w)
                last_flush = now
            if drained < PASS_FRAMES:
                self._stop.wait(DRAIN_S)

    def stop(self) -> None:
        """After the last drain: the writers are closed only once the thread has left them (a writer
        closed under a draining thread lost the frames still queued, and the thread with them)."""
        self._stop.set()
        self._thread.join(timeout=STOP_DRAIN_S)
        if self._thread.is_alive():
            self.abandoned = True
            self._abandon.set()
            self._thread.join(timeout=STOP_DRAIN_S)  # it stops at its next frame, unless a write hangs
        for writer in self.writers.values():
            writer.stop()
        self.kernel_drops = socket_drops(self.bus)  # the recorder fell behind: frames not in the logs
        self.bus.shutdown()
        if self.asc_after:
            self._asc_from_blf()

    def _asc_from_blf(self) -> None:
        """Every BLF part's frames, in order, into the ASC (rotating as it did live), through
        python-can's own reader and writer: the channel and timestamps as the BLF holds them."""
        t0, cpu0 = time.monotonic(), time.thread_time()
        asc = _writer(self.run_dir / f"{self.stem}.asc", self.rotate_bytes)
        try:
            for blf in log_parts(self.run_dir, self.stem, "blf"):
                for msg in can.BLFReader(str(blf)):
                    asc.on_message_received(msg)
        except (ValueError, OverflowError, struct.error, OSError, can.CanError):
            self.write_errors += 1  # the ASC ends there; the BLF and the .log stand
        finally:
            asc.stop()
            self.asc_after_s = (time.monotonic() - t0, time.thread_time() - cpu0)

    def counts_by_name(self) -> dict[str, int]:
        out = {}
        for fid, n in self.by_id.items():
            spec = self.codec.by_id.get(fid)
            out[spec.name if spec else f"0x{fid:03X}"] = n
        return out


def log_parts(run_dir: Path, stem: str, suffix: str) -> list[Path]:
    """A log's files in order: rotated parts by their rollover number, then the current one."""
    def number(p: Path) -> int:
        tail = p.stem.rsplit("#", 1)[-1]
        return int(tail) if tail.isdigit() else -1

    parts = sorted(run_dir.glob(f"{stem}_*_#*.{suffix}"), key=number)
    base = run_dir / f"{stem}.{suffix}"
    return [*parts, base] if base.is_file() else parts


CAN_LOG_READERS = (("blf", can.BLFReader), ("log", can.CanutilsLogReader), ("asc", can.ASCReader))
BLF_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")  # python-can's (can/io/blf.py): field 10 is the file's size


def can_log_formats(run_dir: Path, stem: str = "can") -> list[Callable[[], Iterator[can.Message]]]:
    """Each format of a run's CAN log that has a non-empty file, best first (the BLF, then the candump
    .log, then the ASC): a function that gives its messages one at a time, every part in order. A
    format may fail partway (an unclosed BLF, a torn last line): its caller then takes the next."""
    out: list[Callable[[], Iterator[can.Message]]] = []
    for suffix, reader in CAN_LOG_READERS:
        parts = log_parts(run_dir, stem, suffix)
        if not parts or not any(p.stat().st_size for p in parts):
            continue
        if suffix == "blf" and not all(_blf_closed(p) for p in parts):
            continue  # a killed recorder's BLF reads without an error but stops at its last full container
        out.append(lambda parts=parts, reader=reader: (msg for p in parts for msg in reader(str(p))))
    return out


def _blf_closed(path: Path) -> bool:
    """python-can writes a BLF's size into its header when it closes the file (144, the header's own
    size, until then): a header that gives another size than the file's is unclosed or cut."""
    with path.open("rb") as fh:
        head = fh.read(BLF_HEADER.size)
    return len(head) == BLF_HEADER.size and head[:4] == b"LOGG" and BLF_HEADER.unpack(head)[10] == path.stat().st_size


def read_can_log(run_dir: Path, stem: str = "can") -> list[can.Message]:
    """A run's CAN log: the BLF, or the candump .log or ASC when the BLF is missing or incomplete
    (it is only whole once closed, and the ASC made from it then; the .log is flushed every few ms)."""
    for messages in can_log_formats(run_dir, stem):
        try:
            return list(messages())
        except Exception:  # noqa: S112 - an unclosed BLF, a torn last line: the next format has it
            continue
    raise BenchError(f"{run_dir}: expected {stem}.blf, {stem}.log or {stem}.asc, found none readable")


# the Rerun stream lives in bench/rundata/rrd/ (its layout, writer and the headless viewer); kept importable here
from bench.rundata.rrd.writer import Arrivals as Arrivals  # noqa: E402
from bench.rundata.rrd.writer import RerunWriter as RerunWriter  # noqa: E402
