"""Open-loop replay: a recorded run's frames into a fresh controller, its commands against the log.

A regression check for the device under test: the same config must reproduce the recorded
commands (bit for bit in lockstep); a changed config shows what it would have commanded on the
same sensor data, without a plant in the loop.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench import plan as plan_mod
from bench.errors import BenchError
from bench.recording import read_can_log
from controller_target.config import from_dict as controller_from_dict
from controller_target.node import ControllerNode
from protocols.codec import Codec
from protocols.schedule import Schedule


@dataclass(frozen=True)
class ReplayResult:
    lvdt_frames: int
    commands_compared: int
    max_abs_diff: float  # rad/s
    rms_diff: float
    first_mismatch: int | None  # sample of the first command that differs by more than the DBC's LSB
    lsb: float

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def replay(run_dir: Path, overrides: dict[str, float] | None = None) -> ReplayResult:
    record = json.loads((run_dir / "record.json").read_text())
    plan = plan_mod.from_dict(record["plan"], source=str(run_dir / "record.json"))
    cfg_dict = dict(record["plan"]["resolved"]["controller_config"])
    cfg_dict.update(overrides or {})
    config = controller_from_dict(cfg_dict)
    events = json.dumps([e.__dict__ for e in plan.scheduled_events() if e.action != "kill"])
    node = ControllerNode(config, plan.reference, schedule=Schedule.from_json(events, "controller"))
    node.command("arm", [1.0])
    node.command("start", [1.0 if plan.mode == "lockstep" else 0.0])
    codec = Codec()
    lvdt_id, cmd_id = codec.spec("EHA_LVDT").frame_id, codec.spec("EHA_MotorSpeedCmd").frame_id
    recorded: dict[int, float] = {}
    replayed: dict[int, float] = {}
    n_lvdt = 0
    for msg in read_can_log(run_dir):
        if msg.arbitration_id == cmd_id:
            v = codec.decode_raw(cmd_id, msg.data)
            recorded.setdefault(int(v["EchoSample"]), float(v["SpeedCmd"]))
            continue
        got = node.receiver.receive(msg)
        if got is None:
            continue
        name, values, _ = got
        if msg.arbitration_id == lvdt_id:
            n_lvdt += 1
            out = node.on_lvdt(values, float(msg.timestamp))
            replayed[int(values["Sample"])] = float(codec.decode_raw(cmd_id, out.data)["SpeedCmd"])
        else:
            node.on_other(name, values)
    common = sorted(set(recorded) & set(replayed))
    if not common:
        raise BenchError(f"{run_dir}: no command in the log answers a replayed LVDT sample")
    a = np.array([recorded[k] for k in common])
    b = np.array([replayed[k] for k in common])
    d = np.abs(a - b)
    lsb = codec.scale("EHA_MotorSpeedCmd", "SpeedCmd")
    bad = np.flatnonzero(d > lsb)
    return ReplayResult(n_lvdt, len(common), float(d.max()), float(np.sqrt(np.mean(d * d))),
                        int(common[bad[0]]) if bad.size else None, lsb)
