"""The command line every node shares: one parent parser for the flags a plant, a controller or a
firmware port's own harness all take, and the `run` parsing and error exit around them. The bench
renders one launch description per node as this argv, for a process or for a thread."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocols.exits import NodeExit
from protocols.runtime.realtime import SPIN_MIN_CPUS, SPIN_US

TRANSPORT_HELP = ("auto | socketcan[:CH] | isolated[:GROUP[:PORT]] | virtual[:CH] | can:INTERFACE:CHANNEL[:BITRATE] "
                  "(default: auto)")


def node_flags(sysid: int, duration_help: str) -> argparse.ArgumentParser:
    """The shared flags as a parent parser (`add_parser(..., parents=[node_flags(...)])`)."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--transport", default="auto", help=TRANSPORT_HELP)
    p.add_argument("--duration", type=float, default=0.0, help=duration_help)
    p.add_argument("--mavlink", default="", help="ground station address HOST:PORT (udpout); empty = none")
    p.add_argument("--sysid", type=int, default=sysid, help=f"MAVLink system id (default {sysid})")
    p.add_argument("--supervisor-timeout", type=float, default=3.0,
                   help="the ground station's heartbeat lost this long: stop driving (0 = ignore; default 3)")
    p.add_argument("--report", type=Path, help="write counters as JSON here at exit")
    p.add_argument("--first-sample", type=int, default=0, metavar="N",
                   help="the plant's first sample (default 0): the 16-bit counter is unwrapped from it; "
                   "--events and --duration stay relative to it")
    p.add_argument("--events", default="", help="scheduled events as a JSON list (what hil-bench passes; see "
                   "protocols/schedule.py), applied at their sample index")
    p.add_argument("--allow-lan", action="store_true", help="let udp_multicast run outside a private namespace")
    p.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority (needs privileges; default off)")
    p.add_argument("--mlock", action="store_true", help="mlockall the process (needs privileges; default off)")
    p.add_argument("--spin-us", type=float, default=0.0, metavar="US",
                   help=f"lockstep under SCHED_FIFO or SCHED_RR: poll the bus this long before sleeping (default 0 = "
                   f"off; hil-bench asks for {SPIN_US} on {SPIN_MIN_CPUS} CPUs or more; refused under normal "
                   "scheduling and on one CPU, where it slows the step)")
    p.add_argument("--cpus", default="", help="run the loop on these CPUs, a taskset list such as 1 or 0-1, "
                   "applied once started up (default: where the kernel puts it)")
    return p


def parse_run(prog: str, add_run: Callable[[argparse._SubParsersAction], None], argv: list[str]) -> argparse.Namespace:
    """The `run` command line alone (what the bench renders a launch description as)."""
    parser = argparse.ArgumentParser(prog=prog)
    add_run(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(["run", *argv])


@dataclass
class Launched:
    """A node wired to its bus and ground station, not yet running (what a node's `launch` returns)."""

    node: Any
    bus: Any
    link: Any
    runner: Any
    args: argparse.Namespace


def open_bus(node: Any, args: argparse.Namespace, error: type[Exception], in_process: bool) -> tuple[Any, str]:
    """The node's bus from --transport (auto resolved), filtered to the IDs the node sends and hears,
    and the line that says which; a transport that cannot be opened is `error` with the reason."""
    from protocols.errors import ProtocolError
    from protocols.runtime import transport

    try:
        spec, why = transport.resolve_auto(transport.parse(args.transport))
        if spec.in_process_only and not in_process:
            raise error("transport virtual is in-process only; use it through hil-bench")
        bus = transport.open_node_bus(spec, node.own_ids, node.listen_ids, args.allow_lan)
    except ProtocolError as exc:
        raise error(str(exc)) from exc
    return bus, f"transport {spec} ({why})"


def run_standalone(name: str, args: argparse.Namespace, launch: Callable[..., Launched],
                   serve: Callable[[Launched], int]) -> int:
    """`python -m NODE run`: stop on SIGINT/SIGTERM, launch, take the real-time settings asked for
    (each line said on stderr), serve until stopped."""
    from protocols.runtime.realtime import StopFlag, try_realtime

    stop = StopFlag()
    stop.install()
    launched = launch(args, stop)
    for line in try_realtime(args.fifo, args.mlock, args.cpus):
        print(f"{name}: {line}", file=sys.stderr)
    return int(serve(launched))


def exit_on_error(name: str, error: type[Exception], body: Callable[[], int]) -> int:
    """The node's exit status: body's, or USAGE with a one-line message for the package's own error."""
    try:
        return body()
    except error as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return int(NodeExit.USAGE)


def leave(code: int) -> None:
    """End a node's process with `code` once its report is written and its buses closed, without
    the interpreter's teardown: unloading numba and llvmlite took 0.45 s of every node's exit,
    which the bench waits for at the end of every run. Only for `python -m NODE`, never in-process."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(int(code))
