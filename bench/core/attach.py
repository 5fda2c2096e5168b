"""Reaching a live session's bus from outside its private network namespace (`hil-bench attach`).

The session records in `bus.json` (run folder) its pid, its network and user namespaces and
python-can's configuration of its bus; `attach_argv` turns a tool's command line into one that
runs on that bus (nsenter into the namespace for `isolated`; as is for SocketCAN and hardware).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from bench.errors import BenchError
from protocols.runtime import transport
from protocols.runtime.transport import TransportSpec

BUS_FILE = "bus.json"


def can_config(spec: TransportSpec) -> dict[str, Any]:
    """python-can's configuration of this bus, as CAN_CONFIG carries it."""
    return transport.bus_kwargs(spec)


def record_bus(run_dir: Path, spec: TransportSpec) -> None:
    """Called by the session once its bus is chosen: what `attach` needs to reach it."""
    pid = os.getpid()
    info: dict[str, Any] = {"transport": str(spec), "kind": spec.kind, "pid": pid, "can_config": can_config(spec)}
    try:
        info["netns"] = os.readlink(f"/proc/{pid}/ns/net")
        info["userns"] = os.readlink(f"/proc/{pid}/ns/user")
    except OSError:
        pass
    (run_dir / BUS_FILE).write_text(json.dumps(info, indent=2, default=str))


def live_info(run_dir: Path) -> dict[str, Any]:
    path = run_dir / BUS_FILE
    if not path.is_file():
        raise BenchError(f"attach: expected {path} (written by a running session), found none")
    info = json.loads(path.read_text())
    if info["kind"] == "virtual":
        raise BenchError("attach: the session runs on the `virtual` bus, which exists only inside the supervisor "
                         "process: no outside tool can reach it. Run the plan with --transport isolated or socketcan")
    if info["kind"] == "isolated":
        pid = int(info["pid"])
        try:
            now = os.readlink(f"/proc/{pid}/ns/net")
        except OSError:
            raise BenchError(f"attach: the session (pid {pid}) is not running any more") from None
        if now != info.get("netns"):
            raise BenchError(f"attach: pid {pid} is no longer the session's process (namespace {now}, "
                             f"recorded {info.get('netns')})")
    return info


def attach_argv(info: dict[str, Any], command: list[str]) -> list[str]:
    """The command line that runs `command` on the session's bus."""
    if info["kind"] != "isolated":
        return command
    if shutil.which("nsenter") is None:
        raise BenchError("attach: needs nsenter (util-linux) to enter the session's network namespace")
    pid = int(info["pid"])
    argv = ["nsenter", f"--net=/proc/{pid}/ns/net"]
    if os.geteuid() != 0 or info.get("userns") != os.readlink("/proc/self/ns/user"):
        argv[1:1] = [f"--user=/proc/{pid}/ns/user", "--preserve-credentials"]  # an unshare -rn session
    return [*argv, "--", *command]
