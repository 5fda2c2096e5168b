"""hil-bench campaign CAMPAIGN.toml: Monte Carlo draws and grids over a plan on the compiled in-process path.

A local process pool by default (every core), a Dask cluster with --cluster ADDRESS. The folder
<runs-dir>/<UTC>-campaign-<name>/ gets runs.csv (appended as runs finish), campaign.json,
report.html, plots, and for each of the worst runs worst-N.toml (a plan `hil-bench run` repeats
as a HIL session) with <name>-worst-N.plant.toml beside it where the run drew plant values
(every parameter written out). --resume DIR finishes an interrupted campaign. Exit 0 when every
campaign criterion holds, 1 when one fails, 3 when runs are missing or the bench failed.

In the campaign file, a case's `plan` is a plan name (from plans/) or a .toml path; a relative
path is looked up beside the campaign file first, then from the current folder. Under
[vary.plant] and [vary.sensors], `relative = true` makes the drawn value a factor on the case
plan's own value (the preset's value times the plan's perturbation factor); without it the drawn
value replaces that value. A [vary.perturbation] value replaces the plan's factor for that name.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bench.errors import BenchError, PlanError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("campaign", help="Monte Carlo and parameter sweeps of a plan on the in-process path",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("campaign", nargs="?", help="plans/campaigns/NAME.toml, a .toml path, or NAME (from plans/campaigns/); "
                   "the plan paths in it are relative to its own folder")
    p.add_argument("--runs", type=int, help="override the number of draws (per case and grid point)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where the campaign folder goes (default: runs/)")
    p.add_argument("--workers", type=int, default=0, help="local pool size (default: every core)")
    p.add_argument("--resume", type=Path, metavar="DIR", help="finish the interrupted campaign in this folder")
    p.add_argument("--cluster", default="", metavar="ADDRESS",
                   help="run on the Dask scheduler at ADDRESS (e.g. tcp://127.0.0.1:8786); needs the cluster extra")
    p.add_argument("--confirm-worst", type=int, default=0, metavar="N",
                   help="re-run the N worst runs as HIL sessions over the bus in lockstep and say whether they agree")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--benchmark", action="store_true",
                   help="measure campaign throughput instead (1,000 runs of the realistic 40 s scenario, 1 vs 2 workers, "
                        "local pool vs a loopback Dask cluster) and save the figures")


def run(args: argparse.Namespace) -> int:
    from bench.campaign import folder as folder_mod
    from bench.campaign import spec
    from bench.campaign.engines import get_engine
    from bench.core.outcomes import RunOutcome, exit_code

    if args.benchmark:
        from bench.campaign import timing

        return timing.main(args)
    if (args.campaign is None) == (args.resume is None):
        raise PlanError("campaign: expected a campaign file, or --resume DIR (not both)")
    if args.workers < 0 or (args.confirm_worst or 0) < 0:
        raise PlanError("--workers, --confirm-worst: expected >= 0")
    if args.resume:
        if args.runs is not None:
            raise PlanError("--runs: a resumed campaign keeps its own number of runs")
        c = folder_mod.load_folder(args.resume)
        out = args.resume
    else:
        c = spec.load(args.campaign)
        if args.runs is not None:
            c = c.with_runs(args.runs)
        out = folder_mod.new_folder(args.runs_dir, c)
    if args.confirm_worst > c.worst:
        raise PlanError(f"--confirm-worst: expected at most the campaign's worst = {c.worst}, got {args.confirm_worst}")
    engine = get_engine("dask" if args.cluster else "local", workers=args.workers, address=args.cluster)
    from bench.campaign.sampling import expand

    print(f"hil-bench: campaign {c.name}: {len(expand(c))} runs ({len(c.cases)} cases), {c.duration_s:g} s each, "
          f"engine {engine.name}{' at ' + args.cluster if args.cluster else ''}, folder {out}")
    doc = folder_mod.execute(c, out, engine, progress=not args.quiet)
    print(format_summary(doc))
    if args.confirm_worst:
        from bench.campaign.confirm import confirm

        doc["confirm_worst"] = confirm(doc["worst"], [Path(p) for p in doc["worst_plans"]][: args.confirm_worst],
                                       out / "sessions")
        (out / folder_mod.CAMPAIGN_JSON).write_text(json.dumps(doc, indent=2, default=str))
        for e in doc["confirm_worst"]:
            bus = e.get("bus", {})
            print(f"worst-{e['rank']}: in-process {e['metric']} {e['inprocess']['value']!r} {e['inprocess']['verdict']}, "
                  f"bus {bus.get('value')!r} {bus.get('verdict')} -> {'agrees' if e['agrees'] else 'DIFFERS'}"
                  f"{' (' + e['error'] + ')' if e.get('error') else ''}")
    from bench.report.campaign import render_campaign_report

    try:
        report = render_campaign_report(out).name
    except BenchError as exc:  # no run finished: the campaign's own exit code says so
        report = f"no report.html ({exc})"
    plans = [Path(p).name for p in doc.get("worst_plans", [])]
    worst = ", ".join(plans[:2]) + (", ..." if len(plans) > 2 else "")
    print(f"saved {out}/: runs.csv, campaign.json, {report}, plots"
          + (f", the worst runs' plans {worst} (with {c.name}-worst-N.plant.toml where a run drew plant values)"
             if worst else ""))
    return int(exit_code(RunOutcome(doc["verdict"])))


def _num(v: Any) -> str:
    return "-" if v is None else f"{v:.4g}"


def format_summary(doc: dict[str, Any]) -> str:
    lines = [f"campaign {doc['name']}: {doc['n_runs']}/{doc['n_planned']} runs, {doc['state']}, engine {doc['engine']} "
             f"x{doc['workers']}, {_num(doc['this_session']['runs_per_s'])} runs/s; verdict {doc['verdict']}",
             "| group | runs | yield | metric | p50 | p95 | max | campaign criteria |", "|---|---|---|---|---|---|---|---|"]
    for key, g in doc["groups"].items():
        m = doc["key_metrics"][key.split(" | ")[0]]
        s = g["metrics"].get(m, {})
        crit = "; ".join(f"{j['criterion']} {_num(j['value'])} {j['outcome']}" for j in g["campaign_criteria"]) or "-"
        y = "-" if g["yield"] is None else f"{100 * g['yield']:.1f}%"
        lines.append(f"| {key} | {g['n_runs']} | {y} | {m} | {_num(s.get('p50'))} | {_num(s.get('p95'))} | {_num(s.get('max'))} "
                     f"| {crit} |")
    for key, p in doc.get("paired", {}).items():
        ch = p["change_pct"]
        lines.append(f"{key}: {p['metric']} change p50 {_num(ch.get('p50'))}%, "
                     f"min {_num(ch.get('min'))}%, max {_num(ch.get('max'))}%")
    for w in doc["worst"][:3]:
        lines.append(f"worst {w['rank']}: run {w['run']} ({w['case']}) {w['metric']} {_num(w['value'])} {w['verdict']} "
                     f"{w['parameters']}")
    return "\n".join(lines)
