"""`hil-bench bench` works and writes its figures; no figure's value is asserted (timing flakes here)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import needs_isolated

ROOT = Path(__file__).resolve().parent.parent


@needs_isolated
@pytest.mark.isolated
def test_bench_writes_baselines_ratios_and_costs(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "bench", "bench", "--quick",
                        "--skip", "realtime,lockstep,sweep,gateway,fuzz,campaign", "--baseline-duration", "1",
                        "--round-trips", "300", "--transport", "isolated",
                        "--runs-dir", str(tmp_path), "--out", str(out)],
                       capture_output=True, text=True, timeout=110, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    d = json.loads(out.read_text())
    assert d["transport"].startswith("isolated") and d["machine"]["cpus"] >= 1 and "python-can" in d["machine"]["versions"]
    base = d["baseline"]
    for k in ("sleep_1khz", "periodic_1khz"):
        assert {"p50_us", "p99_us", "max_us", "n"} <= set(base[k]["lateness"]) and base[k]["cycles"] == 1000
    assert base["pingpong"]["round_trips"] + base["pingpong"]["lost"] == 300
    assert base["periodic_1khz"]["echo"]["answered"] > 0
    assert d["inprocess_s_per_40s"] > 0 and d["steps"]["plant_step_us"] > 0 and d["codec"]["encode_us"] > 0
    cp = d["critical_path"]  # the nodes' code of a lockstep step, one process, no bus
    assert cp["plant_us"] > 0 and cp["controller_us"] > 0 and cp["commands_accepted"] == cp["steps"]
    assert {"cycle_lateness_p99", "latency_p50", "lockstep_step", "overrun_rate", "lockstep_step_vs_parts"} <= set(d["ratios"])
    from bench.cli import bench as bench_cli  # the step's parts: the round trip plus that code

    assert bench_cli._parts_us(d) == pytest.approx(cp["step_us"] + base["pingpong"]["rtt"]["p50_us"])
    assert "lockstep_x_realtime" in d
    assert "figure" in r.stdout and "baseline (same run)" in r.stdout


@needs_isolated
@pytest.mark.isolated
def test_the_wire_benchmark_measures_both_paths_and_saves_its_figures(tmp_path):
    out = tmp_path / "wire.json"
    r = subprocess.run([sys.executable, "-m", "bench.tools.measure.wire", "--frames", "20", "--rows", "8", "--rounds", "3",
                        "--json", str(out)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    d = json.loads(out.read_text())
    for wire in ("python-can", "direct"):
        assert d["frames"][wire]["send"] > 0 and d["frames"][wire]["recv"] > 0
    assert d["telemetry"]["pymavlink"] > 0 and d["telemetry"]["packer"] > 0 and d["telemetry"]["rows"] == 8
    assert "frame recv: python-can" in r.stdout and "telemetry per row" in r.stdout


@needs_isolated
@pytest.mark.isolated
def test_the_polled_round_trip_baseline_polls_on_both_sides(tmp_path):
    """Lockstep's nodes poll under SCHED_FIFO; its baseline is python-can's recv(0) on both sides."""
    from bench.tools.measure import suite
    from protocols.runtime.transport import TransportSpec

    settings = suite.Settings(spec=TransportSpec("isolated"), round_trips=200)
    r = suite.bare_pingpong(settings, poll_us=150)
    assert r["poll_us"] == 150.0 and r["round_trips"] + r["lost"] == 200 and r["rtt"]["n"] == r["round_trips"]
    assert r["echo"]["answered"] >= r["round_trips"]
    assert r["polls"] >= 300 and r["echo"]["polls"] >= 300  # each of 300 waits (100 warm-up) began with a poll
    plain = suite.bare_pingpong(settings)
    assert plain["polls"] == 0 and plain["echo"]["polls"] == 0
