"""Streams a session's telemetry to recording.rrd in batches (send_columns), never per sample,
and at the end logs the run itself: events and faults at their sample, the verdict, the run's
properties and the bus statistics."""

from __future__ import annotations

import bisect
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from bench.rrd import layout
from bench.rrd.layout import BENCH_FAULTS, BUS, CTRL, ERROR, EVENTS, PLANT, RUN

BATCH_ROWS = 1000
LIVE_URL = "rerun+http://127.0.0.1:9876/proxy"  # loopback only, like every listener of the bench


def viewer_argv(*args: str) -> list[str]:
    """The Rerun viewer, its server bound to loopback (rerun's own default, and spawn()'s, is 0.0.0.0)."""
    import shutil
    import sys

    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    head = [exe] if Path(exe).exists() else [sys.executable, "-m", "rerun"]
    return [*head, "--bind", "127.0.0.1", *args]


def spawn_viewer(port: int = 9876) -> None:
    """A viewer for --live; it stays open for the user after the run (its own session)."""
    import subprocess

    subprocess.Popen(viewer_argv("--port", str(port)), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL, start_new_session=True)
    time.sleep(2.0)  # let it listen before the first chunk


class RerunWriter:
    """One recording per run: three vector entities on the `sample` and `t` timelines (layout.py)."""

    def __init__(self, path: Path, run_id: str, period: float, live: str = "") -> None:
        """live: "" = file only; "spawn" = start a viewer and stream to it too; else a viewer's
        gRPC URL (rerun+http://127.0.0.1:9876/proxy). The file is written either way."""
        self.rec = rr.RecordingStream("eha-hil-bench", recording_id=run_id)
        if not live:
            self.rec.save(str(path), default_blueprint=layout.blueprint())
        else:
            url = LIVE_URL if live == "spawn" else live
            if live == "spawn":
                spawn_viewer()
            self.rec.set_sinks(rr.FileSink(str(path)), rr.GrpcSink(url), default_blueprint=layout.blueprint())
        self.period = period
        for entity in (PLANT, CTRL, ERROR):
            self.rec.log(entity, layout.series_style(entity), static=True)
        self._pick = {src: [layout.COLUMNS[src].index(c) for c in layout.SERIES[src]] for src in (PLANT, CTRL)}
        self._col = {src: {c: i for i, c in enumerate(layout.COLUMNS[src])} for src in (PLANT, CTRL)}
        self._buf: dict[str, list[np.ndarray]] = {PLANT: [], CTRL: []}
        self._pending = {src: np.zeros((0, len(layout.COLUMNS[src]))) for src in (PLANT, CTRL)}
        # (wall time, newest sample seen): places events that carry only a wall time on the sample axis
        self._arrivals: list[tuple[float, int]] = []

    def _indexes(self, k: np.ndarray) -> list[rr.TimeColumn]:
        k = k.astype(np.int64)
        return [rr.TimeColumn("sample", sequence=k), rr.TimeColumn("t", duration=k * self.period)]

    def _send(self, entity: str, k: np.ndarray, values: np.ndarray) -> None:
        if k.size:
            self.rec.send_columns(entity, indexes=self._indexes(k),
                                  columns=rr.Scalars.columns(scalars=np.ascontiguousarray(values, dtype=np.float64)))

    def push(self, plant_rows: np.ndarray | None, ctrl_rows: np.ndarray | None) -> None:
        """Buffer rows; send in chunks of about BATCH_ROWS (Rerun's per-chunk overhead, measured:
        200-row chunks make the file 13% larger than 1000-row ones)."""
        newest = -1
        for src, rows in ((PLANT, plant_rows), (CTRL, ctrl_rows)):
            if rows is not None and rows.size:
                self._buf[src].append(rows.astype(np.float64))
                newest = max(newest, int(rows[-1, 0]))
        if newest >= 0 and (not self._arrivals or newest > self._arrivals[-1][1]):
            self._arrivals.append((time.time(), newest))
        if sum(len(b) for b in self._buf[PLANT]) >= BATCH_ROWS or sum(len(b) for b in self._buf[CTRL]) >= BATCH_ROWS:
            self.flush()

    def flush(self) -> None:
        for src in (PLANT, CTRL):
            if self._buf[src]:
                rows = np.concatenate(self._buf[src])
                self._buf[src].clear()
                self._send(src, rows[:, 0], rows[:, self._pick[src]])
                self._pending[src] = np.concatenate([self._pending[src], rows])
        self._push_error()

    def _push_error(self) -> None:
        """The tracking error needs both sides of a sample: send what has both, keep the rest."""
        p, c = self._pending[PLANT], self._pending[CTRL]
        if p.size == 0 or c.size == 0:
            return
        common, ip, ic = np.intersect1d(p[:, 0], c[:, 0], return_indices=True)
        if common.size == 0:
            return
        x = p[ip, self._col[PLANT]["x"]]
        ref = c[ic, self._col[CTRL]["x_ref"]]
        y = c[ic, self._col[CTRL]["y_lvdt"]]
        self._send(ERROR, common, np.column_stack([x - ref, y - ref]))
        last = common[-1]
        self._pending[PLANT] = p[p[:, 0] > last]
        self._pending[CTRL] = c[c[:, 0] > last]

    def sample_at(self, wall: float) -> int:
        """The sample that was newest when telemetry arrived at `wall` (epoch seconds); before the
        first row the first sample, after the last the last one. Precise to the telemetry's delivery
        (batches of 4 rows, read every 0.2 s)."""
        if not self._arrivals:
            return 0
        i = bisect.bisect_right(self._arrivals, (wall, float("inf")))
        return self._arrivals[max(0, i - 1)][1] if i else 0

    def event(self, sample: int, text: str, level: str = "INFO") -> None:
        self.rec.set_time("sample", sequence=int(sample))
        self.rec.set_time("t", duration=int(sample) * self.period)
        self.rec.log(EVENTS, rr.TextLog(text, level=level))

    def log_run(self, record: Any, scheduled: Iterable[Any], n_total: int) -> None:
        """Everything the run knows at its end, on the same timelines as the samples."""
        self.flush()
        for ev in scheduled:
            self.event(ev.sample, f"scheduled: {ev.describe()}", level="WARN")
        for ev in record.events:  # bench.events.RunEvent: its sample where the event has one, else its arrival
            if ev.code == "bench_fault":  # logged live by the monitor, at its sample
                continue
            sample = ev.sample if ev.sample is not None else self.sample_at(ev.t)
            self.event(sample, f"[{ev.source}] {ev.text}", level=ev.log_level)
        end = max(n_total, self._arrivals[-1][1] if self._arrivals else 0)
        self.event(end, f"verdict {record.verdict}" + (f": {record.error}" if record.error else ""),
                   level="INFO" if record.verdict in ("PASS", "MARGINAL") else "ERROR")
        for j in record.judgements:
            level = {"PASS": "INFO", "MARGINAL": "WARN"}.get(str(j.get("outcome")), "ERROR")
            self.event(end, f"{j.get('outcome')}: {j.get('metric')} = {j.get('value')} ({j.get('description', '')})"
                       + (f": {j['reason']}" if j.get("reason") else ""), level=level)
        self._log_bench_faults(record.metrics.get("bench_faults") or {})
        self._log_properties(record)
        self._log_bus(record.metrics)

    def _log_bench_faults(self, bench_faults: dict[str, Any]) -> None:
        """Each bench-fault window as a 0/1 series on its own entity, and its end as an event (its
        start is the `bench_fault_window` event): what `*_outside_bench_faults` metrics left out."""
        wins = bench_faults.get("windows", [])
        if not wins:
            return
        k, v = [], []
        for w in wins:
            a, b = int(w["first_sample"]), int(w["last_sample"])
            k += [a - 1, a, b, b + 1]
            v += [0.0, 1.0, 1.0, 0.0]
            self.event(b, f"bench fault window ends at sample {b} ({w['samples']} samples excluded)", level="WARN")
        self.rec.log(BENCH_FAULTS, rr.SeriesLines(names=["inside a bench-fault window"]), static=True)
        self._send(BENCH_FAULTS, np.array(k), np.array(v)[:, None])

    def _log_properties(self, record: Any) -> None:
        plan = record.plan
        ctrl = plan.get("controller", {})
        props = {"plan": plan.get("name", ""), "verdict": record.verdict, "controller": _controller_text(ctrl),
                 "transport": record.transport, "mode": plan.get("mode", ""), "duration_s": plan.get("duration_s", 0.0),
                 "seed": plan.get("seed", 0), "run_id": record.run_id, "started_utc": record.started_utc}
        self.rec.send_property("run", rr.AnyValues(**{k: str(v) for k, v in props.items()}))
        self.rec.send_recording_name(f"{props['plan']} · {record.verdict} · {record.run_id}")
        rows = "\n".join(f"| {k} | {v} |" for k, v in props.items())
        crit = "\n".join(f"| {j.get('metric')} | {j.get('value')} | {_limits(j)} | {j.get('outcome')} |"
                         for j in record.judgements)
        doc = (f"# {props['plan']}: {record.verdict}\n\n{plan.get('description', '')}\n\n| property | value |\n|---|---|\n"
               f"{rows}\n\n| criterion | value | limits | outcome |\n|---|---|---|---|\n{crit}\n")
        if record.error:
            doc += f"\n**error:** {record.error}\n"
        self.rec.log(RUN, rr.TextDocument(doc, media_type=rr.MediaType.MARKDOWN), static=True)

    def _log_bus(self, metrics: dict[str, Any]) -> None:
        counts = metrics.get("can_frames_recorded") or {}
        names = sorted(counts)
        if names:
            self.rec.log(f"{BUS}/frames", rr.BarChart([counts[n] for n in names]), static=True)
        lines = ["| frame type (bar) | frames recorded |", "|---|---|"]
        lines += [f"| {i}: {n} | {counts[n]} |" for i, n in enumerate(names)]
        for side, table in (("received", metrics.get("frames") or {}), ("sent", metrics.get("frames_sent") or {})):
            for proc, per in table.items():
                if isinstance(per, dict) and per:
                    lines += ["", f"**{proc}, {side}**", "", "| counter | value |", "|---|---|"]
                    lines += [f"| {k} | {v} |" for k, v in sorted(per.items())]
        for key in ("can_log_write_errors", "samples_missing", "plant_overrun_cycles", "telemetry_batch_gaps",
                    "supervisor_cpu_share"):
            if key in metrics:
                lines.append(f"\n{key}: {metrics[key]}")
        self.rec.log(f"{BUS}/statistics", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN),
                     static=True)

    def close(self) -> None:
        self.flush()
        self.rec.flush()
        self.rec.disconnect()


def _controller_text(ctrl: dict[str, Any]) -> str:
    return " ".join(f"{k}={v}" for k, v in ctrl.items() if not isinstance(v, dict)) or "?"


def _limits(j: dict[str, Any]) -> str:
    parts = [f">= {j['min']:g}" if j.get("min") is not None else "", f"<= {j['max']:g}" if j.get("max") is not None else ""]
    return " and ".join(p for p in parts if p) + (f" {j['units']}" if j.get("units") else "")
