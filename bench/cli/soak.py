"""hil-bench soak: a long real-time session; frame loss and memory growth of every process."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bench.cli import _realtime
from bench.plans import plan as plan_mod


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("soak", help="run a plan in real time for a long time; report frame loss and memory growth",
                       description=__doc__)
    p.add_argument("--minutes", type=float, default=60.0, help="length of the run (default 60)")
    p.add_argument("--plan", default="soak", help="plan to soak (default soak: judged outside bench faults), run in real time")
    p.add_argument("--transport", default="auto", help="bus (default auto)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")
    p.add_argument("--out", type=Path, help="JSON file (default: soak.json in the run folder)")
    _realtime.add_argument(p)
    p.add_argument("--synthetic-hours", type=float, metavar="H",
                   help="no nodes, no bus: feed H hours of synthetic telemetry through the supervisor's store and "
                        "verdict and report its peak memory (bench/tools/measure/memory.py; needs ~1.5 GB of disk per hour)")


def run(args: argparse.Namespace) -> int:
    if args.synthetic_hours is not None:
        from bench.tools.measure import memory

        out = memory.run(args.synthetic_hours, args.runs_dir)
        path = args.out or args.runs_dir / "soak-synthetic.json"
        path.write_text(json.dumps(out, indent=2))
        print(memory.format_report(out))
        print(f"saved {path}")
        return 0
    from bench.cli._transport import enter

    spec, why = enter(args.transport)
    from bench.session import Session

    d = plan_mod.load(args.plan).to_dict()
    d.pop("resolved")
    name = d["name"] if d["name"].startswith("soak") else f"soak-{d['name']}"
    d.update(name=name, mode="realtime", duration_s=args.minutes * 60.0, transport=str(spec),
             timeout_s=args.minutes * 60.0 * 1.5 + 120.0)
    d["realtime"], said = _realtime.choose(args.realtime, d.get("realtime") or {})
    plan = plan_mod.from_dict(d, source="soak")
    print(f"hil-bench soak: {args.minutes:g} min of {args.plan} in real time over {spec} ({why}); {said}")
    rec = Session(plan, args.runs_dir, progress=True).run()
    report = soak_report(rec.metrics, rec.wall_s)
    report.update(run=str(rec.run_dir), verdict=rec.verdict, error=rec.error)
    path = args.out or rec.run_dir / "soak.json"
    path.write_text(json.dumps(report, indent=2))
    print(format_report(report))
    print(f"saved {path}")
    return 0 if not rec.error else 1


def soak_report(m: dict[str, Any], wall_s: float) -> dict[str, Any]:
    frames = {node: {f: {k: st.get(k, 0) for k in ("received", "accepted", "lost", "duplicate", "reordered",
                                                     "bad_crc", "bad_length", "out_of_window")}
                     for f, st in per.items()} for node, per in m.get("frames", {}).items()}
    mem = {}
    for name, r in m.get("rss_kib", {}).items():
        series = r.get("series", [])
        # growth after warm-up (imports, first allocations): from 20% of the run, at most 60 s in
        warm = min(0.2 * r["span_s"], 60.0)
        after = [(t, kib) for t, kib in series if t >= series[0][0] + warm] if series else []
        (t0, k0), (t1, k1) = (after[0], after[-1]) if len(after) >= 2 else ((0.0, r["first"]), (r["span_s"], r["last"]))
        mem[name] = {k: v for k, v in r.items() if k != "series"}
        mem[name].update(growth_kib=k1 - k0, growth_kib_per_hour=(k1 - k0) / max(t1 - t0, 1.0) * 3600.0,
                         measured_over_s=t1 - t0)
    return {"wall_s": wall_s, "samples_missing": m.get("samples_missing"), "overruns": m.get("plant_overrun_cycles"),
            "missing_accounted": account(m), "bench_fault_windows": m.get("bench_fault_windows"),
            "bench_fault_fraction": m.get("bench_fault_fraction"), "frames": frames, "memory": mem}


def account(m: dict[str, Any]) -> dict[str, Any]:
    """Every sample no side recorded, by cause: a period a plant stall swallowed (integrated, never
    sent), an LVDT frame lost on the wire (the controller skipped that sample), telemetry the
    supervisor lost (a batch of up to 4 rows); what is left is unaccounted, and should be 0."""
    missing = m.get("samples_missing")
    never_sent = m.get("lvdt_never_sent", 0)
    on_wire = m.get("lvdt_lost_on_wire", 0)
    batches = sum((m.get("telemetry_batch_gaps") or {}).values())
    if missing is None:
        return {}
    left = missing - never_sent - on_wire
    return {"samples_missing": missing, "never_sent": never_sent, "lvdt_lost_on_wire": on_wire,
            "telemetry_batches_lost": batches, "unaccounted": max(0, left - 4 * batches) if batches else left}


def format_report(r: dict[str, Any]) -> str:
    a = r.get("missing_accounted") or {}
    lines = [f"wall {r['wall_s']:.0f} s, samples missing {r['samples_missing']}, plant overruns {r['overruns']}"]
    if a:
        lines.append(f"missing samples: {a['never_sent']} never sent (periods plant stalls swallowed), "
                     f"{a['lvdt_lost_on_wire']} LVDT frames lost on the wire, {a['telemetry_batches_lost']} telemetry "
                     f"batches lost; unaccounted {a['unaccounted']}")
    if r.get("bench_fault_windows") is not None:
        lines.append(f"bench-fault windows {r['bench_fault_windows']}, covering "
                     f"{100 * (r.get('bench_fault_fraction') or 0):.2f}% of the samples")
    lines.append("frame loss (receiver: frame received / lost / rejected):")
    for node, per in r["frames"].items():
        for f, st in per.items():
            rej = sum(st[k] for k in ("duplicate", "reordered", "bad_crc", "bad_length", "out_of_window"))
            lines.append(f"  {node:<10} {f:<22} {st['received']:>9} / {st['lost']:>6} / {rej:>6}")
    lines.append("memory (resident KiB: first -> last, growth per hour):")
    for name, v in r["memory"].items():
        lines.append(f"  {name:<10} {v['first']:>8} -> {v['last']:>8}  {v['growth_kib_per_hour']:+.0f} KiB/h "
                     f"after warm-up, over {v['measured_over_s']:.0f} s")
    return "\n".join(lines)
