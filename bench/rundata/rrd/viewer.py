"""The real Rerun viewer, driven from Python: headless for tests and screenshots, windowed for
`hil-bench view`. Its servers bind 127.0.0.1 (the viewer's own default is every interface).

Headless needs a Vulkan driver; without a GPU, Debian's `mesa-vulkan-drivers` (lavapipe) does.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from pathlib import Path
from types import TracebackType

from bench.errors import BenchError
from bench.rundata.rrd.writer import viewer_argv

START_TIMEOUT_S = 60.0
LOAD_TIMEOUT_S = 60.0


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Viewer:
    """A viewer process of our own (so it binds loopback) with a ViewerClient connected to it."""

    def __init__(self, headless: bool = True, size: tuple[int, int] = (1600, 1200), log: Path | None = None) -> None:
        self.headless = headless
        self.size = size
        self.port = free_tcp_port()
        self.log = log
        self.proc: subprocess.Popen | None = None
        self.client = None

    def __enter__(self) -> Viewer:
        from rerun.experimental import ViewerClient

        args = ["--port", str(self.port), "--hide-welcome-screen"]
        if self.headless:
            args += ["--headless", "--window-size", f"{self.size[0]}x{self.size[1]}"]
        out = self.log.open("w") if self.log else subprocess.DEVNULL
        self.proc = subprocess.Popen(viewer_argv(*args), stdin=subprocess.DEVNULL, stdout=out,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{self.port}/proxy")
                client.get_state()
                self.client = client
                return self
            except Exception as exc:  # not listening yet
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    self.close()
                    raise BenchError(f"the Rerun viewer did not come up on 127.0.0.1:{self.port} "
                                     f"({'exited ' + str(self.proc.returncode) if self.proc.poll() is not None else exc}); "
                                     "headless needs a Vulkan driver (Debian: mesa-vulkan-drivers)") from exc
                time.sleep(0.3)

    def open(self, *paths: Path) -> list[str]:
        """Open recordings and wait until the viewer has loaded them; returns their store ids."""
        assert self.client is not None
        ids: list[str] = []
        for p in paths:
            ids += self.client.open(str(Path(p).resolve())).store_ids
        deadline = time.monotonic() + LOAD_TIMEOUT_S
        while True:
            state = self.client.get_state()
            ready = {r.store_id for r in state.recordings if r.timelines}
            if not state.loading and set(ids) <= ready and state.views:
                return ids
            if time.monotonic() > deadline:
                raise BenchError(f"the viewer did not finish loading {[str(p) for p in paths]} in {LOAD_TIMEOUT_S:.0f} s")
            time.sleep(0.3)

    def wait_closed(self) -> int:
        assert self.proc is not None
        return self.proc.wait()

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout=10)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
