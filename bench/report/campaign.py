"""report.html of a campaign (bench/campaign/ writes campaign.json and runs.csv, issue 17):
yield, the distribution of every metric, each metric against each varied parameter, the worst
runs with their parameters. Read tolerantly: only n_runs, metrics and runs.csv are required."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from bench.errors import BenchError
from bench.report import plots
from bench.report.html import badge, criterion_outcome, figure_img, page, pre, run_outcome, section, table

NOT_PARAMETERS = {"run", "index", "i", "run_index", "verdict", "outcome", "seed", "error", "reason"}
MAX_SCATTERS = 24


def _number(text: str) -> float | None:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def read_runs(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        return list(reader.fieldnames or []), rows


def _column(rows: list[dict[str, str]], name: str) -> np.ndarray:
    return np.array([v if (v := _number(r.get(name, ""))) is not None else np.nan for r in rows])


def render_campaign_report(campaign_dir: Path) -> Path:
    """Writes campaign_dir/report.html from campaign.json and runs.csv; returns its path."""
    campaign_dir = Path(campaign_dir)
    cj, rc = campaign_dir / "campaign.json", campaign_dir / "runs.csv"
    if not cj.is_file() or not rc.is_file():
        raise BenchError(f"{campaign_dir}: expected campaign.json and runs.csv, found "
                         f"{sorted(p.name for p in campaign_dir.iterdir()) if campaign_dir.is_dir() else 'no folder'}")
    camp = json.loads(cj.read_text())
    fields, rows = read_runs(rc)
    if not rows:
        raise BenchError(f"{rc}: expected one row per run, found none")
    metrics: dict[str, Any] = camp.get("metrics", {})
    metric_cols = [m for m in metrics if m in fields]
    verdict_col = next((c for c in ("verdict", "outcome") if c in fields), None)
    params = [f for f in fields if f not in metric_cols and f.lower() not in NOT_PARAMETERS
              and np.isfinite(_column(rows, f)).any() and np.nanstd(_column(rows, f)) > 0]
    name = camp.get("name") or camp.get("campaign") or campaign_dir.name
    verdicts = [run_outcome(r.get(verdict_col, "")) for r in rows] if verdict_col else []
    counts = {v: verdicts.count(v) for v in sorted(set(verdicts))}
    overall = run_outcome(camp.get("verdict")) if camp.get("verdict") else None
    body = [f"<h1>Campaign {name} {badge(overall) if overall else ''}</h1>",
            table(["runs", "yield", "engine", "workers", "runs by verdict"],
                  [[camp.get("n_runs", len(rows)), camp.get("yield"), camp.get("engine", ""), camp.get("workers", ""),
                    ", ".join(f"{k}: {v}" for k, v in counts.items()) or "n/a"]])]
    crit = camp.get("criteria") or []
    if crit:
        body.append(section("Campaign criteria", table(
            ["criterion", "value", "limits", "outcome"],
            [[c.get("metric", c.get("name", "?")), c.get("value"), c.get("limits", _limits(c)),
              criterion_outcome(c.get("outcome"))] for c in crit],
            [criterion_outcome(c.get("outcome")) for c in crit])))
    body.append(section("Metrics over the runs", table(
        ["metric", "p50", "p95", "max"],
        [[m, s.get("p50"), s.get("p95"), s.get("max")] for m, s in metrics.items() if isinstance(s, dict)])))
    limits = {c.get("metric"): c.get("max") for c in camp.get("run_criteria", []) if isinstance(c, dict)}
    hists = [figure_img(plots.histogram(_column(rows, m), m, limits.get(m)), f"distribution of {m}") for m in metric_cols]
    if hists:
        body.append(section("Distributions", *hists))
    scat = [figure_img(plots.scatter(_column(rows, p), _column(rows, m), p, m), f"{m} against {p}")
            for m in metric_cols for p in params][:MAX_SCATTERS]
    if scat:
        body.append(section("Metrics against the varied parameters", *scat))
    worst = camp.get("worst") or []
    if worst:
        keys = sorted({k for w in worst if isinstance(w, dict) for k in w if not isinstance(w[k], dict | list)})
        body.append(section("Worst runs", table(keys, [[w.get(k) for k in keys] for w in worst if isinstance(w, dict)])))
    files = [f'<li><a href="{p.name}">{p.name}</a></li>' for p in sorted(campaign_dir.iterdir())
             if p.is_file() and p.name != "report.html"]
    body.append(section("Files", "<ul>" + "\n".join(files) + "</ul>"))
    rest = {k: v for k, v in camp.items() if k not in ("metrics", "worst", "criteria")}
    body.append(section("campaign.json (the rest)", pre(json.dumps(rest, indent=2, default=str))))
    out = campaign_dir / "report.html"
    out.write_text(page(f"campaign {name}", body))
    return out


def _limits(c: dict[str, Any]) -> str:
    parts = [f">= {c['min']}" if c.get("min") is not None else "", f"<= {c['max']}" if c.get("max") is not None else ""]
    return " and ".join(p for p in parts if p) or "none"
