"""Lockstep stepping time with the nodes placed on one CPU against not placed (bench/plans/placement.py).

`python -m bench.tools.measure.placement [--runs 3] [--duration 10] [--realtime off|auto] [--json F]`
runs seed-sine in lockstep through `hil-bench run`, alternating a plan with `[cpus] placement =
"auto"` and one with `"off"`, and reads each run's stepping time from its events: from the
bench's `started` to the plant's `stopped` (start-up and outputs excluded). Alternating keeps a
machine whose load drifts fair to both; the ratio of the medians is printed beside the ranges.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from bench.plans.plan import PLAN_DIR
from bench.tools.measure import parser, save_json

VARIANTS = ("auto", "off")


def _plan(folder: Path, placement: str) -> Path:
    text = (PLAN_DIR / "seed-sine.toml").read_text()
    path = folder / f"seed-sine-{placement}.toml"
    path.write_text(text.replace('name = "seed-sine"', f'name = "seed-sine-{placement}"')
                    + f'\n[cpus]\nplacement = "{placement}"\n')
    return path


def _stepping_s(run_dir: Path) -> tuple[float, dict[str, Any]]:
    summary = json.loads((run_dir / "summary.json").read_text())
    started = next(e["t"] for e in summary["events"] if e["source"] == "bench" and e["code"] == "started")
    stopped = next(e["t"] for e in summary["events"] if e["source"] == "plant" and e["code"] == "stopped")
    placed = json.loads((run_dir / "record.json").read_text())["placement"]
    return stopped - started, {"verdict": summary["verdict"], "placed": placed}


def run(runs: int, duration_s: float, realtime: str) -> dict[str, Any]:
    out: dict[str, Any] = {"duration_s": duration_s, "realtime": realtime, "runs": []}
    with tempfile.TemporaryDirectory(prefix="placement-") as tmp:
        folder = Path(tmp)
        plans = {v: _plan(folder, v) for v in VARIANTS}  # the duration comes by --duration
        for i in range(runs):
            for v in VARIANTS:
                runs_dir = folder / f"runs-{v}-{i}"
                cmd = [sys.executable, "-m", "bench", "run", str(plans[v]), "--duration", repr(duration_s),
                       "--runs-dir", str(runs_dir), "--realtime", realtime, "--quiet"]
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if not runs_dir.is_dir():
                    raise SystemExit(f"placement: `{' '.join(cmd)}` wrote no run folder:\n{proc.stderr[-2000:]}")
                (run_dir,) = runs_dir.iterdir()
                seconds, info = _stepping_s(run_dir)
                out["runs"].append({"placement": v, "stepping_s": seconds, "exit_code": proc.returncode, **info})
                print(f"{v:4s} run {i + 1}: {seconds:.2f} s stepping, {info['verdict']}", flush=True)
    for v in VARIANTS:
        s = [r["stepping_s"] for r in out["runs"] if r["placement"] == v]
        out[v] = {"min_s": min(s), "max_s": max(s), "median_s": statistics.median(s)}
    out["median_ratio_auto_to_off"] = out["auto"]["median_s"] / out["off"]["median_s"]
    return out


def main(argv: list[str] | None = None) -> int:
    p = parser("bench.tools.measure.placement", __doc__)
    p.add_argument("--runs", type=int, default=3, help="pairs of runs, alternated (default 3)")
    p.add_argument("--duration", type=float, default=10.0, help="seconds of scenario per run (default 10)")
    p.add_argument("--realtime", choices=("off", "auto"), default="off",
                   help="off (default): normal scheduling; auto: SCHED_FIFO where permitted")
    args = p.parse_args(argv)
    out = run(args.runs, args.duration, args.realtime)
    for v in VARIANTS:
        f = out[v]
        print(f"{v}: {f['min_s']:.2f}-{f['max_s']:.2f} s, median {f['median_s']:.2f} s")
    print(f"median ratio auto / off: {out['median_ratio_auto_to_off']:.3f}")
    save_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
