"""The fork server's side: import the nodes once, then fork one child per request and report its end.

Runs as `python -m bench.session.forkserver FD` (started by `ForkServer`); one thread, none started
before a fork. A request is a JSON message on a SOCK_SEQPACKET socket with the child's log
descriptor beside it (SCM_RIGHTS); the replies are the child's pid and, later, its exit status.
"""

from __future__ import annotations

import gc
import importlib
import json
import os
import select
import shlex
import signal
import socket
import sys
import traceback
from collections.abc import Callable, Sequence

import setproctitle

from bench.core import lifetime
from bench.session.forkserver import MAX_MESSAGE

# what a plant, a controller and a gateway import on their way to the first sample
PRELOAD = (
    "plant_emulator.__main__", "plant_emulator.node", "plant_emulator.params", "plant_emulator.runner",
    "controller_target.__main__", "controller_target.node", "controller_target.runner", "controller_target.config",
    "bench.nodes.gateway", "protocols.runtime.transport", "protocols.runtime.mavlink", "protocols.schedule",
    "protocols.runtime.realtime",
    "can.interfaces.socketcan", "can.interfaces.udp_multicast",
)  # fmt: skip

def _node_main(module: str) -> object:
    mod = importlib.import_module(module)
    if not hasattr(mod, "main"):
        mod = importlib.import_module(f"{module}.__main__")
    return mod.main


def _become_node(req: dict, log_fd: int, close: Sequence[int], die_with_server: Callable[[], None]) -> None:
    """In the forked child: everything `python -m MODULE` would have had, then the node. Never returns."""
    code = 1
    try:
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        for fd in close:
            os.close(fd)
        os.setsid()
        die_with_server()
        os.dup2(log_fd, 1)
        os.dup2(log_fd, 2)
        os.close(log_fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        # the title first: it needs the process's environment block as the kernel gave it
        setproctitle.setproctitle(shlex.join([sys.executable, "-m", req["module"], *req["args"]]))
        os.chdir(req["cwd"])
        if not req.get("safe_path"):  # plain `python -m`: the current directory first on sys.path, as it would be
            sys.path.insert(0, req["cwd"])
        os.environ.clear()
        os.environ.update(req["env"])
        sys.argv = [req["module"], *req["args"]]
        main = _node_main(req["module"])
        code = int(main(list(req["args"])))  # type: ignore[operator]
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
    except BaseException:
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


KERNEL_MODULES = ("plant_emulator.model", "controller_target.laws", "protocols.generated_frames")


def load_cached_kernels(modules: Sequence[str] = KERNEL_MODULES) -> list[str]:
    """Load into this interpreter every numba kernel of `modules` that its disk cache holds for this
    machine (the same index key numba itself checks: signature, CPU and code), so a forked node's
    first call finds it compiled: that first call cost a node about 1 s here. Nothing is compiled:
    an entry for another CPU or older code is skipped. Best effort (numba's cache internals): on any
    surprise the nodes load their kernels themselves, as without the server. Returns what it loaded,
    one `module.function` per signature."""
    loaded: list[str] = []
    for name in modules:
        for disp in vars(importlib.import_module(name)).values():
            cache = getattr(disp, "_cache", None)
            if cache is None or not hasattr(disp, "py_func"):
                continue
            try:
                codegen = disp.targetctx.codegen()
                for key in cache._cache_file._load_index():
                    if key == cache._index_key(key[0], codegen):
                        disp.compile(key[0])
                        loaded.append(f"{name}.{disp.__name__}")
            except Exception as exc:
                print(f"forkserver: {name}.{disp.__name__}: cached kernels not loaded ({type(exc).__name__}: {exc})",
                      file=sys.stderr)
    return loaded


def _send(sock: socket.socket, msg: dict) -> None:
    try:
        sock.send(json.dumps(msg).encode())
    except OSError:
        pass  # the supervisor is gone: the EOF ends the loop


def serve(sock: socket.socket) -> int:
    started = dict(os.environ)
    try:
        for name in PRELOAD:
            importlib.import_module(name)
        from protocols.runtime.mavlink.link import dialect

        dialect()  # pymavlink and the generated dialect, loaded lazily by the nodes otherwise
        kernels = load_cached_kernels()
    except BaseException as exc:  # reported to the supervisor, which falls back to exec
        _send(sock, {"ready": f"the fork server could not import the nodes: {type(exc).__name__}: {exc}"})
        return 1
    gc.collect()
    gc.freeze()  # the children's collector never walks (and so never copies) the server's objects
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the supervisor decides; its Ctrl-C is its own
    # what its imports set (pymavlink sets MAVLINK_DIALECT, the bench MAVLINK20): a supervisor whose own
    # imports set the same is still in the environment this server was made for
    _send(sock, {"ready": "", "kernels": kernels, "env_set": {k: v for k, v in os.environ.items() if k not in started}})
    kids: dict[int, int] = {}  # pid -> request id
    die_with_server = lifetime.preexec()  # what a Popen child of this process would run (Linux: prctl)
    assert die_with_server is not None, "the fork server runs on Linux only (forkserver.enabled)"
    while True:
        ready = select.select([sock, wake_r], [], [])[0]
        if wake_r in ready:
            try:
                while os.read(wake_r, 512):
                    pass
            except BlockingIOError:
                pass
        while kids:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            if pid in kids:
                _send(sock, {"id": kids.pop(pid), "exit": os.waitstatus_to_exitcode(status)})
        if sock not in ready:
            continue
        try:
            data, fds, _, _ = socket.recv_fds(sock, MAX_MESSAGE, 4)
        except OSError:
            data, fds = b"", []
        if not data:  # the supervisor is gone or done: nothing of ours outlives it
            for pid in kids:
                try:
                    os.killpg(pid, signal.SIGKILL)
                except OSError:
                    pass
            return 0
        req = json.loads(data)
        if len(fds) != 1:
            _send(sock, {"id": req.get("id"), "error": f"expected one log descriptor, got {len(fds)}"})
            for fd in fds:
                os.close(fd)
            continue
        sys.stdout.flush()
        sys.stderr.flush()
        try:
            pid = os.fork()
        except OSError as exc:
            _send(sock, {"id": req["id"], "error": f"fork: {exc}"})
            os.close(fds[0])
            continue
        if pid == 0:
            _become_node(req, fds[0], (sock.fileno(), wake_r, wake_w), die_with_server)
        os.close(fds[0])
        kids[pid] = req["id"]
        _send(sock, {"id": req["id"], "pid": pid})
