"""Events of a run as data: when, who, a stable code, the sample, the fields; text is for people.

A node's events arrive as EHA_EVENT (protocols/nodeevents.py: the code table, its fields and
levels) and become RunEvents by `from_node_event`; nothing downstream reads their text. A device
that speaks plain MAVLink only (STATUSTEXT) and the gateway's tags are read once, at that edge,
by `from_statustext`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

from protocols.nodeevents import NodeEvent

_AT_SAMPLE = re.compile(r"at sample (\d+)")
# the bench's own codes that warn (every other one is INFO); a node's codes carry their level
BENCH_WARNINGS = frozenset({"bench_fault", "bench_fault_window", "bench_fault_windows_more", "planned_kill", "sigkill",
                            "launch_fallback", "can_log_cut", "can_log_unreadable",
                            "telemetry_cut"})


@dataclass(frozen=True)
class RunEvent:
    """One thing that happened, as data: when, who, what (a stable code) and its fields.

    `sample` is the sample it happened at when the source said so; `text` is for people."""

    t: float  # wall clock (time.time())
    source: str  # bench, plant, controller, gateway
    code: str  # e.g. "started", "event_applied", "watchdog_tripped", "statustext", "planned_kill", "sigkill"
    text: str
    sample: int | None = None
    fields: dict[str, Any] = field(default_factory=dict)
    level: str = ""  # INFO, WARN or ERROR (Rerun's TextLog words); "" = by the bench's own code

    @property
    def log_level(self) -> str:
        return self.level or ("WARN" if self.code in BENCH_WARNINGS else "INFO")

    @staticmethod
    def from_node_event(t: float, source: str, ev: NodeEvent) -> RunEvent:
        """A node's EHA_EVENT: its code's name, its sample, its fields (indices decoded), its level."""
        return RunEvent(t, source, ev.name, ev.text, ev.sample, ev.named_fields(), ev.level)

    @staticmethod
    def from_statustext(t: float, source: str, text: str, level: str = "") -> RunEvent:
        """A STATUSTEXT from a device without EHA_EVENT, or a gateway's tag, parsed once, here, at the
        edge: a schedule confirmation `ev SAMPLE TARGET ACTION NAME` or a text naming `at sample N`."""
        parts = text.split()
        if len(parts) >= 4 and parts[0] == "ev" and parts[1].isdigit():
            return RunEvent(t, source, "event_applied", text, int(parts[1]),
                            {"target": parts[2], "action": parts[3], "name": " ".join(parts[4:])}, "WARN")
        at = _AT_SAMPLE.search(text)
        return RunEvent(t, source, "statustext", text, int(at.group(1)) if at else None, level=level)

    def as_dict(self) -> dict[str, Any]:
        return {"t": self.t, "source": self.source, "code": self.code, "sample": self.sample, "text": self.text,
                "fields": dict(self.fields), "level": self.log_level}
