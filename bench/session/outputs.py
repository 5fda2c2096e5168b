"""Outputs: callbacks over the one immutable run record (the OpenHTF output pattern). Each
writes one file; `WRITERS` is the list a session calls by default, in order."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

from bench.core.events import RunEvent
from bench.core.outcomes import CriterionOutcome, RunOutcome, junit_kind
from bench.errors import BenchError
from bench.judging.criteria import describe
from bench.plans import plan as plans
from bench.report.run import write_report
from bench.rundata import stream as ts
from bench.rundata.rrd.writer import Arrivals, RerunWriter
from bench.rundata.run import RunData
from bench.session.record import RunRecord, atomic_write
from protocols.runtime.realtime import cpu_seconds


def write_record(rec: RunRecord) -> None:
    """record.json: the head written at the start, now final (status, wall time, outcome)."""
    path = rec.run_dir / "record.json"
    head = json.loads(path.read_text()) if path.is_file() else {"run_id": rec.run_id, "plan": rec.plan}
    head.update(status="finished", wall_s=rec.wall_s, verdict=rec.verdict, exit_code=int(rec.exit_code),
                error=rec.error)
    atomic_write(path, json.dumps(head, indent=2, default=str))


def write_summary(rec: RunRecord) -> None:
    summary = {"run_id": rec.run_id, "plan": rec.plan["name"], "verdict": rec.verdict,
               "exit_code": int(rec.exit_code), "error": rec.error,
               "transport": rec.transport, "mode": rec.plan["mode"], "wall_s": rec.wall_s,
               "criteria": list(rec.judgements), "metrics": rec.metrics,
               "processes": {k: {"exit_code": v["exit_code"], "exit_signal": v["exit_signal"],
                                 "exit_reason": v["report"].get("exit_reason", "")} for k, v in rec.processes.items()},
               "events": [e.as_dict() for e in rec.events]}
    atomic_write(rec.run_dir / "summary.json", json.dumps(summary, indent=2, default=str))


def _case(classname: str, name: str, kind: str | None, message: str, out: str = "") -> str:
    body = f"<{kind} message={quoteattr(message)}/>" if kind else ""
    body += f"<system-out>{out}</system-out>" if out else ""
    return f"  <testcase classname={quoteattr(classname)} name={quoteattr(name)}>{body}</testcase>"


def write_junit(rec: RunRecord) -> None:
    """One test case per criterion, one for the session; INVALID and NOT_MEASURED are errors."""
    plan = rec.plan["name"]
    cases, counts = [], {"failure": 0, "error": 0}
    for j in rec.judgements:
        outcome = CriterionOutcome(j["outcome"])
        kind = junit_kind(outcome)
        if outcome is CriterionOutcome.NOT_MEASURED:
            msg = f"{j['metric']} not measured: {j['reason']}"
        else:
            msg = describe(j)
        out = f"MARGINAL: {j['value']}" if outcome is CriterionOutcome.MARGINAL else ""
        if kind:
            counts[kind] += 1
        cases.append(_case(plan, j["metric"], kind, msg, out))
    if rec.error:
        kind = junit_kind(rec.outcome) or "error"
        counts[kind] += 1
        cases.append(_case(plan, "session", kind, rec.error))
    elif rec.outcome is RunOutcome.INVALID and not counts["error"]:
        counts["error"] += 1
        cases.append(_case(plan, "session", "error", "the bench failed; nothing may be concluded"))
    xml = (f'<?xml version="1.0" encoding="utf-8"?>\n<testsuite name={quoteattr(plan)} tests="{len(cases)}" '
           f'failures="{counts["failure"]}" errors="{counts["error"]}" time="{rec.wall_s:.3f}">\n'
           + "\n".join(cases) + "\n</testsuite>\n")
    atomic_write(rec.run_dir / "junit.xml", xml)


def write_report_without_plots(rec: RunRecord) -> None:
    """report.html with every table and no signal plots (`hil-bench run --no-plots`, the test suite)."""
    write_report(rec, with_plots=False)


def recording_after_run(rrd: RerunWriter, rec: RunRecord, scheduled: Iterable[Any], n_total: int,
                        marks: Iterable[tuple[int, str]]) -> RunRecord:
    """recording.rrd built from the finished run's stored tables (what it kept, sorted), its
    bench faults at their samples and the run itself, off the run's time: the supervisor pushes
    nothing to Rerun while the nodes run (unless --live). The record gains a `recording_built`
    event with the seconds this took, the supervisor's CPU seconds and the writer processes'."""
    t0, cpu0, kids0 = time.monotonic(), cpu_seconds(), _children_cpu()
    try:
        rrd.push_tables((rec.data if rec.data is not None else RunData.open(rec.run_dir)).tables)
        for sample, text in marks:
            rrd.event(sample, text, level="WARN")
        rrd.log_run(rec, scheduled, n_total)
        rrd.close()
    except Exception as exc:  # the verdict stands; the recording is said to be incomplete
        ev = RunEvent(time.time(), "bench", "recording_failed",
                      f"recording.rrd could not be built after the run: {type(exc).__name__}: {exc}")
        return replace(rec, events=(*rec.events, ev))
    fields = {"seconds": round(time.monotonic() - t0, 3), "supervisor_cpu_s": round(cpu_seconds() - cpu0, 3),
              "writer_cpu_s": round(_children_cpu() - kids0, 3), "parts": rrd.parts}
    ev = RunEvent(time.time(), "bench", "recording_built",
                  f"recording.rrd built from the run's tables after the run in {fields['seconds']:.2f} s "
                  f"(supervisor {fields['supervisor_cpu_s']:.2f} CPU s, its writer processes "
                  f"{fields['writer_cpu_s']:.2f} CPU s over their lifetime)", fields=fields)
    return replace(rec, events=(*rec.events, ev))


MARKS = "recording.marks.json"  # an on-demand recording's faults seen as they happened: (sample, text)


def recording_on_demand(rec: RunRecord, marks: Iterable[tuple[int, str]]) -> RunRecord:
    """[outputs] rrd = "on_demand": no recording.rrd at the end; what only the run knew for it
    (the monitor's marks) kept in MARKS, so `hil-bench view RUN` builds the same recording later."""
    atomic_write(rec.run_dir / MARKS, json.dumps([[int(k), str(t)] for k, t in marks]))
    ev = RunEvent(time.time(), "bench", "recording_on_demand", "recording.rrd not built at the end of the run "
                  "([outputs] rrd = \"on_demand\"): `hil-bench view RUN` builds it from the tables")
    return replace(rec, events=(*rec.events, ev))


def build_recording(run_dir: Path) -> RunRecord:
    """recording.rrd of a finished run built from its folder (tables, record.json, summary.json,
    the stream's arrival times, MARKS) as the session builds it after a run; raises BenchError when
    it could not be. The record returned carries the `recording_built` event."""
    run_dir = Path(run_dir)
    try:
        head = json.loads((run_dir / "record.json").read_text())
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        raise BenchError(f"{run_dir}: expected record.json and summary.json to build recording.rrd from: {exc}") from exc
    plan = dict(head.get("plan", {}))
    plan.pop("resolved", None)
    try:
        scheduled = plans.from_dict(plan, source=str(run_dir / "record.json")).scheduled_events()
    except Exception:  # a recorded plan this bench no longer reads: the recording without its schedule
        scheduled = []
    io_hz = float(plan.get("plant", {}).get("io_hz", 1000.0))
    events = tuple(RunEvent(e["t"], e["source"], e["code"], e["text"], e.get("sample"), e.get("fields") or {},
                            e.get("level", "")) for e in summary.get("events", []))
    rec = RunRecord(head.get("run_id", run_dir.name), run_dir, head.get("plan", {}), head.get("transport", ""),
                    head.get("transport_reason", ""), head.get("started_utc", ""), float(head.get("wall_s") or 0.0),
                    RunOutcome(summary.get("verdict", "INVALID")), tuple(summary.get("criteria", [])),
                    summary.get("metrics", {}), {}, events, summary.get("error") or "", data=RunData.of_run(run_dir))
    marks = [(int(k), str(t)) for k, t in json.loads((run_dir / MARKS).read_text())] if (run_dir / MARKS).is_file() else []
    rrd = RerunWriter(run_dir / "recording.rrd", rec.run_id, 1.0 / io_hz, arrivals=stream_arrivals(run_dir))
    out = recording_after_run(rrd, rec, scheduled, round(float(plan.get("duration_s", 0.0)) * io_hz), marks)
    failed = [e.text for e in out.events if e.code == "recording_failed"]
    if failed:
        raise BenchError(failed[-1])
    return out


def stream_arrivals(run_dir: Path) -> Arrivals:
    """When telemetry came, from the stream's arrival times (none in an EHT1 stream)."""
    arrivals = Arrivals()
    path = Path(run_dir) / ts.FILE_NAME
    if path.is_file():
        for b in ts.records(path):
            if b.arrival_us != ts.NO_ARRIVAL and b.n:
                last = b.first + b.n - 1 if b.rows is None else float(b.rows[-1, 0])
                arrivals.add(b.arrival_us / 1e6, int(last))
    return arrivals


def _children_cpu() -> float:
    """CPU seconds of the waited-for children (the writer processes, once closed)."""
    t = os.times()
    return t.children_user + t.children_system


Writer = Callable[[RunRecord], None]
WRITERS: tuple[Writer, ...] = (write_record, write_summary, write_junit, write_report)
WRITERS_WITHOUT_PLOTS: tuple[Writer, ...] = (write_record, write_summary, write_junit, write_report_without_plots)
