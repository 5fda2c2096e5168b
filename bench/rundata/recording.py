"""What a session records of the bus while it runs: every CAN frame, and the logs read back.

All of it happens in the supervisor, off the plant's and controller's loops. One compact capture
is written live, the BLF (python-can's BLFWriter, zlib containers): a container is closed and the
header rewritten at least every CHECKPOINT_S, so a killed supervisor leaves it readable up to its
last whole container (`can_log_formats`). The ASC and candump .log are made from it on demand
(`write_can_log`, `hil-bench export RUN --format asc|log`); a recorder asked for them writes them live.
"""

from __future__ import annotations

import io
import os
import struct
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
from can.io.generic import SizedMessageWriter

from bench.errors import BenchError
from protocols.codec import Codec
from protocols.runtime.transport.nodebus import enlarge_receive_buffer, socket_drops
from protocols.runtime.transport.wire import wire_for

DRAIN_S = 0.005
CHECKPOINT_S = 1.0  # the BLF's frames a killed supervisor may lose at most (and the ASC's, written live)
LOG_FORMATS = ("blf",)  # Vector BLF, the one capture kept; "asc" (Vector ASC), "log" (candump -L) on request
DERIVED_FORMATS = ("asc", "log")  # made from the BLF on demand: write_can_log


ROTATE_BYTES = 256 * 1024 * 1024  # per log file; a 1 kHz run fills that in about 20 minutes (a soak)


class CheckpointedBLF(can.BLFWriter):
    """python-can's BLFWriter, readable before it is closed: `checkpoint` writes the buffered
    frames as a container of their own (BLFWriter._flush, which it calls itself when a container
    fills) and rewrites the header with the start time and size so far, as `stop` does at the end."""

    def on_message_received(self, msg: can.Message) -> None:
        first = self.start_timestamp is None
        super().on_message_received(msg)
        if first:  # the header has the start time from the first frame on: an unclosed file's times are known
            self.checkpoint()

    def checkpoint(self) -> None:
        while self._buffer_size:  # a frame past a full container's limit waits in a second one
            self._flush()
        self.file.flush()
        end = self.file.tell()
        self.file.seek(0)
        self._write_header(end)
        self.file.seek(end)
        self.file.flush()


def _new_writer(path: Path) -> can.Listener:
    return CheckpointedBLF(str(path)) if path.suffix == ".blf" else can.Logger(str(path))


class _RotatingLogger(can.SizedRotatingLogger):
    """python-can's SizedRotatingLogger, asking the file's size once per frame per MiB of the limit
    (at most every 512 frames) instead of every frame: that tell() tripled the per-frame cost of
    three logs (measured 146 vs 51 us per frame)."""

    def __init__(self, base_filename: str, max_bytes: int) -> None:
        super().__init__(base_filename, max_bytes=max_bytes)
        self._every = max(1, min(512, max_bytes >> 20))
        self._seen = 0

    def _get_new_writer(self, filename: str | os.PathLike[str]) -> SizedMessageWriter:
        return _new_writer(Path(filename))  # type: ignore[return-value]  # python-can's writers of these suffixes are sized

    def should_rollover(self, msg: can.Message) -> bool:
        self._seen += 1
        return self._seen % self._every == 0 and super().should_rollover(msg)


def _writer(path: Path, rotate_bytes: int) -> can.Listener:
    """python-can's Logger for the suffix (the BLF checkpointed), or its rotating logger
    (rotate_bytes > 0): a full part is renamed `<stem>_<time>_#NNN.<suffix>` and a new base file started."""
    if rotate_bytes > 0:
        return _RotatingLogger(str(path), max_bytes=rotate_bytes)
    return _new_writer(path)


def _flush(writer: can.Listener) -> None:
    """A whole BLF container and header, or the text file's buffer, onto the disk."""
    target = getattr(writer, "writer", writer)  # a rotating logger's current part
    if isinstance(target, CheckpointedBLF):
        target.checkpoint()
        return
    file = getattr(target, "file", None)
    if file is not None:
        file.flush()


RECORDER_RCVBUF = 256 << 20  # bytes, taken only as frames queue: what a 10x-real-time lockstep run queues
STOP_DRAIN_S = 30.0  # a stop waits this long for the last drain (a full 256 MiB buffer: ~230,000 frames, seconds)
PASS_FRAMES = 4096  # frames one drain takes before it looks at the stop again
MAX_BAD_READS = 16  # unreadable reads in a row that end a drain (a closed socket, not a bad datagram)


class CanRecorder:
    """Listens to the whole bus and writes it through python-can's writers: by default the BLF
    alone, a container closed and the header rewritten each CHECKPOINT_S (crash-safe to within
    that); a candump `.log` asked for is flushed after every drain, an ASC each CHECKPOINT_S. Every
    log rotates at `rotate_bytes` (0: never), for long soaks."""

    def __init__(self, bus: can.BusABC, run_dir: Path, stem: str = "can", channel: int = 1,
                 rotate_bytes: int = ROTATE_BYTES, formats: tuple[str, ...] = LOG_FORMATS) -> None:
        self.bus = bus
        self.wire = wire_for(bus)  # python-can's frames, fewer layers per frame (protocols/runtime/transport/wire.py)
        self.rcvbuf = enlarge_receive_buffer(bus, RECORDER_RCVBUF)  # it drains in batches: hold what comes meanwhile
        self.channel = channel  # the log's channel number as tools show it (1 plant side, 2 controller side)
        self.write_errors = 0
        self.run_dir, self.stem = run_dir, stem
        self.writers = {f: _writer(run_dir / f"{stem}.{f}", rotate_bytes) for f in formats}
        self._crash_safe = [w for f, w in self.writers.items() if f == "log"]
        self._per_second = [w for f, w in self.writers.items() if f != "log"]
        self.codec = Codec()
        self.frames = 0
        self.by_id: dict[int, int] = {}
        self._stop = threading.Event()
        self._abandon = threading.Event()  # the last drain took longer than STOP_DRAIN_S: stop at the next frame
        self.abandoned = False
        self.read_errors = 0
        self.kernel_drops: int | None = None  # frames the socket had no room for, read at the stop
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
        last_flush, flushed_at = time.monotonic(), 0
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
                self._flush_all(self._crash_safe)
            now = time.monotonic()
            if self.frames > flushed_at and now - last_flush >= CHECKPOINT_S:
                self._flush_all(self._per_second)
                last_flush, flushed_at = now, self.frames
            if drained < PASS_FRAMES:
                self._stop.wait(DRAIN_S)

    def _flush_all(self, writers: list[can.Listener]) -> None:
        for w in writers:
            try:
                _flush(w)
            except (ValueError, OSError):  # a full disk: counted, recording goes on (the stop retries)
                self.write_errors += 1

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


CAN_STEMS = ("can", "can_controller_side")  # a session's logs: the plant's side, the controller's behind a gateway
CAN_LOG_READERS = {"blf": can.BLFReader, "log": can.CanutilsLogReader, "asc": can.ASCReader}
BLF_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")  # python-can's (can/io/blf.py): 1 its size, 10 the file's, 14-21 start
BLF_OBJECT = struct.Struct("<4sHHLL")  # python-can's object header: signature, header size, version, object size, type


class _Prefix(io.RawIOBase):
    """A file's first `end` bytes, for python-can's BLFReader (which reads to the end of what it is given)."""

    def __init__(self, path: Path, end: int) -> None:
        super().__init__()
        self._fh, self._left = path.open("rb"), end

    def readable(self) -> bool:
        return True

    def readinto(self, buf: Any) -> int:
        n = self._fh.readinto(memoryview(buf)[: self._left])
        self._left -= n
        return n

    def close(self) -> None:
        self._fh.close()
        super().close()


def blf_readable_end(path: Path) -> int | None:
    """How much of a BLF python-can's reader can take with the frames' times right: all of it once
    closed (its header gives its size); an unclosed one (a killed recorder) up to its last whole
    container, after the header the last checkpoint wrote; None when it is no BLF."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(BLF_HEADER.size)
        if len(head) < BLF_HEADER.size or head[:4] != b"LOGG":
            return None
        fields = BLF_HEADER.unpack(head)
        if fields[10] == size:
            return size
        pos = fields[1]
        if not any(fields[14:22]):  # no start time yet: killed before the first frame's checkpoint
            return pos
        while True:
            fh.seek(pos)
            obj = fh.read(BLF_OBJECT.size)
            if len(obj) < BLF_OBJECT.size or obj[:4] != b"LOBJ":
                return pos
            end = pos + BLF_OBJECT.unpack(obj)[3]
            end += (end - pos) % 4  # python-can pads an object to its size modulo 4
            if end > size:
                return pos  # the container being written when the process died
            pos = end


def _blf_messages(parts: list[Path], ends: list[int]) -> Iterator[can.Message]:
    for p, end in zip(parts, ends):
        whole = end == p.stat().st_size
        yield from can.BLFReader(str(p) if whole else io.BufferedReader(_Prefix(p, end)))


def _sources(run_dir: Path, stem: str) -> list[tuple[str, Callable[[], Iterator[can.Message]]]]:
    out: list[tuple[str, Callable[[], Iterator[can.Message]]]] = []
    unclosed: list[tuple[str, Callable[[], Iterator[can.Message]]]] = []
    for suffix, reader in CAN_LOG_READERS.items():
        parts = log_parts(run_dir, stem, suffix)
        if not parts or not any(p.stat().st_size for p in parts):
            continue
        if suffix == "blf":
            ends = [blf_readable_end(p) for p in parts]
            if None not in ends:  # a text log beside an unclosed BLF was written live, flushed every drain: more
                whole = all(e == p.stat().st_size for e, p in zip(ends, parts))
                (out if whole else unclosed).append(
                    (suffix, lambda parts=parts, ends=ends: _blf_messages(parts, ends)))  # type: ignore[misc]
            continue
        out.append((suffix, lambda parts=parts, reader=reader: (msg for p in parts for msg in reader(str(p)))))
    return out + unclosed


def can_log_formats(run_dir: Path, stem: str = "can") -> list[Callable[[], Iterator[can.Message]]]:
    """Each format of a run's CAN log that has a non-empty file, best first (the closed BLF, the
    candump .log, the ASC, then an unclosed BLF up to its last whole container): a function that
    gives its messages one at a time, every part in order. A text log may fail partway (a torn last
    line): its caller then takes the next."""
    return [messages for _, messages in _sources(run_dir, stem)]


def read_can_log(run_dir: Path, stem: str = "can") -> list[can.Message]:
    """A run's CAN log: the BLF, else a candump .log or ASC, else an unclosed BLF (a killed
    recorder's: up to its last checkpoint or whole container)."""
    for messages in can_log_formats(run_dir, stem):
        try:
            return list(messages())
        except Exception:  # noqa: S112 - a torn last line, a damaged file: the next format has it
            continue
    raise BenchError(f"{run_dir}: expected {stem}.blf, {stem}.log or {stem}.asc, found none readable")


def write_can_log(run_dir: Path, suffix: str, stem: str = "can", out: Path | None = None) -> tuple[Path, int]:
    """A run's frames, from its BLF (else the other text log), through python-can's ASC or candump
    writer into one file, `<stem>.<suffix>` in the run folder unless `out`: (the file, frames)."""
    if suffix not in DERIVED_FORMATS:
        raise BenchError(f"expected a CAN log format of {', '.join(DERIVED_FORMATS)}, got {suffix!r}")
    sources = [messages for s, messages in _sources(run_dir, stem) if s != suffix]
    if not sources:
        raise BenchError(f"{run_dir}: expected {stem}.blf to write {stem}.{suffix} from, found none readable")
    out = out or run_dir / f"{stem}.{suffix}"
    tmp = out.with_name(f"{out.stem}.writing{out.suffix}")  # python-can picks the writer by the suffix
    writer, frames = can.Logger(str(tmp)), 0
    try:
        for msg in sources[0]():
            writer.on_message_received(msg)
            frames += 1
    except BaseException:
        writer.stop()
        tmp.unlink(missing_ok=True)
        raise
    writer.stop()
    os.replace(tmp, out)
    return out, frames
