"""Every child dies with its supervisor, even when the supervisor is SIGKILLed (bench/core/lifetime.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import needs_isolated

ROOT = Path(__file__).resolve().parent.parent
CHILD_PATTERN = r"python.*-m (plant_emulator|controller_target|bench\.nodes\.gateway)"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (not yet reaped by its new parent) is dead too
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _wait_gone(pids: list[int], timeout: float = 15.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux only")
def test_a_child_started_with_the_preexec_dies_when_its_parent_is_sigkilled(tmp_path):
    """A parent that spawns a long sleeper in its own session (as Children.spawn does), then is SIGKILLed."""
    pidfile = tmp_path / "child.pid"
    parent_src = (
        "import subprocess, sys, time\n"
        "from bench.core import lifetime\n"
        "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)'], start_new_session=True,"
        " preexec_fn=lifetime.preexec())\n"
        f"open({str(pidfile)!r}, 'w').write(str(p.pid))\n"
        "time.sleep(120)\n")
    parent = subprocess.Popen([sys.executable, "-c", parent_src], cwd=ROOT)
    deadline = time.monotonic() + 30
    while not pidfile.is_file() or not pidfile.read_text():
        assert time.monotonic() < deadline and parent.poll() is None, "the parent never spawned its child"
        time.sleep(0.05)
    child = int(pidfile.read_text())
    assert _alive(child)
    parent.kill()
    parent.wait(timeout=10)
    assert _wait_gone([child]) == [], f"child {child} outlived its SIGKILLed parent"


def _children_of_run(runs_dir: Path) -> dict[str, int]:
    out = subprocess.run(["pgrep", "-af", CHILD_PATTERN], capture_output=True, text=True).stdout
    found = {}
    for line in out.splitlines():
        if str(runs_dir) in line and "pgrep" not in line:
            pid, cmd = line.split(maxsplit=1)
            found[next(n for n in ("plant_emulator", "controller_target", "bench.nodes.gateway") if n in cmd)] = int(pid)
    return found


@needs_isolated
@pytest.mark.isolated
def test_sigkill_of_the_supervisor_mid_session_leaves_no_process_behind(runs_dir):
    """fault-bus has the gateway: plant, controller and gateway are all processes of the supervisor."""
    sup = subprocess.Popen([sys.executable, "-m", "bench", "run", "fault-bus", "--duration", "30", "--runs-dir",
                            str(runs_dir), "--quiet", "--transport", "isolated"], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        kids: dict[str, int] = {}
        while len(kids) < 3:
            assert time.monotonic() < deadline and sup.poll() is None, f"children never all started: {kids}"
            time.sleep(0.3)
            kids = _children_of_run(runs_dir)
        time.sleep(2.0)  # mid-session: the run is under way
        assert sup.poll() is None
        sup.send_signal(signal.SIGKILL)
        sup.wait(timeout=10)
        left = _wait_gone(list(kids.values()))
        assert left == [], f"left behind after SIGKILL of the supervisor: {left} of {kids}"
        assert _children_of_run(runs_dir) == {}
    finally:  # a failing run leaves nothing behind either
        if sup.poll() is None:
            sup.kill()
        for pid in _children_of_run(runs_dir).values():
            os.kill(pid, signal.SIGKILL)
