"""Scheduled events: what a plan asks to happen at a given sample, loaded before the start.

Lockstep stays deterministic only if nothing arrives live: the plant and the controller get
their whole schedule at start (as JSON on their command line) and apply each event when their
sample counter reaches it. The loop's check is one integer compare per period.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from protocols.errors import ProtocolError

PLANT_FAULTS = {
    "lvdt_stuck": "LVDT output frozen at its last reading",
    "lvdt_offset": "LVDT offset step, value in m",
    "lvdt_drift": "LVDT drift, value in m/s from the event on",
    "lvdt_noise": "extra LVDT noise, value = standard deviation in m",
    "lvdt_fail": "LVDT reports SensorOK = 0",
    "pressure_fail": "pressure frames stop",
    "speed_limit": "motor speed limited to value rad/s",
    "dead_zone": "motor ignores commands below value rad/s",
    "stall": "motor stalls (speed 0)",
    "force": "external force step, value in N",
}
CONTROLLER_FAULTS = {
    "silence": "controller stops sending commands",
}
BUS_FAULTS = {
    "drop": "drop frames: value = probability (1 = all), burst = frames dropped per hit",
    "delay": "delay frames by value s, plus uniform jitter_s",
    "duplicate": "send frames twice: value = probability",
    "reorder": "swap each frame with the next one of its ID: value = probability",
    "corrupt": "flip `burst` random payload bits (default 1) after the CRC: value = probability",
    "freeze": "repeat the last payload with a fresh alive counter and CRC",
    "freeze_stale": "repeat the last frame as it was (stale counter)",
    "silence": "stop forwarding",
    "flood": "a babbling node: value = frames per second at frame_id, on the side `direction` leads to",
    "fuzz": "random frames (half the DBC's IDs, half any; 5% extended; lengths 0-8; random bytes) at value/s",
}
DIRECTIONS = ("to_controller", "to_plant", "both")
ACTIONS = ("fault", "clear", "set_param", "kill")  # kill: the bench SIGKILLs the target process at that sample
TARGETS = ("plant", "controller", "bus")


class ScheduleError(ProtocolError):
    pass


@dataclass(frozen=True)
class Event:
    sample: int
    target: str  # "plant" or "controller"
    action: str  # fault | clear | set_param | kill
    name: str = ""  # fault or parameter name
    value: float = 0.0
    duration_samples: int = 0  # > 0: a fault clears itself after this many samples
    frame: str = ""  # bus faults: DBC frame name, or "" for every frame
    direction: str = "both"  # bus faults: to_controller (plant -> controller), to_plant, both
    jitter_s: float = 0.0  # bus delay: uniform extra delay
    burst: int = 1  # bus drop: frames per hit; corrupt: bits flipped
    frame_id: int = 0  # bus flood: the babbling node's ID

    def tag(self) -> str:
        """Short form for a STATUSTEXT (50 characters): `ev SAMPLE TARGET ACTION NAME`."""
        return f"ev {self.sample} {self.target} {self.action} {self.name}".strip()[:50]

    def matches(self, frame: str, direction: str) -> bool:
        """A bus fault's reach: this frame name going this way."""
        return (not self.frame or self.frame == frame) and self.direction in ("both", direction)

    def describe(self) -> str:
        what = f"{self.action} {self.name}".strip()
        tail = f" = {self.value:g}" if self.action in ("fault", "set_param") and self.name not in ("stall",) else ""
        dur = f" for {self.duration_samples} samples" if self.duration_samples else ""
        return f"{self.target}: {what}{tail}{dur} at sample {self.sample}"


def validate(ev: Event, where: str = "events") -> Event:
    if ev.target not in TARGETS:
        raise ScheduleError(f"{where}.target: expected one of {list(TARGETS)}, got {ev.target!r}")
    if ev.action not in ACTIONS:
        raise ScheduleError(f"{where}.action: expected one of {list(ACTIONS)}, got {ev.action!r}")
    if ev.sample < 0:
        raise ScheduleError(f"{where}.at_s: expected >= 0, got sample {ev.sample}")
    known = {"plant": PLANT_FAULTS, "controller": CONTROLLER_FAULTS, "bus": BUS_FAULTS}[ev.target]
    if ev.action in ("fault", "clear") and ev.name not in known:
        raise ScheduleError(f"{where}.name: expected a {ev.target} fault, one of {sorted(known)}, got {ev.name!r}")
    if ev.action == "set_param" and (ev.target != "controller" or not ev.name):
        raise ScheduleError(f"{where}: set_param expected target 'controller' and a parameter name, got "
                            f"target {ev.target!r}, name {ev.name!r}")
    if ev.target == "bus":
        if ev.action not in ("fault", "clear"):
            raise ScheduleError(f"{where}.action: expected 'fault' or 'clear' for the bus, got {ev.action!r}")
        if ev.direction not in DIRECTIONS:
            raise ScheduleError(f"{where}.direction: expected one of {list(DIRECTIONS)}, got {ev.direction!r}")
        if ev.name in ("drop", "duplicate", "reorder", "corrupt") and not 0 < ev.value <= 1:
            raise ScheduleError(f"{where}.value: expected a probability in (0, 1] for {ev.name}, got {ev.value}")
        if ev.name == "fuzz" and ev.value <= 0:
            raise ScheduleError(f"{where}.value: expected fuzz frames per second > 0, got {ev.value}")
        if ev.name == "flood" and (ev.value <= 0 or not 0 <= ev.frame_id <= 0x7FF):
            raise ScheduleError(f"{where}: flood expected value > 0 frames/s and frame_id 0..0x7FF, got "
                                f"{ev.value}, {ev.frame_id}")
        if ev.name == "delay" and not 0 < ev.value <= 1.0:
            raise ScheduleError(f"{where}.value: expected a delay in (0, 1] s, got {ev.value}")
    return ev


class Schedule:
    """Events of one target in sample order; `due(k)` pops those whose time has come."""

    def __init__(self, events: list[Event]) -> None:
        expanded = []
        for ev in events:
            expanded.append(ev)
            if ev.action == "fault" and ev.duration_samples > 0:
                expanded.append(Event(ev.sample + ev.duration_samples, ev.target, "clear", ev.name,
                                      frame=ev.frame, direction=ev.direction))
        self.events = sorted(expanded, key=lambda e: e.sample)
        self._i = 0
        self.next_sample = self.events[0].sample if self.events else -1

    def due(self, k: int) -> list[Event]:
        out = []
        while self._i < len(self.events) and self.events[self._i].sample <= k:
            out.append(self.events[self._i])
            self._i += 1
        self.next_sample = self.events[self._i].sample if self._i < len(self.events) else -1
        return out

    @staticmethod
    def from_json(text: str, target: str) -> Schedule:
        try:
            data: list[dict[str, Any]] = json.loads(text) if text else []
        except json.JSONDecodeError as exc:
            raise ScheduleError(f"--events: expected a JSON list of events, got {text[:60]!r} ({exc})") from None
        if not isinstance(data, list):
            raise ScheduleError(f"--events: expected a JSON list, got {type(data).__name__}")
        events = []
        for i, d in enumerate(data):
            try:
                ev = validate(Event(**d), f"events[{i}]")
            except TypeError as exc:
                raise ScheduleError(f"events[{i}]: {exc}") from None
            if ev.target == target:
                events.append(ev)
        return Schedule(events)
