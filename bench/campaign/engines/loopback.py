"""A Dask cluster of separate processes on this machine's loopback: a scheduler and N workers.

For the tests and `hil-bench campaign --benchmark`: Dask's own `dask scheduler` / `dask worker`
commands, every listener on 127.0.0.1, dashboards off, stopped by their process ids on exit.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import TracebackType

from bench.campaign.errors import EngineError
from bench.core import lifetime

START_TIMEOUT_S = 60.0


def _dask_command() -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    if exe.is_file():
        return [str(exe)]
    found = shutil.which("dask")
    if found:
        return [found]
    raise EngineError("dask: expected the `dask` command of the cluster extra (pip install -e '.[cluster]')")


class LoopbackCluster:
    def __init__(self, folder: Path, workers: int = 2) -> None:
        self.folder = folder.resolve()  # the processes run in it: every path given to them is absolute
        self.n_workers = workers
        self.procs: list[subprocess.Popen] = []
        self.address = ""

    def _spawn(self, name: str, argv: list[str]) -> None:
        log = (self.folder / f"{name}.log").open("wb")
        self.procs.append(subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, cwd=self.folder,
                                           preexec_fn=lifetime.preexec()))
        log.close()

    def __enter__(self) -> LoopbackCluster:
        self.folder.mkdir(parents=True, exist_ok=True)
        dask = _dask_command()
        sfile = self.folder / "scheduler.json"
        sfile.unlink(missing_ok=True)
        try:
            self._spawn("scheduler", [*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                      "--scheduler-file", str(sfile)])
            self.address = self._wait_address(sfile)
            for i in range(self.n_workers):
                self._spawn(f"worker-{i}", [*dask, "worker", self.address, "--host", "127.0.0.1", "--nthreads", "1",
                                            "--nworkers", "1", "--no-nanny", "--no-dashboard", "--name", f"w{i}",
                                            "--local-directory", str(self.folder / f"w{i}")])
            self._wait_workers()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _wait_address(self, sfile: Path) -> str:
        t_end = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < t_end:
            if self.procs[0].poll() is not None:
                raise EngineError(f"dask scheduler exited with {self.procs[0].returncode}; see {self.folder}/scheduler.log")
            try:
                return json.loads(sfile.read_text())["address"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.2)
        raise EngineError(f"dask scheduler: no address within {START_TIMEOUT_S:g} s; see {self.folder}/scheduler.log")

    def _wait_workers(self) -> None:
        from distributed import Client

        with Client(self.address, timeout=START_TIMEOUT_S, set_as_default=False) as client:
            client.wait_for_workers(self.n_workers, timeout=START_TIMEOUT_S)

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.procs.clear()
