"""A real device on one side: what the bench knows of it comes from the bus log alone.

When a plan marks the controller (or the plant) as external hardware, that side sends no
telemetry over MAVLink. Its half of the telemetry table is rebuilt from the CAN log: LVDT
positions and samples, the commands and the samples they echo, and, for an external
controller, the plan's reference on the plant's sample grid (the plan states what the board
runs). Columns the bus cannot tell (estimator internals, true position of a real rig) are NaN.

A run of any length in bounded memory: one pass over the log writes the LVDT positions and the
commands to two sorted tables (bench/rundata/tables.py), a chunk of BUS_CHUNK_ROWS at a time,
and the side's table is joined from them a chunk at a time.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from bench.core.planview import PlanView as Plan
from bench.errors import BenchError
from bench.rundata import tables as tt
from bench.rundata.recording import can_log_formats
from controller_target.references import Streamed, make_reference
from protocols.codec import Codec, Receiver
from protocols.e2e import SampleClock
from protocols.telemetry import CONTROLLER_COLUMNS as CTRL_COLUMNS
from protocols.telemetry import PLANT_COLUMNS

SIDES = ("controller", "plant")
BUS_CHUNK_ROWS = tt.CHUNK_ROWS
# (sample, value) each, sorted by sample; the plant's measured motor speed as its EHA_MotorSpeed said
BUS_FILES = {"lvdt": "bus_lvdt.npy", "command": "bus_command.npy", "speed": "bus_speed.npy"}


def _write_bus_tables(messages: object, out: Path) -> None:
    """The LVDT positions by unwrapped sample, and each command by the sample it echoes (the first
    command for a sample kept), from the log's messages into out/BUS_FILES."""
    codec = Codec()
    rx = Receiver(codec, accept=frozenset({"EHA_LVDT", "EHA_MotorSpeedCmd", "EHA_MotorSpeed"}))
    clock = SampleClock()
    writers = {name: tt.TableWriter(out / f, 2) for name, f in BUS_FILES.items()}
    pending: dict[str, list[tuple[int, float]]] = {name: [] for name in BUS_FILES}
    try:
        for msg in messages:  # type: ignore[attr-defined]
            got = rx.receive(msg)
            if got is None:
                continue
            name, v, _ = got
            if name == "EHA_LVDT":  # accepted frames only: samples strictly increase, none twice
                pending["lvdt"].append((clock.update(int(v["Sample"])), float(v["Position"])))
            elif name == "EHA_MotorSpeed":
                pending["speed"].append((clock.nearest(int(v["Sample"])), float(v["Speed"])))
            else:  # a command answers a sample already seen, near the last one
                pending["command"].append((clock.nearest(int(v["EchoSample"])), float(v["SpeedCmd"]) if v["Enable"] else 0.0))
            for key, rows in pending.items():
                if len(rows) >= BUS_CHUNK_ROWS:
                    writers[key].add(np.array(rows, dtype=np.float64))
                    rows.clear()
        for key, rows in pending.items():
            if rows:
                writers[key].add(np.array(rows, dtype=np.float64))
    finally:
        for w in writers.values():
            w.close()


def bus_tables(run_dir: Path, out: Path) -> tt.Tables:
    """The bus log's LVDT and command tables (BUS_FILES in `out`): the best readable log format."""
    for messages in can_log_formats(run_dir):
        try:
            _write_bus_tables(messages(), out)
        except Exception:  # noqa: S112 - an unclosed BLF, a torn last line: the next format has it
            continue
        return tt.Tables(out, BUS_FILES)
    raise BenchError(f"{run_dir}: expected can.blf, can.log or can.asc, found none readable")


class _ReferenceCursor:
    """The plan's reference at samples k0, k0+1, ... generated block after block (a prefiltered
    reference is a state carried from sample to sample): the same values as one whole block."""

    def __init__(self, plan: Plan, k0: int) -> None:
        self.ref, self.k0, self.next = make_reference(plan.reference), k0, 0
        self.period = 1.0 / plan.plant.io_hz
        if isinstance(self.ref, Streamed):  # the demand the bench streamed, through the plan's prefilter
            demand = make_reference(plan.demand)
            self.ref.raw = lambda t: demand.block(t)[:, 0]  # type: ignore[method-assign]

    def at(self, ks: np.ndarray) -> np.ndarray:
        """x_d at the increasing samples ks (none before the last call's)."""
        i = ks - self.k0
        block = self.ref.block(np.arange(self.next, int(i[-1]) + 1) * self.period)[:, 0]
        out = block[i - self.next]
        self.next = int(i[-1]) + 1
        return out


def rebuild(run_dir: Path, plan: Plan, side: str, keep: tuple[float, float] | None = None) -> int:
    """Write the telemetry table the external side would have sent, as far as the bus shows it
    (run_dir/telemetry_<side>.npy), only samples in [keep[0], keep[1]) if given; its rows."""
    with tempfile.TemporaryDirectory(dir=run_dir, prefix=".bus-") as tmp:
        bus = bus_tables(run_dir, Path(tmp))
        out = tt.TableWriter(run_dir / tt.FILES[side], len(CTRL_COLUMNS if side == "controller" else PLANT_COLUMNS))
        if bus.rows("lvdt") == 0:  # nothing valid on the bus: an empty table; bench/judging/device_checks.py says why
            return out.close()
        k0 = int(bus.read("lvdt", 0, 1)[0, 0])
        ref = _ReferenceCursor(plan, k0) if side == "controller" else None
        try:
            for lvdt in bus.chunks("lvdt", rows=BUS_CHUNK_ROWS):
                rows = _side_rows(side, lvdt, bus.between("command", lvdt[0, 0], lvdt[-1, 0]), ref,
                                  bus.between("speed", lvdt[0, 0], lvdt[-1, 0]))
                if keep is not None:
                    rows = rows[(rows[:, 0] >= keep[0]) & (rows[:, 0] < keep[1])]
                out.add(rows)
        finally:
            n = out.close()
    return n


def _at(table: np.ndarray, ks: np.ndarray) -> np.ndarray:
    """A (sample, value) table's value at each sample of ks, NaN where it has none."""
    if not table.shape[0]:
        return np.full(ks.size, np.nan)
    i = np.minimum(np.searchsorted(table[:, 0], ks), table.shape[0] - 1)
    return np.where(table[i, 0] == ks, table[i, 1], np.nan)


def _side_rows(side: str, lvdt: np.ndarray, cmds: np.ndarray, ref: _ReferenceCursor | None,
               speeds: np.ndarray | None = None) -> np.ndarray:
    """The side's rows for a chunk of LVDT samples and the commands (and motor speeds) in its range."""
    ks, y = lvdt[:, 0].astype(np.int64), lvdt[:, 1]
    cmd = _at(cmds, ks)
    if side == "controller":
        assert ref is not None
        t = np.full((ks.size, len(CTRL_COLUMNS)), np.nan)
        c = {n: j for j, n in enumerate(CTRL_COLUMNS)}
        t[:, c["k"]], t[:, c["x_ref"]], t[:, c["y_lvdt"]], t[:, c["motor_cmd"]] = ks, ref.at(ks), y, cmd
        return t[~np.isnan(cmd)]
    t = np.full((ks.size, len(PLANT_COLUMNS)), np.nan)
    p = {n: j for j, n in enumerate(PLANT_COLUMNS)}
    t[:, p["k"]], t[:, p["x"]], t[:, p["motor_cmd"]] = ks, y, cmd  # x: the LVDT, not the true position
    if speeds is not None:
        t[:, p["motor_speed"]] = _at(speeds, ks)
    t[:, p["latency_us"]] = -1.0
    return t


def replace_side(run_dir: Path, plan: Plan) -> None:
    """The external side's table rebuilt from the bus; for a rig (external plant), which ran before
    the run and runs after it, both tables kept to the planned window of samples."""
    side = plan.external
    keep = None
    if side == "plant":
        tables = tt.Tables(run_dir)
        if tables.rows("controller"):
            k0 = float(tables.read("controller", 0, 1)[0, 0])
            keep = (k0, k0 + round(plan.duration_s * plan.plant.io_hz))
            tt.clip(run_dir, "controller", keep[1])
    rebuild(run_dir, plan, side, keep)
