"""CPU the supervisor spends per CAN frame and per telemetry row on its run-time work, split by part.

`python -m bench.tools.measure.supervisor` measures the calling thread's CPU time (not wall time: it
holds on a loaded machine) of:
- the CAN recorder's receive loop alone (frames queued on python-can's virtual bus, read back
  with the recorder's own `wire.recv`), and its writers per frame (`CanRecorder.record` into the
  run's three logs: each format alone, then all three as a session writes them);
- handing telemetry rows to the Rerun writer (`RerunWriter.push`, as the monitor does each tick
  with --live and did on every run before the recording was built after it), beside the writer
  process's own CPU seconds for the same rows.
Medians of `--rounds` rounds, us per frame or per row.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.tools.measure import parser, save_json


def _lvdt_frames(n: int) -> list[Any]:
    from protocols.codec import Codec

    codec = Codec()
    return [codec.encode("EHA_LVDT", {"Position": 0.001 * (i % 100), "Sample": i % 65536}, counter=i % 15)
            for i in range(n)]


def receive_us(frames: int) -> float:
    """us of CPU per frame of the recorder's receive loop (no writer)."""
    import can

    from protocols.runtime.transport.wire import wire_for

    channel = f"bench-supervisor-{time.monotonic_ns()}"
    rx, tx = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    try:
        for msg in _lvdt_frames(frames):
            tx.send(msg)
        wire = wire_for(rx)
        t0 = time.thread_time_ns()
        got = 0
        while wire.recv(0.0) is not None:
            got += 1
        spent = time.thread_time_ns() - t0
    finally:
        rx.shutdown()
        tx.shutdown()
    if got != frames:
        raise RuntimeError(f"expected {frames} frames back from the virtual bus, got {got}")
    return spent / frames / 1000.0


def writers_us(frames: int, formats: tuple[str, ...]) -> float:
    """us of CPU per frame of `CanRecorder.record` into the given logs (closing them included)."""
    import can

    from bench.rundata.recording import CanRecorder

    msgs = _lvdt_frames(frames)
    with tempfile.TemporaryDirectory() as d:
        bus = can.Bus(interface="virtual", channel=f"bench-writers-{time.monotonic_ns()}")
        rec = CanRecorder(bus, Path(d), formats=formats)
        t0 = time.thread_time_ns()
        for m in msgs:
            rec.record(m)
        for w in rec.writers.values():
            w.stop()
        spent = time.thread_time_ns() - t0
        bus.shutdown()
    if rec.write_errors:
        raise RuntimeError(f"{rec.write_errors} frames the writers refused")
    return spent / frames / 1000.0


def rerun_push_us(rows: int, tick_rows: int = 1000) -> dict[str, float]:
    """us of CPU per row handed to the Rerun writer in the monitor's tick-sized pieces (both sides),
    in this thread and in the writer's process (its whole life: start, rows, close)."""
    import os

    from bench.rundata.rrd.writer import RerunWriter
    from protocols.telemetry import CONTROLLER_COLUMNS, PLANT_COLUMNS

    k = np.arange(rows, dtype=np.float64)
    plant, ctrl = np.zeros((rows, len(PLANT_COLUMNS))), np.zeros((rows, len(CONTROLLER_COLUMNS)))
    plant[:, 0] = ctrl[:, 0] = k
    plant[:, 1:] = ctrl[:, 1:2] = np.sin(k * 1e-3)[:, None]
    with tempfile.TemporaryDirectory() as d:
        kids0 = os.times().children_user + os.times().children_system
        w = RerunWriter(Path(d) / "r.rrd", "bench-supervisor", 1e-3)
        t0 = time.thread_time_ns()
        for i in range(0, rows, tick_rows):
            w.push(plant[i:i + tick_rows], ctrl[i:i + tick_rows])
        w.flush()
        spent = time.thread_time_ns() - t0
        w.close()
        kids = os.times().children_user + os.times().children_system - kids0
    return {"supervisor_us_per_row": spent / rows / 1000.0, "writer_process_us_per_row": kids * 1e6 / rows}


def measure(frames: int = 20_000, rows: int = 20_000, rounds: int = 3) -> dict[str, Any]:
    def med(fn: Any, *args: Any) -> float:
        return round(statistics.median(fn(*args) for _ in range(rounds)), 2)

    out: dict[str, Any] = {"frames": frames, "rows": rows, "rounds": rounds,
                           "recorder_receive_us_per_frame": med(receive_us, frames)}
    out["recorder_writers_us_per_frame"] = {f: med(writers_us, frames, (f,)) for f in ("asc", "blf", "log")}
    out["recorder_writers_us_per_frame"]["all"] = med(writers_us, frames, ("asc", "blf", "log"))
    pushes = [rerun_push_us(rows) for _ in range(rounds)]
    out["rerun_push"] = {key: round(statistics.median(p[key] for p in pushes), 2) for key in pushes[0]}
    return out


def main(argv: list[str] | None = None) -> int:
    p = parser("bench.tools.measure.supervisor", __doc__)
    p.add_argument("--frames", type=int, default=20_000)
    p.add_argument("--rows", type=int, default=20_000)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
    figures = measure(args.frames, args.rows, args.rounds)
    w = figures["recorder_writers_us_per_frame"]
    print(f"CAN recorder, CPU per frame: receive loop {figures['recorder_receive_us_per_frame']:.2f} us; writers "
          f"{w['all']:.2f} us (asc {w['asc']:.2f}, blf {w['blf']:.2f}, log {w['log']:.2f})")
    r = figures["rerun_push"]
    print(f"Rerun hand-over, CPU per row: supervisor {r['supervisor_us_per_row']:.2f} us, "
          f"writer process {r['writer_process_us_per_row']:.2f} us")
    save_json(args.json, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
