"""Acceptance: the shipped plans through the bench's own pytest plugin (bench/tools/pytest_plugin.py):
`hil-bench run` in a subprocess, separate processes, lockstep, isolated bus.

Tables 2 and 3's plans run 10 kHz jerk-level loops, one bus round trip per step: over the bus
each is cut to its first second and compared with the in-process model, which judges the chapter's
claims over the full 40 s (test_controllers.py, `hil-bench reproduce`). The same plan
with the same options runs once per pytest session (test_viewer and test_report reuse seed-sine).
"""

from __future__ import annotations

import re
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
    for f in ("record.json", "summary.json", "junit.xml", "report.html", "can.blf", "recording.rrd",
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


CHAPTER_PLANS = ("table2-bsc-nominal", "table2-absc-nominal", "table2-bsc-perturbed", "table2-absc-perturbed",
                 "square-bsc", "square-absc")


def _cut(folder: Path, name: str, duration_s: float, transient_s: float) -> Path:
    """A shipped plan cut short, as a user's plan file: its scenario, its rates and gains, and only
    `samples_missing = 0` to judge (its own limits hold for the full 40 s)."""
    text = (ROOT / "plans" / f"{name}.toml").read_text()
    head = text[: text.index("[[criteria]]")]
    head = re.sub(r"(?m)^duration_s = .*$", f"duration_s = {duration_s!r}", head)
    head = re.sub(r"(?m)^transient_s = .*$", f"transient_s = {transient_s!r}", head)
    path = folder / f"{name}.toml"
    path.write_text(head + '[[criteria]]\nmetric = "samples_missing"\nmax = 0\n')
    return path


def _inprocess(plan_path: Path) -> dict:
    """The same plan through bench.nodes.inprocess: the same kernels and DBC quantisation, no bus."""
    from bench.campaign.runner import telemetry
    from bench.judging import metrics as metrics_mod
    from bench.nodes.inprocess import simulate
    from bench.plans import plan as plan_mod

    plan = plan_mod.load(str(plan_path))
    cfg = plan.controller_config()
    res = simulate(plan.plant.params(), cfg, plan.reference, plan.duration_s, seed=plan.seed,
                   substeps=plan.plant.substeps)
    p, k = telemetry(res)
    return metrics_mod.compute(p, k, res.period, plan.transient_s, "lockstep", cfg.model.omega_max,
                               plan.reference.get("kind", "seed"))


@pytest.mark.timeout(600)
@pytest.mark.parametrize("name", CHAPTER_PLANS)
def test_the_chapters_plans_over_the_bus_compute_what_the_model_computes(hil_run, tmp_path, name):
    """Tables 2 and 3 over the bus: each plan's first second in lockstep through `hil-bench run` gives
    the in-process model's trajectory (measured 1e-5 apart on the RMS: the bus carries the DBC's
    quantised values exactly; a lost, doubled or reordered exchange would show). The chapter's
    claims themselves (ratios, directions, the full 40 s) are judged on the model in
    test_controllers.py::test_reproduce_writes_the_chapter_comparison_and_meets_the_preset_targets."""
    plan = _cut(tmp_path, name, duration_s=1.0, transient_s=0.5)
    run = checked(hil_run(plan))
    assert run.verdict.value == "PASS", run.output  # every sample recorded
    model = _inprocess(plan)
    for metric in ("tracking_rms_m", "tracking_max_m", "tracking_rms_after_transient_m"):
        bus, want = run.metrics[metric], model[metric]
        assert want > 0 and abs(bus / want - 1) <= 1e-3, (metric, bus, want)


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
    assert "During handling of the above exception" not in out, out  # the bench's words, no plugin traceback
