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
