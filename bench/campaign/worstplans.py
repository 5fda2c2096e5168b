"""The worst runs as plans: worst-1.toml ... that `hil-bench run` repeats as HIL sessions over the bus.

A plan names a plant preset and perturbation factors; a run that drew plant or sensor values
gets its own preset file beside the plan (worst-1.plant.toml, every parameter written out), so
the session's plant is the in-process one bit for bit.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

from bench.campaign.spec import Campaign
from bench.campaign.variables import apply

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items() if x is not None) + " }"
    raise TypeError(f"toml: cannot write {type(v).__name__} {v!r}")


def dumps(d: dict[str, Any]) -> str:
    """TOML for a plan-shaped mapping: scalars, tables of scalars or inline tables, arrays of tables."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in d.items()
             if v is not None and not isinstance(v, dict) and not (isinstance(v, list) and v and isinstance(v[0], dict))]
    for k, v in d.items():
        if isinstance(v, dict):
            lines += ["", f"[{_key(k)}]", *(f"{_key(a)} = {_value(b)}" for a, b in v.items() if b is not None)]
    for k, v in d.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines += ["", f"[[{_key(k)}]]", *(f"{_key(a)} = {_value(b)}" for a, b in item.items() if b is not None)]
    return "\n".join(lines) + "\n"


def plan_for(c: Campaign, row: dict[str, Any], name: str, folder: Path) -> dict[str, Any]:
    """The plan of one run: the case's plan with the run's values, duration and noise seed, lockstep over the bus."""
    case = c.case(row["case"])
    plan = case.load_plan()
    names = {v.name for v in c.variables}
    values = {k: row[k] for k in names if row.get(k) is not None}
    plant, cfg, ref = apply(plan, values, c.variables)
    d = dict(case.plan)
    key = c.key_metric(row["case"])
    d.update(name=name, mode="lockstep", transport="auto", duration_s=c.duration_s, seed=int(row["seed"]),
             description=f"campaign {c.name}, run {row['run']} ({row['case']}, draw {row['draw']}): "
                         f"{key} {row.get(key)!r} in-process, verdict {row['verdict']}")
    plant_section = dict(d["plant"])
    if any(n.split(".")[0] in ("plant", "sensors") for n in values):
        preset = folder / f"{name}.plant.toml"
        params = plant.to_dict()
        sensors = params.pop("sensors")
        preset.write_text("# every parameter of the run's plant, written by hil-bench campaign\n"
                          + dumps({"base": "seed-table1", **params, "sensors": sensors}))
        plant_section.update(preset=str(preset.resolve()), perturbation={})
    else:
        plant_section["perturbation"] = {k: v for k, v in {**plan.plant.perturbation, **{
            n.split(".", 1)[1]: values[n] for n in values if n.startswith("perturbation.")}}.items()}
    d["plant"] = plant_section
    ctrl = dict(d["controller"])
    for n in values:
        if n.startswith("controller."):
            key = n.split(".", 1)[1]
            ctrl[key] = getattr(cfg, key)
    d["controller"] = ctrl
    d["reference"] = ref
    d["criteria"] = [{k: getattr(cr, k) for k in ("metric", "min", "max", "marginal", "units", "description")}
                     for cr in case.criteria]
    d.pop("events", None)
    for k in ("demand", "realtime", "cpus"):
        if not d.get(k):
            d.pop(k, None)
    return d


def write(c: Campaign, worst: list[dict[str, Any]], rows: list[dict[str, Any]], folder: Path) -> list[Path]:
    by_run = {r["run"]: r for r in rows}
    paths = []
    for w in worst[: c.worst]:
        name = f"worst-{w['rank']}"
        d = plan_for(c, by_run[w["run"]], f"{c.name}-{name}", folder)
        path = folder / f"{name}.toml"
        path.write_text(f"# worst run {w['rank']} of campaign {c.name}; repeat with: hil-bench run {path}\n" + dumps(d))
        paths.append(path)
    return paths
