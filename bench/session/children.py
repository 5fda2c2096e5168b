"""Process supervision: the session's children (processes, or threads on an in-process bus).

Each process runs in its own process group. Nothing is left behind: at the end of the run,
on Ctrl-C, a timeout or a crash, every child is asked to stop, then terminated, then killed;
if the supervisor itself is killed, the kernel kills each child (bench/core/lifetime.py).
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.core import lifetime
from bench.core.events import RunEvent
from bench.session import forkserver


@dataclass
class Child:
    name: str
    proc: subprocess.Popen | None = None
    thread: threading.Thread | None = None
    stop: Any = None  # a StopFlag or anything with set(reason)
    exit_code: int | None = None
    exit_signal: str = ""
    launch: str = ""  # fork (from the warm fork server) or exec (a fresh interpreter); "" for a thread

    def how_it_ended(self) -> str:
        return f"signal {self.exit_signal}" if self.exit_signal else f"exit code {self.exit_code}"


class Children:
    def __init__(self, run_dir: Path, log: Callable[[RunEvent], None], stop_grace_s: float = 5.0) -> None:
        self.run_dir = run_dir
        self.stop_grace_s = stop_grace_s
        self.by_name: dict[str, Child] = {}
        self.planned_kills: dict[str, int] = {}  # name -> sample
        self._log = log

    def __contains__(self, name: str) -> bool:
        return name in self.by_name

    def __getitem__(self, name: str) -> Child:
        return self.by_name[name]

    def spawn(self, name: str, argv: list[str]) -> Child:
        """Forked from this process's fork server where one was started (bench/session/forkserver/),
        else a new interpreter; the same argv either way, and the run's events say which."""
        with (self.run_dir / f"{name}.log").open("w") as fh:
            env = forkserver.launch_env()
            proc: subprocess.Popen | forkserver.ForkedProcess | None = None
            how = "exec"
            server = forkserver.existing(env) if forkserver.enabled() and forkserver.node_module(argv) else None
            if server is not None:
                try:
                    proc = server.spawn(argv, fh.fileno(), os.getcwd(), env)
                    how = "fork"
                except forkserver.ForkServerError as exc:
                    self._log(RunEvent(time.time(), "bench", "launch_fallback",
                                       f"{name}: started as a new interpreter, the fork server failed: {exc}",
                                       fields={"target": name}))
            if proc is None:
                proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        start_new_session=True, env=env, preexec_fn=lifetime.preexec())
        self.by_name[name] = Child(name, proc=proc, launch=how)  # type: ignore[arg-type]
        self._log(RunEvent(time.time(), "bench", "launched", f"{name}: pid {proc.pid}, "
                           + ("forked from the warm fork server" if how == "fork" else "a new interpreter"),
                           fields={"target": name, "pid": proc.pid, "launch": how}))
        return self.by_name[name]

    def thread(self, name: str, target: Callable[[], None], stop: Any) -> Child:
        th = threading.Thread(target=target, name=name, daemon=True)
        self.by_name[name] = Child(name, thread=th, stop=stop)
        th.start()
        return self.by_name[name]

    def alive(self, name: str) -> bool:
        c = self.by_name[name]
        if c.proc is not None:
            return c.proc.poll() is None
        return c.thread is not None and c.thread.is_alive()

    def reap(self) -> None:
        for c in self.by_name.values():
            if c.proc is not None and c.proc.poll() is not None and c.exit_code is None:
                c.exit_code = c.proc.returncode
                if c.exit_code < 0:
                    c.exit_signal = signal.Signals(-c.exit_code).name

    def pids(self) -> dict[str, int]:
        return {n: c.proc.pid for n, c in self.by_name.items() if c.proc is not None and c.proc.poll() is None}

    def kill(self, name: str, sample: int) -> None:
        """A planned kill: SIGKILL at the scheduled sample, judged by its criteria, not a crash."""
        self.planned_kills[name] = sample
        self._log(RunEvent(time.time(), "bench", "planned_kill", f"planned SIGKILL of {name} at sample {sample}",
                           sample, {"target": name}))
        c = self.by_name.get(name)
        if c is not None and c.proc is not None and c.proc.poll() is None:
            os.killpg(c.proc.pid, signal.SIGKILL)
        elif c is not None and c.stop is not None:  # a thread cannot be killed; stop it hard
            c.stop.set("planned kill")

    def stop_all(self, ask: Callable[[], None] = lambda: None) -> None:
        """`ask` tells the nodes to stop (MAVLink); then stop flags, SIGTERM, SIGKILL."""
        try:
            ask()
        finally:
            self._stop_all()

    def _stop_all(self) -> None:
        for c in self.by_name.values():
            if c.stop is not None:
                c.stop.set("session ended")
        # a thread ends by its flag alone; a process is not waited for here: SIGTERM follows at once
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline and any(c.thread is not None and self.alive(n)
                                                  for n, c in self.by_name.items()):
            time.sleep(0.05)
        # SIGTERM is the normal way out of a process child (it writes its report and exits 0);
        # SIGKILL only for one that ignores it
        for sig, wait in ((signal.SIGTERM, self.stop_grace_s), (signal.SIGKILL, 2.0)):
            pending = [c for c in self.by_name.values() if c.proc is not None and c.proc.poll() is None]
            if not pending:
                break
            for c in pending:
                try:
                    os.killpg(c.proc.pid, sig)
                except ProcessLookupError:
                    pass
                if sig == signal.SIGKILL:
                    text = f"{c.name} ignored SIGTERM for {self.stop_grace_s:g} s; sent SIGKILL"
                    self._log(RunEvent(time.time(), "bench", "sigkill", text,
                                       fields={"target": c.name}))
            t_end = time.monotonic() + wait
            while time.monotonic() < t_end and any(c.proc.poll() is None for c in pending):
                time.sleep(0.05)
        for c in self.by_name.values():
            if c.proc is not None:
                c.proc.wait(timeout=5.0)
                try:  # the process group may hold grandchildren: make sure none survive
                    os.killpg(c.proc.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
            elif c.thread is not None:
                c.thread.join(timeout=5.0)
        self.reap()
