"""report.html of a campaign (bench/campaign/ writes campaign.json and runs.csv):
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

NOT_PARAMETERS = {"run", "index", "i", "run_index", "verdict", "outcome", "seed", "error", "reason", "draw", "point"}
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
    body += _criteria_sections(camp)
    if variables := (camp.get("campaign") or {}).get("variables"):
        body.append(section("What varies", table(
            ["parameter", "distribution", "values", "relative"],
            [[v.get("name"), v.get("dist"), _values(v), "a factor on the case plan's own value" if v.get("relative")
              else "the value itself"] for v in variables if isinstance(v, dict)]),
            '<p class="note">A relative plant value multiplies the case plan\'s own: the preset\'s value times the '
            "plan's perturbation factor. A perturbation.* value replaces the plan's factor for that name.</p>"))
    body.append(section("Metrics over the runs", table(
        ["metric", "p50", "p95", "max"],
        [[m, s.get("p50"), s.get("p95"), s.get("max")] for m, s in metrics.items() if isinstance(s, dict)])))
    limits = _run_limits(camp)
    hists = [figure_img(plots.histogram(_column(rows, m), m, limits.get(m)), f"distribution of {m}") for m in metric_cols]
    if hists:
        body.append(section("Distributions", *hists))
    scat = [figure_img(plots.scatter(_column(rows, p), _column(rows, m), p, m), f"{m} against {p}")
            for m in metric_cols for p in params][:MAX_SCATTERS]
    if scat:
        body.append(section("Metrics against the varied parameters", *scat))
    worst = camp.get("worst") or []
    if worst:
        keys = [k for k in ("rank", "run", "case", "metric", "value", "of_limit", "verdict", "draw", "seed", "error")
                if any(isinstance(w, dict) and k in w for w in worst)]
        rows = [[*(w.get(k) for k in keys), ", ".join(f"{p} = {v:.6g}" if isinstance(v, float) else f"{p} = {v}"
                                                     for p, v in (w.get("parameters") or {}).items()) or "-",
                 _worst_files(campaign_dir, w.get("rank"))] for w in worst if isinstance(w, dict)]
        body.append(section("Worst runs", table([*keys, "parameters", "plan to repeat it"], rows),
                            '<p class="note">Repeat one as a HIL session over the bus: <code>hil-bench run '
                            "FOLDER/worst-N.toml</code>; its plant's every parameter is in the file beside it, "
                            "&lt;campaign&gt;-worst-N.plant.toml, which the plan names as its preset.</p>"))
    files = [f'<li><a href="{p.name}">{p.name}</a></li>' for p in sorted(campaign_dir.iterdir())
             if p.is_file() and p.name != "report.html"]
    body.append(section("Files", "<ul>" + "\n".join(files) + "</ul>"))
    rest = {k: v for k, v in camp.items() if k not in ("metrics", "worst", "criteria", "groups")}
    body.append(section("campaign.json (the rest)", pre(json.dumps(rest, indent=2, default=str))))
    out = campaign_dir / "report.html"
    out.write_text(page(f"campaign {name}", body))
    return out


def _limits(c: dict[str, Any]) -> str:
    parts = [f">= {c['min']:g}" if c.get("min") is not None else "", f"<= {c['max']:g}" if c.get("max") is not None else ""]
    return " and ".join(p for p in parts if p) + (f" {c['units']}" if c.get("units") else "") or "none"


def _cases(camp: dict[str, Any]) -> list[dict[str, Any]]:
    return [c for c in (camp.get("campaign") or {}).get("cases", []) if isinstance(c, dict)]


def _criteria_sections(camp: dict[str, Any]) -> list[str]:
    """The per-run criteria of each case and the campaign's criteria of each group, as tables."""
    out = []
    if old := [c for c in camp.get("criteria") or [] if isinstance(c, dict)]:  # a campaign.json of another shape
        out.append(section("Campaign criteria", table(
            ["criterion", "value", "limits", "outcome"],
            [[c.get("metric", c.get("name", "?")), c.get("value"), c.get("limits", _limits(c)),
              criterion_outcome(c.get("outcome"))] for c in old], [criterion_outcome(c.get("outcome")) for c in old])))
    per_run = [[case.get("name"), c.get("metric"), _limits(c), c.get("marginal") or 0.0, c.get("description") or ""]
               for case in _cases(camp) for c in case.get("criteria", []) if isinstance(c, dict)]
    if per_run:
        out.append(section("Per-run criteria (each run is judged by its case's)", table(
            ["case", "metric", "limits", "marginal band", "description"], per_run)))
    judged = [(group, j) for group, g in (camp.get("groups") or {}).items() if isinstance(g, dict)
              for j in g.get("campaign_criteria", []) if isinstance(j, dict)]
    if judged:
        out.append(section("Campaign criteria (a statistic over each group's runs)", table(
            ["group", "statistic", "value", "limits", "outcome", "description"],
            [[group, j.get("criterion"), j.get("value"), _limits(j), criterion_outcome(j.get("outcome")),
              j.get("description") or ""] for group, j in judged],
            [criterion_outcome(j.get("outcome")) for _, j in judged])))
    return out


def _run_limits(camp: dict[str, Any]) -> dict[str, float | None]:
    """A metric's max limit for its histogram, where every case that judges it has the same one."""
    seen: dict[str, set[float | None]] = {}
    for case in _cases(camp):
        for c in case.get("criteria", []):
            if isinstance(c, dict) and c.get("metric"):
                seen.setdefault(c["metric"], set()).add(c.get("max"))
    return {m: next(iter(v)) for m, v in seen.items() if len(v) == 1}


def _values(v: dict[str, Any]) -> str:
    if v.get("dist") == "grid":
        return ", ".join(f"{x:g}" if isinstance(x, int | float) else str(x) for x in v.get("grid", []))
    if v.get("dist") == "normal":
        return f"mean {v.get('mean')}, sd {v.get('sd')}"
    return f"{v.get('low')} to {v.get('high')}" + (" (log-uniform)" if v.get("dist") == "log-uniform" else "")


def _worst_files(folder: Path, rank: Any) -> str:
    names = [f"worst-{rank}.toml", *(p.name for p in sorted(folder.glob(f"*-worst-{rank}.plant.toml")))]
    return ", ".join(n for n in names if (folder / n).is_file()) or "-"
