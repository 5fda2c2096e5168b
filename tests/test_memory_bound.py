"""A run of any length is judged in bounded memory: synthetic telemetry through the supervisor's
store and verdict (bench/tools/measure/memory.py), in a process of its own so its peak is its own."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from protocols.telemetry import CONTROLLER_COLUMNS, PLANT_COLUMNS

ROOT = Path(__file__).resolve().parent.parent


def test_half_an_hour_is_judged_in_far_less_memory_than_its_telemetry(tmp_path):
    out = tmp_path / "memory.json"
    r = subprocess.run([sys.executable, "-m", "bench.tools.measure.memory", "--hours", "0.5", "--dir", str(tmp_path),
                        "--json", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    d = json.loads(out.read_text())
    stalls = 1800 // 30 - 1  # a 30-period stall every 30 s from 30 s on
    rows = 1800 * 1000 - 30 * stalls
    assert d["rows_per_side"] == rows and d["joined_rows"] == rows
    assert d["bench_fault_windows"] == stalls
    assert d["verdict"] == "PASS", d["error"]
    telemetry_mib = rows * (len(PLANT_COLUMNS) + len(CONTROLLER_COLUMNS)) * 8 / 2**20  # 357 MiB as float64
    grew_mib = (d["peak_rss_kib"] - d["rss_start_kib"]) / 1024
    # the whole-table verdict held the tables at least twice over (sorted copies): > 700 MiB here
    assert grew_mib < 0.5 * telemetry_mib, (grew_mib, telemetry_mib)
    assert not (tmp_path / "synthetic-soak").exists()  # the 0.7 GB of files are removed
