"""The engine base: batches the runs, submits them, hands back finished batches in any order.

A subclass says how to start workers, submit a batch and wait for the next finished one; the
base does the batching, the warm-up (each worker compiles the loop once) and the clean stop
on an interrupt, so every engine treats runs the same way (python-can's BusABC pattern).
"""

from __future__ import annotations

import importlib
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from typing import Any, ClassVar

from bench.campaign import runner
from bench.campaign.errors import EngineError
from bench.campaign.sampling import RunSpec
from bench.campaign.spec import Campaign

MAX_BATCH = 4  # runs per task: few enough that an interrupt loses little, enough to hide the per-task cost


class Engine(ABC):
    name: ClassVar[str]
    _registry: ClassVar[dict[str, str]] = {"local": "bench.campaign.engines.local",
                                           "dask": "bench.campaign.engines.dask_cluster"}

    def __init__(self, workers: int = 0, address: str = "") -> None:
        self.requested_workers = workers
        self.address = address

    @abstractmethod
    def start(self) -> int:
        """Start or connect to the workers; return how many runs go at once."""

    @abstractmethod
    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Queue fn(*args) on a worker; return a handle."""

    @abstractmethod
    def finished(self, handles: list[Any]) -> Iterator[Any]:
        """The results of `handles`, each as soon as it is done."""

    @abstractmethod
    def stop(self, cancel: bool) -> None:
        """Release the workers; with cancel, drop what has not started."""

    def describe(self) -> dict[str, Any]:
        return {"engine": self.name, "workers": getattr(self, "workers", self.requested_workers),
                "address": self.address or None, "timing": getattr(self, "timing", {})}

    def run(self, campaign: Campaign, specs: list[RunSpec], on_rows: Callable[[list[dict[str, Any]]], None]) -> None:
        """Run every spec; call on_rows with each finished batch's rows (in the order batches finish)."""
        t0 = time.monotonic()
        self.workers = self.start()
        t1 = time.monotonic()
        self.timing = {"start_s": t1 - t0}  # workers up and warm
        cancel = True
        try:
            if not specs:
                cancel = False
                return
            # draw by draw across cases and grid points: an interrupted campaign has every case equally far
            specs = sorted(specs, key=lambda s: (s.draw, s.case, s.point))
            size = max(1, min(MAX_BATCH, len(specs) // (4 * self.workers) or 1))
            batches = [specs[i : i + size] for i in range(0, len(specs), size)]
            handles = [self.submit(runner.run_batch, campaign, b) for b in batches]
            for rows in self.finished(handles):
                on_rows(rows)
            cancel = False
        finally:
            self.timing["runs_s"] = time.monotonic() - t1
            self.stop(cancel)


def get_engine(name: str, workers: int = 0, address: str = "") -> Engine:
    module = Engine._registry.get(name)
    if module is None:
        raise EngineError(f"engine: expected one of {sorted(Engine._registry)}, got {name!r}")
    importlib.import_module(module)  # the Dask engine is imported only when asked for
    cls = next(c for c in _subclasses(Engine) if getattr(c, "name", None) == name)
    return cls(workers=workers, address=address)


def _subclasses(cls: type) -> Iterator[type]:
    for sub in cls.__subclasses__():
        yield sub
        yield from _subclasses(sub)
