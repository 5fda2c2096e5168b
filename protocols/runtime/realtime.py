"""What every real-time loop on the bench shares: timer slack, GC control, deadline clock.

Measured on this VM: a bare 1 kHz sleep loop is late by p50 0.24 ms, p99 1.5 ms, with a
~21 ms stall about every 30 s. Loops here use absolute deadlines (no drift), never burst
to catch up, and report every stall instead of hiding it.
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

PR_SET_TIMERSLACK = 29


def set_timer_slack_ns(ns: int = 1000) -> bool:
    """Shrink the kernel's timer slack (default 50 us) so sleeps end closer to the deadline."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


GIL_SWITCH_S = 2e-4


def set_gil_switch_interval(seconds: float = GIL_SWITCH_S) -> float:
    """Shorten how long another thread (the MAVLink link) may hold the GIL while the loop waits.

    CPython's default is 5 ms: a loop woken by its socket can wait that long for the GIL while
    the link thread encodes telemetry. Returns the previous value."""
    import sys

    old = sys.getswitchinterval()
    sys.setswitchinterval(seconds)
    return old


DEFAULT_FIFO = 50  # below the kernel's threaded IRQs (50 too, created first) and far below watchdogs (99)
SPIN_US = 300  # lockstep under SCHED_FIFO: poll this long before sleeping (docs/timing.md, "Lockstep polls")
SPIN_MIN_CPUS = 2  # one per polling node; on one CPU a peer of the same priority waits out each poll
CAP_SYS_NICE = 23


def realtime_permitted(priority: int = DEFAULT_FIFO) -> tuple[bool, str]:
    """Whether this process may take SCHED_FIFO (root, CAP_SYS_NICE or an RLIMIT_RTPRIO), and why.

    Asked before a session so the bench can say what it will apply and fall back cleanly."""
    import resource

    if not hasattr(os, "sched_setscheduler"):
        return False, "this platform has no sched_setscheduler"
    if os.geteuid() == 0:
        return True, "running as root"
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:") and int(line.split()[1], 16) >> CAP_SYS_NICE & 1:
                return True, "CAP_SYS_NICE"
    except OSError:
        pass
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    if soft == resource.RLIM_INFINITY or soft >= priority:
        return True, f"RLIMIT_RTPRIO {soft}"
    return False, f"not root, no CAP_SYS_NICE, RLIMIT_RTPRIO {soft} < {priority}"


def default_spin_us() -> int:
    """The lockstep poll hil-bench asks for with SCHED_FIFO: SPIN_US on SPIN_MIN_CPUS CPUs or more,
    else none. Two cores are enough since the supervisor's telemetry takes a drain's datagrams in
    one pass: it keeps up with the polled step (docs/timing.md, "Lockstep polls the bus")."""
    return SPIN_US if (os.cpu_count() or 1) >= SPIN_MIN_CPUS else 0


def spin_permitted() -> tuple[bool, str]:
    """Whether a loop waiting on the bus may poll instead of sleeping: only under SCHED_FIFO or
    SCHED_RR, on two CPUs or more. A sleeping thread's wake-up costs this VM 40-70 us per frame, two
    per lockstep step; polling saves them, but under the normal scheduler a polling loop is
    preempted for whole time slices (lockstep step 524 -> 1,108 us, measured with a first version
    that polled under any policy), and on one CPU a peer of the same priority waits out each poll."""
    try:
        policy = os.sched_getscheduler(0)
    except (AttributeError, OSError) as exc:
        return False, f"the scheduling policy is unknown ({exc})"
    if policy not in (os.SCHED_FIFO, os.SCHED_RR):
        return False, "under normal scheduling, where a polling loop loses its CPU for whole time slices"
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    if cpus < 2:  # its peer at the same priority would wait out every poll on that CPU
        return False, "the loop has one CPU, which a poll would hold from its peer"
    return True, "under a real-time policy"


def parse_cpus(text: str) -> frozenset[int]:
    """A taskset-style CPU list ("1", "0-3", "0,2-3"); "" is the empty set. ValueError names the text."""
    cpus: set[int] = set()
    for part in (p.strip() for p in text.split(",") if p.strip()):
        lo, dash, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi if dash else lo)
        except ValueError:
            raise ValueError(f"expected a CPU list such as \"1\", \"0-3\" or \"0,2\", got {text!r}") from None
        if a < 0 or b < a:
            raise ValueError(f"expected CPU numbers >= 0 and ranges low-high, got {text!r}")
        cpus.update(range(a, b + 1))
    return frozenset(cpus)


def try_realtime(fifo_priority: int = 0, lock_memory: bool = False, cpus: str = "") -> list[str]:
    """Optional SCHED_FIFO, mlockall and a CPU list, for the calling thread (the loop's); returns
    what was applied (off by default). Called after start-up, so the start-up is never squeezed onto
    the loop's CPUs, and the threads it made (MAVLink) stay free to run elsewhere: pinned beside two
    SCHED_FIFO loops that keep a CPU busy in lockstep, a normal thread would get the leftovers only."""
    applied = []
    if cpus:
        try:
            os.sched_setaffinity(0, parse_cpus(cpus))
            applied.append(f"loop on CPU {cpus}")
        except (ValueError, OSError) as exc:
            applied.append(f"CPU placement {cpus!r} refused: {exc}")
    if fifo_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
            applied.append(f"SCHED_FIFO {fifo_priority}")
        except (PermissionError, OSError) as exc:
            applied.append(f"SCHED_FIFO refused: {exc}")
    if lock_memory:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            ok = libc.mlockall(3) == 0  # MCL_CURRENT | MCL_FUTURE
            applied.append("mlockall" if ok else "mlockall refused")
        except OSError as exc:
            applied.append(f"mlockall refused: {exc}")
    return applied


def scheduling() -> dict[str, object]:
    """What this process actually runs under (not what was asked): for the node's report."""
    out: dict[str, object] = {}
    try:
        policy = os.sched_getscheduler(0)
        names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
        out = {"policy": names.get(policy, str(policy)), "priority": os.sched_getparam(0).sched_priority}
    except (AttributeError, OSError):
        pass
    try:
        out["cpus"] = sorted(os.sched_getaffinity(0))  # the placement it really ran on (bench/plans/placement.py)
    except (AttributeError, OSError):
        pass
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmLck:"):
                out["locked_kib"] = int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return out


@contextmanager
def gc_quiet() -> Iterator[None]:
    """Freeze what exists and keep the collector out of the cycle. No collection after: the loop
    ends when the node is leaving, and a full collection there cost 0.35 s of every node's exit."""
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()


def sleep_until(deadline: float, spin_s: float = 0.0) -> float:
    """Sleep to an absolute monotonic deadline, optionally busy-waiting the last spin_s."""
    now = time.monotonic()
    left = deadline - now - spin_s
    if left > 0:
        time.sleep(left)
    if spin_s > 0:
        while time.monotonic() < deadline:
            pass
    return time.monotonic()


class StopFlag:
    """Set by SIGINT/SIGTERM (or by code); loops poll it once per cycle."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.reason = ""

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)

    def _handler(self, signum: int, frame: object) -> None:
        self.set(f"signal {signal.Signals(signum).name}")

    def set(self, reason: str) -> None:
        if not self._event.is_set():
            self.reason = reason
        self._event.set()

    def __bool__(self) -> bool:
        return self._event.is_set()


def cpu_seconds() -> float:
    """User plus system CPU time of this process (all its threads)."""
    t = os.times()
    return t.user + t.system


class LoopUsage:
    """Wall and CPU time of this process across a loop, for the run report (CPU share per process)."""

    def __init__(self) -> None:
        self.wall0 = self.cpu0 = 0.0
        self.wall_s = self.cpu_s = 0.0

    def __enter__(self) -> LoopUsage:
        self.wall0, self.cpu0 = time.monotonic(), cpu_seconds()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall_s = time.monotonic() - self.wall0
        self.cpu_s = cpu_seconds() - self.cpu0

    def as_dict(self) -> dict[str, float]:
        import resource

        return {"loop_wall_s": self.wall_s, "loop_cpu_s": self.cpu_s,
                "loop_cpu_share": self.cpu_s / self.wall_s if self.wall_s > 0 else 0.0,
                "max_rss_kib": float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)}


def write_json_atomic(path: Path, obj: object) -> None:
    """Readers never see half a file: write beside it, then rename."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str))
    tmp.replace(path)
