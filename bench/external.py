"""A real device on one side: what the bench knows of it comes from the bus log alone.

When a plan marks the controller (or the plant) as external hardware, that side sends no
telemetry over MAVLink. Its half of the telemetry table is rebuilt from the CAN log: LVDT
positions and samples, the commands and the samples they echo, and, for an external
controller, the plan's reference on the plant's sample grid (the plan states what the board
runs). Columns the bus cannot tell (estimator internals, true position of a real rig) are NaN.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.errors import BenchError
from bench.plan import Plan
from bench.recording import read_can_log
from controller_target.references import reference_table
from protocols.codec import Codec, Receiver
from protocols.e2e import SampleClock
from protocols.telemetry import CONTROLLER_COLUMNS as CTRL_COLUMNS
from protocols.telemetry import PLANT_COLUMNS

SIDES = ("controller", "plant")


def bus_signals(run_dir: Path) -> tuple[dict[int, float], dict[int, float]]:
    """({unwrapped sample: LVDT position}, {unwrapped echoed sample: command}) from the log."""
    codec = Codec()
    rx = Receiver(codec, accept=frozenset({"EHA_LVDT", "EHA_MotorSpeedCmd"}))
    lvdt: dict[int, float] = {}
    cmds: dict[int, float] = {}
    clock = SampleClock()
    for msg in read_can_log(run_dir):
        got = rx.receive(msg)
        if got is None:
            continue
        name, v, _ = got
        if name == "EHA_LVDT":
            lvdt[clock.update(int(v["Sample"]))] = float(v["Position"])
        else:  # a command answers a sample already seen, near the last one
            cmds.setdefault(clock.nearest(int(v["EchoSample"])), float(v["SpeedCmd"]) if v["Enable"] else 0.0)
    return lvdt, cmds


def rebuild(run_dir: Path, plan: Plan, side: str) -> np.ndarray:
    """The telemetry table the external side would have sent, as far as the bus shows it."""
    lvdt, cmds = bus_signals(run_dir)
    ks = np.array(sorted(lvdt), dtype=np.int64)
    if ks.size == 0:
        raise BenchError(f"{run_dir}: external {side}: no valid EHA_LVDT frame in the bus log")
    k0 = ks[0]
    cmd = np.array([cmds.get(int(k), np.nan) for k in ks])
    y = np.array([lvdt[int(k)] for k in ks])
    if side == "controller":
        t = np.full((ks.size, len(CTRL_COLUMNS)), np.nan)
        c = {n: i for i, n in enumerate(CTRL_COLUMNS)}
        period = 1.0 / plan.plant.io_hz
        ref = reference_table(plan.reference, int(ks[-1] - k0) + 1, period)[ks - k0, 0]
        t[:, c["k"]], t[:, c["x_ref"]], t[:, c["y_lvdt"]], t[:, c["motor_cmd"]] = ks, ref, y, cmd
        return t[~np.isnan(cmd)]
    t = np.full((ks.size, len(PLANT_COLUMNS)), np.nan)
    p = {n: i for i, n in enumerate(PLANT_COLUMNS)}
    t[:, p["k"]], t[:, p["x"]], t[:, p["motor_cmd"]] = ks, y, cmd  # x: the LVDT, not the true position
    t[:, p["latency_us"]] = -1.0
    return t
