"""The supervisor's telemetry throughput: how many rows a second its ground station keeps, and at what CPU.

`python -m bench.tools.measure.telemetry` starts a GroundStation with a TelemetryStore on a
temporary stream file and a tlog, as a session has them, and a sender process that sends
paced EHA_TELEMETRY datagrams (the nodes' packing: TelemetryPacker, 5 messages of 4 rows a
datagram, the plant's and the controller's rows in turn) over loopback UDP to 127.0.0.1 at each
`--rates` for `--seconds`. It prints the rows kept and lost (sent but never stored: the store's
batch gaps and the kernel's drops on the ground station's socket) and the ground station's CPU
seconds per 1,000 rows (its thread's CPU clock, plus the close's drain). No figure is asserted;
on a loaded machine the CPU seconds still hold, the losses do not. `--save` writes the JSON to
docs/measurements/.
"""

from __future__ import annotations

import datetime
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.tools.measure import parser, save_json

RATES = (30_000, 60_000)
SECONDS = 3.0
MESSAGES_PER_DATAGRAM = 5  # what the nodes' Datagrams packs into 1,400 bytes
WAIT_S = 10.0  # for the last rows to reach the store after the sender ends
MEASUREMENTS = Path(__file__).resolve().parents[3] / "docs" / "measurements"


def _datagrams(rows_per_s: int, seconds: float) -> list[bytes]:
    """The plant's and the controller's rows, half the rate each, packed as the nodes pack them."""
    from protocols.runtime.mavlink.fastpack import TelemetryPacker
    from protocols.runtime.mavlink.link import COMPID, CONTROLLER_SYSID, PLANT_SYSID, dialect
    from protocols.runtime.mavlink.stream import STREAM_IDS
    from protocols.telemetry import CONTROLLER_COLUMNS, PLANT_COLUMNS

    m, packer = dialect(), TelemetryPacker()
    n = int(rows_per_s * seconds / 2)
    per_stream = []
    streams = ((PLANT_SYSID, "plant", len(PLANT_COLUMNS)), (CONTROLLER_SYSID, "controller", len(CONTROLLER_COLUMNS)))
    for sysid, name, ncols in streams:
        rows = np.random.default_rng(sysid).normal(size=(n, ncols))
        rows[:, 0] = np.arange(n)
        msgs, _ = packer.pack(m.MAVLink(None, srcSystem=sysid, srcComponent=COMPID), STREAM_IDS[name], 0, rows)
        step = MESSAGES_PER_DATAGRAM
        per_stream.append([b"".join(msgs[i:i + step]) for i in range(0, len(msgs), step)])
    return [d for pair in zip(*per_stream, strict=False) for d in pair]


def _send(port: int, rows_per_s: int, seconds: float) -> None:
    """The sender process: packs first, says `ready`, waits for a line, then sends on schedule."""
    import socket

    dgrams = _datagrams(rows_per_s, seconds)
    period = seconds / len(dgrams)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    print("ready", flush=True)
    sys.stdin.readline()
    t0 = time.monotonic()
    for i, d in enumerate(dgrams):
        due = t0 + i * period
        wait = due - time.monotonic()
        if wait > 0.0005:
            time.sleep(wait)
        sock.sendto(d, ("127.0.0.1", port))
    print(f"sent {len(dgrams)} {time.monotonic() - t0:.4f}", flush=True)


def _thread_cpu_s(thread: Any) -> float:
    return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))


def throughput(rows_per_s: int, seconds: float = SECONDS) -> dict[str, Any]:
    """Rows kept and lost, and the ground station's CPU, for `rows_per_s` rows a second for `seconds`."""
    from bench.rundata import stream as telemetry_stream
    from bench.rundata.stream import TelemetryStore
    from protocols.runtime.mavlink import CONTROLLER_SYSID, PLANT_SYSID, GroundStation, free_udp_port

    port = free_udp_port()
    with tempfile.TemporaryDirectory() as d:
        argv = [sys.executable, "-m", "bench.tools.measure.telemetry", "--send", str(port), str(rows_per_s), str(seconds)]
        sender = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert sender.stdin is not None and sender.stdout is not None
            if sender.stdout.readline().strip() != "ready":
                raise RuntimeError("the telemetry sender did not start")
            store = TelemetryStore(0, Path(d) / telemetry_stream.FILE_NAME)
            gcs = GroundStation(port, {PLANT_SYSID, CONTROLLER_SYSID}, telemetry_sink=store.sink,
                                tlog=Path(d) / "mavlink.tlog")
            cpu0 = _thread_cpu_s(gcs._thread)
            sender.stdin.write("go\n")
            sender.stdin.flush()
            _, count, took = sender.stdout.readline().split()
            sent = 2 * int(rows_per_s * seconds / 2)
            gcs.wait_for(lambda: sum(store.rows.values()) >= sent, WAIT_S)
            cpu = _thread_cpu_s(gcs._thread) - cpu0
            c0 = time.thread_time()
            gcs.close()
            cpu += time.thread_time() - c0
            store.close()
            blocks = sum(1 for _ in telemetry_stream.blocks(Path(d) / telemetry_stream.FILE_NAME))
        finally:
            if sender.poll() is None:
                sender.kill()
            sender.wait()
        kept = sum(store.rows.values())
        return {"rows_per_s": rows_per_s, "seconds": seconds, "datagrams": int(count), "send_s": float(took),
                "rows_sent": sent, "rows_kept": kept, "rows_lost": sent - kept, "batch_gaps": dict(store.batch_gaps),
                "kernel_drops": gcs.kernel_drops, "bad_crc": gcs.reader.bad_crc, "cut": gcs.cut,
                "tlog_writes": gcs.tlog.writes if gcs.tlog is not None else 0,
                "stream_blocks": blocks,
                "gcs_cpu_s": round(cpu, 4), "gcs_cpu_s_per_1000_rows": round(1000 * cpu / max(kept, 1), 5)}


def measure(rates: tuple[int, ...] = RATES, seconds: float = SECONDS) -> dict[str, Any]:
    return {"runs": [throughput(r, seconds) for r in rates]}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--send"]:
        _send(int(argv[1]), int(argv[2]), float(argv[3]))
        return 0
    p = parser("bench.tools.measure.telemetry", __doc__)
    p.add_argument("--rates", type=int, nargs="+", default=list(RATES), help="rows a second, both streams together")
    p.add_argument("--seconds", type=float, default=SECONDS)
    p.add_argument("--save", action="store_true", help=f"write the JSON to {MEASUREMENTS}")
    args = p.parse_args(argv)
    figures = measure(tuple(args.rates), args.seconds)
    for r in figures["runs"]:
        print(f"{r['rows_per_s']:>6} rows/s for {r['seconds']:g} s: kept {r['rows_kept']} of {r['rows_sent']}, "
              f"lost {r['rows_lost']} (batch gaps {r['batch_gaps']}, kernel drops {r['kernel_drops']}); "
              f"ground station CPU {r['gcs_cpu_s_per_1000_rows'] * 1000:.1f} ms per 1,000 rows "
              f"({r['gcs_cpu_s']:.3f} s); {r['tlog_writes']} tlog writes, {r['stream_blocks']} stream blocks")
    save_json(args.json, figures)
    if args.save:
        MEASUREMENTS.mkdir(parents=True, exist_ok=True)
        path = MEASUREMENTS / f"telemetry-throughput-{datetime.date.today().isoformat()}.json"
        save_json(path, figures)
        print(f"saved {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
