"""report.html of one run, rebuilt from the files in its folder alone (`hil-bench report RUN`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from bench.errors import BenchError
from bench.report import plots
from bench.report.html import badge, criterion_outcome, figure_img, fmt, page, pre, run_outcome, section, table
from bench.rundata.run import RunData


def margin(c: dict[str, Any]) -> tuple[float | None, float | None]:
    """Distance from the value to the nearest limit, in the criterion's units (negative: outside),
    and as a fraction of that limit."""
    v = c.get("value")
    if not isinstance(v, int | float):
        return None, None
    best: tuple[float, float] | None = None
    for lim, sign in ((c.get("max"), 1.0), (c.get("min"), -1.0)):
        if isinstance(lim, int | float):
            m = sign * (lim - v)
            rel = m / abs(lim) if lim else float("inf") if m > 0 else float("-inf") if m < 0 else 0.0
            if best is None or m < best[0]:
                best = (m, rel)
    return best if best else (None, None)


def limits(c: dict[str, Any]) -> str:
    parts = [f">= {fmt(c['min'])}" if c.get("min") is not None else "",
             f"<= {fmt(c['max'])}" if c.get("max") is not None else ""]
    return " and ".join(p for p in parts if p) or "none"


def criteria_table(criteria: list[dict[str, Any]]) -> str:
    rows, classes = [], []
    for c in criteria:
        out = criterion_outcome(c.get("outcome"))
        m, rel = margin(c)
        rows.append([c.get("metric", "?"), c.get("value"), limits(c), c.get("marginal", 0.0), c.get("units", ""),
                     m, "n/a" if rel is None else f"{100 * rel:+.1f}%", out, c.get("reason", "") or c.get("description", "")])
        classes.append(out)
    return table(["criterion", "value", "limits", "marginal band", "units", "margin", "margin / limit", "outcome",
                  "description / reason"], rows, classes)


def _load(run_dir: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    rec_path = run_dir / "record.json"
    if not rec_path.is_file():
        raise BenchError(f"{run_dir}: expected a run folder with record.json")
    record = json.loads(rec_path.read_text())
    summ_path = run_dir / "summary.json"
    summary = json.loads(summ_path.read_text()) if summ_path.is_file() else {}
    return record, summary


def _events(summary: dict[str, Any], record: dict[str, Any]) -> tuple[list[list[Any]], list[tuple[float, str]]]:
    """The event table (seconds since the start) and the plan's scheduled events (seconds) for the plots."""
    plan = record.get("plan", {})
    io_hz = float(plan.get("plant", {}).get("io_hz", 1000.0))
    rows: list[list[Any]] = []
    marks: list[tuple[float, str]] = []
    for ev in plan.get("events", []):
        at = ev.get("at_s", ev.get("at_sample", 0) / io_hz)
        marks.append((float(at), ev.get("action", "")))
        rows.append([f"{float(at):.3f} (plan)", ev.get("target", ""), "scheduled: " + ", ".join(
            f"{k}={v}" for k, v in ev.items() if k not in ("at_s", "at_sample"))])
    events = summary.get("events", [])
    t0 = events[0]["t"] if events else 0.0
    rows += [[f"+{e['t'] - t0:.3f} wall", e.get("source", ""), e.get("text", "")] for e in events]
    return rows, marks


def _frames(metrics: dict[str, Any]) -> str:
    rec = metrics.get("can_frames_recorded") or {}
    parts = []
    if rec:
        parts.append(table(["frame", "frames recorded on the bus"], sorted(rec.items())))
    for side, key in (("received", "frames"), ("sent", "frames_sent")):
        for proc, per in (metrics.get(key) or {}).items():
            if isinstance(per, dict) and per:
                parts.append(f"<p><b>{proc}, {side}</b></p>" + table(["counter", "value"], sorted(
                    (k, v if isinstance(v, int | float) else json.dumps(v)) for k, v in per.items())))
    return "\n".join(parts) or "<p>no frame counters recorded</p>"


def _external(metrics: dict[str, Any]) -> str:
    """What is known of an external device: what the bus showed of it, as the device checks read it
    (the plan's section for that side is a configuration the bench never ran)."""
    side = metrics.get("external")
    sent = metrics.get(f"{side}_frames_sent") or {}
    checks = sorted((k, v) for k, v in metrics.items() if k.startswith(f"{side}_") and isinstance(v, int | float)
                    and not isinstance(v, bool))
    first = metrics.get(f"{side}_first_fault_at") or {}
    parts = [f"<p>The {side} is a device on the bus, not run by the bench: what is known of it is the frames it "
             "sent, as the bench received them.</p>",
             table(["frame", "frames it sent (valid or not)"], sorted(sent.items())) if sent
             else "<p>it sent no frame of its side</p>"]
    if checks:
        parts.append(table(["device check", "value"], checks))
    if first:
        parts.append(table(["first seen", "at sample (from the run's first)"], sorted(first.items())))
    rx = metrics.get("device_receiver_counts") or {}
    for name, counts in rx.items():
        if counts:
            parts.append(f"<p><b>{name}</b> (the bench's receiving node, the cross-check)</p>"
                         + table(["counter", "value"], sorted((k, json.dumps(v) if isinstance(v, dict) else v)
                                                              for k, v in counts.items())))
    return "\n".join(parts)


def _files(run_dir: Path) -> str:
    items = [f'<li><a href="{p.name}">{p.name}</a> ({p.stat().st_size:,} bytes)</li>'
             for p in sorted(run_dir.iterdir()) if p.is_file() and p.name != "report.html"]
    return "<ul>" + "\n".join(items) + "</ul>"


def _bench_faults(bf: dict[str, Any]) -> str:
    """The bench's own timing faults: which samples the `*_outside_bench_faults` metrics left out."""
    if not bf:
        return "<p>not assessed (a run recorded before bench faults were)</p>"
    head = (f"<p>{len(bf['windows'])} bench-fault windows cover {bf['excluded_samples']} of {bf['samples']} samples "
            f"({100 * bf['fraction']:.3f}%; the plan allows {100 * bf['max_fraction']:g}%, beyond it the run is "
            f"INVALID). Criteria are judged on all samples; metrics named *_outside_bench_faults leave these out.</p>")
    rows = [[w["first_sample"], w["last_sample"], w["samples"], ", ".join(w["kinds"]), w["periods_swallowed"],
             round(w["worst_late_us"])] for w in bf["windows"]]
    return head + (table(["first sample", "last sample", "samples", "kinds", "periods swallowed", "worst late [us]"],
                         rows) if rows else "")


def _data(run_dir: Path, data: RunData | None) -> RunData | None:
    """The run's data as the session handed it over, else from its folder (a killed run's stream is
    sorted into tables first); None when the run recorded neither."""
    if data is not None:
        return data
    return RunData.of_run(run_dir) if RunData.recorded(run_dir) else None


def render_run_report(run_dir: Path, with_plots: bool = True, data: RunData | None = None) -> Path:
    """Writes run_dir/report.html and returns its path. Without plots it costs milliseconds, not seconds
    (matplotlib draws about 20 axes): `hil-bench report RUN` draws them later."""
    run_dir = Path(run_dir)
    record, summary = _load(run_dir)
    plan = record.get("plan", {})
    verdict = run_outcome(summary.get("verdict", "INVALID"))
    metrics = summary.get("metrics", {})
    body = [f"<h1>{plan.get('name', '?')} {badge(verdict)}</h1>",
            f"<p>{plan.get('description', '')}</p>",
            table(["run", "started (UTC)", "mode", "transport", "wall time [s]", "error"],
                  [[record.get("run_id", run_dir.name), record.get("started_utc", ""), plan.get("mode", ""),
                    record.get("transport", ""), summary.get("wall_s", record.get("wall_s")),
                    summary.get("error", "") or "none"]])]
    if not summary:
        body.append("<p><b>summary.json is missing: the run did not finish.</b></p>")
    crit = summary.get("criteria", [])
    body.append(section("Verdict and criteria", criteria_table(crit) if crit else "<p>no criteria judged</p>"))
    body.append(section("Bench faults", _bench_faults(metrics.get("bench_faults") or {})))
    ev_rows, marks = _events(summary, record)
    if not with_plots:
        body.append(section("Signals", f"<p>not drawn at the end of this run: <code>hil-bench report "
                                       f"{run_dir}</code> draws them</p>"))
    elif (run := _data(run_dir, data)) is not None and run.tables.rows("plant") and run.tables.rows("controller"):
        tables = run.tables
        period = 1.0 / float(plan.get("plant", {}).get("io_hz", 1000.0))
        imgs = [figure_img(fig, title) for title, fig in plots.series_figures(tables, period, marks)]
        body.append(section("Signals (dotted lines: the plan's scheduled events)", *imgs))
        body.append(section("Timing histograms", figure_img(plots.timing_histograms(tables), "timing")))
    body.append(section("Faults and events", table(["t [s]", "source", "event"], ev_rows) if ev_rows
                        else "<p>no events</p>"))
    if metrics.get("external"):
        body.append(section(f"External device: the {metrics['external']}", _external(metrics)))
    body.append(section("Frame counters", _frames(metrics)))
    scalars = sorted((k, v) for k, v in metrics.items() if isinstance(v, int | float) and not isinstance(v, bool))
    if scalars:
        body.append(section("Metrics", table(["metric", "value"], scalars)))
    body.append(section("Plan", pre(json.dumps(plan, indent=2, default=str))))
    body.append(section("Versions and machine",
                        table(["package", "version"], sorted((record.get("versions") or {"?": "?"}).items())),
                        table(["machine", "value"], sorted((k, json.dumps(v) if isinstance(v, list) else v)
                                                           for k, v in (record.get("machine") or {"?": "?"}).items()))))
    body.append(section("Files of this run", _files(run_dir)))
    out = run_dir / "report.html"
    out.write_text(page(f"{plan.get('name', 'run')} {verdict}", body))
    return out


def write_report(record: Any, with_plots: bool = True) -> None:
    """A session output (callback over the run record): report.html beside the other files. A report
    that cannot be drawn never fails the run: the page then says why (`hil-bench report` redraws it)."""
    try:
        render_run_report(record.run_dir, with_plots, getattr(record, "data", None))
    except Exception as exc:
        from html import escape

        (Path(record.run_dir) / "report.html").write_text(page(
            "report failed", [f"<h1>{escape(record.run_id)}</h1><p>the report could not be drawn: "
                              f"{escape(type(exc).__name__)}: {escape(str(exc))}</p>"]))
