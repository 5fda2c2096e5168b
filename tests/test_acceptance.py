"""Acceptance: the shipped plans through the bench's own pytest plugin (bench/pytest_plugin.py):
`hil-bench run` in a subprocess, separate processes, lockstep, isolated bus.

Table 2's plans run 10 kHz jerk-level loops, one bus round trip per step; they are shortened to
5 s here (the full 40 s is `hil-bench reproduce`), so the tests compare runs with each other
(ratios, directions) where the plans' own criteria hold for the full scenario only. The same plan
with the same options runs once per pytest session (test_viewer and test_report reuse seed-sine).
"""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import can
import pytest

from protocols.codec import Codec
from tests.conftest import needs_isolated

ROOT = Path(__file__).resolve().parent.parent
pytestmark = [pytest.mark.acceptance, pytest.mark.slow, pytest.mark.isolated, needs_isolated]
SEED_SINE = dict(plan="seed-sine", duration=10.0)  # shared with test_viewer and test_report


def checked(run):
    """A finished run whose files exist and whose CAN log decodes with the DBC."""
    assert run.summary["error"] == "", run.summary["error"]
    assert run.returncode == (0 if run.passed else 1), run.output
    for f in ("record.json", "summary.json", "junit.xml", "report.html", "can.asc", "can.blf", "recording.rrd",
              "plant.report.json", "controller.report.json"):
        assert (run.run_dir / f).is_file(), f
    codec = Codec()
    n = 0
    for msg in can.BLFReader(str(run.run_dir / "can.blf")):
        codec.decode_raw(msg.arbitration_id, msg.data)
        n += 1
    assert n > 1000
    return run


@pytest.mark.timeout(600)
def test_tuned_preset_meets_one_micron_and_five_percent_over_the_bus(hil_run):
    nominal = checked(hil_run(SEED_SINE["plan"], duration=SEED_SINE["duration"]))
    perturbed = checked(hil_run("tuned-sine-perturbed", duration=10.0))
    assert nominal.verdict.value == "PASS" and perturbed.verdict.value == "PASS"  # the plans' criteria, <= 1 um
    a = nominal.metrics["tracking_rms_after_transient_m"]
    b = perturbed.metrics["tracking_rms_after_transient_m"]
    assert a <= 1e-6 and abs(b / a - 1) <= 0.05


@pytest.mark.timeout(900)
def test_table2_absc_beats_bsc_and_degrades_less_under_perturbation(hil_run):
    rms = {}
    for name in ("table2-bsc-nominal", "table2-absc-nominal", "table2-bsc-perturbed", "table2-absc-perturbed"):
        rms[name] = checked(hil_run(name, duration=5.0)).metrics["tracking_rms_after_transient_m"]
    assert rms["table2-bsc-nominal"] / rms["table2-absc-nominal"] >= 5.0  # floor; the preset's target is 7x
    change_bsc = rms["table2-bsc-perturbed"] / rms["table2-bsc-nominal"] - 1
    change_absc = rms["table2-absc-perturbed"] / rms["table2-absc-nominal"] - 1
    assert 0 < change_absc < change_bsc  # the chapter's claim: +3.0% against +17.6%


@pytest.mark.timeout(600)
def test_square_wave_steady_state_errors(hil_run):
    bsc = checked(hil_run("square-bsc", duration=5.0))
    absc = checked(hil_run("square-absc", duration=5.0))
    assert bsc.verdict.value == "PASS" and absc.verdict.value == "PASS"
    assert absc.metrics["steady_state_rms_m"] < bsc.metrics["steady_state_rms_m"]


@pytest.mark.hil_plan("seed-sine", duration=10.0)
def test_hil_session_fixture_returns_the_run_record(hil_session):
    assert hil_session.passed
    assert hil_session.record["plan"]["name"] == "seed-sine" and hil_session.record["plan"]["duration_s"] == 10.0
    crit = hil_session.criterion("tracking_rms_after_transient_m")
    assert crit["outcome"] == "PASS" and crit["value"] <= crit["max"]


def _plan(folder: Path, name: str, criteria: str) -> None:
    """seed-sine with other criteria (the plan file a user writes)."""
    text = (ROOT / "plans" / "seed-sine.toml").read_text()
    head = text[: text.index("[[criteria]]")].replace('name = "seed-sine"', f'name = "{name}"')
    (folder / f"{name}.toml").write_text(head + criteria)


@pytest.mark.timeout(900)
def test_pytest_collects_plans_and_reports_each_criterion(tmp_path):
    """A user's folder of plans run by plain `pytest`, through the installed entry point."""
    plans = tmp_path / "plans"
    (plans / "presets").mkdir(parents=True)
    (plans / "pyproject.toml").write_text("[project]\nname = 'not-a-plan'\n")
    (plans / "presets" / "board.toml").write_text("mass = 1.0\n")
    _plan(plans, "meets-all", '[[criteria]]\nmetric = "samples_missing"\nmax = 0\n')
    _plan(plans, "misses-one", '[[criteria]]\nmetric = "tracking_rms_after_transient_m"\nmax = 1e-12\nunits = "m"\n'
                               '[[criteria]]\nmetric = "tracking_rms_after_transient_m"\nmax = 1e-9\nmarginal = 1e-3\n'
                               'units = "m"\n')
    _plan(plans, "unmeasured", '[[criteria]]\nmetric = "tracking_rms_after_transient_m"\nmax = 1e-6\n'
                               '[[criteria]]\nmetric = "demand_late"\nmax = 0\n')  # only streamed-demand runs have it
    junit = tmp_path / "junit.xml"
    r = subprocess.run([sys.executable, "-m", "pytest", str(plans), "--hil-duration", "3", "--hil-runs-dir",
                        str(tmp_path / "runs"), f"--junitxml={junit}", "-p", "no:cacheprovider", "-q", "-rA",
                        "-o", "addopts=", "--rootdir", str(tmp_path)],
                       capture_output=True, text=True, timeout=840, cwd=tmp_path)
    out = r.stdout + r.stderr
    assert r.returncode == 1, out  # a failure and an error: pytest's "tests failed"
    cases = {c.get("name"): c for c in ET.parse(junit).getroot().iter("testcase")}  # noqa: S314 (our own file)
    assert set(cases) == {"meets-all", "misses-one", "unmeasured"}, out  # pyproject.toml and presets not collected
    assert cases["meets-all"].find("failure") is None and cases["meets-all"].find("error") is None
    failure = cases["misses-one"].find("failure")
    assert failure is not None, out
    text = failure.get("message", "") + (failure.text or "")
    assert "FAIL tracking_rms_after_transient_m = " in text and "limits <= 1e-12 m" in text, text
    assert "HilMarginalWarning" in out and "MARGINAL tracking_rms_after_transient_m" in out, out
    error = cases["unmeasured"].find("error")
    assert error is not None and "demand_late" in (error.get("message", "") + (error.text or "")), out
