"""Writes a session's telemetry to recording.rrd in batches (send_columns), never per sample:
from the finished run's stored tables (`push_tables`), or as it arrives for a live viewer; at the
end it logs the run itself: events and faults at their sample, the verdict, the run's
properties and the bus statistics.

The recording is written in parts (bench/rundata/rrd/parts.py), each by a process of its own
(bench/rundata/rrd/writer_process.py) that ends with its part: rerun-sdk's native memory grows with what it has
streamed and is only given back when its process ends, so the supervisor holds none of it and each
part's process at most PART_ROWS' worth."""

from __future__ import annotations

import bisect
import time
from array import array
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from bench.rundata.rrd import layout
from bench.rundata.rrd.layout import BENCH_FAULTS, BUS, CTRL, ERROR, PLANT, RUN
from bench.rundata.rrd.parts import PartProcess, part_path

BATCH_ROWS = 1000
# plant rows per part: half an hour at 1 kHz, about 270 MB of .rrd; the part's process grows about
# 10 MB in that time (107 -> 118 MB, bench.tools.measure.memory --hours 2 --rrd) and gives it all back when it ends
PART_ROWS = 1_800_000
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


class Arrivals:
    """(wall time, newest sample seen) each time the supervisor took telemetry over: places events
    that carry only a wall time on the sample axis, for a recording written during the run or
    after it (16 bytes a hand-over: 0.3 MB per hour at 5 a second)."""

    def __init__(self) -> None:
        self._walls, self._samples = array("d"), array("q")

    def note(self, *rows: np.ndarray | None) -> None:
        newest = max((int(r[-1, 0]) for r in rows if r is not None and r.size), default=-1)
        if newest >= 0 and (not self._samples or newest > self._samples[-1]):
            self._walls.append(time.time())
            self._samples.append(newest)

    def add(self, wall: float, sample: int) -> None:
        """One hand-over as it was stamped (a recording built later, from the stream's arrival times)."""
        if not self._samples or sample > self._samples[-1]:
            self._walls.append(wall)
            self._samples.append(sample)

    def last(self) -> int:
        return self._samples[-1] if self._samples else 0

    def sample_at(self, wall: float) -> int:
        """The sample that was newest when telemetry arrived at `wall` (epoch seconds); before the
        first row the first sample, after the last the last one. Precise to the telemetry's delivery
        (batches of 4 rows, taken over every 0.2 s)."""
        i = bisect.bisect_right(self._walls, wall)
        return self._samples[i - 1] if i else 0


class RerunWriter:
    """One recording per run, in parts of PART_ROWS plant rows: three vector entities on the
    `sample` and `t` timelines (layout.py), every part under the run's recording id."""

    def __init__(self, path: Path, run_id: str, period: float, live: str = "", part_rows: int = PART_ROWS,
                 arrivals: Arrivals | None = None) -> None:
        """live: "" = file only; "spawn" = start a viewer and stream to it too; else a viewer's
        gRPC URL (rerun+http://127.0.0.1:9876/proxy). The file is written either way.
        arrivals: when telemetry came (kept by whoever took it over; else noted at each push)."""
        self.path, self.run_id, self.period, self.part_rows = Path(path), run_id, period, part_rows
        self.arrivals = arrivals if arrivals is not None else Arrivals()
        self._noting = arrivals is None
        self.url = "" if not live else LIVE_URL if live == "spawn" else live
        if live == "spawn":
            spawn_viewer()
        self.parts = 1
        # a file-only recording starts its process at the first call (after the run: rerun-sdk's import
        # and start, most of a CPU second, stay off the run's time); a live one at once, to connect
        self._part: PartProcess | None = PartProcess(self.path, run_id, period, self.url) if self.url else None
        self._ended: list[PartProcess] = []  # earlier parts: their processes finish their files on their own
        self._part_rows = 0
        self._pick = {src: [layout.COLUMNS[src].index(c) for c in layout.SERIES[src]] for src in (PLANT, CTRL)}
        self._col = {src: {c: i for i, c in enumerate(layout.COLUMNS[src])} for src in (PLANT, CTRL)}
        self._buf: dict[str, list[np.ndarray]] = {PLANT: [], CTRL: []}
        self._pending = {src: np.zeros((0, len(layout.COLUMNS[src]))) for src in (PLANT, CTRL)}
        self._newest = -1  # the newest sample pushed

    def _current(self) -> PartProcess:
        if self._part is None:
            self._part = PartProcess(part_path(self.path, self.parts - 1), self.run_id, self.period, self.url)
        return self._part

    def _rotate(self) -> None:
        """End the current part (its process finishes the file on its own) and start the next."""
        self._current().end()
        self._ended.append(self._current())  # waited for, and its exit code checked, at close()
        self._part = PartProcess(part_path(self.path, self.parts), self.run_id, self.period, self.url)
        self.parts += 1
        self._part_rows = 0

    def rss_kib(self) -> int:
        """Resident memory of the processes writing parts now (the current one, any still finishing)."""
        return sum(p.rss_kib() for p in [*([self._part] if self._part else []), *self._ended])

    def _send(self, entity: str, k: np.ndarray, values: np.ndarray) -> None:
        if k.size:
            self._current().call("columns", entity, k.astype(np.int64), np.ascontiguousarray(values, dtype=np.float64))

    def push(self, plant_rows: np.ndarray | None, ctrl_rows: np.ndarray | None) -> None:
        """Buffer rows; send in chunks of about BATCH_ROWS (Rerun's per-chunk overhead, measured:
        200-row chunks make the file 13% larger than 1000-row ones)."""
        for src, rows in ((PLANT, plant_rows), (CTRL, ctrl_rows)):
            if rows is not None and rows.size:
                self._buf[src].append(rows.astype(np.float64))
                self._newest = max(self._newest, int(rows[-1, 0]))
        if self._noting:
            self.arrivals.note(plant_rows, ctrl_rows)
        if sum(len(b) for b in self._buf[PLANT]) >= BATCH_ROWS or sum(len(b) for b in self._buf[CTRL]) >= BATCH_ROWS:
            self.flush()

    def flush(self) -> None:
        if self._part_rows >= self.part_rows and (self._buf[PLANT] or self._buf[CTRL]):
            self._rotate()  # only when there is more to write: the last part is never empty
        self._part_rows += sum(len(b) for b in self._buf[PLANT])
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

    def push_tables(self, tables: Any) -> None:
        """A finished run's stored tables (bench.rundata.tables.Tables: sorted, de-duplicated), in
        sample order, each chunk of plant rows with the controller's rows up to its last sample:
        the recording of rows the run kept, built after it in bounded memory."""
        ic = 0
        for p in tables.chunks("plant"):
            jc = tables.index("controller", float(p[-1, 0]), "right")
            self.push(p, tables.read("controller", ic, jc) if jc > ic else None)
            ic = jc
        for c in tables.chunks("controller", first=ic):  # after the plant's last row (or without a plant)
            self.push(None, c)
        self.flush()

    def sample_at(self, wall: float) -> int:
        return self.arrivals.sample_at(wall)

    def event(self, sample: int, text: str, level: str = "INFO") -> None:
        self._current().call("event", int(sample), text, level)

    def log_run(self, record: Any, scheduled: Iterable[Any], n_total: int) -> None:
        """Everything the run knows at its end, on the same timelines as the samples: in the last part."""
        self.flush()
        for ev in scheduled:
            self.event(ev.sample, f"scheduled: {ev.describe()}", level="WARN")
        for ev in record.events:  # bench.core.events.RunEvent: its sample where the event has one, else its arrival
            if ev.code == "bench_fault":  # logged live by the monitor, at its sample
                continue
            sample = ev.sample if ev.sample is not None else self.sample_at(ev.t)
            self.event(sample, f"[{ev.source}] {ev.text}", level=ev.log_level)
        end = max(n_total, self.arrivals.last(), self._newest)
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
        self._current().call("series_names", BENCH_FAULTS, ["inside a bench-fault window"])
        self._send(BENCH_FAULTS, np.array(k), np.array(v)[:, None])

    def _log_properties(self, record: Any) -> None:
        plan = record.plan
        ctrl = plan.get("controller", {})
        props = {"plan": plan.get("name", ""), "verdict": record.verdict, "controller": _controller_text(ctrl),
                 "transport": record.transport, "mode": plan.get("mode", ""), "duration_s": plan.get("duration_s", 0.0),
                 "seed": plan.get("seed", 0), "run_id": record.run_id, "started_utc": record.started_utc}
        name = f"{props['plan']} · {record.verdict} · {record.run_id}"
        self._current().call("properties", {k: str(v) for k, v in props.items()}, name)
        rows = "\n".join(f"| {k} | {v} |" for k, v in props.items())
        crit = "\n".join(f"| {j.get('metric')} | {j.get('value')} | {_limits(j)} | {j.get('outcome')} |"
                         for j in record.judgements)
        doc = (f"# {props['plan']}: {record.verdict}\n\n{plan.get('description', '')}\n\n| property | value |\n|---|---|\n"
               f"{rows}\n\n| criterion | value | limits | outcome |\n|---|---|---|---|\n{crit}\n")
        if record.error:
            doc += f"\n**error:** {record.error}\n"
        self._current().call("document", RUN, doc)

    def _log_bus(self, metrics: dict[str, Any]) -> None:
        counts = metrics.get("can_frames_recorded") or {}
        names = sorted(counts)
        if names:
            self._current().call("bar_chart", f"{BUS}/frames", [counts[n] for n in names])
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
        self._current().call("document", f"{BUS}/statistics", "\n".join(lines))

    def close(self) -> None:
        """Write what is buffered and wait until every part's process has finished its file."""
        try:
            self.flush()
        finally:
            try:
                self._current().end()  # a recording never written to is still a file: an empty one
            finally:
                for p in [*self._ended, self._current()]:
                    if not p.done() and p.proc.stdin is not None and not p.proc.stdin.closed:
                        p.proc.kill()  # never ended: nothing more will come to it
                    p.wait()


def _controller_text(ctrl: dict[str, Any]) -> str:
    return " ".join(f"{k}={v}" for k, v in ctrl.items() if not isinstance(v, dict)) or "?"


def _limits(j: dict[str, Any]) -> str:
    parts = [f">= {j['min']:g}" if j.get("min") is not None else "", f"<= {j['max']:g}" if j.get("max") is not None else ""]
    return " and ".join(p for p in parts if p) + (f" {j['units']}" if j.get("units") else "")
