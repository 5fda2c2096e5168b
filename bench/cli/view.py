"""hil-bench view RUN: open the run's recording in the Rerun viewer."""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

from bench.cli.show import resolve_run
from bench.errors import BenchError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="open recording.rrd in the Rerun viewer")
    p.add_argument("run", help="a run folder (runs/<id>) or its id")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")


def run(args: argparse.Namespace) -> int:
    rrd = resolve_run(args.run, args.runs_dir) / "recording.rrd"
    if not rrd.is_file():
        raise BenchError(f"{rrd}: no recording in this run")
    from bench.recording import viewer_argv

    cmd = viewer_argv(str(rrd))
    print(" ".join(cmd))
    return subprocess.call(cmd)
