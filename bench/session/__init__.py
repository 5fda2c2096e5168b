"""One HIL session: start the plant and the controller, run the plan, stop, judge, record.

The parts, each a module: `topology` (which buses), `launch` (one description per node, a
process or a thread), `children` (process supervision), `forkserver` (node processes forked
from a warm interpreter), `bringup` (the ground station's script), `monitor` (while it runs),
`verdict` (metrics and judgement into one frozen `RunRecord`), `outputs` (writers over that
record). Every resource is acquired in an ExitStack: whatever fails, the children are stopped,
the logs and the .rrd are closed, and record.json is final.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeVar

import can

from bench.core import names
from bench.core.attach import record_bus
from bench.core.events import RunEvent
from bench.core.outcomes import RunOutcome
from bench.nodes.arming import BenchCommander
from bench.plans import placement
from bench.plans.plan import Plan
from bench.rundata import stream as telemetry_stream
from bench.rundata.recording import STOP_DRAIN_S, CanRecorder
from bench.rundata.rrd.writer import Arrivals, RerunWriter
from bench.rundata.stream import TelemetryStore
from bench.session import busguard, forkserver, launch
from bench.session import outputs as output_writers
from bench.session.bringup import bring_up, stop_on_bus
from bench.session.children import Children
from bench.session.ending import Ending
from bench.session.monitor import Monitor
from bench.session.outputs import Writer
from bench.session.record import RunRecord, atomic_write, machine, recorded_plan, versions
from bench.session.topology import Topology, plan_buses
from bench.session.verdict import CAN_LOG_LOST, Evidence, gather, judge
from protocols.runtime import transport
from protocols.runtime.mavlink import CONTROLLER_SYSID, PLANT_SYSID, GroundStation, free_udp_port
from protocols.runtime.mavlink.ground import STOP_DRAIN_S as GCS_STOP_DRAIN_S
from protocols.runtime.realtime import cpu_seconds

__all__ = ["ACQUISITIONS", "RunEvent", "RunRecord", "Session", "machine", "versions"]

# every resource a session acquires, in order: a test fails each in turn and checks the cleanup
ACQUISITIONS = ("recording.rrd", "ground_station", "can_recorder", "controller_side_recorder", "demand_streamer",
                "bench_command", "gateway", "controller", "plant")
T = TypeVar("T")


@dataclass
class Session:
    plan: Plan
    runs_dir: Path
    progress: bool = True
    run_id: str = field(default="")
    live: str = ""  # stream to a Rerun viewer as well: "spawn" or a gRPC URL (RerunWriter)
    outputs: tuple[Writer, ...] | None = None  # the callbacks over the finished record; None: outputs.WRITERS

    def __post_init__(self) -> None:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
        self.run_id = self.run_id or f"{stamp}-{names.check(self.plan.name, 'plan name')}"
        self.run_dir = names.child(self.runs_dir, self.run_id, "run id")
        self.events: list[RunEvent] = []
        self.signalled = ""  # SIGINT or SIGTERM received while the session ran
        self._monitor: Monitor | None = None

    def acquire(self, name: str, make: Callable[[], T]) -> T:
        """The one way a resource is acquired (a test overrides it to inject a failure by name)."""
        return make()

    def log(self, ev: RunEvent) -> None:
        self.events.append(ev)

    def run(self) -> RunRecord:
        top = plan_buses(self.plan)
        if not top.plant_bus.in_process_only:
            forkserver.note_session()  # from a process's second session on, nodes fork from a warm server
        # a SocketCAN channel is this session's alone while it runs (bench/session/busguard.py)
        claim = busguard.claim({top.plant_bus, top.controller_bus}, busguard.session_ids(self.plan.external))
        try:
            with _signals_stop(self._on_signal):
                return self._run(top)
        finally:
            claim.release()

    def _on_signal(self, name: str) -> None:
        """SIGINT or SIGTERM: the run ends as at Ctrl-C (nodes stopped, summary written, INVALID)."""
        self.signalled = self.signalled or name
        if self._monitor is not None:
            self._monitor.interrupted = self.signalled
        self.log(RunEvent(time.time(), "bench", "signal", f"{name} received: the session stops and records the run"))

    def _run(self, top: Topology) -> RunRecord:
        plan = self.plan
        # a CPU the machine lacks is refused here, before any file
        self.placement = placement.resolve(plan.cpus, plan.mode, top.plant_bus.in_process_only,
                                           int(plan.realtime.get("fifo", 0)))
        self.run_dir.mkdir(parents=True, exist_ok=False)
        record_bus(self.run_dir, top.plant_bus)  # bus.json, for `hil-bench attach`
        started = datetime.now(UTC).isoformat()
        t_wall0, cpu0 = time.monotonic(), cpu_seconds()
        atomic_write(self.run_dir / "record.json", json.dumps(
            {"run_id": self.run_id, "status": "running", "plan": recorded_plan(plan.to_dict()),
             "transport": str(top.plant_bus),
             "transport_reason": top.why, "placement": self.placement, "started_utc": started,
             "versions": versions(), "machine": machine(),
             "command": sys.argv}, indent=2, default=str))
        store = TelemetryStore(plan.first_sample, self.run_dir / telemetry_stream.FILE_NAME)
        arrivals = Arrivals()  # when telemetry came: events on the sample axis, live or built after the run
        children = Children(self.run_dir, self.log, self.plan.stop_grace_s)
        monitor: Monitor | None = None
        gcs: GroundStation | None = None
        recorders: list[CanRecorder] = []
        ending: Ending | None = None
        with ExitStack() as outer:
            rrd: RerunWriter | None = None
            try:
                if self.live or plan.rrd_after:  # else `hil-bench view RUN` builds it ([outputs] rrd = "on_demand")
                    rrd = self.acquire("recording.rrd", lambda: RerunWriter(
                        self.run_dir / "recording.rrd", self.run_id, 1.0 / plan.plant.io_hz, live=self.live,
                        arrivals=arrivals))
                    outer.callback(rrd.close)
                with ExitStack() as stack:  # unwound in reverse: children first, the ground station last
                    port = free_udp_port()
                    gcs = self.acquire("ground_station", lambda: GroundStation(
                        port, {PLANT_SYSID, CONTROLLER_SYSID}, telemetry_sink=store.sink,
                        tlog=self.run_dir / "mavlink.tlog"))
                    stack.callback(gcs.close)
                    self._recorders(top, stack, recorders)
                    streamer = self._streamer(top, stack)
                    commander = self.acquire("bench_command", lambda: BenchCommander(top.controller_bus))
                    stack.callback(commander.close)
                    stack.callback(time.sleep, 0.3)  # the last telemetry batches, after the children stop
                    stack.callback(children.stop_all, lambda: _ask_stop(gcs, children))
                    # first at the stop, nodes still up: Disarm after a normal end, EStop after an abort
                    stack.push(lambda kind, *_: stop_on_bus(commander, kind is not None or ending is not None, self.log))
                    # the recording is filled during the run only for a live viewer, else from the tables after it
                    monitor = self._monitor = Monitor(plan, children, store, rrd if self.live else None,
                                                      self.progress, self.log, arrivals)
                    monitor.interrupted = self.signalled
                    ending = self._drive(top, port, gcs, children, monitor, streamer, commander)
            except Exception as exc:  # the bench failed: record it, judge what there is
                ending = Ending.bench(f"bench error: {type(exc).__name__}: {exc}")
            if gcs is not None and gcs.cut:
                self.log(RunEvent(time.time(), "bench", "telemetry_cut", "ground station: telemetry still queued "
                                  f"after {GCS_STOP_DRAIN_S:g} s of draining at the stop was not read"))
            for r in recorders:
                if r.abandoned:  # frames still queued when the last drain ran out of time are not in the log
                    self.log(RunEvent(time.time(), "bench", "can_log_cut", f"CAN recorder (channel {r.channel}): "
                                      f"the last drain outlasted {STOP_DRAIN_S:g} s; {r.frames} frames recorded, "
                                      "the rest of the queue was not", fields={"frames": r.frames}))
                if r.read_errors:
                    self.log(RunEvent(time.time(), "bench", "can_log_unreadable", f"CAN recorder (channel {r.channel}): "
                                      f"{r.read_errors} datagrams or reads python-can could not decode",
                                      fields={"read_errors": r.read_errors}))
                if r.kernel_drops:  # judged in bench/session/verdict.py: the bus log is incomplete
                    self.log(RunEvent(time.time(), "bench", CAN_LOG_LOST, f"CAN recorder (channel {r.channel}): "
                                      f"its socket overflowed, {r.kernel_drops} frames are not in the bus log "
                                      f"({r.frames} are)", fields={"frames": r.kernel_drops, "channel": r.channel}))
            try:
                store.close()  # the ground station is closed: no batch comes after this
                if rrd is not None and self.live:
                    last = store.new_rows("plant"), store.new_rows("controller")
                    arrivals.note(*last)
                    rrd.push(*last)
                    rrd.flush()
                if gcs is not None:
                    self._node_events(gcs)
                evidence = Evidence(plan, self.run_dir, store,
                                    {n: (c.exit_code, c.exit_signal) for n, c in children.by_name.items()},
                                    monitor.rss if monitor else {}, _merged_counts(recorders),
                                    sum(r.write_errors for r in recorders),
                                    _in_run_share(monitor, t_wall0, cpu0),
                                    tuple(monitor.supervisor_faults) if monitor else ())
                record = self._record(evidence, ending, top, started, t_wall0)
            except Exception as exc:  # even gathering the evidence failed: the record still ends, INVALID
                why = (ending.reason + "; " if ending else "") + f"bench error after the run: {type(exc).__name__}: {exc}"
                record = RunRecord(self.run_id, self.run_dir, recorded_plan(plan.to_dict()), str(top.plant_bus),
                                   top.why, started,
                                   time.monotonic() - t_wall0, RunOutcome.INVALID, (), {}, {},
                                   tuple(self.events), why)
            if rrd is not None and not self.live:
                record = output_writers.recording_after_run(rrd, record, plan.scheduled_events(), round(
                    plan.duration_s * plan.plant.io_hz), monitor.marks if monitor else ())
            elif not (self.live or plan.rrd_after):
                record = output_writers.recording_on_demand(record, monitor.marks if monitor else ())
            record = _cpu_apart(record, monitor, t_wall0, cpu0)
            for writer in output_writers.WRITERS if self.outputs is None else self.outputs:
                writer(record)
            if rrd is not None and self.live:
                _rrd_events(rrd, plan, record)
        return record

    def _node_events(self, gcs: GroundStation) -> None:
        """The nodes' EHA_EVENTs as they are; STATUSTEXT of a device without them, read at that edge."""
        source = {PLANT_SYSID: "plant", CONTROLLER_SYSID: "controller"}
        for t, sysid, ev in gcs.node_events:
            self.log(RunEvent.from_node_event(t, source.get(sysid, str(sysid)), ev))
        for t, sysid, text, level in gcs.events:
            self.log(RunEvent.from_statustext(t, source.get(sysid, str(sysid)), text, level))

    def _recorders(self, top: Topology, stack: ExitStack, recorders: list[CanRecorder]) -> None:
        def open_recorder(spec: transport.TransportSpec, **kw: Any) -> CanRecorder:
            # the in-process bus: the recorder joins the channel as a plain python-can bus
            bus = (can.Bus(interface="virtual", channel=spec.channel) if spec.in_process_only
                   else transport.open_bus(spec, allow_lan=False))
            stack.callback(bus.shutdown)
            rec = CanRecorder(bus, self.run_dir, **kw)
            rec.start()
            stack.callback(rec.stop)
            return rec

        recorders.append(self.acquire("can_recorder", lambda: open_recorder(top.plant_bus)))
        if top.gateway:  # the gateway's other side: what the controller saw, in a log of its own
            recorders.append(self.acquire("controller_side_recorder", lambda: open_recorder(
                top.controller_bus, stem="can_controller_side", channel=2)))

    def _streamer(self, top: Topology, stack: ExitStack) -> Any:
        plan = self.plan
        if not plan.demand:
            return None
        from bench.nodes.demand import DemandStreamer

        streamer = self.acquire("demand_streamer", lambda: DemandStreamer(
            top.controller_bus, plan.demand, round(plan.duration_s * plan.plant.io_hz), 1.0 / plan.plant.io_hz,
            plan.first_sample))

        def stop() -> None:
            streamer.stop()
            self.log(RunEvent(time.time(), "bench", "demands_streamed", f"streamed {streamer.sent} position demands",
                              fields={"sent": streamer.sent}))

        stack.callback(stop)
        return streamer

    def _drive(self, top: Topology, port: int, gcs: GroundStation, children: Children, monitor: Monitor,
               streamer: Any, commander: BenchCommander) -> Ending | None:
        plan = self.plan
        as_thread = top.plant_bus.in_process_only
        if top.gateway:
            self.acquire("gateway", lambda: launch.start(
                launch.gateway(plan, top, self.run_dir, self.placement["gateway"]), children, as_thread))
            self.log(RunEvent(time.time(), "bench", "gateway", f"gateway joins plant bus {top.plant_bus} and "
                              f"controller bus {top.controller_bus}"))
        if plan.external != "controller":
            self.acquire("controller", lambda: launch.start(
                launch.controller(plan, top, port, self.run_dir, self.placement["controller"]), children, as_thread))
        if plan.external != "plant":
            self.acquire("plant", lambda: launch.start(
                launch.plant(plan, top, port, self.run_dir, self.placement["plant"]), children, as_thread))
        if plan.external:
            self.log(RunEvent(time.time(), "bench", "external", f"{plan.external} is external hardware on "
                              f"{top.plant_bus}: not started, judged from the bus log"))
        ending = bring_up(plan, gcs, children, self.log, streamer, commander)
        return ending if ending is not None else monitor.run(round(plan.duration_s * plan.plant.io_hz))

    def _record(self, ev: Evidence, ending: Ending | None, top: Topology, started: str, t_wall0: float) -> RunRecord:
        run = None
        try:
            run = gather(ev, self.events)
            outcome, judgements, metrics, procs, error = judge(ev, ending, self.events, run)
        except Exception as exc:  # judging failed: the record still ends, INVALID, saying why
            outcome, judgements, metrics, procs = RunOutcome.INVALID, (), {}, {}
            error = (ending.reason + "; " if ending else "") + f"bench error while judging: {type(exc).__name__}: {exc}"
        return RunRecord(
            run_id=self.run_id, run_dir=self.run_dir, plan=recorded_plan(self.plan.to_dict()),
            transport=str(top.plant_bus),
            transport_reason=top.why, started_utc=started, wall_s=time.monotonic() - t_wall0, outcome=outcome,
            judgements=judgements, metrics=metrics, processes=procs,
            events=tuple(sorted(self.events, key=lambda e: e.t)), error=error, data=run,
        )  # fmt: skip


@contextmanager
def _signals_stop(on_signal: Callable[[str], None]) -> Iterator[None]:
    """SIGINT and SIGTERM end the run cleanly while the session runs; only the main thread may take
    a signal (a session run from another thread, as two at once in one process, leaves them as they are)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    stops = (signal.SIGINT, signal.SIGTERM)
    prev = {s: signal.getsignal(s) for s in stops}
    for s in stops:
        signal.signal(s, lambda signum, _: on_signal(signal.Signals(signum).name))
    try:
        yield
    finally:
        for s, handler in prev.items():
            signal.signal(s, handler)


def _ask_stop(gcs: GroundStation, children: Children) -> None:
    """Each node still running is asked to stop; one that has exited is not waited for (each ask
    of a gone node cost its retries, 1.2 s, at the end of every run)."""
    for name, sysid in (("controller", CONTROLLER_SYSID), ("plant", PLANT_SYSID)):
        if name in children and not children.alive(name):
            continue
        try:
            gcs.command(sysid, "stop", timeout=0.6, retries=2)
        except Exception:  # a node already gone: the stop flags and signals follow
            pass


def _in_run_share(monitor: Monitor | None, t_wall0: float, cpu0: float) -> float:
    """The supervisor's share of a core from the first sample to the stop (issue 31's figure); the
    whole session's when no sample came."""
    if monitor is None or monitor.first is None or monitor.stop is None:
        return (cpu_seconds() - cpu0) / max(time.monotonic() - t_wall0, 1e-9)
    return (monitor.stop[1] - monitor.first[1]) / max(monitor.stop[0] - monitor.first[0], 1e-9)


def _cpu_apart(record: RunRecord, monitor: Monitor | None, t_wall0: float, cpu0: float) -> RunRecord:
    """A `supervisor_cpu` event: its CPU seconds before the first sample, during the run and after
    the stop (recorder stop and logs, tables, judging, recording.rrd), so the run's share is not
    charged with the work done around it."""
    if monitor is None or monitor.first is None or monitor.stop is None:
        return record
    (w1, c1), (w2, c2), c3 = monitor.first, monitor.stop, cpu_seconds()
    f = {"before_cpu_s": round(c1 - cpu0, 3), "before_s": round(w1 - t_wall0, 3), "run_cpu_s": round(c2 - c1, 3),
         "run_s": round(w2 - w1, 3), "run_cpu_share": round((c2 - c1) / max(w2 - w1, 1e-9), 4),
         "after_cpu_s": round(c3 - c2, 3), "after_s": round(time.monotonic() - w2, 3)}
    ev = RunEvent(time.time(), "bench", "supervisor_cpu", f"supervisor: {100 * f['run_cpu_share']:.1f}% of a core "
                  f"from the first sample to the stop ({f['run_cpu_s']:.2f} CPU s in {f['run_s']:.1f} s); "
                  f"{f['before_cpu_s']:.2f} CPU s before it, {f['after_cpu_s']:.2f} after the stop (recorder stop "
                  "and logs, tables, judging, recording.rrd)", fields=f)
    return replace(record, events=(*record.events, ev))


def _merged_counts(recorders: list[CanRecorder]) -> dict[str, int]:
    return recorders[0].counts_by_name() if recorders else {}


def _rrd_events(rrd: RerunWriter, plan: Plan, record: RunRecord) -> None:
    rrd.log_run(record, plan.scheduled_events(), round(plan.duration_s * plan.plant.io_hz))
