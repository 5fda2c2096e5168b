"""Monitoring: while the run goes, move telemetry to the recording, fire planned kills, sample
memory, draw progress, and notice an abnormal end. Returns None at a normal end, else an `Ending`."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from bench.core.events import RunEvent
from bench.judging import reactions as faults
from bench.judging import stalls as bf
from bench.plans.plan import Plan
from bench.rundata.rrd.writer import Arrivals, RerunWriter
from bench.rundata.stream import TelemetryStore
from bench.session.children import Children
from bench.session.ending import Ending
from protocols.runtime.realtime import cpu_seconds
from protocols.telemetry import PLANT as PC

RSS_EVERY_S = 5.0  # resident memory of every process, sampled for soak runs
STALL_S = 3.0  # an external plant: no new controller sample this long ends the run (the device stopped)
LIVE_FAULT_EVENTS = 200  # bench faults logged as run events as they happen (the 60-minute soak saw 4,025)


def wall_limit(plan: Plan) -> float:
    return plan.timeout_s or (plan.duration_s * (1.5 if plan.mode == "realtime" else 40.0) + 30.0)


def may_end_early(plan: Plan) -> bool:
    """Lockstep with a silenced or killed controller, or pacing frames lost on the bus: the plant
    ending on its lockstep timeout is the expected reaction, judged by the criteria."""
    return plan.mode == "lockstep" and any(faults.may_stall_lockstep(e) for e in plan.scheduled_events())


class Monitor:
    def __init__(self, plan: Plan, children: Children, store: TelemetryStore, rrd: RerunWriter | None,
                 progress: bool, log: Callable[[RunEvent], None] | None = None,
                 arrivals: Arrivals | None = None) -> None:
        """rrd: the recording written live (--live), else None: it is built from the tables after
        the run, with `marks` (the faults seen as they happened) and `arrivals`."""
        self.plan = plan
        self.children = children
        self.store = store
        self.rrd = rrd
        self.arrivals = arrivals if arrivals is not None else Arrivals()
        self.marks: list[tuple[int, str]] = []  # (sample, text) of each significant fault, for a recording built later
        self.progress = progress
        self.interrupted = ""  # the signal's name, set by the session's SIGINT/SIGTERM handler
        self.rss: dict[str, list[tuple[float, int]]] = {}  # process -> (s since start, resident KiB)
        self.log = log
        self.scanner = bf.LiveScanner(1.0 / plan.plant.io_hz, bf.Tolerance.from_dict(plan.bench_faults))
        self.supervisor_faults: list[bf.Fault] = []  # the monitor's own lateness, judged with the plant's
        self.live_faults = 0  # significant bench faults seen as they happened
        # the run's own span, the first sample seen to the stop, as (monotonic s, process CPU s): the
        # supervisor's share is judged over it, its bring-up and post-run seconds apart
        self.first: tuple[float, float] | None = None
        self.stop: tuple[float, float] | None = None

    def bench_faults(self, plant_rows: object, tick_late_s: float, k_before: int | None) -> None:
        """Bench timing faults as they happen: in the plant's new rows, and this loop's own lateness."""
        if self.plan.mode != "realtime" or self.plan.external == "plant":
            return
        found = self.scanner.feed(plant_rows, 0, PC["lateness_us"])  # type: ignore[arg-type]
        if tick_late_s > bf.SUPERVISOR_BEHIND_S and k_before is not None and self.scanner.k_last is not None:
            f = bf.Fault(k_before + 1, self.scanner.k_last, bf.SUPERVISOR_BEHIND, worst_late_us=tick_late_s * 1e6)
            self.supervisor_faults.append(f)
            found.append(f)
        for f in (f for f in found if f.significant(self.scanner.tol.late_periods)):
            if self.rrd is not None:
                self.rrd.event(f.first, f.describe(), level="WARN")  # every one, on disk
            else:
                self.marks.append((f.first, f.describe()))  # every one, in the recording built after the run
            self.live_faults += 1
            if self.log is None or self.live_faults > LIVE_FAULT_EVENTS + 1:
                continue
            if self.live_faults > LIVE_FAULT_EVENTS:  # a soak has thousands: the run's events stay bounded
                self.log(RunEvent(time.time(), "bench", "bench_faults_more", f"more than {LIVE_FAULT_EVENTS} bench "
                                  "faults: the rest are in recording.rrd, and every window in summary.json "
                                  "metrics.bench_faults", f.first))
                continue
            self.log(RunEvent(time.time(), "bench", "bench_fault", f.describe(), f.first,
                              {"kind": f.kind, "last_sample": f.last, "swallowed": f.swallowed,
                               "worst_late_us": f.worst_late_us}))

    def sample_rss(self, t: float) -> None:
        for name, pid in {"supervisor": os.getpid(), **self.children.pids()}.items():
            kib = _rss_kib(pid)
            if kib is not None:
                self.rss.setdefault(name, []).append((round(t, 1), kib))

    def run(self, n_total: int) -> Ending | None:
        try:
            return self._watch(n_total)
        finally:
            self.stop = (time.monotonic(), cpu_seconds())

    def _watch(self, n_total: int) -> Ending | None:
        plan, ch = self.plan, self.children
        limit = wall_limit(plan)
        period = 1.0 / plan.plant.io_hz
        t0 = time.monotonic()
        last_draw = next_rss = 0.0
        done_k = 0
        kills = sorted((e for e in plan.scheduled_events() if e.action == "kill"), key=lambda e: e.sample)
        k_first: int | None = None
        t_moved = t0
        while True:
            t_tick = time.monotonic() + 0.2
            time.sleep(0.2)
            if time.monotonic() >= next_rss:  # memory of every process, for soak runs and leaks
                self.sample_rss(time.monotonic() - t0)
                next_rss = time.monotonic() + RSS_EVERY_S
            plant_rows, ctrl_rows = self.store.new_rows("plant"), self.store.new_rows("controller")
            self.arrivals.note(plant_rows, ctrl_rows)
            if self.rrd is not None:
                self.rrd.push(plant_rows, ctrl_rows)
            self.bench_faults(plant_rows, time.monotonic() - t_tick, self.scanner.k_last)
            progress_rows = ctrl_rows if plan.external == "plant" else plant_rows
            if progress_rows is not None and progress_rows.size:
                if k_first is None:
                    k_first, self.first = int(progress_rows[0, 0]), (time.monotonic(), cpu_seconds())
                done_k = int(progress_rows[-1, 0]) - k_first
            now = time.monotonic()
            if self.progress and now - last_draw > (0.5 if sys.stderr.isatty() else 10.0):
                _progress(done_k, n_total, now - t0, period)
                last_draw = now
            while kills and done_k >= kills[0].sample:
                ev = kills.pop(0)
                ch.kill(ev.target, ev.sample)
            ch.reap()
            if progress_rows is not None and progress_rows.size:
                t_moved = now
            if plan.external == "plant":  # the real rig never ends: the controller's samples tell the duration
                if done_k + 1 >= n_total:  # samples k_first .. k_first + n_total - 1: the run's all
                    if self.progress:
                        _progress(n_total, n_total, now - t0, period, end=True)
                    return None
                if now - t_moved > STALL_S:  # the rig stopped (or never came): the verdict reads the bus for why
                    return Ending.stalled(f"external plant: no new sample for {STALL_S:g} s " + (
                        f"after sample {done_k}" if k_first is not None else "and none before"))
            elif not ch.alive("plant"):
                return self._plant_ended(done_k, n_total, now - t0)
            if plan.external != "controller" and not ch.alive("controller") and "controller" not in ch.planned_kills:
                return Ending.device(f"controller ended abnormally ({ch['controller'].how_it_ended()}); "
                                     "see controller.log")
            if "gateway" in ch and not ch.alive("gateway"):
                return Ending.bench(f"gateway ended abnormally ({ch['gateway'].how_it_ended()}); see gateway.log")
            if self.interrupted:
                how = "interrupted (Ctrl-C)" if self.interrupted == "SIGINT" else f"stopped by {self.interrupted}"
                return Ending.bench(f"{how}: the bench was stopped before the run's end; the nodes were stopped")
            if now - t0 > limit:
                return Ending.stalled(f"timeout: the run took more than {limit:.0f} s of wall time")

    def _plant_ended(self, done_k: int, n_total: int, elapsed: float) -> Ending | None:
        from protocols.exits import NodeExit

        c = self.children["plant"]
        if self.progress:
            _progress(n_total if not c.exit_code else done_k, n_total, elapsed, 1.0 / self.plan.plant.io_hz, end=True)
        planned_end = c.exit_code == NodeExit.PEER_SILENT and may_end_early(self.plan)
        if c.exit_code not in (None, 0) and "plant" not in self.children.planned_kills and not planned_end:
            if c.exit_code == NodeExit.PEER_SILENT:  # lockstep: the device under test stopped answering
                return Ending.device("plant ended: the controller went silent in lockstep; see plant.log")
            return Ending.bench(f"plant ended abnormally ({c.how_it_ended()}); see plant.log")
        return None


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def _progress(k: int, n: int, elapsed: float, period: float, end: bool = False) -> None:
    """The run's own time (its samples') beside the wall time: lockstep runs at its own speed."""
    frac = min(1.0, k / n) if n else 1.0
    bar = "#" * int(30 * frac)
    tty = sys.stderr.isatty()  # a log file gets a line every 10 s instead of carriage returns
    sys.stderr.write(("\r" if tty else "") + f"  [{bar:<30}] {100 * frac:5.1f}%  t = {k * period:6.1f} of "
                     f"{n * period:g} s  ({elapsed:.1f} s wall)" + ("\n" if end or not tty else ""))
    sys.stderr.flush()



