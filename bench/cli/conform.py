"""hil-bench conform --external controller|plant --transport T: the device contract checked
clause by clause against whatever device is on the bus (docs/devices.md).

Exits 0 when every clause passes (or does not apply), 1 when any fails (the device's fault),
2 on a usage error (a bus nobody else can join, a bad transport).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bench.core.outcomes import ExitCode
from bench.errors import BenchError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("conform", help="check a device on the bus against the device contract (docs/devices.md)")
    p.add_argument("--external", required=True, choices=["controller", "plant"], help="the side the device takes")
    p.add_argument("--transport", required=True,
                   help="the device's bus: socketcan:vcan0, can:udp_multicast:GROUP (inside your own network "
                        "namespace), can:INTERFACE:CHANNEL[:BITRATE]")
    p.add_argument("--junit", type=Path, help="write junit.xml here")
    p.add_argument("--out", type=Path, help="write conform.json and junit.xml into this folder")
    p.add_argument("--wait-s", type=float, default=30.0, help="how long to wait for the device's first frame (default 30)")
    p.add_argument("--io-hz", type=float, default=1000.0,
                   help="a real-time plant's I/O rate, the plan's plant.io_hz (default 1000)")
    p.add_argument("--allow-lan", action="store_true", help="let udp_multicast run outside a private namespace")


def joinable(text: str, allow_lan: bool) -> object:
    """The transport a device outside this process can share, or a BenchError saying why not."""
    from protocols.errors import ProtocolError
    from protocols.runtime import transport
    from protocols.runtime.transport import netns

    try:
        spec = transport.parse(text)
    except ProtocolError as exc:
        raise BenchError(str(exc)) from None
    if spec.kind in ("auto", "virtual", "isolated") and not (spec.kind == "isolated" and netns.in_private_namespace()):
        raise BenchError(f"conform --transport: expected a bus the device shares (socketcan:CH, can:udp_multicast:GROUP "
                         f"in your own network namespace, can:INTERFACE:CHANNEL), got {text!r}: "
                         + ("virtual is in-process only" if spec.kind == "virtual" else
                            "auto picks a bus per process" if spec.kind == "auto" else
                            "isolated makes a private namespace nobody else is in"))
    multicast = spec.kind == "isolated" or (spec.kind == "can" and spec.interface == "udp_multicast")
    if multicast and not allow_lan and not netns.in_private_namespace():
        raise BenchError("conform: refusing udp_multicast outside a loopback-only network namespace (it would leave "
                         "the machine); run device and conform in one namespace (unshare -rn), or pass --allow-lan")
    return spec


def run(args: argparse.Namespace) -> int:
    from bench.tools import conform
    from bench.tools.conform import report

    spec = joinable(args.transport, args.allow_lan)
    print(f"hil-bench conform: probing the {args.external} on {spec} (waiting up to {args.wait_s:g} s for it)",
          file=sys.stderr)
    result = conform.run(args.external, spec, args.wait_s, args.io_hz, args.allow_lan)  # type: ignore[arg-type]
    print(report.table(result.side, result.device, result.results))
    for path in report.write(args.out, args.junit, result.side, result.device, result.results, result.elapsed_s):
        print(f"wrote {path}", file=sys.stderr)
    return int(ExitCode.OK if result.passed else ExitCode.FAIL)
