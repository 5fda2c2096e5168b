"""Planned faults: the reaction each one should produce, measured and judged as criteria.

A planned fault passes when the bench reacted as expected: the plant's watchdog zeroes the
motor after the controller goes silent or is killed, the controller stops driving on a failed
sensor, and every scheduled event is confirmed by its target in the recording. Plans may
override any default criterion by declaring the same metric themselves.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.criteria import Criterion
from bench.metrics import PC
from bench.plan import Plan

SILENCING = (("controller", "fault", "silence"), ("controller", "kill", ""))
LVDT_FAIL = ("plant", "fault", "lvdt_fail")


def _first_zero_after(plant: np.ndarray, sample: int) -> int | None:
    k = plant[:, PC["k"]]
    cmd = plant[:, PC["motor_cmd"]]
    idx = np.flatnonzero((k >= sample) & (cmd == 0.0))
    return int(k[idx[0]]) if idx.size else None


def reaction_metrics(plan: Plan, plant: np.ndarray, processes: dict[str, Any],
                     event_texts: list[str]) -> dict[str, Any]:
    events = plan.scheduled_events()
    if not events:
        return {}
    period = 1.0 / plan.plant.io_hz
    m: dict[str, Any] = {"events_planned": len(events)}
    m["events_confirmed"] = sum(
        1 for e in events
        if e.action == "kill" or any(t.startswith(e.tag()) for t in event_texts)
    )  # fmt: skip
    plant_reason = processes.get("plant", {}).get("report", {}).get("exit_reason", "")
    detections = []
    for e in events:
        if (e.target, e.action, e.name if e.action == "fault" else "") in SILENCING:
            if plan.mode == "lockstep":
                m["silent_side_reported"] = 1.0 if plant_reason.startswith("lockstep: controller silent") else 0.0
            else:
                k = _first_zero_after(plant, e.sample)
                if k is not None:
                    detections.append((k - e.sample) * period)
        if (e.target, e.action, e.name) == LVDT_FAIL:
            k = _first_zero_after(plant, e.sample)
            if k is not None:
                m["sensor_fault_reaction_s"] = (k - e.sample) * period
    if detections:
        m["watchdog_detection_s"] = max(detections)
    return m


def default_criteria(plan: Plan) -> tuple[Criterion, ...]:
    events = plan.scheduled_events()
    if not events:
        return ()
    period = 1.0 / plan.plant.io_hz
    out = [Criterion("events_confirmed", min=float(len(events)), description="every scheduled event confirmed by its target")]
    keys = {(e.target, e.action, e.name if e.action == "fault" else "") for e in events}
    if keys & set(SILENCING):
        if plan.mode == "lockstep":
            out.append(Criterion("silent_side_reported", min=1.0,
                                 description="lockstep: the plant reports the controller went silent, instead of hanging"))
        else:
            out.append(Criterion("watchdog_detection_s", max=plan.plant.watchdog_s + 2 * period, marginal=0.025,
                                 units="s", description="plant watchdog zeroes the motor within its timeout plus "
                                                        "the period of the last valid command (marginal: one VM stall)"))
    if ("plant", "fault", "lvdt_fail") in keys:
        out.append(Criterion("sensor_fault_reaction_s", max=2 * period, units="s",
                             description="controller stops driving within a period of a failed LVDT"))
    declared = {c.metric for c in plan.criteria}
    return tuple(c for c in out if c.metric not in declared)
