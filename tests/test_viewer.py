"""The Rerun viewer itself (0.41, headless on Mesa's lavapipe) opens a real run's recording: the
recording loaded on both timelines, every view of the blueprint is there, error-free and shows data;
two runs open as two recordings of one viewer; the screenshot goes into the run folder."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.rundata.rrd import layout
from bench.rundata.rrd.check import check_runs
from tests.conftest import needs_isolated

ROOT = Path(__file__).resolve().parent.parent


ICD = Path("/usr/share/vulkan/icd.d")
needs_viewer = pytest.mark.skipif(not (ICD.is_dir() and any(ICD.glob("*.json"))) and not os.environ.get("CI"),
                                  reason="headless Rerun needs a Vulkan driver (Debian: mesa-vulkan-drivers)")
pytestmark = [pytest.mark.slow, pytest.mark.isolated, needs_isolated]


def _events(rrd: Path) -> list[tuple[int, str]]:
    """(sample, text) of every event, read back from the file (not through our writer)."""
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(str(rrd)).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        text = next((n for n in names if n.endswith("TextLog:text")), None)
        if text is None or "sample" not in names:
            continue
        for k, t in zip(batch.column("sample").to_pylist(), batch.column(text).to_pylist()):
            out.append((int(k), t[0] if isinstance(t, list) else t))
    return out


@pytest.mark.timeout(600)
def test_events_sit_at_their_sample_and_the_file_keeps_its_budget(hil_run, tmp_path):
    run = hil_run("seed-sine", duration=10.0)
    n = 10_000
    events = _events(run.run_dir / "recording.rrd")
    stop = [k for k, t in events if "disarmed" in t or "stopped" in t]
    # at the end of the run, no longer at sample 0: an event without a sample of its own sits where the
    # telemetry was when it arrived, which a loaded CI machine put 385 samples before the end once
    assert stop and min(stop) >= n // 2, events
    assert any(k == n and t.startswith("verdict PASS") for k, t in events), events
    # 15 MB per minute: the writer fed a minute of this run's own telemetry
    from bench.rundata.rrd.writer import RerunWriter

    plant, ctrl = np.load(run.run_dir / "telemetry_plant.npy"), np.load(run.run_dir / "telemetry_controller.npy")
    w = RerunWriter(tmp_path / "minute.rrd", "minute", 1e-3)
    for rep in range(6):
        for s in range(0, len(plant), 200):
            p, c = plant[s:s + 200].copy(), ctrl[s:s + 200].copy()
            p[:, 0] += rep * n
            c[:, 0] += rep * n
            w.push(p.astype(np.float32), c.astype(np.float32))
    w.close()
    size_mb = (tmp_path / "minute.rrd").stat().st_size / 1e6
    assert size_mb <= 15.0, f"{size_mb:.1f} MB for a minute at 1 kHz"


@needs_viewer
@pytest.mark.timeout(900)
def test_the_viewer_opens_two_runs_and_every_view_shows_data(hil_run):
    runs = [hil_run("seed-sine", duration=10.0), hil_run("tuned-sine-perturbed", duration=10.0)]
    checks = list(check_runs([r.run_dir / "recording.rrd" for r in runs], log=runs[0].run_dir / "viewer.log", per_view=1))
    assert len(checks) == 2 and len({c.store_id for _, c in checks}) == 2  # two recordings in one viewer
    for rrd, check in checks:
        assert check.viewer_version.startswith("0.41"), check.viewer_version
        assert check.timelines["sample"] == (0, 10_000) and check.timelines["t"][1] == 10 * 10**9, check.timelines
        assert [v.name for v in check.views] == layout.all_view_names()
        assert check.ok, check.summary() + "\n" + "\n".join(map(str, check.views))
        assert (rrd.parent / "viewer.png").stat().st_size > 50_000
    if os.environ.get("HIL_BENCH_KEEP_SHOTS"):  # for a person to look at
        shutil.copy(checks[0][0].parent / "viewer.png", os.environ["HIL_BENCH_KEEP_SHOTS"])


def test_hil_bench_view_takes_one_run_or_two(hil_run):
    import argparse

    from bench.cli.view import recordings

    run = hil_run("seed-sine", duration=10.0)
    ns = argparse.Namespace(run=str(run.run_dir), run2=run.run_dir.name, runs_dir=run.run_dir.parent)
    assert recordings(ns) == [run.run_dir / "recording.rrd"] * 2
    r = subprocess.run([sys.executable, "-m", "bench", "view", str(run.run_dir.parent / "nope")], capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "expected a run folder" in r.stderr
