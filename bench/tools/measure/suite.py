"""The measurements of `hil-bench bench`, each a function returning plain figures.

Baselines run first and in the same invocation, on the same transport, so every ratio
compares like with like on a machine whose noise changes from minute to minute.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.judging import stalls
from bench.judging.stalls import OUTSIDE
from bench.plans import plan as plan_mod
from bench.rundata.tables import Tables
from protocols.runtime import transport
from protocols.runtime.realtime import cpu_seconds
from protocols.runtime.transport import TransportSpec

RATES_HZ = (1000.0, 2000.0, 3000.0, 5000.0)


@dataclass(frozen=True)
class Settings:
    spec: TransportSpec
    realtime_s: float = 60.0
    sweep_s: float = 10.0
    baseline_s: float = 60.0
    round_trips: int = 2000
    repeats: int = 5
    cpu: str = ""  # taskset CPU list for the children, "" = no pinning
    fifo: int = 0  # SCHED_FIFO priority for the plant and controller of the bench's sessions (0 = off)
    spin_us: int = 0  # their lockstep poll before sleeping, under that priority (0 = off)
    node_cpus: str = ""  # the sessions' [cpus] for every node, "" = the plans' own placement (bench/plans/placement.py)
    runs_dir: Path = Path("runs")


def _pct(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"n": 0}
    return {"n": int(values.size), "p50_us": float(np.percentile(values, 50)),
            "p99_us": float(np.percentile(values, 99)), "max_us": float(values.max()),
            "mean_us": float(values.mean())}


def _placed(settings: Settings, argv: list[str]) -> list[str]:
    """A baseline runs where and how the bench's nodes run: the same CPUs, and under the same
    SCHED_FIFO priority when the sessions have one (chrt, the OS's tool: no bench code), so a
    ratio compares the bench with what the machine does under the same scheduling."""
    if settings.fifo:
        argv = ["chrt", "-f", str(settings.fifo), *argv]
    if settings.cpu:
        argv = ["taskset", "-c", settings.cpu, *argv]
    return argv


def _bare(settings: Settings, *args: str, timeout: float = 600.0) -> dict[str, Any]:
    argv = _placed(settings, [sys.executable, "-m", "bench.tools.measure.bare", *args])
    out = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _with_echo(settings: Settings, seconds: float, fn: Callable[[str], dict[str, Any]],
               *echo_args: str) -> dict[str, Any]:
    """Run fn(kwargs_json) against a bare echo process on a bus of its own (fresh port)."""
    from protocols.runtime.mavlink import free_udp_port

    spec = settings.spec
    if spec.kind == "isolated":
        spec = spec.with_port(free_udp_port())
    kw = json.dumps(transport.bus_kwargs(spec))
    argv = _placed(settings, [sys.executable, "-m", "bench.tools.measure.bare", "echo", kw, repr(seconds), *echo_args])
    echo = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)
    try:
        # its bus is open when it says so (imports may take seconds: no fixed wait)
        if echo.stdout is None or echo.stdout.readline().strip() != "ready":
            raise RuntimeError("the bare echo process did not come up")
        result = fn(kw)
        out, _ = echo.communicate(timeout=seconds + 30)
        result["echo"] = json.loads(out.strip().splitlines()[-1])
    finally:
        if echo.poll() is None:
            echo.kill()
            echo.wait()
    return result


# --- baselines ---
def bare_sleep(settings: Settings, rate_hz: float, seconds: float) -> dict[str, Any]:
    return _bare(settings, "sleep", repr(rate_hz), repr(seconds))


def bare_pingpong(settings: Settings, poll_us: float = 0.0) -> dict[str, Any]:
    """Round trips; with poll_us, both sides poll that long before sleeping (lockstep's own wait)."""
    n = settings.round_trips
    poll = (repr(float(poll_us)),) if poll_us else ()
    return _with_echo(settings, 10 + n * 0.01, lambda kw: _bare(settings, "pingpong", kw, str(n), *poll), *poll)


def bare_periodic(settings: Settings, rate_hz: float, seconds: float) -> dict[str, Any]:
    """The bare plant loop; its per-cycle lateness goes through the sessions' bench-fault detector
    (the soak's baseline) and is left out of the figures."""
    out = _with_echo(settings, seconds + 10,
                     lambda kw: _bare(settings, "periodic", kw, repr(rate_hz), repr(seconds), timeout=seconds + 60))
    out["bench_faults"] = bench_faults_in(out.pop("lateness_per_cycle_us", []), rate_hz)
    return out


def bench_faults_in(late_us: list[float] | np.ndarray, rate_hz: float) -> dict[str, Any]:
    """The session's detector (bench/judging/stalls.py: faults, windows widened by settling, the
    share of samples covered) over a loop's per-cycle lateness, with seed-sine's tolerance: what
    the bench's sessions would call bench faults on a loop that has no bench code."""
    tol = stalls.Tolerance.from_dict(plan_mod.load("seed-sine").bench_faults)
    late = np.asarray(late_us, dtype=np.float64)
    k = np.arange(late.size)
    found = stalls.faults_in(k, late, 1.0 / rate_hz, tol.late_periods)
    wins = stalls.windows(found, round(tol.settle_s * rate_hz), int(late.size) - 1)
    n = int(late.size)
    return {"samples": n, "faults": len(found), "windows": len(wins),
            "fraction": stalls.covered(0, n - 1, wins) / n if n else None}


# --- the bench ---
def _session_plan(mode: str, duration_s: float, rate_hz: float, spec: TransportSpec,
                  extra: dict[str, Any] | None = None, fifo: int = 0, node_cpus: str = "",
                  spin_us: int = 0) -> plan_mod.Plan:
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    # the real-time session at the plan's rate is judged by its tracking criterion, outside the
    # bench's own timing faults (a stall of the machine is not the controller's)
    tracking = [dict(c, metric=c["metric"] + OUTSIDE) for c in d["criteria"]
                if c["metric"] == "tracking_rms_after_transient_m"] if mode == "realtime" and not extra else []
    d.update(name=f"bench-{mode}-{rate_hz / 1000:g}khz", mode=mode, duration_s=duration_s, transport=str(spec),
             criteria=tracking, timeout_s=duration_s * (1.5 if mode == "realtime" else 40.0) + 120.0, **(extra or {}))
    if duration_s <= d["transient_s"]:  # a short session (the SocketCAN lane's): measure its second half
        d["transient_s"] = duration_s / 2
    if fifo:
        d["realtime"] = {"fifo": fifo, "mlock": True, "spin_us": spin_us}
    if node_cpus:
        d["cpus"] = dict.fromkeys(("plant", "controller", "gateway"), node_cpus)
    d["plant"]["io_hz"] = rate_hz
    d["controller"] = {**d["controller"], "rate_hz": rate_hz}
    return plan_mod.from_dict(d, source="bench")


def _session(settings: Settings, mode: str, duration_s: float, rate_hz: float = 1000.0,
             extra: dict[str, Any] | None = None) -> dict[str, Any]:
    from bench.session import Session

    plan = _session_plan(mode, duration_s, rate_hz, settings.spec, extra, settings.fifo, settings.node_cpus,
                         settings.spin_us)
    cpu0 = cpu_seconds()
    rec = Session(plan, settings.runs_dir, progress=False).run()
    # the supervisor's CPU s before the first sample, in the run, after the stop, and in the outputs after those
    cpu = next((dict(e.fields) for e in rec.events if e.code == "supervisor_cpu"), {})
    if cpu:
        cpu["outputs_cpu_s"] = cpu_seconds() - cpu0 - cpu["before_cpu_s"] - cpu["run_cpu_s"] - cpu["after_cpu_s"]
    tables = Tables(rec.run_dir)  # a benchmark session is short: its tables are read whole
    plant_t, ctrl_t = tables.load("plant"), tables.load("controller")
    from bench.judging.metrics import CC, PC
    from bench.rundata.rrd.parts import parts

    m = rec.metrics
    rrd = rec.run_dir / "recording.rrd"
    usage = {name: p["report"].get("usage", {}) for name, p in rec.processes.items()}
    samples = int(plant_t.shape[0])
    out: dict[str, Any] = {
        "run": str(rec.run_dir), "verdict": rec.verdict, "error": rec.error, "rate_hz": rate_hz,
        "samples": samples, "duration_s": duration_s,
        "plant_compute": _pct(plant_t[:, PC["compute_us"]]),
        "controller_compute": _pct(ctrl_t[:, CC["compute_us"]]),
        "cpu_share": {name: u.get("loop_cpu_share") for name, u in usage.items()},
        "loop_wall_s": {name: u.get("loop_wall_s") for name, u in usage.items()},
        "supervisor_cpu_share": m.get("supervisor_cpu_share"),
        "supervisor_cpu": cpu,
        "rrd_bytes": sum(p.stat().st_size for p in parts(rrd)),  # every part of the recording
        "frames_lost": {node: {f: s.get("lost", 0) for f, s in frames.items()} for node, frames in m["frames"].items()},
        "frames_rejected": {node: {f: sum(v for k, v in s.items() if k not in ("received", "accepted", "lost"))
                                   for f, s in frames.items()} for node, frames in m["frames"].items()},
        "tracking_rms_after_transient_m": m.get("tracking_rms_after_transient_m"),
        "criteria": {j["metric"]: (j["value"], j["outcome"]) for j in rec.judgements},
        "gateway": m.get("gateway"),
        "bus_faults": {k: v for k, v in m.items() if k.startswith("bus_")},
        **{k: m.get(k) for k in ("lvdt_never_sent", "lvdt_lost_on_wire", "commands_lost_on_wire", "bench_faults",
                                 "bench_fault_fraction", "bench_fault_windows",
                                 "tracking_rms_after_transient_m" + OUTSIDE, "samples_missing",
                                 "telemetry_batch_gaps")},
    }
    out["rrd_mb_per_min"] = out["rrd_bytes"] / 1e6 / (duration_s / 60.0)
    period_us = 1e6 / rate_hz
    out["plant_model_core_share"] = out["plant_compute"].get("mean_us", 0.0) / period_us
    out["controller_model_core_share"] = out["controller_compute"].get("mean_us", 0.0) / period_us
    if mode == "realtime":
        late_p = plant_t[:, PC["lateness_us"]]
        late_c = ctrl_t[:, CC["lateness_us"]]
        lat = plant_t[:, PC["latency_us"]]
        out["plant_lateness"] = _pct(late_p)
        out["controller_lateness"] = _pct(late_c)
        out["latency"] = _pct(lat[lat >= 0])
        out["commands_missing"] = int(np.sum(lat < 0))
        plant_rep = rec.processes.get("plant", {}).get("report", {})
        out["overruns"] = int(plant_rep.get("overruns", 0))
        # per period of the run, as the sleep loop counts them: swallowed periods have no telemetry row
        out["periods"] = int(plant_rep.get("samples", samples))
        out["overrun_rate"] = out["overruns"] / max(out["periods"], samples, 1)
        out["stalls_over_10ms"] = int(np.sum(late_p > 10_000))
    else:
        wall = out["loop_wall_s"].get("plant") or 0.0
        out["step_us"] = 1e6 * wall / max(samples, 1)
        out["x_realtime"] = duration_s / wall if wall else None
    return out


def inprocess(settings: Settings) -> dict[str, Any]:
    """The 40 s scenario with plant and controller compiled, no bus; medians of repeats."""
    from bench.nodes.inprocess import simulate

    plan = plan_mod.load("seed-sine")
    cfg = plan.controller_config()
    params = plan.plant.params()

    def once() -> float:
        t0 = time.perf_counter()
        simulate(params, cfg, plan.reference, plan.duration_s, seed=plan.seed, substeps=plan.plant.substeps)
        return time.perf_counter() - t0

    first = once()  # includes compilation
    runs = [once() for _ in range(settings.repeats)]
    s = float(np.median(runs))
    return {"first_run_s_incl_compile": first, "s_per_40s": s, "x_realtime": plan.duration_s / s, "runs_s": runs}


def step_costs(settings: Settings) -> dict[str, Any]:
    """Plant step (10 RK4 substeps) and controller step (estimator + law), compiled, in microseconds."""
    from controller_target import laws
    from plant_emulator import model

    plan = plan_mod.load("seed-sine")
    params = plan.plant.params()
    pk = model.jit_kernels()
    s = model.initial_state(params.p0)
    p = params.as_array()
    work = model.new_work()
    nsub = plan.plant.substeps
    cmds = np.full(nsub, 10.0)
    h = 1e-3 / nsub
    n = 20000
    pk.rk4_substeps(0.0, s, cmds, 0.0, h, p, work)
    t0 = time.perf_counter()
    for i in range(n):
        pk.rk4_substeps(i * 1e-3, s, cmds, 0.0, h, p, work)
    plant_us = (time.perf_counter() - t0) / n * 1e6

    cfg = plan.controller_config()
    ck = laws.jit_kernels()
    st = np.zeros(laws.N_STATE)
    cp, cg = cfg.params_array(), cfg.gains_array()
    internals = np.zeros(laws.N_INTERNALS)
    ref = np.zeros(4)
    ck.step(st, cp, cg, 0.0, ref, internals)
    t0 = time.perf_counter()
    for i in range(n):
        ref[0] = 1e-3 * np.sin(i * 1e-3)
        ck.step(st, cp, cg, 1e-6 * (i % 7), ref, internals)
    ctrl_us = (time.perf_counter() - t0) / n * 1e6
    return {"plant_step_us": plant_us, "controller_step_us": ctrl_us, "substeps": nsub,
            "note": "per call from Python, including the call overhead of the compiled kernel"}


def critical_path(steps: int = 5000) -> dict[str, Any]:
    """The nodes' own code on a lockstep step's critical path, in one process with no bus: the plant
    builds the LVDT frame, the controller checks and decodes it and runs its law, the plant takes
    the command and integrates a period (the sample's other frames go out after the LVDT frame,
    beside the controller's work: not timed). With a round trip, what a step over the bus would
    cost if its parts only added up; thread CPU time, medians of five rounds, us per step."""
    from controller_target.node import ControllerNode
    from plant_emulator.node import PlantNode, PlantRates

    plan = plan_mod.load("seed-sine")
    ps = plan.plant
    plant = PlantNode(ps.params(), PlantRates(io_hz=ps.io_hz, substeps=ps.substeps, speed_hz=ps.speed_hz,
                                              pressure_hz=ps.pressure_hz, status_hz=ps.status_hz), seed=plan.seed)
    ctrl = ControllerNode(plan.controller_config(), plan.reference)
    ctrl.command("arm", [1.0])
    ctrl.command("start", [1.0])
    rounds: dict[str, list[float]] = {"plant_us": [], "controller_us": []}
    for _ in range(5):
        tp = tc = 0.0
        for _ in range(steps):
            t0 = time.thread_time()
            lvdt = plant.lvdt_frame()
            t1 = time.thread_time()
            plant.other_frames()
            t1b = time.thread_time()
            got = ctrl.receiver.receive(lvdt)
            cmd = ctrl.on_lvdt(got[1], 0.0) if got is not None else None
            t2 = time.thread_time()
            if cmd is not None:
                plant.on_frame(cmd, 0.0)
            plant.cmds[:] = plant.held_cmd
            plant.advance(plant.cmds)
            t3 = time.thread_time()
            tp += (t1 - t0) + (t3 - t2)
            tc += t2 - t1b
        rounds["plant_us"].append(tp / steps * 1e6)
        rounds["controller_us"].append(tc / steps * 1e6)
    out = {k: float(np.median(v)) for k, v in rounds.items()}
    out["step_us"] = out["plant_us"] + out["controller_us"]
    out["commands_accepted"] = plant.cmd_stats.accepted
    out["steps"] = 5 * steps
    return out


def codec_costs() -> dict[str, Any]:
    """Encode (with E2E) and receive-side check+decode per frame, in microseconds of CPU time: the
    generated codec the nodes run and cantools, in alternating rounds (bench/tools/measure/codec.py);
    the headline figures are EHA_LVDT's, every period frame's are under "per_frame"."""
    from bench.tools.measure import codec

    out = codec.costs(n=2000, rounds=5)
    lvdt = out["frames"]["EHA_LVDT"]
    return {"encode_us": lvdt["encode"]["generated_us"], "receive_decode_us": lvdt["receive"]["generated_us"],
            "encode_cantools_us": lvdt["encode"]["cantools_us"], "receive_decode_cantools_us": lvdt["receive"]["cantools_us"],
            "encode_speedup": lvdt["encode"]["speedup"], "receive_decode_speedup": lvdt["receive"]["speedup"],
            "per_frame": out["frames"], "parts_lvdt": out["parts_lvdt"], "fallbacks": out["fallbacks"],
            "calls": out["calls_per_round"], "rounds": out["rounds"], "clock": out["clock"]}


def machine() -> dict[str, Any]:
    from bench.session import machine as m
    from bench.session import versions

    return {**m(), "versions": versions(), "pid": os.getpid()}


def gateway_latency(settings: Settings) -> dict[str, Any]:
    """Real time with the gateway in the path and no fault: what the fault-insertion unit adds."""
    out = _session(settings, "realtime", settings.sweep_s, extra={"gateway": True})
    return {"latency": out["latency"], "plant_lateness": out["plant_lateness"], "run": out["run"],
            "error": out["error"]}


def fuzz(settings: Settings, seconds: float) -> dict[str, Any]:
    """Random frames at the gateway's full rate into both nodes while the loop runs in real time."""
    ev = {"at_s": 1.0, "target": "bus", "action": "fault", "name": "fuzz", "value": 20000.0}
    out = _session(settings, "realtime", seconds + 2.0, extra={"events": [ev]})
    m = out["bus_faults"]
    return {"seconds": seconds, "error": out["error"], "injected": m.get("bus_fuzz_injected"),
            "counted_ratio": m.get("bus_fuzz_counted"), "acted_on": m.get("bus_fuzz_acted_on"),
            "criteria": out["criteria"], "run": out["run"]}
