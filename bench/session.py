"""One HIL session: start the plant and the controller, run the plan, stop, judge, record.

Children run as separate processes, each in its own process group (threads of this process
on the `virtual` transport). Nothing is left behind: on the end of the run, Ctrl-C, a
timeout or a crash, every child is stopped, then terminated, then killed.
"""

from __future__ import annotations

import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import can

from bench import faults
from bench import metrics as metrics_mod
from bench.criteria import Outcome, judge_all
from bench.errors import BenchError
from bench.plan import Plan
from bench.recording import CanRecorder, RerunWriter, TelemetryStore
from controller_target.node import PARAMS as CTRL_PARAMS
from protocols import transport
from protocols.mavlink import CONTROLLER_SYSID, PLANT_SYSID, GroundStation, free_udp_port
from protocols.realtime import cpu_seconds
from protocols.schedule import Schedule
from protocols.transport import TransportSpec

HEARTBEAT_TIMEOUT_S = 60.0  # children compile their numba kernels before the first heartbeat
RSS_EVERY_S = 5.0  # resident memory of every process, sampled for soak runs


@dataclass(frozen=True)
class RunRecord:
    """Everything a run produced, frozen; every output file is a function of it."""

    run_id: str
    run_dir: Path
    plan: dict[str, Any]
    transport: str
    transport_reason: str
    started_utc: str
    wall_s: float
    verdict: str
    judgements: tuple[dict[str, Any], ...]
    metrics: dict[str, Any]
    processes: dict[str, Any]
    events: tuple[tuple[float, str, str], ...]
    error: str = ""


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("eha-hil-bench", "python-can", "cantools", "pymavlink", "numpy", "numba", "rerun-sdk"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def machine() -> dict[str, Any]:
    return {"host": platform.node(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "loadavg": list(os.getloadavg())}


@dataclass
class _Child:
    name: str
    proc: subprocess.Popen | None = None
    thread: threading.Thread | None = None
    stop: Any = None
    exit_code: int | None = None
    exit_signal: str = ""
    log: Path | None = None


@dataclass
class Session:
    plan: Plan
    runs_dir: Path
    progress: bool = True
    run_id: str = field(default="")
    live: str = ""  # stream to a Rerun viewer as well: "spawn" or a gRPC URL (RerunWriter)

    def __post_init__(self) -> None:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
        self.run_id = self.run_id or f"{stamp}-{self.plan.name}"
        self.run_dir = self.runs_dir / self.run_id
        self.children: dict[str, _Child] = {}
        self.events: list[tuple[float, str, str]] = []
        self.planned_kills: dict[str, int] = {}
        self.rss: dict[str, list[tuple[float, int]]] = {}  # process -> (s since start, resident KiB)
        self._interrupted = False

    # --- transport ---
    def _transport(self) -> tuple[TransportSpec, str]:
        spec, why = transport.resolve_auto(transport.parse(self.plan.transport))
        if spec.kind == "isolated" and spec.port == transport.DEFAULT_PORT:
            spec = spec.with_port(free_udp_port())  # one port per bus, per session
        if spec.kind == "virtual":
            spec = TransportSpec("virtual", channel=f"eha-{uuid.uuid4().hex[:8]}")
        return spec, why

    # --- children ---
    def _plant_argv(self, spec: TransportSpec, port: int) -> list[str]:
        ps = self.plan.plant
        argv = [sys.executable, "-m", "plant_emulator", "run", "--transport", str(spec), "--preset", ps.preset,
                "--mode", self.plan.mode, "--rate", repr(ps.io_hz), "--substeps", str(ps.substeps),
                "--speed-hz", repr(ps.speed_hz), "--pressure-hz", repr(ps.pressure_hz),
                "--status-hz", repr(ps.status_hz), "--watchdog", repr(ps.watchdog_s), "--seed", str(self.plan.seed),
                "--duration", repr(self.plan.duration_s), "--mavlink", f"127.0.0.1:{port}",
                "--sysid", str(PLANT_SYSID), "--wait-start", "--report", str(self.run_dir / "plant.report.json"),
                "--events", self._events_json(), *self._rt_flags()]
        for k, v in ps.perturbation.items():
            argv += ["--perturb", f"{k}={v!r}"]
        return argv

    def _controller_argv(self, spec: TransportSpec, port: int) -> list[str]:
        cfg = self.plan.controller_config().to_dict()
        return [sys.executable, "-m", "controller_target", "run", "--transport", str(spec),
                "--config", json.dumps(cfg), "--reference", json.dumps(self.plan.reference),
                "--mavlink", f"127.0.0.1:{port}", "--sysid", str(CONTROLLER_SYSID),
                "--report", str(self.run_dir / "controller.report.json"), "--events", self._events_json(),
                *self._rt_flags()]

    def _controller_side(self, spec: TransportSpec) -> TransportSpec:
        """The controller's bus: the plant's, or a second one when the gateway joins them."""
        if not self.plan.needs_gateway:
            return spec
        if spec.kind == "isolated":
            return spec.with_port(free_udp_port())  # two groups on one port leak into each other
        if spec.kind == "virtual":
            return TransportSpec("virtual", channel=spec.channel + "-controller")
        if spec.kind == "socketcan":
            head = spec.channel.rstrip("0123456789")
            num = spec.channel[len(head):]
            return TransportSpec("socketcan", channel=f"{head}{int(num or 0) + 1}")  # vcan0 -> vcan1
        raise BenchError(f"transport: bus faults need two buses the bench can open (isolated, virtual, "
                         f"socketcan:vcanN with vcanN+1), got {spec}")

    def _gateway_argv(self, spec: TransportSpec, ctrl_spec: TransportSpec) -> list[str]:
        return [sys.executable, "-m", "bench.gateway", "--plant-side", str(spec), "--controller-side", str(ctrl_spec),
                "--events", self._events_json(), "--seed", str(self.plan.seed),
                "--report", str(self.run_dir / "gateway.report.json"), "--ready", str(self.run_dir / "gateway.ready")]

    def _start_gateway(self, spec: TransportSpec, ctrl_spec: TransportSpec) -> None:
        if spec.kind != "virtual":
            self._spawn("gateway", self._gateway_argv(spec, ctrl_spec))
            ready = self.run_dir / "gateway.ready"
            deadline = time.monotonic() + 30.0
            while not ready.exists():
                if time.monotonic() > deadline or not self._alive("gateway"):
                    raise BenchError("gateway did not come up within 30 s; see gateway.log")
                time.sleep(0.05)
            return
        from bench.gateway import Gateway

        buses = (transport.open_bus(spec), transport.open_bus(ctrl_spec))
        gw = Gateway(*buses, Schedule.from_json(self._events_json(), "bus"), self.plan.seed)

        def main() -> None:
            gw.serve(self.run_dir / "gateway.report.json")
            for b in buses:
                b.shutdown()

        th = threading.Thread(target=main, name="gateway", daemon=True)
        self.children["gateway"] = _Child("gateway", thread=th, stop=gw.stop)
        th.start()

    def _rt_flags(self) -> list[str]:
        rt = self.plan.realtime
        return (["--fifo", str(rt["fifo"])] if rt.get("fifo") else []) + (["--mlock"] if rt.get("mlock") else [])

    def _events_json(self) -> str:
        return json.dumps([asdict(e) for e in self.plan.scheduled_events() if e.action != "kill"])

    def _spawn(self, name: str, argv: list[str]) -> None:
        log = self.run_dir / f"{name}.log"
        fh = log.open("w")
        env = dict(os.environ)
        env.pop("HIL_BENCH_NETNS", None)
        proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, env=env)
        fh.close()
        self.children[name] = _Child(name, proc=proc, log=log)

    def _start_threads(self, spec: TransportSpec, port: int, ctrl_spec: TransportSpec) -> None:
        """The `virtual` transport: plant and controller as threads of this process."""
        from controller_target.node import ControllerNode
        from controller_target.runner import ControllerRunner
        from controller_target.runner import RunOptions as CtrlOptions
        from plant_emulator.node import PlantNode, PlantRates, WatchdogConfig
        from plant_emulator.runner import PlantRunner
        from plant_emulator.runner import RunOptions as PlantOptions
        from protocols.mavlink import ComponentLink, ParamTable
        from protocols.realtime import StopFlag

        ps = self.plan.plant
        events = self._events_json()
        pnode = PlantNode(ps.params(), PlantRates(ps.io_hz, ps.substeps, ps.speed_hz, ps.pressure_hz, ps.status_hz),
                          seed=self.plan.seed, watchdog=WatchdogConfig(ps.watchdog_s),
                          schedule=Schedule.from_json(events, "plant"))
        cnode = ControllerNode(self.plan.controller_config(), self.plan.reference,
                               schedule=Schedule.from_json(events, "controller"))
        addr = f"127.0.0.1:{port}"
        plink = ComponentLink(addr, PLANT_SYSID, ParamTable())
        clink = ComponentLink(addr, CONTROLLER_SYSID, cnode.params, command_handler=cnode.command)
        pbus = transport.open_node_bus(spec, pnode.own_ids, pnode.listen_ids)
        cbus = transport.open_node_bus(ctrl_spec, cnode.own_ids, cnode.listen_ids)
        pstop, cstop = StopFlag(), StopFlag()
        prun = PlantRunner(pnode, pbus, PlantOptions(self.plan.mode, self.plan.duration_s, 5.0, 3.0), plink, pstop)
        crun = ControllerRunner(cnode, cbus, CtrlOptions("trigger", 0.0, 3.0), clink, cstop)

        def plant_main() -> None:
            plink.start()
            if prun.wait_start():
                prun.run()
            prun.write_report(self.run_dir / "plant.report.json")
            plink.stop()
            pbus.shutdown()

        def ctrl_main() -> None:
            clink.start()
            crun.run()
            crun.write_report(self.run_dir / "controller.report.json")
            clink.stop()
            cbus.shutdown()

        for name, fn, stop in (("plant", plant_main, pstop), ("controller", ctrl_main, cstop)):
            th = threading.Thread(target=fn, name=name, daemon=True)
            self.children[name] = _Child(name, thread=th, stop=stop)
            th.start()

    def _alive(self, name: str) -> bool:
        c = self.children[name]
        if c.proc is not None:
            return c.proc.poll() is None
        return c.thread is not None and c.thread.is_alive()

    def _reap(self, name: str) -> None:
        c = self.children[name]
        if c.proc is not None and c.proc.poll() is not None and c.exit_code is None:
            rc = c.proc.returncode
            c.exit_code = rc
            if rc < 0:
                c.exit_signal = signal.Signals(-rc).name

    def _stop_children(self, gcs: GroundStation | None) -> None:
        if gcs is not None:
            for sysid in (CONTROLLER_SYSID, PLANT_SYSID):
                try:
                    gcs.command(sysid, "stop", timeout=0.6, retries=2)
                except Exception:
                    pass
        for c in self.children.values():
            if c.stop is not None:
                c.stop.set("session ended")
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline and any(self._alive(n) for n in self.children):
            time.sleep(0.05)
        # SIGTERM is the normal way out of a process child (it writes its report and exits 0);
        # SIGKILL only for one that ignores it
        for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 2.0)):
            pending = [c for c in self.children.values() if c.proc is not None and c.proc.poll() is None]
            if not pending:
                break
            for c in pending:
                try:
                    os.killpg(c.proc.pid, sig)
                except ProcessLookupError:
                    pass
                if sig == signal.SIGKILL:
                    self.events.append((time.time(), "bench", f"{c.name} ignored SIGTERM for 5 s; sent SIGKILL"))
            t_end = time.monotonic() + wait
            while time.monotonic() < t_end and any(c.proc.poll() is None for c in pending):
                time.sleep(0.05)
        for c in self.children.values():
            if c.proc is not None:
                c.proc.wait(timeout=5.0)
                # the process group may hold grandchildren: make sure none survive
                try:
                    os.killpg(c.proc.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
            elif c.thread is not None:
                c.thread.join(timeout=5.0)
            self._reap(c.name)

    # --- the run ---
    def run(self) -> RunRecord:
        plan = self.plan
        spec, why = self._transport()
        self.run_dir.mkdir(parents=True, exist_ok=False)
        started = datetime.now(UTC).isoformat()
        t_wall0 = time.monotonic()
        self._cpu0 = cpu_seconds()
        record_head = {"run_id": self.run_id, "status": "running", "plan": plan.to_dict(), "transport": str(spec),
                       "transport_reason": why, "started_utc": started, "versions": versions(), "machine": machine(),
                       "command": sys.argv}
        _atomic_write(self.run_dir / "record.json", json.dumps(record_head, indent=2, default=str))
        store = TelemetryStore()
        period = 1.0 / plan.plant.io_hz
        rrd = RerunWriter(self.run_dir / "recording.rrd", self.run_id, period, live=self.live)
        port = free_udp_port()
        gcs = GroundStation(port, {PLANT_SYSID, CONTROLLER_SYSID}, telemetry_sink=store.sink)
        rec_bus = (can.Bus(interface="virtual", channel=spec.channel) if spec.kind == "virtual"
                   else transport.open_bus(spec, allow_lan=False))
        recorder = CanRecorder(rec_bus, self.run_dir)
        recorder.start()
        ctrl_spec = self._controller_side(spec)
        ctrl_recorder = None
        if ctrl_spec != spec:  # the gateway's other side: what the controller saw, in a log of its own
            ctrl_recorder = CanRecorder(transport.open_bus(ctrl_spec), self.run_dir, stem="can_controller_side",
                                        channel=2)
            ctrl_recorder.start()
        streamer = None
        if plan.demand:
            from bench.demand import DemandStreamer

            streamer = DemandStreamer(ctrl_spec, plan.demand, round(plan.duration_s * plan.plant.io_hz), period)
        error = ""
        n_total = round(plan.duration_s * plan.plant.io_hz)
        prev_sig = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, self._on_sigint)
        try:
            if ctrl_spec != spec:
                self._start_gateway(spec, ctrl_spec)
                self.events.append((time.time(), "bench", f"gateway joins plant bus {spec} and controller bus {ctrl_spec}"))
            if spec.kind == "virtual":
                self._start_threads(spec, port, ctrl_spec)
            else:
                if plan.external != "controller":
                    self._spawn("controller", self._controller_argv(ctrl_spec, port))
                if plan.external != "plant":
                    self._spawn("plant", self._plant_argv(spec, port))
                if plan.external:
                    self.events.append((time.time(), "bench", f"{plan.external} is external hardware on {spec}: "
                                                              "not started, judged from the bus log"))
            error = self._start(gcs, streamer)
            if not error:
                error = self._monitor(gcs, store, rrd, n_total)
        except Exception as exc:
            error = f"bench error: {type(exc).__name__}: {exc}"
        finally:
            signal.signal(signal.SIGINT, prev_sig)
            self._stop_children(gcs)
            time.sleep(0.3)  # last telemetry batches
            recorder.stop()
            if ctrl_recorder is not None:
                ctrl_recorder.stop()
            if streamer is not None:
                streamer.stop()
                self.events.append((time.time(), "bench", f"streamed {streamer.sent} position demands"))
            gcs.close()
        rrd.push(store.new_rows("plant"), store.new_rows("ctrl"))
        rrd.flush()
        for t, sysid, text in gcs.events:
            who = {PLANT_SYSID: "plant", CONTROLLER_SYSID: "controller"}.get(sysid, str(sysid))
            self.events.append((t, who, text))
        record = self._finish(plan, spec, why, started, t_wall0, store, recorder, gcs, error)
        rrd.log_run(record, plan.scheduled_events(), n_total)  # issue 18: events at their sample, verdict, properties, bus
        rrd.close()
        return record

    def _sample_rss(self, t: float) -> None:
        pids = {"supervisor": os.getpid()}
        pids.update({n: c.proc.pid for n, c in self.children.items() if c.proc is not None and c.proc.poll() is None})
        for name, pid in pids.items():
            kib = _rss_kib(pid)
            if kib is not None:
                self.rss.setdefault(name, []).append((round(t, 1), kib))

    def _may_end_early(self) -> bool:
        """Lockstep with a silenced or killed controller, or pacing frames lost on the bus: the plant
        ending on its lockstep timeout is the expected reaction, judged by the criteria."""
        return self.plan.mode == "lockstep" and any(faults.may_stall_lockstep(e) for e in self.plan.scheduled_events())

    def _kill(self, name: str, ev: Any) -> None:
        """A planned kill: SIGKILL at the scheduled sample, judged by its criteria, not a crash."""
        c = self.children.get(name)
        self.planned_kills[name] = ev.sample
        self.events.append((time.time(), "bench", f"planned SIGKILL of {name} at sample {ev.sample}"))
        if c is not None and c.proc is not None and c.proc.poll() is None:
            os.killpg(c.proc.pid, signal.SIGKILL)
        elif c is not None and c.stop is not None:  # virtual: a thread cannot be killed; stop it hard
            c.stop.set("planned kill")

    def _on_sigint(self, signum: int, frame: object) -> None:
        self._interrupted = True

    def _start(self, gcs: GroundStation, streamer: Any = None) -> str:
        ext = self.plan.external
        wanted = {sysid for side, sysid in (("plant", PLANT_SYSID), ("controller", CONTROLLER_SYSID)) if side != ext}
        missing = gcs.wait_heartbeats(wanted, HEARTBEAT_TIMEOUT_S)
        if missing:
            for name in self.children:
                self._reap(name)
            crashed = [f"{c.name} exited {c.exit_code}" for c in self.children.values() if c.exit_code is not None]
            return f"no heartbeat from system(s) {sorted(missing)} within {HEARTBEAT_TIMEOUT_S} s" + (
                f" ({', '.join(crashed)})" if crashed else "")
        if ext != "controller":
            cfg = self.plan.controller_config()
            from controller_target import laws

            # set every gain over MAVLink and check the echo (float32), then arm and start
            for name, (fld, _, _) in CTRL_PARAMS.items():
                value = laws.KIND_NAMES[cfg.kind] if fld == "kind" else getattr(cfg, fld)
                gcs.set_param(CONTROLLER_SYSID, name, float(value))
            self.events.append((time.time(), "bench", f"{len(CTRL_PARAMS)} controller parameters set and checked"))
            if not gcs.command(CONTROLLER_SYSID, "arm", 1.0):
                return "controller refused to arm"
            if not gcs.command(CONTROLLER_SYSID, "start", 1.0 if self.plan.mode == "lockstep" else 0.0):
                return "controller refused to start"
        if streamer is not None:
            streamer.start()
        if ext != "plant" and not gcs.command(PLANT_SYSID, "start"):
            return "plant refused to start"
        self.events.append((time.time(), "bench", "started"))
        return ""

    def _monitor(self, gcs: GroundStation, store: TelemetryStore, rrd: RerunWriter, n_total: int) -> str:
        plan = self.plan
        limit = plan.timeout_s or (plan.duration_s * (1.5 if plan.mode == "realtime" else 40.0) + 30.0)
        t0 = time.monotonic()
        last_draw = 0.0
        done_k = 0
        kills = sorted((e for e in plan.scheduled_events() if e.action == "kill"), key=lambda e: e.sample)
        k_first: int | None = None
        next_rss = 0.0
        while True:
            time.sleep(0.2)
            if time.monotonic() >= next_rss:  # memory of every process, for soak runs and leaks
                self._sample_rss(time.monotonic() - t0)
                next_rss = time.monotonic() + RSS_EVERY_S
            plant_rows = store.new_rows("plant")
            ctrl_rows = store.new_rows("ctrl")
            rrd.push(plant_rows, ctrl_rows)
            progress_rows = ctrl_rows if plan.external == "plant" else plant_rows
            if progress_rows is not None and progress_rows.size:
                done_k = int(progress_rows[-1, 0]) - (k_first if k_first is not None else int(progress_rows[0, 0]))
                k_first = k_first if k_first is not None else int(progress_rows[0, 0])
            now = time.monotonic()
            if self.progress and now - last_draw > (0.5 if sys.stderr.isatty() else 10.0):
                _progress(done_k, n_total, now - t0)
                last_draw = now
            while kills and done_k >= kills[0].sample:
                ev = kills.pop(0)
                self._kill(ev.target, ev)
            for name in self.children:
                self._reap(name)
            if plan.external == "plant":  # the real rig never ends: the controller's samples tell the duration
                if done_k >= n_total:
                    if self.progress:
                        _progress(n_total, n_total, now - t0, end=True)
                    return ""
            elif not self._alive("plant"):
                c = self.children["plant"]
                if self.progress:
                    _progress(n_total if not c.exit_code else done_k, n_total, now - t0, end=True)
                planned_end = c.exit_code == 3 and self._may_end_early()
                if c.exit_code not in (None, 0) and "plant" not in self.planned_kills and not planned_end:
                    how = f"signal {c.exit_signal}" if c.exit_signal else f"exit code {c.exit_code}"
                    return f"plant ended abnormally ({how}); see plant.log"
                return ""
            if plan.external != "controller" and not self._alive("controller") and "controller" not in self.planned_kills:
                c = self.children["controller"]
                how = f"signal {c.exit_signal}" if c.exit_signal else f"exit code {c.exit_code}"
                return f"controller ended abnormally ({how}); see controller.log"
            if "gateway" in self.children and not self._alive("gateway"):
                c = self.children["gateway"]
                how = f"signal {c.exit_signal}" if c.exit_signal else f"exit code {c.exit_code}"
                return f"gateway ended abnormally ({how}); see gateway.log"
            if self._interrupted:
                return "interrupted (Ctrl-C)"
            if now - t0 > limit:
                return f"timeout: the run took more than {limit:.0f} s of wall time"

    def _finish(self, plan: Plan, spec: TransportSpec, why: str, started: str, t_wall0: float,
                store: TelemetryStore, recorder: CanRecorder, gcs: GroundStation, error: str) -> RunRecord:
        plant_t = store.table("plant")
        ctrl_t = store.table("ctrl")
        if plan.external:
            from bench import external

            rebuilt = external.rebuild(self.run_dir, plan, plan.external)
            if plan.external == "plant":
                # the rig ran before the run and runs after it: keep the planned window of samples
                plant_t = rebuilt
                if ctrl_t.size:
                    k0 = ctrl_t[0, 0]
                    n = round(plan.duration_s * plan.plant.io_hz)
                    ctrl_t = ctrl_t[ctrl_t[:, 0] < k0 + n]
                    plant_t = plant_t[(plant_t[:, 0] >= k0) & (plant_t[:, 0] < k0 + n)]
            else:
                ctrl_t = rebuilt
        import numpy as np

        np.save(self.run_dir / "telemetry_plant.npy", plant_t)
        np.save(self.run_dir / "telemetry_controller.npy", ctrl_t)
        cfg = plan.controller_config()
        m = metrics_mod.compute(plant_t, ctrl_t, 1.0 / plan.plant.io_hz, plan.transient_s, plan.mode,
                                cfg.model.omega_max, (plan.demand or plan.reference).get("kind", "seed"))
        m["telemetry_batch_gaps"] = dict(store.batch_gaps)
        m["rss_kib"] = {name: {"first": v[0][1], "last": v[-1][1], "max": max(x for _, x in v), "samples": len(v),
                               "span_s": v[-1][0] - v[0][0], "series": v} for name, v in self.rss.items() if v}
        if plan.external:
            m["external"] = plan.external
            m["true_position_recorded"] = plan.external != "plant"  # a real rig shows only its LVDT
        wall = time.monotonic() - t_wall0
        # the supervisor's whole process: recorder, ground station, Rerun logging (and the children too on virtual)
        m["supervisor_cpu_share"] = (cpu_seconds() - self._cpu0) / wall if wall > 0 else 0.0
        m["can_frames_recorded"] = recorder.counts_by_name()
        m["can_log_write_errors"] = recorder.write_errors
        processes: dict[str, Any] = {}
        for name, c in self.children.items():
            rep_path = self.run_dir / f"{name}.report.json"
            rep = json.loads(rep_path.read_text()) if rep_path.is_file() else {}
            processes[name] = {"exit_code": c.exit_code, "exit_signal": c.exit_signal, "report": rep}
        m["frames"] = {name: p["report"].get("rx", {}).get("frames", {}) for name, p in processes.items()}
        demand = processes.get("controller", {}).get("report", {}).get("demand")
        if demand:
            m["demand_received"], m["demand_late"] = demand["received"], demand["late"]
        m["frames_sent"] = {name: p["report"].get("tx", {}) for name, p in processes.items()}
        for tag in processes.get("gateway", {}).get("report", {}).get("applied", []):
            self.events.append((time.time(), "gateway", tag))
        if "gateway" in processes:
            m["gateway"] = processes["gateway"]["report"].get("sides", {})
        m.update(faults.reaction_metrics(plan, plant_t, processes, [text for _, _, text in self.events]))
        expected = round(plan.duration_s * plan.plant.io_hz)
        # lockstep must record every sample; in real time the plant integrates the periods a stall
        # swallowed without a telemetry row (counted as overruns, judged by `samples_missing` criteria)
        floor = 0.0 if self._may_end_early() else 0.99 if plan.mode == "lockstep" else 0.5
        if not error and m.get("joined_rows", 0) < expected * floor:
            error = f"only {m.get('joined_rows', 0)} of {expected} samples recorded"
        verdict, judgements = judge_all(plan.criteria + faults.default_criteria(plan), m)
        if error:
            verdict = Outcome.FAIL
        record = RunRecord(
            run_id=self.run_id, run_dir=self.run_dir, plan=plan.to_dict(), transport=str(spec),
            transport_reason=why, started_utc=started, wall_s=time.monotonic() - t_wall0, verdict=verdict.value,
            judgements=tuple(j.as_dict() for j in judgements), metrics=m, processes=processes,
            events=tuple(sorted(self.events)), error=error,
        )  # fmt: skip
        for writer in WRITERS:
            writer(record)
        return record


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def _progress(k: int, n: int, elapsed: float, end: bool = False) -> None:
    frac = min(1.0, k / n) if n else 1.0
    bar = "#" * int(30 * frac)
    tty = sys.stderr.isatty()  # a log file gets a line every 10 s instead of carriage returns
    sys.stderr.write(("\r" if tty else "") + f"  [{bar:<30}] {100 * frac:5.1f}%  sample {k}/{n}  {elapsed:6.1f} s"
                     + ("\n" if end or not tty else ""))
    sys.stderr.flush()


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


# --- outputs: callbacks over the immutable run record ---
def write_record(rec: RunRecord) -> None:
    head = json.loads((rec.run_dir / "record.json").read_text())
    head["status"] = "finished"
    head["wall_s"] = rec.wall_s
    _atomic_write(rec.run_dir / "record.json", json.dumps(head, indent=2, default=str))


def write_summary(rec: RunRecord) -> None:
    summary = {"run_id": rec.run_id, "plan": rec.plan["name"], "verdict": rec.verdict, "error": rec.error,
               "transport": rec.transport, "mode": rec.plan["mode"], "wall_s": rec.wall_s,
               "criteria": list(rec.judgements), "metrics": rec.metrics,
               "processes": {k: {"exit_code": v["exit_code"], "exit_signal": v["exit_signal"],
                                 "exit_reason": v["report"].get("exit_reason", "")} for k, v in rec.processes.items()},
               "events": [{"t": t, "source": who, "text": text} for t, who, text in rec.events]}
    _atomic_write(rec.run_dir / "summary.json", json.dumps(summary, indent=2, default=str))


def write_junit(rec: RunRecord) -> None:
    from xml.sax.saxutils import quoteattr

    cases = []
    failures = 0
    for j in rec.judgements:
        body = ""
        if j["outcome"] == "FAIL":
            failures += 1
            msg = f"{j['metric']} = {j['value']}, limits min={j['min']} max={j['max']}"
            body = f"<failure message={quoteattr(msg)}/>"
        elif j["outcome"] == "MARGINAL":
            body = f"<system-out>MARGINAL: {j['value']}</system-out>"
        cases.append(f'  <testcase classname={quoteattr(rec.plan["name"])} name={quoteattr(j["metric"])}>{body}</testcase>')
    if rec.error:
        failures += 1
        cases.append(f'  <testcase classname={quoteattr(rec.plan["name"])} name="session">'
                     f"<failure message={quoteattr(rec.error)}/></testcase>")
    xml = (f'<?xml version="1.0" encoding="utf-8"?>\n<testsuite name={quoteattr(rec.plan["name"])} '
           f'tests="{len(cases)}" failures="{failures}" time="{rec.wall_s:.3f}">\n' + "\n".join(cases) + "\n</testsuite>\n")
    _atomic_write(rec.run_dir / "junit.xml", xml)


from bench.report.run import write_report  # noqa: E402  (issue 18: report.html of every run)

WRITERS = (write_record, write_summary, write_junit, write_report)  # issue 18: write_report added
