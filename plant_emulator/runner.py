"""The plant's loops: real time on absolute deadlines, and lockstep paced by the controller.

Real time: a command is applied from the substep it arrived in (so sensor-to-command latency
is physical); after a stall the missed periods are integrated with the held command, counted
as overruns and as periods swallowed (never sent), reported as a bench fault, and kept out of
the watchdog's count; simulated time follows wall time, and the sample counter shows the gap
(MODEL.md, "After a stall").
Lockstep: publish sample k, wait for the command echoing k, advance exactly one period. An
answer that does not come within timeout / (repeats + 1) gets sample k re-sent (its LVDT frame
marked Repeat, same data, next alive counter), up to `repeats` times, before the controller is
declared silent: a lost pacing frame costs time, never the run or its trajectory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from plant_emulator.node import MODE_LOCKSTEP, MODE_REALTIME, TELEMETRY_COLUMNS, PlantNode
from protocols.e2e import MAX_REPEATS
from protocols.nodeevents import EventCode, NodeEvent
from protocols.runtime.runner import NodeRunner

STALL_REPORT_S = 0.01  # a stall this long is reported as it happens (a STALL event); every one is counted
LATE_READS = 64  # frames a late period still takes off the bus before it steps
STOP_POLL_S = 0.1  # a lockstep wait looks at the stop flag this often


@dataclass
class RunOptions:
    mode: str = "realtime"  # or "lockstep"
    duration_s: float = 0.0  # 0 = until stopped
    lockstep_timeout_s: float = 2.0  # no answer to a sample within this: the controller is silent
    lockstep_repeats: int = MAX_REPEATS  # re-sends of the sample within that time (0 = none)
    supervisor_timeout_s: float = 3.0  # no GCS heartbeat for this long: stop (0 = ignore)
    spin_us: float = 0.0  # lockstep: poll the bus this long before sleeping (under SCHED_FIFO only)


class PlantRunner(NodeRunner[PlantNode, RunOptions]):
    name = "plant"
    columns = TELEMETRY_COLUMNS

    def _prepare(self) -> None:
        self.period = 1.0 / self.node.rates.io_hz
        self._publish_time = np.zeros(1024)
        self.lateness: list[float] = []

    # --- shared per-cycle work ---
    def _publish(self) -> None:
        """The LVDT frame goes out before the others are built: the controller's step waits on it alone."""
        bus = self.bus
        bus.send(self.node.lvdt_frame())
        self._publish_time[self.node.sample & 1023] = time.monotonic()
        for msg in self.node.other_frames():
            bus.send(msg)

    def _telemetry(self, cmd: float, lateness: float, compute: float, latency: float) -> None:
        if self.ring is None:
            return
        r = self.ring.row()
        s = self.node.state
        r[0] = self.node.sample
        r[1] = s[0]
        r[2] = s[1]
        r[3] = s[2]
        r[4] = s[3]
        r[5] = self.node.friction()
        r[6] = s[4]
        r[7] = self.node.motor_speed()
        r[8] = cmd
        r[9] = lateness * 1e6
        r[10] = compute * 1e6
        r[11] = latency * 1e6
        self.ring.commit()

    def _housekeeping(self) -> bool:
        """Commands from the supervisor, heartbeat loss, duration. False = stop."""
        link = self.link
        node = self.node
        node.receiver.mark(node.sample - node.first_sample)
        if link is not None:
            while link.pending_commands:
                name, args = link.pending_commands.popleft()
                if name == "stop":
                    self.stop.set("stop command")
                elif name == "reset":
                    node.reset_watchdog()
                elif name == "estop":
                    node.held_cmd = 0.0
                    node.overrides["stall"] = 1.0
            link.events(node.events)
            if self.opt.supervisor_timeout_s > 0 and link.gcs_age(time.monotonic()) > self.opt.supervisor_timeout_s:
                self.stop.set("supervisor heartbeat lost")
        if self.opt.duration_s > 0 and node.sample - node.first_sample >= round(self.opt.duration_s * node.rates.io_hz):
            self.stop.set("duration reached")
        return not self.stop

    def wait_start(self, timeout_s: float = 60.0) -> bool:
        """Heartbeat and the bus serviced, until the ground station says start. False when stopped
        instead. The bus is read while waiting as an ECU's CAN RX is: left unread, the frames sent
        meanwhile (the controller's status) queue up in the socket, and a slow host then spends the
        first lockstep period's timeout working through that backlog instead of the answer."""
        link = self.link
        if link is None:
            return True
        t0 = time.monotonic()
        while not self.stop:
            if any(c[0] == "start" for c in link.pending_commands):
                link.pending_commands.clear()
                return True
            now = time.monotonic()
            if now - t0 > timeout_s:
                self.stop.set("no start command from the ground station")
            elif now - t0 > 10 and link.gcs_age(now) > max(self.opt.supervisor_timeout_s, 10):
                self.stop.set("ground station lost before start")
            msg = self.bus.recv(0.005)
            if msg is not None:
                self.node.on_frame(msg, time.monotonic())
        return False

    def _loop(self) -> None:
        if self.opt.mode == "lockstep":
            self._run_lockstep()
        else:
            self._run_realtime()

    def _run_realtime(self) -> None:
        node, bus = self.node, self.bus
        node.mode = MODE_REALTIME
        period = self.period
        nsub = node.rates.substeps
        h = period / nsub
        cmds = node.cmds
        deadline = time.monotonic()
        self._publish()
        while True:
            period_start = deadline
            deadline += period
            cmds[:] = node.held_cmd
            held = node.held_cmd  # what the motor had before this period's frames: a stall's periods keep it
            latency = -1.0
            late_reads = 0
            while True:
                # a late period still takes what is waiting (at most LATE_READS frames): a plant that
                # only read when early would, behind for good on a slow host, never see a command
                left = deadline - time.monotonic()
                if left <= 0:
                    late_reads += 1
                    if late_reads > LATE_READS:
                        break
                msg = bus.recv(max(left, 0.0))
                if msg is None:
                    if left <= 0:
                        break
                    continue
                now = time.monotonic()
                w = node.on_frame(msg, now)
                if w is not None:
                    j = min(max(int((now - period_start) / h), 0), nsub - 1)
                    cmds[j:] = w
                    latency = now - self._publish_time[node.last_echo & 1023]
            now = time.monotonic()
            lateness = now - deadline
            c0 = time.perf_counter()
            missed = int(lateness / period)
            if missed > 0 and node.last_valid_cmd_time is not None:
                node.last_valid_cmd_time += missed * period  # the bench's stall is not the controller's silence
            if node.check_watchdog(now):
                cmds[:] = 0.0
            applied = float(cmds[-1])
            node.advance(cmds)
            if missed > 0:  # a stall: integrate what the rig lived through, do not burst frames
                node.overruns += missed
                node.periods_swallowed += missed
                if missed * period >= STALL_REPORT_S:  # at the first sample it swallowed
                    node.events.append(NodeEvent(EventCode.STALL, f"bench fault at sample {node.sample}: stall, {missed} "
                                                 f"swallowed", node.sample, {"swallowed": missed}))
                for _ in range(missed):
                    cmds[:] = held
                    node.advance(cmds)
                deadline += missed * period
            elif lateness > 0.5 * period:
                node.overruns += 1
            compute = time.perf_counter() - c0  # the model (and any catch-up), not the sends
            self._publish()
            self._telemetry(applied, lateness, compute, latency)
            self._send_telemetry()
            if (node.sample - node.first_sample) % 50 == 0 and not self._housekeeping():
                break

    def _answer_to(self, k: int, deadline: float) -> float:
        """Lockstep: the latency of the command echoing sample k, or -1 when none came by the deadline."""
        node, bus = self.node, self.bus
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or self.stop:  # a SIGTERM while waiting ends the wait, not the lockstep timeout
                return -1.0
            msg = bus.recv(min(left, STOP_POLL_S))
            if msg is None:
                continue
            now = time.monotonic()
            if node.on_frame(msg, now) is not None and node.last_echo == k:
                return now - self._publish_time[k & 1023]

    def _run_lockstep(self) -> None:
        node, bus = self.node, self.bus
        node.mode = MODE_LOCKSTEP
        cmds = node.cmds
        timeout = self.opt.lockstep_timeout_s
        repeats = max(0, self.opt.lockstep_repeats)
        wait = timeout / (repeats + 1)
        self._lockstep_spin(self.opt.spin_us)
        self._publish()
        while True:
            k = node.sample
            latency = -1.0
            for attempt in range(repeats + 1):
                if attempt:
                    bus.send(node.repeat_lvdt())
                latency = self._answer_to(k, time.monotonic() + wait)
                if latency >= 0 or self.stop:
                    node.recoveries += int(attempt > 0 and latency >= 0)  # latency is numpy: keep the count an int
                    break
            if self.stop:  # stopped while waiting: the stop's own reason, not a silent controller
                break
            if latency < 0:
                self.peer_silent = True
                self.stop.set(f"lockstep: controller silent, no command echoing sample {k} within {timeout} s "
                              f"({repeats} re-sends)")
                break
            c0 = time.perf_counter()
            cmds[:] = node.held_cmd
            node.advance(cmds)
            compute = time.perf_counter() - c0
            self._publish()
            self._telemetry(float(cmds[-1]), 0.0, compute, latency)
            self._send_telemetry()
            if (node.sample - node.first_sample) % 50 == 0 and not self._housekeeping():
                break
