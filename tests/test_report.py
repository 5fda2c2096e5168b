"""report.html of a real run and of a synthetic campaign, rendered by Debian's headless Chromium:
no console error, no missing image, no empty table; the screenshots go into the run folder."""

from __future__ import annotations

import csv
import json
import random
import subprocess
import sys
from pathlib import Path

import pytest

from bench.report import render_campaign_report, render_run_report
from bench.report.html import criterion_outcome, table
from bench.report.run import criteria_table, margin
from tests.browser import needs_chromium, render
from tests.conftest import needs_isolated

ROOT = Path(__file__).resolve().parent.parent


def test_margin_is_the_distance_to_the_nearest_limit():
    assert margin({"value": 0.8, "max": 1.0}) == pytest.approx((0.2, 0.2))
    assert margin({"value": 1.5, "max": 1.0})[0] == pytest.approx(-0.5)
    assert margin({"value": 3.0, "min": 2.0, "max": 10.0})[0] == pytest.approx(1.0)
    assert margin({"value": None, "max": 1.0}) == (None, None)


def test_outcomes_are_read_tolerantly():
    assert criterion_outcome("NOT_MEASURED") == "NOT_MEASURED"
    assert criterion_outcome("SOMETHING_NEW") == "INVALID"
    html = criteria_table([{"metric": "m", "value": None, "max": 1.0, "outcome": "NOT_MEASURED", "reason": "no bus"}])
    assert 'class="NOT_MEASURED"' in html and "no bus" in html
    with pytest.raises(ValueError, match="no rows"):
        table(["a"], [])


@needs_chromium
def test_the_browser_check_catches_a_broken_page(tmp_path):
    """The check itself can fail: a broken image, a console error and an empty table are all seen."""
    page = tmp_path / "broken.html"
    page.write_text('<html><body><img alt="x" src="data:image/png;base64,AAAA"><table></table>'
                    '<script>console.error("boom")</script></body></html>')
    got = render(page, tmp_path / "broken.png")
    assert got.broken_images == ["x"] and got.empty_tables == 1 and any("boom" in e for e in got.console_errors)


def _assert_clean(got, min_images: int) -> None:
    assert got.console_errors == [], got.console_errors
    assert got.broken_images == [], got.broken_images
    assert got.images >= min_images and got.tables > 0 and got.empty_tables == 0, got


@needs_chromium
@pytest.mark.slow
@pytest.mark.isolated
@needs_isolated
@pytest.mark.timeout(600)
def test_run_report_renders_in_chromium(hil_run):
    run = hil_run("seed-sine", duration=10.0)  # the acceptance run, shared
    report = run.run_dir / "report.html"
    assert report.is_file()  # written by the session itself
    report.unlink()
    r = subprocess.run([sys.executable, "-m", "bench", "report", str(run.run_dir)], capture_output=True, text=True,
                       timeout=300, cwd=ROOT)
    assert r.returncode == 0 and report.is_file(), r.stdout + r.stderr
    html = report.read_text()
    assert "http://" not in html.replace('href="http', "") and "https://" not in html  # nothing fetched from a network
    for text in ("Verdict and criteria", "tracking_rms_after_transient_m", "Timing histograms", "Faults and events",
                 "Frame counters", "EHA_LVDT", "Versions and machine", "rerun-sdk", 'href="recording.rrd"'):
        assert text in html, text
    got = render(report, run.run_dir / "report.png")
    _assert_clean(got, min_images=4)  # three groups of signals and the timing histograms
    assert got.title.startswith("seed-sine PASS")


def _synthetic_campaign(folder: Path, n: int = 40) -> Path:
    """campaign.json and runs.csv as issue 17 documents them (parameters drawn, every metric, verdict)."""
    folder.mkdir()
    rng = random.Random(7)
    rows = []
    for i in range(n):
        coulomb, viscous = rng.uniform(0.5, 1.5), rng.uniform(0.5, 1.5)
        rms = 2.3e-4 * (1 + 0.09 * (coulomb - 1) + 0.01 * (viscous - 1)) * rng.uniform(0.98, 1.02)
        rows.append({"run": i, "seed": 100 + i, "plant.coulomb_scale": coulomb, "plant.viscous_scale": viscous,
                     "tracking_rms_after_transient_m": rms, "control_effort_rms_rad_s": 20 + 5 * viscous,
                     "verdict": "PASS" if rms < 2.45e-4 else "FAIL"})
    with (folder / "runs.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    metrics = {}
    for m in ("tracking_rms_after_transient_m", "control_effort_rms_rad_s"):
        v = sorted(r[m] for r in rows)
        metrics[m] = {"p50": v[n // 2], "p95": v[int(0.95 * n)], "max": v[-1]}
    worst = sorted(rows, key=lambda r: -r["tracking_rms_after_transient_m"])[:3]
    passed = sum(r["verdict"] == "PASS" for r in rows)
    (folder / "campaign.json").write_text(json.dumps({
        "name": "robustness-absc", "n_runs": n, "yield": passed / n, "metrics": metrics, "worst": worst,
        "engine": "local", "workers": 2,
        "criteria": [{"metric": "yield", "value": passed / n, "min": 0.99, "outcome": "FAIL" if passed < n else "PASS"}]}))
    return folder


@needs_chromium
def test_campaign_report_renders_in_chromium(tmp_path):
    folder = _synthetic_campaign(tmp_path / "20261216T000000Z-campaign-robustness-absc")
    report = render_campaign_report(folder)
    html = report.read_text()
    for text in ("robustness-absc", "yield", "Worst runs", "plant.coulomb_scale", "Distributions",
                 "Metrics against the varied parameters"):
        assert text in html, text
    got = render(report, folder / "report.png")
    _assert_clean(got, min_images=2 + 2 * 2)  # a histogram per metric, each metric against each parameter


def test_report_of_a_run_that_did_not_finish(tmp_path):
    run = tmp_path / "20261216T000000Z-crashed"
    run.mkdir()
    (run / "record.json").write_text(json.dumps({"run_id": run.name, "status": "running",
                                                 "plan": {"name": "crashed", "mode": "lockstep"}}))
    html = render_run_report(run).read_text()
    assert "did not finish" in html and "INVALID" in html
