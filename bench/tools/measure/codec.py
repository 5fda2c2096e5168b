"""Per-frame codec costs: the generated codec against cantools, in one process, as ratios.

`python -m bench.tools.measure.codec` prints, for each frame sent every I/O period, what one
`Codec.encode` and one `Receiver.receive` (P01 check and decode) cost with the generated codec
and with cantools (Codec(generated=False): cantools' encode and decode and the plain P01 CRC walk,
everything else the same code); then, for EHA_LVDT, the codec alone and the P01 check alone. The two run in alternating
rounds over the same frames and each round's ratio is kept, so a machine whose load changes from
second to second still gives a fair ratio (the median); times are the thread's CPU time per call.
"""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import can

from bench.errors import BenchError
from bench.tools.measure import parser, save_json
from protocols.codec import Codec, Receiver

# the frames every I/O period sends, with values as the nodes send them (k: the sample)
PERIOD_FRAMES: dict[str, Callable[[int], dict[str, float]]] = {
    "EHA_LVDT": lambda k: {"Sample": k & 0xFFFF, "SensorOK": 1, "Position": 1.234567e-3 + k * 1e-9},
    "EHA_MotorSpeedCmd": lambda k: {"EchoSample": k & 0xFFFF, "SpeedCmd": -3.21 + k * 1e-6, "Enable": 1},
    "EHA_MotorSpeed": lambda k: {"Sample": k & 0xFFFF, "Speed": 12.3456 + k * 1e-5},
    "EHA_Pressures": lambda k: {"PressureA": 3.2e6 + 10.0 * (k % 7), "PressureB": 1.1e6 - 10.0 * (k % 5)},
}


def _cpu_us(fn: Callable[[], None], n: int) -> float:
    """CPU time of one call of fn, in microseconds, over n calls (fn does n calls itself)."""
    t0 = time.thread_time_ns()
    fn()
    return (time.thread_time_ns() - t0) / n / 1000.0


def _encode_all(codec: Codec, name: str, values: list[dict[str, float]]) -> Callable[[], None]:
    encode = codec.encode

    def run() -> None:
        for v in values:
            encode(name, v)

    return run


def _receive_all(codec: Codec, name: str, frames: list[can.Message]) -> Callable[[], None]:
    """Every frame through a fresh receiver (each round sees an in-order stream, as a node does)."""
    def run() -> None:
        rx = Receiver(codec, accept=frozenset({name}))
        receive = rx.receive
        for msg in frames:
            if receive(msg) is None:
                raise BenchError(f"{name}: expected every frame of the benchmark's in-order stream accepted, "
                                 f"got one rejected: {rx.summary()['frames'][name]}")

    return run


def _rounds(generated: Callable[[], None], cantools: Callable[[], None], n: int, rounds: int) -> dict[str, float]:
    gen, ref, ratio = [], [], []
    generated(), cantools()  # warm up: first calls, caches
    for _ in range(rounds):
        g, c = _cpu_us(generated, n), _cpu_us(cantools, n)
        gen.append(g)
        ref.append(c)
        ratio.append(c / g)
    return {"generated_us": statistics.median(gen), "cantools_us": statistics.median(ref),
            "speedup": statistics.median(ratio)}


def _each(fn: Callable[[Any], Any], items: list[Any]) -> Callable[[], None]:
    def run() -> None:
        for item in items:
            fn(item)

    return run


def _parts(gen: Codec, ref: Codec, name: str, n: int, rounds: int) -> dict[str, dict[str, float]]:
    """The codec alone (no counter, CRC or can.Message) and the P01 CRC alone, for one frame."""
    g, r = gen.spec(name), ref.spec(name)
    values = [{**dict.fromkeys(g.signals, 0), **PERIOD_FRAMES[name](k), "E2E_Counter": k % 15} for k in range(n)]
    payloads = [bytes(gen.encode(name, v).data) for v in values]
    return {"encode_alone": _rounds(_each(g.fast.encode, values), _each(r.fast.encode, values), n, rounds),
            "decode_alone": _rounds(_each(g.fast.decode, payloads), _each(r.fast.decode, payloads), n, rounds),
            "p01_check_alone": _rounds(_each(g.p01.valid, payloads), _each(r.p01.valid, payloads), n, rounds)}


def costs(n: int = 5000, rounds: int = 7, frames: tuple[str, ...] = tuple(PERIOD_FRAMES)) -> dict[str, Any]:
    """Per frame: encode and receive (check + decode) per call, generated and cantools; and
    for EHA_LVDT the parts: the codec alone and the P01 check alone."""
    gen, ref = Codec(), Codec(generated=False)
    out: dict[str, Any] = {"calls_per_round": n, "rounds": rounds, "clock": "thread CPU time",
                           "fallbacks": gen.fallbacks(), "frames": {}}
    for name in frames:
        values = [PERIOD_FRAMES[name](k) for k in range(n)]
        msgs = [gen.encode(name, v) for v in values]
        enc = _rounds(_encode_all(gen, name, values), _encode_all(ref, name, values), n, rounds)
        rx = _rounds(_receive_all(gen, name, msgs), _receive_all(ref, name, msgs), n, rounds)
        out["frames"][name] = {"encode": enc, "receive": rx}
    out["parts_lvdt"] = _parts(gen, ref, "EHA_LVDT", n, rounds)
    return out


def format_report(r: dict[str, Any]) -> str:
    lines = [f"per frame, us of {r['clock']} (median of {r['rounds']} alternating rounds of {r['calls_per_round']} calls); "
             f"speedup = cantools / generated, per round",
             f"{'frame':20s} {'encode gen / cantools':>24s} {'x':>6s} {'check+decode gen / cantools':>29s} {'x':>6s}"]
    for name, f in r["frames"].items():
        e, d = f["encode"], f["receive"]
        lines.append(f"{name:20s} {e['generated_us']:10.2f} / {e['cantools_us']:8.2f} us {e['speedup']:5.1f}x "
                     f"{d['generated_us']:15.2f} / {d['cantools_us']:8.2f} us {d['speedup']:5.1f}x")
    names = {"encode_alone": "codec encode alone (cantools: Message.encode)",
             "decode_alone": "codec decode alone (cantools: Message.decode)",
             "p01_check_alone": "P01 check alone (reference: p01_valid's walk)"}
    lines.append("EHA_LVDT, parts:")
    for key, part in r["parts_lvdt"].items():
        lines.append(f"  {names[key]:48s} {part['generated_us']:6.2f} / {part['cantools_us']:6.2f} us {part['speedup']:5.1f}x")
    if r["fallbacks"]:
        lines.append(f"frames left to cantools: {r['fallbacks']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = parser("bench.tools.measure.codec", __doc__)
    ap.add_argument("--calls", type=int, default=5000, help="calls per frame and round (default 5000)")
    ap.add_argument("--rounds", type=int, default=7, help="alternating rounds (default 7)")
    args = ap.parse_args(argv)
    out = costs(args.calls, args.rounds)
    save_json(args.json, out)
    print(format_report(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
