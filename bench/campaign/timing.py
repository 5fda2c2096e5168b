"""hil-bench campaign --benchmark: campaign throughput, printed and saved, never a timed test.

Figures: N runs (default 1,000) of the realistic 40 s scenario on the local pool (the 2-minute
target on 2 cores); throughput with 1 and 2 workers over the same runs, as a ratio; the
cluster engine's cost per run against the local pool with as many workers, as a ratio (a Dask
scheduler and two workers started on loopback, or the cluster at --cluster). Wall-clock figures
on a shared machine move: the load average is saved with them.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench.campaign import folder, spec
from bench.campaign.engines import get_engine

SCENARIO = {
    "name": "benchmark", "plan": "seed-sine", "seed": 1, "runs": 1000, "duration_s": 40.0, "worst": 0,
    "criteria": [{"metric": "tracking_rms_after_transient_m", "max": 1e-6}],
    "vary": {"plant": {k: {"dist": "uniform", "low": 1 - r, "high": 1 + r, "relative": True}
                       for k, r in (("fc", 0.5), ("mu", 0.5), ("leak", 0.5), ("beta", 0.3), ("mass", 0.2))}},
}  # fmt: skip


def _timed(c: spec.Campaign, out: Path, engine_name: str, workers: int = 0, address: str = "") -> dict[str, Any]:
    engine = get_engine(engine_name, workers=workers, address=address)
    doc = folder.execute(c, out, engine, progress=False)
    t = doc["timing"]
    return {"engine": engine_name, "workers": doc["workers"], "runs": doc["n_runs"], "start_s": t["start_s"],
            "runs_s": t["runs_s"], "runs_per_s": doc["n_runs"] / t["runs_s"], "s_per_run": t["runs_s"] / doc["n_runs"],
            "wall_s": doc["this_session"]["wall_s"], "loadavg": doc["this_session"]["loadavg_end"]}


def main(args: argparse.Namespace) -> int:
    n = args.runs or 1000
    m = max(20, n // 10)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    base = args.runs_dir / f"{stamp}-campaign-benchmark"
    big = spec.from_dict(SCENARIO, source="benchmark").with_runs(n)
    small = big.with_runs(m)
    out: dict[str, Any] = {"started_utc": stamp, "cpus": len(os.sched_getaffinity(0)), "loadavg_start": list(os.getloadavg())}
    print(f"hil-bench campaign --benchmark: {n} runs of the realistic 40 s scenario on the local pool", flush=True)
    out["full"] = _timed(big, base / "full", "local", args.workers)
    print(f"  {n} runs: {out['full']['wall_s']:.1f} s wall ({out['full']['runs_per_s']:.2f} runs/s)", flush=True)
    for w in (1, 2):
        out[f"local_{w}"] = _timed(small, base / f"local-{w}", "local", w)
        print(f"  {m} runs, {w} worker(s): {out[f'local_{w}']['runs_per_s']:.2f} runs/s", flush=True)
    out["ratio_2_vs_1_workers"] = out["local_2"]["runs_per_s"] / out["local_1"]["runs_per_s"]
    try:
        if args.cluster:
            out["cluster"] = _timed(small, base / "cluster", "dask", address=args.cluster)
        else:
            from bench.campaign.engines.loopback import LoopbackCluster

            with LoopbackCluster(Path(tempfile.mkdtemp(prefix="dask-", dir=base)), workers=2) as cl:
                out["cluster"] = _timed(small, base / "cluster", "dask", address=cl.address)
        local = out[f"local_{out['cluster']['workers']}"] if out["cluster"]["workers"] in (1, 2) else out["local_2"]
        out["cluster_vs_local_per_run"] = out["cluster"]["s_per_run"] / local["s_per_run"]
        out["cluster_overhead_ms_per_run"] = 1e3 * (out["cluster"]["s_per_run"] - local["s_per_run"])
    except Exception as exc:  # no extra, no cluster: the local figures still stand
        out["cluster"] = {"error": f"{type(exc).__name__}: {exc}"}
    out["loadavg_end"] = list(os.getloadavg())
    path = base / "benchmark.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(format_table(out, n, m))
    print(f"saved {path}")
    return 0


def format_table(out: dict[str, Any], n: int, m: int) -> str:
    f, c = out["full"], out.get("cluster", {})
    rows = [
        (f"{n} runs of the realistic 40 s scenario, local pool x{f['workers']}", f"{f['wall_s']:.1f} s wall",
         f"target <= 120 s: {'met' if f['wall_s'] <= 120 else 'NOT met'}"),
        ("  of which workers up and warm", f"{f['start_s']:.1f} s", ""),
        (f"throughput, 1 worker ({m} runs)", f"{out['local_1']['runs_per_s']:.2f} runs/s", ""),
        (f"throughput, 2 workers ({m} runs)", f"{out['local_2']['runs_per_s']:.2f} runs/s",
         f"ratio {out['ratio_2_vs_1_workers']:.2f}x (target >= 1.8x)"),
    ]
    if "error" in c:
        rows.append(("cluster engine", "-", c["error"][:60]))
    else:
        rows.append((f"cluster engine (Dask x{c['workers']}), per run", f"{1e3 * c['s_per_run']:.1f} ms",
                     f"{out['cluster_vs_local_per_run']:.3f}x the local pool ({out['cluster_overhead_ms_per_run']:+.1f} ms)"))
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = [f"load average {out['loadavg_start']} -> {out['loadavg_end']} on {out['cpus']} CPUs"]
    lines += ["  ".join(x.ljust(w[i]) for i, x in enumerate(r)) for r in rows]
    return "\n".join(lines)
