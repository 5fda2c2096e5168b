"""hil-bench run PLAN: one HIL session and its verdict table.

Exits as bench/core/outcomes.py says: 0 PASS or MARGINAL, 1 FAIL, 2 a usage or plan error, 3 INVALID
(the bench itself failed, or a criterion was not measured).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from bench.cli import _realtime
from bench.cli.show import print_summary
from bench.plans import plan as plan_mod

if TYPE_CHECKING:
    from protocols.runtime.transport import TransportSpec

DEFAULT_RUNS = Path("runs")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a test plan (a TOML file, a plan name, or a run's record.json)")
    p.add_argument("plan", help="plans/NAME.toml, NAME (from plans/), or runs/<id>/record.json to repeat a run")
    p.add_argument("--runs-dir", type=Path, default=DEFAULT_RUNS, help="where run folders go (default: runs/)")
    p.add_argument("--duration", type=float, help="override the plan's duration in seconds")
    p.add_argument("--transport", help="override the plan's transport (auto, socketcan[:CH], isolated, virtual, can:...; "
                                       "may end in python-can bus options, e.g. ,bitrate=500000,fd=true)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true",
                   help="report.html without its signal plots (seconds saved per run; `hil-bench report RUN` draws them)")
    p.add_argument("--first-sample", type=int, metavar="N", help="override the plan's first_sample: the plant's "
                   "sample counter starts at N (e.g. near 2**32, to cross the counters' wrap points in a short run)")
    p.add_argument("--live", nargs="?", const="spawn", default="", metavar="URL",
                   help="also stream to a Rerun viewer while the run goes: alone, spawn one; with a URL, connect to "
                        "it (e.g. rerun+http://127.0.0.1:9876/proxy). Off by default; recording.rrd is written anyway. "
                        "On the isolated transport the bench runs in a private network namespace, so a viewer "
                        "outside it is not reachable at 127.0.0.1: let the bench spawn one")
    _realtime.add_argument(p)
    from protocols.runtime.transport import config

    config.add_bus_arguments(p)


def shown(spec: TransportSpec) -> str:
    """The transport as the session will use it: a bus the session makes private gets its own port or channel
    there (the run line and bus.json say which), so it is not named here."""
    if spec.private(0, "-") == spec:
        return str(spec)
    return f"{spec.kind} ({'a port' if spec.kind == 'isolated' else 'a channel'} of its own for this run)"


def run(args: argparse.Namespace) -> int:
    from bench.cli._transport import enter
    from protocols.runtime.transport import config

    plan = plan_mod.load(args.plan)
    # command line > plan > python-can's configuration; the result is frozen into the run's record
    resolved, sources = config.resolve(args.transport, config.cli_options(args), plan.transport)
    table, said = _realtime.choose(args.realtime, plan.realtime, external=plan.external)
    plan = plan.with_overrides(args.duration, str(resolved), args.first_sample, realtime=table)
    spec, why = enter(plan.transport)
    if sources:
        print("hil-bench: bus settings from " + ", ".join(f"{k}: {v}" for k, v in sources.items()))
    print(f"hil-bench: {said}")
    from bench.session import Session

    print(f"hil-bench: plan {plan.name}: {plan.mode}, {plan.duration_s:g} s, transport {shown(spec)} ({why})")
    from bench.session import outputs

    record = Session(plan, args.runs_dir, progress=not args.quiet, live=args.live,
                     outputs=outputs.WRITERS_WITHOUT_PLOTS if args.no_plots else None).run()
    print_summary(record.run_dir)
    return int(record.exit_code)
