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
BENCH_ACTIONS = {
    "kill": "the bench SIGKILLs the target process at that sample",
}
ACTIONS = ("fault", "clear", "set_param", "kill")
TARGETS = ("plant", "controller")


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

    def tag(self) -> str:
        """Short form for a STATUSTEXT (50 characters): `ev SAMPLE TARGET ACTION NAME`."""
        return f"ev {self.sample} {self.target} {self.action} {self.name}".strip()[:50]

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
    known = PLANT_FAULTS if ev.target == "plant" else CONTROLLER_FAULTS
    if ev.action in ("fault", "clear") and ev.name not in known:
        raise ScheduleError(f"{where}.name: expected a {ev.target} fault, one of {sorted(known)}, got {ev.name!r}")
    if ev.action == "set_param" and (ev.target != "controller" or not ev.name):
        raise ScheduleError(f"{where}: set_param expected target 'controller' and a parameter name, got "
                            f"target {ev.target!r}, name {ev.name!r}")
    return ev


class Schedule:
    """Events of one target in sample order; `due(k)` pops those whose time has come."""

    def __init__(self, events: list[Event]) -> None:
        expanded = []
        for ev in events:
            expanded.append(ev)
            if ev.action == "fault" and ev.duration_samples > 0:
                expanded.append(Event(ev.sample + ev.duration_samples, ev.target, "clear", ev.name))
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
