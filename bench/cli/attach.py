"""hil-bench attach RUN -- CMD...: run a third-party CAN tool on a live session's bus.

An isolated session's bus lives in a private network namespace: the session records its pid
and namespace in `bus.json` in its run folder, and `attach` enters that namespace with
nsenter before running the tool, with python-can's `CAN_CONFIG` (and CAN_INTERFACE /
CAN_CHANNEL) set to the session's bus so python-can tools need no options, e.g.

    hil-bench attach runs/<id> -- python -m can.logger -f extra.log
    hil-bench attach runs/<id> -- python -m can.viewer
    hil-bench attach runs/<id> -- cantools monitor protocols/eha.dbc

A SocketCAN session's bus is the host's interface: the tool runs as is, with the same
variables. A `virtual` bus exists only inside the supervisor process: no tool can attach.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from bench.core.attach import attach_argv, live_info
from bench.errors import BenchError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("attach", help="run a CAN tool (python -m can.logger, can.viewer, cantools monitor ...) "
                                      "on a live session's bus, inside its network namespace")
    p.add_argument("run", type=Path, help="the live session's run folder (runs/<id>)")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- then the tool and its arguments")


def run(args: argparse.Namespace) -> int:
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        raise BenchError("attach: expected a command after --, got none")
    info = live_info(args.run)
    cfg = info["can_config"]
    env = dict(os.environ, CAN_CONFIG=json.dumps(cfg), CAN_INTERFACE=str(cfg["interface"]),
               CAN_CHANNEL=str(cfg["channel"]))
    print(f"hil-bench attach: {info['transport']} (CAN_CONFIG={env['CAN_CONFIG']})", file=sys.stderr)
    return subprocess.run(attach_argv(info, command), env=env).returncode
