"""`python -m controller_target run`: the controller under test as a CAN node."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from controller_target import layout
from controller_target.errors import ControllerError
from protocols.exits import NodeExit
from protocols.runtime.mavlink.link import CONTROLLER_SYSID
from protocols.runtime.nodecli import Launched, exit_on_error, leave, node_flags, open_bus, run_standalone
from protocols.runtime.nodecli import parse_run as _parse_run


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m controller_target", description=__doc__)
    _add_run(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return exit_on_error("controller_target", ControllerError, lambda: run_standalone("controller", args, launch, serve))


def parse_run(argv: list[str]) -> argparse.Namespace:
    """The `run` command line alone: the bench renders its launch description as this argv,
    for a process or for a thread of its own (one wiring for both)."""
    return _parse_run("python -m controller_target", _add_run, argv)


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a controller on a CAN bus",
                       parents=[node_flags(CONTROLLER_SYSID, "stop after this many s of samples (0 = never)")])
    p.add_argument("--controller", default="absc", choices=sorted(layout.LAWS),
                   help="control law (default absc; rbsc is the 1 kHz design; the table in DESIGN.md)")
    p.add_argument("--preset", default=None, help="gain preset (see controller_target/config.py)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a config field, e.g. k1=45, rate_hz=1000 or model.mass=12 (repeatable)")
    p.add_argument("--config", default="", help="full controller config as JSON (as in a run record)")
    p.add_argument("--reference", default='{"kind": "seed"}', help='reference as JSON, e.g. \'{"kind": "square"}\'')
    p.add_argument("--clock", choices=["trigger", "internal"], default="trigger",
                   help="step on each LVDT frame (default) or on the controller's own clock")
    p.add_argument("--lvdt-timeout", type=float, default=None,
                   help="s without a valid LVDT frame before zeroing (default 0.05, or 5 periods when slower)")
    p.add_argument("--arm", action="store_true", help="arm and start at once (standalone, no ground station)")
    p.add_argument("--lockstep", action="store_true",
                   help="the plant paces the run (its --mode lockstep): no wall-clock LVDT timeout, and a streamed "
                   "demand is awaited for its sample, so the run does not depend on wall time")


def config_from_args(args: argparse.Namespace) -> Any:
    """What the board is flashed with: --config JSON, or the law, its --preset and each --set
    (model.FIELD=V for the nominal model); the bench sets the live fields by MAVLink afterwards."""
    from controller_target.config import from_dict
    from controller_target.errors import ConfigError
    from protocols.runtime.assignments import parse_numbers

    data: dict = json.loads(args.config) if args.config else {"kind": args.controller}
    if args.preset:
        data["preset"] = args.preset
    try:
        for name, value in parse_numbers(args.set, "--set").items():
            if name.startswith("model."):
                data.setdefault("model", {})[name.removeprefix("model.")] = value
            else:
                data[name] = value
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return from_dict(data)


def launch(args: argparse.Namespace, stop: Any = None, in_process: bool = False) -> Launched:
    """Build the node, open its bus, start its MAVLink link. `in_process`: a thread of the bench."""
    from controller_target.errors import ConfigError
    from controller_target.node import ControllerNode
    from controller_target.runner import ControllerRunner, RunOptions
    from protocols.errors import ProtocolError
    from protocols.runtime.mavlink import ComponentLink
    from protocols.runtime.realtime import StopFlag
    from protocols.schedule import Schedule

    try:
        reference = json.loads(args.reference)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--reference: expected JSON, got {args.reference!r} ({exc})") from None
    config = config_from_args(args)
    try:
        schedule = Schedule.from_json(args.events, "controller")
    except ProtocolError as exc:
        raise ConfigError(str(exc)) from exc
    node = ControllerNode(config, reference, lvdt_timeout_s=args.lvdt_timeout, schedule=schedule,
                          first_sample=args.first_sample)
    bus, said = open_bus(node, args, ControllerError, in_process)
    print(f"controller: {said}; {config.kind} at {config.rate_hz:g} Hz", file=sys.stderr, flush=True)
    link = None
    if args.mavlink:
        link = ComponentLink(args.mavlink, args.sysid, node.params, command_handler=node.command,
                             status=node.heartbeat_status)
        link.start()
    if args.arm:
        node.command("arm", [1.0])
        node.command("start", [0.0])
    runner = ControllerRunner(node, bus, RunOptions(args.clock, args.duration,
                                                    args.supervisor_timeout if link else 0.0,
                                                    lockstep=args.lockstep, spin_us=args.spin_us), link,
                              stop if stop is not None else StopFlag())
    return Launched(node, bus, link, runner, args)


def serve(c: Launched) -> NodeExit:
    """Run until stopped, write the report, close."""
    reason = c.runner.run()
    if c.args.report:
        c.runner.write_report(c.args.report)
    if c.link is not None:
        time.sleep(0.05)
        c.link.stop()
    c.bus.shutdown()
    print(f"controller: stopped ({reason})", file=sys.stderr)
    return NodeExit.OK


if __name__ == "__main__":
    leave(main())
