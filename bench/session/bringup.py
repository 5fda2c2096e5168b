"""Bring-up, the ground station's script: wait for every node, set and read back the live
parameters, arm (MAVLink for the bench's own controller, EHA_BenchCommand on the bus for any),
start. Returns "" when the run is under way, else why not (an `Ending`). The stop path's bus
command (Disarm at a normal end, EStop at an abort) is here too: the one place arming is decided."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

from bench.core.events import RunEvent
from bench.nodes.arming import GAP_S, REPEATS, BenchCommander
from bench.plans.plan import Plan
from bench.session.children import Children
from bench.session.ending import Ending
from protocols.runtime.mavlink import CONTROLLER_SYSID, PLANT_SYSID, GroundStation

STARTUP_TIMEOUT_ENV = "HIL_BENCH_HEARTBEAT_TIMEOUT_S"  # the SocketCAN QEMU guest (scripts/vcan-guest) sets minutes


def startup_timeout_s(plan: Plan) -> float:
    """How long the children may take to come up: the plan's key, or longer where the lane says so."""
    return max(plan.heartbeat_timeout_s, float(os.environ.get(STARTUP_TIMEOUT_ENV) or 0.0))


def live_parameters(plan: Plan) -> dict[str, float]:
    """The controller's live settings as MAVLink parameters (name -> value)."""
    from controller_target import layout
    from controller_target.node import PARAMS

    cfg = plan.controller_config()
    return {name: float(layout.KIND_NAMES[cfg.kind] if fld == "kind" else getattr(cfg, fld))
            for name, (fld, _, _) in PARAMS.items()}


def _wait_heartbeats(gcs: GroundStation, children: Children, wanted: set[int], timeout_s: float) -> set[int]:
    """The ids not heard within the timeout; a child that has exited ends the wait at once (the
    patience is for slow start-ups, not for a node that crashed on its way up)."""
    deadline = time.monotonic() + timeout_s
    while True:
        missing = gcs.wait_heartbeats(wanted, min(0.5, max(0.0, deadline - time.monotonic())))
        children.reap()
        if not missing or time.monotonic() >= deadline or any(c.exit_code is not None for c in children.by_name.values()):
            return missing


def bus_command(commander: BenchCommander | None, command: str, log: Callable[[RunEvent], None]) -> None:
    """One EHA_BenchCommand to the controller (its copies included), logged as a run event."""
    if commander is None:
        return
    sequence = commander.send(command, "controller")
    log(RunEvent(time.time(), "bench", "bench_command", f"EHA_BenchCommand {command} to the controller "
                 f"(Sequence {sequence}, {REPEATS} copies {GAP_S * 1000:g} ms apart)",
                 fields={"command": command, "sequence": sequence}))


def stop_on_bus(commander: BenchCommander | None, aborted: bool, log: Callable[[RunEvent], None]) -> None:
    """The stop path on the bus, before the nodes are asked to stop: EStop after an abort (any
    early ending or a bench error), Disarm at a normal end."""
    try:
        bus_command(commander, "estop" if aborted else "disarm", log)
    except Exception as exc:  # the stop goes on: MAVLink, the stop flags and signals follow
        log(RunEvent(time.time(), "bench", "bench_command_failed", f"EHA_BenchCommand at the stop: "
                     f"{type(exc).__name__}: {exc}"))


def bring_up(plan: Plan, gcs: GroundStation, children: Children, log: Callable[[RunEvent], None],
             streamer: Any = None, commander: BenchCommander | None = None) -> Ending | None:
    ext = plan.external
    wanted = {sysid for side, sysid in (("plant", PLANT_SYSID), ("controller", CONTROLLER_SYSID)) if side != ext}
    missing = _wait_heartbeats(gcs, children, wanted, startup_timeout_s(plan))
    if missing:
        children.reap()
        crashed = [f"{c.name} exited {c.exit_code}" for c in children.by_name.values() if c.exit_code is not None]
        return Ending.bench(f"no heartbeat from system(s) {sorted(missing)} within {startup_timeout_s(plan):g} s"
                            + (f" ({', '.join(crashed)})" if crashed else ""))
    if ext != "controller":
        wait = plan.mavlink_timeout_s
        gcs.fetch_params(CONTROLLER_SYSID, timeout=wait)  # the whole table, per the parameter protocol (types, count)
        params = live_parameters(plan)
        for name, value in params.items():  # set_param reads the echo back (float32) or raises
            gcs.set_param(CONTROLLER_SYSID, name, value, timeout=wait)
        log(RunEvent(time.time(), "bench", "params_set", f"{len(params)} controller parameters set and checked",
                     fields={"count": len(params)}))
        if not gcs.command(CONTROLLER_SYSID, "arm", 1.0, timeout=wait):
            return Ending.device("controller refused to arm")
        if not gcs.command(CONTROLLER_SYSID, "start", 1.0 if plan.mode == "lockstep" else 0.0, timeout=wait):
            return Ending.device("controller refused to start")
    bus_command(commander, "arm", log)  # before the plant's sample 0: an armed board answers it with Enable 1
    if streamer is not None:
        streamer.start()
    if ext != "plant" and not gcs.command(PLANT_SYSID, "start", timeout=plan.mavlink_timeout_s):
        return Ending.bench("plant refused to start")
    log(RunEvent(time.time(), "bench", "started", "started"))
    return None
