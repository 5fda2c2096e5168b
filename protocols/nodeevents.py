"""What a node reports as it happens, as data: one code table for the node, the wire and the bench.

A node appends `NodeEvent`s (never prose); its MAVLink component sends each as EHA_EVENT (the
code, the sample, up to four float fields, a short text) and as a STATUSTEXT with the text for
people and plain MAVLink tools. `EventCode` mirrors the enum EHA_EVENT_CODE in
protocols/dialect/eha.xml entry by entry (a test checks it); each code's field names and level
are here, defined once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

from protocols.schedule import ACTIONS, TARGETS

NO_SAMPLE = 2**64 - 1  # EHA_EVENT.sample when the event has none
N_VALUES = 4  # EHA_EVENT.values
MAX_TEXT = 50  # EHA_EVENT.text, as STATUSTEXT


class EventCode(IntEnum):
    EVENT_APPLIED = 0
    EVENT_REFUSED = 1
    WATCHDOG_TRIPPED = 2
    WATCHDOG_RECOVERED = 3
    LVDT_TIMEOUT = 4
    DISARMED = 5
    STALL = 6
    STOPPED = 7
    PARAM_REFUSED = 8
    COMMAND_DONE = 9
    COMMAND_REFUSED = 10


@dataclass(frozen=True)
class CodeSpec:
    """A code's meaning: its float fields in wire order, its level (Rerun's TextLog words), why."""

    fields: tuple[str, ...]
    level: str
    description: str


SPECS: dict[EventCode, CodeSpec] = {
    EventCode.EVENT_APPLIED: CodeSpec(("target", "action", "value"), "WARN",
                                      "a scheduled event took effect at its sample; text: ev SAMPLE TARGET ACTION NAME"),
    EventCode.EVENT_REFUSED: CodeSpec(("target", "action", "value"), "ERROR",
                                      "a scheduled event the node could not apply; text: why"),
    EventCode.WATCHDOG_TRIPPED: CodeSpec(("silent_s",), "WARN",
                                         "the plant's watchdog zeroed the motor: no valid command for silent_s"),
    EventCode.WATCHDOG_RECOVERED: CodeSpec((), "INFO", "valid commands again: the watchdog released the motor"),
    EventCode.LVDT_TIMEOUT: CodeSpec(("timeout_s",), "WARN", "the controller saw no LVDT frame within timeout_s"),
    EventCode.DISARMED: CodeSpec(("reason",), "WARN", "the controller disarmed; reason: its ControllerStatus Reason"),
    EventCode.STALL: CodeSpec(("swallowed",), "WARN", "a bench fault: the plant's loop stalled, periods swallowed"),
    EventCode.STOPPED: CodeSpec((), "INFO", "the node's loop ended; text: why"),
    EventCode.PARAM_REFUSED: CodeSpec(("value",), "WARN", "a PARAM_SET refused; text: why"),
    EventCode.COMMAND_DONE: CodeSpec(("command",), "INFO", "a COMMAND_LONG accepted (command: MAV_CMD)"),
    EventCode.COMMAND_REFUSED: CodeSpec(("command",), "WARN", "a COMMAND_LONG denied (command: MAV_CMD); text: why"),
}  # fmt: skip

SEVERITY = {"ERROR": 3, "WARN": 4, "INFO": 6}  # MAV_SEVERITY of the STATUSTEXT beside each event


def level_of(severity: int) -> str:
    """A plain STATUSTEXT's MAV_SEVERITY (0 emergency .. 7 debug) in the same words."""
    return "ERROR" if severity <= SEVERITY["ERROR"] else "WARN" if severity <= SEVERITY["WARN"] else "INFO"

# fields that carry an index into a list of names (decoded back to the name by `named_fields`)
ENUMERATED = {"target": TARGETS, "action": ACTIONS}


@dataclass(frozen=True)
class NodeEvent:
    """One thing a node reports: a code, the sample it happened at (None: no sample), its fields."""

    code: EventCode
    text: str
    sample: int | None = None
    fields: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        allowed = SPECS[self.code].fields
        if not set(self.fields) <= set(allowed):
            raise ValueError(f"event {self.code.name}: expected fields from {list(allowed)}, got {sorted(self.fields)}")

    @property
    def name(self) -> str:
        """The code as the bench's records name it: `event_applied`, `watchdog_tripped`."""
        return self.code.name.lower()

    @property
    def level(self) -> str:
        return SPECS[self.code].level

    @property
    def severity(self) -> int:
        return SEVERITY[self.level]

    def values(self) -> list[float]:
        """The fields in the code's wire order, padded to EHA_EVENT.values (absent: NaN)."""
        names = SPECS[self.code].fields
        return [float(self.fields.get(n, float("nan"))) for n in names] + [0.0] * (N_VALUES - len(names))

    def wire_sample(self) -> int:
        return NO_SAMPLE if self.sample is None else self.sample

    @staticmethod
    def decode(code: int, sample: int, values: list[float], text: str) -> NodeEvent:
        """An EHA_EVENT's fields back into an event; raises ValueError on a code not in the table."""
        c = EventCode(code)
        names = SPECS[c].fields
        fields = {n: float(v) for n, v in zip(names, values) if v == v}  # NaN: the field was absent
        return NodeEvent(c, text, None if sample == NO_SAMPLE else int(sample), fields)

    def named_fields(self) -> dict[str, Any]:
        """The fields for a record: indices into the schedule's lists become their names."""
        out: dict[str, Any] = {}
        for k, v in self.fields.items():
            names = ENUMERATED.get(k)
            out[k] = names[int(v)] if names is not None and 0 <= int(v) < len(names) else v
        return out


def scheduled(code: EventCode, ev: Any, text: str) -> NodeEvent:
    """An event about a scheduled event `ev` (protocols.schedule.ScheduledEvent): its target, action, value."""
    return NodeEvent(code, text[:MAX_TEXT], ev.sample,
                     {"target": TARGETS.index(ev.target), "action": ACTIONS.index(ev.action), "value": ev.value})
