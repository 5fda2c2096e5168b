"""A finished run's data, the one face judging, the report and the recording read.

Built once at the end of a run (bench/session/verdict.py `gather`): the telemetry tables sorted
from the stream, an external side's rebuilt from the bus log, the bench's own stalls and their
windows found in them, and the device checks' scan of the bus log. After that nothing goes
back to the stream or the logs. A run folder opened later (`hil-bench report`) has its tables
only: what was found in them is in summary.json.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.rundata import stream as ts
from bench.rundata.tables import FILES, Tables


@dataclass(frozen=True)
class RunData:
    """`stalls` and `windows` hold bench.judging.stalls' Fault and Window (judging sits above run
    data, so they are not named here); `device` is the device checks' counts over the bus log, None
    with no bus log or when `device_error` says why it could not be read."""

    tables: Tables
    stalls: tuple[Any, ...] = ()
    windows: tuple[Any, ...] = ()  # cut at the last sample both sides recorded
    device: Mapping[str, Any] | None = None
    device_error: str = ""

    @property
    def run_dir(self) -> Path:
        return self.tables.run_dir

    @staticmethod
    def recorded(run_dir: Path) -> bool:
        """The run left tables, or a stream to sort into them."""
        run_dir = Path(run_dir)
        return all((run_dir / f).is_file() for f in FILES.values()) or (run_dir / ts.FILE_NAME).is_file()

    @staticmethod
    def of_run(run_dir: Path) -> RunData:
        """A finished run's folder; a run whose supervisor was killed has only the stream: sorted first."""
        return RunData(Tables.of_run(run_dir))

    @staticmethod
    def open(run_dir: Path) -> RunData:
        """A run's folder whose tables must be there."""
        return RunData(Tables(run_dir))
