"""hil-bench schema: the plans' JSON Schema, every table typed (controller, each reference kind,
demand, perturbation names, metric names, presets) with each key's meaning, default and unit
("x-unit"): for an editor's completion and checks, and for the docs site's plans reference."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("schema", help="print the JSON Schema of a test plan: every key's type, default, unit and meaning",
                       description="The JSON Schema (draft 2020-12) of a test plan: each key with its type, default, "
                       "unit (\"x-unit\") and meaning; each reference kind ($defs Reference_<kind>), the controller's "
                       "kinds, presets and gains, the perturbation names (factors on the plant preset's parameters) "
                       "and the metric names a criterion may judge. Values beyond the plant's range, the motor's "
                       "speed or a metric's unit are refused when the plan loads (exit 2).")
    p.add_argument("--output", type=Path, help="write it to this file instead of standard output")
    p.add_argument("--json", action="store_true", help="JSON (the only format; accepted for symmetry with "
                   "`hil-bench metrics --json`)")


def run(args: argparse.Namespace) -> int:
    from bench.plans.schema import json_schema

    text = json.dumps(json_schema(), indent=2) + "\n"
    if args.output:
        args.output.write_text(text)
    else:
        print(text, end="")
    return 0
