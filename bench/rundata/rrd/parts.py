"""A long run's recording in parts: `recording.rrd` is the first (what every tool opened before),
then `recording.part-0001.rrd`, `recording.part-0002.rrd`, ... Each part is a file of its own
(Rerun checks each file's CRC, so parts are never concatenated) carrying the run's recording id:
opened together, the viewer merges them into one recording."""

from __future__ import annotations

import os
import pickle
import re
import select
import subprocess
import sys
from pathlib import Path
from typing import Any

from bench.errors import BenchError

# mimalloc (rerun-sdk's allocator) returns freed pages to the system at once instead of after a delay:
# measured with the writer alone, growth per hour of 1 kHz streaming 11 MB -> 6 MB
WRITER_ENV = {"MIMALLOC_PURGE_DELAY": "0"}
START_TIMEOUT_S = 60.0  # a part's process imports rerun-sdk (1-2 s on an idle machine) before it is ready
# calls held for a part's process that is not ready yet: at 1 kHz its start (1-2 s, 10 s on a loaded
# machine) is well under 1 MB of calls; a faster feed (the synthetic benchmark) waits instead of holding more
QUEUE_BYTES = 8 * 1024 * 1024
CLOSE_TIMEOUT_S = 120.0  # and writes what is still queued (seconds at most) when its input ends

_PART = re.compile(r"\.part-(\d{4,})\.rrd$")


def part_path(first: Path, index: int) -> Path:
    """Part `index` of the recording whose first part is `first` (index 0 is `first` itself)."""
    first = Path(first)
    return first if index == 0 else first.with_name(f"{first.stem}.part-{index:04d}.rrd")


def parts(first: Path) -> list[Path]:
    """Every part on disk of the recording whose first part is `first`, in order; [] if there is none."""
    first = Path(first)
    if not first.is_file():
        return []
    found = []
    for p in first.parent.glob(f"{first.stem}.part-*.rrd"):
        m = _PART.search(p.name)
        if m and p.name == part_path(first, int(m.group(1))).name:
            found.append((int(m.group(1)), p))
    return [first] + [p for _, p in sorted(found)]


class PartProcess:
    """The process writing one part (bench/rundata/rrd/writer_process.py). Calls are queued until it is ready, so
    starting a part never blocks the caller; a part that fails is a BenchError naming its file."""

    def __init__(self, path: Path, recording_id: str, period: float, url: str = "") -> None:
        import bench

        self.path = Path(path)
        root = str(Path(bench.__file__).resolve().parent.parent)
        path_env = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
        env = {**WRITER_ENV, **os.environ, "PYTHONPATH": path_env}
        argv = [sys.executable, "-m", "bench.rundata.rrd.writer_process", str(self.path), recording_id, repr(period),
                *([url] if url else [])]
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, start_new_session=True)
        self._ready = False
        self._queue: list[bytes] = []
        self._queued = 0

    def call(self, method: str, *args: Any) -> None:
        msg = pickle.dumps((method, args), protocol=pickle.HIGHEST_PROTOCOL)
        self._queue.append(msg)
        self._queued += len(msg)
        if self._ready or self._wait_ready(START_TIMEOUT_S if self._queued > QUEUE_BYTES else 0.0):
            self._drain()
        elif self._queued > QUEUE_BYTES:
            raise BenchError(f"{self.path}: its writer process was not ready in {START_TIMEOUT_S:.0f} s")

    def _wait_ready(self, timeout: float) -> bool:
        assert self.proc.stdout is not None
        if not select.select([self.proc.stdout], [], [], timeout)[0]:
            return False
        line = self.proc.stdout.readline()
        if line != b"ready\n":
            raise BenchError(f"{self.path}: expected its writer process to report ready, got {line!r} "
                             f"(exit code {self.proc.poll()})")
        self._ready = True
        return True

    def _drain(self) -> None:
        assert self.proc.stdin is not None
        try:
            for msg in self._queue:
                self.proc.stdin.write(msg)
            self.proc.stdin.flush()
        except BrokenPipeError as exc:
            raise BenchError(f"{self.path}: its writer process ended early (exit code {self.proc.wait()})") from exc
        self._queue.clear()
        self._queued = 0

    def end(self) -> None:
        """Hand over what is queued and end the input: the process writes the rest and exits."""
        if self.proc.stdin is None or self.proc.stdin.closed:
            return
        if not self._ready and not self._wait_ready(START_TIMEOUT_S):
            raise BenchError(f"{self.path}: its writer process was not ready in {START_TIMEOUT_S:.0f} s")
        self._drain()
        assert self.proc.stdin is not None
        self.proc.stdin.close()

    def done(self) -> bool:
        return self.proc.poll() is not None

    def wait(self) -> None:
        try:
            code = self.proc.wait(timeout=CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired as exc:
            self.proc.kill()
            raise BenchError(f"{self.path}: its writer process did not finish in {CLOSE_TIMEOUT_S:.0f} s") from exc
        finally:
            if self.proc.stdout is not None:
                self.proc.stdout.close()
        if code != 0:
            raise BenchError(f"{self.path}: expected its writer process to exit 0, got {code}")

    def rss_kib(self) -> int:
        """Its resident memory now (0 once it has exited)."""
        try:
            for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
        except OSError:
            pass
        return 0
