"""The MAVLink v2 control plane (common dialect) that every program shares.

Topology: the supervisor is the ground station, listening (`udpin`) on a per-session port on
127.0.0.1; the plant and the controller connect to it (`udpout`), each with its own system
id. HEARTBEAT 1 Hz both ways; PARAM_* for every tunable; COMMAND_LONG/ACK for start, stop,
reset, arm and emergency stop; STATUSTEXT for events; DEBUG_FLOAT_ARRAY carries batched
telemetry (true plant state, controller internals, cycle timing) off the control bus.

Parameters travel as float32 (compare in float32); names are at most 16 characters.
"""

from __future__ import annotations

import collections
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocols.errors import MavlinkError

GCS_SYSID = 255
GCS_COMPID = 190
CONTROLLER_SYSID = 1
PLANT_SYSID = 2
GATEWAY_SYSID = 3
COMPID = 1

HEARTBEAT_PERIOD_S = 1.0
MAX_PARAM_NAME = 16
FLOATS_PER_BATCH = 58


def mavutil() -> Any:
    """pymavlink's mavutil in MAVLink 2 mode (the variable must precede the import)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil as mu

    return mu


def mavlink() -> Any:
    return mavutil().mavlink


def commands() -> dict[str, int]:
    m = mavlink()
    return {
        "start": m.MAV_CMD_USER_1,
        "stop": m.MAV_CMD_USER_2,
        "reset": m.MAV_CMD_USER_3,
        "arm": m.MAV_CMD_COMPONENT_ARM_DISARM,
        "estop": m.MAV_CMD_DO_FLIGHTTERMINATION,
    }


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def as_float32(value: float) -> float:
    return float(np.float32(value))


@dataclass
class Param:
    name: str
    value: float
    lo: float = -float("inf")
    hi: float = float("inf")
    description: str = ""


@dataclass
class ParamTable:
    """Named float parameters with limits; writes outside the limits are refused."""

    params: dict[str, Param] = field(default_factory=dict)
    version: int = 0  # bumped on every accepted change
    on_change: Callable[[str], None] | None = None  # runs on the link thread, off the loop

    def add(self, name: str, value: float, lo: float = -float("inf"), hi: float = float("inf"),
            description: str = "") -> None:
        if len(name) > MAX_PARAM_NAME:
            raise MavlinkError(f"parameter name: expected at most {MAX_PARAM_NAME} characters, got {name!r}")
        self.params[name] = Param(name, float(value), lo, hi, description)

    def set(self, name: str, value: float) -> str | None:
        """None when accepted, else why not."""
        p = self.params.get(name)
        if p is None:
            return f"unknown parameter {name!r}"
        if not np.isfinite(value) or not p.lo <= value <= p.hi:
            return f"{name}: expected a finite value in [{p.lo}, {p.hi}], got {value}"
        old = p.value
        if float(value) == old:
            return None
        p.value = float(value)
        if self.on_change is not None:
            try:
                self.on_change(name)
            except Exception as exc:
                p.value = old
                return f"{name}: {exc}"
        self.version += 1
        return None

    def get(self, name: str) -> float:
        return self.params[name].value

    def names(self) -> list[str]:
        return list(self.params)


class TelemetryRing:
    """Single-producer ring of float32 rows: the real-time loop writes, the link thread reads.

    No lock: the producer publishes rows by advancing `written` after filling them."""

    def __init__(self, ncols: int, rows: int = 1 << 15) -> None:
        self.buf = np.zeros((rows, ncols), dtype=np.float32)
        self.ncols = ncols
        self.rows = rows
        self.written = 0
        self.read = 0
        self.overflow = 0

    def row(self) -> np.ndarray:
        """The next row to fill (call `commit` after filling it)."""
        return self.buf[self.written % self.rows]

    def commit(self) -> None:
        self.written += 1

    def take(self, max_rows: int) -> np.ndarray | None:
        avail = self.written - self.read
        if avail <= 0:
            return None
        if avail > self.rows:
            self.overflow += avail - self.rows
            self.read = self.written - self.rows
            avail = self.rows
        n = min(avail, max_rows)
        idx = np.arange(self.read, self.read + n) % self.rows
        out = self.buf[idx].copy()
        self.read += n
        return out


class ComponentLink:
    """The plant's or controller's end of the control plane, served by its own thread.

    Commands are queued for the real-time loop (`pending_commands`), so nothing in the loop
    runs on this thread; parameter writes are applied at once and bump the table version."""

    def __init__(self, address: str, sysid: int, params: ParamTable, mav_type: int | None = None,
                 command_handler: Callable[[str, list[float]], tuple[bool, str]] | None = None) -> None:
        self.mu = mavutil()
        self.m = self.mu.mavlink
        self.sysid = sysid
        self.params = params
        self.conn = self.mu.mavlink_connection(f"udpout:{address}", source_system=sysid, source_component=COMPID)
        self.mav_type = self.m.MAV_TYPE_GENERIC if mav_type is None else mav_type
        self.command_handler = command_handler
        self.commands = {v: k for k, v in commands().items()}
        self.pending_commands: collections.deque[tuple[str, list[float]]] = collections.deque()
        self.rings: dict[str, TelemetryRing] = {}
        self._tx_seq: dict[str, int] = {}
        self.last_gcs_heartbeat: float | None = None
        self.ignored_foreign = 0
        self.state = 0  # MAV_STATE
        self.custom_mode = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.statustext_queue: collections.deque[tuple[int, str]] = collections.deque()

    # --- real-time side (cheap, no I/O) ---
    def ring(self, name: str, ncols: int) -> TelemetryRing:
        self.rings[name] = TelemetryRing(ncols)
        self._tx_seq[name] = 0
        return self.rings[name]

    def statustext(self, text: str, severity: int = 6) -> None:
        self.statustext_queue.append((severity, text[:50]))

    def gcs_age(self, now: float) -> float:
        return float("inf") if self.last_gcs_heartbeat is None else now - self.last_gcs_heartbeat

    # --- link thread ---
    def start(self) -> None:
        self._thread = threading.Thread(target=self._serve, name=f"mavlink-{self.sysid}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.flush()
        self.conn.close()

    def _serve(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self._heartbeat()
                next_hb = now + HEARTBEAT_PERIOD_S
            self.poll(0.02)
            self.flush()

    def _heartbeat(self) -> None:
        with self._lock:
            self.conn.mav.heartbeat_send(self.mav_type, self.m.MAV_AUTOPILOT_GENERIC, 0, self.custom_mode, self.state)

    def flush(self) -> None:
        """Send queued status texts and telemetry batches."""
        with self._lock:
            while self.statustext_queue:
                sev, text = self.statustext_queue.popleft()
                self.conn.mav.statustext_send(sev, text.encode()[:50])
            for name, ring in self.rings.items():
                per = (FLOATS_PER_BATCH - 2) // ring.ncols
                while True:
                    first = ring.read
                    rows = ring.take(per)
                    if rows is None:
                        break
                    data = np.zeros(FLOATS_PER_BATCH, dtype=np.float32)
                    data[0] = rows.shape[0]
                    data[1] = ring.ncols
                    data[2 : 2 + rows.size] = rows.ravel()
                    seq = self._tx_seq[name]
                    self._tx_seq[name] = (seq + 1) & 0xFFFF
                    self.conn.mav.debug_float_array_send(first, name.encode()[:10], seq, data.tolist())

    def poll(self, timeout: float) -> None:
        self.conn.select(timeout)
        while True:
            try:
                msg = self.conn.recv_msg()
            except (OSError, ConnectionError):
                return
            if msg is None:
                return
            self._dispatch(msg)

    def _dispatch(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return
        if msg.get_srcSystem() != GCS_SYSID:
            self.ignored_foreign += 1
            return
        self.last_gcs_heartbeat = time.monotonic()  # any message proves the supervisor alive
        if mtype == "HEARTBEAT":
            return
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.sysid):
            return
        with self._lock:
            if mtype == "PARAM_REQUEST_LIST":
                for i, name in enumerate(self.params.names()):
                    self._param_value(name, i)
            elif mtype == "PARAM_REQUEST_READ":
                name = msg.param_id if msg.param_index < 0 else self._name_at(msg.param_index)
                if name in self.params.params:
                    self._param_value(name)
            elif mtype == "PARAM_SET":
                name = msg.param_id
                error = self.params.set(name, float(msg.param_value))
                if error is not None:
                    self.statustext_queue.append((4, f"PARAM_SET refused: {error}"[:50]))
                if name in self.params.params:
                    self._param_value(name)  # the current value, accepted or not
            elif mtype == "COMMAND_LONG":
                self._command(msg)

    def _name_at(self, index: int) -> str:
        names = self.params.names()
        return names[index] if 0 <= index < len(names) else ""

    def _param_value(self, name: str, index: int | None = None) -> None:
        names = self.params.names()
        idx = names.index(name) if index is None else index
        self.conn.mav.param_value_send(
            name.encode(), self.params.get(name), self.m.MAV_PARAM_TYPE_REAL32, len(names), idx
        )

    def _command(self, msg: Any) -> None:
        name = self.commands.get(msg.command)
        args = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        if name is None:
            result = self.m.MAV_RESULT_UNSUPPORTED
        else:
            ok, why = (True, "") if self.command_handler is None else self.command_handler(name, args)
            if ok:
                self.pending_commands.append((name, args))
            result = self.m.MAV_RESULT_ACCEPTED if ok else self.m.MAV_RESULT_DENIED
            if why:
                self.statustext_queue.append((4 if not ok else 6, why[:50]))
        self.conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())


def _forget_instance(conn: Any, mtype: str, instance: int) -> None:
    """Drop what pymavlink kept of an instance-field message (conn.messages and per-system state)."""
    tables = [conn.messages, *(st.messages for st in getattr(conn, "sysid_state", {}).values())]
    for t in tables:
        t.pop(mtype, None)
        t.pop(f"{mtype}[{instance}]", None)


@dataclass
class ComponentSeen:
    sysid: int
    last_heartbeat: float = 0.0
    custom_mode: int = 0
    state: int = 0
    params: dict[str, float] = field(default_factory=dict)


class GroundStation:
    """The supervisor's end: listens on 127.0.0.1, sends heartbeats, sets and checks params.

    One receive thread dispatches every message type (recv_match would drop the others)."""

    def __init__(self, port: int, expected_sysids: set[int],
                 telemetry_sink: Callable[[int, str, int, int, np.ndarray], None] | None = None,
                 host: str = "127.0.0.1") -> None:
        self.mu = mavutil()
        self.m = self.mu.mavlink
        self.port = port
        self.conn = self.mu.mavlink_connection(f"udpin:{host}:{port}", source_system=GCS_SYSID,
                                               source_component=GCS_COMPID)
        try:
            self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        except OSError:
            pass
        self.expected = expected_sysids
        self.components: dict[int, ComponentSeen] = {}
        self.telemetry_sink = telemetry_sink
        self.events: list[tuple[float, int, str]] = []  # (wall time, sysid, text)
        self.ignored_foreign = 0
        self.acks: dict[tuple[int, int], int] = {}
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="gcs", daemon=True)
        self.send_heartbeats = True
        self._hb_now = False
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()

    def _serve(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self._hb_now:
                next_hb = now
                self._hb_now = False
            if now >= next_hb and self.send_heartbeats and self.components:
                try:
                    self.conn.mav.heartbeat_send(self.m.MAV_TYPE_GCS, self.m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                except OSError:
                    pass
                next_hb = now + HEARTBEAT_PERIOD_S
            self.conn.select(0.02)
            while True:
                try:
                    msg = self.conn.recv_msg()
                except (OSError, ConnectionError):
                    break
                if msg is None:
                    break
                self._dispatch(msg)

    def _dispatch(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return
        sysid = msg.get_srcSystem()
        if sysid not in self.expected:
            self.ignored_foreign += 1
            return
        with self._cond:
            if sysid not in self.components:
                self._hb_now = True  # greet a new component at once
            comp = self.components.setdefault(sysid, ComponentSeen(sysid))
            if mtype == "HEARTBEAT":
                comp.last_heartbeat = time.monotonic()
                comp.custom_mode = msg.custom_mode
                comp.state = msg.system_status
            elif mtype == "PARAM_VALUE":
                comp.params[msg.param_id] = float(msg.param_value)
            elif mtype == "COMMAND_ACK":
                self.acks[(sysid, msg.command)] = msg.result
            elif mtype == "STATUSTEXT":
                self.events.append((time.time(), sysid, msg.text))
            elif mtype == "DEBUG_FLOAT_ARRAY":
                # pymavlink keeps every instance-field message (array_id) in conn.messages forever:
                # at 500 batches/s that grew the supervisor by 2.4 MB/s (measured in a soak run)
                _forget_instance(self.conn, "DEBUG_FLOAT_ARRAY", msg.array_id)
            if mtype == "DEBUG_FLOAT_ARRAY" and self.telemetry_sink is not None:
                data = np.asarray(msg.data, dtype=np.float32)
                n, ncols = int(data[0]), int(data[1])
                if n > 0 and ncols > 0 and 2 + n * ncols <= data.size:
                    rows = data[2 : 2 + n * ncols].reshape(n, ncols)
                    self.telemetry_sink(sysid, msg.name, msg.array_id, int(msg.time_usec), rows)
            self._cond.notify_all()

    def wait_for(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def wait_heartbeats(self, sysids: set[int], timeout: float) -> set[int]:
        """The ids still missing after the timeout (empty when all were heard)."""
        self.wait_for(lambda: sysids <= set(self.components), timeout)
        return sysids - set(self.components)

    def set_param(self, sysid: int, name: str, value: float, timeout: float = 2.0, retries: int = 3) -> float:
        """Set and read back; raises MavlinkError when the echo differs (in float32)."""
        want = as_float32(value)
        for _ in range(retries):
            with self._cond:
                self.components.setdefault(sysid, ComponentSeen(sysid)).params.pop(name, None)
            self.conn.mav.param_set_send(sysid, COMPID, name.encode(), value, self.m.MAV_PARAM_TYPE_REAL32)
            if self.wait_for(lambda: name in self.components[sysid].params, timeout / retries):
                got = self.components[sysid].params[name]
                if as_float32(got) != want:
                    raise MavlinkError(f"param {name} on system {sysid}: expected {want}, got {got}")
                return got
        raise MavlinkError(f"param {name} on system {sysid}: no PARAM_VALUE within {timeout} s")

    def fetch_params(self, sysid: int, timeout: float = 3.0) -> dict[str, float]:
        self.conn.mav.param_request_list_send(sysid, COMPID)
        time.sleep(0.05)
        n_before = -1
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            n = len(self.components.get(sysid, ComponentSeen(sysid)).params)
            if n == n_before and n > 0:
                break
            n_before = n
            time.sleep(0.1)
        return dict(self.components.get(sysid, ComponentSeen(sysid)).params)

    def command(self, sysid: int, name: str, *args: float, timeout: float = 2.0, retries: int = 3) -> bool:
        """Send COMMAND_LONG; True when ACCEPTED. Raises MavlinkError without an ACK."""
        cmd = commands()[name]
        params = [*args, *([0.0] * (7 - len(args)))]
        for attempt in range(retries):
            with self._cond:
                self.acks.pop((sysid, cmd), None)
            self.conn.mav.command_long_send(sysid, COMPID, cmd, attempt, *params)
            if self.wait_for(lambda: (sysid, cmd) in self.acks, timeout / retries):
                return self.acks[(sysid, cmd)] == self.m.MAV_RESULT_ACCEPTED
        raise MavlinkError(f"command {name} to system {sysid}: no COMMAND_ACK within {timeout} s")
