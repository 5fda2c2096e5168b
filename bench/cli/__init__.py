"""`hil-bench`: the command line of the bench, one module per subcommand (as cantools does)."""

from __future__ import annotations

import argparse
import importlib
import sys

from bench.core.outcomes import ExitCode
from bench.errors import BenchError

SUBCOMMANDS = ("run", "list", "show", "view", "replay", "compare", "export", "reproduce", "bench", "soak", "schema",
               "attach", "campaign", "report", "metrics", "conform", "identify")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hil-bench", description="EHA hardware-in-the-loop bench")
    sub = parser.add_subparsers(dest="subcommand", required=True)
    modules = {}
    for name in SUBCOMMANDS:
        mod = importlib.import_module(f"bench.cli.{name}")
        mod.add_parser(sub)
        modules[name] = mod
    args = parser.parse_args(argv)
    try:
        return int(modules[args.subcommand].run(args) or 0)
    except BenchError as exc:
        print(f"hil-bench: error: {exc}", file=sys.stderr)
        return int(ExitCode.USAGE)
    except KeyboardInterrupt:
        print("hil-bench: interrupted", file=sys.stderr)
        return 130
