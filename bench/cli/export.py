"""hil-bench export RUN --format csv|asc|log: a run's decoded signals (CSV), or its CAN log as Vector
ASC or candump -L, made from the BLF the session keeps (the one capture written while it runs)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench.cli.show import resolve_run
from bench.errors import BenchError
from bench.rundata.recording import CAN_STEMS, DERIVED_FORMATS, log_parts, write_can_log
from bench.rundata.tables import Tables
from protocols.telemetry import CONTROLLER_COLUMNS as CTRL
from protocols.telemetry import PLANT_COLUMNS as PLANT

READ_ROWS = 1 << 16  # joined rows written at a time: the export holds one chunk, whatever the run's length


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a run's decoded signals as CSV, or its CAN log as ASC or candump .log")
    p.add_argument("run", help="a run folder (runs/<id>) or its id")
    p.add_argument("--format", choices=["csv", *DERIVED_FORMATS], default="csv",
                   help="csv: one row per sample (RUN/signals.csv); asc: Vector ASC, log: candump -L (what "
                        "`cantools decode` and can-utils read), each CAN log of the run (can, and "
                        "can_controller_side behind a gateway) from its BLF, as RUN/<log>.asc or .log")
    p.add_argument("--output", type=Path, help="csv: the file (default RUN/signals.csv); asc, log: the folder "
                                               "(default RUN)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")


def run(args: argparse.Namespace) -> int:
    d = resolve_run(args.run, args.runs_dir)
    if args.format in DERIVED_FORMATS:
        return _can_logs(d, args.format, args.output)
    return _csv(d, args.output)


def _can_logs(d: Path, suffix: str, folder: Path | None) -> int:
    """One file per CAN log the run has, every rotated part of it in order; an unclosed BLF (a killed
    supervisor) up to its last whole container."""
    stems = [s for s in CAN_STEMS if any(log_parts(d, s, x) for x in ("blf", *DERIVED_FORMATS) if x != suffix)]
    if not stems:
        raise BenchError(f"{d}: expected can.blf in the run folder, found no CAN log")
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    for stem in stems:
        out, frames = write_can_log(d, suffix, stem, (folder / f"{stem}.{suffix}") if folder else None)
        print(f"{frames} frames -> {out}")
    return 0


def _csv(d: Path, output: Path | None) -> int:
    """One CSV row per sample both sides recorded, written a chunk at a time. A run whose supervisor
    was killed has only its telemetry stream: its tables are sorted from it first (into the run folder)."""
    tables = Tables.of_run(d)
    header = ["sample"] + [f"plant_{n}" for n in PLANT[1:]] + [f"ctrl_{n}" for n in CTRL[1:]]
    out = output or d / "signals.csv"
    rows = 0
    with out.open("w") as fh:
        fh.write(",".join(header) + "\n")
        for k, p, c in tables.joined(READ_ROWS):
            np.savetxt(fh, np.column_stack([k, p[:, 1:], c[:, 1:]]), delimiter=",", fmt="%.9g")
            rows += k.size
    print(f"{rows} rows -> {out}")
    return 0
