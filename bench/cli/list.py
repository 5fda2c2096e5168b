"""hil-bench list: the plans, and the recent runs with their verdicts."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.errors import PlanError
from bench.plans import plan as plan_mod


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("list", help="list plans and recent runs")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")
    p.add_argument("--last", type=int, default=15, help="how many recent runs (default 15)")


def run(args: argparse.Namespace) -> int:
    print("plans:")
    for f in plan_mod.plan_files():
        try:
            p = plan_mod.load(f)
            print(f"  {f.stem:32s} {p.mode:9s} {p.duration_s:6g} s  {p.description[:60]}")
        except PlanError as exc:
            print(f"  {f.stem:32s} INVALID: {exc}")
    runs = sorted((d for d in args.runs_dir.glob("*") if (d / "record.json").is_file()), reverse=True)
    print(f"recent runs in {args.runs_dir}:")
    for d in runs[: args.last]:
        s = d / "summary.json"
        verdict = json.loads(s.read_text())["verdict"] if s.is_file() else "INCOMPLETE"
        print(f"  {d.name:60s} {verdict}")
    return 0
