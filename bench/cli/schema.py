"""hil-bench schema: the plans' JSON Schema, for an editor's completion and checks of plans/*.toml."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("schema", help="print the JSON Schema of a test plan (for editors)")
    p.add_argument("--output", type=Path, help="write it to this file instead of standard output")


def run(args: argparse.Namespace) -> int:
    from bench.planschema import json_schema

    text = json.dumps(json_schema(), indent=2) + "\n"
    if args.output:
        args.output.write_text(text)
    else:
        print(text, end="")
    return 0
