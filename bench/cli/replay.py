"""hil-bench replay RUN: feed a run's LVDT frames to a controller open-loop, compare its commands."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.cli.show import resolve_run
from bench.errors import BenchError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="replay a run's LVDT frames into a controller and compare the commands",
                       description=__doc__)
    p.add_argument("run", help="a run folder (runs/<id>) or its id")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="change a controller config field for the replay, e.g. kr=35 (repeatable)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    from bench.tools.replay import replay
    from protocols.runtime.assignments import parse_numbers

    try:
        overrides = parse_numbers(args.set, "--set")
    except ValueError as exc:
        raise BenchError(str(exc)) from None
    res = replay(resolve_run(args.run, args.runs_dir), overrides)
    if args.json:
        print(json.dumps(res.as_dict()))
    else:
        print(f"LVDT frames replayed {res.lvdt_frames}, commands compared {res.commands_compared}")
        print(f"command difference: max {res.max_abs_diff:.6g} rad/s, RMS {res.rms_diff:.6g} rad/s (LSB {res.lsb:g})")
        print("identical to the recording" if res.first_mismatch is None
              else f"first difference beyond one LSB at sample {res.first_mismatch}")
    return 0 if res.first_mismatch is None or overrides else 1
