"""hil-bench bench: timing, latency, throughput and cost, each against a bare baseline of the same run.

Never a timed test: the figures go to the terminal and to JSON. Wall-clock figures on a shared
VM move from minute to minute; compare ratios, which divide by a baseline measured minutes
apart on the same transport.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench.cli import _realtime
from bench.errors import BenchError
from bench.tools.measure import targets
from protocols.runtime.realtime import DEFAULT_FIFO, SPIN_MIN_CPUS, SPIN_US


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="measure timing, latency, throughput and cost against bare baselines",
                       description=__doc__)
    p.add_argument("--quick", action="store_true",
                   help="a few minutes: 10 s real time, 5 s per sweep rate (1 and 2 kHz), 10 s baselines, 3 overrun "
                   "pairs and 3 lockstep sessions of 10 s")
    p.add_argument("--out", type=Path, help="JSON file to write (default runs/bench-<UTC stamp>.json)")
    p.add_argument("--transport", default="auto", help="bus to measure on (auto, isolated, socketcan[:CH], can:...)")
    p.add_argument("--duration", type=float, help="seconds of the real-time session (default 60, --quick 10)")
    p.add_argument("--rates", help="comma-separated loop rates in Hz for the sweep (default 1000,2000,3000,5000)")
    p.add_argument("--baseline-duration", type=float, help="seconds of each timed baseline (default 60, --quick 10)")
    p.add_argument("--round-trips", type=int, default=2000, help="bare ping-pong round trips (default 2000)")
    p.add_argument("--fifo", type=int, help="the SCHED_FIFO priority under --realtime auto (default "
                   f"{DEFAULT_FIFO}); 0 = off. The bare baselines run under the same priority (chrt)")
    _realtime.add_argument(p)
    p.add_argument("--spin-us", type=int, default=None, metavar="US",
                   help=f"lockstep under SCHED_FIFO: the nodes poll the bus this long before sleeping (default "
                   f"{SPIN_US} on {SPIN_MIN_CPUS} CPUs or more, else 0 = off; set it for A/B runs)")
    p.add_argument("--cpu", default="", help="pin the bare baselines to this taskset CPU list (default: no pinning)")
    p.add_argument("--node-cpus", default="", help="the sessions' nodes (plant, controller, gateway) on this taskset "
                   "CPU list, as a plan's [cpus] puts them (default: the plans' own placement)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where the sessions' run folders go")
    p.add_argument("--skip", default="",
                   help="comma-separated parts to skip: baselines,realtime,lockstep,gateway,fuzz,sweep,inprocess,"
                   "campaign,recorder,throughput (realtime skips the overrun pairs and disk, lockstep the "
                   "consecutive lockstep sessions)")


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return a / b


def _fmt(v: Any, unit: str = "") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}{unit}"
    return f"{v}{unit}"


def run(args: argparse.Namespace) -> int:
    from bench.cli._transport import enter

    spec, why = enter(args.transport)
    if spec.kind == "virtual":
        raise BenchError("transport: expected a bus two processes can share (isolated, socketcan, can:...); "
                         "got virtual, which is in-process only")
    from bench.tools.measure import suite
    from bench.tools.measure.rates import sustained

    quick = args.quick
    table, said = _realtime.choose("off" if args.fifo == 0 else args.realtime, {}, args.fifo or DEFAULT_FIFO, args.spin_us)
    spin_us = int(table.get("spin_us", 0))
    fifo = int(table.get("fifo", 0))
    print(f"hil-bench bench: {said}")
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    runs_dir = args.runs_dir / f"bench-{stamp}"
    settings = suite.Settings(
        spec=spec, realtime_s=args.duration or (10.0 if quick else 60.0), sweep_s=5.0 if quick else 10.0,
        baseline_s=args.baseline_duration or (10.0 if quick else 60.0), round_trips=args.round_trips,
        repeats=3 if quick else 5, cpu=args.cpu, runs_dir=runs_dir, fifo=fifo, node_cpus=args.node_cpus,
        spin_us=spin_us,
    )  # fmt: skip
    rates = tuple(float(r) for r in args.rates.split(",")) if args.rates else ((1000.0, 2000.0) if quick else suite.RATES_HZ)
    skip = {s for s in args.skip.split(",") if s}
    out: dict[str, Any] = {"started_utc": stamp, "transport": str(spec), "transport_reason": why, "quick": quick,
                           "settings": {k: str(v) for k, v in settings.__dict__.items()},
                           "machine": suite.machine(), "loadavg_start": list(os.getloadavg()), "scheduling": said,
                           "sched_fifo": fifo, "skipped": sorted(skip)}
    t0 = time.monotonic()

    def step(name: str) -> None:
        print(f"hil-bench bench: {name} ({time.monotonic() - t0:.0f} s)", flush=True)

    step("codec and step costs")
    out["codec"] = suite.codec_costs()
    out["steps"] = suite.step_costs(settings)
    out["critical_path"] = suite.critical_path()
    if "inprocess" not in skip:
        step("in-process 40 s scenario")
        out["inprocess"] = suite.inprocess(settings)
    if "baselines" not in skip:
        step(f"bare baselines: sleep loop {settings.baseline_s:g} s, {settings.round_trips} round trips, periodic exchange")
        out["baseline"] = {
            "sleep_1khz": suite.bare_sleep(settings, 1000.0, settings.baseline_s),
            "pingpong": suite.bare_pingpong(settings),
            **({"pingpong_polled": suite.bare_pingpong(settings, settings.spin_us)} if fifo and settings.spin_us else {}),
            "periodic_1khz": suite.bare_periodic(settings, 1000.0, settings.baseline_s),
        }
    if "realtime" not in skip:
        step(f"the bench in real time, 1 kHz, {settings.realtime_s:g} s")
        out["realtime"] = suite._session(settings, "realtime", settings.realtime_s)
    if "lockstep" not in skip:
        step("lockstep over the bus, the seed's 40 s scenario")
        out["lockstep"] = suite._session(settings, "lockstep", 40.0)
    if "gateway" not in skip:
        step(f"gateway in the path, no fault, {settings.sweep_s:g} s")
        out["gateway"] = suite.gateway_latency(settings)
    if "fuzz" not in skip:
        fz = 10.0 if quick else 60.0
        step(f"fuzzing both nodes through the gateway, {fz:g} s")
        out["fuzz"] = suite.fuzz(settings, fz)
    if "sweep" not in skip:
        sweep = []
        for hz in rates:
            step(f"sweep {hz:g} Hz, {settings.sweep_s:g} s")
            bare = suite.bare_sleep(settings, hz, settings.sweep_s)
            sess = suite._session(settings, "realtime", settings.sweep_s, rate_hz=hz)
            ok = sustained(sess["overrun_rate"], bare["overrun_rate"], bare["cycles"], sess["error"])
            from protocols.busload import bus_load, default_rates

            sweep.append({"rate_hz": hz, "sustained": ok.sustained, "sustained_why": ok.why,
                          "bare_overrun_rate": bare["overrun_rate"],
                          "bench_overrun_rate": sess["overrun_rate"], "bare_lateness": bare["lateness"],
                          "plant_lateness": sess["plant_lateness"], "error": sess["error"],
                          "bus_load_1mbit": bus_load(default_rates(hz), 1_000_000),
                          "bus_load_500kbit": bus_load(default_rates(hz), 500_000), "run": sess["run"]})
        out["sweep"] = sweep
        sustained = [s["rate_hz"] for s in sweep if s["sustained"]]
        out["highest_rate_sustained_hz"] = max(sustained) if sustained else None
    _observer(out, settings, skip, quick, step)
    if "campaign" not in skip:  # campaign throughput (bench/campaign/timing.py), the same figures as campaign --benchmark
        from bench.campaign import timing as campaign_benchmark

        n = 200 if quick else 1000
        step(f"campaign throughput, {n} in-process runs of the 40 s scenario, 1 and 2 workers, Dask on loopback")
        campaign_benchmark.main(argparse.Namespace(runs=n, workers=0, runs_dir=runs_dir, cluster=""))
        out["campaign"] = json.loads(next(runs_dir.glob("*-campaign-benchmark/benchmark.json")).read_text())
    out["loadavg_end"] = list(os.getloadavg())
    out["wall_s"] = time.monotonic() - t0
    out.update(_derived(out))
    out["targets"] = targets.judge(out)
    path = args.out or args.runs_dir / f"bench-{stamp}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2, default=str))
    print(format_table(out))
    print()
    print(targets.format_block(out["targets"]))
    print(f"saved {path}")
    return 0


def _observer(out: dict[str, Any], settings: Any, skip: set[str], quick: bool, step: Callable[[str], None]) -> None:
    """Issue 31's figures the suite lacks (bench/tools/measure/observer.py)."""
    from bench.tools.measure import observer

    if "recorder" not in skip:
        step("the CAN recorder's receive loop against a bare python-can loop, and its writers")
        out["recorder"] = observer.recorder_costs(settings, 10_000 if quick else 50_000)
    if "throughput" not in skip:
        step("the supervisor's telemetry throughput at 30,000 rows/s")
        out["telemetry_throughput"] = observer.telemetry_throughput(30_000, 2.0 if quick else 5.0)
    if "realtime" not in skip:
        step(f"overruns: {settings.repeats} alternated pairs of sleep loop and real-time session, {settings.sweep_s:g} s each")
        out["overrun_pairs"] = observer.overrun_pairs(settings, settings.repeats, settings.sweep_s)
        if out.get("realtime", {}).get("run"):
            out["disk"] = observer.disk_per_hour(out["realtime"]["run"])
    if "lockstep" not in skip:
        n, secs = (3, 10.0) if quick else (20, 40.0)
        step(f"rows lost over {n} consecutive default lockstep sessions of {secs:g} s")
        out["lockstep_sessions"] = observer.lockstep_sessions(settings, n, secs)


def _parts(out: dict[str, Any]) -> tuple[dict[str, Any], ...]:
    """(real time, lockstep, round trip, periodic exchange, sleep loop) sections of a result."""
    base = out.get("baseline", {})
    return (out.get("realtime", {}), out.get("lockstep", {}), base.get("pingpong", {}).get("rtt", {}),
            base.get("periodic_1khz", {}), base.get("sleep_1khz", {}))


def _polled_rtt(out: dict[str, Any]) -> dict[str, Any]:
    """The round trip with both sides polling as lockstep's nodes do (measured under SCHED_FIFO only)."""
    return out.get("baseline", {}).get("pingpong_polled", {}).get("rtt", {})


def _parts_us(out: dict[str, Any]) -> float | None:
    """A lockstep step if its parts only added up: the nodes' own code on its critical path, measured
    in one process with no bus, plus a bare round trip (polled where the nodes poll). Not a floor:
    the nodes' wire is cheaper than the bare programs' python-can calls (bench/tools/measure/wire.py),
    and in situ the code runs from colder caches."""
    rtt = _polled_rtt(out) or out.get("baseline", {}).get("pingpong", {}).get("rtt", {})
    code = out.get("critical_path", {}).get("step_us")
    return None if code is None or rtt.get("p50_us") is None else code + rtt["p50_us"]


def _derived(out: dict[str, Any]) -> dict[str, Any]:
    """Top-level ratios: each bench figure over its bare baseline from this run."""
    rt, ls, rtt, per, slp = _parts(out)
    echo_cpu = per.get("echo", {}).get("cpu_share")
    ratios = {
        "cycle_lateness_p99": _ratio(rt.get("plant_lateness", {}).get("p99_us"), per.get("lateness", {}).get("p99_us")),
        "cycle_lateness_p99_vs_sleep": _ratio(rt.get("plant_lateness", {}).get("p99_us"), slp.get("lateness", {}).get("p99_us")),
        "overrun_rate_median_of_pairs": out.get("overrun_pairs", {}).get("median_ratio"),
        "overrun_rate": _ratio(rt.get("overrun_rate"), max(slp.get("overrun_rate", 0.0) or 0.0,
                                                          1.0 / max(slp.get("cycles", 1), 1)) if slp else None),
        "latency_p50": _ratio(rt.get("latency", {}).get("p50_us"), rtt.get("p50_us")),
        "latency_p99": _ratio(rt.get("latency", {}).get("p99_us"), rtt.get("p99_us")),
        "lockstep_step": _ratio(ls.get("step_us"), targets.matched_rtt(out)[0].get("p50_us")),  # polled vs polled
        "lockstep_step_vs_unpolled_rtt": _ratio(ls.get("step_us"), rtt.get("p50_us")),
        "lockstep_step_vs_polled_rtt": _ratio(ls.get("step_us"), _polled_rtt(out).get("p50_us")),
        "lockstep_step_vs_parts": _ratio(ls.get("step_us"), _parts_us(out)),
        "plant_cpu_vs_bare_echo": _ratio(rt.get("cpu_share", {}).get("plant"), echo_cpu),
        "controller_cpu_vs_bare_echo": _ratio(rt.get("cpu_share", {}).get("controller"), echo_cpu),
        "plant_cpu_vs_bare_periodic": _ratio(rt.get("cpu_share", {}).get("plant"), per.get("cpu_share")),
        "gateway_latency_p50": _ratio(out.get("gateway", {}).get("latency", {}).get("p50_us"),
                                      rt.get("latency", {}).get("p50_us")),
    }
    return {"ratios": ratios, "lockstep_x_realtime": ls.get("x_realtime"),
            "inprocess_s_per_40s": out.get("inprocess", {}).get("s_per_40s")}


def format_table(out: dict[str, Any]) -> str:
    rows: list[tuple[str, str, str, str]] = []  # figure, bench, baseline, ratio
    rt, ls, rtt, per, slp = _parts(out)
    r = out.get("ratios", {})

    def us(d: dict[str, Any], k: str) -> str:
        return _fmt(d.get(k), " us") if d else "-"

    if rt:
        pl, cl, lat = rt.get("plant_lateness", {}), rt.get("controller_lateness", {}), rt.get("latency", {})
        rows += [
            ("plant cycle lateness p50", us(pl, "p50_us"), us(per.get("lateness", {}), "p50_us") + " periodic", ""),
            ("plant cycle lateness p99", us(pl, "p99_us"), us(per.get("lateness", {}), "p99_us") + " periodic",
             _fmt(r.get("cycle_lateness_p99"))),
            ("plant cycle lateness max", us(pl, "max_us"), us(slp.get("lateness", {}), "max_us") + " sleep", ""),
            ("controller lateness p50/p99", f"{us(cl, 'p50_us')} / {us(cl, 'p99_us')}", "", ""),
            ("overrun rate (>0.5 period)", _fmt(rt.get("overrun_rate")), _fmt(slp.get("overrun_rate")) + " sleep",
             _fmt(r.get("overrun_rate"))),
            ("stalls > 10 ms (plant)", _fmt(rt.get("stalls_over_10ms")), "", ""),
            ("sensor-to-command latency p50", us(lat, "p50_us"), us(rtt, "p50_us") + " round trip", _fmt(r.get("latency_p50"))),
            ("sensor-to-command latency p99", us(lat, "p99_us"), us(rtt, "p99_us") + " round trip", _fmt(r.get("latency_p99"))),
            ("commands missing (no answer in period)", _fmt(rt.get("commands_missing")), "", ""),
            ("LVDT never sent (periods a plant stall swallowed)", _fmt(rt.get("lvdt_never_sent")), "", ""),
            ("lost on the wire: LVDT / commands (0 outside faults)",
             f"{_fmt(rt.get('lvdt_lost_on_wire'))} / {_fmt(rt.get('commands_lost_on_wire'))}", "", ""),
            ("bench-fault windows / share of samples excluded", f"{_fmt(rt.get('bench_fault_windows'))} / "
             f"{_fmt(100 * rt['bench_fault_fraction'] if rt.get('bench_fault_fraction') is not None else None, '%')}",
             "", rt.get("verdict", "")),
            ("tracking RMS after transient: all / outside bench faults",
             f"{_fmt(rt.get('tracking_rms_after_transient_m'), ' m')} / "
             f"{_fmt(rt.get('tracking_rms_after_transient_m_outside_bench_faults'), ' m')}", "", ""),
            ("CPU share plant / controller", f"{_fmt(rt['cpu_share'].get('plant'))} / {_fmt(rt['cpu_share'].get('controller'))}",
             _fmt(per.get("echo", {}).get("cpu_share")) + " bare echo", _fmt(r.get("plant_cpu_vs_bare_echo"))),
            ("CPU share supervisor, first sample to stop", _fmt(rt.get("supervisor_cpu_share")),
             _fmt(rt.get("supervisor_cpu", {}).get("after_cpu_s"), " CPU s after the stop"), ""),
            ("plant / controller model share of a core", f"{_fmt(rt.get('plant_model_core_share'))} / "
             f"{_fmt(rt.get('controller_model_core_share'))}", "", ""),
            (".rrd per minute", _fmt(rt.get("rrd_mb_per_min"), " MB"), "", ""),
        ]
    if ls:
        matched, how = targets.matched_rtt(out)
        rows += [("lockstep step period", _fmt(ls.get("step_us"), " us"), us(matched, "p50_us") + f" {how} round trip",
                  _fmt(r.get("lockstep_step")))]
        cp = out.get("critical_path", {})
        if cp:
            rows.append(("lockstep step period vs its parts (round trip + the nodes' code)", _fmt(ls.get("step_us"), " us"),
                         _fmt(_parts_us(out), " us") + f" ({_fmt(cp.get('step_us'), ' us')} code)",
                         _fmt(r.get("lockstep_step_vs_parts"))))
        rows.append(("lockstep, 40 s scenario", _fmt(ls.get("x_realtime"), "x real time"), "", ""))
    ip = out.get("inprocess")
    if ip:
        rows.append(("in-process, 40 s scenario", _fmt(ip.get("s_per_40s"), " s"), "", _fmt(ip.get("x_realtime"), "x rt")))
    st = out.get("steps", {})
    rows += [("plant step (10 substeps), compiled", _fmt(st.get("plant_step_us"), " us"), "", ""),
             ("controller step, compiled", _fmt(st.get("controller_step_us"), " us"), "", "")]
    cd = out.get("codec", {})
    rows.append(("encode / check+decode per frame (generated codec)", f"{_fmt(cd.get('encode_us'), ' us')} / "
                 f"{_fmt(cd.get('receive_decode_us'), ' us')}", f"cantools {_fmt(cd.get('encode_cantools_us'), ' us')} / "
                 f"{_fmt(cd.get('receive_decode_cantools_us'), ' us')}",
                 f"{_fmt(cd.get('encode_speedup'))} / {_fmt(cd.get('receive_decode_speedup'))} times faster"
                 if cd.get("encode_speedup") else ""))
    gw = out.get("gateway")
    if gw:
        rows.append(("latency p50 with the gateway (no fault)", us(gw.get("latency", {}), "p50_us"),
                     us(rt.get("latency", {}), "p50_us") + " direct", _fmt(r.get("gateway_latency_p50"))))
    fz = out.get("fuzz")
    if fz:
        rows.append((f"fuzz {fz['seconds']:g} s: frames / counted / acted on", f"{fz.get('injected')} / "
                     f"{_fmt(fz.get('counted_ratio'))} / {fz.get('acted_on')}", "", "no crash" if not fz["error"]
                     else fz["error"][:30]))
    for s in out.get("sweep", []):
        rows.append((f"sweep {s['rate_hz'] / 1000:g} kHz: overrun rate (bus load 1 Mbit/s)",
                     f"{_fmt(s['bench_overrun_rate'])} ({s['bus_load_1mbit']:.0%})",
                     _fmt(s["bare_overrun_rate"]) + " sleep", "sustained" if s["sustained"] else "NOT sustained"))
    if "highest_rate_sustained_hz" in out:
        rows.append(("highest rate sustained", _fmt(out["highest_rate_sustained_hz"], " Hz"), "", ""))
    w = [max(len(x[i]) for x in rows) for i in range(4)] if rows else [0] * 4
    head = ("figure", "bench", "baseline (same run)", "ratio")
    w = [max(w[i], len(head[i])) for i in range(4)]
    lines = [f"transport {out['transport']}; load average {out['loadavg_start']} -> {out.get('loadavg_end')}",
             "  ".join(h.ljust(w[i]) for i, h in enumerate(head)), "  ".join("-" * x for x in w)]
    lines += ["  ".join(c.ljust(w[i]) for i, c in enumerate(row)) for row in rows]
    return "\n".join(lines)
