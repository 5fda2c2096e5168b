"""The measurements issue 31's targets need beyond the suite's ("the observer must not perturb"):
the recorder against a bare python-can receive loop, rows lost over consecutive lockstep
sessions, overruns as the median of alternated pairs, and the telemetry and disk figures of
their own modules (bench/tools/measure/telemetry.py, disk.py) when those are there. (The soak's
proxy, the bench-fault detector on the bare periodic exchange, is suite.bare_periodic's.)

Each returns plain figures; one that cannot run returns {"not_measured": why}, so the targets
table says why instead of the benchmark stopping.
"""

from __future__ import annotations

import importlib
import importlib.util
import shutil
import statistics
import time
from pathlib import Path
from typing import Any

from bench.tools.measure import suite
from bench.tools.measure.targets import NOT_MEASURED


def _drain(recv: Any) -> tuple[int, int]:
    """Frames read until the queue is empty, and this thread's CPU ns for it."""
    t0, got = time.thread_time_ns(), 0
    while recv(0.0) is not None:
        got += 1
    return got, time.thread_time_ns() - t0


def recorder_costs(settings: suite.Settings, frames: int = 20_000, batch: int = 200) -> dict[str, Any]:
    """us of CPU per frame: the recorder's receive loop (its bus as a session opens it, read with
    its `wire.recv`) and a bare python-can `bus.recv` loop, both on the session's transport and
    reading the same frames (a third bus sends them in batches; the two drain in turns, the first
    to drain alternating); then the recorder's writers as a session runs them (its live formats:
    the others are made on demand from the BLF)."""
    import can

    from bench.rundata.recording import LOG_FORMATS, RECORDER_RCVBUF
    from bench.tools.measure.supervisor import _lvdt_frames, writers_us
    from protocols.runtime import transport
    from protocols.runtime.mavlink import free_udp_port
    from protocols.runtime.transport.nodebus import enlarge_receive_buffer
    from protocols.runtime.transport.wire import wire_for

    spec = settings.spec.with_port(free_udp_port()) if settings.spec.kind == "isolated" else settings.spec
    rec_bus = transport.open_bus(spec, allow_lan=False)
    bare_bus = can.Bus(**transport.bus_kwargs(spec))  # type: ignore[arg-type]
    tx = can.Bus(**transport.bus_kwargs(spec))  # type: ignore[arg-type]
    ns = {"recorder": 0, "bare": 0}
    got = {"recorder": 0, "bare": 0}
    try:
        for b in (rec_bus, bare_bus):
            enlarge_receive_buffer(b, RECORDER_RCVBUF)
        wire = wire_for(rec_bus)
        readers = {"recorder": wire.recv, "bare": bare_bus.recv}
        msgs = _lvdt_frames(batch)
        for i in range(max(1, frames // batch)):
            for m in msgs:
                tx.send(m)
            time.sleep(0.002)  # every frame delivered to both sockets before either drains
            for name in (("recorder", "bare") if i % 2 == 0 else ("bare", "recorder")):
                n, spent = _drain(readers[name])
                got[name] += n
                ns[name] += spent
    finally:
        for b in (rec_bus, bare_bus, tx):
            b.shutdown()
    sent = max(1, frames // batch) * batch
    rec_us = ns["recorder"] / max(got["recorder"], 1) / 1000.0
    bare_us = ns["bare"] / max(got["bare"], 1) / 1000.0
    live = tuple(LOG_FORMATS)
    return {"transport": str(spec), "frames_sent": sent, "frames_read": got,
            "receive_us_per_frame": rec_us, "bare_python_can_us_per_frame": bare_us,
            "receive_vs_bare": rec_us / bare_us if bare_us else None,
            "writers": list(live), "writers_us_per_frame": writers_us(frames, live)}


def lockstep_sessions(settings: suite.Settings, n: int, duration_s: float) -> dict[str, Any]:
    """n default lockstep sessions one after another: the telemetry rows each lost (samples no side
    recorded; with the bench's own controller every sample is answered, so a gap is the bench's).
    A session that lost nothing and passed has its run folder removed once read (20 of the 40 s
    scenario keep ~1 GB otherwise)."""
    runs = []
    for _ in range(n):
        s = suite._session(settings, "lockstep", duration_s)
        lost = int(s.get("samples_missing") or 0)
        runs.append({"verdict": s["verdict"], "rows_lost": lost, "error": s["error"], "step_us": s.get("step_us"),
                     "telemetry_batch_gaps": s.get("telemetry_batch_gaps"),
                     "telemetry_lost_samples": (s.get("bench_faults") or {}).get("telemetry_lost_samples"),
                     "run": s["run"]})
        if not lost and s["verdict"] == "PASS" and Path(s["run"]).is_relative_to(settings.runs_dir):
            shutil.rmtree(s["run"], ignore_errors=True)
            runs[-1]["run"] = ""
    return {"sessions": n, "duration_s": duration_s, "rows_lost": sum(r["rows_lost"] for r in runs),
            "sessions_losing_rows": sum(1 for r in runs if r["rows_lost"]),
            "verdicts": [r["verdict"] for r in runs], "runs": runs}


def overrun_pairs(settings: suite.Settings, pairs: int, seconds: float, rate_hz: float = 1000.0) -> dict[str, Any]:
    """Overruns of the real-time session over the bare sleep loop's, pair by pair, each pair run back
    to back and its order alternated (sleep loop first, then session first), so a minute of noise
    falls on both sides; the median of the pairs' ratios (a bare loop with none counts one)."""
    rows = []
    for i in range(pairs):
        order = ("bare", "session") if i % 2 == 0 else ("session", "bare")
        got: dict[str, dict[str, Any]] = {}
        for what in order:
            got[what] = (suite.bare_sleep(settings, rate_hz, seconds) if what == "bare"
                         else suite._session(settings, "realtime", seconds, rate_hz=rate_hz))
        bare, sess = got["bare"], got["session"]
        floor = max(bare["overrun_rate"], 1.0 / max(bare["cycles"], 1))
        rows.append({"bare_overrun_rate": bare["overrun_rate"], "session_overrun_rate": sess["overrun_rate"],
                     "ratio": sess["overrun_rate"] / floor, "first": order[0], "error": sess["error"]})
    return {"pairs": pairs, "seconds": seconds, "rate_hz": rate_hz,
            "median_ratio": statistics.median(r["ratio"] for r in rows) if rows else None, "rows": rows}


def _optional(module: str, call: str, *args: Any) -> dict[str, Any]:
    """bench/tools/measure/MODULE.py's CALL(*args), or why not measured (not there yet, or it failed)."""
    name = f"bench.tools.measure.{module}"
    if importlib.util.find_spec(name) is None:
        return {NOT_MEASURED: f"bench/tools/measure/{module}.py ({call}) is not there yet"}
    try:
        return dict(getattr(importlib.import_module(name), call)(*args))
    except Exception as exc:  # one figure's tool failing leaves the others' figures standing
        return {NOT_MEASURED: f"{module}.{call} failed: {type(exc).__name__}: {exc}"}


def telemetry_throughput(rows_per_s: int, seconds: float) -> dict[str, Any]:
    """The supervisor's telemetry path at a fixed offered rate (bench/tools/measure/telemetry.py)."""
    return {"rows_per_s": rows_per_s, "seconds": seconds, **_optional("telemetry", "throughput", rows_per_s, seconds)}


def disk_per_hour(run_dir: str | Path) -> dict[str, Any]:
    """A run folder's bytes scaled to an hour (bench/tools/measure/disk.py)."""
    return {"run": str(run_dir), **_optional("disk", "disk_per_hour", Path(run_dir))}
