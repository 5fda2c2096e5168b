"""hil-bench compare RUN_A RUN_B: what differed between the two plans, then the metrics side by
side, regressions flagged."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bench.cli.show import KEY_METRICS, resolve_run

LOWER_IS_BETTER_TOLERANCE = 0.05


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="compare two runs: the plans' differences, then the metrics (B against A)",
                       description="First every key in which the two runs' plans differ (from each record.json, "
                       "the resolved plant parameters and controller configuration included), then the key metrics "
                       "side by side with B/A; a metric more than --tolerance worse in B is a regression (exit 1).")
    p.add_argument("run_a", help="the reference run (folder or id)")
    p.add_argument("run_b", help="the run judged against it (folder or id)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")
    p.add_argument("--tolerance", type=float, default=LOWER_IS_BETTER_TOLERANCE,
                   help="relative worsening flagged as a regression (default 0.05)")


def flat(value: Any, path: str = "") -> dict[str, Any]:
    """Dotted paths to the leaves of nested tables and lists (`criteria[0].max`)."""
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(flat(v, f"{path}.{k}" if path else str(k)))
        return out or {path: {}}
    if isinstance(value, list):
        out = {}
        for i, v in enumerate(value):
            out.update(flat(v, f"{path}[{i}]"))
        return out or {path: []}
    return {path: value}


ABSENT = "(absent)"


def plan_differences(a: dict[str, Any], b: dict[str, Any]) -> list[tuple[str, Any, Any]]:
    """(path, A's value, B's value) for every leaf that differs, the name aside (a run's own)."""
    fa, fb = flat(a), flat(b)
    keys = fa.keys() | fb.keys()
    emptied = {k for k in keys if any(o.startswith((k + ".", k + "[")) for o in keys)}  # {} on one side, keys on the other
    return [(k, fa.get(k, ABSENT), fb.get(k, ABSENT)) for k in sorted(keys - emptied)
            if k != "name" and fa.get(k, ABSENT) != fb.get(k, ABSENT)]


def _record(run: Path) -> dict[str, Any]:
    path = run / "record.json"
    return json.loads(path.read_text()).get("plan", {}) if path.is_file() else {}


def run(args: argparse.Namespace) -> int:
    run_a, run_b = resolve_run(args.run_a, args.runs_dir), resolve_run(args.run_b, args.runs_dir)
    a = json.loads((run_a / "summary.json").read_text())
    b = json.loads((run_b / "summary.json").read_text())
    diffs = plan_differences(_record(run_a), _record(run_b))
    print(f"plans: A {run_a.name}, B {run_b.name}; {len(diffs) or 'no'} difference(s)"
          + (" (resolved.* are the plant parameters and controller configuration the keys above resolve to)"
             if any(k.startswith("resolved.") for k, _, _ in diffs) else ""))
    for key, va, vb in diffs:
        print(f"  {key:46s} {va!s:>18s} -> {vb!s}")
    print(f"\n{'metric':36s} {'A':>14s} {'B':>14s} {'B/A':>8s}")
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
