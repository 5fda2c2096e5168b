"""The supervisor's memory over a long run, without waiting for one: a synthetic telemetry stream
of any length fed through the supervisor's own store and verdict, and its peak memory read.

What is fed is what the ground station hands the store (bench/rundata/recording.py `TelemetryStore.sink`)
during a real-time run at 1 kHz: both nodes' rows, in batches, drained as the monitor drains them;
then the end of the run as a session does it (tables, metrics, bench faults, verdict, the outputs).
The nodes, the bus and the Rerun recording are left out: they are their own processes or files,
measured by `hil-bench soak`. Rows are deterministic (a sine tracked to within noise, lateness
jitter, a 30 ms stall every 30 s, as this VM has them), so two runs write the same files.

`python -m bench.tools.measure.memory --hours 10 --dir DIR` (or `hil-bench soak --synthetic-hours 10`).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from protocols.telemetry import CONTROLLER as CC
from protocols.telemetry import CONTROLLER_COLUMNS, PLANT_COLUMNS
from protocols.telemetry import PLANT as PC

RATE_HZ = 1000
BLOCK_S = 60  # rows made a minute at a time
STALL_EVERY_S, STALL_PERIODS = 30, 30


def rss_kib() -> tuple[int, int]:
    """(resident now, peak resident since the process started), KiB, from /proc/self/status."""
    fields = dict(line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines() if ":" in line)
    return int(fields["VmRSS"].split()[0]), int(fields["VmHWM"].split()[0])


def minute(m: int) -> tuple[np.ndarray, np.ndarray]:
    """The plant's and the controller's rows of minute m (run-relative samples), stall gaps included."""
    k = np.arange(m * BLOCK_S * RATE_HZ, (m + 1) * BLOCK_S * RATE_HZ, dtype=np.float64)
    stall = (k % (STALL_EVERY_S * RATE_HZ)) < STALL_PERIODS  # periods a stall swallowed: no row for them
    stall &= k >= STALL_EVERY_S * RATE_HZ
    after = np.flatnonzero(~stall[1:] & stall[:-1]) + 1  # the first row after a stall is late by it
    k = k[~stall]
    rng = np.random.default_rng(m)
    n = k.size
    t = k / RATE_HZ
    ref = 0.01 * np.sin(2 * np.pi * 0.5 * t)
    plant = np.zeros((n, len(PLANT_COLUMNS)))
    ctrl = np.zeros((n, len(CONTROLLER_COLUMNS)))
    plant[:, 0] = ctrl[:, 0] = k
    plant[:, PC["x"]] = ref + rng.normal(0, 1e-7, n)
    plant[:, PC["lateness_us"]] = rng.gamma(2.0, 120.0, n)
    late_idx = np.searchsorted(k, np.arange(m * BLOCK_S * RATE_HZ, (m + 1) * BLOCK_S * RATE_HZ)[after])
    plant[late_idx[late_idx < n], PC["lateness_us"]] = STALL_PERIODS * 1000.0 + 500.0
    plant[:, PC["compute_us"]] = rng.gamma(4.0, 10.0, n)
    plant[:, PC["latency_us"]] = rng.gamma(3.0, 90.0, n)
    ctrl[:, CC["x_ref"]] = ref
    ctrl[:, CC["y_lvdt"]] = plant[:, PC["x"]] + rng.normal(0, 5e-8, n)
    ctrl[:, CC["motor_cmd"]] = 50.0 * np.cos(2 * np.pi * 0.5 * t)
    ctrl[:, CC["lateness_us"]] = rng.gamma(2.0, 100.0, n)
    ctrl[:, CC["compute_us"]] = rng.gamma(4.0, 8.0, n)
    return plant, ctrl


def _plan(hours: float) -> Any:
    from bench.plans import plan as plan_mod
    d = plan_mod.load("soak").to_dict()
    d.pop("resolved")
    # the wire's and the missing samples' criteria need the nodes' reports, which a synthetic stream has not
    needs_nodes = ("lvdt_lost_on_wire", "commands_lost_on_wire", "samples_unaccounted")
    d.update(name="synthetic-soak", duration_s=hours * 3600.0, transport="virtual:synthetic",
             criteria=[c for c in d["criteria"] if c["metric"] not in needs_nodes])
    return plan_mod.from_dict(d, source="synthetic")


def run(hours: float, work: Path, keep: bool = False, plots: bool = True, rrd: bool = False) -> dict[str, Any]:
    """Feed `hours` of synthetic telemetry through the supervisor's store and verdict in `work`;
    with `rrd`, also through the Rerun writer and the monitor's live bench-fault scan, as a session's
    monitor does every 0.2 s (about 11 MB of .rrd per minute); the writer's part processes are
    measured apart (`rrd_writer_rss_*`)."""
    from bench.core.outcomes import RunOutcome
    from bench.rundata.stream import TelemetryStore
    from bench.session import outputs
    from bench.session.record import RunRecord
    from bench.session.verdict import Evidence, judge

    run_dir = work / "synthetic-soak"
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    plan = _plan(hours)
    rss0, _ = rss_kib()
    t0 = time.monotonic()
    store = TelemetryStore(0, run_dir / "telemetry.stream")
    writer, scanner = None, None
    if rrd:
        from bench.judging import stalls as bf
        from bench.rundata.rrd.writer import RerunWriter

        writer = RerunWriter(run_dir / "recording.rrd", "synthetic-soak", 1.0 / RATE_HZ)
        scanner = bf.LiveScanner(1.0 / RATE_HZ, bf.Tolerance())
    minutes = round(hours * 60)
    series: list[tuple[float, int]] = []
    writer_series: list[tuple[float, int]] = []  # the processes writing the .rrd parts (bench/rundata/rrd/writer_process.py)
    seq = {"plant": 0, "controller": 0}
    tick = int(0.2 * RATE_HZ)  # the monitor's tick: rows handed to Rerun 0.2 s at a time
    for m in range(minutes):
        plant, ctrl = minute(m)
        for i in range(0, plant.shape[0], tick):
            for name, rows in (("plant", plant[i:i + tick]), ("controller", ctrl[i:i + tick])):
                store.sink(0, name, seq[name], 0, rows)
                seq[name] = (seq[name] + 1) % 65536
            p, c = store.new_rows("plant"), store.new_rows("controller")  # fresh rows out, forgotten
            if writer is not None and scanner is not None:
                writer.push(p, c)
                for f in scanner.feed(p, 0, PC["lateness_us"]):
                    writer.event(f.first, f.describe(), level="WARN")
        series.append((m * 60.0, rss_kib()[0]))
        if writer is not None:
            writer_series.append((m * 60.0, writer.rss_kib()))
    store.close()
    rrd_parts = writer.parts if writer is not None else 0
    if writer is not None:
        writer.close()
    t_fed = time.monotonic()
    ev = Evidence(plan, run_dir, store, {}, {}, {}, 0, 0.0)
    events: list = []
    outcome, judgements, metrics, procs, error = judge(ev, None, events)
    t_judged = time.monotonic()
    rec = RunRecord("synthetic-soak", run_dir, plan.to_dict(), "virtual:synthetic", "synthetic", "", t_judged - t0,
                    outcome, judgements, metrics, procs, tuple(events), error)
    for writer in outputs.WRITERS if plots else outputs.WRITERS_WITHOUT_PLOTS:
        writer(rec)
    t_out = time.monotonic()
    rss1, peak = rss_kib()
    sizes = {p.name: p.stat().st_size for p in run_dir.iterdir() if p.is_file()}
    out = {"hours": hours, "rows_per_side": int(metrics.get("plant_rows", 0)), "joined_rows": metrics.get("joined_rows"),
           "verdict": outcome.value if isinstance(outcome, RunOutcome) else str(outcome), "error": error,
           "bench_fault_windows": metrics.get("bench_fault_windows"),
           "bench_fault_fraction": metrics.get("bench_fault_fraction"),
           "rss_start_kib": rss0, "rss_after_feed_kib": series[-1][1] if series else rss0, "rss_end_kib": rss1,
           "peak_rss_kib": peak, "feed_s": t_fed - t0, "judge_s": t_judged - t_fed, "outputs_s": t_out - t_judged,
           "feed_growth_kib_per_hour": _growth(series), "file_bytes": sizes,
           "rss_series": series[:: max(1, len(series) // 60)]}
    if rrd:
        out.update(rrd_parts=rrd_parts, rrd_writer_rss_max_kib=max((k for _, k in writer_series), default=0),
                   rrd_writer_rss_series=writer_series[:: max(1, len(writer_series) // 60)])
    if not keep:
        shutil.rmtree(run_dir)
    return out


def _growth(series: list[tuple[float, int]]) -> float | None:
    """Resident growth per hour of run while feeding, after the first tenth (warm-up, first allocations)."""
    if len(series) < 10:
        return None
    (t0, k0), (t1, k1) = series[len(series) // 10], series[-1]
    return (k1 - k0) / max(t1 - t0, 1.0) * 3600.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.tools.measure.memory", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=10.0, help="synthetic run length (default 10)")
    ap.add_argument("--dir", type=Path, default=Path("runs"), help="where the synthetic run folder goes (default runs/)")
    ap.add_argument("--keep", action="store_true", help="keep the run folder (per 10 hours: 7.5 GB of stream, as much in tables)")
    ap.add_argument("--no-plots", action="store_true", help="write the report without plots")
    ap.add_argument("--rrd", action="store_true", help="also stream the rows into a Rerun recording, as a session does")
    ap.add_argument("--json", type=Path, help="also save the figures here")
    args = ap.parse_args(argv)
    out = run(args.hours, args.dir, args.keep, plots=not args.no_plots, rrd=args.rrd)
    text = json.dumps(out, indent=2)
    if args.json:
        args.json.write_text(text)
    print(text if args.json is None else format_report(out))
    return 0


def format_report(r: dict[str, Any]) -> str:
    mb = 1024.0
    return (f"synthetic {r['hours']:g} h at {RATE_HZ} Hz: {r['rows_per_side']:,} rows a side, verdict {r['verdict']}\n"
            f"supervisor resident: start {r['rss_start_kib'] / mb:.0f} MB, after the feed {r['rss_after_feed_kib'] / mb:.0f} MB, "
            f"peak {r['peak_rss_kib'] / mb:.0f} MB (VmHWM, the process's whole life)\n"
            f"growth while feeding: {(r['feed_growth_kib_per_hour'] or 0) / mb:+.1f} MB per hour of run\n"
            + (f"Rerun writer processes ({r['rrd_parts']} parts): at most {r['rrd_writer_rss_max_kib'] / mb:.0f} MB resident\n"
               if "rrd_parts" in r else "") +
            f"feed {r['feed_s']:.0f} s, verdict {r['judge_s']:.0f} s, outputs {r['outputs_s']:.0f} s")


if __name__ == "__main__":
    sys.exit(main())
