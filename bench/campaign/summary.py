"""campaign.json: yield, {p50, p95, max} of every metric, per-group figures, campaign criteria, worst runs.

Pure functions of the campaign and its rows (the engine and timing are added by the caller).
A group is one case at one grid point; campaign criteria are judged on every group.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bench.campaign.spec import Campaign
from bench.core.outcomes import CriterionOutcome, RunOutcome, run_outcome


def _passed(row: dict[str, Any]) -> bool:
    return RunOutcome(row["verdict"]).passed


def stats(values: list[Any]) -> dict[str, Any]:
    v = np.array([x for x in values if x is not None], dtype=float)
    finite = v[np.isfinite(v)]
    out: dict[str, Any] = {"p50": None, "p95": None, "max": None}
    if finite.size:
        out = {"p50": float(np.percentile(finite, 50)), "p95": float(np.percentile(finite, 95)),
               "max": float(np.max(finite)), "min": float(np.min(finite)), "mean": float(np.mean(finite))}
    if finite.size < v.size:
        out["not_finite"] = int(v.size - finite.size)  # runs that diverged
        out["max"] = math.inf
    return out


def point_label(c: Campaign, point: int) -> str:
    p = c.grid_points()[point]
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in p.items()) or "plan"


def group_key(c: Campaign, row: dict[str, Any]) -> str:
    return row["case"] if not c.grids else f"{row['case']} | {point_label(c, row['point'])}"


def _statistic(crit: Any, rows: list[dict[str, Any]]) -> float | None:
    if not rows:
        return None
    if crit.statistic == "yield":
        return sum(_passed(r) for r in rows) / len(rows)
    s = stats([r.get(crit.metric) for r in rows])
    return s.get(crit.statistic)


def judge_group(c: Campaign, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for cc in c.campaign_criteria:
        value = _statistic(cc, rows)
        if value is None:
            outcome = CriterionOutcome.NOT_MEASURED
        elif not math.isfinite(value):
            outcome = CriterionOutcome.FAIL
        else:
            outcome = cc.as_criterion().judge({cc.label: value}).outcome
        out.append({"criterion": cc.label, "min": cc.min, "max": cc.max, "value": value, "outcome": outcome.value,
                    "description": cc.description})
    return out


def _figures(c: Campaign, rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    return {"n_runs": n, "yield": (sum(_passed(r) for r in rows) / n) if n else None,
            "verdicts": {v.value: sum(r["verdict"] == v.value for r in rows) for v in RunOutcome},
            "metrics": {m: stats([r.get(m) for r in rows]) for m in c.metrics}}


def worst(c: Campaign, rows: list[dict[str, Any]], n: int) -> list[dict[str, Any]]:
    """Failed runs first, then by distance to the key criterion's limit (a diverged run is the worst)."""

    def order(r: dict[str, Any]) -> tuple[int, float, int]:
        return (1 if _passed(r) else 0, -c.badness(r), r["run"])

    names = [v.name for v in c.variables]
    return [{"rank": i + 1, "run": r["run"], "case": r["case"], "point": r["point"], "draw": r["draw"], "seed": r["seed"],
             "parameters": {k: r.get(k) for k in names if r.get(k) is not None}, "metric": c.key_metric(r["case"]),
             "value": r.get(c.key_metric(r["case"])), "of_limit": c.badness(r), "verdict": r["verdict"],
             "error": r["error"]} for i, r in enumerate(sorted(rows, key=order)[:n])]


def paired(c: Campaign, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """rank_by as a change (%) from a reference run with the same draw: the compare_to case, or in a
    one-at-a-time grid the plan's own point (point 0) of the same case."""
    index = {(r["case"], r["point"], r["draw"]): r for r in rows}
    out: dict[str, Any] = {}

    def change(r: dict[str, Any], base: dict[str, Any] | None) -> float | None:
        m = c.key_metric(r["case"])
        a, b = r.get(m), (base or {}).get(m)
        if a is None or b is None or not b or not math.isfinite(a) or not math.isfinite(b):
            return None
        return 100.0 * (a / b - 1.0)

    groups: dict[str, list[tuple[dict[str, Any], float | None, bool]]] = {}
    for r in rows:
        if c.compare_to and r["case"] != c.compare_to:
            base = index.get((c.compare_to, r["point"], r["draw"]))
            groups.setdefault(f"{group_key(c, r)} vs {c.compare_to}", []).append(
                (r, change(r, base), bool(base) and _passed(r) and _passed(base)))
        if c.grid_mode == "one-at-a-time" and r["point"] != 0:
            base = index.get((r["case"], 0, r["draw"]))
            groups.setdefault(f"{r['case']} | {point_label(c, r['point'])} vs plan", []).append(
                (r, change(r, base), bool(base) and _passed(r) and _passed(base)))
    for key, items in groups.items():
        ch = [x for _, x, _ in items]
        out[key] = {"metric": c.key_metric(items[0][0]["case"]), "change_pct": stats(ch), "n": len(items),
                    "both_passed": sum(ok for _, _, ok in items)}
    return out


def paired_rows(c: Campaign, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per draw: the compare_to case's rank_by, each other case's, the change, and both verdicts."""
    if not c.compare_to:
        return []
    index = {(r["case"], r["point"], r["draw"]): r for r in rows}
    out = []
    for r in rows:
        base = index.get((c.compare_to, r["point"], r["draw"]))
        if r["case"] == c.compare_to or base is None:
            continue
        m = c.key_metric(r["case"])
        a, b = r.get(m), base.get(m)
        ch = 100.0 * (a / b - 1.0) if a is not None and b and math.isfinite(a) and math.isfinite(b) else None
        out.append({"draw": r["draw"], "point": r["point"], "case": r["case"], "metric": m, c.compare_to: b, "value": a,
                    "change_pct": ch, "both_passed": _passed(r) and _passed(base),
                    **{v.name: r.get(v.name) for v in c.variables}})
    return out


def summarise(c: Campaign, rows: list[dict[str, Any]], planned: int) -> dict[str, Any]:
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(group_key(c, r), []).append(r)
    group_out = {}
    outcomes: list[CriterionOutcome] = []
    for key, g in groups.items():
        judged = judge_group(c, g)
        outcomes += [CriterionOutcome(j["outcome"]) for j in judged]
        group_out[key] = {**_figures(c, g), "campaign_criteria": judged}
    invalid = any(r["verdict"] == RunOutcome.INVALID.value for r in rows) or len(rows) < planned
    verdict = run_outcome(outcomes, bench_failed=invalid)
    return {"name": c.name, "n_runs": len(rows), "n_planned": planned, **_figures(c, rows), "groups": group_out,
            "verdict": verdict.value, "key_metrics": {x.name: c.key_metric(x.name) for x in c.cases},
            "worst": worst(c, rows, max(c.worst, 1)),
            "paired": paired(c, rows)}
