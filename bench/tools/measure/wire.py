"""CPU per frame of a node's bus calls, and per row of its telemetry, each against what it replaced.

`python -m bench.tools.measure.wire` measures, in alternating rounds, the thread's CPU time of:
- one send and one receive of a CAN frame on udp_multicast through python-can's own calls
  (`BusWire`) and through the shorter path to the same socket (`UdpMulticastWire`,
  protocols/runtime/transport/wire.py); the frames go to the bus's own group and come back to it;
- packing telemetry rows into EHA_TELEMETRY messages as pymavlink does, one message at a time
  (stream.batches, then encode and pack), and with the batch packer (protocols/runtime/mavlink/fastpack.py).
Each round's ratio is kept and the median given. The bus runs in a private network namespace
(the command re-executes itself in one): its multicast never leaves the machine.
"""

from __future__ import annotations

import statistics
import sys
import time
from typing import Any

import numpy as np

from bench.tools.measure import parser, save_json


def _cpu_us(fn: Any, n: int) -> float:
    t0 = time.thread_time_ns()
    fn(n)
    return (time.thread_time_ns() - t0) / n / 1000.0


def frame_costs(frames: int, rounds: int) -> dict[str, Any]:
    """us of CPU per send and per receive, python-can's calls against the direct wire."""
    import can

    from protocols.runtime import transport
    from protocols.runtime.mavlink import free_udp_port
    from protocols.runtime.transport import TransportSpec
    from protocols.runtime.transport.wire import BusWire, UdpMulticastWire

    bus = transport.open_bus(TransportSpec("isolated", port=free_udp_port()))
    msg = can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False)
    wires = {"python-can": BusWire(bus), "direct": UdpMulticastWire(bus)}
    got: dict[str, dict[str, list[float]]] = {w: {"send": [], "recv": []} for w in wires}
    try:
        for _ in range(rounds):
            for name, wire in wires.items():  # `frames` at a time: the socket's buffer holds them
                got[name]["send"].append(_cpu_us(lambda n, w=wire: [w.send(msg) for _ in range(n)], frames))
                got[name]["recv"].append(_cpu_us(lambda n, w=wire: [w.recv(1.0) for _ in range(n)], frames))
    finally:
        bus.shutdown()
    out: dict[str, Any] = {w: {k: statistics.median(v) for k, v in d.items()} for w, d in got.items()}
    out["ratio_direct_to_python_can"] = {k: statistics.median(a / b for a, b in zip(got["direct"][k], got["python-can"][k]))
                                         for k in ("send", "recv")}
    return out


def telemetry_costs(rows: int, rounds: int, ncols: int = 12) -> dict[str, Any]:
    """us of CPU per telemetry row packed, pymavlink one message at a time against the batch packer."""
    from protocols.runtime.mavlink import stream
    from protocols.runtime.mavlink.fastpack import TelemetryPacker
    from protocols.runtime.mavlink.link import dialect

    m = dialect()
    packer = TelemetryPacker()
    block = np.arange(rows * ncols, dtype=np.float64).reshape(rows, ncols)

    def filled() -> stream.TelemetryRing:
        ring = stream.TelemetryRing(ncols)
        ring.buf[:rows] = block
        ring.written = rows
        return ring

    def pymavlink(n: int, ring: stream.TelemetryRing) -> None:
        mav = m.MAVLink(None, srcSystem=2, srcComponent=1)
        for sample, k, values in stream.batches(ring):
            mav.eha_telemetry_encode(sample, 0, 0, k, ncols - 1, values).pack(mav)

    def batch(n: int, ring: stream.TelemetryRing) -> None:
        packer.pack(m.MAVLink(None, srcSystem=2, srcComponent=1), 0, 0, ring.take())

    got: dict[str, list[float]] = {"pymavlink": [], "packer": []}
    for _ in range(rounds):
        for name, fn in (("pymavlink", pymavlink), ("packer", batch)):
            ring = filled()
            got[name].append(_cpu_us(lambda n, fn=fn, ring=ring: fn(n, ring), rows))
    return {"rows": rows, "columns": ncols, **{k: statistics.median(v) for k, v in got.items()},
            "ratio_packer_to_pymavlink": statistics.median(a / b for a, b in zip(got["packer"], got["pymavlink"]))}


def main(argv: list[str] | None = None) -> int:
    from protocols.runtime.transport import netns

    p = parser("bench.tools.measure.wire", __doc__)
    p.add_argument("--frames", type=int, default=100, help="frames per call kind and round (default 100)")
    p.add_argument("--rows", type=int, default=40, help="telemetry rows per round: one flush at 2 kHz (default 40)")
    p.add_argument("--rounds", type=int, default=50, help="alternating rounds (default 50)")
    args = p.parse_args(argv)
    netns.reexec_in_private_namespace()
    out = {"frames": frame_costs(args.frames, args.rounds), "telemetry": telemetry_costs(args.rows, args.rounds)}
    f, t = out["frames"], out["telemetry"]
    for kind in ("send", "recv"):
        print(f"frame {kind}: python-can {f['python-can'][kind]:.1f} us, direct {f['direct'][kind]:.1f} us CPU "
              f"(ratio {f['ratio_direct_to_python_can'][kind]:.2f})")
    print(f"telemetry per row ({t['columns']} columns, {t['rows']} a flush): pymavlink {t['pymavlink']:.1f} us, "
          f"packer {t['packer']:.1f} us CPU (ratio {t['ratio_packer_to_pymavlink']:.2f})")
    save_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
