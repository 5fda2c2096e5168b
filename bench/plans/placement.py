"""CPU placement of the node processes the bench starts (plan key `[cpus]`).

In lockstep the plant and the controller never compute at once: each waits for the other's
frame. On one CPU every hand-over wakes the other process on the CPU that just went idle, with
warm caches and no inter-processor interrupt; spread over two CPUs every step pays a cross-CPU
wake-up, and a VM pays that dearly (`python -m bench.tools.measure.placement` measures it; the
figures are in docs/measurements/). Under SCHED_FIFO pinning is slower, so only lockstep under
normal scheduling (the test suite's, a user without privileges) is placed by default; real time
is not placed unless the plan says so. Each
node pins its loop thread once started up (`--cpus`), so the start-ups still run side by side and
its other threads (MAVLink) stay free to run elsewhere. The supervisor (recorder threads, ground
station) and its Rerun writer are left to the scheduler.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

from bench.errors import PlanError
from protocols.runtime.realtime import parse_cpus

NODES = ("plant", "controller", "gateway")


def parse(text: str, where: str) -> frozenset[int]:
    """A taskset-style CPU list ("1", "0-3", "0,2-3") as a set; "" is the empty set."""
    try:
        return parse_cpus(text)
    except ValueError as exc:
        raise PlanError(f"{where}: {exc}") from None


def text(cpus: frozenset[int]) -> str:
    return ",".join(str(c) for c in sorted(cpus))


def available() -> frozenset[int]:
    """The CPUs this process may run on (its affinity, not the machine's count)."""
    try:
        return frozenset(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return frozenset()


def resolve(table: Mapping[str, Any], mode: str, threads: bool = False, fifo: int = 0,
            cpus: frozenset[int] | None = None) -> dict[str, Any]:
    """Each node's CPU list ("" = where the kernel puts it) and why: the plan's lists win; with
    `placement = "auto"` a lockstep run under normal scheduling puts the nodes on the last CPU when
    there are two or more. `threads`: the nodes are threads of the bench (the in-process bus), never
    placed. `fifo`: the nodes' SCHED_FIFO priority; under it lockstep is not placed (pinned is slower
    there: docs/measurements/)."""
    cpus = available() if cpus is None else cpus
    out: dict[str, Any] = {n: "" for n in NODES}
    if threads:
        return {**out, "why": "the nodes are threads of the bench (in-process bus): not placed"}
    policy = table.get("placement", "auto")
    why = "placement off: every node where the kernel puts it"
    if policy == "auto":
        if mode == "lockstep" and fifo:
            why = "lockstep under SCHED_FIFO: the loops preempt everything else, not placed"
        elif mode == "lockstep" and len(cpus) >= 2:
            last = str(max(cpus))
            out.update(dict.fromkeys(NODES, last))
            why = (f"lockstep: the nodes take turns, so they share CPU {last} (no cross-CPU wake-up per step); "
                   "the supervisor keeps the others")
        else:
            why = ("real time: no pinning unless the plan says so" if mode == "realtime"
                   else "one CPU: nothing to place")
    given = [n for n in NODES if table.get(n)]
    for n in given:
        wanted = parse(str(table[n]), f"cpus.{n}")
        if cpus and not wanted <= cpus:
            raise PlanError(f"cpus.{n}: expected CPUs among {text(cpus)} (this process's affinity), "
                            f"got {table[n]!r}")
        out[n] = text(wanted)
    if given:
        why = f"the plan's [cpus] lists for {', '.join(given)}; otherwise " + why
    return {**out, "why": why}

