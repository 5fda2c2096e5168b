"""A child process dies with its supervisor, even when the supervisor is SIGKILLed.

On Linux each child asks the kernel, between fork and exec, for SIGKILL when its parent goes
(prctl PR_SET_PDEATHSIG); a parent already gone by then (the race before the prctl) makes the
child exit at once. The kernel sends the signal when the *thread* that forked the child ends,
so children are spawned from a thread that outlives them (the session's own). Elsewhere
(macOS, Windows) there is no such call: `preexec()` is None and only the supervisor's own
stop path (SIGTERM, then SIGKILL to each process group) ends the children; a SIGKILLed
supervisor leaves them to their own stop (a node ends at the end of its run).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Callable

PR_SET_PDEATHSIG = 1


def preexec() -> Callable[[], None] | None:
    """The `preexec_fn` for subprocess.Popen: die with this process (None off Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved before the fork: the child only calls it
    parent = os.getpid()

    def die_with_parent() -> None:
        if prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0 or os.getppid() != parent:
            os._exit(70)  # no death signal, or the parent died before it was asked for

    return die_with_parent
