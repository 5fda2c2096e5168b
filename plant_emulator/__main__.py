"""`python -m plant_emulator run|replay|damping|validate`: the EHA plant on any python-can bus, or offline."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from plant_emulator.errors import PlantError
from protocols.e2e import MAX_REPEATS
from protocols.exits import NodeExit
from protocols.runtime.mavlink.link import PLANT_SYSID
from protocols.runtime.nodecli import Launched, exit_on_error, leave, node_flags, open_bus, run_standalone
from protocols.runtime.nodecli import parse_run as _parse_run


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the plant as a CAN node (real time or lockstep)",
                       parents=[node_flags(PLANT_SYSID, "stop after this many seconds of plant time (0 = never)")])
    p.add_argument("--preset", default="seed-table1", help="plant preset name or TOML path (default: seed-table1)")
    p.add_argument("--perturb", action="append", default=[], metavar="NAME=FACTOR",
                   help="scale a parameter, e.g. fc=1.5 (repeatable)")
    p.add_argument("--mode", choices=["realtime", "lockstep"], default="realtime",
                   help="realtime: own 1 kHz clock; lockstep: advance only on the command echoing each sample")
    p.add_argument("--rate", type=float, default=1000.0, help="I/O rate in Hz (default 1000)")
    p.add_argument("--substeps", type=int, default=10, help="RK4 substeps per I/O period (default 10)")
    p.add_argument("--speed-hz", type=float, default=100.0, help="motor speed frame rate (default 100)")
    p.add_argument("--pressure-hz", type=float, default=100.0, help="pressure frame rate (default 100)")
    p.add_argument("--status-hz", type=float, default=10.0, help="status frame rate (default 10)")
    p.add_argument("--watchdog", type=float, default=0.05, help="command watchdog timeout in s (default 0.05)")
    p.add_argument("--watchdog-recovery", choices=["auto", "latch"], default="auto",
                   help="after a trip: resume on valid commands (auto) or stay at zero until a reset (latch)")
    p.add_argument("--seed", type=int, default=0, help="sensor noise seed")
    p.add_argument("--wait-start", action="store_true", help="wait for the ground station's start command")
    p.add_argument("--lockstep-timeout", type=float, default=2.0, help="s to wait for an answer in lockstep")
    p.add_argument("--lockstep-repeats", type=int, default=MAX_REPEATS, metavar="N",
                   help=f"re-send an unanswered sample (marked Repeat) up to N times within the timeout before the "
                   f"controller is declared silent (default {MAX_REPEATS}; 0 = none)")


def _add_replay(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="offline: integrate a recorded motor-speed command (CSV in, CSV out)")
    p.add_argument("--input", type=Path, required=True, help="CSV with columns t (s), motor_speed_cmd (rad/s)")
    p.add_argument("--output", type=Path, required=True, help="CSV out: t, x, v, p_a, p_b, friction, motor_speed")
    p.add_argument("--preset", default="seed-table1", help="plant preset name or TOML path (default: seed-table1)")
    p.add_argument("--step", type=float, default=1e-4, help="max integration step in s (default 1e-4)")


def _add_damping(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("damping", help="damping ratio of the hydraulic mode vs sliding speed (linearised model)")
    p.add_argument("--preset", default="seed-table1", help="plant preset name or TOML path (default: seed-table1)")
    p.add_argument("--sigma1-vd", type=float, help="override sigma1_vd in m/s (0 = constant sigma1)")


def _add_validate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="the fixed-step RK4 against DOP853 (rtol 1e-10) on the seed scenario")
    p.add_argument("--preset", default="seed-table1", help="plant preset name or TOML path (default: seed-table1)")
    p.add_argument("--duration", type=float, default=40.0, help="seconds (default 40, the chapter's scenario)")
    p.add_argument("--substeps", type=int, default=10, help="RK4 substeps per 1 ms period (default 10)")


def _validate(args: argparse.Namespace) -> int:
    from plant_emulator import analysis
    from plant_emulator.params import load_preset

    print(json.dumps(analysis.solver_comparison(load_preset(args.preset), args.duration, args.substeps), indent=2))
    return 0


def _damping(args: argparse.Namespace) -> int:
    import dataclasses

    from plant_emulator import analysis
    from plant_emulator.params import load_preset

    params = load_preset(args.preset)
    if args.sigma1_vd is not None:
        params = dataclasses.replace(params, sigma1_vd=args.sigma1_vd)
    table = analysis.damping_table(params)
    print(f"preset {args.preset}, sigma1 {params.sigma1:g} N s/m, sigma1_vd {params.sigma1_vd:g} m/s")
    print(analysis.format_table(table))
    worst = min(table, key=lambda m: m.damping_ratio)
    print(f"least damped: {worst.damping_ratio:+.4f} at {worst.speed:.4g} m/s")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m plant_emulator", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_replay(sub)
    _add_damping(sub)
    _add_validate(sub)
    args = parser.parse_args(argv)
    return exit_on_error("plant_emulator", PlantError, lambda: _command(args))


def _command(args: argparse.Namespace) -> int:
    if args.command == "validate":
        return _validate(args)
    if args.command == "damping":
        return _damping(args)
    if args.command == "replay":
        from plant_emulator.validation import replay

        n = replay(args.input, args.output, args.preset, args.step)
        print(f"replayed {n} rows -> {args.output}")
        return 0
    return run_standalone("plant", args, launch, serve)


def parse_run(argv: list[str]) -> argparse.Namespace:
    """The `run` command line alone: the bench renders its launch description as this argv,
    for a process or for a thread of its own (one wiring for both)."""
    return _parse_run("python -m plant_emulator", _add_run, argv)


def launch(args: argparse.Namespace, stop: Any = None, in_process: bool = False) -> Launched:
    """Build the node, open its bus, start its MAVLink link. `in_process`: a thread of the bench."""
    from plant_emulator.node import PlantNode, PlantRates, WatchdogConfig
    from plant_emulator.params import load_preset
    from plant_emulator.runner import PlantRunner, RunOptions
    from protocols.errors import ProtocolError
    from protocols.runtime.assignments import parse_numbers
    from protocols.runtime.mavlink import ComponentLink, ParamTable
    from protocols.runtime.realtime import StopFlag
    from protocols.schedule import Schedule

    try:
        factors = parse_numbers(args.perturb, "--perturb")
    except ValueError as exc:
        raise PlantError(str(exc)) from None
    params = load_preset(args.preset).perturbed(factors)
    rates = PlantRates(args.rate, args.substeps, args.speed_hz, args.pressure_hz, args.status_hz)
    if why := params.unstable_step(args.rate, args.substeps):
        raise PlantError(f"--substeps: {why}")
    try:
        schedule = Schedule.from_json(args.events, "plant")
    except ProtocolError as exc:
        raise PlantError(str(exc)) from exc
    node = PlantNode(params, rates, seed=args.seed, watchdog=WatchdogConfig(args.watchdog, args.watchdog_recovery),
                     schedule=schedule, first_sample=args.first_sample)
    bus, said = open_bus(node, args, PlantError, in_process)
    print(f"plant: {said}; preset {args.preset}; mode {args.mode}", file=sys.stderr, flush=True)
    link = None
    if args.mavlink:
        table = ParamTable()
        table.add("PLANT_WD_TIMEOUT", args.watchdog, 0.001, 10.0, "command watchdog timeout, s")
        link = ComponentLink(args.mavlink, args.sysid, table, status=node.heartbeat_status)
        link.start()
    runner = PlantRunner(node, bus, RunOptions(args.mode, args.duration, args.lockstep_timeout,
                                               lockstep_repeats=args.lockstep_repeats, spin_us=args.spin_us,
                                               supervisor_timeout_s=args.supervisor_timeout if link else 0.0), link,
                         stop if stop is not None else StopFlag())
    return Launched(node, bus, link, runner, args)


def serve(p: Launched) -> NodeExit:
    """Run until stopped, write the report, close; the exit says how it ended."""
    runner, args = p.runner, p.args
    if args.wait_start and p.link is not None:
        runner.wait_start()
    reason = runner.run() if not runner.stop else runner.stop.reason
    runner.exit_reason = reason
    if args.report:
        runner.write_report(args.report)
    if p.link is not None:
        p.link.stop()
    p.bus.shutdown()
    print(f"plant: stopped ({reason}); {json.dumps(p.node.counters()['commands'])}", file=sys.stderr)
    return NodeExit.PEER_SILENT if runner.peer_silent else NodeExit.OK


if __name__ == "__main__":
    leave(main())
