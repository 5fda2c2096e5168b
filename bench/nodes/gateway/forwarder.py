"""The bench's CAN fault-insertion unit: two buses joined, scheduled faults applied per frame.

The plant sits on one bus, the controller on the other; the gateway forwards each node's own
frames to the other side and nothing else, so on udp_multicast (where every socket gets its
own frames back) a frame never returns to the bus it came from. Faults are keyed to the
plant's sample counter, read from the LVDT frames passing through, and applied per frame type
and direction with a seeded generator: the same plan and seed give the same faults.
"""

from __future__ import annotations

import collections
import heapq
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from protocols import faults
from protocols.codec import SAMPLE_MAX_GAP, Codec
from protocols.e2e import ACCEPTED, SampleClock, SequenceChecker, frame_crc
from protocols.runtime.realtime import StopFlag, set_gil_switch_interval, write_json_atomic
from protocols.schedule import Schedule, ScheduledEvent

TO_CONTROLLER, TO_PLANT = "to_controller", "to_plant"


class DirectionStats:
    """One direction's counters: frames forwarded, send errors, and one per counter the registered
    bus faults declare (protocols/faults.py `BusFault.counter`)."""

    def __init__(self) -> None:
        self.counts = dict.fromkeys(("forwarded", *faults.bus_counters(), "send_errors"), 0)

    def add(self, counter: str, n: int = 1) -> None:
        self.counts[counter] += n

    def __getitem__(self, counter: str) -> int:
        return self.counts[counter]

    def as_dict(self) -> dict[str, int]:
        return dict(self.counts)


def _byte_span(signal: Any) -> slice:
    """The bytes of a byte-aligned little-endian signal: read without decoding the whole frame."""
    if signal.byte_order != "little_endian" or signal.start % 8 or signal.length % 8:
        raise ValueError(f"{signal.name}: expected a byte-aligned little-endian signal in the DBC")
    return slice(signal.start // 8, (signal.start + signal.length) // 8)


@dataclass
class _Side:
    """One direction of forwarding: where frames come from, where they go, its own state."""

    name: str
    src: can.BusABC
    dst: can.BusABC
    ids: frozenset[int]  # the frames this side forwards: those its source node sends
    rng: np.random.Generator
    refresh: Callable[[can.Message, int], can.Message]  # Gateway.refresh
    stats: DirectionStats = field(default_factory=DirectionStats)
    delayed: list[tuple[float, int, can.Message]] = field(default_factory=list)  # heap
    last_sent: dict[int, can.Message] = field(default_factory=dict)  # last forwarded frame per ID
    states: dict[str, dict[Any, Any]] = field(default_factory=dict)  # each fault's own, by name
    seq: int = 0

    # --- protocols.faults.Link ---
    def count(self, counter: str, n: int = 1) -> None:
        self.stats.add(counter, n)

    def state(self, fault: str) -> dict[Any, Any]:
        return self.states.setdefault(fault, {})

    def last(self, frame_id: int) -> can.Message | None:
        return self.last_sent.get(frame_id)


class Gateway:
    def __init__(self, plant_bus: can.BusABC, controller_bus: can.BusABC, schedule: Schedule, seed: int = 0,
                 echoes: bool = False, first_sample: int = 0, stop: StopFlag | None = None) -> None:
        """echoes: the transport hands every socket its own frames back (udp_multicast); then the
        junk this gateway injects must not be taken for a node's frame when it comes back."""
        self.codec = Codec()
        self.schedule = schedule
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self._dbc_ids = np.array(sorted(self.codec.by_id))
        self.lock = threading.Lock()
        self.active: list[ScheduledEvent] = []
        self.applied: list[str] = []
        self.sample = -1
        lvdt = self.codec.spec("EHA_LVDT")
        self._lvdt = lvdt.frame_id
        self._lvdt_length = lvdt.length
        self._sample_bytes = _byte_span(lvdt.message.get_signal_by_name("Sample"))  # from the DBC, not hard-coded
        self._clock = SampleClock(origin=first_sample)
        self._sample_check = SequenceChecker(modulus=65536, max_gap=SAMPLE_MAX_GAP)  # the clock must not jump
        self.echoes = echoes
        self._injected: dict[int, collections.Counter] = {id(plant_bus): collections.Counter(),
                                                           id(controller_bus): collections.Counter()}
        self.sides = {
            TO_CONTROLLER: _Side(TO_CONTROLLER, plant_bus, controller_bus, self.codec.ids_sent_by("Plant"), self.rng,
                                 self.refresh),
            TO_PLANT: _Side(TO_PLANT, controller_bus, plant_bus, self.codec.ids_sent_by("Controller"), self.rng,
                            self.refresh),
        }
        self.stop = stop if stop is not None else StopFlag()
        self._threads = [threading.Thread(target=self._serve, args=(s,), name=f"gw-{s.name}", daemon=True)
                         for s in self.sides.values()]
        self._threads.append(threading.Thread(target=self._flood, name="gw-flood", daemon=True))

    # --- schedule ---
    def _on_sample(self, raw: int) -> None:
        k = self._clock.update(raw)
        with self.lock:
            self.sample = k
            n = k - self._clock.origin  # events are keyed to the run's own samples
            if 0 <= self.schedule.next_sample <= n:
                for ev in self.schedule.due(n):
                    if ev.action == "fault":
                        self.active.append(ev)
                    else:
                        self.active = [a for a in self.active if not (a.name == ev.name and a.frame == ev.frame
                                                                       and a.direction == ev.direction)]
                    self.applied.append(ev.tag())

    def _faults(self, frame: str, direction: str) -> list[ScheduledEvent]:
        with self.lock:
            return [a for a in self.active if not faults.lookup("bus", a.name).junk and a.matches(frame, direction)]

    # --- forwarding ---
    def _send(self, side: _Side, msg: can.Message, forwarded: bool = True) -> bool:
        try:
            side.dst.send(msg)
        except (can.CanError, OSError):
            side.stats.add("send_errors")
            return False
        if forwarded:
            side.stats.add("forwarded")
        return True

    def _release_due(self, side: _Side, now: float) -> None:
        while side.delayed and side.delayed[0][0] <= now:
            _, _, msg = heapq.heappop(side.delayed)
            self._send(side, msg)

    @staticmethod
    def frame(fid: int, data: bytes | bytearray) -> can.Message:
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False)

    def refresh(self, msg: can.Message, counter: int) -> can.Message:
        """The frame again with this alive counter and a CRC to match (a fresh-looking copy)."""
        data = bytearray(msg.data)
        data[1] = (data[1] & 0xF0) | (counter & 0x0F)
        data[0] = frame_crc(msg.arbitration_id, data)
        return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)

    def _handle(self, side: _Side, msg: can.Message) -> None:
        fid = msg.arbitration_id
        spec = self.codec.by_id.get(fid)
        name = spec.name if spec else ""
        if (fid == self._lvdt and side.name == TO_CONTROLLER and len(msg.data) == self._lvdt_length
                and frame_crc(fid, msg.data) == msg.data[0]):
            raw = int.from_bytes(msg.data[self._sample_bytes], "little")
            if self._sample_check.check(raw) in ACCEPTED:
                self._on_sample(raw)
        out = [can.Message(arbitration_id=fid, data=bytes(msg.data), is_extended_id=False)]
        delay = 0.0
        active = self._faults(name, side.name)
        for f in active:
            if not out:
                break
            out, extra = faults.lookup("bus", f.name).forward(side, f, out, msg)
            delay = max(delay, extra)
        if not any(faults.lookup("bus", f.name).holds_last for f in active):
            side.last_sent[fid] = msg
        if delay > 0:
            t = time.monotonic() + delay
            for m in out:
                side.seq += 1
                heapq.heappush(side.delayed, (t, side.seq, m))
                side.stats.add(faults.Delay.counter)
            return
        for m in out:
            self._send(side, m)

    def _serve(self, side: _Side) -> None:
        set_gil_switch_interval()
        while not self.stop:
            now = time.monotonic()
            self._release_due(side, now)
            wait = 0.05 if not side.delayed else max(0.0, min(0.05, side.delayed[0][0] - now))
            try:
                msg = side.src.recv(wait)
            except (can.CanError, OSError):
                continue
            if msg is None:
                continue
            if self.echoes:
                seen = self._injected[id(side.src)]
                key = (msg.arbitration_id, bytes(msg.data))
                if seen.get(key):
                    seen[key] -= 1  # our own junk, handed back by the transport
                    continue
            if msg.is_extended_id or msg.is_error_frame or msg.arbitration_id not in side.ids:
                continue  # the other side's frames coming back, not a frame this node sends, or an error frame
                # (a bus's own state: CAN_ERR_RESTARTED's class bits read as ID 0x100, a motor command)
            self._handle(side, msg)

    def _junk(self, f: ScheduledEvent, rng: np.random.Generator) -> can.Message:
        return faults.lookup("bus", f.name).junk_frame(f, rng, self._dbc_ids)

    def _flood(self) -> None:
        """The babbling node and the fuzzer: junk frames at the set rate while such a fault is active.

        Its own generator, so the forwarding faults' random sequence does not depend on its timing."""
        rng = np.random.default_rng(self.seed + 1)
        next_t = time.monotonic()
        while not self.stop:
            with self.lock:
                junk = [a for a in self.active if faults.lookup("bus", a.name).junk]
            if not junk:
                time.sleep(0.01)
                next_t = time.monotonic()
                continue
            for f in junk:
                for d in (TO_CONTROLLER, TO_PLANT):
                    if f.direction in ("both", d):
                        side = self.sides[d]
                        junk_msg = self._junk(f, rng)
                        if self.echoes:
                            self._injected[id(side.dst)][(junk_msg.arbitration_id, bytes(junk_msg.data))] += 1
                        if not self._send(side, junk_msg, forwarded=False):
                            continue
                        side.stats.add(faults.lookup("bus", f.name).counter)
            next_t += 1.0 / max(f.value for f in junk)
            time.sleep(max(0.0, next_t - time.monotonic()))

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def join(self) -> None:
        for t in self._threads:
            t.join(timeout=2.0)

    def serve(self, report: Path | None = None, parent: int | None = None) -> None:
        """Run until stopped (or, given `parent`, until that process is gone: the gateway never
        outlives its supervisor, even a SIGKILLed one); then write the report."""
        self.start()
        while not self.stop:
            time.sleep(0.05)
            if parent is not None and os.getppid() != parent:
                self.stop.set("supervisor gone")
        self.join()
        if report is not None:
            write_json_atomic(report, self.report())

    def report(self) -> dict[str, object]:
        return {"sides": {n: s.stats.as_dict() for n, s in self.sides.items()}, "applied": list(self.applied),
                "last_sample": self.sample, "exit_reason": self.stop.reason}
