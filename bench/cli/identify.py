"""hil-bench identify RUN_OR_LOG [...] --out PRESET.toml: fit the emulator's plant to a rig's CAN logs.

Reads each run folder's can.blf / can.log / can.asc (or a BLF, ASC or candump .log file), fits the
plant's uncertain parameters by simulating its own model against the logged motor-speed commands,
prints each estimate with its 95% interval and whether the data identify it, the held-out fit,
and writes the preset (`[plant] preset = "PRESET.toml"` runs it) and an HTML report beside it.
Nothing is written when the input is refused.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="fit the plant emulator to a rig's CAN logs: a preset with intervals",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", nargs="+", type=Path, metavar="RUN_OR_LOG", help="run folders or .blf/.asc/.log files")
    p.add_argument("--out", type=Path, required=True, help="the preset to write (TOML)")
    p.add_argument("--report", type=Path, help="the identification's HTML report (default: beside --out)")
    p.add_argument("--base", default="realistic",
                   help="the preset with the datasheet's fixed parameters and the fit's start (default: realistic)")
    p.add_argument("--validate", type=Path, action="append", default=[], metavar="LOG",
                   help="validate on this log instead of each log's tail (repeatable)")
    p.add_argument("--holdout", type=float, default=0.25, help="fraction of each log held out (default 0.25)")
    p.add_argument("--free", help="comma-separated parameters to fit (default: by the signals the logs carry)")
    p.add_argument("--delay", type=int, help="command delay in samples (default: estimated, 0-2)")
    p.add_argument("--start-position", type=float, default=0.0, help="true piston position at the log's start, m "
                   "(the LVDT offset is identified against it; the bench's plant starts at 0)")
    p.add_argument("--rate-hz", type=float, default=1000.0, help="the LVDT sample rate (default 1000)")
    p.add_argument("--substeps", type=int, default=10, help="integration substeps per sample (the plant's)")
    p.add_argument("--dbc", type=Path, help="the rig's DBC, when it does not speak protocols/eha.dbc")
    p.add_argument("--map", action="append", default=[], metavar="ROLE=MSG.SIGNAL[*SCALE]",
                   help="which signal carries a role (position, position_sample, command, command_echo, "
                        "command_enable, speed, speed_sample, pressure_a, pressure_b); with --dbc")
    p.add_argument("--json", action="store_true", help="print the estimates as JSON")


def run(args: argparse.Namespace) -> int:
    from bench.tools.identify import fit, output
    from bench.tools.identify.errors import IdentifyError
    from bench.tools.identify.logs import SignalMap, read_log
    from plant_emulator.errors import ParameterError
    from plant_emulator.params import load_preset

    if not 0.05 <= args.holdout <= 0.5:
        raise IdentifyError(f"--holdout: expected 0.05 to 0.5, got {args.holdout}")
    try:
        base = load_preset(args.base)
    except ParameterError as exc:
        raise IdentifyError(f"--base: {exc}") from None
    signals = SignalMap.parse(args.dbc, args.map)
    logs = [read_log(p, signals, args.rate_hz) for p in args.logs]
    validate = [read_log(p, signals, args.rate_hz) for p in args.validate] or None
    free = tuple(n.strip() for n in args.free.split(",") if n.strip()) if args.free else None
    settings = fit.FitSettings(free=free, holdout=args.holdout, delay=args.delay, substeps=args.substeps,
                               start_position_m=args.start_position)
    res = fit.fit(logs, base, settings, validate)
    base_ref = str(Path(args.base).resolve()) if args.base.endswith(".toml") else args.base
    output.write_atomic(args.out, output.preset_text(res, base_ref))
    report = args.report or args.out.with_suffix(".report.html")
    output.write_atomic(report, output.report_html(res))
    if args.json:
        print(json.dumps({"estimates": [e.__dict__ for e in res.estimates], "delay": res.delay,
                          "validation": [v.__dict__ for v in res.validation], "preset": str(args.out),
                          "report": str(report), "seconds": res.seconds, "simulations": res.simulations}))
    else:
        print("\n".join(output.summary_lines(res)))
        print(f"wrote {args.out} and {report}")
    return 0
