"""Node processes forked from a warm interpreter: a supervisor pays the nodes' imports once.

A node's start is mostly imports (numba and, through it, scipy; pymavlink's dialect; python-can):
about 2.5 s of CPU per node on the bench's 2-core VM and a minute under the SocketCAN lane's
emulation, paid by every node of every session. The fork server is one process per supervisor
(per environment) that imports the nodes' packages once and then forks a child per node. The
child becomes what `python -m MODULE ARGS` is: its own session and process group, its log on
stdout and stderr, stdin from /dev/null, the caller's directory and environment, SIGKILL when
the server goes (prctl), then the node's own `main(argv)` and `os._exit` (as
`protocols.runtime.nodecli.leave`); `ps` and `pgrep -f` show it as that command line (setproctitle).
The supervisor holds a `ForkedProcess`, the part of `subprocess.Popen` that
`bench.session.children` uses: the pid (signals and the process group go straight to it) and
the exit status the server reports. This module is the supervisor's side; `server` the server's.

If the supervisor dies, even by SIGKILL, the kernel closes its end of the socket: the server
kills every child's process group and exits. Fork after import is safe here because the server
runs one thread and starts none (nodes start their threads after the fork).

`HIL_BENCH_LAUNCH=exec` turns it off (each node a fresh interpreter, as before).
"""

from __future__ import annotations

import atexit
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

LAUNCH_ENV = "HIL_BENCH_LAUNCH"  # "fork" (default where os.fork exists) or "exec"
# variables no import reads, which change between launches by themselves: a change of these does not
# call for a new server (each child gets its environment exactly as asked in any case). HOME: python-can
# reads its configuration files from there when a bus opens; the suite gives every test its own.
RUNTIME_ONLY_ENV = frozenset({"PYTEST_CURRENT_TEST", "HOME"})
# what the bench and pymavlink set before or at pymavlink's import, as the server's imports will set it
DEFAULTS = {"MAVLINK20": "1", "MAVLINK_DIALECT": "all"}
MAX_MESSAGE = 1 << 20
# a child's command line is written over the server's own argv and environment block (setproctitle),
# which a short argv and a small environment leave too small for a node's (its events, its paths):
# blank room on the server's command line, so `ps` and `pgrep -f` see a node's whole command line
TITLE_ROOM = " " * 32768
READY_TIMEOUT_S = 600.0  # imports under emulation take minutes; the server says when it is up or failed


def enabled() -> bool:
    return os.environ.get(LAUNCH_ENV, "fork") != "exec" and hasattr(os, "fork") and sys.platform.startswith("linux")


def node_module(argv: Sequence[str]) -> tuple[str, list[str]] | None:
    """(module, its arguments) of `python [-P] -m MODULE ARGS` with this interpreter, else None."""
    head = 2 if safe_path(argv) else 1
    if len(argv) >= head + 2 and argv[0] == sys.executable and argv[head] == "-m":
        return argv[head + 1], list(argv[head + 2:])
    return None


def safe_path(argv: Sequence[str]) -> bool:
    """`python -P -m ...`: the current directory is not put on sys.path (the node imports the installed code)."""
    return len(argv) > 1 and argv[1] == "-P"


class ForkServerError(RuntimeError):
    """The fork server could not start or answer; the caller falls back to exec."""


@dataclass
class ForkedProcess:
    """A node forked by the server: what `Children` needs of a `subprocess.Popen` (it signals the
    process group by pid itself)."""

    pid: int
    _server: ForkServer = field(repr=False)
    _id: int = field(repr=False)
    returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self._server.exit_status(self._id)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(f"forked pid {self.pid}", timeout or 0.0)
            self._server.wait_change(0.05 if left is None else min(0.05, left))
        assert self.returncode is not None
        return self.returncode


class ForkServer:
    """One server process and the socket to it; thread-safe (two sessions may share one)."""

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._sock = ours
        self._stderr = tempfile.TemporaryFile()  # read only if it fails to come up
        # -P: its preloads are the installed packages, not a folder of the same name in the current directory
        self._proc = subprocess.Popen([sys.executable, "-P", "-m", "bench.session.forkserver", str(theirs.fileno()), TITLE_ROOM],
                                      pass_fds=(theirs.fileno(),), env=env, stdin=subprocess.DEVNULL,
                                      stdout=subprocess.DEVNULL, stderr=self._stderr, start_new_session=True)
        theirs.close()
        self._cond = threading.Condition()
        self._next_id = 0
        self._pids: dict[int, int | str] = {}  # id -> pid, or the server's error text
        self._exits: dict[int, int] = {}
        self._ready: str | None = None  # "" once up, else why not
        self.kernels: list[str] = []  # the numba kernels it loaded from the disk cache before its first fork
        self._env_set: dict[str, str] = {}  # what its imports set in its environment (known once it is up)
        self._closed = False
        self._reader = threading.Thread(target=self._read, name="forkserver-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                data = self._sock.recv(MAX_MESSAGE)
            except OSError:
                data = b""
            with self._cond:
                if not data:  # the server is gone: its children died with it (their death signal)
                    self._closed = True
                    if self._ready is None:
                        self._stderr.seek(0)
                        err = self._stderr.read().decode(errors="replace")
                        self._ready = f"the fork server exited before it was up: {err.strip()[-2000:]}"
                    for i in list(self._pids):
                        self._exits.setdefault(i, -signal.SIGKILL)
                    self._cond.notify_all()
                    return
                msg = json.loads(data)
                if "ready" in msg:
                    self._ready = msg["ready"]
                    self.kernels = list(msg.get("kernels", []))
                    self._env_set = dict(msg.get("env_set", {}))
                elif "pid" in msg:
                    self._pids[msg["id"]] = msg["pid"]
                elif "error" in msg:
                    self._pids[msg["id"]] = str(msg["error"])
                elif "exit" in msg:
                    self._exits[msg["id"]] = int(msg["exit"])
                self._cond.notify_all()

    def wait_ready(self, timeout: float = READY_TIMEOUT_S) -> None:
        with self._cond:
            if not self._cond.wait_for(lambda: self._ready is not None, timeout):
                raise ForkServerError(f"the fork server was not up within {timeout:g} s")
            if self._ready:
                raise ForkServerError(self._ready)

    @property
    def usable(self) -> bool:
        return not self._closed and self._ready in (None, "")

    def spawn(self, argv: Sequence[str], log_fd: int, cwd: str, env: dict[str, str]) -> ForkedProcess:
        found = node_module(argv)
        if found is None:
            raise ForkServerError(f"expected `{sys.executable} -m MODULE ...`, got {list(argv)[:3]}")
        module, args = found
        self.wait_ready()
        with self._cond:
            self._next_id += 1
            rid = self._next_id
            body = json.dumps({"id": rid, "module": module, "args": args, "cwd": cwd, "env": env,
                               "safe_path": safe_path(argv)}).encode()
            if len(body) > MAX_MESSAGE:
                raise ForkServerError(f"a launch of {len(body)} bytes is over the server's {MAX_MESSAGE}")
            try:
                socket.send_fds(self._sock, [body], [log_fd])
            except OSError as exc:
                raise ForkServerError(f"the fork server is gone: {exc}") from exc
            if not self._cond.wait_for(lambda: rid in self._pids or self._closed, READY_TIMEOUT_S):
                raise ForkServerError(f"the fork server did not fork {module} within {READY_TIMEOUT_S:g} s")
            got = self._pids.get(rid)
            if not isinstance(got, int):
                raise ForkServerError(f"the fork server could not fork {module}: {got or 'it exited'}")
            return ForkedProcess(got, self, rid)

    def running(self) -> int:
        """How many of its nodes have not ended yet."""
        with self._cond:
            return sum(1 for i, pid in self._pids.items() if isinstance(pid, int) and i not in self._exits)

    def fits(self, env: dict[str, str]) -> bool:
        """Whether a node for `env` may fork from this server. Variables read at import (NUMBA_*, for
        one) make an interpreter fit one environment: `env` must be the server's own, but for what
        no import reads (RUNTIME_ONLY_ENV) and for what the server's imports set themselves to the
        same values (a supervisor that has imported pymavlink has MAVLINK_DIALECT too)."""
        with self._cond:
            env_set = dict(self._env_set)
        for k in (env.keys() | self.env.keys()) - RUNTIME_ONLY_ENV:
            v = env.get(k)
            if v != self.env.get(k) and not (k not in self.env and env_set.get(k, DEFAULTS.get(k)) == v):
                return False
        return True

    def exit_status(self, rid: int) -> int | None:
        with self._cond:
            return self._exits.get(rid)

    def wait_change(self, timeout: float) -> None:
        with self._cond:
            self._cond.wait(timeout)

    def close(self) -> None:
        """The server kills what is left of its children and exits (EOF on its socket)."""
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        try:
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._reader.join(timeout=5.0)  # it may still read the server's stderr
        self._sock.close()
        self._stderr.close()


_servers: list[ForkServer] = []
_servers_lock = threading.Lock()
_sessions = 0  # sessions this process has started with process nodes (note_session)


def _find(env: dict[str, str]) -> ForkServer | None:
    """(Under _servers_lock.)"""
    return next((srv for srv in _servers if srv.usable and srv.fits(env)), None)


def existing(env: dict[str, str]) -> ForkServer | None:
    """A usable server made for this environment, if one was started (it may still be importing)."""
    with _servers_lock:
        return _find(env)


def server_for(env: dict[str, str]) -> ForkServer:
    """A server made for this environment (what its imports saw), started on first use."""
    with _servers_lock:
        srv = _find(env)
        if srv is None:
            if not _servers:
                atexit.register(shutdown)
            for other in [o for o in _servers if not o.running()]:  # no node left: its memory back now
                _servers.remove(other)
                other.close()
            srv = ForkServer(env)
            _servers.append(srv)
        return srv


def launch_env() -> dict[str, str]:
    """What a node process is given: this process's environment without the namespace marker (a node
    does not re-enter a namespace; it is in the supervisor's already)."""
    env = dict(os.environ)
    env.pop("HIL_BENCH_NETNS", None)
    return env


def warm() -> None:
    """Start the server now: every later session of this process forks its nodes from it. For code
    that knows it will run several sessions (a test suite, the SocketCAN lane)."""
    if enabled():
        server_for(launch_env())


def note_session() -> None:
    """A session with process nodes is starting. The first of a process starts its nodes as new
    interpreters: they import side by side on two cores, where one server importing alone first made
    a single `hil-bench run` start 1.9 s later (`python -m bench.tools.measure.launch`). A process that
    starts a second session is likely to start more: the server is started then, for the rest."""
    global _sessions
    with _servers_lock:
        _sessions += 1
        again = _sessions >= 2
    if again:
        warm()


def shutdown() -> None:
    with _servers_lock:
        servers = list(_servers)
        _servers.clear()
    for srv in servers:
        srv.close()
