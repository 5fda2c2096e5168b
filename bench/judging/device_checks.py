"""What each side sent wrong, read from the bus log where the bench receives the frames: the
device's FAIL with its cause, never the bench's INVALID.

One pass over the plant-side CAN log classifies the controller side's commands (E2E, alive
counter, echo, range, silence) and the plant side's LVDT frames (E2E, alive counter, a sample
counter stuck or jumping while the alive counter had no gap, range, silence, the overruns its
status frames report). Frames inside a window the plan spoils on purpose (its scheduled faults,
each with SETTLE samples after it) or inside a bench-fault window are left out: a device fault
there is not held against the device. The receiving node's own counts are reported beside
(`device_receiver_counts`) as the cross-check.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from bench.core.planview import PlanView as Plan
from bench.judging.metrics import DEVICE_LIMITS
from bench.rundata.recording import can_log_formats
from protocols.codec import Codec
from protocols.e2e import SampleClock

CMD, LVDT, PLANT_STATUS, CTRL_STATUS = "EHA_MotorSpeedCmd", "EHA_LVDT", "EHA_PlantStatus", "EHA_ControllerStatus"
INT32_MIN = -(2**31)  # a C board's (int32_t)NAN on x86: a non-finite value sent as an integer
ECHO_WINDOW = 100  # samples: an echo further behind the plant's latest sample, or ahead of it, is wrong
MAX_REPEATS = 3  # lockstep re-sends of one sample (Repeat = 1) the contract allows
SETTLE = 100  # samples after a planned fault's window whose frames are still left out
LEAD = 10  # and before it: a bus fault starts on the gateway's clock, a sample or two either side


@dataclass
class SideCounts:
    """What one side sent: frames by name, and each kind of wrong frame (first sample where seen)."""

    frames: dict[str, int] = field(default_factory=dict)
    valid: int = 0
    wrong: dict[str, int] = field(default_factory=dict)
    first_at: dict[str, int] = field(default_factory=dict)
    silent_s: float = 0.0
    silent_from: int | None = None
    status_gap_s: float = 0.0  # longest time the LVDT frames flowed without this side's status frame

    def count(self, kind: str, k: int | None) -> None:
        self.wrong[kind] = self.wrong.get(kind, 0) + 1
        if k is not None:
            self.first_at.setdefault(kind, k)

    def silence(self, gap_s: float, k: int | None) -> None:
        if gap_s > self.silent_s:
            self.silent_s, self.silent_from = gap_s, k


def planned_windows(plan: Plan) -> list[tuple[int, int]]:
    """Samples (relative to the first) whose frames the plan's own faults spoil: each scheduled
    fault from LEAD samples before its sample to its end (or the run's end) plus SETTLE."""
    n = round(plan.duration_s * plan.plant.io_hz)
    return [(e.sample - LEAD, (e.sample + e.duration_samples if e.duration_samples else n) + SETTLE)
            for e in plan.scheduled_events() if e.action in ("fault", "kill")]


class _Scan:
    def __init__(self, plan: Plan, k_first: int | None, excluded: list[tuple[int, int]]) -> None:
        self.plan, self.codec = plan, Codec()
        self.period = 1.0 / plan.plant.io_hz
        self.n = round(plan.duration_s * plan.plant.io_hz)
        self.k_first, self.excluded = k_first, excluded
        self.ctrl, self.plant = SideCounts(), SideCounts()
        self.clock = SampleClock(origin=plan.first_sample)
        self.k: int | None = None  # unwrapped sample of the latest valid LVDT
        self.lvdt_raw: int | None = None
        self.lvdt_alive: int | None = None
        self.repeats = 0
        self.cmd_alive: int | None = None
        self.t_answer: float | None = None  # the last valid command, or the window's start
        self.t_lvdt: float | None = None
        self.t_last = 0.0
        self.t_first: float | None = None
        self.t_plant_first: float | None = None  # the plant side's first frame, valid or not
        self.unanswered_from: int | None = None  # the first LVDT sample after the last valid command
        self.overruns: list[int] = []
        self.t_status: float | None = None  # the controller's last valid status frame, or the window's start

    def rel(self, k: int | None) -> int | None:
        return None if k is None or self.k_first is None else k - self.k_first

    def spoiled(self, k: int | None) -> bool:
        r = self.rel(k)
        if r is None:
            return False
        return r < 0 or r >= self.n or any(a <= r <= b for a, b in self.excluded)

    def feed(self, msg: can.Message) -> None:
        t = float(msg.timestamp)
        self.t_first = t if self.t_first is None else self.t_first
        self.t_last = max(self.t_last, t)
        spec = self.codec.by_id.get(msg.arbitration_id)
        if spec is None or spec.name not in (CMD, LVDT, PLANT_STATUS, CTRL_STATUS):
            return
        side = self.ctrl if spec.name in (CMD, CTRL_STATUS) else self.plant
        if side is self.plant and self.t_plant_first is None:
            self.t_plant_first = t
        side.frames[spec.name] = side.frames.get(spec.name, 0) + 1
        data = bytes(msg.data)
        if len(data) != spec.length or not spec.p01.valid(data):
            if not self.spoiled(self.k):
                side.count("bad_e2e", self.rel(self.k))
            return
        values = spec.fast.decode(data)
        side.valid += 1
        alive = data[1] & 0x0F
        if spec.name == LVDT:
            self._lvdt(t, values, alive)
        elif spec.name == CMD:
            self._command(t, values, alive)
        elif spec.name == CTRL_STATUS:
            self.t_status = t
        else:
            self.overruns.append(int(values["Overruns"]))

    def _lvdt(self, t: float, v: dict[str, float], alive: int) -> None:
        raw = int(v["Sample"])
        if self.lvdt_raw is not None and raw == self.lvdt_raw:
            self.repeats += 1
            stuck = not v.get("Repeat") or self.repeats > MAX_REPEATS
        else:
            self.repeats, stuck = 0, False
        jump = self.lvdt_raw is not None and (raw - self.lvdt_raw) % 65536 > 1 and (alive - (self.lvdt_alive or 0)) % 15 == 1
        counter_stuck = self.lvdt_alive is not None and alive == self.lvdt_alive
        before = self.rel(self.k)  # a jump is named by the last sample before it
        k = self.clock.update(raw) if raw != self.lvdt_raw else self.clock.k
        self.lvdt_raw, self.lvdt_alive = raw, alive
        if self.k_first is None:
            self.k_first = k
        self.k = k
        if self.spoiled(k):  # the gaps restart after a spoiled stretch
            self.t_lvdt, self.t_answer, self.unanswered_from, self.t_status = t, None, None, None
            return
        self.t_status = t if self.t_status is None else self.t_status
        self.ctrl.status_gap_s = max(self.ctrl.status_gap_s, t - self.t_status)
        r = self.rel(k)
        for kind, hit in (("sample_stuck", stuck), ("sample_jump", jump), ("counter_stuck", counter_stuck)):
            if hit:
                self.plant.count(kind, before if kind == "sample_jump" else r)
        pos = float(v["Position"])
        if round(pos / 1e-8) == INT32_MIN or not math.isfinite(pos):
            self.plant.count("non_finite", r)
        elif abs(pos) > 0.1 + 1e-12:
            self.plant.count("out_of_range", r)
        self.plant.silence(t - (self.t_lvdt if self.t_lvdt is not None else self.t_plant_first or t), r)
        self.t_lvdt = t
        if stuck or jump:  # a faulty sample need not be answered: no silence of the controller's measured on it
            return
        self.t_answer = t if self.t_answer is None else self.t_answer
        self.unanswered_from = r if self.unanswered_from is None else self.unanswered_from
        self.ctrl.silence(t - self.t_answer, self.unanswered_from)

    def _command(self, t: float, v: dict[str, float], alive: int) -> None:
        k = self.k
        if self.cmd_alive is not None and alive == self.cmd_alive and not self.spoiled(k):
            self.ctrl.count("counter_stuck", self.rel(k))
        self.cmd_alive = alive
        if self.spoiled(k) or self.lvdt_raw is None:
            return
        r = self.rel(k)
        self.t_answer, self.unanswered_from = t, None
        if (self.lvdt_raw - int(v["EchoSample"])) % 65536 > ECHO_WINDOW:
            self.ctrl.count("wrong_echo", r)
        w = float(v["SpeedCmd"])
        if round(w / 1e-5) == INT32_MIN or not math.isfinite(w):
            self.ctrl.count("non_finite", r)
        elif abs(w) > 200.0 + 1e-9:
            self.ctrl.count("out_of_range", r)

    def finish(self) -> None:
        """The silences up to the log's end: a plant never heard is silent for the whole log, one
        heard only with invalid frames from its first frame."""
        start = self.t_lvdt if self.t_lvdt is not None else self.t_plant_first if self.t_plant_first is not None \
            else self.t_first
        if start is not None and (self.t_lvdt is not None or self.k is None):
            self.plant.silence(self.t_last - start, self.rel(self.k))
        if self.t_answer is not None and self.t_lvdt is not None:
            self.ctrl.silence(self.t_lvdt - self.t_answer, self.unanswered_from)


REORDER_S = 0.05  # frames a loaded host queued out of order (per-CPU backlogs) are put back within this


def in_time_order(messages: Iterable[can.Message], horizon_s: float = REORDER_S) -> Iterator[can.Message]:
    """The log's frames by their receive stamps. On loopback multicast each CPU queues its own
    senders' frames, so the recorder may read a command before the LVDT frame it answers, stamped
    earlier; judged in read order the device would be blamed for the bench host's queueing."""
    held: list[tuple[float, int, can.Message]] = []
    newest = -math.inf
    for i, msg in enumerate(messages):
        t = float(msg.timestamp)
        newest = max(newest, t)
        heapq.heappush(held, (t, i, msg))
        while held[0][0] < newest - horizon_s:
            yield heapq.heappop(held)[2]
    while held:
        yield heapq.heappop(held)[2]


def _messages(run_dir: Path) -> Iterator[can.Message]:
    formats = can_log_formats(run_dir)
    if formats:
        yield from in_time_order(formats[0]())


def scan(run_dir: Path, plan: Plan, k_first: int | None, bench_windows: Iterable[tuple[int, int]] = ()) -> dict[str, Any]:
    """The device metrics of a run (metrics.DEVICE_LIMITS' names), `k_first` the run's first
    sample (None: the first LVDT in the log); bench windows in samples relative to it."""
    s = _Scan(plan, k_first, planned_windows(plan) + list(bench_windows))
    for msg in _messages(run_dir):
        s.feed(msg)
    s.finish()
    m: dict[str, Any] = {}
    for prefix, side in (("controller", s.ctrl), ("plant", s.plant)):
        for kind in ("bad_e2e", "counter_stuck", "wrong_echo", "non_finite", "out_of_range", "sample_stuck",
                     "sample_jump"):
            name = f"{prefix}_{kind}"
            if name in DEVICE_LIMITS:
                m[name] = side.wrong.get(kind, 0)
        m[f"{prefix}_silent_s"] = round(side.silent_s, 4)
        if prefix == "controller":
            m["controller_status_gap_s"] = round(side.status_gap_s, 4)
        m[f"{prefix}_frames_sent"] = dict(side.frames)
        m[f"{prefix}_first_fault_at"] = dict(side.first_at, **({"silent": side.silent_from}
                                                                if side.silent_from is not None else {}))
    if s.overruns:
        m["plant_overruns_reported"] = max(s.overruns) - min(s.overruns[0], max(s.overruns))
    return m


CAUSES = {"bad_e2e": "frames failing the E2E check (CRC, counter 15, length)", "counter_stuck":
          "frames repeating their E2E alive counter", "wrong_echo": "commands echoing a sample the plant did not send",
          "non_finite": "non-finite values (sent as the int32 indefinite)", "out_of_range": "values beyond the DBC's range",
          "sample_stuck": "LVDT frames repeating a sample (beyond 3 lockstep re-sends)",
          "sample_jump": "sample counter jumps with no gap in the E2E counter", "silent_s": "silent",
          "overruns_reported": "overruns its own status frames reported"}
GAPS = {"silent_s": "went silent for", "status_gap_s": "sent no EHA_ControllerStatus for"}


def judged_sides(plan: Plan) -> tuple[str, ...]:
    """The device under test's side: the controller (external or the bench's own, by the same
    rules), or an external plant; the bench's own node failing beside it is the bench's failure."""
    return ("plant",) if plan.external == "plant" else ("controller",)


def cause(m: dict[str, Any], failed: Iterable[str], plan: Plan) -> str:
    """The verdict's sentence: what the device did wrong, from the failing device criteria."""
    parts = []
    for name in failed:
        side, _, kind = name.partition("_")
        who = f"the external {side}" if plan.external == side else f"the {side}"
        at = m.get(f"{side}_first_fault_at", {}).get("silent" if kind == "silent_s" else kind)
        where = f" from sample {at}" if at is not None else ""
        if kind == "overrun_fraction":
            text = f"{who} reported overruns in {100 * m[name]:.3g}% of the run's samples"
        elif kind in GAPS:
            heard = sum(m.get(f"{side}_frames_sent", {}).values())
            text = (f"{who} was never heard on the bus" if not heard and side == "plant" else
                    f"{who} {GAPS[kind]} {m[name]:.3g} s{where}")
        else:
            text = f"{who} sent {m[name]} {CAUSES.get(kind, kind)}{where}"
        parts.append(text)
    return "device fault: " + "; ".join(parts) if parts else ""
