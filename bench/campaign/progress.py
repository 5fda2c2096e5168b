"""A plain-text progress bar on stderr: runs done, rate, time left."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    def __init__(self, total: int, done: int = 0, stream: TextIO | None = None, every_s: float = 0.5) -> None:
        self.total, self.done, self.start_done = total, done, done
        self.stream = stream or sys.stderr
        self.t0 = time.monotonic()
        self.every_s = every_s
        self._last = 0.0
        self._tty = self.stream.isatty()

    def line(self) -> str:
        el = time.monotonic() - self.t0
        new = self.done - self.start_done
        rate = new / el if el > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
        eta = f"{left:.0f} s left" if left == left else "time left unknown"
        return f"[{bar}] {self.done}/{self.total} runs, {rate:.2f} runs/s, {eta}"

    def update(self, n: int) -> None:
        self.done += n
        now = time.monotonic()
        if now - self._last >= (self.every_s if self._tty else max(self.every_s, 10.0)) or self.done >= self.total:
            self._last = now
            self.stream.write(("\r" + self.line()) if self._tty else self.line() + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self._tty:
            self.stream.write("\n")
            self.stream.flush()
