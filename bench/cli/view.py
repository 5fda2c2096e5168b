"""hil-bench view RUN [RUN2]: open one run's recording, or two side by side as two recordings of
one viewer; with --check, open them headless, check every view from the viewer's side and save
a screenshot into each run folder. A recording in parts (bench/rundata/rrd/parts.py) opens with all of them.
A run without recording.rrd (a plan with [outputs] rrd = "on_demand") has it built first, from its tables."""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

from bench.cli.show import resolve_run
from bench.errors import BenchError
from bench.rundata.run import RunData


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="open recording.rrd of one run (or two) in the Rerun viewer")
    p.add_argument("run", help="a run folder (runs/<id>) or its id")
    p.add_argument("run2", nargs="?", help="a second run, opened as a second recording in the same viewer")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")
    p.add_argument("--check", action="store_true",
                   help="no window: open headless, check that every view shows data, save viewer.png in each run folder")


def recordings(args: argparse.Namespace) -> list[Path]:
    """The first part (recording.rrd) of each run's recording."""
    out = []
    for run in (args.run, args.run2):
        if run is None:
            continue
        d = resolve_run(run, args.runs_dir)
        rrd = d / "recording.rrd"
        if not rrd.is_file():
            if not RunData.recorded(d):
                raise BenchError(f"{rrd}: expected a recording in this run, or its tables to build one from; found neither")
            from bench.session.outputs import build_recording

            built = build_recording(d)
            print(next((e.text for e in reversed(built.events) if e.code == "recording_built"), f"built {rrd}"))
        out.append(rrd)
    return out


def run(args: argparse.Namespace) -> int:
    rrds = recordings(args)
    if args.check:
        from bench.rundata.rrd.check import check_runs

        bad = 0
        for rrd, report in check_runs(rrds):
            print(f"{rrd.parent.name}: {report.summary()}")
            bad += 0 if report.ok else 1
        return 1 if bad else 0
    from bench.rundata.rrd.parts import parts
    from bench.rundata.rrd.writer import viewer_argv

    cmd = viewer_argv(*(str(p) for rrd in rrds for p in parts(rrd)))
    print(" ".join(cmd))
    return subprocess.call(cmd)
