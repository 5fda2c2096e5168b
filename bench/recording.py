"""What a session records while it runs: telemetry, every CAN frame, the Rerun stream.

All of it happens in the supervisor, off the plant's and controller's loops. The candump .log
is flushed every few ms, the ASC every second, and the .rrd is streamed in batches, so a killed
supervisor leaves them readable up to about the kill.
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

import can
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from bench.errors import BenchError
from protocols.codec import Codec
from protocols.telemetry import CONTROLLER_COLUMNS as CTRL_COLUMNS
from protocols.telemetry import PLANT_COLUMNS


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


class CanRecorder:
    """Listens to the whole bus and writes it through python-can's Logger family: the candump
    `.log` flushed after every drain (crash-safe to within a few ms), the ASC each second, the
    BLF (whole once closed); every log rotates at `rotate_bytes` (0: never), for long soaks."""

    def __init__(self, bus: can.BusABC, run_dir: Path, write_blf: bool = True, stem: str = "can",
                 channel: int = 1, rotate_bytes: int = ROTATE_BYTES, formats: tuple[str, ...] = LOG_FORMATS) -> None:
        self.bus = bus
        self.channel = channel  # the log's channel number as tools show it (1 plant side, 2 controller side)
        self.write_errors = 0
        wanted = [f for f in formats if f != "blf" or write_blf]
        self.writers = {f: _writer(run_dir / f"{stem}.{f}", rotate_bytes) for f in wanted}
        self._crash_safe = [w for f, w in self.writers.items() if f == "log"]
        self._per_second = [w for f, w in self.writers.items() if f == "asc"]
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
            while True:
                try:
                    msg = self.bus.recv(0.0)
                except (can.CanError, OSError):
                    msg = None
                if msg is None:
                    break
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
            self._stop.wait(DRAIN_S)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)
        for writer in self.writers.values():
            writer.stop()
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


def read_can_log(run_dir: Path, stem: str = "can") -> list[can.Message]:
    """A run's CAN log: the BLF, or the candump .log or ASC when the BLF is missing or incomplete
    (it is only whole once closed; the .log is flushed every few ms, the ASC every second)."""
    readers = (("blf", can.BLFReader), ("log", can.CanutilsLogReader), ("asc", can.ASCReader))
    for suffix, reader in readers:
        parts = log_parts(run_dir, stem, suffix)
        if not parts or all(p.stat().st_size == 0 for p in parts):
            continue
        try:
            return [msg for p in parts for msg in reader(str(p))]
        except Exception:  # noqa: S112 - an unclosed BLF, a torn last line: the next format has it
            continue
    raise BenchError(f"{run_dir}: expected {stem}.blf, {stem}.log or {stem}.asc, found none readable")


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.TimeSeriesView(origin="/tracking", name="Tracking (true, reference, LVDT)"),
            rrb.TimeSeriesView(origin="/error", name="Tracking error"),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="/controller/command", name="Motor command and speed"),
                rrb.TimeSeriesView(origin="/plant/pressures", name="Chamber pressures"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="/controller/internals", name="Controller internals"),
                rrb.TimeSeriesView(origin="/timing", name="Cycle timing"),
            ),
            rrb.TextLogView(origin="/events", name="Events and verdicts"),
        ),
        collapse_panels=True,
    )


# entity path -> (source, columns, series names)
ENTITIES = {
    "plant/state": ("plant", ("v", "friction", "z"), ("v [m/s]", "friction [N]", "z [m]")),  # x is in /tracking
    "plant/pressures": ("plant", ("p_a", "p_b"), ("P_A [Pa]", "P_B [Pa]")),
    "plant/motor": ("plant", ("motor_speed", "motor_cmd"), ("motor speed [rad/s]", "applied command [rad/s]")),
    "timing/plant": ("plant", ("lateness_us", "compute_us", "latency_us"),
                     ("plant lateness [us]", "plant compute [us]", "sensor-to-command [us]")),
    "controller/internals": ("ctrl", ("x_hat", "v_hat", "a_hat", "d_hat", "z1", "z2", "z3", "f_hat"),
                             ("x_hat", "v_hat", "a_hat", "d_hat", "z1", "z2", "z3", "f_hat")),
    "controller/command": ("ctrl", ("motor_cmd",), ("command [rad/s]",)),
    "timing/controller": ("ctrl", ("lateness_us", "compute_us"), ("controller lateness [us]", "controller compute [us]")),
}


BATCH_ROWS = 1000


def viewer_argv(*args: str) -> list[str]:
    """The Rerun viewer, its server bound to loopback (rerun's own default, and spawn()'s, is 0.0.0.0)."""
    import shutil
    import sys

    exe = shutil.which("rerun")
    head = [exe] if exe else [sys.executable, "-m", "rerun"]
    return [*head, "--bind", "127.0.0.1", *args]


def spawn_viewer(port: int = 9876) -> None:
    """A viewer for --live; it stays open for the user after the run (its own session)."""
    import subprocess

    subprocess.Popen(viewer_argv("--port", str(port)), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL, start_new_session=True)
    time.sleep(2.0)  # let it listen before the first chunk
LIVE_URL = "rerun+http://127.0.0.1:9876/proxy"  # loopback only, like every listener of the bench


class RerunWriter:
    """Streams decoded signals to recording.rrd in batches (send_columns), never per sample."""

    def __init__(self, path: Path, run_id: str, period: float, live: str = "") -> None:
        """live: "" = file only; "spawn" = start a viewer and stream to it too; else a viewer's
        gRPC URL (rerun+http://127.0.0.1:9876/proxy). The file is written either way."""
        self.rec = rr.RecordingStream("eha-hil-bench", recording_id=run_id)
        if not live:
            self.rec.save(str(path), default_blueprint=blueprint())
        else:
            url = LIVE_URL if live == "spawn" else live
            if live == "spawn":
                spawn_viewer()
            self.rec.set_sinks(rr.FileSink(str(path)), rr.GrpcSink(url), default_blueprint=blueprint())
        self.period = period
        self.rec.log("tracking", rr.SeriesLines(names=["x true [m]", "x_ref [m]", "LVDT [m]"]), static=True)
        self.rec.log("error", rr.SeriesLines(names=["true - ref [m]", "LVDT - ref [m]"]), static=True)
        for path_, (_, _, names) in ENTITIES.items():
            self.rec.log(path_, rr.SeriesLines(names=list(names)), static=True)
        self._plant_cols = {c: i for i, c in enumerate(PLANT_COLUMNS)}
        self._ctrl_cols = {c: i for i, c in enumerate(CTRL_COLUMNS)}
        self._pending_plant = np.zeros((0, len(PLANT_COLUMNS)))
        self._pending_ctrl = np.zeros((0, len(CTRL_COLUMNS)))
        self._buf_plant: list[np.ndarray] = []
        self._buf_ctrl: list[np.ndarray] = []

    def _send(self, entity: str, k: np.ndarray, values: np.ndarray) -> None:
        if k.size == 0:
            return
        self.rec.send_columns(
            entity,
            indexes=[rr.TimeColumn("sample", sequence=k.astype(np.int64))],
            columns=rr.Scalars.columns(scalars=np.ascontiguousarray(values, dtype=np.float64)),
        )

    def push(self, plant_rows: np.ndarray | None, ctrl_rows: np.ndarray | None) -> None:
        """Buffer rows; send in chunks of about BATCH_ROWS (Rerun's per-chunk overhead, measured:
        200-row chunks make the file 13% larger than 1000-row ones)."""
        if plant_rows is not None and plant_rows.size:
            self._buf_plant.append(plant_rows.astype(np.float64))
        if ctrl_rows is not None and ctrl_rows.size:
            self._buf_ctrl.append(ctrl_rows.astype(np.float64))
        if sum(len(b) for b in self._buf_plant) >= BATCH_ROWS:
            self.flush()

    def flush(self) -> None:
        if self._buf_plant:
            plant_rows = np.concatenate(self._buf_plant)
            self._buf_plant.clear()
            for entity, (src, cols, _) in ENTITIES.items():
                if src == "plant":
                    self._send(entity, plant_rows[:, 0], plant_rows[:, [self._plant_cols[c] for c in cols]])
            self._pending_plant = np.concatenate([self._pending_plant, plant_rows])
        if self._buf_ctrl:
            ctrl_rows = np.concatenate(self._buf_ctrl)
            self._buf_ctrl.clear()
            for entity, (src, cols, _) in ENTITIES.items():
                if src == "ctrl":
                    self._send(entity, ctrl_rows[:, 0], ctrl_rows[:, [self._ctrl_cols[c] for c in cols]])
            self._pending_ctrl = np.concatenate([self._pending_ctrl, ctrl_rows])
        self._push_joined()

    def _push_joined(self) -> None:
        """Tracking needs both sides of a sample: send what has both, keep the rest."""
        p, c = self._pending_plant, self._pending_ctrl
        if p.size == 0 or c.size == 0:
            return
        common, ip, ic = np.intersect1d(p[:, 0], c[:, 0], return_indices=True)
        if common.size == 0:
            return
        x = p[ip, self._plant_cols["x"]]
        ref = c[ic, self._ctrl_cols["x_ref"]]
        y = c[ic, self._ctrl_cols["y_lvdt"]]
        self._send("tracking", common, np.column_stack([x, ref, y]))
        self._send("error", common, np.column_stack([x - ref, y - ref]))
        last = common[-1]
        self._pending_plant = p[p[:, 0] > last]
        self._pending_ctrl = c[c[:, 0] > last]

    def event(self, sample: int, text: str, level: str = "INFO") -> None:
        self.rec.set_time("sample", sequence=int(sample))
        self.rec.log("events", rr.TextLog(text, level=level))

    def close(self) -> None:
        self.flush()
        self.rec.flush()
        self.rec.disconnect()
