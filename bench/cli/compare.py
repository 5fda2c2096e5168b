"""hil-bench compare RUN_A RUN_B: metrics side by side, regressions flagged."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.cli.show import KEY_METRICS, resolve_run

LOWER_IS_BETTER_TOLERANCE = 0.05


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="compare two runs' metrics (B against A)")
    p.add_argument("run_a", help="the reference run (folder or id)")
    p.add_argument("run_b", help="the run judged against it (folder or id)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")
    p.add_argument("--tolerance", type=float, default=LOWER_IS_BETTER_TOLERANCE,
                   help="relative worsening flagged as a regression (default 0.05)")


def run(args: argparse.Namespace) -> int:
    a = json.loads((resolve_run(args.run_a, args.runs_dir) / "summary.json").read_text())
    b = json.loads((resolve_run(args.run_b, args.runs_dir) / "summary.json").read_text())
    print(f"{'metric':36s} {'A':>14s} {'B':>14s} {'B/A':>8s}")
    regressions = 0
    for k in KEY_METRICS:
        va, vb = a["metrics"].get(k), b["metrics"].get(k)
        if not isinstance(va, int | float) or not isinstance(vb, int | float):
            continue
        ratio = vb / va if va else float("inf") if vb else 1.0
        flag = "  REGRESSION" if ratio > 1 + args.tolerance and vb > 0 else ""
        regressions += bool(flag)
        print(f"{k:36s} {va:14.6g} {vb:14.6g} {ratio:8.3f}{flag}")
    print(f"verdicts: A {a['verdict']}, B {b['verdict']}; {regressions} regression(s)")
    return 1 if regressions else 0
