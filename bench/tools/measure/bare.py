"""Baselines with no bench code: python-can and the standard library only.

Each program prints one JSON line of figures on stdout. The bench's own figures are divided
by these, measured in the same run on the same transport, so a ratio says what the bench
costs on top of what the machine and python-can already cost.

    python -m bench.tools.measure.bare sleep RATE_HZ SECONDS
    python -m bench.tools.measure.bare echo BUS_KWARGS_JSON SECONDS [POLL_US]
    python -m bench.tools.measure.bare pingpong BUS_KWARGS_JSON COUNT [POLL_US]
    python -m bench.tools.measure.bare periodic BUS_KWARGS_JSON RATE_HZ SECONDS

POLL_US > 0: each wait first polls (`recv(0)`) that long before it sleeps in `recv`, as the
bench's lockstep nodes do under SCHED_FIFO: the round trip without the two wake-ups.

Frame IDs 0x7A0 (ping) and 0x7A1 (pong) are outside the DBC. On udp_multicast every bus gets
its own frames back, so each side filters by ID, as a bench node does.
"""

from __future__ import annotations

import json
import os
import sys
import time

PING, PONG, STOP = 0x7A0, 0x7A1, 0x7A2


def stats(values: list[float]) -> dict[str, float]:
    """p50/p99/max/mean of values in seconds, reported in microseconds."""
    if not values:
        return {"n": 0}
    v = sorted(values)
    n = len(v)

    def pct(q: float) -> float:
        return v[min(n - 1, int(round(q * (n - 1))))] * 1e6

    return {"n": n, "p50_us": pct(0.50), "p99_us": pct(0.99), "max_us": v[-1] * 1e6, "mean_us": sum(v) / n * 1e6}


def _cpu() -> float:
    t = os.times()
    return t.user + t.system


def sleep_loop(rate_hz: float, seconds: float) -> dict[str, object]:
    """The machine's own timer lateness: absolute deadlines, time.sleep, nothing else."""
    period = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    late = [0.0] * n
    deadline = time.monotonic()
    for i in range(n):
        deadline += period
        left = deadline - time.monotonic()
        if left > 0:
            time.sleep(left)
        late[i] = time.monotonic() - deadline
    overruns = sum(1 for x in late if x > 0.5 * period)
    return {"rate_hz": rate_hz, "cycles": n, "lateness": stats(late), "overruns": overruns,
            "overrun_rate": overruns / n if n else 0.0}


def _bus(kwargs_json: str):
    import can

    return can.Bus(**json.loads(kwargs_json))


def _msg(fid: int, seq: int):
    import can

    return can.Message(arbitration_id=fid, data=seq.to_bytes(4, "little") + b"\0\0\0\0", is_extended_id=False)


def _recv(bus, timeout: float, poll_s: float, polls: list[int]):  # noqa: ANN001
    """bus.recv(timeout), polling for the first poll_s of it (polls[0] counts the polling calls)."""
    if poll_s > 0:
        end = time.monotonic() + min(poll_s, timeout)
        while time.monotonic() < end:
            polls[0] += 1
            m = bus.recv(0.0)
            if m is not None:
                return m
        timeout = max(0.0, timeout - poll_s)
    return bus.recv(timeout)


def echo(kwargs_json: str, seconds: float, poll_us: float = 0.0) -> dict[str, object]:
    """Answer every ping with a pong carrying the same payload; the bare analogue of the controller."""
    bus = _bus(kwargs_json)
    import can

    print("ready", flush=True)  # the bus is open: pings sent from now on are answered
    end = time.monotonic() + seconds
    t0, c0 = time.monotonic(), _cpu()
    answered = 0
    polls = [0]
    try:
        while time.monotonic() < end:
            m = _recv(bus, 0.2, poll_us * 1e-6, polls)
            if m is None:
                continue
            if m.arbitration_id == PING:
                bus.send(can.Message(arbitration_id=PONG, data=m.data, is_extended_id=False))
                answered += 1
            elif m.arbitration_id == STOP:
                break
    finally:
        wall, cpu = time.monotonic() - t0, _cpu() - c0
        bus.shutdown()
    return {"answered": answered, "wall_s": wall, "cpu_s": cpu, "cpu_share": cpu / wall if wall else 0.0,
            "polls": polls[0]}


def _await_pong(bus, seq: int, timeout: float, poll_s: float, polls: list[int]) -> float | None:  # noqa: ANN001
    end = time.monotonic() + timeout
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return None
        m = _recv(bus, left, poll_s, polls)
        if m is not None and m.arbitration_id == PONG and int.from_bytes(m.data[:4], "little") == seq:
            return time.monotonic()


def pingpong(kwargs_json: str, count: int, poll_us: float = 0.0) -> dict[str, object]:
    """Round trips, one at a time: what one lockstep step cannot go below (polling, with POLL_US)."""
    bus = _bus(kwargs_json)
    rtt, lost = [], 0
    polls = [0]
    try:
        for seq in range(count + 100):  # the first 100 warm up
            t0 = time.monotonic()
            bus.send(_msg(PING, seq))
            t1 = _await_pong(bus, seq, 0.5, poll_us * 1e-6, polls)
            if t1 is None:
                lost += 1
            elif seq >= 100:
                rtt.append(t1 - t0)
        bus.send(_msg(STOP, 0))
    finally:
        bus.shutdown()
    return {"round_trips": len(rtt), "lost": lost, "rtt": stats(rtt), "poll_us": poll_us, "polls": polls[0]}


def periodic(kwargs_json: str, rate_hz: float, seconds: float) -> dict[str, object]:
    """A ping every period on absolute deadlines, waiting in recv between: the bare plant loop.
    Its lateness cycle by cycle too, which the bench runs its bench-fault detector over."""
    bus = _bus(kwargs_json)
    period = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    late, rtt = [], []
    sent_at: dict[int, float] = {}
    t_start, c0 = time.monotonic(), _cpu()
    deadline = time.monotonic()
    try:
        for seq in range(n):
            bus.send(_msg(PING, seq))
            sent_at[seq] = time.monotonic()
            deadline += period
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                m = bus.recv(left)
                if m is not None and m.arbitration_id == PONG:
                    k = int.from_bytes(m.data[:4], "little")
                    t = sent_at.pop(k, None)
                    if t is not None:
                        rtt.append(time.monotonic() - t)
            late.append(time.monotonic() - deadline)
        bus.send(_msg(STOP, 0))
    finally:
        wall, cpu = time.monotonic() - t_start, _cpu() - c0
        bus.shutdown()
    overruns = sum(1 for x in late if x > 0.5 * period)
    return {"rate_hz": rate_hz, "cycles": n, "lateness": stats(late), "rtt": stats(rtt), "lost": len(sent_at),
            "overruns": overruns, "overrun_rate": overruns / n if n else 0.0, "cpu_share": cpu / wall if wall else 0.0,
            "lateness_per_cycle_us": [round(x * 1e6, 1) for x in late]}  # for the bench's stall detector


def main(argv: list[str]) -> int:
    cmd, *rest = argv
    if cmd == "sleep":
        out = sleep_loop(float(rest[0]), float(rest[1]))
    elif cmd == "echo":
        out = echo(rest[0], float(rest[1]), *(float(x) for x in rest[2:3]))
    elif cmd == "pingpong":
        out = pingpong(rest[0], int(rest[1]), *(float(x) for x in rest[2:3]))
    elif cmd == "periodic":
        out = periodic(rest[0], float(rest[1]), float(rest[2]))
    else:
        print(f"bare: expected sleep, echo, pingpong or periodic, got {cmd!r}", file=sys.stderr)
        return 2
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
