"""Events of a run as data: when, who, a stable code, the sample, the fields; text is for people.

Nodes speak MAVLink STATUSTEXT, which carries text only; `RunEvent.from_statustext` reads it
once, at that edge, so nothing downstream parses prose.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

_AT_SAMPLE = re.compile(r"at sample (\d+)")


@dataclass(frozen=True)
class RunEvent:
    """One thing that happened, as data: when, who, what (a stable code) and its fields.

    `sample` is the sample it happened at when the source said so; `text` is for people."""

    t: float  # wall clock (time.time())
    source: str  # bench, plant, controller, gateway
    code: str  # e.g. "started", "statustext", "planned_kill", "sigkill"
    text: str
    sample: int | None = None
    fields: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def from_statustext(t: float, source: str, text: str) -> RunEvent:
        """A node's STATUSTEXT (the MAVLink plane carries text only), parsed once, here, at the edge:
        a schedule confirmation `ev SAMPLE TARGET ACTION NAME` or a text naming `at sample N`."""
        parts = text.split()
        if len(parts) >= 4 and parts[0] == "ev" and parts[1].isdigit():
            return RunEvent(t, source, "event_applied", text, int(parts[1]),
                            {"target": parts[2], "action": parts[3], "name": " ".join(parts[4:])})
        at = _AT_SAMPLE.search(text)
        return RunEvent(t, source, "statustext", text, int(at.group(1)) if at else None)

    def as_dict(self) -> dict[str, Any]:
        return {"t": self.t, "source": self.source, "code": self.code, "sample": self.sample, "text": self.text,
                "fields": dict(self.fields)}
