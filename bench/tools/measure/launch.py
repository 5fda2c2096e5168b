"""Session start-up with the nodes forked from the fork server against started as new interpreters.

`python -m bench.tools.measure.launch [--runs 3] [--duration 3] [--json F]` measures two ways a
session is started, alternating `HIL_BENCH_LAUNCH=fork` and `exec` (bench/session/forkserver):
- `cli`: `hil-bench run seed-sine` in lockstep, one supervisor process per run, as a user runs it:
  the command's wall time, and its start-up from the run's `started_utc` to the bench's `started`
  (the plan's first sample). A process's first session starts its nodes as new interpreters in
  either variant (`forkserver.note_session`), so the two must match: a server importing alone
  first had made this start-up 1.85x longer;
- `in_process`: `--runs` sessions one after the other in one Python process that warms a fork
  server first, as the suite and the SocketCAN lane do: start-up as above.
Alternating keeps a machine whose load drifts fair to both; ratios of the medians are printed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from bench.tools.measure import parser, save_json

VARIANTS = ("fork", "exec")


def _start_up_s(run_dir: Path) -> dict[str, Any]:
    """From the record's start to the bench's `started` event (every node up, bring-up done)."""
    record = json.loads((run_dir / "record.json").read_text())
    summary = json.loads((run_dir / "summary.json").read_text())
    t0 = datetime.fromisoformat(record["started_utc"]).timestamp()
    started = next(e["t"] for e in summary["events"] if e["source"] == "bench" and e["code"] == "started")
    how = sorted({e["fields"]["launch"] for e in summary["events"] if e["code"] == "launched"})
    return {"start_up_s": started - t0, "verdict": summary["verdict"], "launch": how}


def _cli(runs_dir: Path, variant: str, duration_s: float) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "bench", "run", "seed-sine", "--duration", repr(duration_s), "--runs-dir",
           str(runs_dir), "--realtime", "off", "--quiet"]
    t = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, HIL_BENCH_LAUNCH=variant))
    wall = time.monotonic() - t
    if not runs_dir.is_dir():
        raise SystemExit(f"launch: `{' '.join(cmd)}` wrote no run folder:\n{proc.stderr[-2000:]}")
    (run_dir,) = runs_dir.iterdir()
    return {"variant": variant, "wall_s": wall, "exit_code": proc.returncode, **_start_up_s(run_dir)}


def _in_process_child(runs_dir: Path, runs: int, duration_s: float) -> None:
    """In a process of its own: `runs` sessions back to back, one JSON line each."""
    from bench.plans import plan as plan_mod
    from bench.session import Session
    from protocols.runtime import transport
    from protocols.runtime.transport import netns

    if transport.resolve_auto(transport.parse("auto"))[0].kind == "isolated":  # as `hil-bench run` does
        netns.reexec_in_private_namespace()  # into a private namespace first, before any thread
    from bench.session import forkserver

    forkserver.warm()  # as the suite and the SocketCAN lane do ("exec": nothing is started)
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d["duration_s"] = duration_s
    plan = plan_mod.from_dict(d)
    for i in range(runs):
        t = time.monotonic()
        rec = Session(plan, runs_dir / f"s{i}", progress=False).run()
        print(json.dumps({"index": i, "wall_s": time.monotonic() - t, **_start_up_s(rec.run_dir)}), flush=True)


def _in_process(folder: Path, variant: str, runs: int, duration_s: float) -> list[dict[str, Any]]:
    cmd = [sys.executable, "-m", "bench.tools.measure.launch", "--in-process-child", str(folder), "--runs", str(runs),
           "--duration", repr(duration_s)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, HIL_BENCH_LAUNCH=variant))
    if proc.returncode != 0:
        raise SystemExit(f"launch: the in-process sessions failed:\n{proc.stderr[-2000:]}")
    return [{"variant": variant, **json.loads(line)} for line in proc.stdout.splitlines() if line.startswith("{")]


def _medians(rows: list[dict[str, Any]], key: str) -> dict[str, float]:
    return {v: statistics.median(r[key] for r in rows if r["variant"] == v) for v in VARIANTS}


def run(runs: int, duration_s: float) -> dict[str, Any]:
    out: dict[str, Any] = {"duration_s": duration_s, "runs": runs, "cli": [], "in_process": []}
    with tempfile.TemporaryDirectory(prefix="launch-") as tmp:
        folder = Path(tmp)
        for i in range(runs):
            for v in VARIANTS:
                r = _cli(folder / f"cli-{v}-{i}", v, duration_s)
                out["cli"].append(r)
                print(f"cli        {v}: start-up {r['start_up_s']:.2f} s, wall {r['wall_s']:.2f} s, {r['verdict']}",
                      flush=True)
        for v in VARIANTS:
            rows = _in_process(folder / f"inproc-{v}", v, runs, duration_s)
            out["in_process"] += rows
            print(f"in-process {v}: start-up " + ", ".join(f"{r['start_up_s']:.2f}" for r in rows) + " s", flush=True)
    cli_up, cli_wall = _medians(out["cli"], "start_up_s"), _medians(out["cli"], "wall_s")
    later = [r for r in out["in_process"] if r["index"] > 0]  # the first waits for the server's imports
    inproc_up = _medians(later or out["in_process"], "start_up_s")
    out["median"] = {"cli_start_up_s": cli_up, "cli_wall_s": cli_wall, "in_process_later_start_up_s": inproc_up}
    out["ratio_fork_to_exec"] = {"cli_start_up": cli_up["fork"] / cli_up["exec"],
                                 "cli_wall": cli_wall["fork"] / cli_wall["exec"],
                                 "in_process_later_start_up": inproc_up["fork"] / inproc_up["exec"]}
    return out


def main(argv: list[str] | None = None) -> int:
    p = parser("bench.tools.measure.launch", __doc__)
    p.add_argument("--runs", type=int, default=3, help="runs of each variant and way (default 3)")
    p.add_argument("--duration", type=float, default=3.0, help="seconds of scenario per run (default 3)")
    p.add_argument("--in-process-child", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.in_process_child:
        _in_process_child(args.in_process_child, args.runs, args.duration)
        return 0
    out = run(args.runs, args.duration)
    for key, med in out["median"].items():
        print(f"median {key}: fork {med['fork']:.2f} s, exec {med['exec']:.2f} s")
    print("ratios fork / exec: " + ", ".join(f"{k} {v:.3f}" for k, v in out["ratio_fork_to_exec"].items()))
    save_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
