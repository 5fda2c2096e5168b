"""SCHED_FIFO and mlockall for the plant and controller of a command's sessions: on where permitted.

They cut the plant's lateness and overruns several times over (docs/measurements/). So `run`,
`soak` and `bench` ask for them by default and fall back to normal scheduling, saying so, where
the process may not take them. The test suite
runs with HIL_BENCH_REALTIME=off (tests/conftest.py): two cores, root, and a test's own timing
are no place for a real-time priority nobody asked for.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

from protocols.runtime.realtime import DEFAULT_FIFO, SPIN_MIN_CPUS, default_spin_us, realtime_permitted

ENV = "HIL_BENCH_REALTIME"
CHOICES = ("auto", "off")


def add_argument(p: argparse.ArgumentParser) -> None:
    default = os.environ.get(ENV, "auto")
    p.add_argument("--realtime", choices=CHOICES, default=default if default in CHOICES else "auto",
                   help=f"auto (default; ${ENV} changes it): plant, controller and gateway under SCHED_FIFO {DEFAULT_FIFO} "
                        "with mlockall where this process may grant them (root, CAP_SYS_NICE, RLIMIT_RTPRIO), else "
                        "normal scheduling; off: normal scheduling. A plan's own [realtime] table wins over both")


def choose(choice: str, plan_realtime: dict[str, Any], priority: int = DEFAULT_FIFO,
           spin_us: int | None = None, external: str = "") -> tuple[dict[str, Any], str]:
    """(the realtime table the session runs with, a line saying what and why). A plan's table that
    sets only the lockstep poll (`spin_us`) keeps the automatic choice and lays the poll on it: the
    poll alone, without SCHED_FIFO, would be refused by the nodes."""
    if plan_realtime and set(plan_realtime) != {"spin_us"}:
        return dict(plan_realtime), f"real time: as the plan sets it ({plan_realtime})"
    if plan_realtime:
        spin_us = int(plan_realtime["spin_us"])
    elif spin_us is None:
        spin_us = default_spin_us()
    if choice == "off":
        return {}, "real time: off (--realtime off): plant and controller under normal scheduling"
    ok, why = realtime_permitted(priority)
    if not ok:
        return {}, f"real time: normal scheduling, SCHED_FIFO not permitted ({why})"
    poll = (f"in lockstep the plant and the controller poll the bus {spin_us} us before sleeping" if spin_us
            else f"no lockstep poll (asked for on {SPIN_MIN_CPUS} CPUs or more)")
    ours = ", ".join(n for n in ("plant", "controller") if n != external)
    theirs = f"; the external {external} runs as its own host schedules it" if external else ""
    said = f"real time: {ours} and gateway under SCHED_FIFO {priority} + mlockall ({why}); {poll}{theirs}"
    return {"fifo": priority, "mlock": True, "spin_us": spin_us}, said
