"""The conformance counterpart's bus: it sends as the node the device is not, and keeps every
frame the device sent with its arrival time and what an independent check makes of it.

Each frame is checked on its own here (length, AUTOSAR E2E P01, the alive counter against the
last of its ID, every signal against its DBC range) rather than by a node's Receiver, because a
clause needs the frame even when it is bad: a bad CRC is evidence, not noise.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import can

from protocols.codec import Codec
from protocols.e2e import COUNTER_MODULUS
from protocols.runtime import transport
from protocols.runtime.transport import TransportSpec


@dataclass
class Heard:
    t: float
    name: str
    values: dict[str, float] | None  # None: failed its check (see `fault`)
    fault: str = ""  # "bad_length", "bad_crc" or ""
    counter_jump: int = 1  # alive counter step from the last frame of this ID (1 = as it should)
    out_of_range: tuple[str, ...] = ()  # signals outside their DBC minimum/maximum
    wire_t: float = 0.0  # when the bus received it (the kernel's stamp on SocketCAN and udp_multicast), 0: unknown


@dataclass
class Link:
    """Opened for one side: `me` is the node conform plays (with the Bench), `device` the one on test."""

    spec: TransportSpec
    me: str
    device: str
    allow_lan: bool = False
    heard: list[Heard] = field(default_factory=list)
    sent: int = 0

    def __post_init__(self) -> None:
        self.codec = Codec()
        own = self.codec.ids_sent_by(self.me) | self.codec.ids_sent_by("Bench")
        self.device_ids = self.codec.ids_sent_by(self.device)
        self.bus = transport.open_node_bus(self.spec, own, self.device_ids, self.allow_lan)
        self._alive: dict[int, int] = {}
        self._ranges = {spec.frame_id: [(s.name, s.minimum, s.maximum) for s in spec.message.signals
                                        if not s.name.startswith("E2E_")] for spec in self.codec.frames.values()}
        self.t0 = time.monotonic()

    def send(self, name: str, values: dict[str, Any], corrupt: bool = False) -> can.Message:
        msg = self.codec.encode(name, values)
        if corrupt:
            msg.data[0] ^= 0x5A  # the CRC no longer matches
        self.bus.send(msg)
        self.sent += 1
        return msg

    def poll(self, timeout: float) -> Heard | None:
        """The next frame from the device (checked and kept), or None at the timeout."""
        msg = self.bus.recv(max(0.0, timeout))
        if msg is None:
            return None
        return self._keep(msg)

    def listen(self, seconds: float) -> list[Heard]:
        """Everything the device sends for this long."""
        out, end = [], time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            h = self.poll(left)
            if h is not None:
                out.append(h)
        return out

    def _keep(self, msg: can.Message) -> Heard:
        now = time.monotonic()
        spec = self.codec.by_id[msg.arbitration_id]
        data = bytes(msg.data)
        if len(data) != spec.length:
            h = Heard(now, spec.name, None, "bad_length", wire_t=msg.timestamp)
        elif not spec.p01.valid(data):
            h = Heard(now, spec.name, None, "bad_crc", wire_t=msg.timestamp)
        else:
            values = spec.fast.decode(data)
            alive = data[1] & 0x0F
            last = self._alive.get(spec.frame_id)
            self._alive[spec.frame_id] = alive
            jump = 1 if last is None else (alive - last) % COUNTER_MODULUS
            bad = tuple(n for n, lo, hi in self._ranges[spec.frame_id]
                        if not (lo is None or values[n] >= lo) or not (hi is None or values[n] <= hi))
            h = Heard(now, spec.name, values, "", jump, bad, msg.timestamp)
        self.heard.append(h)
        return h

    def of(self, name: str, since: float = 0.0) -> list[Heard]:
        return [h for h in self.heard if h.name == name and h.t >= since and h.values is not None]

    def e2e_faults(self) -> tuple[int, dict[str, int]]:
        """(frames failing length or P01, per frame name)."""
        by: dict[str, int] = {}
        for h in self.heard:
            if h.fault:
                by[h.name] = by.get(h.name, 0) + 1
        return sum(by.values()), by

    def counter_anomalies(self) -> tuple[int, dict[str, int]]:
        by: dict[str, int] = {}
        for h in self.heard:
            if h.values is not None and h.counter_jump != 1:
                by[h.name] = by.get(h.name, 0) + 1
        return sum(by.values()), by

    def max_gap(self, name: str, since: float = 0.0) -> tuple[float | None, int]:
        """(largest interval between two frames of `name` from `since`, how many there were); None under two."""
        kept = [h for h in self.heard if h.name == name and h.values is not None and h.t >= since]
        # the bus's own stamps where it gives them: a gap of this process's (a stall of the probe, the
        # guest's emulator) is then not taken for the device's
        times = [h.wire_t for h in kept] if kept and all(h.wire_t for h in kept) else [h.t for h in kept]
        if len(times) < 2:
            return None, len(times)
        return max(b - a for a, b in zip(times, times[1:], strict=False)), len(times)

    def close(self) -> None:
        self.bus.shutdown()
