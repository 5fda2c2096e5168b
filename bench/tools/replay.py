"""Open-loop replay: a recorded run's frames into a fresh controller, its commands against the log.

A regression check for the device under test: the same config must reproduce the recorded
commands (bit for bit in lockstep); a changed config shows what it would have commanded on the
same sensor data, without a plant in the loop.

It reads the CAN log, not the telemetry tables: it replays the frames themselves (sensor status,
demands, plant status), as the device received them. A run whose supervisor was killed still has
its candump .log (flushed every few ms). The log is read a message at a time and each command is
compared as soon as its sample is WINDOW samples old, so memory stays O(WINDOW) whatever the
run's length (a soak's log holds about a hundred million frames).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from bench.errors import BenchError
from bench.plans import plan as plan_mod
from bench.rundata.recording import can_log_formats
from controller_target.config import from_dict as controller_from_dict
from controller_target.node import ControllerNode
from protocols.codec import Codec
from protocols.schedule import Schedule

WINDOW = 4096  # samples a recorded command may come after its LVDT frame in the log and still be paired


@dataclass(frozen=True)
class ReplayResult:
    lvdt_frames: int
    commands_compared: int
    max_abs_diff: float  # rad/s
    rms_diff: float
    first_mismatch: int | None  # run-relative sample of the first command that differs by more than the DBC's LSB
    lsb: float

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class _LogUnreadable(Exception):
    """The log's format failed partway: the replay starts again from the next format."""


def _guarded(messages: Iterator[can.Message]) -> Iterator[can.Message]:
    """The messages, with a reader's failure told apart from the replay's own."""
    while True:
        try:
            msg = next(messages)
        except StopIteration:
            return
        except Exception as exc:
            raise _LogUnreadable from exc
        yield msg


@dataclass
class _Comparison:
    """Recorded and replayed commands by run-relative sample (the 16-bit counter unwrapped: a key by
    the raw counter paired commands 65,536 samples apart), compared once a sample is WINDOW old."""

    lsb: float
    recorded: dict[int, float]
    replayed: dict[int, float]
    compared: int = 0
    max_abs: float = 0.0
    sum_sq: float = 0.0
    first_mismatch: int | None = None

    def settle(self, before: float) -> None:
        """Compare the samples below `before` that both sides have; forget all below it."""
        done = sorted(k for k in self.replayed if k < before)
        pairs = [(k, self.recorded[k], self.replayed[k]) for k in done if k in self.recorded]
        for k in done:
            del self.replayed[k]
        for k in [k for k in self.recorded if k < before]:
            del self.recorded[k]
        if not pairs:
            return
        ks, a, b = (np.array(x) for x in zip(*pairs))
        d = np.abs(a - b)
        self.compared += d.size
        self.max_abs = max(self.max_abs, float(d.max()))
        self.sum_sq += float(np.sum(d * d))
        bad = np.flatnonzero(d > self.lsb)
        if bad.size and self.first_mismatch is None:  # batches come in sample order
            self.first_mismatch = int(ks[bad[0]])


def replay(run_dir: Path, overrides: dict[str, float] | None = None) -> ReplayResult:
    for messages in can_log_formats(run_dir):
        try:
            return _replay(run_dir, overrides, _guarded(messages()))
        except _LogUnreadable:
            continue  # an unclosed BLF, a torn last line: the next format has the run
    raise BenchError(f"{run_dir}: expected can.blf, can.log or can.asc, found none readable")


def _replay(run_dir: Path, overrides: dict[str, float] | None, messages: Iterator[can.Message]) -> ReplayResult:
    record = json.loads((run_dir / "record.json").read_text())
    plan = plan_mod.from_dict(record["plan"], source=str(run_dir / "record.json"))
    cfg_dict = dict(record["plan"]["resolved"]["controller_config"])
    cfg_dict.update(overrides or {})
    config = controller_from_dict(cfg_dict)
    events = json.dumps([e.__dict__ for e in plan.scheduled_events() if e.action != "kill"])
    node = ControllerNode(config, plan.reference, schedule=Schedule.from_json(events, "controller"),
                          first_sample=plan.first_sample)
    node.command("arm", [1.0])
    node.command("start", [1.0 if plan.mode == "lockstep" else 0.0])
    codec = Codec()
    lvdt_id, cmd_id = codec.spec("EHA_LVDT").frame_id, codec.spec("EHA_MotorSpeedCmd").frame_id
    cmp = _Comparison(codec.scale("EHA_MotorSpeedCmd", "SpeedCmd"), {}, {})
    n_lvdt = 0
    first = plan.first_sample  # samples are run-relative, as in the telemetry and the events
    next_settle = -math.inf
    for msg in messages:
        if msg.arbitration_id == cmd_id:
            v = codec.decode_raw(cmd_id, msg.data)  # the 16-bit echo, read near the replayed controller's sample
            cmp.recorded.setdefault(node.clock.nearest(int(v["EchoSample"])) - first, float(v["SpeedCmd"]))
            continue
        got = node.receiver.receive(msg)
        if got is None:
            continue
        name, values, _ = got
        if msg.arbitration_id == lvdt_id:
            n_lvdt += 1
            out = node.on_lvdt(values, float(msg.timestamp))
            k = node.k - first
            cmp.replayed[k] = float(codec.decode_raw(cmd_id, out.data)["SpeedCmd"])
            if k >= next_settle:
                cmp.settle(k - WINDOW)
                next_settle = k + WINDOW
        else:
            node.on_other(name, values)
    cmp.settle(math.inf)
    if not cmp.compared:
        raise BenchError(f"{run_dir}: no command in the log answers a replayed LVDT sample")
    return ReplayResult(n_lvdt, cmp.compared, cmp.max_abs, math.sqrt(cmp.sum_sq / cmp.compared), cmp.first_mismatch,
                        cmp.lsb)
