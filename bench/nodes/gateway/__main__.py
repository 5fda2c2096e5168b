"""`python -m bench.nodes.gateway run`: the bench's fault-insertion unit as a node, launched, served
and stopped the way the plant and the controller are (protocols.runtime.nodecli)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from protocols.errors import ProtocolError
from protocols.runtime.nodecli import Launched, exit_on_error, leave, run_standalone
from protocols.runtime.nodecli import parse_run as _parse_run

PROG = "python -m bench.nodes.gateway"


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="join the plant's bus and the controller's, applying the scheduled bus faults")
    p.add_argument("--plant-side", required=True, help="transport of the plant's bus")
    p.add_argument("--controller-side", required=True, help="transport of the controller's bus")
    p.add_argument("--events", default="", help="scheduled events as JSON (bus faults are taken)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault generator (the plan's seed)")
    p.add_argument("--first-sample", type=int, default=0, metavar="N",
                   help="the plant's first sample: the 16-bit counter is unwrapped from it; --events stay relative")
    p.add_argument("--report", type=Path, help="counters as JSON, written at exit")
    p.add_argument("--ready", type=Path, help="touch this file when both buses are open")
    p.add_argument("--allow-lan", action="store_true", help="let udp_multicast run outside a private namespace")
    p.add_argument("--cpus", default="", help="run the forwarding loop on these CPUs (taskset list; default: "
                   "where the kernel puts it)")
    p.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority (0 = off): the gateway is in the nodes' "
                   "real-time path, so it runs at their priority when they have one")
    p.add_argument("--mlock", action="store_true", help="mlockall the process (needs privileges; default off)")


def parse_run(argv: list[str]) -> argparse.Namespace:
    return _parse_run(PROG, _add_run, argv)


def launch(args: argparse.Namespace, stop: Any = None, in_process: bool = False) -> Launched:
    """Both buses open and the schedule loaded: the same for a process and a thread of the bench.
    A process also stops when its parent (the supervisor, or its fork server) is gone."""
    from bench.nodes.gateway.forwarder import Gateway
    from protocols.runtime import transport
    from protocols.schedule import Schedule

    plant_side, controller_side = transport.parse(args.plant_side), transport.parse(args.controller_side)
    a = transport.open_bus(plant_side, allow_lan=args.allow_lan)
    b = transport.open_bus(controller_side, allow_lan=args.allow_lan)
    gw = Gateway(a, b, Schedule.from_json(args.events, "bus"), args.seed, echoes=transport.echoes_own_frames(plant_side),
                 first_sample=args.first_sample, stop=stop)
    args.parent = None if in_process else os.getppid()
    return Launched(node=gw, bus=(a, b), link=None, runner=gw, args=args)


def serve(launched: Launched) -> int:
    gw, args = launched.node, launched.args
    if args.ready:  # both buses are open: frames sent from now on are forwarded
        args.ready.write_text("ready\n")
    gw.serve(args.report, parent=args.parent)
    for bus in launched.bus:
        bus.shutdown()
    print(f"gateway: stopped ({gw.stop.reason}); {json.dumps(gw.report()['sides'])}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__)
    _add_run(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return exit_on_error("gateway", ProtocolError, lambda: run_standalone("gateway", args, launch, serve))


if __name__ == "__main__":
    leave(main())
