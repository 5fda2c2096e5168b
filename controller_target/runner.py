"""The controller's loop: triggered by each LVDT frame (default) or on its own clock.

Housekeeping (status frame, LVDT timeout, supervisor commands, heartbeat loss) runs every
10 ms between frames; nothing in the loop logs or touches MAVLink directly.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from controller_target.node import (
    MODE_IDLE,
    R_SUPERVISOR_LOST,
    TELEMETRY_COLUMNS,
    ControllerNode,
)
from controller_target.references import Streamed
from protocols.e2e import Verdict
from protocols.runtime.runner import NodeRunner

HOUSEKEEPING_S = 0.01
STATUS_S = 0.1
DEMAND_WAIT_S = 1.0  # lockstep: wait this long for a streamed demand (less than the plant's lockstep timeout)


@dataclass
class RunOptions:
    clock: str = "trigger"  # "trigger": one step per LVDT frame; "internal": own 1 kHz deadlines
    duration_s: float = 0.0
    supervisor_timeout_s: float = 3.0
    exit_on_supervisor_loss_s: float = 6.0
    lockstep: bool = False  # the plant paces the run: nothing here may depend on wall time
    spin_us: float = 0.0  # lockstep: poll the bus this long before sleeping (under SCHED_FIFO only)


class ControllerRunner(NodeRunner[ControllerNode, RunOptions]):
    name = "controller"
    columns = TELEMETRY_COLUMNS

    def _prepare(self) -> None:
        self._t_first: float | None = None
        self._k_first = 0
        self._next_status = 0.0
        self._next_safe = 0.0
        self._started = time.monotonic()

    def _telemetry(self, lateness: float, compute: float) -> None:
        if self.ring is None:
            return
        n = self.node
        r = self.ring.row()
        r[0] = n.k
        r[1] = n.last_ref
        r[2] = self._last_y
        r[3:11] = n.internals
        r[11] = n.last_cmd
        r[12] = lateness * 1e6
        r[13] = compute * 1e6
        self.ring.commit()

    def _handle(self, msg: object, now: float) -> bool:
        """True when a command was sent for a fresh LVDT sample."""
        got = self.node.receiver.receive(msg)  # type: ignore[arg-type]
        if got is None:
            return False
        name, values, verdict = got
        if name != "EHA_LVDT":
            self.node.on_other(name, values)
            return False
        if verdict is Verdict.REPEAT:  # the plant re-sends a sample whose answer it missed: answer again
            again = self.node.repeat_answer()
            if again is not None and not self.node.silent:
                self.bus.send(again)
            return False
        if self.opt.clock == "internal":
            self._latest = values
            return False
        if self.opt.lockstep:
            self._await_demand(int(values["Sample"]))
        c0 = time.perf_counter()
        self._last_y = float(values["Position"])
        cmd = self.node.on_lvdt(values, now)
        n = self.node.k - self.node.clock.origin
        if n % 50 == 0:
            self.node.receiver.mark(n)
        compute = time.perf_counter() - c0  # estimator + law + encode, not the send
        if not self.node.silent:
            self.bus.send(cmd)
        # arrival jitter: lateness against the earliest arrival seen so far on the sample grid
        expected = (self._t_first or 0.0) + (self.node.k - self._k_first) * self.node.config.period
        if self._t_first is None or now < expected:
            self._t_first, self._k_first, expected = now, self.node.k, now
        self._telemetry(now - expected, compute)
        self._send_telemetry()
        return True

    def _await_demand(self, raw: int) -> None:
        """Lockstep: the streamed demand for this sample is an input like the LVDT, so wait for it
        (the plant waits for this command); a demand still missing after DEMAND_WAIT_S is late."""
        ref = self.node.reference
        if not isinstance(ref, Streamed):
            return
        k = self.node.clock.nearest(raw)
        deadline = time.monotonic() + DEMAND_WAIT_S
        while not ref.has(k) and not self.stop:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            msg = self.bus.recv(left)
            got = self.node.receiver.receive(msg) if msg is not None else None
            if got is not None and got[0] != "EHA_LVDT":  # no other LVDT comes before this one is answered
                self.node.on_other(got[0], got[1])

    def _housekeeping(self, now: float) -> None:
        node, link = self.node, self.link
        # in lockstep a slow plant is not a lost LVDT: the plant declares a silent side, on samples
        # the safe output goes out at most once a control period: at 10 Hz, one housekeeping tick
        # per 10 ms sent ten times the bus's own rate (7,900 zero commands in a SocketCAN guest run)
        if not self.opt.lockstep and node.check_lvdt_timeout(now) and not node.silent and now >= self._next_safe:
            self.bus.send(node.zero_command())
            self._next_safe = now + node.config.period
        if now >= self._next_status:
            self.bus.send(node.status_frame())
            self._next_status = now + STATUS_S
        if link is not None:
            while link.pending_commands:
                link.pending_commands.popleft()  # already applied by the handler
            link.events(node.events)
            age = link.gcs_age(now)
            if self.opt.supervisor_timeout_s > 0 and age > self.opt.supervisor_timeout_s:
                if node.armed:
                    node.disarm(R_SUPERVISOR_LOST)
                    self.bus.send(node.zero_command())
                if age > self.opt.exit_on_supervisor_loss_s and now - self._started > self.opt.exit_on_supervisor_loss_s:
                    self.stop.set("supervisor heartbeat lost")
        if self.opt.duration_s > 0 and node.k0 is not None and (node.k - node.k0) * node.config.period >= self.opt.duration_s:
            self.stop.set("duration reached")

    def _loop(self) -> None:
        self._last_y = 0.0
        self._latest: dict[str, float] | None = None
        next_hk = time.monotonic()
        period = self.node.config.period
        next_tick = time.monotonic() + period
        if self.opt.lockstep:
            self._lockstep_spin(self.opt.spin_us)
        while not self.stop:
            now = time.monotonic()
            wait = max(0.0, next_hk - now)
            if self.opt.clock == "internal":
                wait = min(wait, max(0.0, next_tick - now))
            msg = self.bus.recv(wait)
            now = time.monotonic()
            if msg is not None:
                self._handle(msg, now)
            if self.opt.clock == "internal" and now >= next_tick:
                if self._latest is not None and self.node.mode != MODE_IDLE:
                    c0 = time.perf_counter()
                    self._last_y = float(self._latest["Position"])
                    cmd = self.node.on_lvdt(self._latest, now)
                    if not self.node.silent:
                        self.bus.send(cmd)
                    self._latest = None
                    self._telemetry(now - next_tick, time.perf_counter() - c0)
                next_tick += period
                if now - next_tick > period:  # after a stall: skip, never burst
                    next_tick = now + period
            if now >= next_hk:
                self._housekeeping(now)
                next_hk = now + HOUSEKEEPING_S

    def _after_loop(self) -> None:
        self.node.disarm(self.node.reason)
        self.bus.send(self.node.zero_command())
