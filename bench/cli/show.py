"""hil-bench show RUN: the summary of a run as a table."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.errors import BenchError

KEY_METRICS = (
    "tracking_rms_m", "tracking_max_m", "tracking_rms_after_transient_m", "tracking_rms_lvdt_m",
    "steady_state_rms_m", "control_effort_rms_rad_s", "saturation_time_s", "samples_missing",
    "plant_lateness_p99_us", "controller_lateness_p99_us", "latency_p50_us", "latency_p99_us",
    "plant_overrun_cycles", "plant_compute_p50_us", "controller_compute_p50_us",
)  # fmt: skip


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("show", help="print a run's summary table")
    p.add_argument("run", help="a run folder (runs/<id>) or its id")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")


def resolve_run(run: str, runs_dir: Path = Path("runs")) -> Path:
    p = Path(run)
    if not p.is_dir():
        p = runs_dir / run
    if not (p / "record.json").is_file():
        raise BenchError(f"run: expected a run folder with record.json, got {run!r}")
    return p


def print_summary(run_dir: Path) -> None:
    path = run_dir / "summary.json"
    if not path.is_file():
        print(f"{run_dir}: no summary.json (the run did not finish)")
        return
    s = json.loads(path.read_text())
    print(f"\nrun {s['run_id']}  plan {s['plan']}  {s['mode']} over {s['transport']}  ({s['wall_s']:.1f} s wall)")
    if s.get("error"):
        print(f"  error: {s['error']}")
    if s["criteria"]:
        w = max(36, *(len(c["metric"]) for c in s["criteria"]))  # the *_outside_bench_faults names are long
        print(f"  {'criterion':{w}s} {'value':>14s}  {'limits':28s} outcome")
        for c in s["criteria"]:
            limits = " ".join(x for x in (f">= {c['min']:g}" if c["min"] is not None else "",
                                         f"<= {c['max']:g}" if c["max"] is not None else "") if x)
            value = "n/a" if c["value"] is None else f"{c['value']:.6g}"
            print(f"  {c['metric']:{w}s} {value:>14s}  {limits + ' ' + c['units']:28s} {c['outcome']}")
            if c.get("reason"):
                print(f"      {c['reason']}")
    m = s["metrics"]
    print("  metrics: " + ", ".join(f"{k}={m[k]:.4g}" for k in KEY_METRICS if isinstance(m.get(k), int | float)))
    bf = m.get("bench_faults")
    if bf and bf["windows"]:  # never excluded silently
        print(f"  bench faults: {len(bf['windows'])} windows, {bf['excluded_samples']} of {bf['samples']} samples "
              f"({100 * bf['fraction']:.2f}%, at most {100 * bf['max_fraction']:g}%) left out of *_outside_bench_faults")
    cause = f"   ({s['error']})" if s.get("error") and s["verdict"] in ("FAIL", "INVALID") else ""
    print(f"  verdict: {s['verdict']}{cause}   files in {run_dir}")


def run(args: argparse.Namespace) -> int:
    print_summary(resolve_run(args.run, args.runs_dir))
    return 0
