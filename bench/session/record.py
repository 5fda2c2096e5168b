"""The run record: everything a run produced, frozen; every output file is a function of it."""

from __future__ import annotations

import os
import platform
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.outcomes import ExitCode, RunOutcome, exit_code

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


@dataclass(frozen=True)
class RunRecord:
    run_id: str
    run_dir: Path
    plan: dict[str, Any]
    transport: str
    transport_reason: str
    started_utc: str
    wall_s: float
    outcome: RunOutcome
    judgements: tuple[dict[str, Any], ...]
    metrics: dict[str, Any]
    processes: dict[str, Any]
    events: tuple[RunEvent, ...]
    error: str = ""

    @property
    def verdict(self) -> str:
        """The run's outcome as text (PASS, MARGINAL, FAIL, INVALID), as summary.json has it."""
        return self.outcome.value

    @property
    def exit_code(self) -> ExitCode:
        return exit_code(self.outcome)


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("eha-hil-bench", "python-can", "cantools", "pymavlink", "numpy", "numba", "rerun-sdk", "msgspec"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def machine() -> dict[str, Any]:
    return {"host": platform.node(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "loadavg": list(os.getloadavg())}


def atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
