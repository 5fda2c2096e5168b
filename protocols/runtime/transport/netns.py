"""Private network namespaces for the udp_multicast bus.

Multicast must never leave the machine, so the isolated bus runs only where the sole network
interface is loopback. A supervisor re-executes itself under `unshare -n` (root) or
`unshare -rn` (unprivileged user namespace) before any thread exists; children inherit the
namespace, and the kernel removes it with its last process, even after a SIGKILL.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from collections.abc import Sequence

MARKER = "HIL_BENCH_NETNS"


def interfaces() -> list[str]:
    """Interfaces of *this process's* namespace (sysfs may show the host's)."""
    return [name for _, name in socket.if_nameindex()]


def in_private_namespace() -> bool:
    return interfaces() == ["lo"]


def _unshare_argv() -> list[str]:
    return ["unshare", "-n"] if os.geteuid() == 0 else ["unshare", "-rn"]


def can_unshare() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    try:
        r = subprocess.run([*_unshare_argv(), "true"], capture_output=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def setup_loopback_multicast() -> None:
    """Bring lo up with an IPv4 multicast route (IPv6 groups would hit a reject route)."""
    for cmd in (
        ["ip", "link", "set", "lo", "up"],
        ["ip", "link", "set", "lo", "multicast", "on"],
        ["ip", "route", "replace", "224.0.0.0/4", "dev", "lo"],
    ):
        subprocess.run(cmd, check=True, capture_output=True, timeout=10)


def reexec_in_private_namespace(argv: Sequence[str] | None = None) -> None:
    """Replace this process with itself inside a fresh namespace; returns only when already in one.

    Call before starting any thread. Inside, the loopback multicast route is set up."""
    if in_private_namespace():
        if os.environ.get(MARKER) == "1":
            setup_loopback_multicast()
            os.environ[MARKER] = "2"
        return
    if os.environ.get(MARKER):
        raise RuntimeError("re-executed under unshare but still not in a loopback-only namespace")
    args = list(argv if argv is not None else sys.orig_argv)
    env = dict(os.environ)
    env[MARKER] = "1"
    sys.stdout.flush()
    sys.stderr.flush()
    os.execvpe(_unshare_argv()[0], [*_unshare_argv(), "--", *args], env)


def run_in_private_namespace(argv: Sequence[str], **kwargs: object) -> subprocess.CompletedProcess:
    """Run a command in its own fresh namespace (tests, benchmarks)."""
    script = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo && exec \"$@\""
    return subprocess.run([*_unshare_argv(), "--", "sh", "-c", script, "sh", *argv], **kwargs)  # type: ignore[call-overload]
