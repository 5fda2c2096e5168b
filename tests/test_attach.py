"""`hil-bench attach`: a third-party tool (python-can's own logger) on a live session's bus,
from outside the session's private network namespace; the same session shows the resolved bus
settings frozen into its record."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from bench.core.attach import BUS_FILE, record_bus
from protocols.codec import Codec
from protocols.runtime.transport import netns, parse

ROOT = Path(__file__).resolve().parent.parent


def _hil_bench(*args: str, timeout: float = 120, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, env=env)


def test_attach_says_a_virtual_bus_cannot_be_reached(tmp_path, capsys):
    from bench.cli import main

    record_bus(tmp_path, parse("virtual:eha-x"))
    assert main(["attach", str(tmp_path), "--", sys.executable, "-m", "can.logger"]) == 2
    assert "exists only inside the supervisor process" in capsys.readouterr().err


def test_attach_needs_a_live_session(tmp_path, capsys):
    from bench.cli import main

    assert main(["attach", str(tmp_path), "--", "true"]) == 2
    assert f"expected {tmp_path / BUS_FILE}" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.isolated
@pytest.mark.skipif(not netns.can_unshare(), reason="needs unshare to give the session its own namespace")
def test_python_can_logger_attached_from_outside_reads_the_sessions_frames(tmp_path):
    runs = tmp_path / "runs"
    script = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo && exec \"$@\""
    session = subprocess.Popen(
        [*netns._unshare_argv(), "--", "sh", "-c", script, "sh", sys.executable, "-m", "bench", "run", "smoke-realtime",
         "--duration", "40", "--transport", "isolated", "--fd", "--runs-dir", str(runs), "--quiet"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=dict(os.environ, CAN_BITRATE="250000"))  # python-can's own configuration, under the CLI's
    try:
        deadline = time.monotonic() + 90
        run_dir = None
        while time.monotonic() < deadline and run_dir is None:
            time.sleep(0.5)
            run_dir = next((d for d in runs.glob("*") if (d / "can.blf").is_file() and (d / "can.blf").stat().st_size
                            > 1000), None)
        assert run_dir is not None, "the session's frames never flowed"
        info = json.loads((run_dir / BUS_FILE).read_text())
        assert info["kind"] == "isolated" and info["netns"] != os.readlink("/proc/self/ns/net")  # truly elsewhere
        out = tmp_path / "attached.log"
        r = _hil_bench("attach", str(run_dir), "--", "timeout", "-s", "INT", "8",
                       sys.executable, "-m", "can.logger", "-f", str(out), timeout=60)
        assert out.is_file(), r.stdout + r.stderr
        frames = list(can.CanutilsLogReader(str(out)))
        ids = {m.arbitration_id for m in frames}
        assert len(frames) >= 20 and ids <= set(Codec().by_id), (len(frames), ids, r.stderr)
        assert "udp_multicast" in r.stderr  # CAN_CONFIG carried interface, group and port to the tool
    finally:
        session.send_signal(signal.SIGINT)
        try:
            session.wait(timeout=60)
        except subprocess.TimeoutExpired:
            session.kill()
            session.wait()
    # what the tool read is what the session itself recorded (which frames flow depends on the load)
    recorded = {(m.arbitration_id, bytes(m.data)) for m in can.BLFReader(str(run_dir / "can.blf"))}
    assert {(m.arbitration_id, bytes(m.data)) for m in frames} <= recorded
    # every frame of a real run's log passes the independent AUTOSAR E2E P01 check
    p01 = pytest.importorskip("e2e.p01")
    codec, logged = Codec(), list(can.BLFReader(str(run_dir / "can.blf")))
    failed = [m for m in logged if not p01.e2e_p01_check(bytearray(m.data), codec.by_id[m.arbitration_id].data_id,
                                                           data_id_mode=p01.E2E_P01_DATAID_BOTH, length=8)]
    assert logged and not failed, (len(logged), failed[:3])
    # the resolved bus settings are frozen into the record: CLI (--transport, --fd), python-can (CAN_BITRATE)
    record = json.loads((run_dir / "record.json").read_text())
    assert record["plan"]["transport"] == "isolated:239.74.163.2:43113,bitrate=250000,fd=true"
    spec = parse(record["transport"])
    assert (spec.kind, spec.bitrate, spec.fd, spec.port) == ("isolated", 250000, True, info["can_config"]["port"])
    assert info["can_config"]["fd"] is True  # and reach the attached tool through CAN_CONFIG
