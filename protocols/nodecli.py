"""The command line every node shares: one parent parser for the flags a plant, a controller or a
firmware port's own harness all take, and the `run` parsing and error exit around them. The bench
renders one launch description per node as this argv, for a process or for a thread."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path

from protocols.exits import NodeExit
from protocols.realtime import SPIN_MIN_CPUS, SPIN_US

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
