"""hil-bench report RUN: rebuild report.html of a run (or of a campaign folder) from its files."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.cli.show import resolve_run


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="rebuild report.html of a run or a campaign folder")
    p.add_argument("run", help="a run folder (runs/<id>) or its id, or a campaign folder (with campaign.json)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")


def run(args: argparse.Namespace) -> int:
    from bench.report import render_campaign_report, render_run_report

    folder = Path(args.run)
    if (folder / "campaign.json").is_file():
        out = render_campaign_report(folder)
    else:
        out = render_run_report(resolve_run(args.run, args.runs_dir))
    print(out)
    return 0
