"""Planned faults: the reaction each one should produce, measured and judged as criteria.

A planned fault passes when the bench reacted as expected: the plant's watchdog zeroes the
motor after the controller goes silent or is killed, the controller stops driving on a failed
sensor, and every scheduled event is confirmed by its target in the recording. Plans may
override any default criterion by declaring the same metric themselves.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from bench.core.planview import PlanView as Plan
from bench.judging.criteria import Criterion
from protocols import faults as registry
from protocols.exits import NodeExit
from protocols.telemetry import PLANT as PC

if TYPE_CHECKING:
    from bench.core.events import RunEvent
    from bench.rundata.run import RunData
    from bench.rundata.tables import Tables


SILENCING = (("controller", "fault", "silence"), ("controller", "kill", ""), ("bus", "fault", "silence"))
LVDT_FAIL = ("plant", "fault", "lvdt_fail")
# bus fault -> (receiver counter that must see it, gateway counter of what was injected): the classes' data
BUS_DETECTION = {c.name: (c.detected_by, c.counter) for c in registry.bus_faults() if c.detected_by}
COUNTED = {c.name: c for c in registry.bus_faults() if c.counted_by}  # junk faults: counted, never acted on
REPORTED = {c.name: c for c in registry.bus_faults() if c.reports_count}  # a count of its own, bus_<counter>
RECEIVER = {"to_controller": ("controller",), "to_plant": ("plant",), "both": ("controller", "plant")}
SIDE = {"controller": "to_controller", "plant": "to_plant"}


def may_stall_lockstep(e: Any) -> bool:
    """In lockstep the plant waits for the command echoing each sample: losing either frame ends the run."""
    if e.action == "kill":
        return e.target == "controller"
    return e.action == "fault" and registry.lookup(e.target, e.name).stalls_lockstep(e)


def _confirms(r: RunEvent, e: Any) -> bool:
    """A target's event_applied for this scheduled event: its sample, target and action, and the tag
    naming it (a node's EHA_EVENT carries the name in its text; the gateway's tag is the same)."""
    f = r.fields
    return (r.code == "event_applied" and r.sample == e.sample and f.get("target") == e.target
            and f.get("action") == e.action and r.text.startswith(e.tag()))


def _first_zero_after(tables: Tables, sample: int) -> int | None:
    """The first sample from `sample` on where the plant applied a zero command, read chunk by chunk."""
    for rows in tables.chunks("plant", first=tables.index("plant", sample)):
        idx = np.flatnonzero(rows[:, PC["motor_cmd"]] == 0.0)
        if idx.size:
            return int(rows[idx[0], PC["k"]])
    return None


def reaction_metrics(plan: Plan, run: RunData, processes: dict[str, Any],
                     run_events: list[RunEvent]) -> dict[str, Any]:
    events = plan.scheduled_events()
    if not events:
        return {}
    period = 1.0 / plan.plant.io_hz
    m: dict[str, Any] = {"events_planned": len(events)}
    m["events_confirmed"] = sum(
        1 for e in events
        if e.action == "kill" or any(_confirms(r, e) for r in run_events)
    )  # fmt: skip
    plant_exit = processes.get("plant", {}).get("exit_code")
    detections = []
    for e in events:
        if (e.target, e.action, e.name if e.action == "fault" else "") in SILENCING:
            if plan.mode == "lockstep":
                m["silent_side_reported"] = 1.0 if plant_exit == NodeExit.PEER_SILENT else 0.0
            else:
                k = _first_zero_after(run.tables, e.sample)
                if k is not None:
                    detections.append((k - e.sample) * period)
        if (e.target, e.action, e.name) == LVDT_FAIL:
            k = _first_zero_after(run.tables, e.sample)
            if k is not None:
                m["sensor_fault_reaction_s"] = (k - e.sample) * period
    if detections:
        m["watchdog_detection_s"] = max(detections)
    m.update(_bus_metrics(events, processes))
    return m


# counters are marked every 50 samples, so a frame of the next fault can fall in a window's last mark
LOCKSTEP_MAX_DETECTED = 1.1
SETTLE_SAMPLES = 100  # a fault's last frames (delayed, reordered) may be counted this long after its window


# a junk fault's random frames land in this receiver counter (they fail the CRC, barring a 1-in-256 match)
JUNK_COUNTS = ("bad_crc",)


def _rivals(events: list[Any], e: Any, end: int) -> list[int]:
    """Where a later fault starts that its receiver counts under the same counter as `e`'s, for the same
    frame, or a junk fault (fuzz, flood) when that counter is the CRC's: a window settles into anything
    else: a frozen frame may be counted a sample after its freeze ends, inside a fault of another kind
    that follows at once."""
    rx_key = BUS_DETECTION[e.name][0]
    receivers = set(RECEIVER[e.direction])
    out = []
    for o in events:
        if o is e or o.target != "bus" or o.action != "fault" or o.sample < end:
            continue
        if not receivers & set(RECEIVER.get(o.direction, ("controller", "plant"))):
            continue
        same = (o.name in BUS_DETECTION and BUS_DETECTION[o.name][0] == rx_key
                and (not o.frame or not e.frame or o.frame == e.frame))
        junk = o.name in COUNTED and rx_key in JUNK_COUNTS
        if same or junk:
            out.append(o.sample)
    return out


def counted_in_window(report: dict[str, Any], frame: str, key: str, first: int, last: int) -> int:
    """What a receiver counted under `key` for `frame` (every frame when empty) from sample `first` to
    `last`, read off its timeline (counter marks by run-relative sample, protocols/codec.py): the
    counters are whole-run totals, and another fault (a fuzzer's random frames fail the CRC too)
    must not be taken for this one. A report without a timeline gives the whole run's total."""
    rx = report.get("rx", {})

    def total(frames: dict[str, Any]) -> int:
        return sum(st.get(key, 0) for name, st in frames.items() if not frame or name == frame)

    end = total(rx.get("frames", {}))
    if rx.get("timeline") is None:
        return end
    before = 0
    for k, frames in rx["timeline"]:
        if k < first:
            before = total(frames)
        elif k >= last:
            end = total(frames)
            break
    return end - before


def _report_count(report: dict[str, Any], key: str) -> int:
    """A receiver report's counter named "section.counter"; rx.rejected is received - accepted over its frames."""
    section, _, counter = key.partition(".")
    part = report.get(section, {})
    if key == "rx.rejected":
        return sum(st.get("received", 0) - st.get("accepted", 0) for st in part.get("frames", {}).values())
    return part.get(counter, 0)


def _junk_metrics(cls: Any, receivers: tuple[str, ...], sides: dict[str, Any],
                  processes: dict[str, Any]) -> dict[str, Any]:
    """A junk fault's frames sent, the share its receivers counted (its `counted_by`), and, where the
    class asks, the frames a node acted on beyond what its peer sent."""
    m: dict[str, Any] = {}
    sent = sum(sides.get(SIDE[r], {}).get(cls.counter, 0) for r in receivers)
    counted = sum(_report_count(processes.get(r, {}).get("report", {}), key) for r in receivers for key in cls.counted_by)
    m[f"bus_{cls.name}_injected"] = sent
    if sent:
        m[f"bus_{cls.name}_counted"] = counted / sent
    plant = processes.get("plant", {}).get("report", {})
    ctrl = processes.get("controller", {}).get("report", {})
    if cls.checks_acted_on and plant and ctrl:  # more accepted than the other side sent: something invalid was acted on
        extra_cmds = plant.get("commands", {}).get("accepted", 0) - ctrl.get("commands_sent", 0)
        lvdt = ctrl.get("rx", {}).get("frames", {}).get("EHA_LVDT", {}).get("accepted", 0)
        m[f"bus_{cls.name}_acted_on"] = max(0, extra_cmds) + max(0, lvdt - plant.get("lvdt_published", 0))
    return m


def _bus_metrics(events: list[Any], processes: dict[str, Any]) -> dict[str, Any]:
    """Detected over injected, per bus fault type: every frame the gateway spoiled must be counted by
    its receiver within the fault's window, no more and no fewer."""
    sides = processes.get("gateway", {}).get("report", {}).get("sides", {})
    m: dict[str, Any] = {}
    seen: dict[str, int] = {}  # per fault name: counted inside each of its events' windows
    hit: dict[str, set[str]] = {}  # per fault name: the gateway sides its events spoiled frames on
    for e in events:
        if e.target != "bus" or e.action != "fault":
            continue
        receivers = RECEIVER[e.direction]
        if e.name in BUS_DETECTION:
            rx_key, gw_key = BUS_DETECTION[e.name]
            hit.setdefault(e.name, set()).update(SIDE[r] for r in receivers)
            injected = sum(sides.get(side, {}).get(gw_key, 0) for side in hit[e.name])  # each side's total once
            end = e.sample + e.duration_samples
            last = min([end + SETTLE_SAMPLES, *_rivals(events, e, end)])  # settle, never into a rival's window
            seen[e.name] = seen.get(e.name, 0) + sum(
                counted_in_window(processes.get(r, {}).get("report", {}), e.frame, rx_key, e.sample, last)
                for r in receivers)
            m[f"bus_{e.name}_injected"] = injected  # the gateway's total: every event of this fault's
            if injected:
                m[f"bus_{e.name}_detected"] = seen[e.name] / injected
        elif e.name in COUNTED:
            m.update(_junk_metrics(COUNTED[e.name], receivers, sides, processes))
        elif e.name in REPORTED:
            counter = REPORTED[e.name].counter
            m[f"bus_{counter}"] = sum(sides.get(SIDE[r], {}).get(counter, 0) for r in receivers)
    return m


def _junk_criteria(cls: Any) -> list[Criterion]:
    out = [Criterion(f"bus_{cls.name}_counted", min=0.9, units="counted / sent",
                     description=f"every {cls.name} frame is counted by reason and never acted on (under 10% may "
                                 "be lost in the socket buffers at full rate)")]
    if cls.checks_acted_on:
        out.append(Criterion(f"bus_{cls.name}_acted_on", max=0.0, units="frames",
                             description="no node accepted more frames than its peer sent"))
    return out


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
    for e in events:
        if e.target == "bus" and e.action == "fault" and e.name in BUS_DETECTION:
            if not registry.lookup("bus", e.name).judged(e):
                continue
            # in lockstep nothing else moves these counters inside the window: one count per spoiled
            # frame, so an over-count (which would hide a miss) is bounded too; in real time a stall's
            # unsent samples count as lost as well
            out.append(Criterion(f"bus_{e.name}_detected", min=1.0, max=LOCKSTEP_MAX_DETECTED if plan.mode == "lockstep"
                                 else None, units="detected / injected",
                                 description=f"every frame the gateway {e.name}s is caught by its receiver's E2E check"
                                             + (", and hardly more" if plan.mode == "lockstep" else "")))
        elif e.target == "bus" and e.action == "fault" and e.name in COUNTED:
            out.extend(_junk_criteria(COUNTED[e.name]))
    if ("plant", "fault", "lvdt_fail") in keys:
        out.append(Criterion("sensor_fault_reaction_s", max=2 * period, units="s",
                             description="controller stops driving within a period of a failed LVDT"))
    declared = {c.metric for c in plan.criteria}
    return tuple(c for c in out if c.metric not in declared)
