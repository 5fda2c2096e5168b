"""What the plant's and the controller's runners share: the loop's frame and the report.

A runner owns time for one node: it sets up the real-time environment (timer slack, GIL
handoff, collector out of the cycle), measures the loop's wall and CPU time, and writes the
report at exit; subclasses write only the loop itself (`_loop`).
"""

from __future__ import annotations

import sys
from abc import ABC, abstractmethod
from pathlib import Path
from typing import ClassVar, Generic, TypeVar

from protocols.nodeevents import EventCode, NodeEvent
from protocols.runtime.mavlink import ComponentLink, TelemetryRing
from protocols.runtime.realtime import (
    LoopUsage,
    StopFlag,
    gc_quiet,
    scheduling,
    set_gil_switch_interval,
    set_timer_slack_ns,
    spin_permitted,
    write_json_atomic,
)
from protocols.runtime.transport.nodebus import NodeBus

LOOP_FLUSH_ROWS = 20  # telemetry rows the loop sends itself, after its frame: five messages, one datagram

NodeT = TypeVar("NodeT")  # the node a runner steps (PlantNode, ControllerNode)
OptionsT = TypeVar("OptionsT")  # that runner's RunOptions


class NodeRunner(ABC, Generic[NodeT, OptionsT]):
    name: ClassVar[str]  # "plant" or "controller": in status texts, and its telemetry stream's name on MAVLink
    columns: ClassVar[tuple[str, ...]]

    def __init__(self, node: NodeT, bus: NodeBus, options: OptionsT, link: ComponentLink | None = None,
                 stop: StopFlag | None = None) -> None:
        self.node = node
        self.bus = bus
        self.opt = options
        self.link = link
        self.stop = stop if stop is not None else StopFlag()  # an unset StopFlag is falsy: never `stop or ...`
        self.ring: TelemetryRing | None = link.ring(self.name, len(self.columns)) if link else None
        self.exit_reason = ""
        self.peer_silent = False  # the peer answered nothing through every lockstep re-send (exit PEER_SILENT)
        self.usage = LoopUsage()
        self.spin: dict[str, object] = {"requested_us": 0, "applied_us": 0, "why": "real time: never"}
        self._prepare()

    def _prepare(self) -> None:
        """The subclass's own state, set once the shared state above is (so no subclass repeats __init__)."""

    def run(self) -> str:
        set_timer_slack_ns(1000)
        set_gil_switch_interval()
        with gc_quiet(), self.usage:
            self._loop()
        self.exit_reason = self.stop.reason
        self._after_loop()
        if self.link is not None:
            self.link.event(NodeEvent(EventCode.STOPPED, f"{self.name} stopped: {self.exit_reason}"))
        return self.exit_reason

    def _send_telemetry(self) -> None:
        """Call where the loop has just sent its frame and would wait: a datagram's worth of rows goes
        out from here, so the link thread rarely packs any (while it did, the loop's sends
        waited for the GIL, steps 10-30 at a time)."""
        ring = self.ring
        if ring is not None and ring.written - ring.read >= LOOP_FLUSH_ROWS and self.link is not None:
            self.link.send_telemetry()

    def _lockstep_spin(self, spin_us: float) -> None:
        """Lockstep: the bus polls up to `spin_us` before sleeping, where the loop's policy makes that
        pay (protocols.runtime.realtime.spin_permitted); what was applied goes to stderr and to the report."""
        ok, why = spin_permitted() if spin_us > 0 else (False, "off")
        applied = spin_us if ok else 0
        self.spin = {"requested_us": spin_us, "applied_us": applied, "why": why}
        self.bus.spin_s = applied * 1e-6
        if spin_us > 0:
            print(f"{self.name}: lockstep: polls the bus {applied:g} us before sleeping ({why})", file=sys.stderr,
                  flush=True)

    @abstractmethod
    def _loop(self) -> None:
        """Until self.stop: the node's cycles. No logging, no allocation that can be avoided."""

    def _after_loop(self) -> None:
        """Leave the node safe (default: nothing)."""
        return None

    def write_report(self, path: Path) -> None:
        report = {"exit_reason": self.exit_reason, "wire": self.bus.wire.name, "tx": self.bus.tx.as_dict(),
                  "rx_bus": self.bus.rx_counts(),
                  **self.node.counters(), "usage": self.usage.as_dict(), "scheduling": scheduling(), "spin": self.spin}
        if self.ring is not None:
            report["telemetry_overflow"] = self.ring.overflow
        write_json_atomic(path, report)
