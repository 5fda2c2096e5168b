"""Issue 31's targets ("the observer must not perturb") over `hil-bench bench`'s results: each row
its figure, a getter over the results, the target and its comparison, so a run says met, missed
or not measured (and why) for every one, on the terminal and in its JSON.

A getter returns (value, shown): the value compared with the target and the figure as printed,
or (None, why) when the run did not measure it.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

Got = tuple[float | None, str]
MET, MISSED, NOT = "met", "missed", "not measured"
NOT_MEASURED = "not_measured"  # the key a measurement that could not run says why under (observer.py)
SENDER_SLACK = 1.05  # the telemetry sender's seconds over its schedule's that still count as on time
_OPS: dict[str, Callable[[float, float], bool]] = {"<=": operator.le, ">=": operator.ge}


def at(out: dict[str, Any], path: str) -> Any:
    """out["a"]["b"]... for "a.b...", None where any part is missing."""
    cur: Any = out
    for part in path.split("."):
        if not isinstance(cur, dict) or part not in cur:
            return None
        cur = cur[part]
    return cur


def _why(out: dict[str, Any], part: str, skip: str) -> str:
    """Why a part's figure is missing: skipped, or it said why, or it has no such figure."""
    got = out.get(part)
    if got is None:
        return f"not run (--skip {skip})" if skip in out.get("skipped", ()) else f"no '{part}' in the results"
    if isinstance(got, dict) and got.get(NOT_MEASURED):
        return str(got[NOT_MEASURED])
    if isinstance(got, dict) and got.get("error"):
        return f"{part} ended in error: {got['error']}"
    return f"'{part}' has no such figure"


def _ratio(a: Any, b: Any) -> float | None:
    return a / b if isinstance(a, (int, float)) and isinstance(b, (int, float)) and b else None


def supervisor_cpu(out: dict[str, Any]) -> Got:
    rt = out.get("realtime") or {}
    share = rt.get("supervisor_cpu_share")
    if share is None:
        return None, _why(out, "realtime", "realtime")
    cpu = rt.get("supervisor_cpu") or {}
    ls = at(out, "lockstep.supervisor_cpu_share")
    post = (f"; post-run {cpu['after_cpu_s']:.2f} CPU s, outputs {cpu.get('outputs_cpu_s', 0.0):.2f}, "
            f"bring-up {cpu['before_cpu_s']:.2f}" if "after_cpu_s" in cpu else "")
    return share, f"{100 * share:.1f}% of a core{post}" + (f" (lockstep {100 * ls:.1f}%)" if ls is not None else "")


def telemetry_rows_per_s(out: dict[str, Any]) -> Got:
    """Rows the ground station stored per second of the sender's schedule (bench/tools/measure/
    telemetry.py); per second of its sending when it fell more than 5% behind that schedule (a
    loaded machine offered less than the rate asked)."""
    tp = out.get("telemetry_throughput") or {}
    if tp.get("rows_kept") is None or not tp.get("send_s") or not tp.get("seconds"):
        return None, _why(out, "telemetry_throughput", "throughput")
    late = tp["send_s"] > SENDER_SLACK * tp["seconds"]
    v = tp["rows_kept"] / (tp["send_s"] if late else tp["seconds"])
    return v, (f"{v:,.0f} rows/s kept ({tp['rows_kept']:,} of {tp['rows_sent']:,} sent in {tp['send_s']:.2f} s"
               + (", the sender behind its schedule)" if late else ")"))


def _figure(part: str, key: str, skip: str, show: Callable[[dict[str, Any], float], str]) -> Callable[[dict[str, Any]], Got]:
    """A getter of out[part][key], shown by show(out[part], value); why not measured when absent."""
    def get(out: dict[str, Any]) -> Got:
        d = out.get(part) or {}
        if d.get(key) is None:
            return None, _why(out, part, skip)
        return float(d[key]), show(d, float(d[key]))
    return get


telemetry_rows_lost = _figure("telemetry_throughput", "rows_lost", "throughput", lambda tp, v: (
    f"{v:g} rows (batch gaps {sum((tp.get('batch_gaps') or {}).values())}, kernel drops {tp.get('kernel_drops')})"))
recorder_receive = _figure("recorder", "receive_vs_bare", "recorder", lambda r, v: (
    f"{v:.2f}x ({r['receive_us_per_frame']:.2f} vs {r['bare_python_can_us_per_frame']:.2f} us/frame)"))
recorder_writers = _figure("recorder", "writers_us_per_frame", "recorder",
                           lambda r, v: f"{v:.2f} us ({' + '.join(r.get('writers', []))})")
critical_path = _figure("critical_path", "step_us", "", lambda cp, v: (
    f"{v:.1f} us (plant {cp.get('plant_us', 0):.1f}, controller {cp.get('controller_us', 0):.1f})"))
rows_lost_sessions = _figure("lockstep_sessions", "rows_lost", "lockstep", lambda s, v: (
    f"{v:g} rows over {s['sessions']} sessions of {s['duration_s']:g} s ({s.get('sessions_losing_rows', 0)} losing any)"))
overruns = _figure("overrun_pairs", "median_ratio", "realtime", lambda p, v: (
    f"{v:.2f}x the sleep loop (median of {p['pairs']} pairs of {p['seconds']:g} s)"))
disk = _figure("disk", "kept_gb_per_h", "realtime", lambda d, v: (
    f"{v:.2f} GB/h kept, + {d.get('derived_gb_per_h', 0):.2f} made again on demand (.rrd) "
    f"(from a {d.get('recorded_s', 0):g} s real-time run)"))


def matched_rtt(out: dict[str, Any]) -> tuple[dict[str, Any], str]:
    """The round trip measured as lockstep's nodes wait: polled when they poll (SCHED_FIFO with a
    spin, when the polled baseline is measured), else unpolled."""
    polled = at(out, "baseline.pingpong_polled.rtt")
    if polled:
        return polled, "polled"
    return at(out, "baseline.pingpong.rtt") or {}, "unpolled"


def lockstep_step(out: dict[str, Any]) -> Got:
    step = at(out, "lockstep.step_us")
    rtt, how = matched_rtt(out)
    r = _ratio(step, rtt.get("p50_us"))
    if r is None:
        return None, _why(out, "lockstep", "lockstep") if step is None else _why(out, "baseline", "baselines")
    return r, f"{r:.2f}x ({step:.0f} us vs {rtt['p50_us']:.0f} us, {how} vs {how})"


def _rt_ratio(key: str, unit: str) -> Callable[[dict[str, Any]], Got]:
    def get(out: dict[str, Any]) -> Got:
        v = at(out, f"ratios.{key}")
        if v is None:
            return None, _why(out, "realtime", "realtime") if not out.get("realtime") else _why(out, "baseline", "baselines")
        return v, f"{v:.2f}x {unit}"
    return get


def soak_fraction(out: dict[str, Any]) -> Got:
    v = at(out, "realtime.bench_fault_fraction")
    if v is None:
        return None, _why(out, "realtime", "realtime")
    return v, f"{100 * v:.2f}% of the samples ({at(out, 'realtime.duration_s') or 0:g} s real-time session)"


def soak_vs_bare(out: dict[str, Any]) -> Got:
    bench, bare = at(out, "realtime.bench_fault_fraction"), at(out, "baseline.periodic_1khz.bench_faults")
    if bench is None or not bare or bare.get("fraction") is None:
        return None, _why(out, "realtime", "realtime") if bench is None else _why(out, "baseline", "baselines")
    floor = max(bare["fraction"], 1.0 / max(bare["samples"], 1))  # none found on the bare loop counts one sample
    return bench / floor, f"{bench / floor:.2f}x ({100 * bench:.2f}% vs {100 * bare['fraction']:.2f}% bare periodic)"


def soak(out: dict[str, Any]) -> Got:
    return None, "a 60-minute run: `hil-bench soak` (not run by bench)"


@dataclass(frozen=True)
class Target:
    figure: str  # issue 31's
    get: Callable[[dict[str, Any]], Got]
    target: str  # as the issue writes it
    op: str  # "<=" or ">="
    limit: float

    def judge(self, out: dict[str, Any]) -> dict[str, Any]:
        value, shown = self.get(out)
        status = NOT if value is None else MET if _OPS[self.op](value, self.limit) else MISSED
        return {"figure": self.figure, "value": value, "shown": "" if value is None else shown,
                "why": shown if value is None else "", "target": self.target, "status": status}


TARGETS: tuple[Target, ...] = (
    Target("supervisor CPU, 1 kHz real time, first sample to stop", supervisor_cpu, "<= 10% of a core", "<=", 0.10),
    Target("supervisor telemetry throughput", telemetry_rows_per_s, ">= 30,000 rows/s", ">=", 30_000),
    Target("supervisor telemetry rows lost at that rate", telemetry_rows_lost, "none lost", "<=", 0),
    Target("recorder receive loop vs a bare python-can loop", recorder_receive, "<= 1.2x", "<=", 1.2),
    Target("recorder writers per frame", recorder_writers, "<= 5 us", "<=", 5.0),
    Target("nodes' code per lockstep step (critical_path)", critical_path, "<= 20 us", "<=", 20.0),
    Target("lockstep step vs the round trip, same waiting", lockstep_step, "<= 1.2x", "<=", 1.2),
    Target("rows lost over consecutive default lockstep sessions", rows_lost_sessions, "0 (20 sessions)", "<=", 0),
    Target("plant lateness p99 vs the bare periodic exchange", _rt_ratio("cycle_lateness_p99", "the periodic exchange"),
           "<= 1.2x", "<=", 1.2),
    Target("overruns vs the sleep loop, median of alternated pairs", overruns, "<= 2x", "<=", 2.0),
    Target("sensor-to-command latency p50 vs the round trip", _rt_ratio("latency_p50", "the round trip"),
           "<= 1.5x", "<=", 1.5),
    Target("plant CPU vs the bare echo", _rt_ratio("plant_cpu_vs_bare_echo", "the bare echo"), "<= 1.5x", "<=", 1.5),
    Target("soak proxy: bench-fault share, real-time session", soak_fraction, "<= 1% of the samples", "<=", 0.01),
    Target("soak proxy: bench faults vs a bare periodic exchange", soak_vs_bare, "<= 1.5x (same detector)", "<=", 1.5),
    Target("60-minute soak", soak, "VALID, bench faults <= 1%", "<=", 0.01),
    Target("disk per hour at 1 kHz, all kept", disk, "<= 1 GB", "<=", 1.0),
)


def judge(out: dict[str, Any], targets: tuple[Target, ...] = TARGETS) -> list[dict[str, Any]]:
    return [t.judge(out) for t in targets]


def format_block(rows: list[dict[str, Any]]) -> str:
    """The targets after the figures table: figure, this run's value, target, met / missed / not measured (why)."""
    cells = [(r["figure"], r["shown"] or "-", r["target"], r["status"] + (f" ({r['why']})" if r["why"] else ""))
             for r in rows]
    head = ("target (issue 31)", "this run", "target", "")
    w = [max(len(c[i]) for c in (head, *cells)) for i in range(3)]
    lines = ["  ".join(h.ljust(w[i]) if i < 3 else h for i, h in enumerate(head)).rstrip(),
             "  ".join("-" * x for x in w)]
    lines += ["  ".join(c.ljust(w[i]) if i < 3 else c for i, c in enumerate(cell)) for cell in cells]
    n = {s: sum(r["status"] == s for r in rows) for s in (MET, MISSED, NOT)}
    lines.append(f"targets: {n[MET]} met, {n[MISSED]} missed, {n[NOT]} not measured")
    return "\n".join(lines)
