"""Acceptance: the shipped plans through `hil-bench run`, separate processes, lockstep, isolated bus.

Table 2's plans run 10 kHz jerk-level loops, one bus round trip per step; they are shortened to
5 s here (the full 40 s is `hil-bench reproduce`), so the tests compare runs with each other
(ratios, directions) where the plans' own criteria hold for the full scenario only.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from protocols.codec import Codec
from tests.conftest import needs_isolated

ROOT = Path(__file__).resolve().parent.parent
pytestmark = [pytest.mark.acceptance, pytest.mark.slow, pytest.mark.isolated, needs_isolated]


def run_plan(runs_dir: Path, plan: str, duration: float | None = None) -> dict:
    argv = [sys.executable, "-m", "bench", "run", plan, "--runs-dir", str(runs_dir), "--quiet",
            "--transport", "isolated"]
    if duration is not None:
        argv += ["--duration", str(duration)]
    before = set(runs_dir.iterdir())
    r = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=ROOT)
    (run_dir,) = set(runs_dir.iterdir()) - before
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["error"] == "", summary["error"]
    assert r.returncode == (0 if summary["verdict"] in ("PASS", "MARGINAL") else 1), r.stdout + r.stderr
    _files_exist_and_decode(run_dir)
    summary["_dir"] = run_dir
    return summary


def _files_exist_and_decode(run_dir: Path) -> None:
    for f in ("record.json", "summary.json", "junit.xml", "can.asc", "can.blf", "recording.rrd",
              "plant.report.json", "controller.report.json"):
        assert (run_dir / f).is_file(), f
    codec = Codec()
    n = 0
    for msg in can.BLFReader(str(run_dir / "can.blf")):
        codec.decode_raw(msg.arbitration_id, msg.data)
        n += 1
    assert n > 1000


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("acceptance-runs")


def test_tuned_preset_meets_one_micron_and_five_percent_over_the_bus(runs):
    nominal = run_plan(runs, "seed-sine", duration=10.0)
    perturbed = run_plan(runs, "tuned-sine-perturbed", duration=10.0)
    assert nominal["verdict"] == "PASS" and perturbed["verdict"] == "PASS"  # the plans' criteria, <= 1 um
    a = nominal["metrics"]["tracking_rms_after_transient_m"]
    b = perturbed["metrics"]["tracking_rms_after_transient_m"]
    assert a <= 1e-6 and abs(b / a - 1) <= 0.05


@pytest.mark.timeout(480)
def test_table2_absc_beats_bsc_and_degrades_less_under_perturbation(runs):
    rms = {}
    for name in ("table2-bsc-nominal", "table2-absc-nominal", "table2-bsc-perturbed", "table2-absc-perturbed"):
        rms[name] = run_plan(runs, name, duration=5.0)["metrics"]["tracking_rms_after_transient_m"]
    assert rms["table2-bsc-nominal"] / rms["table2-absc-nominal"] >= 5.0  # floor; the preset's target is 7x
    change_bsc = rms["table2-bsc-perturbed"] / rms["table2-bsc-nominal"] - 1
    change_absc = rms["table2-absc-perturbed"] / rms["table2-absc-nominal"] - 1
    assert 0 < change_absc < change_bsc  # the chapter's claim: +3.0% against +17.6%


@pytest.mark.timeout(300)
def test_square_wave_steady_state_errors(runs):
    bsc = run_plan(runs, "square-bsc", duration=5.0)
    absc = run_plan(runs, "square-absc", duration=5.0)
    assert bsc["verdict"] == "PASS" and absc["verdict"] == "PASS"
    assert absc["metrics"]["steady_state_rms_m"] < bsc["metrics"]["steady_state_rms_m"]
