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
    runner.warm()  # compile once per worker process, never per run


class LocalPool(Engine):
    name: ClassVar[str] = "local"

    def start(self) -> int:
        n = self.requested_workers or len(os.sched_getaffinity(0))
        # fork: the workers inherit the imported bench instead of importing it again
        ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
        self._pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_init_worker)
        return n

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        return self._pool.submit(fn, *args)

    def finished(self, handles: list[Any]) -> Iterator[Any]:
        for fut in as_completed(handles):
            yield fut.result()

    def stop(self, cancel: bool) -> None:
        self._pool.shutdown(wait=not cancel, cancel_futures=cancel)
