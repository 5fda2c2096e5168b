"""Outputs: callbacks over the one immutable run record (the OpenHTF output pattern). Each
writes one file; `WRITERS` is the list a session calls by default, in order."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from typing import Any
from xml.sax.saxutils import quoteattr

from bench.core.events import RunEvent
from bench.core.outcomes import CriterionOutcome, RunOutcome, junit_kind
from bench.judging.criteria import describe
from bench.report.run import write_report
from bench.rundata.rrd.writer import RerunWriter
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


def _children_cpu() -> float:
    """CPU seconds of the waited-for children (the writer processes, once closed)."""
    t = os.times()
    return t.children_user + t.children_system


Writer = Callable[[RunRecord], None]
WRITERS: tuple[Writer, ...] = (write_record, write_summary, write_junit, write_report)
WRITERS_WITHOUT_PLOTS: tuple[Writer, ...] = (write_record, write_summary, write_junit, write_report_without_plots)
