"""The default engine: a process pool on this machine, one worker per core unless told."""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from typing import Any, ClassVar

from bench.campaign import runner
from bench.campaign.engines.base import Engine


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    runner.warm()  # compiled already when forked from a warm parent; else once per worker, never per run


class LocalPool(Engine):
    name: ClassVar[str] = "local"

    def start(self) -> int:
        n = self.requested_workers or len(os.sched_getaffinity(0))
        fork = "fork" in multiprocessing.get_all_start_methods()
        if fork:
            runner.warm()  # compile once here: every forked worker inherits the compiled loop
        ctx = multiprocessing.get_context("fork" if fork else "spawn")
        self._pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_init_worker)
        return n

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        return self._pool.submit(fn, *args)

    def finished(self, handles: list[Any]) -> Iterator[Any]:
        for fut in as_completed(handles):
            yield fut.result()

    def stop(self, cancel: bool) -> None:
        if cancel:  # an interrupt: end the running batches now (their runs are not in runs.csv; resume redoes them)
            procs = list(getattr(self._pool, "_processes", {}).values())
            self._pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                p.terminate()
            for p in procs:
                p.join(timeout=10)
        # then wait: no pool thread may outlive the pool (a later fork would copy its held locks)
        self._pool.shutdown(wait=True)
