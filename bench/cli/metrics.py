"""hil-bench metrics: every declared metric, its unit, the modes that produce it, what it measures
and how it is computed; `--json` for tools (the docs site's metrics page is generated from it)."""

from __future__ import annotations

import argparse
import json
import textwrap


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("metrics", help="list every metric a criterion may judge (name, unit, modes, meaning, how)",
                       description="Every declared metric. Numbers can be judged by a plan's [[criteria]], written in "
                       "the metric's unit (units are not converted); tables (per source, frame or process) are "
                       "recorded in summary.json only. A metric a run's mode or plan does not produce is "
                       "NOT_MEASURED; a plan judging one its mode never produces is refused at load.")
    p.add_argument("--json", action="store_true", help="the declarations as a JSON list (name, units, kind, modes, "
                   "needs, description, how, judgeable)")
    p.add_argument("--filter", metavar="TEXT", default="", help="only metrics whose name contains TEXT")


def run(args: argparse.Namespace) -> int:
    from bench.judging.metrics import catalog

    entries = [m for m in catalog() if args.filter in m["name"]]
    if args.json:
        print(json.dumps(entries, indent=2))
        return 0
    for title, group in (("Numbers (a criterion may judge them)", [m for m in entries if m["judgeable"]]),
                         ("Tables and texts (recorded, not judged)", [m for m in entries if not m["judgeable"]])):
        if not group:
            continue
        print(f"{title}:\n")
        for m in group:
            where = "/".join(m["modes"]) + (f"; needs {m['needs']}" if m["needs"] else "")
            print(f"  {m['name']}  [{m['units'] or '-'}]  ({where})")
            for line in textwrap.wrap(m["description"] + (f". How: {m['how']}" if m["how"] else ""), 96):
                print(f"      {line}")
        print()
    return 0
