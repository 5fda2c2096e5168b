"""The plant's or controller's end of the control plane, served by its own thread.

Events go out as EHA_EVENT (the data) and then as a STATUSTEXT with the same text (for people
and plain MAVLink tools), in that order in one flush. The HEARTBEAT states the truth: `status`
(the node's own callback) gives the safety state, mapped here to MAV_STATE and the armed flag of
base_mode, so a ground station that knows only common.xml sees the controller armed, active, or
in an emergency.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from protocols.nodeevents import EventCode, NodeEvent
from protocols.runtime.mavlink import params as param_codec
from protocols.runtime.mavlink import stream
from protocols.runtime.mavlink.fastpack import TelemetryPacker
from protocols.runtime.mavlink.link import COMPID, GCS_SYSID, HEARTBEAT_PERIOD_S, commands, connect, dialect
from protocols.runtime.mavlink.params import ParamTable
from protocols.runtime.mavlink.stream import TelemetryRing

MAX_STATUSTEXT = 50


@dataclass(frozen=True)
class Safety:
    """What a node says about itself; `heartbeat_fields` turns it into HEARTBEAT's words."""

    armed: bool = False
    active: bool = False  # running its loop on live samples
    fault: bool = False  # disarmed by a protection (timeout, limit, lost supervisor)
    emergency: bool = False  # e-stop latched
    custom_mode: int = 0


def heartbeat_fields(s: Safety) -> tuple[int, int, int]:
    """(base_mode, custom_mode, system_status) per common.xml."""
    m = dialect()
    base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if s.armed else 0)
    if s.emergency:
        state = m.MAV_STATE_EMERGENCY
    elif s.fault:
        state = m.MAV_STATE_CRITICAL
    elif s.active:
        state = m.MAV_STATE_ACTIVE
    else:
        state = m.MAV_STATE_STANDBY
    return base, s.custom_mode, state


DATAGRAM_BYTES = 1400  # below an Ethernet MTU: about 5 full EHA_TELEMETRY messages a datagram


class Datagrams:
    """While open, the messages a pymavlink MAVLink object sends are packed back to back into
    datagrams of at most DATAGRAM_BYTES instead of one sendto each.

    A MAVLink receiver parses a datagram as a byte stream (pymavlink's parse_char, MAVProxy,
    QGroundControl), so the messages, their order and their sequence numbers are unchanged; what
    drops is the node's syscalls and the supervisor's wake-ups (250 EHA_TELEMETRY messages a
    second per node at 1 kHz: 50 datagrams instead of 250)."""

    def __init__(self, mav: Any, limit: int = DATAGRAM_BYTES) -> None:
        self.mav = mav
        self.limit = limit
        self.real: Any = None
        self.pending = bytearray()

    def write(self, buf: bytes) -> None:
        if self.pending and len(self.pending) + len(buf) > self.limit:
            self._send()
        self.pending += buf

    def _send(self) -> None:
        self.real.write(bytes(self.pending))
        self.pending.clear()

    def __enter__(self) -> Datagrams:
        self.real, self.mav.file = self.mav.file, self
        return self

    def __exit__(self, *exc: object) -> None:
        self.mav.file = self.real
        if self.pending:
            self._send()


LINK_FLUSH_ROWS = 40  # rows waiting before the link thread packs them itself (the loop sends at 20: noderunner)
LINK_FLUSH_S = 0.1  # or rows waiting this long (a 10 Hz loop)


class ComponentLink:
    """Commands are queued for the real-time loop (`pending_commands`), so nothing in the loop
    runs on this thread; parameter writes are applied at once and bump the table version."""

    def __init__(self, address: str, sysid: int, params: ParamTable, mav_type: int | None = None,
                 command_handler: Callable[[str, list[float]], tuple[bool, str]] | None = None,
                 status: Callable[[], Safety] | None = None) -> None:
        self.m = dialect()
        self.sysid = sysid
        self.params = params
        self.conn = connect(f"udpout:{address}", sysid, COMPID)
        self.mav_type = self.m.MAV_TYPE_GENERIC if mav_type is None else mav_type
        self.command_handler = command_handler
        self.status = status
        self.commands = {v: k for k, v in commands().items()}
        self.pending_commands: collections.deque[tuple[str, list[float]]] = collections.deque()
        self.rings: dict[str, TelemetryRing] = {}
        self._tx_seq: dict[str, int] = {}
        self.last_gcs_heartbeat: float | None = None
        self.ignored_foreign = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._packer = TelemetryPacker()
        self._last_telemetry = time.monotonic()
        self.event_queue: collections.deque[NodeEvent] = collections.deque()

    # --- real-time side (cheap, no I/O) ---
    def ring(self, name: str, ncols: int) -> TelemetryRing:
        if name not in stream.STREAM_IDS:
            raise ValueError(f"telemetry stream: expected one of {sorted(stream.STREAM_IDS)}, got {name!r}")
        self.rings[name] = TelemetryRing(ncols)
        self._tx_seq[name] = 0
        return self.rings[name]

    def event(self, ev: NodeEvent) -> None:
        self.event_queue.append(ev)

    def events(self, pending: list[NodeEvent]) -> None:
        """Queue a node's new events and empty its list (the loop's housekeeping; usually none)."""
        if pending:
            self.event_queue.extend(pending)
            pending.clear()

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
        self._heartbeat()  # the last word: what the node is as it leaves
        self.conn.close()

    def _serve(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self._heartbeat()
                next_hb = now + HEARTBEAT_PERIOD_S
            self.poll(0.02)
            if self._flush_due(time.monotonic()):
                self.flush()

    def _flush_due(self, now: float) -> bool:
        """Events wait for nobody; rows are the loop's to send (`send_telemetry`) unless they pile
        up or sit too long (a slow loop, one that never calls it): each time this thread packs
        rows it takes the GIL from the loop, and on this VM each hand-over costs a wake-up."""
        if self.event_queue:
            return True
        waiting = [r.written - r.read for r in self.rings.values()]
        return any(n >= LINK_FLUSH_ROWS for n in waiting) or (
            any(waiting) and now - self._last_telemetry >= LINK_FLUSH_S)

    def heartbeat_fields(self) -> tuple[int, int, int]:
        return heartbeat_fields(self.status() if self.status is not None else Safety())

    def _heartbeat(self) -> None:
        base, custom, state = self.heartbeat_fields()
        with self._lock:
            self.conn.mav.heartbeat_send(self.mav_type, self.m.MAV_AUTOPILOT_GENERIC, base, custom, state)

    def flush(self) -> None:
        """Send queued events (each as EHA_EVENT, then its STATUSTEXT) and telemetry batches,
        several MAVLink messages to a UDP datagram (see `Datagrams`)."""
        with self._lock, Datagrams(self.conn.mav):
            while self.event_queue:
                ev = self.event_queue.popleft()
                text = ev.text.encode()[:MAX_STATUSTEXT]
                self.conn.mav.eha_event_send(ev.wire_sample(), ev.code, ev.values(), text)
                self.conn.mav.statustext_send(ev.severity, text)
            self._send_rings()

    def send_telemetry(self) -> bool:
        """The real-time loop's own flush, called where it would wait anyway (after its frame went
        out): the link thread then finds nothing to pack and does not take the GIL from the loop
        in the middle of a step. False, and nothing sent, when the link thread holds the link."""
        if not self._lock.acquire(blocking=False):
            return False
        try:
            with Datagrams(self.conn.mav):
                self._send_rings()
        finally:
            self._lock.release()
        return True

    def _send_rings(self) -> None:
        self._last_telemetry = time.monotonic()
        fast = self._packer.supported(self.conn.mav)
        for name, ring in self.rings.items():
            sid = stream.STREAM_IDS[name]
            if fast:  # every waiting row in one go (protocols/runtime/mavlink/fastpack.py)
                rows = ring.take()
                if rows is not None:
                    messages, self._tx_seq[name] = self._packer.pack(self.conn.mav, sid, self._tx_seq[name], rows)
                    for buf in messages:
                        self.conn.mav.file.write(buf)
                continue
            for sample, n, values in stream.batches(ring):
                seq = self._tx_seq[name]
                self._tx_seq[name] = (seq + 1) & 0xFFFF
                self.conn.mav.eha_telemetry_send(sample, seq, sid, n, ring.ncols - 1, values)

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
                self._param_set(msg)
            elif mtype == "COMMAND_LONG":
                self._command(msg)

    def _param_set(self, msg: Any) -> None:
        name = msg.param_id
        if name not in self.params.params:
            self.event(NodeEvent(EventCode.PARAM_REFUSED, f"PARAM_SET refused: unknown {name!r}"[:MAX_STATUSTEXT],
                                 fields={"value": float(msg.param_value)}))
            return
        value = param_codec.decode(float(msg.param_value), self.params.type_of(name))
        error = self.params.set(name, value)
        if error is not None:
            self.event(NodeEvent(EventCode.PARAM_REFUSED, f"PARAM_SET refused: {error}"[:MAX_STATUSTEXT],
                                 fields={"value": value}))
        self._param_value(name)  # the current value, accepted or not

    def _name_at(self, index: int) -> str:
        names = self.params.names()
        return names[index] if 0 <= index < len(names) else ""

    def _param_value(self, name: str, index: int | None = None) -> None:
        names = self.params.names()
        idx = names.index(name) if index is None else index
        kind = self.params.type_of(name)
        self.conn.mav.param_value_send(name.encode(), param_codec.encode(self.params.get(name), kind), kind,
                                       len(names), idx)

    def _command(self, msg: Any) -> None:
        if msg.command in (self.m.MAV_CMD_REQUEST_MESSAGE, self.m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            self._capabilities(msg)
            return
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
                self.event(NodeEvent(EventCode.COMMAND_DONE if ok else EventCode.COMMAND_REFUSED, why[:MAX_STATUSTEXT],
                                     fields={"command": msg.command}))
        self._ack(msg, result)

    def _ack(self, msg: Any, result: int) -> None:
        self.conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _capabilities(self, msg: Any) -> None:
        """AUTOPILOT_VERSION on request: says INT32 parameters are C-cast and the link is MAVLink 2."""
        m = self.m
        wanted = msg.command == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES or int(msg.param1) == m.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        self._ack(msg, m.MAV_RESULT_ACCEPTED if wanted else m.MAV_RESULT_UNSUPPORTED)
        if wanted:
            caps = m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            self.conn.mav.autopilot_version_send(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
