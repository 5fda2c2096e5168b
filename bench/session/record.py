"""The run record: everything a run produced, frozen; every output file is a function of it."""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.events import RunEvent
from bench.outcomes import ExitCode, RunOutcome, exit_code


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
