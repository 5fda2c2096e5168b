"""Scheduled events: what a plan asks to happen at a given sample, loaded before the start.

Lockstep stays deterministic only if nothing arrives live: the plant and the controller get
their whole schedule at start (as JSON on their command line) and apply each event when their
sample counter reaches it. The loop's check is one integer compare per period.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from protocols import faults

DIRECTIONS = ("to_controller", "to_plant", "both")
ACTIONS = ("fault", "clear", "set_param", "kill")  # kill: the bench SIGKILLs the target process at that sample
TARGETS = ("plant", "controller", "bus")


ScheduleError = faults.FaultError  # one error for a bad schedule, whether its frame or its fault


@dataclass(frozen=True)
class ScheduledEvent:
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


def validate(ev: ScheduledEvent, where: str = "events") -> ScheduledEvent:
    if ev.target not in TARGETS:
        raise ScheduleError(f"{where}.target: expected one of {list(TARGETS)}, got {ev.target!r}")
    if ev.action not in ACTIONS:
        raise ScheduleError(f"{where}.action: expected one of {list(ACTIONS)}, got {ev.action!r}")
    if ev.sample < 0:
        raise ScheduleError(f"{where}.at_s: expected >= 0, got sample {ev.sample}")
    if ev.action == "set_param" and (ev.target != "controller" or not ev.name):
        raise ScheduleError(f"{where}: set_param expected target 'controller' and a parameter name, got "
                            f"target {ev.target!r}, name {ev.name!r}")
    if ev.target == "bus":
        if ev.action not in ("fault", "clear"):
            raise ScheduleError(f"{where}.action: expected 'fault' or 'clear' for the bus, got {ev.action!r}")
        if ev.direction not in DIRECTIONS:
            raise ScheduleError(f"{where}.direction: expected one of {list(DIRECTIONS)}, got {ev.direction!r}")
    if ev.action in ("fault", "clear"):
        fault = faults.lookup(ev.target, ev.name, where)
        if ev.action == "fault":
            fault.validate(ev, where)
    return ev


class Schedule:
    """Events of one target in sample order; `due(k)` pops those whose time has come."""

    def __init__(self, events: list[ScheduledEvent]) -> None:
        expanded = []
        for ev in events:
            expanded.append(ev)
            if ev.action == "fault" and ev.duration_samples > 0:
                expanded.append(ScheduledEvent(ev.sample + ev.duration_samples, ev.target, "clear", ev.name,
                                      frame=ev.frame, direction=ev.direction))
        self.events = sorted(expanded, key=lambda e: e.sample)
        self._i = 0
        self.next_sample = self.events[0].sample if self.events else -1

    def due(self, k: int) -> list[ScheduledEvent]:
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
                ev = validate(ScheduledEvent(**d), f"events[{i}]")
            except TypeError as exc:
                raise ScheduleError(f"events[{i}]: {exc}") from None
            if ev.target == target:
                events.append(ev)
        return Schedule(events)
