"""Launching a node: forked from the warm fork server or as a new interpreter, the same process to
the supervisor. The contract class runs against both; the rest is the fork server's own."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.session import children as children_mod
from bench.session import forkserver
from bench.session.children import Children

ROOT = Path(__file__).resolve().parent.parent


def probe_argv(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "tests.forkprobe", "--out", str(out), *extra]


def wait_for(path: Path, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert time.monotonic() < deadline, f"{path} never written"
        time.sleep(0.02)
    return json.loads(path.read_text())


def gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ")[1].startswith("Z")  # a zombie has ended
    except FileNotFoundError:
        return True


@pytest.fixture(params=["fork", "exec"])
def launch_mode(request, monkeypatch):
    monkeypatch.setenv(forkserver.LAUNCH_ENV, request.param)
    monkeypatch.setenv("HIL_PROBE", "seen")
    monkeypatch.chdir(ROOT)  # `-m tests.forkprobe` is found from the repository's root, as the nodes' packages
    forkserver.warm()  # a server for this environment: the nodes fork from it ("exec": none is started)
    return request.param


class TestLaunchContract:
    """What `Children` sees of a node process, whichever way it was started."""

    def _children(self, tmp_path: Path) -> tuple[Children, list]:
        events: list = []
        return Children(tmp_path, events.append, stop_grace_s=5.0), events

    def test_it_runs_as_its_own_session_with_the_callers_directory_environment_and_log(self, tmp_path, launch_mode):
        kids, events = self._children(tmp_path)
        c = kids.spawn("plant", probe_argv(tmp_path / "seen.json", "--exit", "3"))
        seen = wait_for(tmp_path / "seen.json")
        assert c.proc.wait(60) == 3
        kids.reap()
        assert c.exit_code == 3 and c.exit_signal == "" and c.launch == launch_mode
        assert seen["pid"] == c.proc.pid == seen["pgid"] == seen["sid"]  # its own session and group
        assert seen["cwd"] == str(ROOT) and seen["probe_env"] == "seen" and seen["stdin_devnull"]
        assert seen["argv"][1:] == ["--out", str(tmp_path / "seen.json"), "--exit", "3"]
        log = (tmp_path / "plant.log").read_text()
        assert "forkprobe: to stdout" in log and "forkprobe: to stderr" in log
        launched = [e for e in events if e.code == "launched"]
        assert [e.fields["launch"] for e in launched] == [launch_mode] and launched[0].fields["pid"] == c.proc.pid

    def test_a_failure_is_its_exit_status_and_its_traceback_in_the_log(self, tmp_path, launch_mode):
        kids, _ = self._children(tmp_path)
        c = kids.spawn("controller", probe_argv(tmp_path / "seen.json", "--fail"))
        assert c.proc.wait(60) == 1
        assert "RuntimeError: forkprobe failed as asked" in (tmp_path / "controller.log").read_text()
        bad = kids.spawn("gateway", probe_argv(tmp_path / "x.json", "--no-such-flag"))
        assert bad.proc.wait(60) == 2  # argparse's own
        assert "unrecognized arguments: --no-such-flag" in (tmp_path / "gateway.log").read_text()

    def test_stop_all_ends_it_with_sigterm_and_a_planned_kill_with_sigkill(self, tmp_path, launch_mode):
        kids, _ = self._children(tmp_path)
        a = kids.spawn("plant", probe_argv(tmp_path / "a.json", "--sleep", "120"))
        b = kids.spawn("controller", probe_argv(tmp_path / "b.json", "--sleep", "120"))
        wait_for(tmp_path / "a.json")
        wait_for(tmp_path / "b.json")
        assert kids.pids() == {"plant": a.proc.pid, "controller": b.proc.pid}
        kids.kill("controller", 5)
        b.proc.wait(30)
        kids.stop_all()
        assert (a.exit_signal, b.exit_signal) == ("SIGTERM", "SIGKILL")
        assert not kids.alive("plant") and not kids.alive("controller")


def test_a_node_dies_with_a_supervisor_killed_outright(tmp_path, monkeypatch):
    """SIGKILL of the supervisor closes its socket: the server kills its children and exits."""
    monkeypatch.chdir(ROOT)
    out = tmp_path / "seen.json"
    code = ("import os, sys, time; from bench.session import forkserver as f; env = f.launch_env(); "
            "log = open(sys.argv[2], 'w'); "
            "p = f.server_for(env).spawn([sys.executable, '-m', 'tests.forkprobe', '--out', sys.argv[1], '--sleep', '120'], "
            "log.fileno(), os.getcwd(), env); print(p.pid, flush=True); time.sleep(120)")
    sup = subprocess.Popen([sys.executable, "-c", code, str(out), str(tmp_path / "probe.log")], stdout=subprocess.PIPE,
                           text=True, env=dict(os.environ, **{forkserver.LAUNCH_ENV: "fork"}))
    try:
        pid = int(sup.stdout.readline())
        seen = wait_for(out)
        assert seen["pid"] == pid and not gone(pid)
        sup.kill()
        sup.wait(30)
        deadline = time.monotonic() + 60
        while not gone(pid):
            assert time.monotonic() < deadline, f"node {pid} outlived its killed supervisor"
            time.sleep(0.05)
    finally:
        sup.kill()
        sup.wait(30)
        if not gone(pid):
            os.kill(pid, signal.SIGKILL)


def test_one_server_per_environment_and_none_for_what_is_not_a_module_launch(monkeypatch):
    env = forkserver.launch_env()
    assert forkserver.node_module([sys.executable, "-m", "plant_emulator", "run", "--x"]) == ("plant_emulator", ["run", "--x"])
    assert forkserver.node_module(["/usr/bin/cansend", "vcan0", "1#00"]) is None
    assert forkserver.node_module(["python3", "-m", "plant_emulator"]) is None  # another interpreter: exec it
    a = forkserver.server_for(env)
    assert forkserver.server_for(dict(env, PYTEST_CURRENT_TEST="other", HOME="/elsewhere")) is a  # read by no import
    b = forkserver.server_for(dict(env, NUMBA_OPT="1"))  # read at import: another interpreter
    assert b is not a
    b.close()
    monkeypatch.setenv(forkserver.LAUNCH_ENV, "exec")
    assert not forkserver.enabled()


def test_a_fork_server_that_fails_falls_back_to_a_new_interpreter_and_says_so(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv(forkserver.LAUNCH_ENV, "fork")

    class Broken:
        def spawn(self, *_: object) -> None:
            raise forkserver.ForkServerError("the fork server could not import the nodes: ImportError: x")

    monkeypatch.setattr(children_mod.forkserver, "existing", lambda env: Broken())
    events: list = []
    kids = Children(tmp_path, events.append)
    c = kids.spawn("plant", probe_argv(tmp_path / "seen.json"))
    assert c.proc.wait(60) == 0 and c.launch == "exec" and isinstance(c.proc, subprocess.Popen)
    fallback = [e for e in events if e.code == "launch_fallback"]
    assert len(fallback) == 1 and "ImportError: x" in fallback[0].text and fallback[0].log_level == "WARN"


def test_a_server_that_cannot_import_says_why(tmp_path, monkeypatch):
    """A server whose imports fail reports it instead of forking half-loaded nodes."""
    monkeypatch.chdir(tmp_path)  # no repository on sys.path... but the packages are installed: break one instead
    env = dict(forkserver.launch_env(), PYTHONPATH=str(tmp_path))
    (tmp_path / "plant_emulator").mkdir()
    (tmp_path / "plant_emulator" / "__init__.py").write_text("raise ImportError('broken on purpose')\n")
    srv = forkserver.ForkServer(env)
    try:
        with pytest.raises(forkserver.ForkServerError, match="broken on purpose"):
            srv.wait_ready(120)
        assert not srv.usable
    finally:
        srv.close()


def test_the_server_loads_the_cached_kernels_and_compiles_none(tmp_path):
    """What a forked node finds compiled: every kernel the disk cache holds for this machine, loaded,
    none compiled (a compile under the lane's emulation costs minutes)."""
    fill = ("import numpy as np; from plant_emulator import model as m; from plant_emulator.params import load_preset; "
            "m._rk4_substeps(0.0, np.zeros(6), np.zeros(2), 0.0, 1e-4, load_preset('seed-table1').as_array(), "
            "np.zeros((6, 6)))")
    subprocess.run([sys.executable, "-c", fill], check=True, cwd=ROOT, timeout=300)  # the cache holds it now
    probe = ("import json; from bench.session.forkserver import server as f; n = len(f.load_cached_kernels()); "
             "from plant_emulator import model as m; "
             "print(json.dumps({'n': n, 'sigs': len(m._rk4_substeps.signatures), "
             "'misses': sum(sum(k.stats.cache_misses.values()) for k in vars(m).values() if hasattr(k, 'stats'))}))")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=ROOT, timeout=300)
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["n"] >= 1 and got["sigs"] >= 1 and got["misses"] == 0, (got, r.stderr)


def test_a_process_forks_its_nodes_from_its_second_session_on(monkeypatch):
    """The first session's nodes import side by side as new interpreters (one `hil-bench run`); a process
    that starts a second session gets a server for it and every later one."""
    monkeypatch.setenv(forkserver.LAUNCH_ENV, "fork")
    monkeypatch.setenv("HIL_PROBE", "second-session")  # an environment no other test warmed
    monkeypatch.setattr(forkserver, "_sessions", 0)
    env = forkserver.launch_env()
    forkserver.note_session()
    assert forkserver.existing(env) is None
    forkserver.note_session()
    srv = forkserver.existing(env)
    assert srv is not None
    srv.wait_ready(120)
    assert forkserver.existing(env) is srv
