"""hil-bench export RUN --format csv: decoded signals of a run for other tools."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench.cli.show import resolve_run
from bench.rundata.tables import Tables
from protocols.telemetry import CONTROLLER_COLUMNS as CTRL
from protocols.telemetry import PLANT_COLUMNS as PLANT

READ_ROWS = 1 << 16  # joined rows written at a time: the export holds one chunk, whatever the run's length


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a run's decoded signals as CSV")
    p.add_argument("run", help="a run folder (runs/<id>) or its id")
    p.add_argument("--format", choices=["csv"], default="csv", help="output format (csv: one row per sample)")
    p.add_argument("--output", type=Path, help="default: RUN/signals.csv")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")


def run(args: argparse.Namespace) -> int:
    """One CSV row per sample both sides recorded, written a chunk at a time. A run whose supervisor
    was killed has only its telemetry stream: its tables are sorted from it first (into the run folder)."""
    d = resolve_run(args.run, args.runs_dir)
    tables = Tables.of_run(d)
    header = ["sample"] + [f"plant_{n}" for n in PLANT[1:]] + [f"ctrl_{n}" for n in CTRL[1:]]
    out = args.output or d / "signals.csv"
    rows = 0
    with out.open("w") as fh:
        fh.write(",".join(header) + "\n")
        for k, p, c in tables.joined(READ_ROWS):
            np.savetxt(fh, np.column_stack([k, p[:, 1:], c[:, 1:]]), delimiter=",", fmt="%.9g")
            rows += k.size
    print(f"{rows} rows -> {out}")
    return 0
