"""The supervisor's end of the control plane: listens on 127.0.0.1, sends heartbeats, sets and
fetches parameters, sends commands, decodes telemetry, and keeps the control plane as a .tlog
(the telemetry goes to its sink, the run's stream; `tlog_telemetry` keeps it in the tlog as well).

One receive thread dispatches every message type (recv_match would drop the others). A node's
events arrive as EHA_EVENT (decoded into `node_events`); the STATUSTEXT that follows each is for
people and is not kept twice. A device that sends STATUSTEXT only (plain MAVLink) lands in `events`.

Telemetry is most of what arrives (two streams of 1,000 rows a second, 8,000 and more in a fast
lockstep run), so it skips pymavlink's per-message Python: the thread reads raw datagrams, the
reader (fastpack.TelemetryReader) checks each EHA_TELEMETRY frame's CRC and decodes a whole
drain's payloads with numpy, and the sink gets one block of rows per stream per drain. Every other
frame is parsed and posted by pymavlink as before, and the datagram's sender is remembered as
mavutil's own receive does (heartbeats and commands go to the addresses heard from). The socket's
buffer is forced large (GCS_RCVBUF) and what the kernel still dropped is read at close
(`kernel_drops`): telemetry lost on the supervisor's side is the bench's.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from protocols.errors import MavlinkError
from protocols.nodeevents import NodeEvent, level_of
from protocols.runtime.mavlink import params as param_codec
from protocols.runtime.mavlink.fastpack import TelemetryReader
from protocols.runtime.mavlink.link import (
    COMPID,
    GCS_COMPID,
    GCS_SYSID,
    HEARTBEAT_PERIOD_S,
    as_float32,
    commands,
    connect,
    dialect,
    mavutil,
)
from protocols.runtime.mavlink.tlog import TlogWriter
from protocols.runtime.transport.nodebus import enlarge_receive_buffer, socket_drops

READ_SLICE_S = 0.1  # longest the receive thread reads before it looks at the heartbeat clock again
DRAIN_PERIOD_S = 0.02  # the receive thread drains the socket this often (a parameter's answer waits up to this)
STOP_DRAIN_S = 10.0  # what arrived before the stop is read for up to this long (then `cut`)
GCS_RCVBUF = 256 << 20  # bytes, forced (SO_RCVBUFFORCE) as for the CAN recorder: taken only as datagrams queue
UDP_MAX = 65535
HAND_OVER_DATAGRAMS = 256  # datagrams a drain reads before it hands their rows over (~5,000 rows)
# (sysid, stream, seq, first sample, rows): `rows` a block of [sample, values...] rows in arrival order;
# `seq` the EHA_TELEMETRY.seq of the batch each row came in (an array, one entry a row)
TelemetrySink = Callable[[int, str, np.ndarray, int, np.ndarray], None]


@dataclass
class ComponentSeen:
    sysid: int
    last_heartbeat: float = 0.0
    base_mode: int = 0
    custom_mode: int = 0
    state: int = 0
    params: dict[str, float] = field(default_factory=dict)
    param_types: dict[str, int] = field(default_factory=dict)
    param_index: dict[int, str] = field(default_factory=dict)  # index -> name, as PARAM_VALUE said
    param_count: int | None = None  # PARAM_VALUE.param_count


class GroundStation:
    def __init__(self, port: int, expected_sysids: set[int], telemetry_sink: TelemetrySink | None = None,
                 host: str = "127.0.0.1", tlog: Path | None = None, tlog_telemetry: bool = False) -> None:
        """tlog_telemetry: the tlog keeps EHA_TELEMETRY too; by default it holds the control plane only
        (the telemetry is in the sink's stream, and `hil-bench export RUN --format tlog` packs it back in)."""
        self.port = port
        self.conn = connect(f"udpin:{host}:{port}", GCS_SYSID, GCS_COMPID)
        self.mav = self.conn.mav
        self.rcvbuf = enlarge_receive_buffer(self.conn.port, GCS_RCVBUF)  # any object with fileno() will do
        self.reader = TelemetryReader(self.mav, self.conn.last_seq)
        self.reader.keep_telemetry = self.tlog_telemetry = tlog_telemetry
        self.kernel_drops: int | None = None  # datagrams the kernel dropped on our socket (read at close)
        self.tlog = TlogWriter(tlog) if tlog is not None else None
        if self.tlog is not None:
            self.tlog.attach(self.conn)
        self.expected = expected_sysids
        self.components: dict[int, ComponentSeen] = {}
        self.telemetry_sink = telemetry_sink
        # STATUSTEXT of a device without EHA_EVENT: (wall time, sysid, text, level of its severity)
        self.events: list[tuple[float, int, str, str]] = []
        self.node_events: list[tuple[float, int, NodeEvent]] = []  # EHA_EVENT: (wall time, sysid, event)
        self.speaks_events: set[int] = set()  # systems whose STATUSTEXT only repeats their EHA_EVENT
        self.bad_events = 0  # EHA_EVENT with a code not in the table
        self.ignored_foreign = 0
        self.acks: dict[tuple[int, int], int] = {}
        self._cond = threading.Condition()
        self._reading = threading.Lock()  # close() drains while a lagging thread may still be in a drain
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="gcs", daemon=True)
        self.send_heartbeats = True
        self.cut = False  # close() left datagrams unread
        self._hb_now = False
        self._thread.start()

    def close(self, drain_s: float = STOP_DRAIN_S) -> None:
        """Stop; what already arrived (queued in the socket while the thread lagged) is still
        dispatched, until the socket is empty or `drain_s` ran out (then `cut` is True). A starved
        supervisor falls seconds behind a fast lockstep run: a 2 s bound once lost 3,677 rows."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.cut = not self._read_waiting(time.monotonic() + drain_s)
        self.kernel_drops = self.socket_drops()
        self.conn.close()
        if self.tlog is not None:
            self.tlog.close()

    def _serve(self) -> None:
        m = dialect()
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self._hb_now:
                next_hb = now
                self._hb_now = False
            if now >= next_hb and self.send_heartbeats and self.components:
                try:
                    self.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
                except OSError:
                    pass
                next_hb = now + HEARTBEAT_PERIOD_S
                if self.tlog is not None:
                    self.tlog.flush()
            # bounded, so a flood of telemetry never starves our own heartbeat (the components
            # stop when they miss it for 3 s): seen as a plant lost mid-run on a loaded machine
            self._read_waiting(now + READ_SLICE_S)
            # then let DRAIN_PERIOD_S of datagrams gather (the socket's buffer holds seconds of them):
            # a drain's fixed cost (numpy, the sink's write, the tlog's) is paid 50 times a second,
            # not once a datagram
            self._stop.wait(max(0.0, now + DRAIN_PERIOD_S - time.monotonic()))

    def socket_drops(self) -> int | None:
        """Datagrams the kernel dropped so far on the ground station's socket (None off Linux)."""
        return socket_drops(self.conn.port)

    def _read_waiting(self, deadline: float = float("inf")) -> bool:
        """Dispatch what is waiting until the deadline; True when the socket was emptied (or failed).
        Reads at least once, and once more at the deadline: False means a datagram was still there.
        The telemetry read is handed over at the end (and every HAND_OVER_DATAGRAMS), with the tlog."""
        with self._reading:
            try:
                return self._drain(deadline)
            finally:
                self._hand_over()

    def _drain(self, deadline: float) -> bool:
        conn, sock, reader = self.conn, self.conn.port, self.reader
        late = False
        count = 0
        while True:
            try:
                data, addr = sock.recvfrom(UDP_MAX)
            except (OSError, ConnectionError):  # empty (non-blocking), or closed
                return True
            conn.clients.add(addr)  # what mavudp.recv does: sends go to every address heard from
            conn.clients_last_alive[addr] = time.time()
            if conn.first_byte:
                conn.auto_mavlink_version(data)
            kept = reader.split(data, self._parse)
            if self.tlog is not None:
                self.tlog.received_frames(kept)
            count += 1
            if count % HAND_OVER_DATAGRAMS == 0:
                self._hand_over()
            if late:
                return False
            late = time.monotonic() >= deadline

    def _remember(self, frame: bytes) -> None:
        try:
            msg = self.mav.decode(bytearray(frame))
        except Exception:  # pymavlink raises its MAVError and struct errors alike (a signed replay)
            return
        msg._timestamp = time.time()
        msg._posted = True
        mu = mavutil()
        state = self.conn.sysid_state.get(frame[5])
        if state is None:
            state = self.conn.sysid_state[frame[5]] = mu.mavfile_state()
        mu.add_message(state.messages, msg.get_type(), msg)

    def _parse(self, frame: bytes) -> bool:
        """One frame the reader leaves to pymavlink, parsed, posted and dispatched; False when BAD_DATA."""
        good = False
        for msg in self.mav.parse_buffer(frame) or ():
            self.conn.post_message(msg)
            if msg.get_type() != "BAD_DATA":
                good = good or self.tlog_telemetry or msg.get_type() != "EHA_TELEMETRY"
                self._dispatch(msg)
        return good

    def _hand_over(self) -> None:
        """The rows read since the last hand-over to the sink, one call per stream; the tlog written.
        Each system's last EHA_TELEMETRY is decoded by pymavlink into mavutil's last-message table."""
        for frame in self.reader.last.values():
            self._remember(frame)
        blocks = self.reader.take()
        self.conn.mav_count += self.reader.counted  # mavutil's counters, for the frames it did not see
        self.conn.mav_loss += self.reader.lost
        self.reader.counted = self.reader.lost = 0
        if self.tlog is not None:
            self.tlog.flush()
        if not blocks:
            return
        with self._cond:
            for b in blocks:
                if b.sysid not in self.expected:
                    self.ignored_foreign += int(np.count_nonzero(np.diff(b.seq.astype(np.int64), prepend=-1)))
                    continue
                if b.sysid not in self.components:
                    self._hb_now = True  # greet a new component at once
                    self.components[b.sysid] = ComponentSeen(b.sysid)
                if self.telemetry_sink is not None:
                    self.telemetry_sink(b.sysid, b.stream, b.seq, int(b.rows[0, 0]), b.rows)
            self._cond.notify_all()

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
                comp.base_mode = msg.base_mode
                comp.custom_mode = msg.custom_mode
                comp.state = msg.system_status
            elif mtype == "PARAM_VALUE":
                comp.param_types[msg.param_id] = msg.param_type
                comp.params[msg.param_id] = param_codec.decode(float(msg.param_value), msg.param_type)
                comp.param_count = msg.param_count
                if 0 <= msg.param_index < 0xFFFF:
                    comp.param_index[msg.param_index] = msg.param_id
            elif mtype == "COMMAND_ACK":
                self.acks[(sysid, msg.command)] = msg.result
            elif mtype == "EHA_EVENT":
                self.speaks_events.add(sysid)
                try:
                    ev = NodeEvent.decode(msg.code, msg.sample, list(msg.values), msg.text)
                except ValueError:
                    self.bad_events += 1
                else:
                    self.node_events.append((time.time(), sysid, ev))
            elif mtype == "STATUSTEXT" and sysid not in self.speaks_events:
                self.events.append((time.time(), sysid, msg.text, level_of(msg.severity)))
            elif mtype == "EHA_TELEMETRY":  # one the reader left to pymavlink (signed, with a key to check)
                self.reader.keep(bytes(msg.get_msgbuf()))
            self._cond.notify_all()

    def armed(self, sysid: int) -> bool:
        """The armed flag of the component's last HEARTBEAT."""
        comp = self.components.get(sysid)
        return comp is not None and bool(comp.base_mode & dialect().MAV_MODE_FLAG_SAFETY_ARMED)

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

    def _comp(self, sysid: int) -> ComponentSeen:
        with self._cond:
            return self.components.setdefault(sysid, ComponentSeen(sysid))

    def read_param(self, sysid: int, name: str, timeout: float = 1.0, retries: int = 3) -> float:
        """PARAM_REQUEST_READ by name; raises MavlinkError without an answer."""
        comp = self._comp(sysid)
        for _ in range(retries):
            with self._cond:
                comp.params.pop(name, None)
            self.mav.param_request_read_send(sysid, COMPID, name.encode(), -1)
            if self.wait_for(lambda: name in comp.params, timeout / retries):
                return comp.params[name]
        raise MavlinkError(f"param {name} on system {sysid}: no PARAM_VALUE within {timeout} s")

    def set_param(self, sysid: int, name: str, value: float, timeout: float = 2.0, retries: int = 3) -> float:
        """Set and read back; raises MavlinkError when the echo differs (in float32).

        The parameter's type comes from the component (read first when not yet known), so an
        INT32 goes out as one."""
        comp = self._comp(sysid)
        if name not in comp.param_types:
            self.read_param(sysid, name, timeout)
        kind = comp.param_types[name]
        want = param_codec.decode(param_codec.encode(value, kind), kind) if kind == param_codec.INT32 else as_float32(value)
        for _ in range(retries):
            with self._cond:
                comp.params.pop(name, None)
            self.mav.param_set_send(sysid, COMPID, name.encode(), param_codec.encode(value, kind), kind)
            if self.wait_for(lambda: name in comp.params, timeout / retries):
                got = comp.params[name]
                if as_float32(got) != as_float32(want):
                    raise MavlinkError(f"param {name} on system {sysid}: expected {want}, got {got}")
                return got
        raise MavlinkError(f"param {name} on system {sysid}: no PARAM_VALUE within {timeout} s")

    def fetch_params(self, sysid: int, timeout: float = 3.0, quiet_s: float = 0.2) -> dict[str, float]:
        """The whole table per the parameter protocol: PARAM_REQUEST_LIST, then PARAM_REQUEST_READ
        by index for every index PARAM_VALUE.param_count says is missing, until complete.

        Raises MavlinkError when the table is still incomplete at the timeout."""
        comp = self._comp(sysid)
        with self._cond:
            comp.param_index.clear()
            comp.param_count = None
        self.mav.param_request_list_send(sysid, COMPID)
        deadline = time.monotonic() + timeout

        def complete() -> bool:
            return comp.param_count is not None and len(comp.param_index) >= comp.param_count

        while not complete():
            seen = len(comp.param_index)
            if self.wait_for(lambda seen=seen: complete() or len(comp.param_index) != seen, quiet_s):
                continue  # still arriving
            if time.monotonic() >= deadline:
                break
            if comp.param_count is None:
                self.mav.param_request_list_send(sysid, COMPID)  # nothing at all came: ask again
                continue
            for i in sorted(set(range(comp.param_count)) - set(comp.param_index)):
                self.mav.param_request_read_send(sysid, COMPID, b"", i)
        if not complete():
            have = len(comp.param_index)
            raise MavlinkError(f"params of system {sysid}: expected {comp.param_count} within {timeout} s, got {have}")
        with self._cond:
            return {name: comp.params[name] for name in comp.param_index.values()}

    def command(self, sysid: int, name: str, *args: float, timeout: float = 2.0, retries: int = 3) -> bool:
        """Send COMMAND_LONG; True when ACCEPTED. Raises MavlinkError without an ACK."""
        cmd = commands()[name]
        params = [*args, *([0.0] * (7 - len(args)))]
        for attempt in range(retries):
            with self._cond:
                self.acks.pop((sysid, cmd), None)
            self.mav.command_long_send(sysid, COMPID, cmd, attempt, *params)
            if self.wait_for(lambda: (sysid, cmd) in self.acks, timeout / retries):
                return self.acks[(sysid, cmd)] == dialect().MAV_RESULT_ACCEPTED
        raise MavlinkError(f"command {name} to system {sysid}: no COMMAND_ACK within {timeout} s")
