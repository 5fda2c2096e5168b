"""The run record: everything a run produced, frozen; every output file is a function of it."""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.core.events import RunEvent
from bench.core.outcomes import ExitCode, RunOutcome, exit_code
from bench.rundata.run import RunData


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
    # the run's data the verdict read, for the recording and the report (None: judging failed before it was built)
    data: RunData | None = field(default=None, repr=False, compare=False)

    @property
    def verdict(self) -> str:
        """The run's outcome as text (PASS, MARGINAL, FAIL, INVALID), as summary.json has it."""
        return self.outcome.value

    @property
    def exit_code(self) -> ExitCode:
        return exit_code(self.outcome)


EXTERNAL_KEEP = {"plant": ("io_hz",), "controller": ()}  # what the plan says of a device that still binds it


def recorded_plan(plan: dict[str, Any]) -> dict[str, Any]:
    """The plan as a run's record keeps it: an external side's section and resolved model are a
    configuration the bench never ran (the device runs its own law or physics), so they are left
    out; what the bench knows of the device is what the bus showed (summary.json metrics
    `<side>_frames_sent`, the device checks, `device_receiver_counts`)."""
    side = plan.get("external")
    if side not in EXTERNAL_KEEP:
        return plan
    out = dict(plan)
    section = plan.get(side) or {}
    out[side] = {**{k: section[k] for k in EXTERNAL_KEEP[side] if k in section},
                 "external": f"a device on the bus; the bench ran no {side} of its own: what the device sent is "
                             f"in summary.json metrics ({side}_frames_sent and the {side}_* device checks)"}
    out["resolved"] = {k: v for k, v in (plan.get("resolved") or {}).items()
                       if k != ("controller_config" if side == "controller" else "plant_params")}
    return out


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
