"""The cluster engine: Dask distributed, reached at `--cluster ADDRESS` (e.g. tcp://127.0.0.1:8786).

Dask rather than Ray: its scheduler and workers are plain Python processes of a few tens of MB
that start in seconds, where Ray's head brings a GCS, a raylet and a dashboard, too heavy on
2 cores. Installed by the `cluster` extra; nothing else imports it. The bench starts no
listener here: the client only connects (start the scheduler and workers with --host 127.0.0.1,
see `loopback.py`).
"""

from __future__ import annotations

import queue
from collections.abc import Callable, Iterator
from typing import Any, ClassVar

from bench.campaign import runner
from bench.campaign.engines.base import Engine
from bench.campaign.errors import EngineError

CONNECT_TIMEOUT_S = 30.0


class DaskCluster(Engine):
    name: ClassVar[str] = "dask"

    def start(self) -> int:
        try:
            from distributed import Client
        except ImportError as exc:
            raise EngineError("--cluster: expected Dask distributed installed (pip install -e '.[cluster]'), "
                              f"got {exc}") from exc
        try:
            self._client = Client(self.address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except OSError as exc:
            raise EngineError(f"--cluster: expected a Dask scheduler at {self.address!r}, got {exc}") from exc
        self._client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        self._client.run(runner.warm)  # every worker compiles the loop once, now, not inside a run
        info = self._client.scheduler_info()["workers"]
        self._handles: list[Any] = []
        return max(1, sum(w.get("nthreads", 1) for w in info.values()))

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        fut = self._client.submit(fn, *args, pure=False)
        self._handles.append(fut)
        return fut

    def finished(self, handles: list[Any]) -> Iterator[Any]:
        done: queue.Queue = queue.Queue()  # distributed.as_completed would want a process-wide default client
        for fut in handles:
            fut.add_done_callback(done.put)
        for _ in handles:
            yield done.get().result()

    def stop(self, cancel: bool) -> None:
        if cancel and self._handles:
            self._client.cancel(self._handles)
        self._client.close()
